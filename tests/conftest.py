"""Shared fixtures: synthetic dataset files (fast, no simulator) and a tiny real collected dataset."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pytest

from zoo.datamodules.hdf5 import STEP_ARRAYS, Episode, EpisodeWriter, dataset_path

#: The tiny real dataset: a few short episodes from the real simulator (shared by every test session).
TINY_COLLECTION = dict(
    episodes=5, seed=0, noise=0.03,
    explore={"random_episode_fraction": 0.2, "burst_prob": 0.05, "burst_len": [3, 6],
             "rim_probe_fraction": 0.5, "rim_probe_offset": [0.002, 0.005], "rim_probe_steps": [3, 6]},
    # wide start/hole ranges so a 5-episode set still has unpaired partners ≥ 6 cm apart
    env={"render_quality": "fast", "horizon": 40, "hole_range": 0.05, "start_lateral_range": 0.05},
    progress=False,
)


def make_episode(index: int, length: int = 12, seed: int = 0, contact_every: int = 3) -> Episode:
    """A synthetic episode with the dataset's exact arrays; the end-effector sits at x = 0.1·index m."""
    rng = np.random.default_rng([seed, index])
    steps = {}
    for key, (shape, dtype) in STEP_ARRAYS.items():
        full = (length, *shape)
        if dtype == np.uint8:
            steps[key] = rng.integers(0, 256, size=full, dtype=np.uint8)
        elif dtype == np.dtype(bool):
            steps[key] = rng.random(full) > 0.5
        else:
            steps[key] = rng.normal(size=full).astype(dtype)
    steps["depth"] = rng.uniform(0.5, 1.5, size=(length, 1, 128, 128)).astype(np.float32)
    steps["proprio"][:, :3] = [0.1 * index, 0.0, 1.0]
    steps["contact"] = np.arange(length) % contact_every == 0
    steps["contact_next"] = np.roll(steps["contact"], -1)
    steps["action"] = rng.uniform(-1, 1, size=(length, 3)).astype(np.float32)
    return Episode(index=index, seed=seed, steps=steps, success=bool(index % 2), unstable=False)


def write_synthetic_dataset(data_dir, episodes: int = 6, length: int = 12, seed: int = 0):
    writer = EpisodeWriter(dataset_path(data_dir, seed), {"seed": seed, "env_config": {"synthetic": True}})
    for i in range(episodes):
        writer.write(make_episode(i, length, seed))
    writer.finish()
    return dataset_path(data_dir, seed)


def make_dm(path, **kw):
    """A set-up PegInsertionDataModule over ``path`` (batch 8, no collection)."""
    from zoo.datamodules import PegInsertionDataModule

    kw.setdefault("batch_size", 8)
    kw.setdefault("collect_if_empty", False)
    dm = PegInsertionDataModule(data_dir=str(path), **kw)
    dm.prepare_data()
    dm.setup("fit")
    return dm


@pytest.fixture
def synthetic_dataset_dir(tmp_path):
    write_synthetic_dataset(tmp_path)
    return tmp_path


@pytest.fixture(scope="session")
def tiny_dataset_dir(tmp_path_factory):
    """A directory holding a tiny dataset collected from the real simulator (5 episodes × ≤ 40 steps)."""
    from zoo.collect import collect

    data_dir = tmp_path_factory.mktemp("tiny_dataset")
    collect(data_dir, **TINY_COLLECTION)
    return data_dir
