"""``python -m zoo.refit run=DIR detection.score=… callbacks.thresholds.mode=… [correction.fit=true] hydra.run.dir=OUT``.

Refit a fitted run's detection thresholds under another score (``detection.score``) or threshold
mode (``callbacks.thresholds.*``) without retraining: the :class:`ThresholdCallback` of
``configs/callbacks/default.yaml`` on the run's data (clean statistics on the training split,
thresholds on the validation split, the run's own normalisation). ``refit_thresholds=false``
keeps the run's thresholds as they are. ``correction.fit=true`` also fits the learned re-fusion
correction (:mod:`zoo.models.correction`, ridge ``callbacks.correction.lam``) on the clean training split.
Writes a copy of the run's checkpoint with the new thresholds (and correction) to
``OUT/checkpoints/last.ckpt``; the weights (and so the representation identity policies are
checked against) are unchanged.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from zoo.cli import run_hydra
from zoo.errors import ConfigError
from zoo.evaluation.metrics import load_run, model_datamodule
from zoo.models.correction import CorrectionCallback
from zoo.models.detection import ThresholdCallback
from zoo.rl.train import _plain

__all__ = ["refit", "save_with_thresholds"]


def save_with_thresholds(src: Path, model, out_run: Path) -> Path:
    """``src`` (a Lightning checkpoint) copied to ``out_run/checkpoints/last.ckpt`` with ``model``'s
    (refit) detection thresholds and re-fusion correction; every other tensor, the weights
    included, unchanged."""
    ckpt = torch.load(src, map_location="cpu", weights_only=False)
    for part in ("thresholds", "correction"):
        ckpt["state_dict"].update({f"{part}.{k}": v for k, v in getattr(model, part).state_dict().items()})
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
    fit_correction = bool((cfg.get("correction") or {}).get("fit"))
    refit_thresholds = bool(cfg.get("refit_thresholds", True))
    if not refit_thresholds and not fit_correction:
        raise ConfigError("refit_thresholds=false with correction.fit=false: nothing to refit")
    corrector = None
    if fit_correction:
        if cfg.callbacks.get("correction") is None:
            raise ConfigError("correction.fit=true needs callbacks.correction (its ridge λ), which is null")
        spec = _plain(cfg.callbacks.correction)
        spec.pop("_target_", None)
        corrector = CorrectionCallback(**spec)  # a bad λ: one line before any data is read
    model = load_run(cfg.run)
    callback = ThresholdCallback(**thr) if refit_thresholds else None  # bad values: one-line ConfigError first
    dm = model_datamodule(cfg.data, model)
    record = {"from": str(src.resolve())}
    if callback is not None:
        callback.fit_thresholds(model, dm.val_dataloader(), dm.train_dataloader(), model.robot_mask)
    if corrector is not None:
        record["correction"] = {"lam": corrector.lam, "kind": corrector.kind,
                                "samples": corrector.fit_correction(model, dm)}
    dst = save_with_thresholds(src, model, Path(str(cfg.out_dir)))
    record.update(score=model.thresholds.score_name, thresholds=model.thresholds.as_dict())
    (dst.parent.parent / "refit.json").write_text(json.dumps(record, indent=1) + "\n")
    return dst


def _run(cfg) -> None:
    dst = refit(cfg)
    model = load_run(dst.parent.parent)
    print(f"[zoo.refit] wrote {dst}: {model.thresholds.extra_repr()}; correction: {model.correction.extra_repr()}")


def main() -> None:
    run_hydra("refit", _run)


if __name__ == "__main__":
    main()
