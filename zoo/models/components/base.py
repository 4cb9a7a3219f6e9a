"""What every zoo torch model shares: input checks, NaN-safe expert encoding, drop handling.

A model encodes once (:meth:`ZooModel.encode_experts`) and fuses as often as needed
(:meth:`ZooModel.fuse`), so detect → reject → correct never runs an encoder twice.

Non-finite inputs: a sample whose tensor for modality m holds any NaN/Inf has that expert marked
missing (``experts.present[m]`` False for that sample, ``experts.nonfinite[m]`` True); its input
is zeroed before the encoder so nothing non-finite flows into the network. :meth:`encode`
records the last call's report in ``model.last_nonfinite`` ({modality: (B,) bool}) and returns
it with ``return_info=True``; a sample with no usable expert at all gets a NaN row from
:meth:`encode` (as from ``compensate``: nothing usable is never a number).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from zoo.datamodules.contract import DROPPABLE, MODALITIES, validate_batch
from zoo.models.components.decoders import compose_masked
from zoo.models.components.encoders import Gaussian


@dataclass
class Experts:
    """One encoder pass: per-modality outputs, presence and non-finite report, RGB skip maps."""

    gaussians: dict[str, Gaussian]
    present: dict[str, torch.Tensor]
    nonfinite: dict[str, torch.Tensor]
    raw: dict[str, torch.Tensor] = field(default_factory=dict)
    rgb_skips: tuple | None = None

    @property
    def batch_size(self) -> int:
        return next(iter(self.present.values())).shape[0]


def check_drop(drop: Iterable[str] | str | None) -> tuple[str, ...]:
    if drop is None:
        return ()
    if isinstance(drop, str):
        drop = (drop,)
    drop = tuple(drop)
    for m in drop:
        if m not in DROPPABLE:
            raise ValueError(f"cannot drop {m!r}: droppable modalities are {', '.join(DROPPABLE)}")
    return drop


def to_float32(tree):
    """Floating tensors in a (nested dict/tuple/list of) tensors cast to float32. Losses, fusion and
    detection errors are computed in float32 even when the layers ran under bf16 autocast: a
    product of experts sums precisions up to 1e8, which bf16's 8-bit mantissa cannot."""
    if isinstance(tree, torch.Tensor):
        return tree.float() if tree.is_floating_point() else tree
    if isinstance(tree, Mapping):
        return {k: to_float32(v) for k, v in tree.items()}
    if isinstance(tree, tuple | list):
        return type(tree)(to_float32(v) for v in tree)
    return tree


def finite_and_clean(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(x with non-finite entries zeroed, (B,) bool: every entry of the sample finite)."""
    finite = torch.isfinite(x)
    ok = finite.flatten(1).all(dim=1)
    return torch.where(finite, x, torch.zeros_like(x)), ok


class ZooModel(nn.Module):
    """Base class of the CCM and MFM torch models (no Lightning)."""

    modalities = MODALITIES
    latent_dim = 128

    def __init__(self) -> None:
        super().__init__()
        self.last_nonfinite: dict[str, torch.Tensor] = {}

    @staticmethod
    def merge_weights(weights: Mapping[str, float] | None, defaults: Mapping[str, float]) -> dict[str, float]:
        """Loss weights: ``defaults`` overridden by ``weights``; an unknown term name is an error."""
        unknown = set(weights or {}) - set(defaults)
        if unknown:
            raise ValueError(f"unknown loss weight(s) {sorted(unknown)}; valid: {sorted(defaults)}")
        return {**defaults, **dict(weights or {})}

    # --- inputs ---------------------------------------------------------------------------
    def observation_keys(self, drop: tuple[str, ...] = ()) -> tuple[str, ...]:
        return tuple(m for m in self.modalities if m not in drop)

    def check_batch(self, batch: Mapping[str, torch.Tensor], keys) -> int:
        return validate_batch(batch, keys)

    def prepare_input(self, modality: str, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Hook for ablations (``ccm_no_force`` zeroes force); default: NaN-safe cleaning."""
        return finite_and_clean(x)

    # --- encoding -------------------------------------------------------------------------
    def encode_experts(self, batch: Mapping[str, torch.Tensor], modalities=None, keep_skips: bool = False) -> Experts:
        """One pass of ``self.encoders`` (a ModuleDict per modality; RGB also gives the skip maps
        the flow decoder uses when ``keep_skips``): Gaussian experts (B, d), variance softplus + 1e-8."""
        modalities = self.modalities if modalities is None else tuple(modalities)
        gaussians, present, nonfinite, raw = {}, {}, {}, {}
        skips = None
        for m in modalities:
            x, ok = self.prepare_input(m, batch[m])
            if m == "rgb":
                r, s = self.encoders["rgb"].forward_with_skips(x)
                skips = s if keep_skips else None
            else:
                r = self.encoders[m].raw(x)
            r = r.float()  # fusion and KL in float32 (see to_float32)
            mean, pre_var = r.chunk(2, dim=1)
            gaussians[m] = Gaussian(mean, F.softplus(pre_var) + 1e-8)
            raw[m] = r
            present[m], nonfinite[m] = ok, ~ok
        return Experts(gaussians, present, nonfinite, raw, skips)

    def fuse(self, experts: Experts, drop=()) -> torch.Tensor:
        """(B, d) state from one encoder pass, leaving out ``drop``. Subclasses implement."""
        raise NotImplementedError  # pragma: no cover

    def present_after_drop(self, experts: Experts, drop) -> dict[str, torch.Tensor]:
        drop = check_drop(drop)
        present = dict(experts.present)
        for m in drop:
            if m in present:
                present[m] = torch.zeros_like(present[m])
        return present

    def encode(self, batch: Mapping[str, torch.Tensor], drop=(), return_info: bool = False):
        """(B, d) fused state without ``drop``; ``return_info`` → (z, {modality: (B,) non-finite})."""
        drop = check_drop(drop)
        keys = self.observation_keys(drop)
        self.check_batch(batch, keys)
        experts = self.encode_experts(batch, modalities=keys)
        z = self.fuse(experts, drop)
        # no usable expert left (every one non-finite or dropped): no representation, a NaN row
        # (compensate gives the same answer; fuse alone would give the prior's mean)
        usable = torch.stack(list(self.present_after_drop(experts, drop).values()), dim=1).any(dim=1)
        z = torch.where(usable[:, None], z, torch.full_like(z, float("nan")))
        self.last_nonfinite = experts.nonfinite
        return (z, experts.nonfinite) if return_info else z

    # --- reconstruction -------------------------------------------------------------------
    #: modalities whose reconstruction error is scored for detection (ablations may have fewer)
    detectable: tuple[str, ...] = DROPPABLE

    def decode_experts(self, experts: Experts, drop=()) -> dict:
        """Raw decoder outputs from one encoder pass. Subclasses implement."""
        raise NotImplementedError  # pragma: no cover

    def reconstruct_from_experts(self, experts: Experts, robot_mask: torch.Tensor, drop=()) -> dict[str, torch.Tensor]:
        """rgb (B,3,H,W), depth (B,1,H,W) (robot-mask region from the masked head, the rest from the
        full head) and force (B,32,3), decoded from an existing encoder pass: no encoder reruns."""
        out = self.decode_experts(experts, check_drop(drop))
        return {
            "rgb": compose_masked(out["rgb"], robot_mask),
            "depth": compose_masked(out["depth"], robot_mask),
            "force": out["force"],
        }

    def reconstruct(self, batch: Mapping[str, torch.Tensor], robot_mask: torch.Tensor, drop=()) -> dict[str, torch.Tensor]:
        drop = check_drop(drop)
        keys = self.observation_keys(drop)
        self.check_batch(batch, keys)
        return self.reconstruct_from_experts(self.encode_experts(batch, keys), robot_mask, drop)
