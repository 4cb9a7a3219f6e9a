import h5py
import numpy as np
import pytest

from tests.conftest import make_episode, write_synthetic_dataset
from zoo.datamodules.hdf5 import (
    EPISODES,
    EpisodeWriter,
    complete_episodes,
    dataset_path,
    journal_dir,
    open_dataset,
    read_episode_group,
)
from zoo.errors import DatasetError

ATTRS = {"seed": 0, "env_config": {"synthetic": True}}


def test_round_trip_keeps_every_array(tmp_path):
    ep = make_episode(3)
    writer = EpisodeWriter(tmp_path / "d.h5", ATTRS)
    writer.write(ep)
    with open_dataset(tmp_path / "d.h5") as f:
        back = read_episode_group(f[EPISODES]["ep_000003"])
        assert f["robot_mask"].shape == (1, 128, 128)
        assert f[EPISODES]["ep_000003"]["rgb"].chunks == (1, 3, 128, 128)
        assert f[EPISODES]["ep_000003"]["rgb"].compression == "gzip"
    assert back.index == 3 and back.length == ep.length
    for key, arr in ep.steps.items():
        np.testing.assert_array_equal(back.steps[key], arr, err_msg=key)


def test_resume_keeps_finished_episodes_without_duplicates(tmp_path):
    path = tmp_path / "d.h5"
    w = EpisodeWriter(path, ATTRS)
    for i in range(3):
        w.write(make_episode(i))
    w.close()  # the first run ends without finishing (its process exits): the directory lock goes
    w2 = EpisodeWriter(path, ATTRS)
    assert w2.done == {0, 1, 2}
    w2.write(make_episode(1))  # rewriting an index replaces it, never duplicates
    w2.write(make_episode(3))
    w2.finish()
    with open_dataset(path) as f:
        assert sorted(complete_episodes(f)) == [0, 1, 2, 3]
        assert len(f[EPISODES]) == 4
    assert not journal_dir(path).exists()


def test_damaged_main_file_is_rebuilt_from_journal(tmp_path):
    path = tmp_path / "d.h5"
    w = EpisodeWriter(path, ATTRS)
    for i in range(3):
        w.write(make_episode(i))
    # simulate kill -9 during an append: the main file is cut short
    size = path.stat().st_size
    with open(path, "r+b") as fh:
        fh.truncate(size // 3)
    w.close()
    w2 = EpisodeWriter(path, ATTRS)
    assert w2.done == {0, 1, 2}
    with open_dataset(path) as f:
        np.testing.assert_array_equal(f[EPISODES]["ep_000002"]["rgb"][()], make_episode(2).steps["rgb"])
    assert path.with_name(path.name + ".damaged").exists()  # nothing is thrown away


def test_extending_a_finished_run_is_journal_protected(tmp_path):
    path = write_synthetic_dataset(tmp_path, episodes=3)
    assert not journal_dir(path).exists()
    EpisodeWriter(path, ATTRS)
    assert len(list(journal_dir(path).glob("ep_*.h5"))) == 3


def test_incomplete_group_is_ignored(tmp_path):
    path = write_synthetic_dataset(tmp_path, episodes=3)
    with h5py.File(path, "a") as f:
        f[EPISODES]["ep_000001"].attrs["complete"] = False
    with open_dataset(path) as f:
        assert sorted(complete_episodes(f)) == [0, 2]


def test_foreign_and_truncated_files_fail_with_one_line_naming_the_file(tmp_path):
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(DatasetError, match="foreign.h5.*not a zoo"):
        open_dataset(foreign)
    with pytest.raises(DatasetError, match="foreign.h5"):
        EpisodeWriter(foreign, ATTRS)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    with pytest.raises(DatasetError, match="junk.h5.*not a readable HDF5"):
        open_dataset(junk)
    with pytest.raises(DatasetError, match="missing.h5"):
        open_dataset(tmp_path / "missing.h5")


def test_writer_refuses_to_mix_runs(tmp_path):
    path = dataset_path(tmp_path, 0)
    EpisodeWriter(path, ATTRS).write(make_episode(0))
    with pytest.raises(DatasetError, match="different env_config"):
        EpisodeWriter(path, {"seed": 0, "env_config": {"synthetic": False}})


def test_unstable_episodes_are_recorded_not_written(tmp_path):
    path = tmp_path / "d.h5"
    w = EpisodeWriter(path, ATTRS)
    w.write(make_episode(0))
    w.mark_unstable(1)
    w.close()
    w2 = EpisodeWriter(path, ATTRS)  # a resumed run skips it
    assert w2.unstable == {1} and w2.done == {0}
    with open_dataset(path) as f:
        assert sorted(complete_episodes(f)) == [0]
