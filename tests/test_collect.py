"""Collection against the real simulator: round trip, resume after kill -9, bad config."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import TINY_COLLECTION
from zoo.collect import episode_seed, optical_flow, summarise
from zoo.datamodules.hdf5 import (
    EPISODES,
    STEP_ARRAYS,
    complete_episodes,
    journal_dir,
    open_dataset,
    read_episode_group,
)

REPO = Path(__file__).resolve().parents[1]


def test_optical_flow_recovers_a_known_shift():
    rng = np.random.default_rng(0)
    base = (rng.random((1, 160, 160)) * 255).astype(np.uint8)
    import cv2

    base = cv2.GaussianBlur(base[0], (7, 7), 2)[None].repeat(3, axis=0)
    a, b = base[:, 16:144, 16:144], base[:, 16:144, 14:142]  # content moves +2 px in x
    mask = np.zeros((128, 128), bool)
    mask[32:96, 32:96] = True
    flow = optical_flow(np.ascontiguousarray(a), np.ascontiguousarray(b), mask)
    assert flow.shape == (2, 128, 128)
    assert abs(np.median(flow[0][mask]) - 2.0) < 0.2 and abs(np.median(flow[1][mask])) < 0.2
    assert (flow[:, ~mask] == 0).all()


def test_episode_seeds_do_not_depend_on_order():
    """Episode i's seed is a function of (run seed, i) alone: asking in any order, or after other
    draws of numpy's global generator, gives the same seeds, all distinct."""
    forward = [episode_seed(0, i) for i in range(20)]
    np.random.seed(123)
    np.random.rand(7)  # global state must not matter
    order = np.random.default_rng(1).permutation(20)
    shuffled = {int(i): episode_seed(0, int(i)) for i in order}
    assert [shuffled[i] for i in range(20)] == forward
    assert len(set(forward)) == 20 and episode_seed(1, 5) != forward[5]


def test_collect_read_round_trip(tiny_dataset_dir):
    files = sorted(tiny_dataset_dir.glob("*.h5"))
    assert [f.name for f in files] == ["peg_insertion_seed0.h5"]
    with open_dataset(files[0]) as f:
        assert sorted(complete_episodes(f)) == list(range(TINY_COLLECTION["episodes"]))
        env_config = json.loads(f.attrs["env_config"])
        assert env_config["horizon"] == TINY_COLLECTION["env"]["horizon"]
        versions = json.loads(f.attrs["versions"])
        assert versions["robosuite"] == "1.5.2" and versions["mujoco"].startswith("3.")
        assert f["robot_mask"][()].any()
        for name in complete_episodes(f).values():
            g = f[EPISODES][name]
            T = int(g.attrs["length"])
            assert 1 <= T <= TINY_COLLECTION["env"]["horizon"]
            for key, (shape, dtype) in STEP_ARRAYS.items():
                assert g[key].shape == (T, *shape) and g[key].dtype == dtype, key
            # next-step labels line up with the following step's observation
            np.testing.assert_allclose(g["ee_next"][:-1], g["proprio"][1:, :3])
            np.testing.assert_array_equal(g["contact_next"][:-1], g["contact"][1:])
            assert np.isfinite(g["force"][()]).all() and np.isfinite(g["depth"][()]).all()
            assert (g["flow"][()][:, :, ~g["robot_mask"][0]] == 0).all()
    assert not journal_dir(files[0]).exists()
    totals = summarise(tiny_dataset_dir)
    assert totals["episodes"] == TINY_COLLECTION["episodes"] and totals["steps"] > 0


def _collect_cmd(data_dir, episodes):
    return [
        sys.executable, "-m", "zoo.collect", f"data.dir={data_dir}", f"episodes={episodes}", "seed=5",
        "env.horizon=25", "progress=false",
    ]


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_resume_after_kill_9(tmp_path):
    """Collected by two worker processes, killed with SIGKILL after two episodes: the workers leave
    too, and a rerun collects only the missing episodes."""
    env = {**os.environ, "MUJOCO_GL": "egl"}
    data_dir = tmp_path / "d"
    proc = subprocess.Popen([*_collect_cmd(data_dir, 4), "workers=2"], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)  # its own group: the workers' too
    journal = data_dir / "peg_insertion_seed5.h5.journal"
    deadline = time.time() + 240
    while time.time() < deadline and len(list(journal.glob("ep_*.h5"))) < 2:
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = time.time()
    while time.time() < killed_at + 30 and _group_alive(proc.pid):
        time.sleep(0.2)
    assert not _group_alive(proc.pid), "a collection worker outlived its killed parent"
    before = sorted(int(p.stem.split("_")[1]) for p in journal.glob("ep_*.h5"))
    assert len(before) >= 2, proc.stderr.read().decode()[-2000:]
    done = subprocess.run(_collect_cmd(data_dir, 4), cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    # the rerun collected only the missing episodes: the finished ones keep their first collection time
    assert f"{len(before)} of 4 episode(s) already done, collecting {4 - len(before)}" in done.stderr
    with open_dataset(data_dir / "peg_insertion_seed5.h5") as f:
        assert sorted(complete_episodes(f)) == [0, 1, 2, 3]
        assert len(f[EPISODES]) == 4
        resumed_ep0 = f[EPISODES]["ep_000000"]["proprio"][()]
        when = {i: float(f[EPISODES][f"ep_{i:06d}"].attrs["collected_at"]) for i in range(4)}
    assert all(0 < when[i] < killed_at for i in before), (when, killed_at, before)
    assert all(when[i] > killed_at for i in range(4) if i not in before), (when, killed_at, before)
    # an uninterrupted run gives the same episode: resuming changes nothing about the data
    fresh = tmp_path / "fresh"
    subprocess.run(_collect_cmd(fresh, 1), cwd=REPO, env=env, check=True, capture_output=True, timeout=300)
    with open_dataset(fresh / "peg_insertion_seed5.h5") as f:
        np.testing.assert_allclose(f[EPISODES]["ep_000000"]["proprio"][()], resumed_ep0, atol=1e-6)


def test_worker_processes_write_the_same_file(tiny_dataset_dir, tmp_path):
    """Two spawned workers collect exactly what one process collected (``tiny_dataset_dir``):
    every array of every episode equal, the same episodes, the same environment config."""
    from zoo.collect import collect

    parallel = collect(tmp_path, **{**TINY_COLLECTION, "progress": False}, workers=2)
    with open_dataset(tiny_dataset_dir / parallel.name) as one, open_dataset(parallel) as two:
        assert complete_episodes(one) == complete_episodes(two)
        assert one.attrs["env_config"] == two.attrs["env_config"]
        for name in complete_episodes(one).values():
            a, b = read_episode_group(one[EPISODES][name]), read_episode_group(two[EPISODES][name])
            assert (a.seed, a.success, a.unstable) == (b.seed, b.success, b.unstable), name
            for key in STEP_ARRAYS:
                np.testing.assert_array_equal(a.steps[key], b.steps[key], err_msg=key)


def test_bad_worker_count_is_refused(tmp_path):
    """By collect() before any file is made, and by the DataModule when it is built."""
    from zoo.collect import collect
    from zoo.datamodules import PegInsertionDataModule
    from zoo.errors import ConfigError

    with pytest.raises(ConfigError, match="workers must be a positive integer or 'auto', got 0"):
        collect(tmp_path, episodes=1, workers=0)
    assert not list(tmp_path.iterdir())
    with pytest.raises(ConfigError, match="data.collect_workers must be a positive integer or 'auto', got 'all'"):
        PegInsertionDataModule(data_dir=str(tmp_path), collect_workers="all")


@pytest.mark.parametrize(
    "override, message",
    [("episodes=0", "episodes must be a positive integer"), ("noise=-1", "noise must be in"),
     ("explore.burst_len=[5,2]", "explore.burst_len"), ("nonexistent_key=1", "nonexistent_key"),
     ("seed=-1", "seed must be an integer in [0, 4294967295], got -1"),
     ("seed=abc", "seed must be an integer in [0, 4294967295], got 'abc'"),
     ("workers=none", "workers must be a positive integer or 'auto', got 'none'")],
)
def test_bad_config_is_one_line_exit_2(tmp_path, override, message):
    out = subprocess.run(
        [sys.executable, "-m", "zoo.collect", f"data.dir={tmp_path}", override, "progress=false"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )
    assert out.returncode == 2, out.stderr[-2000:]
    assert message in out.stderr
    assert "Traceback" not in out.stderr
    # validated before any work: no dataset file or journal is left behind
    assert not list(tmp_path.glob("*.h5")) and not list(tmp_path.glob("*.journal"))


def test_a_file_held_open_by_another_process_is_not_set_aside(tmp_path):
    """Issue 13 row 2: a reader holding the healthy file open is named; the file is untouched, exit 2."""
    from tests.conftest import write_synthetic_dataset

    path = write_synthetic_dataset(tmp_path, episodes=2, seed=0)
    before = path.read_bytes()
    reader = subprocess.Popen([sys.executable, "-c", f"import h5py, time; f = h5py.File({str(path)!r}, 'r'); "
                                                     "print('open', flush=True); time.sleep(300)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert reader.stdout.readline().strip() == "open"
        out = subprocess.run(
            [sys.executable, "-m", "zoo.collect", f"data.dir={tmp_path}", "episodes=3", "seed=0", "progress=false",
             "env.horizon=5"],
            cwd=REPO, capture_output=True, text=True, timeout=300,
        )
    finally:
        reader.kill()
        reader.wait()
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, out.stderr[-2000:]
    assert lines[-1].startswith("error: ") and f"pid {reader.pid}" in lines[-1] and "not damaged" in lines[-1]
    assert path.read_bytes() == before and not list(tmp_path.glob("*.damaged*"))


def test_foreign_file_in_data_dir_is_refused(tmp_path):
    (tmp_path / "peg_insertion_seed0.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 64)
    (tmp_path / "peg_insertion_seed0.h5.journal").mkdir()
    out = subprocess.run(
        [sys.executable, "-m", "zoo.collect", f"data.dir={tmp_path}", "episodes=1", "progress=false", "env.horizon=5"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    # a damaged file with an (empty) journal is moved aside, never overwritten, and collection proceeds
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "peg_insertion_seed0.h5.damaged").exists()


def test_valid_hdf5_of_another_kind_is_refused_with_exit_2(tmp_path):
    import h5py

    with h5py.File(tmp_path / "peg_insertion_seed0.h5", "w") as f:
        f["something"] = np.arange(3)
    out = subprocess.run(
        [sys.executable, "-m", "zoo.collect", f"data.dir={tmp_path}", "episodes=1", "progress=false"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 2 and "not a zoo peg-insertion dataset" in out.stderr
    with h5py.File(tmp_path / "peg_insertion_seed0.h5", "r") as f:
        assert "something" in f  # untouched
