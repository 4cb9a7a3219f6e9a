"""Model registry: names → model configs and LightningModule classes; checkpoint loading
(:func:`load_model`, :class:`CheckpointError`: home :mod:`zoo.models.checkpoints`, re-exported).

The model presets here mirror ``configs/model/<name>.yaml`` (a test checks they agree); Hydra
users override them there, Python users via :func:`build_model`'s keyword arguments. The fusion
presets are read from ``configs/fusion/<name>.yaml`` (one source), the fusion classes are those
that registered themselves (:data:`zoo.models.components.fusion.FUSIONS`).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping

from omegaconf import OmegaConf

from zoo.cli import CONFIG_DIR
from zoo.errors import ConfigError
from zoo.models.ccm.lightning_module import CCMLightningModule
from zoo.models.ccm.torch_model import DEFAULT_DISTANCE
from zoo.models.ccm.torch_model import DEFAULT_WEIGHTS as CCM_WEIGHTS
from zoo.models.checkpoints import (  # re-exported; home: zoo/models/checkpoints.py
    FAMILIES,
    CheckpointError,  # noqa: F401
    load_model,  # noqa: F401
    module_class,
)
from zoo.models.components.fusion import FUSIONS, fusion_class
from zoo.models.lightning_base import ZooLightningModule
from zoo.models.mfm.lightning_module import MFMLightningModule
from zoo.models.mfm.torch_model import DEFAULT_WEIGHTS as MFM_WEIGHTS

#: Fills :data:`zoo.models.checkpoints.FAMILIES` (``model.family`` → LightningModule class): every
#: ``zoo.models`` import runs this module (the package imports it), so ``load_model`` knows both.
FAMILIES.update({"ccm": CCMLightningModule, "mfm": MFMLightningModule})

_CCM = {
    "name": "ccm",
    "family": "ccm",
    "latent_dim": 128,
    "reconstruction": True,
    "self_supervised": True,
    "zero_force": False,
    "drop_choices": ["rgb", "depth", "force"],
    "detector_checkpoint": None,
    "weights": dict(CCM_WEIGHTS),
    "distance": dict(DEFAULT_DISTANCE),
}


def _ablation(name: str, weights=None, **changes) -> dict:
    cfg = copy.deepcopy(_CCM)
    cfg.update(name=name, **changes)
    cfg["weights"].update(weights or {})
    return cfg


MODELS: dict[str, dict] = {
    "ccm": copy.deepcopy(_CCM),
    # reconstruction + latent distance (no self-supervised heads)
    "recon_ccm": _ablation("recon_ccm", self_supervised=False,
                           weights=dict.fromkeys(("flow", "flow_mask", "contact", "paired", "unpaired", "ee"), 0.0)),
    # self-supervised + latent distance (no decoders); detection via a Recon CCM checkpoint
    "ss_ccm": _ablation("ss_ccm", reconstruction=False,
                        weights=dict.fromkeys(("rgb", "rgb_masked", "depth", "depth_masked", "force"), 0.0)),
    # self-supervised + reconstruction, no latent distance
    "ccm_no_dist": _ablation("ccm_no_dist", weights={"distance": 0.0}),
    # force zeroed in representation learning and downstream; force not reconstructed
    "ccm_no_force": _ablation("ccm_no_force", zero_force=True, drop_choices=["rgb", "depth"],
                              weights={"force": 0.0}),
    "mfm": {
        "name": "mfm",
        "family": "mfm",
        "latent_dim": 128,
        "gen_dim": 64,
        "inference_hidden": 384,
        "weights": dict(MFM_WEIGHTS),
    },
}



def _fusion_presets() -> dict[str, dict]:
    """``configs/fusion/<name>.yaml`` as plain dicts, by file name."""
    out = {}
    for path in sorted((CONFIG_DIR / "fusion").glob("*.yaml")):
        preset = OmegaConf.to_container(OmegaConf.load(path)) or {}
        if not isinstance(preset, dict) or preset.get("name") != path.stem:
            raise ConfigError(f"{path}: a fusion config needs `name: {path.stem}` (its file name)")
        out[path.stem] = preset
    return out


#: fusion name -> its config (``configs/fusion/<name>.yaml``): ``name``, optional ``module``, kwargs
FUSION_PRESETS: dict[str, dict] = _fusion_presets()


def fusion_preset(fusion: str | Mapping) -> dict:
    """The fusion config for ``build_model``: a name (its configs/fusion file, else a registered
    class's defaults) or a mapping like a fusion config (``{"name": …, "module": …, **kwargs}``)."""
    if isinstance(fusion, Mapping):
        return copy.deepcopy(dict(fusion))
    if fusion in FUSION_PRESETS:
        return copy.deepcopy(FUSION_PRESETS[fusion])
    return {"name": fusion}


def list_models() -> list[str]:
    """Names accepted by ``model=`` and :func:`build_model`."""
    return list(MODELS)


def list_fusions() -> list[str]:
    return list(FUSIONS)


def check_names(model: str | None = None, fusion: str | None = None, fusion_module: str | None = None) -> None:
    """ConfigError naming the valid names; ``fusion_module`` (a fusion config's ``module``) is
    imported first, so a fusion defined outside zoo is known."""
    if model is not None and model not in MODELS:
        raise ConfigError(f"unknown model {model!r}; valid model names: {', '.join(MODELS)}")
    if fusion is not None:
        fusion_class(fusion, fusion_module)


def build_model(name: str = "ccm", fusion: str | Mapping = "poe", optimizer=None, config=None,
                **overrides) -> ZooLightningModule:
    """A fresh LightningModule for a registered model name (``overrides`` update its config);
    ``fusion`` is a name or a fusion config mapping (see :func:`fusion_preset`)."""
    fusion_cfg = fusion_preset(fusion)
    check_names(name, fusion_cfg.get("name"), fusion_cfg.get("module"))
    model_cfg = copy.deepcopy(MODELS[name])
    weights = overrides.pop("weights", None)
    model_cfg.update(overrides)
    if weights:
        model_cfg["weights"].update(weights)
    return module_class(model_cfg)(model=model_cfg, fusion=fusion_cfg,
                                   optimizer=optimizer, config=config)


def instantiate_model(cfg) -> ZooLightningModule:
    """From a composed fit config (``cfg.model``, ``cfg.fusion``, ``cfg.optimizer``)."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    model_cfg = plain["model"]
    check_names(model_cfg.get("name") if model_cfg.get("name") in MODELS else None, plain["fusion"].get("name"),
                plain["fusion"].get("module"))
    return module_class(model_cfg)(model=model_cfg, fusion=plain["fusion"], optimizer=plain.get("optimizer"),
                                   config={k: v for k, v in plain.items() if k != "hydra"})
