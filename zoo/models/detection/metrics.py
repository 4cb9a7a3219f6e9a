"""Threshold rules and detection metrics on 1-D scores (model-independent).

* :func:`youden_threshold` — the ROC threshold maximising TPR − FPR;
* :func:`conformal_threshold` — the ⌈(n+1)(1−α)⌉-th order statistic of n clean calibration
  scores: for a new score exchangeable with them, P(score > threshold) ≤ α (split conformal);
* :func:`rank_auroc` — AUROC of clean (0) vs corrupted (1) scores, exact for any score range;
* :func:`bootstrap_auroc` — AUROC with a percentile bootstrap interval over *episodes*
  (consecutive frames are not independent, episodes are).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor
from torchmetrics.functional.classification import binary_auroc, binary_roc

from zoo.errors import ConfigError

__all__ = ["rank_transform", "rank_auroc", "youden_threshold", "quantile_threshold", "conformal_threshold",
           "conformal_min_samples", "bootstrap_auroc", "episode_subsample"]

INF = float("inf")


def rank_transform(values: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(sorted unique values, each value's rank scaled to [0, 1], the rank grid) — monotone.

    torchmetrics applies a sigmoid to predictions outside [0, 1], which saturates float32 for
    large errors; ranks keep the ROC exact.
    """
    uniq, inverse = torch.unique(values, sorted=True, return_inverse=True)
    n = len(uniq)
    grid = (torch.arange(n, dtype=torch.float64) / max(n - 1, 1)).float()
    return uniq, grid[inverse], grid


def youden_threshold(clean: Tensor, corrupted: Tensor) -> float:
    """Threshold t on 1-D scores maximising TPR − FPR for the rule ``score > t``, placed midway
    between the last un-flagged and the first flagged value."""
    values = torch.cat([clean, corrupted]).double().cpu()
    target = torch.cat([torch.zeros(len(clean)), torch.ones(len(corrupted))]).long()
    uniq, preds, grid = rank_transform(values)
    fpr, tpr, thr = binary_roc(preds, target)
    best = int(torch.argmax(tpr - fpr))
    n = len(uniq)
    if float(tpr[best]) == 0.0 and float(fpr[best]) == 0.0:
        k = n  # the ROC's (0, 0) point: nothing flagged (its threshold is torchmetrics' prepended 1.0)
    else:  # torchmetrics flags preds >= thr: k = index of the first flagged unique value
        k = int(torch.searchsorted(grid, thr[best].to(grid.dtype).reshape(1)))
    if k >= n:  # nothing flagged
        t = uniq[-1]
    elif k == 0:  # everything flagged
        t = torch.nextafter(uniq[0], torch.tensor(-float("inf"), dtype=uniq.dtype))
    elif torch.isfinite(uniq[k]):
        t = (uniq[k - 1] + uniq[k]) / 2
    else:
        t = uniq[k - 1]
    if not torch.isfinite(t):
        finite = uniq[torch.isfinite(uniq)]
        t = finite.max() if len(finite) else torch.tensor(float("nan"))
    return float(t)


def quantile_threshold(clean: Tensor, q: float) -> float:
    """The q-quantile of the finite clean scores (NaN when none is finite)."""
    finite = clean[torch.isfinite(clean)].double()
    if not len(finite):
        return float("nan")
    return float(torch.quantile(finite, q))


def conformal_min_samples(alpha: float) -> int:
    """The fewest calibration scores for which the conformal threshold at ``alpha`` exists:
    ⌈(n+1)(1−α)⌉ ≤ n ⇔ n ≥ 1/α − 1."""
    return max(int(math.ceil((1.0 - alpha) / alpha - 1e-9)), 1)


def conformal_threshold(clean: Tensor, alpha: float, what: str = "scores") -> float:
    """The ⌈(n+1)(1−α)⌉-th smallest of the n clean calibration scores (+inf counts as a score:
    a non-finite clean input is a false alarm the bound must include). A new exchangeable clean
    score exceeds it with probability ≤ α. Fewer than 1/α − 1 scores: ValueError saying how many
    are needed (``what`` names them)."""
    if not 0.0 < float(alpha) < 1.0:
        raise ConfigError(f"alpha must be in (0, 1), got {alpha}")
    values = torch.nan_to_num(torch.as_tensor(clean).double().flatten(), nan=INF, posinf=INF, neginf=-INF)
    n = len(values)
    k = int(math.ceil((n + 1) * (1.0 - float(alpha)) - 1e-9))
    if k > n:
        need = conformal_min_samples(float(alpha))
        raise ConfigError(f"conformal thresholds at alpha={alpha:g} need at least {need} clean calibration "
                          f"{what}, got {n}: use a larger validation split or calibration_frames, or a larger alpha")
    return float(values.sort().values[k - 1])


def rank_auroc(scores_clean: Tensor, scores_corrupted: Tensor) -> float:
    values = torch.cat([scores_clean, scores_corrupted]).double().cpu()
    values = torch.nan_to_num(values, nan=INF, posinf=INF, neginf=-INF)
    target = torch.cat([torch.zeros(len(scores_clean)), torch.ones(len(scores_corrupted))]).long()
    _, preds, _ = rank_transform(values)
    return float(binary_auroc(preds, target))


def _auc_numpy(clean: np.ndarray, bad: np.ndarray) -> float:
    """Mann–Whitney AUROC with ties counted ½ (fast, for bootstrap replicates)."""
    if not len(clean) or not len(bad):
        return float("nan")
    allv = np.concatenate([clean, bad])
    order = allv.argsort(kind="mergesort")
    ranks = np.empty(len(allv))
    sorted_v = allv[order]
    # average ranks of ties
    _, first, counts = np.unique(sorted_v, return_index=True, return_counts=True)
    avg = first + (counts - 1) / 2.0 + 1.0
    ranks[order] = np.repeat(avg, counts)
    r_bad = ranks[len(clean):].sum()
    return float((r_bad - len(bad) * (len(bad) + 1) / 2.0) / (len(bad) * len(clean)))


def bootstrap_auroc(clean: Tensor, corrupted: Tensor, clean_episode, corrupted_episode, n_boot: int = 1000,
                    level: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """(AUROC, low, high): the percentile bootstrap interval resampling *episodes* with
    replacement (each drawn episode brings all its clean and corrupted samples)."""
    c = torch.nan_to_num(torch.as_tensor(clean).double(), nan=INF).numpy()
    x = torch.nan_to_num(torch.as_tensor(corrupted).double(), nan=INF).numpy()
    c = np.where(np.isposinf(c), np.finfo(np.float64).max, c)
    x = np.where(np.isposinf(x), np.finfo(np.float64).max, x)
    ce, xe = np.asarray(clean_episode), np.asarray(corrupted_episode)
    point = _auc_numpy(c, x)
    episodes = np.unique(np.concatenate([ce, xe]))
    if len(episodes) < 2 or math.isnan(point):
        return point, float("nan"), float("nan")
    c_by = {e: c[ce == e] for e in episodes}
    x_by = {e: x[xe == e] for e in episodes}
    rng = np.random.default_rng(seed)
    reps = []
    for _ in range(int(n_boot)):
        pick = rng.choice(episodes, size=len(episodes), replace=True)
        cc = np.concatenate([c_by[e] for e in pick])
        xx = np.concatenate([x_by[e] for e in pick])
        if len(cc) and len(xx):
            reps.append(_auc_numpy(cc, xx))
    if not reps:
        return point, float("nan"), float("nan")
    lo, hi = np.quantile(reps, [(1 - level) / 2, 1 - (1 - level) / 2])
    return point, float(lo), float(hi)


def episode_subsample(n: int, limit: int | None) -> list[int]:
    """Indices of at most ``limit`` of ``n`` samples stored in episode order, evenly strided so
    they spread over every episode and consecutive (correlated) frames are not all taken."""
    if limit is None or n <= int(limit):
        return list(range(n))
    stride = int(math.ceil(n / int(limit)))
    return list(range(0, n, stride))
