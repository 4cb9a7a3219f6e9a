"""Loading a zoo checkpoint: :func:`load_model`, :class:`CheckpointError` and the family table.

Below the LightningModules on purpose: :class:`~zoo.models.lightning_base.ZooLightningModule`
loads an SS CCM's detector checkpoint with :func:`load_model`, while the classes a checkpoint
is loaded into subclass it. So :data:`FAMILIES` (``model.family`` → LightningModule class)
lives here and :mod:`zoo.models.registry` fills it with the CCM and MFM modules; any
``zoo.models`` import runs the registry first (the package imports it), so the table is full
before anything is loaded. :mod:`zoo.models.registry` and :mod:`zoo.models` re-export all three.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import torch

from zoo.errors import ConfigError, ZooError

if TYPE_CHECKING:
    from zoo.models.lightning_base import ZooLightningModule

__all__ = ["FAMILIES", "CheckpointError", "load_model", "module_class"]


class CheckpointError(ZooError):
    """A checkpoint file is missing, truncated or not a zoo checkpoint."""


#: ``model.family`` → its LightningModule class; filled by :mod:`zoo.models.registry`.
FAMILIES: dict[str, type[ZooLightningModule]] = {}


def module_class(model_cfg) -> type[ZooLightningModule]:
    family = model_cfg.get("family")
    if family not in FAMILIES:
        raise ConfigError(f"model.family {family!r} is not one of {', '.join(FAMILIES)}")
    return FAMILIES[family]


def load_model(path, map_location="cpu") -> ZooLightningModule:
    """Any zoo model from a checkpoint, in eval mode, weights only (no pickled code runs)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # truncated, foreign pickle, not a torch file …
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{path}: not a readable zoo checkpoint ({type(err).__name__}: {msg[:200]})") from None
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not isinstance(hp, dict) or not isinstance(hp.get("model"), dict) or "state_dict" not in ckpt:
        raise CheckpointError(f"{path}: not a zoo checkpoint (no zoo model config or state_dict)")
    try:
        cls = module_class(hp["model"])
        module = cls(model=hp["model"], fusion=hp["fusion"], optimizer=hp.get("optimizer"), config=hp.get("config"))
        module.load_state_dict(ckpt["state_dict"], strict=True)
    except (ConfigError, RuntimeError, KeyError, TypeError, ValueError) as err:
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{path}: checkpoint does not match its zoo model config ({msg[:200]})") from None
    broken = [(n, int((~torch.isfinite(p)).sum())) for n, p in module.named_parameters() if not torch.isfinite(p).all()]
    if broken:
        total = sum(c for _, c in broken)
        raise CheckpointError(f"{path}: {total} non-finite weight(s) in {len(broken)} parameter tensor(s) (first: "
                              f"{broken[0][0]}): training diverged; retrain (zoo.fit stops at the first NaN loss)")
    module.checkpoint_path = str(path.resolve())  # where it came from: run-relative paths resolve against it
    return module.eval()
