"""Fusion of per-modality Gaussian experts into one multimodal posterior (``fusion=poe|concat``).

Interface (every fusion): ``fusion(experts, present) -> Gaussian`` where ``experts`` maps each
modality name to a :class:`Gaussian` (B, d) and ``present`` maps it to a (B,) bool tensor
(``False`` = the modality is missing for that sample: dropped, or its sensor reading was not
finite). A missing expert never reaches the output — its values may even be NaN — so dropping a
modality needs no second encoder pass: encode once, fuse as often as you like.

* :class:`PoEFusion` — product of Gaussian experts with an N(0, I) prior expert
  (Wu & Goodman 2018; paper §III-A): precision T_i = 1/var_i,
  var = 1 / (p + Σ_present T_i), mean = var · Σ_present μ_i T_i, with the prior's precision
  p = ``prior_precision`` (1: the paper's N(0, I) expert). A missing expert is left out.
  Why p is a choice: with the prior in the product, z′(−m) differs from z by ≈ T_m μ_m / (p + ΣT)
  even when every expert has the same mean, so while the experts' precisions are small next to
  p (CCM at 2 epochs here: 0.001–0.17 against 1), the latent-distance loss can only be lowered by
  making T_m μ_m small, i.e. by the modality saying less. With ``prior_precision: 0`` the
  fused mean is the precision-weighted average of the experts' means, which dropping an expert
  leaves unchanged wherever the experts agree (beyond the paper; the KL term still pulls the
  fused posterior towards N(0, I)). A sample with no expert present gets N(0, I) either way.
  Measured (reports/cpu/all_models_s23_2026-12-24, 2 fits × 3 SAC seeds): proprioception's
  precision rises to ≈ 1 and the others stay ≤ 0.05, so z is mostly proprioception's; Table I's
  Comp. columns do not reach the paper's, so 1 stays the default.
* :class:`ConcatFusion` — concatenation → MLP → Gaussian. Masking: a missing expert's
  features (mean and log-variance) are replaced by zeros, and a presence-indicator vector
  (one 0/1 entry per modality) is appended, so the MLP can tell "missing" from "zero".

Registry: a subclass of :class:`Fusion` that sets its own class attribute ``name`` registers
itself in :data:`FUSIONS` when its class statement runs. ``configs/fusion/<name>.yaml`` selects
it (``fusion=<name>``); its keys other than ``name`` and ``module`` are the constructor's keyword
arguments. A fusion defined outside ``zoo`` names its module there (``module: my_pkg.my_fusion``):
:func:`make_fusion` imports it first, so a checkpoint trained with it also loads in a fresh
process (the module must be importable there). Worked example: docs/architecture.md, "Adding a
fusion".
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence

import torch
from torch import nn

from zoo.config_values import check_number
from zoo.datamodules.contract import MODALITIES
from zoo.errors import ConfigError
from zoo.models.components.encoders import LATENT_DIM, Gaussian, gaussian_from_raw

#: name -> class of every fusion defined so far (filled by ``Fusion.__init_subclass__``)
FUSIONS: dict[str, type[Fusion]] = {}


def _masked(x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """x where keep (B,) else 0 — NaN-safe (``where``, not multiplication)."""
    return torch.where(keep.view(-1, *([1] * (x.dim() - 1))), x, torch.zeros_like(x))


class Fusion(nn.Module):
    """Base class; ``modalities`` fixes the order experts are read in.

    A subclass with its own ``name`` is registered under it (a subclass that inherits its
    parent's name is not: it would shadow the parent). Names are unique: a second class with a
    registered name raises, unless it is the same class defined again (a module reloaded).
    """

    name = ""

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        name = cls.__dict__.get("name")
        if not name:
            return
        other = FUSIONS.get(name)
        if other is not None and (other.__module__, other.__qualname__) != (cls.__module__, cls.__qualname__):
            raise ValueError(f"fusion name {name!r} is already registered by {other.__module__}.{other.__qualname__}")
        FUSIONS[name] = cls

    def __init__(self, modalities: Sequence[str] = MODALITIES, latent_dim: int = LATENT_DIM) -> None:
        super().__init__()
        self.modalities = tuple(modalities)
        self.latent_dim = latent_dim

    def forward(self, experts: Mapping[str, Gaussian], present: Mapping[str, torch.Tensor]) -> Gaussian:
        raise NotImplementedError  # pragma: no cover


class PoEFusion(Fusion):
    name = "poe"

    def __init__(self, modalities: Sequence[str] = MODALITIES, latent_dim: int = LATENT_DIM,
                 prior_precision: float = 1.0) -> None:
        super().__init__(modalities, latent_dim)
        self.prior_precision = float(check_number(prior_precision, "fusion.prior_precision", minimum=0.0))

    def forward(self, experts, present):
        some = next(iter(experts.values())).mean
        # the N(0, I) prior expert: mean 0, precision prior_precision
        precision_sum = torch.full_like(some, self.prior_precision)
        weighted_mean = torch.zeros_like(some)
        for m in self.modalities:
            if m not in experts:
                continue
            keep = present[m]
            t = _masked(1.0 / experts[m].var, keep)
            precision_sum = precision_sum + t
            weighted_mean = weighted_mean + t * _masked(experts[m].mean, keep)
        if self.prior_precision == 0.0:  # no expert at all: the prior itself, N(0, I), not 0/0
            nothing = precision_sum == 0
            precision_sum = torch.where(nothing, torch.ones_like(precision_sum), precision_sum)
        var = 1.0 / precision_sum
        return Gaussian(weighted_mean * var, var)


class ConcatFusion(Fusion):
    name = "concat"

    def __init__(self, modalities=MODALITIES, latent_dim: int = LATENT_DIM, hidden: int = 512) -> None:
        super().__init__(modalities, latent_dim)
        n = len(self.modalities)
        self.mlp = nn.Sequential(
            nn.Linear(n * 2 * latent_dim + n, hidden), nn.LeakyReLU(0.1, inplace=True),
            nn.Linear(hidden, hidden), nn.LeakyReLU(0.1, inplace=True),
            nn.Linear(hidden, 2 * latent_dim),
        )

    def forward(self, experts, present):
        some = next(iter(experts.values())).mean
        feats, flags = [], []
        for m in self.modalities:
            if m in experts:
                keep = present[m]
                feat = torch.cat([experts[m].mean, experts[m].var.log()], dim=1)
                feats.append(_masked(feat, keep))
                flags.append(keep.to(some.dtype))
            else:
                feats.append(some.new_zeros(some.shape[0], 2 * self.latent_dim))
                flags.append(some.new_zeros(some.shape[0]))
        x = torch.cat([*feats, torch.stack(flags, dim=1)], dim=1)
        return gaussian_from_raw(self.mlp(x))


def fusion_class(name: str, module: str | None = None) -> type[Fusion]:
    """The registered fusion class ``name``, importing ``module`` first when given."""
    if module:
        try:
            importlib.import_module(module)
        except ImportError as err:
            raise ConfigError(f"fusion {name!r}: cannot import its module {module!r} ({err})") from None
    if name not in FUSIONS:
        where = f" (module {module!r} registers none by that name)" if module else ""
        raise ConfigError(f"unknown fusion {name!r}{where}; valid fusion names: {', '.join(FUSIONS)}")
    return FUSIONS[name]


def make_fusion(name: str, module: str | None = None, **kwargs) -> Fusion:
    """``FUSIONS[name](**kwargs)``; ``module`` (a fusion config's ``module:`` key) is imported first."""
    return fusion_class(name, module)(**kwargs)
