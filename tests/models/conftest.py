"""Model-test helpers: a synthetic contract DataModule (no simulator, no files)."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader, Dataset

from zoo.datamodules.contract import random_batch
from zoo.datamodules.normalization import SensorNormalizer


class _Samples(Dataset):
    def __init__(self, n: int, seed: int) -> None:
        self.batch = random_batch(n, torch.Generator().manual_seed(seed))
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i):
        return {k: v[i] for k, v in self.batch.items()}


class SyntheticDataModule(L.LightningDataModule):
    """Contract batches from ``random_batch``; exposes ``normalizer`` and ``robot_mask`` like
    :class:`zoo.datamodules.PegInsertionDataModule`."""

    def __init__(self, n_train: int = 8, n_val: int = 4, batch_size: int = 2, seed: int = 0, **_) -> None:
        super().__init__()
        self.n_train, self.n_val, self.batch_size, self.seed = n_train, n_val, batch_size, seed
        self.normalizer = SensorNormalizer()
        self.normalizer.set_stats({
            "rgb_min": [0.0] * 3, "rgb_max": [255.0] * 3, "depth_min": [0.5], "depth_max": [2.0],
            "force_lo": [-10.0] * 6, "force_hi": [10.0] * 6,
            "proprio_mean": [0.1] * 6, "proprio_std": [2.0] * 6,
        })
        self.robot_mask = torch.zeros(1, 128, 128, dtype=torch.bool)
        self.robot_mask[:, 40:90, 30:100] = True

    def train_dataloader(self):
        return DataLoader(_Samples(self.n_train, self.seed), batch_size=self.batch_size, shuffle=True)

    def val_dataloader(self):
        return DataLoader(_Samples(self.n_val, self.seed + 1), batch_size=self.batch_size)


@pytest.fixture
def synthetic_dm():
    """The :class:`SyntheticDataModule` class (call it with sizes)."""
    return SyntheticDataModule
