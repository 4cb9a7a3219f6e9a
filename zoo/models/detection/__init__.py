"""Detect → Reject: OOD detection of corrupted sensors (paper, "Out-Of-Distribution Detection").

* :mod:`~zoo.models.detection.scores` — what is scored (``detection.score=``): the paper's
  fused-z reconstruction errors (``fused``), crossmodal leave-one-out errors, robot-mask and SSIM
  errors, two-sided terms (:data:`SCORES`), and :func:`reconstruction_errors`;
* :mod:`~zoo.models.detection.thresholds` — :class:`ThresholdFitter` (roc / quantile / conformal
  thresholds, the decision rule), with :mod:`~zoo.models.detection.standardize` (the non-paper
  scores' clean-feature standardisation) and :mod:`~zoo.models.detection.result` (:class:`Detection`);
* :mod:`~zoo.models.detection.metrics` — threshold rules and AUROC (rank, episode bootstrap);
* :mod:`~zoo.models.detection.callback` — :class:`ThresholdCallback`, :func:`resolve_kinds`.
"""

from zoo.models.detection.callback import ThresholdCallback, resolve_kinds
from zoo.models.detection.metrics import (
    bootstrap_auroc,
    conformal_min_samples,
    conformal_threshold,
    episode_subsample,
    quantile_threshold,
    rank_auroc,
    rank_transform,
    youden_threshold,
)
from zoo.models.detection.scores import (
    DEFAULT_SCORE,
    FEATURES,
    FORCE_RECON_DIMS,
    SCORES,
    ReconstructionErrors,
    check_score,
    detection_features,
    reconstruction_errors,
)
from zoo.models.detection.thresholds import (
    FORCE_VOTES,
    MODES,
    SPLITS,
    Detection,
    ScoreMismatch,
    ThresholdFitter,
    detection_auroc,
)

_youden_threshold = youden_threshold  # the old private name
_quantile = quantile_threshold

__all__ = [
    "Detection", "ReconstructionErrors", "reconstruction_errors", "ThresholdFitter", "ThresholdCallback",
    "detection_auroc", "FORCE_RECON_DIMS", "FORCE_VOTES", "MODES", "SPLITS", "SCORES", "DEFAULT_SCORE", "FEATURES",
    "ScoreMismatch", "check_score", "detection_features", "resolve_kinds", "rank_auroc", "rank_transform",
    "youden_threshold", "quantile_threshold", "conformal_threshold", "conformal_min_samples", "bootstrap_auroc",
    "episode_subsample",
]
