"""What detection decides for a batch: :class:`Detection` (per-modality scores and flags, the rejected
modality, unusable samples), returned by :meth:`zoo.models.detection.thresholds.ThresholdFitter.detect`
and importable from :mod:`zoo.models.detection.thresholds` as before."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from zoo.datamodules.contract import DROPPABLE

__all__ = ["Detection"]


@dataclass
class Detection:
    """Per-sample detection result for a batch of B samples.

    ``scores[m]`` (B,) float, higher = more anomalous (+inf for non-finite input);
    ``corrupted[m]`` (B,) bool; ``zscores[m]`` (B,) float: the normalised score that picks the
    rejected modality (the paper's score in roc/quantile mode: the z-score against clean training
    errors; otherwise the margin over the threshold in σ units); ``rejected`` (B,) long, index into
    ``DROPPABLE`` or −1; ``unusable`` (B,) bool: no usable modality at all — such a sample has no
    representation and must not be consumed as a number; ``proprio_nonfinite`` (B,) bool: the
    proprioception held NaN/Inf (it is never rejected: it is no sensor that can be compensated,
    but its expert is left out of the fusion), all False when proprio was not given.
    """

    scores: dict[str, Tensor]
    corrupted: dict[str, Tensor]
    rejected: Tensor
    unusable: Tensor
    zscores: dict[str, Tensor] = field(default_factory=dict)
    proprio_nonfinite: Tensor | None = None
    score: str = "fused"

    def __post_init__(self) -> None:
        if self.proprio_nonfinite is None:
            self.proprio_nonfinite = torch.zeros_like(self.unusable, dtype=torch.bool)

    def rejected_names(self) -> list[str | None]:
        """The rejected modality's name per sample (None where nothing is rejected)."""
        return [DROPPABLE[i] if i >= 0 else None for i in self.rejected.tolist()]
