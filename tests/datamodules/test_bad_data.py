"""Issue 13: bad data is validated where it enters the DataModule (refuse, or drop and report)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch

from tests.conftest import make_dm, make_episode, write_synthetic_dataset
from zoo.datamodules import PegInsertionDataModule
from zoo.datamodules.checks import check_episode, limits_for
from zoo.datamodules.hdf5 import EpisodeWriter, dataset_path
from zoo.datamodules.peg_insertion import SampleTable
from zoo.errors import ConfigError, DatasetError


def inject(path, episode: str, key: str, index, value) -> None:
    with h5py.File(path, "a") as f:
        ds = f["episodes"][episode][key]
        arr = ds[()]
        arr[index] = value
        ds[...] = arr


@pytest.mark.parametrize("key, index, value, count, what", [
    ("depth", (slice(0, 3), 0, slice(0, 10), slice(0, 10)), np.nan, 300, "300 non-finite value(s) in 3 frame(s)"),
    ("force", (4, 7, 2), np.inf, 1, "1 non-finite value(s) in 1 frame(s)"),
    ("force", (4, 7, 2), 1e6, 1, "1 value(s) outside [-10000, 10000] in 1 frame(s)"),
    ("proprio", (2, 0), np.nan, 1, "1 non-finite value(s)"),
    ("flow", (1, 0, 5, 5), np.inf, 1, "1 non-finite value(s)"),
    ("action", (0, 1), 3.0, 1, "outside"),
])
def test_bad_values_are_refused_naming_file_episode_key_and_count(tmp_path, key, index, value, count, what):
    path = write_synthetic_dataset(tmp_path)
    inject(path, "ep_000003", key, index, value)
    with pytest.raises(DatasetError) as err:
        make_dm(tmp_path)
    msg = str(err.value)
    assert "\n" not in msg
    assert str(path) in msg and "episode ep_000003" in msg and f"{key} has" in msg and what in msg
    assert "data.bad_data=drop" in msg


def test_drop_leaves_out_the_bad_frames_and_says_how_many(tmp_path, capsys):
    path = write_synthetic_dataset(tmp_path)
    inject(path, "ep_000002", "depth", (slice(0, 3), 0, slice(0, 10), slice(0, 10)), np.nan)
    inject(path, "ep_000004", "force", (5, 0, 0), np.inf)
    dm = make_dm(tmp_path, bad_data="drop")
    err = capsys.readouterr().err.strip().splitlines()
    warn = [line for line in err if "bad_data=drop" in line]
    assert len(warn) == 1 and "dropped 4 frame(s)" in warn[0] and "in 2 episode(s)" in warn[0]
    assert dm.dropped.frames == 4 and dm.dropped.keys == {"depth": 3, "force": 1}
    # the split is that of the clean data (drawn before dropping), the bad frames are gone
    clean = make_dm(write_synthetic_dataset(tmp_path / "clean").parent)
    assert {k: [r.group for r in v] for k, v in dm.splits.items()} == \
        {k: [r.group for r in v] for k, v in clean.splits.items()}
    rows = {}
    for ds in dm.datasets.values():
        for e_i, ref in enumerate(ds.table.episodes):
            rows[ref.group] = ds.table.step[ds.table.episode == e_i].tolist()
    assert rows["ep_000002"] == list(range(3, 12)) and rows["ep_000004"] == [t for t in range(12) if t != 5]
    assert sum(len(v) for v in rows.values()) == 6 * 12 - 4
    # nothing non-finite reaches a batch or the statistics
    assert all(np.isfinite(v).all() for v in dm.normalizer.stats().values())
    for loader in (dm.train_dataloader(), dm.val_dataloader(), dm.test_dataloader()):
        for batch in loader:
            for k, v in batch.items():
                assert torch.isfinite(v).all(), k


def test_an_episode_left_with_no_frame_leaves_its_split_or_fails_in_one_line(tmp_path):
    path = write_synthetic_dataset(tmp_path)
    clean = make_dm(tmp_path)
    train, val = clean.splits["train"][0].group, clean.splits["val"][0].group
    inject(path, train, "proprio", (slice(None), 3), np.nan)  # every frame
    dm = make_dm(tmp_path, bad_data="drop")
    assert dm.dropped.episodes == 1
    assert train not in {r.group for refs in dm.splits.values() for r in refs}
    assert len(dm.splits["train"]) == len(clean.splits["train"]) - 1
    # a split that loses its only episode is an error, not an empty split
    inject(path, val, "proprio", (slice(None), 3), np.nan)
    with pytest.raises(DatasetError, match="split has no episode left"):
        make_dm(tmp_path, bad_data="drop")


def test_depth_range_comes_from_the_file_env_config(tmp_path):
    writer = EpisodeWriter(dataset_path(tmp_path, 0), {"seed": 0, "env_config": {"depth_range": [0.15, 0.75]}})
    for i in range(4):
        ep = make_episode(i)
        ep.steps["depth"] = np.full_like(ep.steps["depth"], 0.5)
        if i == 2:
            ep.steps["depth"][1, 0, 0, 0] = 0.9  # beyond the far plane: not a depth this camera gives
        writer.write(ep)
    writer.finish()
    with pytest.raises(DatasetError, match=r"ep_000002: depth has 1 value\(s\) outside \[0.149, 0.751\]"):
        make_dm(tmp_path)
    assert limits_for({})["depth"] == (0.0, 100.0)


def test_check_episode_masks_and_modes():
    arrays = {"force": np.zeros((5, 32, 6), np.float32), "contact": np.zeros(5, bool)}
    arrays["force"][2, 0, 0] = np.nan
    with pytest.raises(DatasetError, match="^E: force has 1 non-finite"):
        check_episode(arrays, "E")
    np.testing.assert_array_equal(check_episode(arrays, "E", "drop"), [True, True, False, True, True])


def test_normalisation_error_names_file_and_episode(synthetic_dataset_dir):
    """Issue 13 row 4: a non-finite statistic (here bypassing the episode check) names file and episode."""
    dm = make_dm(synthetic_dataset_dir)
    table = SampleTable(dm.splits["train"])
    table.arrays["force"][table.episode == 1] = np.nan
    with pytest.raises(DatasetError) as err:
        dm._set_statistics(table)
    msg = str(err.value)
    assert "force_lo" in msg and dm.splits["train"][1].group in msg and dm.splits["train"][1].path in msg


def test_bad_config_values_are_config_errors(synthetic_dataset_dir, tmp_path):
    for kw, key in [({"num_workers": -1}, "data.num_workers"), ({"batch_size": -4}, "data.batch_size"),
                    ({"bad_data": "ignore"}, "data.bad_data"), ({"split_seed": "abc"}, "data.split_seed")]:
        with pytest.raises(ConfigError, match=key):
            PegInsertionDataModule(data_dir=str(synthetic_dataset_dir), **kw)
    regular = tmp_path / "a_file"
    regular.write_text("x")
    with pytest.raises(ConfigError, match="is a file, not a directory"):
        PegInsertionDataModule(data_dir=str(regular))


def test_a_small_dataset_of_close_episodes_trains_with_one_fallback_warning(tmp_path):
    """Issue 13 row 11: 10 episodes whose end-effectors stay within 2 cm of each other."""
    writer = EpisodeWriter(dataset_path(tmp_path, 0), {"seed": 0, "env_config": {"synthetic": True}})
    for i in range(10):
        ep = make_episode(i)
        ep.steps["proprio"][:, :3] = [0.002 * i, 0.0, 1.0]
        writer.write(ep)
    writer.finish()
    dm = make_dm(tmp_path, split_fractions=(0.8, 0.1, 0.1))
    assert [len(dm.splits[s]) for s in ("train", "val", "test")] == [8, 1, 1]
    with pytest.warns(UserWarning, match="farthest frame of another episode") as caught:
        for loader in (dm.train_dataloader(), dm.val_dataloader()):
            batch = next(iter(loader))
            assert torch.isfinite(batch["unpaired_proprio"]).all()
    assert len([w for w in caught if "unpaired partner" in str(w.message)]) == 1
