"""Detect → Reject: reconstruction-error OOD detection (paper, "Out-Of-Distribution Detection").

Model-independent pieces:

* :func:`reconstruction_errors` — the per-modality error that is thresholded: per-sample mean
  squared error, rgb (B,), depth (B,), force per force dim (B, 3) over the 32-step history
  (the force decoder reconstructs Fx, Fy, Fz only). NaN/Inf anywhere in a modality's input
  (or a non-finite error) makes that modality's error +inf.
* :class:`ThresholdFitter` — an ``nn.Module`` (anomalib post-processor style) whose buffers,
  NaN-initialised so they travel in (and are restored from) a checkpoint, hold each threshold
  and each modality's clean *training* error mean/std; :meth:`ThresholdFitter.detect` turns
  errors into a :class:`Detection`.
* :class:`ThresholdCallback` — a Lightning ``Callback`` that fits the model's ``thresholds`` at
  the end of ``fit`` from the validation split, clean and corrupted with :mod:`zoo.corruptions`.

Decision rules (see :meth:`ThresholdFitter.detect`):

* rgb/depth are corrupted when error > threshold; score = the error.
* force is corrupted when ≥ 2 of its 3 dims exceed their per-dim thresholds; score = the median
  (2nd largest) of the three ratios error_d / threshold_d, so ``score > 1`` ⇔ flagged.
* z-score = (error − train mean) / train std; force: mean of the per-dim z-scores.
* rejected = the flagged modality with the largest z-score (ties and several non-finite
  modalities: first in ``DROPPABLE`` order), −1 when none is flagged.
* ROC mode picks the threshold maximising Youden's J = TPR − FPR on clean (0) vs corrupted (1)
  validation errors, placed midway between the last un-flagged and the first flagged error.
  Quantile (label-free) mode takes the q-quantile of clean validation errors.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import lightning as L
import torch
from torch import Tensor, nn
from torchmetrics.functional.classification import binary_auroc, binary_roc

from zoo.corruptions import KINDS, corrupt
from zoo.datamodules.contract import DROPPABLE

__all__ = [
    "Detection",
    "ReconstructionErrors",
    "reconstruction_errors",
    "ThresholdFitter",
    "ThresholdCallback",
    "detection_auroc",
    "FORCE_RECON_DIMS",
    "MODES",
]

#: Force dims the decoder reconstructs (Fx, Fy, Fz).
FORCE_RECON_DIMS = 3
#: Number of force dims that must exceed their thresholds for force to count as corrupted.
FORCE_VOTES = 2
#: Threshold-fitting modes of :class:`ThresholdCallback`.
MODES = ("roc", "quantile")
_WIDTH = {"rgb": 1, "depth": 1, "force": FORCE_RECON_DIMS}
INF = float("inf")


@dataclass
class Detection:
    """Per-sample detection result for a batch of B samples.

    ``scores[m]`` (B,) float, higher = more anomalous (+inf for non-finite input);
    ``corrupted[m]`` (B,) bool; ``zscores[m]`` (B,) float (tie-break);
    ``rejected`` (B,) long, index into ``DROPPABLE`` or −1; ``unusable`` (B,) bool: every modality
    non-finite — such a sample has no usable representation and must not be consumed as a number.
    """

    scores: dict[str, Tensor]
    corrupted: dict[str, Tensor]
    rejected: Tensor
    unusable: Tensor
    zscores: dict[str, Tensor] = field(default_factory=dict)

    def rejected_names(self) -> list[str | None]:
        """The rejected modality's name per sample (None where nothing is rejected)."""
        return [DROPPABLE[i] if i >= 0 else None for i in self.rejected.tolist()]


# --- errors ------------------------------------------------------------------------------------
def _nonfinite_per_sample(x: Tensor) -> Tensor:
    return ~torch.isfinite(x).flatten(1).all(dim=1)


def reconstruction_errors(batch: Mapping[str, Tensor], recon: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Per-sample mean squared reconstruction errors for the modalities present in ``recon``.

    ``recon``: rgb (B,3,H,W), depth (B,1,H,W), force (B,32,3) (a (B,32,6) reconstruction is cut to
    its first 3 dims). Returns rgb (B,), depth (B,), force (B,3). A non-finite input anywhere in a
    modality (or a non-finite error) gives that modality's sample error +inf (all 3 force dims).
    """
    out: dict[str, Tensor] = {}
    for m in DROPPABLE:
        if m not in recon:
            continue
        if m not in batch:
            raise ValueError(f"reconstruction has {m!r} but the batch does not; batch keys: {sorted(batch)}")
        x, r = batch[m], recon[m]
        bad = _nonfinite_per_sample(x)
        if m == "force":
            target = x[..., :FORCE_RECON_DIMS]
            r = r[..., :FORCE_RECON_DIMS]
            err = ((torch.nan_to_num(target) - r) ** 2).mean(dim=1)  # (B, 3)
            bad = bad[:, None].expand_as(err)
        else:
            err = ((torch.nan_to_num(x) - r) ** 2).flatten(1).mean(dim=1)  # (B,)
        err = torch.where(bad | ~torch.isfinite(err), torch.full_like(err, float("inf")), err)
        out[m] = err
    return out


class ReconstructionErrors(nn.Module):
    """Module form of :func:`reconstruction_errors`: ``forward(batch, recon) -> dict``."""

    def forward(self, batch: Mapping[str, Tensor], recon: Mapping[str, Tensor]) -> dict[str, Tensor]:
        return reconstruction_errors(batch, recon)


# --- helpers -----------------------------------------------------------------------------------
def _as_columns(m: str, err: Tensor) -> Tensor:
    """(N,) or (N,3) → (N, width) float, NaN → +inf."""
    err = torch.as_tensor(err).detach().float()
    err = err.reshape(-1, _WIDTH[m]) if err.numel() else err.reshape(0, _WIDTH[m])
    return torch.nan_to_num(err, nan=INF, posinf=INF, neginf=-INF)


def rank_transform(values: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(sorted unique values, each value's rank scaled to [0, 1], the rank grid) — monotone.

    torchmetrics applies a sigmoid to predictions outside [0, 1], which saturates float32 for
    large errors; ranks keep the ROC exact.
    """
    uniq, inverse = torch.unique(values, sorted=True, return_inverse=True)
    n = len(uniq)
    grid = (torch.arange(n, dtype=torch.float64) / max(n - 1, 1)).float()
    return uniq, grid[inverse], grid


def _youden_threshold(clean: Tensor, corrupted: Tensor) -> float:
    """Threshold t on 1-D errors maximising TPR − FPR for the rule ``error > t``."""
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


def _quantile(clean: Tensor, q: float) -> float:
    finite = clean[torch.isfinite(clean)].double()
    if not len(finite):
        return float("nan")
    return float(torch.quantile(finite, q))


def rank_auroc(scores_clean: Tensor, scores_corrupted: Tensor) -> float:
    values = torch.cat([scores_clean, scores_corrupted]).double().cpu()
    values = torch.nan_to_num(values, nan=INF, posinf=INF, neginf=-INF)
    target = torch.cat([torch.zeros(len(scores_clean)), torch.ones(len(scores_corrupted))]).long()
    _, preds, _ = rank_transform(values)
    return float(binary_auroc(preds, target))


# --- the fitter --------------------------------------------------------------------------------
class ThresholdFitter(nn.Module):
    """Per-modality OOD thresholds and clean-training error statistics, in NaN-initialised buffers.

    Buffers (all float32): ``threshold_rgb`` (1,), ``threshold_depth`` (1,), ``threshold_force``
    (3,) (Fx, Fy, Fz); ``mean_<m>`` / ``std_<m>`` of the same shapes (clean training errors).
    ``modalities``: the ones the model detects (CCM No Force: rgb, depth); "fitted" means fitted
    for those, and only those are fitted and warned about. Buffers exist for every modality, so
    every zoo checkpoint has the same keys.
    """

    def __init__(self, quantile: float = 0.99, modalities: Iterable[str] = DROPPABLE) -> None:
        super().__init__()
        self.quantile = float(quantile)
        self.modalities = tuple(m for m in DROPPABLE if m in tuple(modalities))
        for m in DROPPABLE:
            for prefix in ("threshold", "mean", "std"):
                self.register_buffer(f"{prefix}_{m}", torch.full((_WIDTH[m],), float("nan")))

    # buffers by name
    def threshold(self, m: str) -> Tensor:
        return getattr(self, f"threshold_{m}")

    def _set(self, prefix: str, m: str, values) -> None:
        buf = getattr(self, f"{prefix}_{m}")
        buf.copy_(torch.as_tensor(values, dtype=buf.dtype).reshape(buf.shape).to(buf.device))

    @property
    def thresholds_fitted(self) -> bool:
        return all(bool(torch.isfinite(self.threshold(m)).all()) for m in self.modalities)

    @property
    def stats_fitted(self) -> bool:
        return all(bool(torch.isfinite(getattr(self, f"{p}_{m}")).all())
                   for m in self.modalities for p in ("mean", "std"))

    @property
    def fitted(self) -> bool:
        """True when every threshold and every training mean/std is finite."""
        return self.thresholds_fitted and self.stats_fitted

    def as_dict(self) -> dict[str, float]:
        """Flat ``{"threshold/rgb": …, "threshold/force_0": …, "mean/rgb": …}`` for logging."""
        out = {}
        for prefix in ("threshold", "mean", "std"):
            for m in self.modalities:
                vals = getattr(self, f"{prefix}_{m}").tolist()
                if len(vals) == 1:
                    out[f"{prefix}/{m}"] = vals[0]
                else:
                    out.update({f"{prefix}/{m}_{d}": v for d, v in enumerate(vals)})
        return out

    # fitting
    def fit_quantile(self, clean: Mapping[str, Tensor], q: float | None = None) -> None:
        """Label-free: each threshold = the q-quantile of the finite clean validation errors."""
        q = self.quantile if q is None else float(q)
        if not 0.0 < q <= 1.0:
            raise ValueError(f"quantile must be in (0, 1], got {q}")
        for m in self.modalities:
            if m not in clean:
                warnings.warn(f"no clean validation errors for {m}: its threshold stays unfitted (NaN)",
                              stacklevel=2)
                continue
            cols = _as_columns(m, clean[m])
            vals = [_quantile(cols[:, d], q) for d in range(_WIDTH[m])]
            if any(v != v for v in vals):
                warnings.warn(f"no finite clean validation errors for {m}: its threshold stays unfitted",
                              stacklevel=2)
            self._set("threshold", m, vals)

    def fit_roc(self, clean: Mapping[str, Tensor], corrupted: Mapping[str, Tensor]) -> None:
        """Each threshold maximises Youden's J (TPR − FPR) on the ROC of clean (0) vs corrupted (1)
        validation errors; force per dim. A modality missing one class warns and falls back to
        :meth:`fit_quantile`'s rule (q = ``self.quantile``)."""
        for m in self.modalities:
            c = _as_columns(m, clean[m]) if m in clean else _as_columns(m, torch.empty(0))
            x = _as_columns(m, corrupted[m]) if m in corrupted else _as_columns(m, torch.empty(0))
            if len(c) == 0 or len(x) == 0:
                missing = "clean" if len(c) == 0 else "corrupted"
                warnings.warn(
                    f"validation has no {missing} samples for {m}: falling back to the "
                    f"{self.quantile}-quantile of clean errors for its threshold", stacklevel=2)
                if len(c):
                    self._set("threshold", m, [_quantile(c[:, d], self.quantile) for d in range(_WIDTH[m])])
                continue
            self._set("threshold", m, [_youden_threshold(c[:, d], x[:, d]) for d in range(_WIDTH[m])])

    def fit_train_stats(self, clean_train: Mapping[str, Tensor]) -> None:
        """Mean and std of the finite clean *training* errors (z-score tie-break)."""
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

    # scoring
    def _require_fitted(self) -> None:
        if not self.thresholds_fitted:
            missing = [m for m in self.modalities if not bool(torch.isfinite(self.threshold(m)).all())]
            raise RuntimeError(
                f"detection thresholds are not fitted for {missing} (NaN buffers): fit them with "
                "ThresholdCallback / ThresholdFitter.fit_roc or fit_quantile, or load a fitted checkpoint")
        if not self.stats_fitted:
            raise RuntimeError("detection thresholds are fitted but the training error mean/std are not "
                               "(NaN buffers): call ThresholdFitter.fit_train_stats")

    def _per_modality(self, m: str, err: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(score, corrupted, zscore, nonfinite), each (B,)."""
        thr, mean, std = (getattr(self, f"{p}_{m}").to(err.device) for p in ("threshold", "mean", "std"))
        err = torch.nan_to_num(err.float(), nan=INF, posinf=INF, neginf=-INF)
        inf = torch.tensor(float("inf"), device=err.device)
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
        score = torch.where(bad, inf, score)
        z = torch.where(bad, inf, z)
        return score, flagged, z, bad

    @torch.no_grad()
    def score(self, errors: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """Per-modality anomaly scores (B,) (higher = more anomalous) for the modalities given."""
        self._require_fitted()
        return {m: self._per_modality(m, errors[m])[0] for m in self.modalities if m in errors}

    @torch.no_grad()
    def detect(self, errors: Mapping[str, Tensor], proprio_finite: Tensor | None = None) -> Detection:
        """Flags, scores, z-scores and the rejected modality from per-modality errors.

        ``errors``: rgb/depth (B,), force (B,3), as from :func:`reconstruction_errors`; missing
        modalities are neither scored nor rejected. ``proprio_finite`` (B,) bool, optional: a
        sample is ``unusable`` when every given modality (proprio included if given) is non-finite.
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
        unusable = torch.stack(bads, dim=1).all(dim=1)
        if proprio_finite is not None:
            unusable = unusable & ~torch.as_tensor(proprio_finite, device=device).bool().reshape(b)
        return Detection(scores=scores, corrupted=corrupted, rejected=rejected, unusable=unusable,
                         zscores=zscores)

    def forward(self, errors: Mapping[str, Tensor], proprio_finite: Tensor | None = None) -> Detection:
        return self.detect(errors, proprio_finite)

    def extra_repr(self) -> str:
        return f"quantile={self.quantile}, modalities={self.modalities}, fitted={self.fitted}"


def detection_auroc(fitter: ThresholdFitter, clean: Mapping[str, Tensor],
                    corrupted: Mapping[str, Tensor]) -> dict[str, float]:
    """AUROC per modality of the fitter's scores, clean (0) vs corrupted (1); NaN if a class is empty."""
    out = {}
    for m in DROPPABLE:
        if m not in clean or m not in corrupted:
            continue
        c, x = _as_columns(m, clean[m]), _as_columns(m, corrupted[m])
        if not len(c) or not len(x):
            out[m] = float("nan")
            continue
        sc = fitter._per_modality(m, c.squeeze(1) if _WIDTH[m] == 1 else c)[0]
        sx = fitter._per_modality(m, x.squeeze(1) if _WIDTH[m] == 1 else x)[0]
        out[m] = rank_auroc(sc.cpu(), sx.cpu())
    return out


# --- the callback ------------------------------------------------------------------------------
def resolve_kinds(kinds, modalities=None) -> dict[str, tuple[str, ...]]:
    """Corruption kinds per modality from ``None`` (all of :data:`zoo.corruptions.KINDS`), a list of
    kind names (each applied to every modality that has it) or a ``{modality: kinds}`` mapping;
    restricted to ``modalities`` when given. Unknown names raise :class:`~zoo.errors.ConfigError`
    listing the valid ones."""
    from zoo.errors import ConfigError

    keep = tuple(KINDS) if modalities is None else tuple(m for m in KINDS if m in modalities)
    if kinds is None:
        return {m: KINDS[m] for m in keep}
    if isinstance(kinds, Mapping):
        out = {}
        for m, ks in kinds.items():
            if m not in KINDS:
                raise ConfigError(f"kinds: unknown modality {m!r}; valid modalities: {list(KINDS)}")
            ks = (ks,) if isinstance(ks, str) else tuple(ks)
            bad = [k for k in ks if k not in KINDS[m]]
            if bad:
                raise ConfigError(f"kinds: unknown {m} corruption kinds {bad}; valid kinds: {list(KINDS[m])}")
            if m in keep:
                out[m] = ks
        return out
    ks = (kinds,) if isinstance(kinds, str) else tuple(kinds)
    valid = sorted({k for v in KINDS.values() for k in v})
    bad = [k for k in ks if k not in valid]
    if bad:
        raise ConfigError(f"kinds: unknown corruption kinds {bad}; valid kinds: {valid}")
    return {m: tuple(k for k in KINDS[m] if k in ks) for m in keep}


def _to_device(batch: Mapping, device) -> dict:
    return {k: (v.to(device) if isinstance(v, Tensor) else v) for k, v in batch.items()}


def _loaders(obj) -> list:
    if obj is None:
        return []
    if isinstance(obj, (list, tuple)):
        return list(obj)
    if isinstance(obj, Mapping):
        return list(obj.values())
    return [obj]


def _append(store: dict[str, list], errors: Mapping[str, Tensor], only: Iterable[str] | None = None) -> None:
    for m in DROPPABLE if only is None else only:
        if m in errors:
            store.setdefault(m, []).append(errors[m].detach().float().cpu())


def _cat(store: dict[str, list]) -> dict[str, Tensor]:
    return {m: torch.cat(v) for m, v in store.items() if v}


class ThresholdCallback(L.Callback):
    """Fit ``pl_module.thresholds`` (a :class:`ThresholdFitter`) at the end of ``fit``.

    On the validation split: clean errors and, per droppable modality and corruption kind, the
    errors of that modality with only it corrupted (:func:`zoo.corruptions.corrupt`, seeded by
    ``seed``, boxes around ``pl_module.robot_mask``). ``mode="roc"`` picks Youden-J thresholds,
    ``mode="quantile"`` the ``quantile`` of clean errors (corruptions then only feed the logged
    AUROC; ``kinds=()`` skips them). On the training split (at most ``max_batches`` batches, as for
    validation): the clean error mean/std. The module must provide
    ``reconstruction_errors(batch) -> {"rgb": (B,), "depth": (B,), "force": (B,3)}``.
    Thresholds and per-modality AUROC go to ``trainer.logger.log_metrics`` and ``self.metrics``.
    """

    def __init__(self, mode: str = "roc", quantile: float = 0.99, kinds=None, seed: int = 0,
                 max_batches: int | None = None) -> None:
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"unknown threshold mode {mode!r}; valid modes: {list(MODES)}")
        if not 0.0 < float(quantile) <= 1.0:
            raise ValueError(f"quantile must be in (0, 1], got {quantile}")
        self.mode = mode
        self.quantile = float(quantile)
        self.kinds = resolve_kinds(kinds)
        self.seed = int(seed)
        self.max_batches = None if max_batches is None else int(max_batches)
        self.metrics: dict[str, float] = {}

    def _batches(self, loaders):
        for loader in loaders:
            for i, batch in enumerate(loader):
                if self.max_batches is not None and i >= self.max_batches:
                    break
                yield batch

    def collect(self, pl_module, val_loaders, train_loaders, robot_mask=None):
        """(clean_val, corrupted_val, clean_train) error dicts, concatenated on the CPU."""
        device = pl_module.device
        generator = torch.Generator().manual_seed(self.seed)
        clean, corrupted, train = {}, {}, {}
        for batch in self._batches(val_loaders):
            batch = _to_device(batch, device)
            _append(clean, pl_module.reconstruction_errors(batch))
            for m, ks in self.kinds.items():
                for kind in ks:
                    bad = corrupt(batch, m, kind, generator, robot_mask)
                    _append(corrupted, pl_module.reconstruction_errors(bad), only=(m,))
        for batch in self._batches(train_loaders):
            _append(train, pl_module.reconstruction_errors(_to_device(batch, device)))
        return _cat(clean), _cat(corrupted), _cat(train)

    def on_fit_end(self, trainer, pl_module) -> None:
        if getattr(pl_module, "detector", pl_module) is not pl_module:
            return  # SS CCM detects with its Recon CCM, whose thresholds were fitted with it
        dm = getattr(trainer, "datamodule", None)
        if dm is not None:
            val_loaders, train_loaders = _loaders(dm.val_dataloader()), _loaders(dm.train_dataloader())
        else:
            val_loaders = _loaders(getattr(trainer, "val_dataloaders", None))
            train_loaders = _loaders(getattr(trainer, "train_dataloader", None))
        robot_mask = getattr(pl_module, "robot_mask", None)
        if robot_mask is None and dm is not None:
            robot_mask = getattr(dm, "robot_mask", None)
        self.fit_thresholds(pl_module, val_loaders, train_loaders, robot_mask)
        logger = getattr(trainer, "logger", None)
        if logger is not None and self.metrics:
            logger.log_metrics(self.metrics, step=trainer.global_step)

    def fit_thresholds(self, pl_module, val_loaders, train_loaders, robot_mask=None) -> dict[str, float]:
        """Fit ``pl_module.thresholds`` from the given loaders (also usable without a Trainer, e.g.
        to refit a loaded model on other corruption kinds); returns (and keeps) ``self.metrics``."""
        fitter = getattr(pl_module, "thresholds", None)
        if not isinstance(fitter, ThresholdFitter):
            raise RuntimeError("ThresholdCallback needs pl_module.thresholds to be a ThresholdFitter")
        val_loaders, train_loaders = _loaders(val_loaders), _loaders(train_loaders)
        was_training = pl_module.training
        pl_module.eval()
        try:
            with torch.no_grad():
                clean, corrupted, train = self.collect(pl_module, val_loaders, train_loaders, robot_mask)
        finally:
            pl_module.train(was_training)
        if self.mode == "roc":
            fitter.quantile = self.quantile
            fitter.fit_roc(clean, corrupted)
        else:
            fitter.fit_quantile(clean, self.quantile)
        fitter.fit_train_stats(train)
        self.metrics = {f"detection/{k}": v for k, v in fitter.as_dict().items()}
        if fitter.fitted and corrupted:
            self.metrics.update({f"detection/auroc/{m}": v
                                 for m, v in detection_auroc(fitter, clean, corrupted).items()})
        return self.metrics
