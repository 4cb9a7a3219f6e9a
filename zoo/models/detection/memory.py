"""Memories of clean training data: the ``novelty`` and ``pose`` detection features.

:class:`CleanMemory` keeps, from ``N`` clean training frames (strided across the episodes):

* **cells** (rgb, depth): the :data:`~zoo.models.detection.local.CELL` × ``CELL`` px cell means
  (uint8; each cell's distinct values only: the inputs are [0, 1] images, and 1/255 is far below
  the distances that matter). The camera is fixed, so what may appear at an image location is what
  appeared there in clean training frames. A sample's novelty map is, per cell, the Euclidean
  distance (over channels) from its cell mean to the *nearest* stored cell at the same location — a
  nearest-neighbour memory bank as in PatchCore (Roth et al., CVPR 2022), but on raw cells and per
  location instead of on backbone features. ``novelty`` is the worst :data:`WINDOW` × ``WINDOW``-cell
  window mean of that map (12 px: inside the smallest 15 px occluding box, wider than the
  single-cell specular highlights and rare arm poses that make up the clean tail).
* **readings** (force): every distinct 6-D F/T reading of the stored windows. Force's ``novelty``
  is the median over a window's 32 steps of each reading's (exact) distance to the nearest clean
  reading, searched in a k-d tree of the stored readings (:class:`scipy.spatial.cKDTree`):
  contact forces and torques move together (a torque is the lever arm times a force), so an offset,
  a drift or a gain error on the channels leaves the set of readings the task produces even where
  each channel alone stays in its clean range. The median: a fault that lasts the window, not one
  odd step (force's ``range`` and fused-z error see bursts).
* **pose frames** (rgb, depth): the end-effector position (``proprio[:3]``) with the frame's
  :data:`POSE_CELL` px cell means. ``pose`` compares an image with the :data:`POSE_NEIGHBOURS` stored
  frames whose end effector was nearest to where proprioception puts it now: per cell, the distance
  to the nearest of those frames' cells, then the worst :data:`POSE_WINDOW` × ``POSE_WINDOW``-cell
  window (16 px). A stale (stuck) frame is a perfectly clean image — every single-frame score
  passes it — but it shows the arm where proprioception says it is not. This is crossmodal
  consistency without a learned decoder: it cannot be fooled by a decoder that finds the fault easy.
* **pose texture** (rgb, depth): per :data:`POSE_CELL` px cell of each pose frame, the log of its
  high-frequency energy (the mean squared difference to a 3×3 box blur). ``texture`` compares a
  frame's cells with the same :data:`POSE_NEIGHBOURS` frames' (per cell, the smallest absolute log
  ratio, then the worst window): read noise, dead pixels, speckle and compression add energy where
  the clean frames of that pose have none, blur removes it where they have edges. A cell mean
  (``novelty``, ``pose``) averages such faults away, and an energy over the whole image (tried:
  ``detail``, reports/cpu/experiments/2026-12-15-s10) rejects a quarter of clean frames, because
  what is sharp in a frame depends on where the arm is.

The memory's features of a frame it stores are ≈ 0, so the clean statistics these features are
standardised with cannot come from the frames in it: the threshold fit keeps every
:data:`~zoo.models.detection.callback.MEMORY_HOLDOUT`-th training episode out of the memory and fits
the statistics on those episodes' frames (:func:`~zoo.models.detection.callback.memory_split`), which
relate to the memory as test frames do.

Why the cells beside the per-location mean/std of :mod:`~zoo.models.detection.local`: a cell on
the arm's path is table in some frames and arm in others, so its clean std is large and a black
box there is only a few σ from the mean, yet black never appeared at that location. The
nearest-neighbour distance does not average the two modes. Every memory feature reads the input
(and proprioception) alone, no decoding, so a corrupted modality cannot raise another modality's
score through the fused latent.

Measured on the paper-loss CCM (reports/cpu/experiments/2026-12-15-s9, -s10): validation rgb
occlusion AUROC 0.987 (``novelty``) against 0.940 for ``local``; on the test split, under
``detection.score=consistency``, stale frames rgb / depth 0.894 / 0.914 against 0.633 / 0.648 for
``local_novelty``, force bias / drift 0.997 / 0.997 against 0.511 / 0.730. Under
``consistency_texture`` (``texture`` added, reports/cpu/experiments/2026-12-15-s11), test rgb read
noise / dead pixels / JPEG / blur 1.000 / 1.000 / 1.000 / 1.000 against 0.949 / 0.939 / 0.970 / 0.971,
depth speckle 1.000 against 0.942.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zoo.models.detection.local import CELL

__all__ = ["MEMORY_FEATURES", "WINDOW", "POSE_CELL", "POSE_NEIGHBOURS", "POSE_WINDOW", "CleanMemory", "cells",
           "texture_cells"]

#: the window of cells novelty averages over (3 cells = 12 px)
WINDOW = 3
#: pose: the cell size (px; the arm of a stale frame is misplaced by far more), the stored frames
#: compared with (128 rather than 32: among more neighbours one more often shows the same hole
#: position and lighting; validation AUROC colour shift 0.988 vs 0.940, stale frames 0.967 vs 0.973),
#: and the window of cells (2 × 8 = 16 px)
POSE_CELL, POSE_NEIGHBOURS, POSE_WINDOW = 8, 128, 2
#: feature names this module computes
MEMORY_FEATURES = ("novelty", "pose", "texture")
#: the features read from the pose frames (stored by :meth:`CleanMemory.add_pose`)
POSE_FEATURES = ("pose", "texture")
#: texture cells are log energies quantised to uint8 over [_LOG_ENERGY_MIN, 0] (0.055 per level; a
#: blank cell's energy is clamped to e^_LOG_ENERGY_MIN ≈ 8e-7, far below 1/255² ≈ 1.5e-5)
_LOG_ENERGY_MIN = -14.0
#: distances computed at once (cells × samples × memory): ~1 MB, cache-sized (larger chunks ran 1.4–6×
#: slower per frame here)
_CHUNK = 256 * 1024
_POSITION = slice(0, 3)  # proprio's end-effector position


def cells(x: Tensor, size: int = CELL) -> Tensor:
    """(B, C, H/size, W/size) float32 cell means of a finite [0, 1] image batch (B, C, H, W)."""
    return F.avg_pool2d(x.float(), size)


def texture_cells(x: Tensor, size: int = POSE_CELL) -> Tensor:
    """(B, 1, H/size, W/size) float32: per cell, log of the mean squared difference of a finite image
    batch (B, C, H, W) to its 3×3 box blur (over channels and the cell's pixels), clamped to
    [_LOG_ENERGY_MIN, 0]."""
    x = x.float()
    blurred = F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), 3, stride=1)
    energy = F.avg_pool2d((x - blurred).square().mean(dim=1, keepdim=True), size)
    return energy.clamp_min(1e-30).log().clamp(_LOG_ENERGY_MIN, 0.0)


def _quantise_log(v: Tensor) -> Tensor:
    return ((v / _LOG_ENERGY_MIN).clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)


def _dequantise_log(v: Tensor) -> Tensor:
    return v.float() / 255.0 * _LOG_ENERGY_MIN


def _texture_key(m: str) -> str:
    return f"{m}_texture"


def _finite(x: Tensor) -> Tensor:
    return torch.nan_to_num(x.detach(), nan=0.0, posinf=0.0, neginf=0.0)


class CleanMemory(nn.Module):
    """Clean training cells, F/T readings and pose frames (see the module docstring); checkpointed
    as extra state ``{"distinct": {rgb|depth: (K, C, h, w) uint8, force: (K, 6) float32},
    "pose": {"position": (N, 3) float32, rgb|depth: (N, C, h', w') uint8, rgb_texture|depth_texture:
    (N, 1, h', w') uint8}}``. Fill with :meth:`add` (novelty) and :meth:`add_pose` over clean
    batches, then :meth:`finish`."""

    def __init__(self) -> None:
        super().__init__()
        self.memory: dict[str, Tensor] = {}
        self.pose_frames: dict[str, Tensor] = {}
        self._parts: dict[str, list[Tensor]] = {}
        self._pose_parts: dict[str, list[Tensor]] = {}
        self._float: dict[str, Tensor] = {}  # the memory as float, per modality (see _keys)
        self._trees: dict = {}  # {modality: scipy cKDTree}: force's stored readings as a k-d tree (see _reading_tree)

    # --- fitting --------------------------------------------------------------------------
    def add(self, m: str, x: Tensor) -> None:
        """Add a clean batch ``x`` of modality ``m``: an image (B, C, H, W) (non-finite pixels count
        as 0) or force (B, T, D) (non-finite readings are not stored)."""
        if x.dim() == 3:
            r = x.detach().float().reshape(-1, x.shape[-1])
            self._parts.setdefault(m, []).append(r[torch.isfinite(r).all(dim=1)].cpu())
        else:
            self._parts.setdefault(m, []).append(_quantise(cells(_finite(x))).cpu())

    def add_pose(self, proprio: Tensor, images: dict[str, Tensor]) -> None:
        """Add the pose frames (cell means and texture) of a clean batch: ``proprio`` (B, 6),
        ``images`` {m: (B, C, H, W)}."""
        self._pose_parts.setdefault("position", []).append(_finite(proprio[:, _POSITION]).float().cpu())
        for m, x in images.items():
            x = _finite(x)
            self._pose_parts.setdefault(m, []).append(_quantise(cells(x, POSE_CELL)).cpu())
            self._pose_parts.setdefault(_texture_key(m), []).append(_quantise_log(texture_cells(x)).cpu())

    def finish(self) -> None:
        """Keep only distinct stored values (exact: duplicates cannot change a nearest distance): per
        cell for images, padded to the busiest cell's count by repeating one of them (on the
        paper-loss CCM's data 4096 frames keep at most 452 rgb / 195 depth values per cell); whole
        readings for force (exact repeats only: there 76k of 79k stored readings were distinct)."""
        memory = {}
        for m, parts in self._parts.items():
            stored = torch.cat(parts)
            if len(stored) < 2:
                raise ValueError(f"clean memory of {m}: {len(stored)} clean training sample(s), need at least 2")
            memory[m] = torch.unique(stored, dim=0) if stored.dim() == 2 else _distinct_per_cell(stored)
        pose = {k: torch.cat(v) for k, v in self._pose_parts.items()}
        if pose and len(pose["position"]) < 2:
            raise ValueError(f"pose memory: {len(pose['position'])} clean training frame(s), need at least 2")
        self.memory, self.pose_frames = memory, pose
        self._parts, self._pose_parts, self._float, self._trees = {}, {}, {}, {}

    def fitted(self, m: str, feature: str = "novelty") -> bool:
        if feature == "texture":
            return _texture_key(m) in self.pose_frames
        return m in (self.pose_frames if feature == "pose" else self.memory)

    def require(self, m: str, feature: str) -> None:
        """RuntimeError (one line) unless ``feature`` of modality ``m`` is fitted."""
        if not self.fitted(m, feature):
            raise RuntimeError(f"the clean memory of {m} ({feature}) is not fitted: fit the thresholds with "
                               f"ThresholdCallback under a detection.score that reads {feature}")

    # --- applying -------------------------------------------------------------------------
    def novelty_map(self, m: str, x: Tensor) -> Tensor:
        """(B, 1, h, w): per cell, the distance from ``x``'s cell mean to the nearest stored cell of
        image modality ``m`` at the same location (``x`` (B, C, H, W), finite)."""
        self.require(m, "novelty")
        q = cells(x)
        b, c, h, w = q.shape
        if tuple(self.memory[m].shape[1:]) != (c, h, w):
            raise ValueError(f"{m} cells {(c, h, w)} do not match the clean memory's "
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

    def reading_novelty(self, m: str, x: Tensor) -> Tensor:
        """(B, T): each reading's distance to the nearest stored clean reading (``x`` (B, T, D), finite)."""
        self.require(m, "novelty")
        dims = self.memory[m].shape[-1]
        if x.shape[-1] != dims:
            raise ValueError(f"{m} readings have {x.shape[-1]} dims, the clean memory's {dims}")
        if not bool(torch.isfinite(x).all()):  # detection_features zeroes them and flags their samples first
            raise ValueError(f"{m} readings must be finite for the nearest-reading search")
        # a k-d tree, exact in float64. It replaced (session 21) a chunked float32 |q|² − 2q·k + |k|² product
        # over every stored reading, which was off by up to 2.3e-4 (15%) on clean distances of ~2e-3 and
        # ran far slower (bench/README.md, session 21)
        q = x.detach().double().reshape(-1, x.shape[-1]).cpu().numpy()
        nearest, _ = self._reading_tree(m).query(q, k=1)
        return torch.from_numpy(nearest).to(device=x.device, dtype=torch.float32).reshape(x.shape[:-1])

    def _reading_tree(self, m: str):
        """The stored readings of ``m`` (K, D) as a float64 :class:`scipy.spatial.cKDTree`, built once
        (~0.06 s for ~120k readings)."""
        tree = self._trees.get(m)
        if tree is None:
            from scipy.spatial import cKDTree  # scipy loads only where force novelty is read
            # sliding-midpoint splits (balanced_tree=False): queries far from every stored reading (a
            # noisy or dead sensor) ran 5–8× faster than with median splits (bench/README.md, session 21)
            tree = self._trees[m] = cKDTree(self.memory[m].double().cpu().numpy(), balanced_tree=False)
        return tree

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
        """(B,) images: the worst :data:`WINDOW` × ``WINDOW``-cell window mean of :meth:`novelty_map`;
        force (B, T, D): the median over steps of :meth:`reading_novelty`."""
        if x.dim() == 3:
            return self.reading_novelty(m, x).median(dim=1).values
        return F.avg_pool2d(self.novelty_map(m, x), WINDOW, stride=1).flatten(1).amax(dim=1)

    def pose_neighbours(self, proprio: Tensor) -> tuple[Tensor, Tensor]:
        """(B, k) indices of the stored pose frames nearest to ``proprio[:, :3]`` (B, 6), k =
        :data:`POSE_NEIGHBOURS` or fewer, and (B,) whether that position is finite. One search serves
        every pose feature and image modality of a batch (``neighbours=`` of :meth:`pose`, :meth:`texture`)."""
        position = self.pose_frames["position"].to(proprio.device)
        where = proprio[:, _POSITION].float()
        k = min(POSE_NEIGHBOURS, len(position))
        near = torch.cdist(_finite(where), position).topk(k, dim=1, largest=False).indices
        return near, torch.isfinite(where).all(dim=1)

    def _against_neighbours(self, key: str, q: Tensor, decode, proprio: Tensor, m: str, neighbours=None) -> Tensor:
        """(B,) the worst :data:`POSE_WINDOW`-cell window of the per-cell distance (over channels)
        from ``q`` (B, C, h, w) to the nearest of the pose neighbours' stored cells
        ``pose_frames[key]`` (N, C, h, w) uint8, brought to ``q``'s units by ``decode`` (after
        indexing: k frames per sample, not all N); 0 where the end-effector position is not finite.
        ``neighbours``: :meth:`pose_neighbours` of ``proprio`` if already searched."""
        if tuple(self.pose_frames[key].shape[1:]) != tuple(q.shape[1:]):
            raise ValueError(f"{m} pose cells {tuple(q.shape[1:])} do not match the clean memory's "
                             f"{tuple(self.pose_frames[key].shape[1:])}: the images have another size than the "
                             "training data")
        near, known = self.pose_neighbours(proprio) if neighbours is None else neighbours
        neighbours = decode(self.pose_frames[key].to(q.device)[near])  # (B, k, C, h, w)
        d = (q[:, None] - neighbours).square().sum(dim=2).sqrt().amin(dim=1, keepdim=True)  # (B, 1, h, w)
        worst = F.avg_pool2d(d, POSE_WINDOW, stride=1).flatten(1).amax(dim=1)
        # no end-effector position, no evidence against the image (0): detect() flags the proprioception itself
        return torch.where(known, worst, torch.zeros_like(worst))

    def pose(self, m: str, x: Tensor, proprio: Tensor, neighbours=None) -> Tensor:
        """(B,) the worst :data:`POSE_WINDOW`-cell window of the per-cell distance from image ``x``
        (B, C, H, W) (finite) to the nearest of the :data:`POSE_NEIGHBOURS` stored frames whose
        end-effector position is nearest to ``proprio[:, :3]`` (B, 6); 0 where that position is not
        finite (the image is then judged by its other terms alone)."""
        self.require(m, "pose")
        return self._against_neighbours(m, cells(x, POSE_CELL), lambda v: v.float() / 255.0, proprio, m, neighbours)

    def texture(self, m: str, x: Tensor, proprio: Tensor, neighbours=None) -> Tensor:
        """(B,) as :meth:`pose`, on :func:`texture_cells` (log high-frequency energy): the worst
        window of the per-cell smallest absolute log-energy ratio to the same neighbours' cells."""
        self.require(m, "texture")
        return self._against_neighbours(_texture_key(m), texture_cells(x), _dequantise_log, proprio, m, neighbours)

    # --- checkpointing --------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        return {"distinct": {m: v.cpu() for m, v in self.memory.items()},
                "pose": {k: v.cpu() for k, v in self.pose_frames.items()}}

    def set_extra_state(self, state) -> None:
        state = dict(state or {})
        if "distinct" in state:  # stored by finish(): distinct values already
            memory = {m: torch.as_tensor(v).to(torch.uint8 if torch.as_tensor(v).dim() == 4 else torch.float32)
                      for m, v in dict(state["distinct"]).items()}
        else:  # {modality: every stored frame} (the first checkpoints of this class): deduplicated once, exact
            memory = {m: _distinct_per_cell(torch.as_tensor(v).to(torch.uint8)) for m, v in state.items()}
        pose = {k: torch.as_tensor(v).to(torch.float32 if k == "position" else torch.uint8)
                for k, v in dict(state.get("pose") or {}).items()}
        self.memory, self.pose_frames, self._float, self._trees = memory, pose, {}, {}

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        state_dict.setdefault(prefix + "_extra_state", {})  # a checkpoint from before the memory: none fitted
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)


def _distinct_per_cell(stored: Tensor) -> Tensor:
    """(K, C, h, w) uint8: each cell's distinct values among ``stored`` (N, C, h, w), K the largest
    count, shorter cells padded with their first value."""
    n, c, h, w = stored.shape
    # one sort of (cell, value) keys instead of a row-wise unique per cell (1024 of them: ~30× slower):
    # a value's C bytes packed channel 0 highest, so each cell's values come out in the row order
    # torch.unique(dim=0) gives them
    shifts = torch.arange(8 * (c - 1), -1, -8, dtype=torch.int64)
    per_cell = stored.permute(2, 3, 0, 1).reshape(h * w, n, c).to(torch.int64)
    keys = ((per_cell << shifts).sum(dim=2) + (torch.arange(h * w)[:, None] << (8 * c))).flatten()
    distinct = torch.unique(keys)  # sorted: by cell, then by value
    cell = distinct >> (8 * c)
    values = ((distinct[:, None] >> shifts) & 255).to(torch.uint8)  # (D, C)
    counts = torch.bincount(cell, minlength=h * w)
    first = torch.cumsum(counts, 0) - counts  # each cell's first distinct value
    k = int(counts.max())
    out = values[first][:, None].expand(h * w, k, c).clone()  # shorter cells padded with their first value
    out[cell, torch.arange(len(distinct)) - first[cell]] = values
    return out.reshape(h, w, k, c).permute(2, 3, 0, 1).contiguous()


def _quantise(v: Tensor) -> Tensor:
    return (v.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)
