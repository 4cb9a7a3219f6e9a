"""Model registry: names → model configs and LightningModule classes; checkpoint loading
(:func:`load_model`, :class:`CheckpointError`: home :mod:`zoo.models.checkpoints`, re-exported).

The model presets (:data:`MODELS`) are read from ``configs/model/<name>.yaml``, the one source:
Hydra users override them there, Python users via :func:`build_model`'s keyword arguments, and a new
preset file is a new name for both. The fusion presets are read likewise from
``configs/fusion/<name>.yaml``; the fusion classes are those that registered themselves
(:data:`zoo.models.components.fusion.FUSIONS`).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping

from omegaconf import OmegaConf

from zoo.cli import CONFIG_DIR
from zoo.errors import ConfigError
from zoo.models.ccm.lightning_module import CCMLightningModule
from zoo.models.checkpoints import (  # re-exported; home: zoo/models/checkpoints.py
    FAMILIES,
    CheckpointError,  # noqa: F401
    load_model,  # noqa: F401
    module_class,
)
from zoo.models.components.fusion import FUSIONS, fusion_class
from zoo.models.lightning_base import ZooLightningModule
from zoo.models.mfm.lightning_module import MFMLightningModule

#: Fills :data:`zoo.models.checkpoints.FAMILIES` (``model.family`` → LightningModule class): every
#: ``zoo.models`` import runs this module (the package imports it), so ``load_model`` knows both.
FAMILIES.update({"ccm": CCMLightningModule, "mfm": MFMLightningModule})

#: the order of :func:`list_models` (the paper's CCM, its ablations, MFM); a preset file not named
#: here follows, by name
ORDER = ("ccm", "recon_ccm", "ss_ccm", "ccm_no_dist", "ccm_no_force", "mfm")


def _model_preset(name: str, _seen: tuple[str, ...] = ()) -> dict:
    """``configs/model/<name>.yaml`` as a plain dict, composed as Hydra composes the ``model`` group: its
    defaults list names other presets of ``configs/model`` (merged in order) and ``_self_`` (this
    file's own keys; implicitly last)."""
    path = CONFIG_DIR / "model" / f"{name}.yaml"
    if name in _seen:
        raise ConfigError(f"configs/model: a defaults cycle ({' -> '.join((*_seen, name))})")
    if not path.is_file():
        raise ConfigError(f"configs/model/{_seen[-1]}.yaml: defaults entry {name!r} is no configs/model preset")
    own = OmegaConf.load(path)
    defaults = list(own.pop("defaults", None) or [])
    if "_self_" not in defaults:
        defaults.append("_self_")
    parts = []
    for entry in defaults:
        if entry == "_self_":
            parts.append(own)
        elif isinstance(entry, str) and "/" not in entry and "=" not in entry:
            parts.append(OmegaConf.create(_model_preset(entry, (*_seen, name))))
        else:
            raise ConfigError(f"{path}: defaults entry {entry!r}: a model preset's defaults name other presets of "
                              "configs/model (e.g. `- ccm`) or `_self_`")
    preset = OmegaConf.to_container(OmegaConf.merge(*parts)) or {}
    if not isinstance(preset, dict) or preset.get("name") != name:
        raise ConfigError(f"{path}: a model config needs `name: {name}` (its file name)")
    return preset


def _model_presets() -> dict[str, dict]:
    """Every ``configs/model/<name>.yaml`` composed, in :data:`ORDER`."""
    names = sorted(p.stem for p in (CONFIG_DIR / "model").glob("*.yaml"))
    names = [n for n in ORDER if n in names] + [n for n in names if n not in ORDER]
    return {name: _model_preset(name) for name in names}


#: model name -> its config (``configs/model/<name>.yaml``): ``name``, ``family`` (the LightningModule,
#: :data:`FAMILIES`) and the torch model's constructor arguments
MODELS: dict[str, dict] = _model_presets()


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
