"""The non-paper detection scores' standardisation (every ``detection.score`` but ``fused``): per
modality and feature, ``log(feature)`` centred and scaled by statistics of clean *training* samples
(median and 1.4826·MAD, or with ``ScoreRecipe.scale="tail"`` the clean tail scale), the recipe's
terms (two-sided ones by their absolute value) combined by their max, and each modality's score
divided by its clean 0.99-quantile (:meth:`FeatureStandardization.fit_score_scale`).

:class:`FeatureStandardization` is the part of :class:`~zoo.models.detection.thresholds.ThresholdFitter`
that fits and applies it (a mixin: it reads the fitter's ``recipe``, ``modalities``, ``score_name``
and keeps ``feature_stats`` / ``score_scale``, both checkpointed as the fitter's extra state).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import torch
from torch import Tensor

from zoo.models.detection.metrics import quantile_threshold

__all__ = ["FeatureStandardization", "TAIL_Q", "TAIL_Z"]

INF = float("inf")
_LOG_FLOOR = 1e-12


def _robust_stats(v: Tensor) -> tuple[float, float]:
    """(median, 1.4826·MAD) of the finite values (MAD floored at 1e-6; NaN when none)."""
    v = v[torch.isfinite(v)].double()
    if not len(v):
        return float("nan"), float("nan")
    med = v.median()
    mad = (v - med).abs().median() * 1.4826
    return float(med), float(max(float(mad), 1e-6))


#: ``ScoreRecipe.scale="tail"``: a term's clean q-quantile deviation maps to this many σ units
#: (the Gaussian 99% one-sided point), so terms with heavy clean tails do not dominate the max
TAIL_Q, TAIL_Z = 0.99, 2.326


def _tail_stats(v: Tensor, two_sided: bool) -> tuple[float, float]:
    """(median, scale): the scale puts the clean ``TAIL_Q``-quantile deviation from the median
    (of |deviation| for a two-sided term) at ``TAIL_Z`` units (floored at 1e-6; NaN when none)."""
    v = v[torch.isfinite(v)].double()
    if not len(v):
        return float("nan"), float("nan")
    med = v.median()
    dev = (v - med).abs() if two_sided else (v - med)
    q = torch.quantile(dev, TAIL_Q) / TAIL_Z
    return float(med), float(max(float(q), 1e-6))


class FeatureStandardization:
    """Fitting and applying the standardised scores (a mixin of
    :class:`~zoo.models.detection.thresholds.ThresholdFitter`; see the module docstring)."""

    def features_needed(self) -> dict[str, tuple[str, ...]]:
        return {m: self.recipe.features(m) for m in self.modalities}

    def fit_feature_stats(self, train_features: Mapping[str, Mapping[str, Tensor]]) -> None:
        """Median and 1.4826·MAD of the clean training log-features (a force feature of 3 dims is
        first averaged over them) — what the non-paper scores are standardised with; a recipe with
        ``scale="tail"``: median and the clean tail scale of :func:`_tail_stats`."""
        stats = {}
        for m in self.modalities:
            fs = {}
            for f, two_sided in self.recipe.terms.get(m, ()):
                if m not in train_features or f not in train_features[m]:
                    warnings.warn(f"no clean training {m} feature {f!r}: the score stays unfitted", stacklevel=2)
                    continue
                v = self._log_feature(train_features[m][f])
                fs[f] = list(_tail_stats(v, two_sided) if self.recipe.scale == "tail" else _robust_stats(v))
            stats[m] = fs
        self.feature_stats = stats

    @staticmethod
    def _log_feature(v: Tensor) -> Tensor:
        v = torch.as_tensor(v).float()
        if v.dim() > 1:
            v = v.mean(dim=1)
        v = torch.nan_to_num(v, nan=INF, posinf=INF, neginf=-INF)
        return torch.log(v.clamp_min(_LOG_FLOOR))

    def term_scores(self, features: Mapping[str, Mapping[str, Tensor]]) -> dict[str, Tensor]:
        """Per modality (B, T): the recipe's T terms of every non-paper score, each standardised (``|z|``
        when two-sided; +inf where the feature is non-finite) and divided by the modality's score scale,
        in the recipe's order. A modality's score is their max (:meth:`scores_from_features`)."""
        if self.recipe.legacy:
            raise ValueError(f"detection score {self.score_name!r} has no standardised terms")
        out = {}
        for m in self.modalities:
            if m not in features:
                continue
            parts = []
            for f, two_sided in self.recipe.terms[m]:
                if f not in self.feature_stats.get(m, {}):
                    raise RuntimeError(f"detection score {self.score_name!r}: the clean statistics of {m} feature "
                                       f"{f!r} are not fitted: fit them with ThresholdCallback")
                raw = torch.as_tensor(features[m][f]).float()
                raw = raw.mean(dim=1) if raw.dim() > 1 else raw
                bad = ~torch.isfinite(raw)
                med, scale = self.feature_stats[m][f]
                z = (self._log_feature(raw) - med) / scale
                z = z.abs() if two_sided else z
                parts.append(torch.where(bad, torch.full_like(z, INF), z))
            out[m] = torch.stack(parts, dim=1) / self.score_scale.get(m, 1.0)
        return out

    def scores_from_features(self, features: Mapping[str, Mapping[str, Tensor]]) -> dict[str, Tensor]:
        """Per-modality scores from :func:`~zoo.models.detection.scores.detection_features`: the
        errors themselves (``fused``; force (B,3)) or the standardised max over the recipe's
        terms (B,), +inf where the input is non-finite."""
        if self.recipe.legacy:
            return {m: torch.nan_to_num(features[m]["err"].float(), nan=INF, posinf=INF, neginf=-INF)
                    for m in self.modalities if m in features}
        return {m: t.max(dim=1).values for m, t in self.term_scores(features).items()}

    def fit_score_scale(self, train_features: Mapping[str, Mapping[str, Tensor]], q: float = 0.99) -> None:
        """Each modality's scale: the q-quantile of its clean *training* scores (floored at 1 σ), so
        that the max-over-modalities conformal rule is not ruled by the modality with the heaviest
        clean tail (call after :meth:`fit_feature_stats`)."""
        self.score_scale = {}
        scores = self.scores_from_features(train_features)
        for m, v in scores.items():
            t = quantile_threshold(v.float(), q)
            self.score_scale[m] = max(t, 1.0) if t == t else 1.0
