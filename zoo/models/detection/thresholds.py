"""Detect → Reject: the per-modality thresholds and the decision rule.

:class:`ThresholdFitter` — an ``nn.Module`` (anomalib post-processor style) whose buffers,
NaN-initialised so they travel in (and are restored from) a checkpoint, hold each threshold and
each modality's clean *training* error mean/std; its extra state (also checkpointed) records the
score choice (:data:`zoo.models.detection.scores.SCORES`), the threshold mode, α and the robust
feature statistics the non-paper scores are standardised with. :meth:`ThresholdFitter.detect`
turns scores into a :class:`Detection`.

Threshold modes (:data:`MODES`):

* ``roc`` — per modality, Youden's J = TPR − FPR on clean (0) vs corrupted (1) validation scores;
* ``quantile`` — label-free: the q-quantile of clean validation scores;
* ``conformal`` — a false-alarm bound: with ``split="max"`` (default) one threshold T on the
  *normalised* scores, the ⌈(n+1)(1−α)⌉-th order statistic of the per-sample maximum over the
  modalities of n clean calibration samples, so P(any modality flagged on a clean sample) ≤ α
  for samples exchangeable with the calibration set; ``split="bonferroni"``: per modality at
  α/k (k modalities detected), the same bound by the union bound.

Decision rules (see :meth:`ThresholdFitter.detect`):

* ``fused`` (the paper's errors) in roc/quantile mode, unchanged: rgb/depth are corrupted when
  error > threshold; force when ≥ 2 of its 3 dims exceed their per-dim thresholds (score: the
  2nd largest of the ratios error_d / threshold_d); z-score = (error − train mean) / train std
  (force: mean of the per-dim z-scores) picks among flagged modalities.
* every other score (and any score in conformal mode): one scalar in σ units per modality,
  corrupted when it exceeds the modality's threshold; the rejected modality is the flagged one
  with the largest *margin* (score − threshold, in σ units: comparable across modalities). In
  conformal mode ``fused`` is scored by its z-scores.
* ties and several non-finite modalities: first in ``DROPPABLE`` order; −1 when none is flagged.

Where: the fitter, its fitting modes and the decision rule here; :class:`Detection` in
:mod:`zoo.models.detection.result`; the non-paper scores' standardisation (clean training feature
statistics, the score scale) in :mod:`zoo.models.detection.standardize`, a mixin of the fitter.
Every name is importable from here as before.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping

import torch
from torch import Tensor, nn

from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ConfigError
from zoo.models.detection.local import LOCAL_FEATURES, LocalStatistics
from zoo.models.detection.memory import MEMORY_FEATURES, CleanMemory
from zoo.models.detection.metrics import (
    conformal_threshold,
    quantile_threshold,
    rank_auroc,
    youden_threshold,
)
from zoo.models.detection.result import Detection
from zoo.models.detection.scores import FORCE_RECON_DIMS, SCORES, check_score
from zoo.models.detection.standardize import (  # TAIL_Q … _tail_stats re-exported; home: standardize.py
    INF,
    TAIL_Q,  # noqa: F401
    TAIL_Z,  # noqa: F401
    FeatureStandardization,
    _robust_stats,  # noqa: F401
    _tail_stats,  # noqa: F401
)

__all__ = ["Detection", "ThresholdFitter", "detection_auroc", "MODES", "SPLITS", "FORCE_VOTES", "ScoreMismatch"]

#: Number of force dims that must exceed their thresholds for force to count as corrupted (fused).
FORCE_VOTES = 2
#: Threshold-fitting modes of :class:`ThresholdCallback`.
MODES = ("roc", "quantile", "conformal")
#: How conformal mode shares α among the modalities.
SPLITS = ("max", "bonferroni")
_WIDTH = {"rgb": 1, "depth": 1, "force": FORCE_RECON_DIMS}


class ScoreMismatch(ConfigError):
    """Thresholds fitted under one ``detection.score`` used under another."""


# --- helpers -----------------------------------------------------------------------------------
def _as_columns(m: str, err: Tensor, width: int | None = None) -> Tensor:
    """(N,) or (N,3) → (N, width) float, NaN → +inf."""
    width = _WIDTH[m] if width is None else width
    err = torch.as_tensor(err).detach().float()
    err = err.reshape(-1, width) if err.numel() else err.reshape(0, width)
    return torch.nan_to_num(err, nan=INF, posinf=INF, neginf=-INF)


# --- the fitter --------------------------------------------------------------------------------
class ThresholdFitter(FeatureStandardization, nn.Module):
    """Per-modality OOD thresholds and clean-training error statistics, in NaN-initialised buffers.

    Buffers (all float32): ``threshold_rgb`` (1,), ``threshold_depth`` (1,), ``threshold_force``
    (3,) (Fx, Fy, Fz; a scalar score's threshold repeated); ``mean_<m>`` / ``std_<m>`` of the same
    shapes (clean training errors). Extra state: ``score``, ``mode``, ``alpha``, ``split`` and
    ``feature_stats`` ({m: {feature: [median, scale]}}, clean training log-features); submodule
    ``local`` (:class:`~zoo.models.detection.local.LocalStatistics`, per-location image statistics)
    and ``memory`` (:class:`~zoo.models.detection.memory.CleanMemory`: clean training image cells per
    location, F/T readings and pose frames).
    ``modalities``: the ones the model detects (CCM No Force: rgb, depth); "fitted" means fitted
    for those. A checkpoint from before the score choice loads as ``score="fused"``.
    """

    def __init__(self, quantile: float = 0.99, modalities: Iterable[str] = DROPPABLE,
                 score: str = "fused") -> None:
        super().__init__()
        self.quantile = float(quantile)
        self.modalities = tuple(m for m in DROPPABLE if m in tuple(modalities))
        self.score_name = check_score(score)
        self.mode: str | None = None
        self.alpha: float | None = None
        self.split: str | None = None
        self.feature_stats: dict[str, dict[str, list[float]]] = {}
        #: per modality: the 0.99-quantile of the clean training score (standardised scores are
        #: divided by it, so that every modality's clean tail sits at 1: comparable across modalities)
        self.score_scale: dict[str, float] = {}
        #: per-location clean image statistics (the ``local_*`` features; fitted only when the recipe uses them)
        self.local = LocalStatistics()
        #: clean training cells, readings and pose frames (``novelty`` / ``pose``; filled only when the recipe uses them)
        self.memory = CleanMemory()
        for m in DROPPABLE:
            for prefix in ("threshold", "mean", "std"):
                self.register_buffer(f"{prefix}_{m}", torch.full((_WIDTH[m],), float("nan")))

    # checkpointed extra state
    def get_extra_state(self) -> dict:
        return {"score": self.score_name, "mode": self.mode, "alpha": self.alpha, "split": self.split,
                "feature_stats": {m: {f: [float(a), float(b)] for f, (a, b) in fs.items()}
                                  for m, fs in self.feature_stats.items()},
                "score_scale": {m: float(v) for m, v in self.score_scale.items()}}

    def set_extra_state(self, state) -> None:
        state = dict(state or {})
        self.score_name = check_score(str(state.get("score") or "fused"))
        self.mode = state.get("mode")
        self.alpha = None if state.get("alpha") is None else float(state["alpha"])
        self.split = state.get("split")
        self.feature_stats = {m: {f: [float(v[0]), float(v[1])] for f, v in fs.items()}
                              for m, fs in dict(state.get("feature_stats") or {}).items()}
        self.score_scale = {m: float(v) for m, v in dict(state.get("score_scale") or {}).items()}

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        key = prefix + "_extra_state"
        if key not in state_dict:  # a checkpoint from before the score choice: the paper's score
            state_dict[key] = {"score": "fused", "mode": None, "alpha": None, "split": None, "feature_stats": {}}
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    @property
    def recipe(self):
        return SCORES[self.score_name]

    @property
    def legacy(self) -> bool:
        """The paper's rule: raw errors, force per dim with the 2-of-3 vote."""
        return self.recipe.legacy and self.mode != "conformal"

    def check_score(self, score: str | None) -> None:
        """ScoreMismatch (one line, naming both) when ``score`` is not the one fitted."""
        if score is not None and str(score) != self.score_name:
            check_score(str(score))
            raise ScoreMismatch(
                f"detection thresholds were fitted under detection.score={self.score_name}, not {score}: refit them "
                f"under {score} (ThresholdCallback(score={score!r}), zoo.reproduce.refit_thresholds) or use "
                f"detection.score={self.score_name}")

    # buffers by name
    def threshold(self, m: str) -> Tensor:
        return getattr(self, f"threshold_{m}")

    def _set(self, prefix: str, m: str, values) -> None:
        buf = getattr(self, f"{prefix}_{m}")
        values = torch.as_tensor(values, dtype=buf.dtype).reshape(-1)
        if values.numel() == 1:
            values = values.expand(buf.numel())
        buf.copy_(values.reshape(buf.shape).to(buf.device))

    @property
    def thresholds_fitted(self) -> bool:
        return all(bool(torch.isfinite(self.threshold(m)).all()) for m in self.modalities)

    @property
    def stats_fitted(self) -> bool:
        ok = all(bool(torch.isfinite(getattr(self, f"{p}_{m}")).all())
                 for m in self.modalities for p in ("mean", "std"))
        if ok and not self.recipe.legacy:
            ok = all(f in self.feature_stats.get(m, {}) for m in self.modalities for f in self.recipe.features(m))
        if ok:  # the per-location statistics / cells the recipe's local_* / novelty features read
            ok = all(self.local.fitted(m) for m in self.local_modalities()) and \
                all(self.memory.fitted(m, f) for f in MEMORY_FEATURES for m in self.memory_modalities(f))
        return ok

    def local_modalities(self) -> tuple[str, ...]:
        """The detected modalities whose recipe terms read per-location statistics (``local_*``)."""
        return tuple(m for m in self.modalities if set(self.recipe.features(m)) & set(LOCAL_FEATURES))

    def memory_modalities(self, feature: str | None = None) -> tuple[str, ...]:
        """The detected modalities whose recipe terms read the clean memory (``feature``; None: any of
        :data:`~zoo.models.detection.memory.MEMORY_FEATURES`)."""
        wanted = set(MEMORY_FEATURES) if feature is None else {feature}
        return tuple(m for m in self.modalities if set(self.recipe.features(m)) & wanted)

    @property
    def fitted(self) -> bool:
        """True when every threshold and every training statistic is finite."""
        return self.thresholds_fitted and self.stats_fitted

    def as_dict(self) -> dict[str, float]:
        """Flat ``{"threshold/rgb": …, "threshold/force_0": …, "mean/rgb": …}`` for logging."""
        out = {}
        for prefix in ("threshold", "mean", "std"):
            for m in self.modalities:
                vals = getattr(self, f"{prefix}_{m}").tolist()
                if len(vals) == 1 or not self.legacy and prefix == "threshold":
                    out[f"{prefix}/{m}"] = vals[0]
                else:
                    out.update({f"{prefix}/{m}_{d}": v for d, v in enumerate(vals)})
        if self.alpha is not None:
            out["alpha"] = self.alpha
        return out

    def _normalised(self, m: str, s: Tensor) -> Tensor:
        """Scores in σ units: the paper's errors by their training mean/std (force: mean of the
        per-dim z-scores), every other score as it is."""
        if not self.recipe.legacy:
            return s.reshape(-1)
        mean, std = (getattr(self, f"{p}_{m}").to(s.device) for p in ("mean", "std"))
        s = s.reshape(s.shape[0], _WIDTH[m])
        z = ((s - mean) / std).mean(dim=1)
        bad = ~torch.isfinite(s).all(dim=1)
        return torch.where(bad, torch.full_like(z, INF), z)

    # --- fitting --------------------------------------------------------------------------
    def _width(self) -> dict[str, int]:
        return {m: (_WIDTH[m] if self.legacy else 1) for m in DROPPABLE}

    def fit_quantile(self, clean: Mapping[str, Tensor], q: float | None = None) -> None:
        """Label-free: each threshold = the q-quantile of the finite clean validation scores."""
        q = self.quantile if q is None else float(q)
        if not 0.0 < q <= 1.0:
            raise ValueError(f"quantile must be in (0, 1], got {q}")
        self.mode, self.alpha, self.split = "quantile", None, None
        width = self._width()
        for m in self.modalities:
            if m not in clean:
                warnings.warn(f"no clean validation errors for {m}: its threshold stays unfitted (NaN)",
                              stacklevel=2)
                continue
            cols = _as_columns(m, clean[m], width[m])
            vals = [quantile_threshold(cols[:, d], q) for d in range(width[m])]
            if any(v != v for v in vals):
                warnings.warn(f"no finite clean validation errors for {m}: its threshold stays unfitted",
                              stacklevel=2)
            self._set("threshold", m, vals)

    def fit_roc(self, clean: Mapping[str, Tensor], corrupted: Mapping[str, Tensor]) -> None:
        """Each threshold maximises Youden's J (TPR − FPR) on the ROC of clean (0) vs corrupted (1)
        validation scores; force per dim (``fused``). A modality missing one class warns and falls
        back to :meth:`fit_quantile`'s rule (q = ``self.quantile``)."""
        self.mode, self.alpha, self.split = "roc", None, None
        width = self._width()
        for m in self.modalities:
            w = width[m]
            c = _as_columns(m, clean[m], w) if m in clean else _as_columns(m, torch.empty(0), w)
            x = _as_columns(m, corrupted[m], w) if m in corrupted else _as_columns(m, torch.empty(0), w)
            if len(c) == 0 or len(x) == 0:
                missing = "clean" if len(c) == 0 else "corrupted"
                warnings.warn(
                    f"validation has no {missing} samples for {m}: falling back to the "
                    f"{self.quantile}-quantile of clean errors for its threshold", stacklevel=2)
                if len(c):
                    self._set("threshold", m, [quantile_threshold(c[:, d], self.quantile) for d in range(w)])
                continue
            self._set("threshold", m, [youden_threshold(c[:, d], x[:, d]) for d in range(w)])

    def fit_conformal(self, clean: Mapping[str, Tensor], alpha: float = 0.01, split: str = "max") -> None:
        """Conformal thresholds bounding the whole sample's false alarms by ``alpha`` (see the
        module docstring). ``clean``: the scores of the same n calibration samples for every
        detected modality (frames subsampled across episodes). Needs the training statistics
        (``fused``: :meth:`fit_train_stats` first). Too few samples: one-line ConfigError."""
        if split not in SPLITS:
            raise ConfigError(f"conformal split {split!r}: valid splits: {list(SPLITS)}")
        alpha = float(alpha)
        present = [m for m in self.modalities if m in clean]
        if not present:
            raise ValueError(f"no clean calibration scores; expected keys among {list(self.modalities)}")
        normed = {m: self._normalised(m, torch.as_tensor(clean[m]).float()).double() for m in present}
        sizes = {len(v) for v in normed.values()}
        if len(sizes) != 1:
            raise ValueError(f"conformal calibration needs the same samples for every modality, got sizes "
                             f"{ {m: len(v) for m, v in normed.items()} }")
        self.mode, self.alpha, self.split = "conformal", alpha, split
        if split == "max":
            joint = torch.stack(list(normed.values()), dim=1).max(dim=1).values
            t = conformal_threshold(joint, alpha, what="samples")
            for m in present:
                self._set("threshold", m, [t])
        else:
            a = alpha / len(self.modalities)
            for m in present:
                self._set("threshold", m, [conformal_threshold(normed[m], a, what=f"samples (alpha/{len(self.modalities)}"
                                                                                  f" = {a:.4g} per modality)")])

    def fit_train_stats(self, clean_train: Mapping[str, Tensor]) -> None:
        """Mean and std of the finite clean *training* errors (the paper score's z-scores)."""
        for m in self.modalities:
            if m not in clean_train:
                warnings.warn(f"no clean training errors for {m}: its z-score statistics stay NaN",
                              stacklevel=2)
                continue
            cols = _as_columns(m, clean_train[m]).double()
            means, stds = [], []
            for d in range(_WIDTH[m]):
                v = cols[:, d][torch.isfinite(cols[:, d])]
                means.append(float(v.mean()) if len(v) else float("nan"))
                stds.append(float(v.std(unbiased=False).clamp_min(1e-12)) if len(v) else float("nan"))
            self._set("mean", m, means)
            self._set("std", m, stds)

    # --- scoring --------------------------------------------------------------------------
    def _require_fitted(self) -> None:
        if not self.thresholds_fitted:
            missing = [m for m in self.modalities if not bool(torch.isfinite(self.threshold(m)).all())]
            raise RuntimeError(
                f"detection thresholds are not fitted for {missing} (NaN buffers): fit them with "
                "ThresholdCallback / ThresholdFitter.fit_roc, fit_quantile or fit_conformal, or load a fitted "
                "checkpoint")
        if not self.stats_fitted:
            raise RuntimeError("detection thresholds are fitted but the training error mean/std are not "
                               "(NaN buffers): call ThresholdFitter.fit_train_stats")

    def _per_modality(self, m: str, err: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(score, corrupted, normalised tie-break, nonfinite), each (B,)."""
        thr, mean, std = (getattr(self, f"{p}_{m}").to(err.device) for p in ("threshold", "mean", "std"))
        err = torch.nan_to_num(err.float(), nan=INF, posinf=INF, neginf=-INF)
        inf = torch.tensor(float("inf"), device=err.device)
        if self.legacy:
            if m == "force":
                err = err.reshape(err.shape[0], FORCE_RECON_DIMS)
                bad = ~torch.isfinite(err).all(dim=1)
                over = err > thr
                flagged = (over.sum(dim=1) >= FORCE_VOTES) | bad
                ratio = err / thr.clamp_min(1e-12)
                score = ratio.sort(dim=1).values[:, FORCE_RECON_DIMS - FORCE_VOTES]  # 2nd largest
                z = ((err - mean) / std).mean(dim=1)
            else:
                err = err.reshape(-1)
                bad = ~torch.isfinite(err)
                flagged = (err > thr) | bad
                score = err
                z = (err - mean) / std
        else:
            score = self._normalised(m, err)
            bad = ~torch.isfinite(score)
            flagged = (score > thr[0]) | bad
            z = score - thr[0]
        score = torch.where(bad, inf, score)
        z = torch.where(bad, inf, z)
        return score, flagged, z, bad

    @torch.no_grad()
    def score(self, errors: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """Per-modality anomaly scores (B,) (higher = more anomalous) for the modalities given."""
        self._require_fitted()
        return {m: self._per_modality(m, errors[m])[0] for m in self.modalities if m in errors}

    @torch.no_grad()
    def detect(self, errors: Mapping[str, Tensor], proprio_finite: Tensor | None = None,
               usable: Tensor | None = None) -> Detection:
        """Flags, scores, normalised scores and the rejected modality from per-modality scores.

        ``errors``: :meth:`scores_from_features` output (``fused``: rgb/depth (B,), force (B,3), as
        from :func:`reconstruction_errors`); missing modalities are neither scored nor rejected.
        ``proprio_finite`` (B,) bool, optional. ``usable`` (B,) bool, optional: some expert of the
        sample is usable (from the encoder pass); without it a sample is ``unusable`` when every
        given modality (proprio included if given) is non-finite.
        """
        self._require_fitted()
        present = [m for m in self.modalities if m in errors]
        if not present:
            raise ValueError(f"no modality errors to detect on; expected keys among {list(self.modalities)}")
        scores, corrupted, zscores, bads = {}, {}, {}, []
        for m in present:
            scores[m], corrupted[m], zscores[m], bad = self._per_modality(m, errors[m])
            bads.append(bad)
        b = scores[present[0]].shape[0]
        device = scores[present[0]].device
        z_all = torch.full((b, len(DROPPABLE)), -float("inf"), device=device)
        for m in present:
            i = DROPPABLE.index(m)
            z_all[:, i] = torch.where(corrupted[m], zscores[m], torch.tensor(-float("inf"), device=device))
        any_flag = torch.stack([corrupted[m] for m in present], dim=1).any(dim=1)
        # argmax returns the first maximum: ties (e.g. several +inf) go to DROPPABLE order
        rejected = torch.where(any_flag, z_all.argmax(dim=1), torch.full((b,), -1, device=device)).long()
        proprio_bad = torch.zeros(b, dtype=torch.bool, device=device)
        if proprio_finite is not None:
            proprio_bad = ~torch.as_tensor(proprio_finite, device=device).bool().reshape(b)
        if usable is not None:
            unusable = ~torch.as_tensor(usable, device=device).bool().reshape(b)
        else:
            unusable = torch.stack(bads, dim=1).all(dim=1)
            if proprio_finite is not None:
                unusable = unusable & proprio_bad
        return Detection(scores=scores, corrupted=corrupted, rejected=rejected, unusable=unusable,
                         zscores=zscores, proprio_nonfinite=proprio_bad, score=self.score_name)

    def forward(self, errors: Mapping[str, Tensor], proprio_finite: Tensor | None = None) -> Detection:
        return self.detect(errors, proprio_finite)

    def extra_repr(self) -> str:
        return (f"score={self.score_name}, mode={self.mode}, alpha={self.alpha}, quantile={self.quantile}, "
                f"modalities={self.modalities}, fitted={self.fitted}")


def detection_auroc(fitter: ThresholdFitter, clean: Mapping[str, Tensor],
                    corrupted: Mapping[str, Tensor]) -> dict[str, float]:
    """AUROC per modality of the fitter's scores, clean (0) vs corrupted (1); NaN if a class is empty."""
    out = {}
    width = fitter._width()
    for m in DROPPABLE:
        if m not in clean or m not in corrupted or m not in fitter.modalities:
            continue
        c, x = _as_columns(m, clean[m], width[m]), _as_columns(m, corrupted[m], width[m])
        if not len(c) or not len(x):
            out[m] = float("nan")
            continue
        sc = fitter._per_modality(m, c.squeeze(1) if width[m] == 1 else c)[0]
        sx = fitter._per_modality(m, x.squeeze(1) if width[m] == 1 else x)[0]
        out[m] = rank_auroc(sc.cpu(), sx.cpu())
    return out
