"""The one LightningDataModule every zoo model trains on.

``PegInsertionDataModule(data_dir=…)`` reads every ``*.h5`` dataset file in ``data_dir``
(:mod:`zoo.datamodules.hdf5`), splits by episode (deterministic from ``split_seed``), fits the
normalisation on the training split only (:class:`~zoo.datamodules.normalization.SensorNormalizer`)
and yields batches of the contract in :mod:`zoo.datamodules.contract`.

* Training batches are drawn with contact-weighted sampling: a share ``contact_fraction`` of each
  epoch's samples is in contact (at t or t+1), the rest in free space.
* Every sample carries an unpaired partner for the pairing head: force and proprio of a sample from
  another episode whose end-effector is at least ``unpaired_min_distance`` away. Training samples
  draw partners from the training split only; validation/test samples (whose splits may hold a
  single episode) from the whole dataset, always the same partner for the same sample.
* ``robot_mask`` is the union of robot pixels over every frame of every file, (1,128,128) bool.

With no dataset in ``data_dir`` and ``collect_if_empty`` set, ``prepare_data`` collects the
embedded default (``default_collection``) there first.

Where: the DataModule here; the episode index, split, per-sample table and statistics in
:mod:`zoo.datamodules.episodes`; the split's ``Dataset`` (:class:`PegInsertionSplit`, unpaired
partners) in :mod:`zoo.datamodules.samples`. Every name is importable from here as before.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping, Sequence

import lightning as L
import numpy as np
import torch
from omegaconf import OmegaConf
from torch.utils.data import DataLoader, WeightedRandomSampler

from zoo.config_values import check_int, check_workers
from zoo.datamodules.checks import BadDataReport, check_episode, check_mode, limits_for
from zoo.datamodules.episodes import (
    SPLITS,  # noqa: F401
    EpisodeRef,
    SampleTable,
    _as_path,
    dataset_files,
    fit_statistics,
    index_episodes,
    split_episodes,
)
from zoo.datamodules.hdf5 import dataset_path, journal_dir, open_dataset
from zoo.datamodules.normalization import SensorNormalizer
from zoo.datamodules.samples import PegInsertionSplit
from zoo.errors import ConfigError, DatasetError

#: The arrays a training sample is made of that can hold bad values (rgb is uint8): checked per
#: episode when the DataModule sets up (:mod:`zoo.datamodules.checks`).
CHECKED_ARRAYS = ("depth", "force", "proprio", "action", "ee_next", "flow")


class PegInsertionDataModule(L.LightningDataModule):
    """Episode-split, training-normalised peg-insertion samples in the batch contract.

    Args:
        data_dir: directory of ``*.h5`` dataset files (Hydra key ``data.dir``; ``dir`` is an alias).
        batch_size: samples per batch.
        num_workers: DataLoader worker processes.
        split_fractions: train/val/test shares of the episodes.
        split_seed: seed of the episode split and of the evaluation splits' unpaired partners.
        contact_fraction: share of contact samples drawn per training epoch.
        unpaired_min_distance: minimum end-effector distance (m) of an unpaired partner.
        collect_if_empty: collect ``default_collection`` into ``data_dir`` when it holds no dataset.
        default_collection: keyword arguments of :func:`zoo.collect.collect` for the embedded default.
        collect_workers: processes that collect it (``"auto"``: one per CPU core); the dataset is
            the same for any count, so it is not part of ``default_collection``.
        bad_data: ``"refuse"`` (default): an episode with a non-finite or out-of-range value (see
            :mod:`zoo.datamodules.checks`) is a one-line :class:`DatasetError` naming file, episode,
            array and count; ``"drop"``: its bad frames are left out and one warning says how many
            (``self.dropped``). Splits are drawn before dropping, so they stay those of the clean data.
        pin_memory: page-locked batches; ``None`` (default): when the attached Trainer runs on CUDA.
    """

    def __init__(
        self,
        data_dir: str | None = None,
        batch_size: int = 64,
        num_workers: int = 0,
        split_fractions: Sequence[float] = (0.8, 0.1, 0.1),
        split_seed: int = 0,
        contact_fraction: float = 0.5,
        unpaired_min_distance: float = 0.06,
        collect_if_empty: bool = True,
        default_collection: Mapping | None = None,
        collect_workers: int | str = 1,
        dir: str | None = None,  # noqa: A002  the Hydra key users type is data.dir
        bad_data: str = "refuse",
        pin_memory: bool | None = None,
    ):
        super().__init__()
        if data_dir is not None and dir is not None and str(data_dir) != str(dir):
            raise ConfigError(f"data_dir={data_dir!r} and dir={dir!r} disagree; give one")
        self.data_dir = _as_path(data_dir if data_dir is not None else dir)
        check_int(batch_size, "data.batch_size", minimum=1)
        check_int(num_workers, "data.num_workers", minimum=0)
        check_int(split_seed, "data.split_seed", minimum=0)
        self.bad_data = check_mode(bad_data)
        self.dropped = BadDataReport()
        if not 0.0 <= float(contact_fraction) <= 1.0:
            raise ConfigError(f"data.contact_fraction must be in [0, 1], got {contact_fraction!r}")
        if float(unpaired_min_distance) < 0:
            raise ConfigError(f"data.unpaired_min_distance must be ≥ 0, got {unpaired_min_distance!r}")
        self.batch_size = int(batch_size)
        self.num_workers = int(num_workers)
        self.pin_memory = pin_memory  # None: pinned when the attached Trainer runs on CUDA
        self.split_fractions = tuple(float(f) for f in split_fractions)
        self.split_seed = int(split_seed)
        self.contact_fraction = float(contact_fraction)
        self.unpaired_min_distance = float(unpaired_min_distance)
        self.collect_if_empty = bool(collect_if_empty)
        if OmegaConf.is_config(default_collection):  # instantiated from Hydra: plain containers for JSON
            default_collection = OmegaConf.to_container(default_collection, resolve=True)
        self.default_collection = dict(default_collection or {})
        self.collect_workers = check_workers(collect_workers, "data.collect_workers")
        self.normalizer = SensorNormalizer()
        self.robot_mask = torch.zeros(1, 128, 128, dtype=torch.bool)
        self.splits: dict[str, list[EpisodeRef]] = {}
        self.datasets: dict[str, PegInsertionSplit] = {}

    # -- data on disk ---------------------------------------------------------------------
    def _default_run_unfinished(self) -> bool:
        """The embedded default's file is here with its journal: a collection was interrupted."""
        if not self.default_collection:
            return False
        path = dataset_path(self.data_dir, int(self.default_collection.get("seed", 0)))
        return journal_dir(path).is_dir()

    def _check_default_is_current(self) -> None:
        """A file that was collected as the embedded default (same collection settings) but with
        environment settings the default no longer has (e.g. an older ``hole_range``) is stale:
        training on it would silently describe another task."""
        want = dict(self.default_collection)
        want_env = want.pop("env", None) or {}
        path = dataset_path(self.data_dir, int(want.get("seed", 0)))
        if not path.is_file() or not want_env:
            return
        with open_dataset(path) as f:
            collected = json.loads(f.attrs.get("collect_config", "{}"))
            env = json.loads(f.attrs.get("env_config", "{}"))
        if any(collected.get(k) != v for k, v in want.items()):
            return  # collected with other settings on purpose: not the embedded default
        stale = {k: (env.get(k), v) for k, v in want_env.items() if k in env and env[k] != v}
        if stale:
            diff = ", ".join(f"env.{k}={old!r} (default now {new!r})" for k, (old, new) in stale.items())
            raise DatasetError(f"{path} is an older embedded default dataset: {diff}; move it aside "
                               f"(or choose another data.dir) to collect the current default")

    def prepare_data(self) -> None:
        if self.collect_if_empty and self.default_collection:
            self._check_default_is_current()
        if dataset_files(self.data_dir) and not (self.collect_if_empty and self._default_run_unfinished()):
            return
        if not self.collect_if_empty:
            raise DatasetError(f"{self.data_dir} holds no *.h5 dataset (and data.collect_if_empty is false)")
        if not self.default_collection:
            raise ConfigError("data.default_collection is empty: nothing to collect into an empty data.dir")
        # zoo.collect writes this package's format (zoo.datamodules.hdf5) and runs the simulator: imported
        # here, where a collection starts, since a top-level import would close zoo.collect → zoo.datamodules
        # → zoo.collect (tests patch zoo.collect.collect, which this lookup also keeps working)
        from zoo.collect import collect

        verb = "resuming" if self._default_run_unfinished() else "holds no dataset: collecting"
        print(f"{self.data_dir} {verb} the embedded default ({self.default_collection.get('episodes')} episodes)")
        collect(self.data_dir, **self.default_collection, workers=self.collect_workers)

    def setup(self, stage: str | None = None) -> None:
        if self.datasets:
            return
        if not self.data_dir.is_dir():
            raise DatasetError(f"data directory {self.data_dir} does not exist")
        refs = index_episodes(self.data_dir)
        if not refs:
            raise DatasetError(f"{self.data_dir} holds no complete episode")
        self.splits = split_episodes(refs, self.split_fractions, self.split_seed)
        keep = self._check_episodes(refs)
        if keep:  # bad_data=drop dropped frames: episodes left with none leave their split
            refs = [r for r in refs if r not in keep or keep[r].any()]
            self.splits = {name: [r for r in eps if r in refs] for name, eps in self.splits.items()}
            self.dropped.warn(str(self.data_dir))
            empty = [name for name, eps in self.splits.items() if not eps]
            if empty:
                raise DatasetError(f"{self.data_dir}: after dropping bad frames the {'/'.join(empty)} split has no "
                                   f"episode left ({self.dropped.summary()})")
        everything = SampleTable(refs, keep)  # one read of the small per-sample arrays
        tables = {name: everything.subset(eps) for name, eps in self.splits.items()}
        self._set_statistics(tables["train"])
        self.robot_mask = self._union_robot_mask()
        for name, table in tables.items():
            train = name == "train"
            self.datasets[name] = PegInsertionSplit(
                table, self.normalizer, self.unpaired_min_distance, self.split_seed,
                random_unpaired=train, partners=table if train else everything,
            )

    def _check_episodes(self, refs: Sequence[EpisodeRef]) -> dict[EpisodeRef, np.ndarray]:
        """Every episode's :data:`CHECKED_ARRAYS` (:mod:`zoo.datamodules.checks`): refuse (raise) or,
        with ``bad_data="drop"``, the keep-masks of the episodes that lost frames."""
        keep: dict[EpisodeRef, np.ndarray] = {}
        self.dropped = BadDataReport()
        by_file: dict[str, list[EpisodeRef]] = {}
        for ref in refs:
            by_file.setdefault(ref.path, []).append(ref)
        for path, file_refs in by_file.items():
            with open_dataset(path) as f:
                limits = limits_for(json.loads(f.attrs.get("env_config", "{}") or "{}"))
                for ref in file_refs:
                    g = f["episodes"][ref.group]
                    arrays = {k: g[k][()] for k in CHECKED_ARRAYS}
                    mask = check_episode(arrays, f"{path}: episode {ref.group}", self.bad_data, limits, self.dropped)
                    if not mask.all():
                        keep[ref] = mask
        return keep

    def _set_statistics(self, train: SampleTable) -> None:
        """Fit the normaliser on the training split; a non-finite statistic names its first bad episode."""
        stats = fit_statistics(train)
        bad = [k for k, v in stats.items() if not np.isfinite(v).all()]
        if bad:
            key = bad[0].rsplit("_", 1)[0]
            where = f"the training split of {self.data_dir}"
            for e_i, ref in enumerate(train.episodes):
                rows = train.episode == e_i
                if key in train.arrays and not np.isfinite(train.arrays[key][rows]).all():
                    where = f"{ref.path}: episode {ref.group}"
                    break
            raise DatasetError(f"normalisation statistic {bad[0]!r} is not finite: {where} holds non-finite {key} "
                               f"values (data.bad_data=drop skips bad frames)")
        self.normalizer.set_stats(stats)

    def _union_robot_mask(self) -> torch.Tensor:
        mask = np.zeros((1, 128, 128), bool)
        for path in dataset_files(self.data_dir):
            with open_dataset(path) as f:
                if "robot_mask" in f:
                    mask |= f["robot_mask"][()]
        if not mask.any():
            warnings.warn(f"{self.data_dir}: the dataset robot mask is empty", stacklevel=2)
        return torch.from_numpy(mask)

    # -- loaders --------------------------------------------------------------------------
    def contact_weights(self) -> torch.Tensor:
        """Per-sample weights of the training split giving ``contact_fraction`` of contact samples."""
        contact = self.datasets["train"].table.in_contact
        n_contact = int(contact.sum())
        n_free = len(contact) - n_contact
        if n_contact == 0 or n_free == 0:
            warnings.warn(
                f"training split has {n_contact} contact and {n_free} free-space samples: uniform sampling",
                stacklevel=2,
            )
            return torch.ones(len(contact), dtype=torch.double)
        w = np.where(contact, self.contact_fraction / n_contact, (1 - self.contact_fraction) / n_free)
        return torch.from_numpy(w)

    def strided_dataloader(self, split: str, stride: int) -> DataLoader:
        """The ``split``'s loader in table order over every ``stride``-th sample (every episode
        still represented; a faster evaluation)."""
        if split not in self.datasets:
            raise RuntimeError("call setup() before asking for a dataloader")
        return self._loader(split, sampler=range(0, len(self.datasets[split]), int(stride)))

    def _loader(self, split: str, sampler=None) -> DataLoader:
        if split not in self.datasets:
            raise RuntimeError("call setup() before asking for a dataloader")
        return DataLoader(
            self.datasets[split], batch_size=self.batch_size, sampler=sampler, shuffle=False,
            num_workers=self.num_workers, persistent_workers=self.num_workers > 0,
            pin_memory=self._pin_memory(),
        )

    def _pin_memory(self) -> bool:
        if self.pin_memory is not None:
            return bool(self.pin_memory)
        trainer = getattr(self, "trainer", None)
        strategy = getattr(trainer, "strategy", None) if trainer is not None else None
        return strategy is not None and strategy.root_device.type == "cuda"

    def train_dataloader(self) -> DataLoader:
        weights = self.contact_weights()
        return self._loader("train", WeightedRandomSampler(weights, num_samples=len(weights), replacement=True))

    def val_dataloader(self) -> DataLoader:
        return self._loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._loader("test")

    def summary(self) -> dict[str, object]:
        """Split sizes (episodes, samples) and the fitted statistics, JSON-serialisable."""
        return {
            "data_dir": str(self.data_dir),
            "splits": {k: {"episodes": len(v), "samples": len(self.datasets[k])} for k, v in self.splits.items()},
            "normalization": self.normalizer.stats(),
            "robot_mask_pixels": int(self.robot_mask.sum()),
        }

    def __repr__(self) -> str:
        return f"PegInsertionDataModule({json.dumps({'data_dir': str(self.data_dir), 'batch_size': self.batch_size})})"
