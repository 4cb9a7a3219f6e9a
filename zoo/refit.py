"""``python -m zoo.refit run=DIR detection.score=… callbacks.thresholds.mode=… hydra.run.dir=OUT``.

Refit a fitted run's detection thresholds under another score (``detection.score``) or threshold
mode (``callbacks.thresholds.*``) without retraining: the :class:`ThresholdCallback` of
``configs/callbacks/default.yaml`` on the run's data (clean statistics on the training split,
thresholds on the validation split, the run's own normalisation). Writes a copy of the run's
checkpoint with the new thresholds to ``OUT/checkpoints/last.ckpt``; the weights (and so the
representation identity policies are checked against) are unchanged.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from hydra.utils import instantiate

from zoo.cli import run_hydra
from zoo.errors import ConfigError
from zoo.evaluation.metrics import load_run
from zoo.models.detection import ThresholdCallback
from zoo.rl.train import _plain

__all__ = ["refit", "save_with_thresholds"]


def save_with_thresholds(src: Path, model, out_run: Path) -> Path:
    """``src`` (a Lightning checkpoint) copied to ``out_run/checkpoints/last.ckpt`` with ``model``'s
    (refit) detection thresholds; every other tensor, the weights included, unchanged."""
    ckpt = torch.load(src, map_location="cpu", weights_only=False)
    ckpt["state_dict"].update({f"thresholds.{k}": v for k, v in model.thresholds.state_dict().items()})
    dst = Path(out_run) / "checkpoints" / "last.ckpt"
    dst.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, dst)
    return dst


def refit(cfg) -> Path:
    """The refit checkpoint's path (see the module docstring)."""
    src = Path(str(cfg.run)) / "checkpoints" / "last.ckpt"
    if not src.is_file():
        raise ConfigError(f"run={cfg.run}: no checkpoints/last.ckpt (a zoo.fit run directory)")
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    thr = _plain(cfg.callbacks.thresholds)
    thr.pop("_target_", None)
    thr["score"] = str(cfg.detection.score)
    model = load_run(cfg.run)
    callback = ThresholdCallback(**thr)  # bad values: one-line ConfigError before any data is read
    dm = instantiate(cfg.data, _convert_="all")
    dm.prepare_data()
    dm.setup("fit")
    dm.normalizer.load_state_dict(model.normalizer.state_dict())
    callback.fit_thresholds(model, dm.val_dataloader(), dm.train_dataloader(), model.robot_mask)
    dst = save_with_thresholds(src, model, Path(str(cfg.out_dir)))
    (dst.parent.parent / "refit.json").write_text(json.dumps(
        {"from": str(src.resolve()), "score": thr["score"], "thresholds": model.thresholds.as_dict()}, indent=1) + "\n")
    return dst


def _run(cfg) -> None:
    dst = refit(cfg)
    print(f"[zoo.refit] wrote {dst}: {load_run(dst.parent.parent).thresholds.extra_repr()}")


def main() -> None:
    run_hydra("refit", _run)


if __name__ == "__main__":
    main()
