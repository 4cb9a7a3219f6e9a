"""Sensor normalisation fitted on the training split, kept in buffers so checkpoints carry it.

Raw sensor tensors (what the environment and the HDF5 files hold) map to the batch contract
(:mod:`zoo.datamodules.contract`):

=========  =========================  ==================================================
key        raw                        normalised
=========  =========================  ==================================================
rgb        (B,3,H,W) uint8            per-channel min–max to [0, 1]
depth      (B,1,H,W) metres           min–max to [0, 1]
force      (B,32,6) N, N·m            clipped to the 3rd–97th percentile per dim, to [0, 1]
proprio    (B,13) pos, quat, v, ω     position and linear velocity (B,6), z-scored
=========  =========================  ==================================================

Non-finite raw values (NaN or ±Inf) come out as NaN — never clipped into range — so a broken
sensor stays visible to detection instead of looking like a saturated reading.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import nn

from zoo.datamodules.contract import FORCE_DIMS, PROPRIO_DIM

#: Columns of the raw 13-d proprio kept in the contract's 6-d proprio: position and linear velocity.
PROPRIO_COLUMNS = (0, 1, 2, 7, 8, 9)
FORCE_PERCENTILES = (3.0, 97.0)

_BUFFER_SHAPES = {
    "rgb_min": (3,),
    "rgb_max": (3,),
    "depth_min": (1,),
    "depth_max": (1,),
    "force_lo": (FORCE_DIMS,),
    "force_hi": (FORCE_DIMS,),
    "proprio_mean": (PROPRIO_DIM,),
    "proprio_std": (PROPRIO_DIM,),
}


def _nan_if_not_finite(x: torch.Tensor) -> torch.Tensor:
    return torch.where(torch.isfinite(x), x, torch.full_like(x, float("nan")))


def _min_max(x: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    # clamp keeps NaN as NaN
    return ((x - lo) / (hi - lo).clamp_min(1e-6)).clamp(0.0, 1.0)


class SensorNormalizer(nn.Module):
    """Training-split statistics as buffers (NaN until fitted); ``forward`` normalises raw sensors."""

    def __init__(self) -> None:
        super().__init__()
        for name, shape in _BUFFER_SHAPES.items():
            self.register_buffer(name, torch.full(shape, float("nan")))

    @property
    def fitted(self) -> bool:
        return all(bool(torch.isfinite(getattr(self, n)).all()) for n in _BUFFER_SHAPES)

    @torch.no_grad()
    def set_stats(self, stats: Mapping[str, np.ndarray | torch.Tensor]) -> SensorNormalizer:
        """Load statistics (the keys of :meth:`stats`)."""
        for name, shape in _BUFFER_SHAPES.items():
            value = torch.as_tensor(np.asarray(stats[name]), dtype=torch.float32).reshape(shape)
            if not torch.isfinite(value).all():
                raise ValueError(f"normalisation statistic {name!r} is not finite: {value.tolist()}")
            getattr(self, name).copy_(value)
        return self

    def stats(self) -> dict[str, list[float]]:
        """The statistics as plain lists (JSON-serialisable)."""
        return {n: getattr(self, n).tolist() for n in _BUFFER_SHAPES}

    def _require_fitted(self) -> None:
        if not self.fitted:
            raise RuntimeError("SensorNormalizer has no statistics: fit it on a training split first")

    def rgb(self, raw: torch.Tensor) -> torch.Tensor:
        """(B,3,H,W) uint8 or float in [0,255] -> (B,3,H,W) float32 in [0,1]."""
        x = _nan_if_not_finite(raw.float())
        return _min_max(x, self.rgb_min.view(1, 3, 1, 1), self.rgb_max.view(1, 3, 1, 1))

    def depth(self, raw: torch.Tensor) -> torch.Tensor:
        """(B,1,H,W) metres -> (B,1,H,W) float32 in [0,1]."""
        x = _nan_if_not_finite(raw.float())
        return _min_max(x, self.depth_min.view(1, 1, 1, 1), self.depth_max.view(1, 1, 1, 1))

    def force(self, raw: torch.Tensor) -> torch.Tensor:
        """(B,32,6) N and N·m -> (B,32,6) float32 in [0,1] (0 = the 3rd percentile)."""
        x = _nan_if_not_finite(raw.float())
        return _min_max(x, self.force_lo, self.force_hi)

    def proprio(self, raw: torch.Tensor) -> torch.Tensor:
        """(B,13) raw proprio -> (B,6) z-scored position and linear velocity."""
        x = _nan_if_not_finite(raw.float())[:, list(PROPRIO_COLUMNS)]
        return (x - self.proprio_mean) / self.proprio_std.clamp_min(1e-6)

    def position(self, raw_xyz: torch.Tensor) -> torch.Tensor:
        """(B,3) end-effector position in metres -> normalised like ``proprio[:, :3]``."""
        x = _nan_if_not_finite(raw_xyz.float())
        return (x - self.proprio_mean[:3]) / self.proprio_std[:3].clamp_min(1e-6)

    def forward(self, raw: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Normalise the raw modalities present in ``raw`` (rgb, depth, force, proprio)."""
        self._require_fitted()
        return {key: getattr(self, key)(raw[key]) for key in ("rgb", "depth", "force", "proprio") if key in raw}
