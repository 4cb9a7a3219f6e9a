"""Issue 13 for the RL CLIs: bad values fail in one line before any work, foreign policy
checkpoints are refused, demos are checked for bad data, and a run's data path resolves against the run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from rl_helpers import fresh_model, save_checkpoint

from tests.conftest import write_synthetic_dataset
from zoo.cli import compose
from zoo.errors import ConfigError, DatasetError

REPO = Path(__file__).resolve().parents[2]


def _representation(tmp_path, data_dir="data/syn"):
    """A representation run ``tmp/runs/rep`` whose config names ``data_dir`` (relative: as a fit run
    from ``tmp`` stores it)."""
    model = fresh_model()
    model.hparams["config"] = {"data": {"dir": str(data_dir), "split_fractions": [0.8, 0.1, 0.1], "split_seed": 0}}
    ckpt = tmp_path / "runs" / "rep" / "checkpoints" / "last.ckpt"
    ckpt.parent.mkdir(parents=True)
    return save_checkpoint(model, ckpt)


@pytest.mark.parametrize("override, message", [
    ("rl.total_frames=-5", "rl.total_frames must be an integer ≥ 1, got -5"),
    ("rl.total_frames=0", "rl.total_frames must be an integer ≥ 1, got 0"),
    ("seed=abc", "seed must be an integer in [0, 4294967295], got 'abc'"),
    ("rl.batch_size=-1", "rl.batch_size must be an integer ≥ 1"),
])
def test_rl_train_bad_values_fail_before_any_work(tmp_path, override, message):
    from zoo.rl.train import train

    cfg = compose("rl_train", [f"run={_representation(tmp_path)}", f"out_dir={tmp_path / 'out'}", override])
    with pytest.raises(ConfigError) as err:
        train(cfg)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "out").exists()


def test_rl_train_refuses_a_foreign_checkpoint_in_its_run_dir(tmp_path):
    from zoo.rl.train import CHECKPOINT, train

    out = tmp_path / "out"
    (out / CHECKPOINT).parent.mkdir(parents=True)
    torch.save({"weights": torch.zeros(3)}, out / CHECKPOINT)
    cfg = compose("rl_train", [f"run={_representation(tmp_path)}", f"out_dir={out}"])
    with pytest.raises(ConfigError, match="not a zoo.rl.train checkpoint"):
        train(cfg)
    assert (out / CHECKPOINT).is_file()


@pytest.mark.parametrize("trials", [0, -3])
def test_rl_evaluate_needs_positive_trials(tmp_path, trials):
    from zoo.rl.evaluate import evaluate

    cfg = compose("rl_evaluate", [f"policies=[{tmp_path}]", f"rl.eval_trials={trials}", f"out_dir={tmp_path / 'e'}"])
    with pytest.raises(ConfigError, match=f"rl.eval_trials must be an integer ≥ 1, got {trials}"):
        evaluate(cfg)
    assert not (tmp_path / "e").exists()


def test_rl_evaluate_refuses_a_foreign_policy_checkpoint(tmp_path):
    from zoo.rl.evaluate import evaluate
    from zoo.rl.train import CHECKPOINT

    run = tmp_path / "policy"
    (run / CHECKPOINT).parent.mkdir(parents=True)
    torch.save({"config": {}, "actor": {}}, run / CHECKPOINT)
    cfg = compose("rl_evaluate", [f"policies=[{run}]", f"out_dir={tmp_path / 'e'}"])
    with pytest.raises(ConfigError, match=r"last.pt: not a zoo.rl.train checkpoint \(no representation, state\)"):
        evaluate(cfg)
    (run / CHECKPOINT).write_bytes(b"not a torch file")
    with pytest.raises(ConfigError, match="not a readable zoo.rl.train checkpoint"):
        evaluate(cfg)


def test_rl_evaluate_cli_zero_trials_is_one_line_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "zoo.rl.evaluate", f"policies=[{tmp_path}]", "rl.eval_trials=0",
                           f"hydra.run.dir={tmp_path / 'e'}"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 2, proc.stderr[-1500:]
    lines = proc.stderr.strip().splitlines()
    assert lines[-1] == "error: rl.eval_trials must be an integer ≥ 1, got 0" and "Traceback" not in proc.stderr


def test_a_runs_relative_data_dir_resolves_against_the_run_not_the_cwd(tmp_path, monkeypatch):
    """Issue 13 row 7: the run was made from ``tmp`` (data ``data/syn``); read from another folder."""
    import zoo
    from zoo.rl.sac import data_settings

    write_synthetic_dataset(tmp_path / "data" / "syn")
    ckpt = _representation(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "data" / "syn").mkdir(parents=True)  # a decoy under the current folder
    monkeypatch.chdir(elsewhere)
    model = zoo.load_model(ckpt)
    d, fractions, seed = data_settings(model)
    assert d == tmp_path / "data" / "syn" and fractions == (0.8, 0.1, 0.1) and seed == 0
    assert data_settings(model, "given/by/user")[0] == Path("given/by/user")  # rl.data_dir as typed
    missing = zoo.load_model(_representation(tmp_path / "other", data_dir="data/nowhere"))
    with pytest.raises(ConfigError, match="'data/nowhere' .*found neither in .*rl.data_dir"):
        data_settings(missing)


def test_demos_refuse_or_drop_bad_episodes(tmp_path, capsys):
    """Fault injection for the RL demos: NaN force in a training episode never reaches a replay buffer."""
    import zoo
    from zoo.datamodules.peg_insertion import index_episodes, split_episodes
    from zoo.rl.sac import load_demos, read_split_episodes

    path = write_synthetic_dataset(tmp_path / "data" / "syn")
    with h5py.File(path, "a") as f:  # every action an expert one, so each episode yields demos
        for g in f["episodes"].values():
            g["expert"][...] = np.ones(g["expert"].shape, bool)
    train = split_episodes(index_episodes(path.parent), (0.8, 0.1, 0.1), 0)["train"]
    bad = train[1].group
    with h5py.File(path, "a") as f:
        force = f["episodes"][bad]["force"][()]
        force[2, 3, 1] = np.nan
        f["episodes"][bad]["force"][...] = force
    model = zoo.load_model(_representation(tmp_path))
    with pytest.raises(DatasetError, match=f"{bad}: force has 1 non-finite value"):
        load_demos(model, progress=False)
    keys = ("force", "proprio", "action")
    episodes = list(read_split_episodes(path.parent, "train", (0.8, 0.1, 0.1), 0, keys, bad_data="drop"))
    assert len(episodes) == len(train) - 1
    assert all(np.isfinite(ep["force"]).all() for ep in episodes)
    err = capsys.readouterr().err
    assert "dropped 12 frame(s) with bad values in 1 episode(s) (1 dropped whole" in err
    demos = load_demos(model, progress=False, bad_data="drop")  # what rl.demo_bad_data=drop passes
    assert len(demos) > 0 and torch.isfinite(demos["state"]).all()
    assert "1 dropped whole" in capsys.readouterr().err
