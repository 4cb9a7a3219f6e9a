"""A per-location memory of clean image cells: the ``novelty`` detection feature (``detection.score=novelty``).

The camera is fixed, so what may appear at an image location is what appeared there in clean
training frames. :class:`CellMemory` keeps, per image modality (rgb, depth), the
:data:`~zoo.models.detection.local.CELL` × ``CELL`` px cell means of ``N`` clean training frames
((N, C, 32, 32) for 128² images, stored as uint8: the inputs are [0, 1] images, and 1/255 is far
below the distances that matter). A sample's novelty map is, per cell, the Euclidean distance
(over channels) from its cell mean to the *nearest* stored cell at the same location — a
nearest-neighbour memory bank as in PatchCore (Roth et al., CVPR 2022), but on raw cells and per
location instead of on backbone features. The feature is the worst :data:`WINDOW` × ``WINDOW``-cell
window mean of that map (12 px: inside the smallest 15 px occluding box, wider than the single-cell
specular highlights and rare arm poses that make up the clean tail).

Why beside the per-location mean/std of :mod:`~zoo.models.detection.local`: a cell on the arm's path
is table in some frames and arm in others, so its clean std is large and a black box there is only a
few σ from the mean, yet black never appeared at that location. The nearest-neighbour distance
does not average the two modes. It reads the input alone (no decoding), so a corrupted modality
cannot raise another modality's score through the fused latent.

Measured on the paper-loss CCM's validation split (reports/cpu/experiments/2026-12-15-s9): rgb
occlusion AUROC 0.987 against 0.940 for ``local``, depth occlusion 0.995 against 0.963.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zoo.models.detection.local import CELL

__all__ = ["MEMORY_FEATURES", "WINDOW", "CellMemory", "cells"]

#: the window of cells the feature averages over (3 cells = 12 px)
WINDOW = 3
#: feature names this module computes
MEMORY_FEATURES = ("novelty",)
#: distances computed at once (cells × samples × memory), bounding the working set to ~64 MB
_CHUNK = 16 * 1024 * 1024


def cells(x: Tensor) -> Tensor:
    """(B, C, H/CELL, W/CELL) float32 cell means of a finite [0, 1] image batch (B, C, H, W)."""
    return F.avg_pool2d(x.float(), CELL)


class CellMemory(nn.Module):
    """Clean training cells per image modality (see the module docstring); checkpointed as extra
    state (uint8, (N, C, h, w) per modality). Fill with :meth:`add` over clean batches, then
    :meth:`finish`."""

    def __init__(self) -> None:
        super().__init__()
        self.memory: dict[str, Tensor] = {}
        self._parts: dict[str, list[Tensor]] = {}

    # --- fitting --------------------------------------------------------------------------
    def add(self, m: str, x: Tensor) -> None:
        """Add a clean batch ``x`` (B, C, H, W) of modality ``m`` (non-finite pixels count as 0)."""
        x = torch.nan_to_num(x.detach(), nan=0.0, posinf=0.0, neginf=0.0)
        self._parts.setdefault(m, []).append(_quantise(cells(x)).cpu())

    def finish(self) -> None:
        memory = {}
        for m, parts in self._parts.items():
            stored = torch.cat(parts)
            if len(stored) < 2:
                raise ValueError(f"cell memory of {m}: {len(stored)} clean training frame(s), need at least 2")
            memory[m] = stored
        self.memory, self._parts = memory, {}

    def fitted(self, m: str) -> bool:
        return m in self.memory

    # --- applying -------------------------------------------------------------------------
    def novelty_map(self, m: str, x: Tensor) -> Tensor:
        """(B, 1, h, w): per cell, the distance from ``x``'s cell mean to the nearest stored cell of
        modality ``m`` at the same location (``x`` (B, C, H, W), finite)."""
        if not self.fitted(m):
            raise RuntimeError(f"the cell memory of {m} is not fitted: fit the thresholds with "
                               "ThresholdCallback under a detection.score that reads novelty")
        memory = self.memory[m]
        q = cells(x)
        b, c, h, w = q.shape
        if tuple(memory.shape[1:]) != (c, h, w):
            raise ValueError(f"{m} cells {(c, h, w)} do not match the cell memory's {tuple(memory.shape[1:])}: "
                             "the images have another size than the training data")
        q = q.permute(2, 3, 0, 1).reshape(h * w, b, c)
        k = memory.to(q.device).permute(2, 3, 0, 1).reshape(h * w, -1, c)
        step = max(1, _CHUNK // max(1, b * k.shape[1]))
        nearest = torch.cat([torch.cdist(q[i:i + step], k[i:i + step].float() / 255.0).amin(dim=2)
                             for i in range(0, h * w, step)])  # (h*w, B)
        return nearest.T.reshape(b, 1, h, w)

    def novelty(self, m: str, x: Tensor) -> Tensor:
        """(B,) the worst :data:`WINDOW` × ``WINDOW``-cell window mean of :meth:`novelty_map`."""
        return F.avg_pool2d(self.novelty_map(m, x), WINDOW, stride=1).flatten(1).amax(dim=1)

    # --- checkpointing --------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        return {m: v.cpu() for m, v in self.memory.items()}

    def set_extra_state(self, state) -> None:
        self.memory = {m: torch.as_tensor(v).to(torch.uint8) for m, v in dict(state or {}).items()}

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        state_dict.setdefault(prefix + "_extra_state", {})  # a checkpoint from before the memory: none fitted
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)


def _quantise(v: Tensor) -> Tensor:
    return (v.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)
