"""The dataset's episodes as the DataModule sees them: the complete episodes of every ``*.h5`` file
of a directory (:class:`EpisodeRef`, :func:`index_episodes`), their deterministic train/val/test split
(:func:`split_episodes`), the small per-sample arrays of a split held in memory (:class:`SampleTable`;
images stay on disk) and the normalisation statistics fitted on the training split
(:func:`fit_statistics`). Every name is importable from :mod:`zoo.datamodules.peg_insertion` as before.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zoo.datamodules.hdf5 import STEP_ARRAYS, complete_episodes, open_dataset
from zoo.datamodules.normalization import FORCE_PERCENTILES, PROPRIO_COLUMNS
from zoo.errors import ConfigError, DatasetError

__all__ = ["SPLITS", "EpisodeRef", "SampleTable", "dataset_files", "fit_statistics", "index_episodes",
           "split_episodes"]

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class EpisodeRef:
    path: str
    group: str
    length: int


def _as_path(data_dir) -> Path:
    if data_dir is None or str(data_dir) == "":
        raise ConfigError("data.dir is not set: give the dataset directory, e.g. data.dir=data/default")
    path = Path(str(data_dir)).expanduser()
    if path.exists() and not path.is_dir():
        raise ConfigError(f"data.dir={data_dir} is a file, not a directory: give the folder holding the *.h5 files")
    return path


def dataset_files(data_dir) -> list[Path]:
    return sorted(_as_path(data_dir).glob("*.h5"))


def index_episodes(data_dir) -> list[EpisodeRef]:
    """Every complete episode of every dataset file in ``data_dir`` (errors name the bad file)."""
    refs = []
    for path in dataset_files(data_dir):
        with open_dataset(path) as f:
            for name in sorted(complete_episodes(f).values()):
                group = f["episodes"][name]
                missing = [k for k in STEP_ARRAYS if k not in group]
                if missing:
                    raise DatasetError(f"{path}: episode {name} lacks arrays {missing}")
                refs.append(EpisodeRef(str(path), name, int(group.attrs["length"])))
    return refs


def split_episodes(refs: Sequence[EpisodeRef], fractions: Sequence[float], seed: int) -> dict[str, list[EpisodeRef]]:
    """Episode-level train/val/test split, deterministic from ``seed``; each split gets ≥ 1 episode."""
    if len(fractions) != 3 or any(f < 0 for f in fractions) or not np.isclose(sum(fractions), 1.0):
        raise ConfigError(f"data.split_fractions must be three non-negative numbers summing to 1, got {list(fractions)}")
    n = len(refs)
    if n < 3:
        raise DatasetError(f"{n} complete episode(s) found: at least 3 are needed for train/val/test splits")
    order = np.random.default_rng(seed).permutation(n)
    n_val = max(1, int(round(fractions[1] * n)))
    n_test = max(1, int(round(fractions[2] * n)))
    n_train = n - n_val - n_test
    if n_train < 1:
        raise DatasetError(f"{n} episodes are too few for split fractions {list(fractions)}")
    parts = np.split(order, [n_train, n_train + n_val])
    return {name: [refs[i] for i in sorted(idx)] for name, idx in zip(SPLITS, parts, strict=True)}


class SampleTable:
    """Per-sample small arrays of one split, loaded into memory (images stay on disk).

    ``keep``: per episode, a (length,) bool mask of the frames to use (the others are left out,
    e.g. frames with bad values under ``data.bad_data=drop``); episodes not in it keep every frame.
    """

    KEYS = ("force", "proprio", "action", "contact", "contact_next", "ee_next")

    def __init__(self, episodes: Sequence[EpisodeRef], keep: Mapping[EpisodeRef, np.ndarray] | None = None):
        keep = keep or {}
        self.episodes = list(episodes)
        #: a dataset-wide episode identity per sample (path, group), to tell episodes of two tables apart
        self.episode_key = np.array([f"{r.path}::{r.group}" for r in self.episodes])
        cols: dict[str, list[np.ndarray]] = {k: [] for k in self.KEYS}
        ep_index, step = [], []
        for e_i, ref in enumerate(self.episodes):
            rows = np.flatnonzero(keep[ref]) if ref in keep else np.arange(ref.length)
            with open_dataset(ref.path) as f:
                g = f["episodes"][ref.group]
                for k in self.KEYS:
                    values = g[k][()]
                    cols[k].append(values if len(rows) == ref.length else values[rows])
            ep_index.append(np.full(len(rows), e_i))
            step.append(rows)
        self.arrays = {k: np.concatenate(v) for k, v in cols.items()}
        self.episode = np.concatenate(ep_index)
        self.step = np.concatenate(step)

    def subset(self, episodes: Sequence[EpisodeRef]) -> SampleTable:
        """The rows of ``episodes`` (all in this table), without reading the files again."""
        position = {ref: i for i, ref in enumerate(self.episodes)}
        picked = [position[ref] for ref in episodes]
        rows = np.concatenate([np.flatnonzero(self.episode == i) for i in picked])
        out = object.__new__(SampleTable)
        out.episodes = list(episodes)
        out.episode_key = self.episode_key[picked]
        out.arrays = {k: v[rows] for k, v in self.arrays.items()}
        renumber = np.full(len(self.episodes), -1)
        renumber[picked] = np.arange(len(picked))
        out.episode = renumber[self.episode[rows]]
        out.step = self.step[rows]
        return out

    def __len__(self) -> int:
        return len(self.step)

    @property
    def in_contact(self) -> np.ndarray:
        return self.arrays["contact"] | self.arrays["contact_next"]

    @property
    def ee(self) -> np.ndarray:
        return self.arrays["proprio"][:, :3]


def fit_statistics(table: SampleTable) -> dict[str, np.ndarray]:
    """Normalisation statistics from a (training) split: image/depth min–max, F/T percentiles, proprio moments."""
    rgb_min, rgb_max = np.full(3, np.inf), np.full(3, -np.inf)
    depth_min, depth_max = np.inf, -np.inf
    for e_i, ref in enumerate(table.episodes):
        rows = table.step[table.episode == e_i]  # the frames kept (all, unless bad ones were dropped)
        if not len(rows):
            continue
        with open_dataset(ref.path) as f:
            g = f["episodes"][ref.group]
            rgb = g["rgb"][()]
            depth = g["depth"][()]
        if len(rows) != len(rgb):
            rgb, depth = rgb[rows], depth[rows]
        rgb_min = np.minimum(rgb_min, rgb.min(axis=(0, 2, 3)))
        rgb_max = np.maximum(rgb_max, rgb.max(axis=(0, 2, 3)))
        depth_min, depth_max = min(depth_min, float(depth.min())), max(depth_max, float(depth.max()))
    force = table.arrays["force"].reshape(-1, 6)
    lo, hi = np.percentile(force, FORCE_PERCENTILES, axis=0)
    proprio = table.arrays["proprio"][:, list(PROPRIO_COLUMNS)]
    return {
        "rgb_min": rgb_min, "rgb_max": rgb_max,
        "depth_min": np.array([depth_min]), "depth_max": np.array([depth_max]),
        "force_lo": lo, "force_hi": hi,
        "proprio_mean": proprio.mean(axis=0), "proprio_std": proprio.std(axis=0) + 1e-6,
    }
