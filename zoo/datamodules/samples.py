"""One split of the dataset as a torch ``Dataset`` of batch-contract samples (un-batched):
:class:`PegInsertionSplit` reads images from the HDF5 files (opened lazily per worker), normalises
every sensor and draws each sample's unpaired partner (force and proprio of another episode whose
end-effector is ≥ ``unpaired_min_distance`` away). Importable from
:mod:`zoo.datamodules.peg_insertion` as before.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from zoo.datamodules.episodes import SampleTable
from zoo.datamodules.hdf5 import open_dataset
from zoo.datamodules.normalization import SensorNormalizer
from zoo.errors import DatasetError

__all__ = ["PegInsertionSplit"]

_WARNED: set[str] = set()  # one-time warnings already given
_IMAGE_KEYS = ("rgb", "depth", "flow", "flow_mask")  # per-step arrays read from an episode's group


class PegInsertionSplit(Dataset):
    """Samples of one split as contract dicts (un-batched). HDF5 files open lazily per worker."""

    def __init__(self, table: SampleTable, normalizer: SensorNormalizer, unpaired_min_distance: float,
                 seed: int, random_unpaired: bool, partners: SampleTable | None = None):
        self.table = table
        self.partners = table if partners is None else partners
        self.normalizer = normalizer
        self.min_distance = float(unpaired_min_distance)
        self.seed = seed
        self.random_unpaired = random_unpaired
        self._files: dict[str, object] = {}
        self._groups: dict[tuple[str, str], dict[str, object]] = {}  # (file, episode) -> its image datasets

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_files"], state["_groups"] = {}, {}  # h5py handles do not cross process boundaries
        return state

    def __len__(self) -> int:
        return len(self.table)

    def _group(self, i: int) -> dict[str, object]:
        """Sample i's episode's image datasets {rgb, depth, flow, flow_mask} (h5py), looked up once per
        episode: h5py's name lookups cost as much as a third of the image reads (a cProfile of the
        threshold fit's passes, bench/README.md session 21)."""
        ref = self.table.episodes[self.table.episode[i]]
        datasets = self._groups.get((ref.path, ref.group))
        if datasets is None:
            f = self._files.get(ref.path)
            if f is None:
                f = self._files[ref.path] = open_dataset(ref.path)
            group = f["episodes"][ref.group]
            datasets = self._groups[(ref.path, ref.group)] = {k: group[k] for k in _IMAGE_KEYS}
        return datasets

    def unpaired_index(self, i: int) -> int:
        """Index into ``self.partners`` of a sample of another episode whose end-effector is
        ≥ ``unpaired_min_distance`` from sample i's; when there is none (a small or narrow dataset),
        the farthest sample of another episode (of the same episode when the pool has one episode
        only), with one warning."""
        if self.random_unpaired:
            rng = np.random.default_rng(int(torch.randint(0, 2**62, ()).item()))
        else:  # evaluation splits: the same partner every time
            rng = np.random.default_rng([self.seed, i])
        own_episode = self.table.episode_key[self.table.episode[i]]
        own_ee = self.table.ee[i]
        pool = self.partners
        ee, episode = pool.ee, pool.episode_key[pool.episode]
        for j in rng.integers(0, len(pool), size=32):
            if episode[j] != own_episode and np.linalg.norm(ee[j] - own_ee) >= self.min_distance:
                return int(j)
        ok = np.flatnonzero((episode != own_episode) & (np.linalg.norm(ee - own_ee, axis=1) >= self.min_distance))
        if len(ok) == 0:
            return self._farthest_partner(i, own_episode, own_ee, ee, episode)
        return int(rng.choice(ok))

    def _farthest_partner(self, i: int, own_episode: str, own_ee: np.ndarray, ee: np.ndarray,
                          episode: np.ndarray) -> int:
        pool = np.flatnonzero(episode != own_episode)
        where = "another episode"
        if len(pool) == 0:  # a single-episode pool: the farthest frame of the same episode
            pool = np.flatnonzero(np.linalg.norm(ee - own_ee, axis=1) > 0)
            where = "the same episode (the split has one episode)"
        if len(pool) == 0:
            raise DatasetError(f"no unpaired partner for sample {i}: every sample of the split sits at the same "
                               f"end-effector position (is the dataset degenerate?)")
        data_dir = Path(self.table.episodes[0].path).parent
        message = (f"{data_dir}: some samples have no unpaired partner ≥ {self.min_distance} m away (a small or "
                   f"narrow dataset): using the farthest frame of {where} instead")
        if message not in _WARNED:  # once per process, whichever split or sample meets it first
            _WARNED.add(message)
            warnings.warn(message, stacklevel=3)
        return int(pool[np.argmax(np.linalg.norm(ee[pool] - own_ee, axis=1))])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        i = int(i)
        t = int(self.table.step[i])
        g = self._group(i)
        j = self.unpaired_index(i)
        a, p = self.table.arrays, self.partners.arrays
        norm = self.normalizer
        one = lambda x: torch.from_numpy(np.asarray(x))[None]  # noqa: E731  add a batch dim for the normalizer
        return {
            "rgb": norm.rgb(one(g["rgb"][t]))[0],
            "depth": norm.depth(one(g["depth"][t]))[0],
            "force": norm.force(one(a["force"][i]))[0],
            "proprio": norm.proprio(one(a["proprio"][i]))[0],
            "action": torch.from_numpy(a["action"][i].astype(np.float32)),
            "flow": torch.from_numpy(g["flow"][t].astype(np.float32)),
            "flow_mask": torch.from_numpy(g["flow_mask"][t].astype(np.float32)),
            "contact": torch.tensor(float(a["contact"][i])),
            "contact_next": torch.tensor(float(a["contact_next"][i])),
            "ee_next": norm.position(one(a["ee_next"][i]))[0],
            "unpaired_force": norm.force(one(p["force"][j]))[0],
            "unpaired_proprio": norm.proprio(one(p["proprio"][j]))[0],
        }
