"""A per-location memory of clean image cells: the ``novelty`` detection feature (``detection.score=novelty``).

The camera is fixed, so what may appear at an image location is what appeared there in clean
training frames. :class:`CellMemory` keeps, per image modality (rgb, depth), the
:data:`~zoo.models.detection.local.CELL` × ``CELL`` px cell means of ``N`` clean training frames
(stored as uint8, each cell's distinct values only: the inputs are [0, 1] images, and 1/255 is far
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
#: distances computed at once (cells × samples × memory): ~1 MB, cache-sized (larger chunks ran 1.4–6×
#: slower per frame here)
_CHUNK = 256 * 1024


def cells(x: Tensor) -> Tensor:
    """(B, C, H/CELL, W/CELL) float32 cell means of a finite [0, 1] image batch (B, C, H, W)."""
    return F.avg_pool2d(x.float(), CELL)


class CellMemory(nn.Module):
    """Clean training cells per image modality (see the module docstring); checkpointed as extra
    state ``{"distinct": {modality: (K, C, h, w) uint8}}``: each cell's distinct values, padded. Fill with
    :meth:`add` over clean batches, then :meth:`finish`."""

    def __init__(self) -> None:
        super().__init__()
        self.memory: dict[str, Tensor] = {}
        self._parts: dict[str, list[Tensor]] = {}
        self._float: dict[str, Tensor] = {}  # the memory as float, per modality (see _keys)

    # --- fitting --------------------------------------------------------------------------
    def add(self, m: str, x: Tensor) -> None:
        """Add a clean batch ``x`` (B, C, H, W) of modality ``m`` (non-finite pixels count as 0)."""
        x = torch.nan_to_num(x.detach(), nan=0.0, posinf=0.0, neginf=0.0)
        self._parts.setdefault(m, []).append(_quantise(cells(x)).cpu())

    def finish(self) -> None:
        """Keep, per cell, only the distinct stored values (exact: duplicates cannot change a nearest
        distance), padded to the busiest cell's count by repeating one of them — on the paper-loss
        CCM's data 4096 frames keep at most 452 rgb / 195 depth values per cell."""
        memory = {}
        for m, parts in self._parts.items():
            stored = torch.cat(parts)
            if len(stored) < 2:
                raise ValueError(f"cell memory of {m}: {len(stored)} clean training frame(s), need at least 2")
            memory[m] = _distinct_per_cell(stored)
        self.memory, self._parts, self._float = memory, {}, {}

    def fitted(self, m: str) -> bool:
        return m in self.memory

    # --- applying -------------------------------------------------------------------------
    def novelty_map(self, m: str, x: Tensor) -> Tensor:
        """(B, 1, h, w): per cell, the distance from ``x``'s cell mean to the nearest stored cell of
        modality ``m`` at the same location (``x`` (B, C, H, W), finite)."""
        if not self.fitted(m):
            raise RuntimeError(f"the cell memory of {m} is not fitted: fit the thresholds with "
                               "ThresholdCallback under a detection.score that reads novelty")
        q = cells(x)
        b, c, h, w = q.shape
        if tuple(self.memory[m].shape[1:]) != (c, h, w):
            raise ValueError(f"{m} cells {(c, h, w)} do not match the cell memory's "
                             f"{tuple(self.memory[m].shape[1:])}: the images have another size than the training data")
        keys = self._keys(m, q.device)  # (C, h*w, 1, K)
        q = q.permute(1, 2, 3, 0).reshape(c, h * w, b, 1)
        step = max(1, _CHUNK // max(1, b * keys.shape[-1]))
        parts = []
        for i in range(0, h * w, step):  # exact differences, one channel at a time (no |q|² − 2q·k + |k|²,
            d2 = (q[0, i:i + step] - keys[0, i:i + step]).square_()  # which loses the small distances)
            for ch in range(1, c):
                d2 += (q[ch, i:i + step] - keys[ch, i:i + step]).square_()
            parts.append(d2.amin(dim=2))
        nearest = torch.cat(parts).sqrt()  # (h*w, B)
        return nearest.T.reshape(b, 1, h, w)

    def _keys(self, m: str, device) -> Tensor:
        """The stored cells of ``m`` as float (C, h*w, 1, K) on ``device``, converted once."""
        cached = self._float.get(m)
        if cached is None or cached.device != torch.device(device):
            stored = self.memory[m]
            k, c, h, w = stored.shape
            cached = (stored.to(device).float() / 255.0).permute(1, 2, 3, 0).reshape(c, h * w, 1, k).contiguous()
            self._float[m] = cached
        return cached

    def novelty(self, m: str, x: Tensor) -> Tensor:
        """(B,) the worst :data:`WINDOW` × ``WINDOW``-cell window mean of :meth:`novelty_map`."""
        return F.avg_pool2d(self.novelty_map(m, x), WINDOW, stride=1).flatten(1).amax(dim=1)

    # --- checkpointing --------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        return {"distinct": {m: v.cpu() for m, v in self.memory.items()}}

    def set_extra_state(self, state) -> None:
        state = dict(state or {})
        if "distinct" in state:  # stored by finish(): each cell's distinct values already
            memory = {m: torch.as_tensor(v).to(torch.uint8) for m, v in dict(state["distinct"]).items()}
        else:  # {modality: every stored frame} (the first checkpoints of this class): deduplicated once, exact
            memory = {m: _distinct_per_cell(torch.as_tensor(v).to(torch.uint8)) for m, v in state.items()}
        self.memory, self._float = memory, {}

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        state_dict.setdefault(prefix + "_extra_state", {})  # a checkpoint from before the memory: none fitted
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)


def _distinct_per_cell(stored: Tensor) -> Tensor:
    """(K, C, h, w) uint8: each cell's distinct values among ``stored`` (N, C, h, w), K the largest
    count, shorter cells padded with their first value."""
    n, c, h, w = stored.shape
    per_cell = stored.permute(2, 3, 0, 1).reshape(h * w, n, c)
    distinct = [torch.unique(v, dim=0) for v in per_cell]
    k = max(len(d) for d in distinct)
    out = torch.stack([torch.cat([d, d[:1].expand(k - len(d), c)]) for d in distinct])  # (h*w, K, C)
    return out.reshape(h, w, k, c).permute(2, 3, 0, 1).contiguous()


def _quantise(v: Tensor) -> Tensor:
    return (v.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)
