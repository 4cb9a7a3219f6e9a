"""``python -m zoo.fit model=<name> fusion=<poe|concat>``: train a zoo model (Hydra, configs/fit.yaml).

``fit(cfg) -> (metrics, objects)`` does the work; :func:`main` is the thin CLI. The run directory
(``hydra.run.dir``) holds ``checkpoints/last.ckpt``; rerunning with the same directory resumes
from it. Unknown ``model=``/``fusion=`` names fail with the valid names (exit code 2).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from lightning.pytorch.callbacks import LearningRateMonitor
from lightning.pytorch.utilities import rank_zero_info

from zoo.cli import CONFIG_DIR, load_for_resume, run_hydra
from zoo.errors import ConfigError, exit_on_user_error
from zoo.models.correction import CorrectionCallback
from zoo.models.detection import ThresholdCallback
from zoo.models.registry import instantiate_model
from zoo.precision import precision_plugin, resolve_precision
from zoo.validation import absolute_paths, check_fit_config


def config_names(group: str) -> list[str]:
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))


def check_override_names(argv) -> None:
    """Fail early (one line) on ``model=``/``fusion=`` names that have no config."""
    for arg in argv:
        key, sep, value = arg.lstrip("+~").partition("=")
        if sep and key in ("model", "fusion", "trainer", "experiment") and value not in ("", "null"):
            valid = config_names(key)
            if value not in valid:
                raise ConfigError(f"unknown {key} {value!r}; valid {key} names: {', '.join(valid)}")


def parameter_counts(module) -> dict[str, int]:
    net = module.net
    counts = {name: sum(p.numel() for p in child.parameters()) for name, child in net.named_children()}
    counts["total"] = sum(p.numel() for p in net.parameters())
    return counts


def _resume_path(cfg, model=None) -> str | None:
    if not cfg.get("resume", True):
        return None
    last = Path(cfg.run_dir) / "checkpoints" / "last.ckpt"
    if not last.is_file():
        return None
    ckpt = load_for_resume(last)
    if ckpt is None:
        return None
    _check_resumable(last, ckpt, cfg, model)
    return str(last)


def _check_resumable(last: Path, ckpt, cfg, model) -> None:
    """``last`` is a zoo.fit checkpoint of this model and fusion (else one line, before any training)."""
    hint = "choose another hydra.run.dir, move the file away, or set resume=false to start this run over"
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not isinstance(hp, dict) or not isinstance(hp.get("model"), dict) or "state_dict" not in ckpt \
            or "pytorch-lightning_version" not in ckpt:
        raise ConfigError(f"{last} is not a zoo.fit checkpoint (no Lightning state or zoo model config): {hint}")
    have = (hp["model"].get("name"), (hp.get("fusion") or {}).get("name"))
    want = (cfg.model.get("name"), cfg.fusion.get("name"))
    if have != want:
        raise ConfigError(f"{last} holds a model={have[0]} fusion={have[1]} run; model={want[0]} fusion={want[1]} "
                          f"cannot resume it: {hint}")
    if model is not None:
        mine = model.state_dict()
        theirs = ckpt["state_dict"]
        for key in sorted(set(mine) | set(theirs)):
            a, b = mine.get(key), theirs.get(key)
            if a is not None and b is not None and not (torch.is_tensor(a) and torch.is_tensor(b)):
                continue  # extra state (not a tensor): loaded as it is
            if b is None and key.endswith("_extra_state"):
                continue  # extra state added since (the detection thresholds' local statistics): loads empty
            if key.startswith("correction."):
                continue  # sized when fitted, absent before it existed: RefusionCorrection loads either
            if a is None or b is None or tuple(a.shape) != tuple(b.shape):
                what = "missing" if b is None else ("unexpected" if a is None else f"shape {tuple(b.shape)} "
                                                    f"vs {tuple(a.shape)} in this config")
                raise ConfigError(f"{last} does not match this model config ({key}: {what}): {hint}")


def fit(cfg):
    """Train per ``cfg`` (a composed configs/fit.yaml). Returns ``(metrics, objects)``."""
    check_fit_config(cfg)  # every bad value in one line before any data is read or model built
    absolute_paths(cfg, ("data.dir", "model.detector_checkpoint"))  # the checkpoint names them from anywhere
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    datamodule = instantiate(cfg.data, _convert_="all")
    model = instantiate_model(cfg)
    counts = parameter_counts(model)
    if cfg.get("print_parameters", True):
        parts = ", ".join(f"{k} {v / 1e6:.2f} M" for k, v in counts.items() if k != "total")
        rank_zero_info(f"[zoo.fit] {cfg.model.name} ({cfg.fusion.name}): {counts['total'] / 1e6:.2f} M parameters ({parts})")
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values() if c is not None]
    if not loggers:  # nothing to monitor into
        callbacks = [c for c in callbacks if not isinstance(c, LearningRateMonitor)]
    precision = resolve_precision(cfg.trainer, model, batch_size=int(cfg.data.get("batch_size", 32)),
                                  log=rank_zero_info)
    if isinstance(model.hparams.get("config"), dict) and "trainer" in model.hparams["config"]:
        model.hparams["config"]["trainer"]["precision"] = precision  # the resolved choice, in the checkpoint
    plugin = precision_plugin(precision, cfg.trainer)
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers if loggers else False,
                          precision=None if plugin else precision, plugins=[plugin] if plugin else None)
    ckpt_path = _resume_path(cfg, model)
    if ckpt_path:
        rank_zero_info(f"[zoo.fit] resuming from {ckpt_path}")
    trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if torch.as_tensor(v).numel() == 1}
    last = Path(cfg.run_dir) / "checkpoints" / "last.ckpt"
    fitted_after = [c for c in callbacks if isinstance(c, ThresholdCallback | CorrectionCallback) and c.metrics]
    for callback in fitted_after:
        metrics.update(callback.metrics)
    if fitted_after:
        trainer.save_checkpoint(last)  # the thresholds / correction were fitted after the last save
    metrics["parameters"] = float(counts["total"])
    if trainer.is_global_zero:
        run_dir = Path(cfg.run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True))
    objects = {"cfg": cfg, "datamodule": datamodule, "model": model, "trainer": trainer,
               "checkpoint": str(Path(cfg.run_dir) / "checkpoints" / "last.ckpt")}
    return metrics, objects


def _run(cfg) -> None:
    metrics, _ = fit(cfg)
    val = {k: round(v, 5) for k, v in metrics.items() if k.startswith("val/")}
    if val:
        print("[zoo.fit] final validation:", json.dumps(val, sort_keys=True))


@exit_on_user_error
def main() -> None:
    check_override_names(sys.argv[1:])
    run_hydra("fit", _run)


if __name__ == "__main__":
    main()
