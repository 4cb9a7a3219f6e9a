"""Per-location clean statistics of the images: the ``local_*`` detection features (``detection.score=local``).

The camera is fixed, so every image location has its own clean behaviour: background pixels never
change, pixels on the arm's path change with the pose, the decoder blurs the arm's edges. A fault is
unusual *for where it is*. :class:`LocalStatistics` keeps, per modality (rgb, depth), the mean and
standard deviation over clean *training* frames of three maps, each average-pooled to cells of
:data:`CELL` × :data:`CELL` px ((C, 32, 32) for 128² images):

==================  ===================================================================
``residual``        x − x̂, the input minus its fused-z reconstruction (C channels)
``error``           the channel-mean squared error (x − x̂)² (1 channel)
``input``           x itself (C channels): no decoding, how the sensor itself looks there
==================  ===================================================================

A sample's map is standardised per cell and channel (z = (map − mean) / std) and the feature is the
worst :data:`WINDOW` × :data:`WINDOW`-cell window (8 px, stride one cell) of the window-mean z:
two-sided (``max`` of the windows of z and of −z) for ``residual`` and ``input``, one-sided for
``error``. An occluding box darkens or brightens a whole window against what that window usually
shows; a lighting or colour change moves the input everywhere; a rotation misplaces the arm. The
features are ``local_residual``, ``local_error`` and ``local_input``
(:func:`zoo.models.detection.scores.detection_features`).

Measured on the paper-loss CCM (reports/cpu/experiments/2026-12-15-s5): on the validation split
the worst 8 px window of these standardised maps separated rgb occlusion at AUROC 0.976 against
0.95 for the unstandardised worst 16 px window (``patch``), and depth occlusion at 0.973 against
0.85.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["CELL", "WINDOW", "MAPS", "LOCAL_FEATURES", "LocalStatistics", "local_maps"]

#: pooling cell (px) and the window of cells a feature averages over (8 px: about half the smallest box fault)
CELL, WINDOW = 4, 2
#: the maps kept per image modality
MAPS = ("residual", "error", "input")
#: feature name -> (map, two-sided)
LOCAL_FEATURES = {"local_residual": ("residual", True), "local_error": ("error", False),
                  "local_input": ("input", True)}
_MIN_STD = 1e-3  # a cell that never changes on clean data (static background) still has a finite z


def local_maps(x: Tensor, recon: Tensor) -> dict[str, Tensor]:
    """Cell-pooled maps of an image batch ``x`` (B,C,H,W) (finite) and its reconstruction:
    residual (B,C,H/CELL,W/CELL), error (B,1,…), input (B,C,…), float32."""
    x, recon = x.float(), recon.float()
    d = x - recon
    return {"residual": F.avg_pool2d(d, CELL), "error": F.avg_pool2d((d * d).mean(dim=1, keepdim=True), CELL),
            "input": F.avg_pool2d(x, CELL)}


def _worst_window(z: Tensor) -> Tensor:
    """(B,) the largest WINDOW×WINDOW-cell window mean of ``z`` (B,C,h,w), over channels too."""
    return F.avg_pool2d(z, WINDOW, stride=1).flatten(1).amax(dim=1)


class LocalStatistics(nn.Module):
    """Per-cell clean mean / std of :data:`MAPS` per image modality (see the module docstring).

    Fitted by accumulation (:meth:`accumulate` over clean training batches, then :meth:`finish`);
    checkpointed as extra state (the maps' shapes follow the data, so they are not fixed buffers).
    """

    def __init__(self) -> None:
        super().__init__()
        self.stats: dict[str, dict[str, tuple[Tensor, Tensor]]] = {}
        self._sums: dict[str, dict[str, list]] = {}

    # --- fitting --------------------------------------------------------------------------
    def accumulate(self, maps: Mapping[str, Mapping[str, Tensor]]) -> None:
        """Add a batch of clean maps ``{m: local_maps(...)}`` (float64 sums of x and x²)."""
        for m, mm in maps.items():
            acc = self._sums.setdefault(m, {})
            for name, v in mm.items():
                v = v.detach().double().cpu()
                s = acc.setdefault(name, [0, torch.zeros(v.shape[1:], dtype=torch.float64),
                                          torch.zeros(v.shape[1:], dtype=torch.float64)])
                s[0] += v.shape[0]
                s[1] += v.sum(dim=0)
                s[2] += (v * v).sum(dim=0)

    def finish(self) -> None:
        """Turn the accumulated sums into (mean, std) per map (std floored at 1e-3)."""
        stats = {}
        for m, acc in self._sums.items():
            stats[m] = {}
            for name, (n, s, ss) in acc.items():
                if n < 2:
                    raise ValueError(f"local statistics of {m} {name}: {n} clean training frame(s), need at least 2")
                mean = s / n
                var = (ss / n - mean * mean).clamp_min(0.0) * n / (n - 1)
                stats[m][name] = (mean.float(), var.sqrt().float().clamp_min(_MIN_STD))
        self.stats, self._sums = stats, {}

    def fitted(self, m: str) -> bool:
        return all(name in self.stats.get(m, {}) for name in MAPS)

    # --- applying -------------------------------------------------------------------------
    def features(self, m: str, maps: Mapping[str, Tensor], wanted) -> dict[str, Tensor]:
        """``{feature: (B,)}`` for the ``wanted`` local features of modality ``m``'s ``maps``."""
        if not self.fitted(m):
            raise RuntimeError(f"the local statistics of {m} are not fitted: fit the thresholds with "
                               "ThresholdCallback under detection.score=local")
        out = {}
        for f in wanted:
            name, two_sided = LOCAL_FEATURES[f]
            mean, std = self.stats[m][name]
            v = maps[name]
            if v.shape[1:] != mean.shape:
                raise ValueError(f"{m} {name} map {tuple(v.shape[1:])} does not match the fitted "
                                 f"{tuple(mean.shape)}: the images have another size than the training data")
            z = (v - mean.to(v.device)) / std.to(v.device)
            out[f] = torch.maximum(_worst_window(z), _worst_window(-z)) if two_sided else _worst_window(z)
        return out

    # --- checkpointing --------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        return {m: {name: [mean.cpu(), std.cpu()] for name, (mean, std) in mm.items()} for m, mm in self.stats.items()}

    def set_extra_state(self, state) -> None:
        self.stats = {m: {name: (torch.as_tensor(v[0]).float(), torch.as_tensor(v[1]).float())
                          for name, v in dict(mm).items()} for m, mm in dict(state or {}).items()}

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        key = prefix + "_extra_state"
        state_dict.setdefault(key, {})  # a checkpoint from before the local statistics: none fitted
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)
