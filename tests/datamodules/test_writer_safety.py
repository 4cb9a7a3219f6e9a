"""Issue 13 row 2: collection never sets a healthy file aside (directory lock, held-open files)."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import h5py
import pytest

from tests.conftest import make_episode, write_synthetic_dataset
from zoo.datamodules.hdf5 import (
    EpisodeWriter,
    complete_episodes,
    dataset_path,
    journal_dir,
    open_dataset,
)
from zoo.errors import DatasetError

ATTRS = {"seed": 0, "env_config": {"synthetic": True}}


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def holder():
    """A second process holding an HDF5 file open read-only (as a fit reading it does)."""
    procs = []

    def hold(path):
        proc = subprocess.Popen(
            [sys.executable, "-c", f"import h5py, time; f = h5py.File({str(path)!r}, 'r'); print('open', flush=True); "
                                   "time.sleep(120)"], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "open"
        procs.append(proc)
        return proc

    yield hold
    for proc in procs:
        proc.kill()
        proc.wait()


def test_a_file_held_open_elsewhere_is_not_set_aside(tmp_path, holder):
    path = write_synthetic_dataset(tmp_path, episodes=3)
    before = digest(path)
    proc = holder(path)
    with pytest.raises(DatasetError) as err:
        EpisodeWriter(path, ATTRS)
    msg = str(err.value)
    assert "\n" not in msg and "is held open by pid" in msg and str(proc.pid) in msg and "not damaged" in msg
    assert digest(path) == before and not list(tmp_path.glob("*.damaged*"))
    # the directory lock went with the failed writer: once the reader is gone, collection resumes
    proc.kill()
    proc.wait()
    writer = EpisodeWriter(path, ATTRS)
    assert writer.done == {0, 1, 2}
    writer.finish()


def test_an_append_while_a_reader_holds_the_file_stops_keeping_the_episode(tmp_path, holder):
    path = write_synthetic_dataset(tmp_path, episodes=2)
    writer = EpisodeWriter(path, ATTRS)
    holder(path)
    with pytest.raises(DatasetError, match="is held open by pid"):
        writer.write(make_episode(2))
    writer.close()
    assert (journal_dir(path) / "ep_000002.h5").is_file()  # a rerun picks it up


def test_two_writers_in_one_directory(tmp_path):
    first = EpisodeWriter(dataset_path(tmp_path, 0), ATTRS)
    with pytest.raises(DatasetError, match=r"is being collected into by pid \d+"):
        EpisodeWriter(dataset_path(tmp_path, 1), {**ATTRS, "seed": 1})
    first.write(make_episode(0))
    first.finish()
    second = EpisodeWriter(dataset_path(tmp_path, 1), {**ATTRS, "seed": 1})  # free again
    second.finish()


def test_only_a_file_failing_verification_is_moved_aside_and_named(tmp_path, capsys):
    path = write_synthetic_dataset(tmp_path, episodes=2)
    writer = EpisodeWriter(path, ATTRS)  # a finished run reopened: the journal is rebuilt
    writer.close()
    path.with_name(path.name + ".damaged").write_bytes(b"an older one")
    path.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 64)  # what an interrupted append can leave
    writer = EpisodeWriter(path, ATTRS)
    err = capsys.readouterr().err
    moved = path.with_name(path.name + ".damaged.1")
    assert moved.is_file() and f"moved it to {moved}" in err and "fails verification" in err
    assert path.with_name(path.name + ".damaged").read_bytes() == b"an older one"  # never overwritten
    assert writer.done == {0, 1}
    writer.finish()
    with open_dataset(path) as f:
        assert sorted(complete_episodes(f)) == [0, 1]


def test_reading_a_file_being_written_says_so(tmp_path):
    path = write_synthetic_dataset(tmp_path, episodes=1)
    proc = subprocess.Popen([sys.executable, "-c", f"import h5py, time; f = h5py.File({str(path)!r}, 'a'); "
                                                   "print('open', flush=True); time.sleep(120)"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "open"
        with pytest.raises(DatasetError, match="is being written by another process"):
            open_dataset(path)
    finally:
        proc.kill()
        proc.wait()
    with h5py.File(path, "r") as f:
        assert f.attrs["format"]
