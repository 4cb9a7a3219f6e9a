"""RL-test helpers: a fresh (untrained) CCM with normalisation statistics and, optionally, thresholds."""

from __future__ import annotations

import torch

from zoo.datamodules.contract import DROPPABLE

STATS = {
    "rgb_min": [0.0] * 3, "rgb_max": [255.0] * 3, "depth_min": [0.15], "depth_max": [0.75],
    "force_lo": [-20.0, -20.0, -20.0, -2.0, -2.0, -2.0], "force_hi": [20.0, 20.0, 20.0, 2.0, 2.0, 2.0],
    "proprio_mean": [0.0, 0.0, 1.0, 0.0, 0.0, 0.0], "proprio_std": [0.1, 0.1, 0.1, 0.05, 0.05, 0.05],
}


def fresh_model(thresholds: str | None = None):
    """Untrained CCM (plumbing only). ``thresholds``: None (unfitted), ``"loose"`` (nothing fires on
    clean-ish inputs) or ``"tight"`` (every modality fires: a corrupted one is rejected by z-score)."""
    from zoo.models.registry import build_model

    torch.manual_seed(0)
    model = build_model("ccm")
    model.normalizer.set_stats(STATS)
    model.robot_mask.zero_()
    model.robot_mask[:, 40:100, 30:100] = True
    if thresholds is not None:
        g = torch.Generator().manual_seed(0)
        errs = {"rgb": torch.rand(64, generator=g), "depth": torch.rand(64, generator=g),
                "force": torch.rand(64, 3, generator=g)}
        scale = 1e6 if thresholds == "loose" else 1e-9
        model.thresholds.fit_quantile({m: errs[m] * scale for m in DROPPABLE}, q=0.99)
        model.thresholds.fit_train_stats(errs)
    return model.eval()


def fit_thresholds(model, fire=()):
    """Thresholds so that the modalities in ``fire`` are flagged on any input and the others never."""
    from zoo.datamodules.contract import DROPPABLE

    errs = {"rgb": torch.ones(8), "depth": torch.ones(8), "force": torch.ones(8, 3)}
    clean = {m: errs[m] * (1e-12 if m in fire else 1e12) for m in DROPPABLE}
    model.thresholds.fit_quantile(clean, q=0.5)
    model.thresholds.fit_train_stats(errs)
    return model


def save_checkpoint(model, path):
    """A checkpoint ``zoo.load_model`` reads (hyper-parameters + state dict)."""
    torch.save({"hyper_parameters": dict(model.hparams), "state_dict": model.state_dict()}, path)
    return path
