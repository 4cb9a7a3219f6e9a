"""The Lightning ``Callback`` that fits a model's detection thresholds at the end of ``fit``."""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping

import lightning as L
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Subset

from zoo.config_values import check_int
from zoo.corruptions import KINDS, VALID_KINDS, corrupt
from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ConfigError
from zoo.models.detection.memory import POSE_FEATURES
from zoo.models.detection.metrics import conformal_min_samples, episode_subsample
from zoo.models.detection.scores import DEFAULT_SCORE, SCORES, check_score, image_maps
from zoo.models.detection.thresholds import MODES, SPLITS, ThresholdFitter, detection_auroc

__all__ = ["ThresholdCallback", "resolve_kinds"]


def resolve_kinds(kinds, modalities=None) -> dict[str, tuple[str, ...]]:
    """Corruption kinds per modality from ``None`` (all of :data:`zoo.corruptions.KINDS`, the
    paper's), a list of kind names (each applied to every modality that has it) or a
    ``{modality: kinds}`` mapping; restricted to ``modalities`` when given. Held-out and unseen
    kinds (:data:`zoo.corruptions.HELD_OUT_KINDS`, :data:`~zoo.corruptions.UNSEEN_KINDS`) are valid
    when named. Unknown names raise :class:`~zoo.errors.ConfigError` listing the valid ones."""
    keep = tuple(KINDS) if modalities is None else tuple(m for m in KINDS if m in modalities)
    if kinds is None:
        return {m: KINDS[m] for m in keep}
    if isinstance(kinds, Mapping):
        out = {}
        for m, ks in kinds.items():
            if m not in KINDS:
                raise ConfigError(f"kinds: unknown modality {m!r}; valid modalities: {list(KINDS)}")
            ks = (ks,) if isinstance(ks, str) else tuple(ks)
            bad = [k for k in ks if k not in VALID_KINDS[m]]
            if bad:
                raise ConfigError(f"kinds: unknown {m} corruption kinds {bad}; valid kinds: {list(VALID_KINDS[m])}")
            if m in keep:
                out[m] = ks
        return out
    ks = (kinds,) if isinstance(kinds, str) else tuple(kinds)
    valid = sorted({k for v in VALID_KINDS.values() for k in v})
    bad = [k for k in ks if k not in valid]
    if bad:
        raise ConfigError(f"kinds: unknown corruption kinds {bad}; valid kinds: {valid}")
    return {m: tuple(k for k in VALID_KINDS[m] if k in ks) for m in keep}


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


def _append(store: dict[str, list], errors: Mapping, only: Iterable[str] | None = None) -> None:
    for m in DROPPABLE if only is None else only:
        if m in errors:
            v = errors[m]
            if isinstance(v, Mapping):  # features: {feature: tensor}
                store.setdefault(m, []).append({f: t.detach().float().cpu() for f, t in v.items()})
            else:
                store.setdefault(m, []).append(v.detach().float().cpu())


def _cat(store: dict[str, list]) -> dict:
    out = {}
    for m, v in store.items():
        if not v:
            continue
        if isinstance(v[0], Mapping):
            out[m] = {f: torch.cat([d[f] for d in v]) for f in v[0]}
        else:
            out[m] = torch.cat(v)
    return out


def _subsampled(loader, limit: int | None, in_order: bool = False):
    """``loader`` over at most ``limit`` of its dataset's samples, strided across the (episode-ordered)
    split so that every episode contributes and consecutive frames are thinned. ``in_order``: a plain
    sequential loader even when the dataset is small enough to keep whole (not the loader's own
    sampler, e.g. the training split's weighted random one)."""
    dataset = getattr(loader, "dataset", None)
    if dataset is None or not hasattr(dataset, "__len__"):
        return loader
    if limit is None or len(dataset) <= int(limit):
        if not in_order:
            return loader
        limit = len(dataset)
    return _subset_loader(loader, episode_subsample(len(dataset), int(limit)))


def _subset_loader(loader, idx) -> DataLoader:
    """A sequential loader over ``loader``'s dataset rows ``idx``, batched like ``loader``."""
    return DataLoader(Subset(loader.dataset, list(idx)), batch_size=loader.batch_size or 64, shuffle=False,
                      num_workers=getattr(loader, "num_workers", 0))


#: every MEMORY_HOLDOUT-th training episode stays out of the clean memory (see :func:`memory_split`)
MEMORY_HOLDOUT = 8


def _optional_frames(value, name: str, minimum: int = 1) -> int | None:
    """``callbacks.thresholds.<name>``: None (no bound) or an integer ≥ ``minimum`` (else one ConfigError line)."""
    return None if value is None else check_int(value, f"callbacks.thresholds.{name}", minimum=minimum)


def _batch_frames(batch: Mapping) -> int:
    """The number of samples in ``batch`` (its first tensor's leading size)."""
    return next(int(v.shape[0]) for v in batch.values() if isinstance(v, torch.Tensor))


def memory_split(loader, memory_frames: int | None, stats_frames: int | None) -> tuple:
    """(memory loader, statistics loader) over ``loader``'s training dataset: the clean memory's
    frames (at most ``memory_frames``, strided; None: all) from every episode but each :data:`MEMORY_HOLDOUT`-th,
    and the clean statistics' frames (at most ``stats_frames``, strided, in order: not the training
    sampler's contact weighting) from those held-out episodes. A frame the memory stores, or its
    neighbour in time, is at distance ≈ 0 from it, so statistics fitted on such frames would make
    every test frame look novel; the held-out episodes relate to the memory as test episodes do.
    Episodes come from the dataset's ``table.episode``; without one (or with a single episode) the
    last 1/MEMORY_HOLDOUT of the samples is held out."""
    dataset = getattr(loader, "dataset", None)
    if dataset is None or not hasattr(dataset, "__len__") or len(dataset) < 2:
        warnings.warn("the clean memory's training loader has no sized dataset to hold episodes out of: its "
                      "statistics come from frames the memory holds (every test frame then looks novel)", stacklevel=2)
        return loader, loader
    n = len(dataset)
    episode = getattr(getattr(dataset, "table", None), "episode", None)
    episodes = np.unique(episode) if episode is not None and len(episode) == n else np.zeros(1)
    if len(episodes) >= 2:
        held = np.isin(episode, episodes[MEMORY_HOLDOUT - 1::MEMORY_HOLDOUT] if len(episodes) >= MEMORY_HOLDOUT
                       else episodes[-1:])
    else:
        held = np.arange(n) >= n - max(1, n // MEMORY_HOLDOUT)
    memory_idx, stats_idx = np.flatnonzero(~held), np.flatnonzero(held)
    memory_idx = memory_idx[episode_subsample(len(memory_idx), memory_frames)]
    stats_idx = stats_idx[episode_subsample(len(stats_idx), stats_frames)]
    return _subset_loader(loader, memory_idx.tolist()), _subset_loader(loader, stats_idx.tolist())


class ThresholdCallback(L.Callback):
    """Fit ``pl_module.thresholds`` (a :class:`ThresholdFitter`) at the end of ``fit``.

    ``score``: the ``detection.score`` choice (:data:`~zoo.models.detection.scores.SCORES`).
    On the training split (at most ``max_frames`` frames): the clean statistics the scores are
    standardised with. On the validation split, at most ``calibration_frames`` frames strided
    across its episodes: clean scores and, per droppable modality and corruption kind (on the
    first ``max_frames`` of those frames), the scores with only that modality corrupted
    (:func:`zoo.corruptions.corrupt`, seeded by ``seed``, boxes around ``pl_module.robot_mask``).
    ``mode="roc"``: Youden-J thresholds; ``"quantile"``: the ``quantile`` of clean scores;
    ``"conformal"``: thresholds bounding a clean sample's false-alarm probability by ``alpha``
    (``split``: ``max`` or ``bonferroni``; corruptions then only feed the logged AUROC;
    ``kinds=()`` skips them). A score reading ``novelty`` or ``pose`` first stores the cells,
    readings or pose frames of at most ``memory_frames`` clean training frames (None: every one), strided
    across the training split's episodes (:class:`~zoo.models.detection.memory.CleanMemory`). The module provides
    ``reconstruction_errors(batch)`` (``fused``) or
    ``detection_features(batch, features)``. Thresholds and AUROC go to the logger and ``self.metrics``.
    ``max_frames`` counts frames, not batches, so that a fit (``experiment=cpu``: batch 32) and a
    ``zoo.refit`` of it (batch 64) fit the same thresholds: each pass reads whole batches until it
    holds at least ``max_frames`` frames.
    """

    def __init__(self, mode: str = "roc", quantile: float = 0.99, kinds=None, seed: int = 0,
                 max_frames: int | None = None, score: str = DEFAULT_SCORE, alpha: float = 0.01,
                 split: str = "max", calibration_frames: int | None = None,
                 memory_frames: int | None = None) -> None:
        super().__init__()
        if mode not in MODES:
            raise ConfigError(f"unknown threshold mode {mode!r}; valid modes: {list(MODES)}")
        if not 0.0 < float(quantile) <= 1.0:
            raise ConfigError(f"quantile must be in (0, 1], got {quantile}")
        if not 0.0 < float(alpha) < 1.0:
            raise ConfigError(f"alpha must be in (0, 1), got {alpha}")
        if split not in SPLITS:
            raise ConfigError(f"split: unknown conformal split {split!r}; valid: {list(SPLITS)}")
        self.mode = mode
        self.quantile = float(quantile)
        self.kinds = resolve_kinds(kinds)
        self.seed = int(seed)
        self.max_frames = _optional_frames(max_frames, "max_frames")
        self.score = check_score(str(score))
        self.alpha = float(alpha)
        self.split = split
        self.calibration_frames = _optional_frames(calibration_frames, "calibration_frames")
        self.memory_frames = _optional_frames(memory_frames, "memory_frames", minimum=2)
        self.metrics: dict[str, float] = {}

    def _batches(self, loaders, frames: int | None):
        """Every loader's batches until it has given at least ``frames`` frames (None: all)."""
        for loader in loaders:
            seen = 0
            for batch in loader:
                if frames is not None and seen >= frames:
                    break
                seen += _batch_frames(batch)
                yield batch

    def _measure(self, pl_module, batch, fitter: ThresholdFitter, only: Iterable[str] | None = None):
        """The score's errors (``fused``) or features of ``batch``; ``only``: just these modalities'
        features (a corrupted pass keeps only the corrupted one's: the force memory's nearest-reading
        search alone took two thirds of an image-corrupted pass)."""
        if SCORES[self.score].legacy:
            return pl_module.reconstruction_errors(batch)
        needed = fitter.features_needed()
        if only is not None:
            needed = {m: fs for m, fs in needed.items() if m in only}
        return pl_module.detection_features(batch, needed, local=fitter.local, memory=fitter.memory)

    def fit_local(self, pl_module, train_loaders, fitter: ThresholdFitter) -> None:
        """The per-location clean statistics of ``fitter``'s ``local_*`` features (none: nothing),
        over the same clean training batches the feature statistics use."""
        modalities = fitter.local_modalities()
        if not modalities:
            return
        for batch in self._batches(train_loaders, self.max_frames):
            fitter.local.accumulate(image_maps(pl_module, _to_device(batch, pl_module.device), modalities))
        fitter.local.finish()

    def fit_memory(self, train_loaders, fitter: ThresholdFitter) -> None:
        """The clean memory of ``fitter``'s ``novelty`` / ``pose`` / ``texture`` features (none:
        nothing): the cells, readings and pose frames of at most ``memory_frames`` clean training
        frames (None: every one), strided across the split's episodes."""
        novelty = fitter.memory_modalities("novelty")
        pose = tuple(dict.fromkeys(m for f in POSE_FEATURES for m in fitter.memory_modalities(f)))
        if not novelty and not pose:
            return
        for loader in train_loaders:
            for batch in _subsampled(loader, self.memory_frames, in_order=True):
                for m in novelty:
                    fitter.memory.add(m, batch[m])
                if pose:
                    fitter.memory.add_pose(batch["proprio"], {m: batch[m] for m in pose})
        fitter.memory.finish()

    def collect(self, pl_module, val_loaders, train_loaders, robot_mask=None, fitter=None):
        """(clean_val, corrupted_val, clean_train) error (``fused``) or feature dicts, on the CPU."""
        fitter = fitter if fitter is not None else pl_module.thresholds
        device = pl_module.device
        generator = torch.Generator().manual_seed(self.seed)
        clean, corrupted, train = {}, {}, {}
        # conformal mode: every calibration frame (max_frames bounds only the corrupted passes)
        clean_limit = None if self.mode == "conformal" else self.max_frames
        corrupted_frames = 0
        for batch in self._batches(val_loaders, clean_limit):
            batch = _to_device(batch, device)
            _append(clean, self._measure(pl_module, batch, fitter))
            if self.max_frames is not None and corrupted_frames >= self.max_frames:
                continue
            corrupted_frames += _batch_frames(batch)
            for m, ks in self.kinds.items():
                for kind in ks:
                    bad = corrupt(batch, m, kind, generator, robot_mask)
                    _append(corrupted, self._measure(pl_module, bad, fitter, only=(m,)), only=(m,))
        for batch in self._batches(train_loaders, self.max_frames):
            _append(train, self._measure(pl_module, _to_device(batch, device), fitter))
        return _cat(clean), _cat(corrupted), _cat(train)

    def check_calibration_size(self, n_frames: int, n_modalities: int) -> None:
        """Conformal mode: ConfigError (one line, how many are needed) when the validation split
        offers fewer calibration frames than α needs — checked before training starts."""
        if self.mode != "conformal":
            return
        n = n_frames if self.calibration_frames is None else min(n_frames, self.calibration_frames)
        if self.calibration_frames is not None and n_frames > self.calibration_frames:
            n = len(episode_subsample(n_frames, self.calibration_frames))
        need = self.min_calibration_samples(self.alpha, self.split, n_modalities)
        if n < need:
            per = "" if self.split == "max" else f" (alpha/{n_modalities} per modality)"
            raise ConfigError(f"callbacks.thresholds: conformal thresholds at alpha={self.alpha:g}{per} need at "
                              f"least {need} clean calibration frames, the validation split gives {n}: use more "
                              "episodes, a larger alpha or calibration_frames, or mode=roc|quantile")

    def on_fit_start(self, trainer, pl_module) -> None:
        if getattr(pl_module, "detector", pl_module) is not pl_module:
            return
        dm = getattr(trainer, "datamodule", None)
        fitter = getattr(pl_module, "thresholds", None)
        if dm is None or not isinstance(fitter, ThresholdFitter):
            return
        try:
            n = sum(len(loader.dataset) for loader in _loaders(dm.val_dataloader()))
        except (TypeError, AttributeError, RuntimeError):
            return
        self.check_calibration_size(n, len(fitter.modalities))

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
        to refit a loaded model on other corruption kinds or under another score); returns (and
        keeps) ``self.metrics``."""
        fitter = getattr(pl_module, "thresholds", None)
        if not isinstance(fitter, ThresholdFitter):
            raise RuntimeError("ThresholdCallback needs pl_module.thresholds to be a ThresholdFitter")
        fresh = ThresholdFitter(quantile=self.quantile, modalities=fitter.modalities, score=self.score)
        val_loaders = [_subsampled(v, self.calibration_frames) for v in _loaders(val_loaders)]
        train_loaders = _loaders(train_loaders)
        memory_loaders, stats_loaders = train_loaders, train_loaders
        if fresh.memory_modalities():  # the statistics from training episodes the memory does not hold
            split = [memory_split(loader, self.memory_frames, self.max_frames) for loader in train_loaders]
            memory_loaders, stats_loaders = [a for a, _ in split], [b for _, b in split]
        was_training = pl_module.training
        pl_module.eval()
        try:
            with torch.no_grad():
                self.fit_local(pl_module, train_loaders, fresh)
                self.fit_memory(memory_loaders, fresh)
                clean, corrupted, train = self.collect(pl_module, val_loaders, stats_loaders, robot_mask, fresh)
        finally:
            pl_module.train(was_training)
        if not SCORES[self.score].legacy:
            fresh.fit_feature_stats(train)
            fresh.fit_score_scale(train)
            train = fresh.scores_from_features(train)
            clean = fresh.scores_from_features(clean)
            corrupted = fresh.scores_from_features(corrupted)
        if SCORES[self.score].legacy:
            fresh.fit_train_stats(train)
        else:  # standardised scores: their z-score statistics are 0 / 1
            for m in DROPPABLE:
                getattr(fresh, f"mean_{m}").fill_(0.0)
                getattr(fresh, f"std_{m}").fill_(1.0)
        if self.mode == "roc":
            fresh.fit_roc(clean, corrupted)
        elif self.mode == "quantile":
            fresh.fit_quantile(clean, self.quantile)
        else:
            fresh.fit_conformal(clean, self.alpha, self.split)
        state = fresh.state_dict()
        fitter.load_state_dict(state)
        fitter.quantile = self.quantile
        self.metrics = {f"detection/{k}": v for k, v in fitter.as_dict().items()}
        if fitter.fitted and corrupted:
            self.metrics.update({f"detection/auroc/{m}": v
                                 for m, v in detection_auroc(fitter, clean, corrupted).items()})
        if fitter.fitted and clean:
            det = fitter.detect(clean)
            self.metrics["detection/calibration_false_rejection"] = float((det.rejected >= 0).float().mean())
        return self.metrics

    @staticmethod
    def min_calibration_samples(alpha: float, split: str, n_modalities: int) -> int:
        """Clean calibration samples conformal mode needs (ConfigError below it)."""
        return conformal_min_samples(alpha if split == "max" else alpha / n_modalities)
