"""rl.keep_best: the best validation evaluation's actor is kept as checkpoints/best.pt, evaluation and
distillation act from it, a fresh start removes an earlier run's pick, and the training-time
evaluations never use the test episodes."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from omegaconf import OmegaConf

from zoo.errors import ConfigError
from zoo.rl.evaluate import load_policy
from zoo.rl.policy import BEST_CHECKPOINT, CHECKPOINT, policy_checkpoint
from zoo.rl.sac import make_agent
from zoo.rl.train import keep_if_best, newest_best, resume

REPO = Path(__file__).resolve().parents[2]
RL = {"hidden": 16, "layers": 1, "critic_layer_norm": True, "gamma": 0.99, "tau": 0.005, "alpha_init": 0.2,
      "env": {"horizon": 8}}


def _run(tmp_path, keep_best=True):
    torch.manual_seed(0)
    actor, _ = make_agent(128, hidden=16, layers=1)
    rl = dict(RL, keep_best=keep_best)
    return SimpleNamespace(rl=rl, c={"rl": rl, "seed": 0, "resume": True}, state={"frames": 0, "best": None},
                           out=tmp_path, rep_ckpt=tmp_path / "rep.ckpt", actor=actor,
                           rep_id={"model": "ccm", "latent_dim": 128, "weights_sha256": "x"},
                           ckpt_path=tmp_path / CHECKPOINT)


def _weights(actor):
    return {k: v.clone() for k, v in actor.state_dict().items()}


def _perturb(actor):
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.1)


def test_keeps_the_best_point_ties_keep_the_earlier(tmp_path):
    run = _run(tmp_path)
    assert keep_if_best(run, {"frames": 10, "success_rate": 0.5, "return": 50.0})
    kept = _weights(run.actor)
    _perturb(run.actor)
    assert not keep_if_best(run, {"frames": 20, "success_rate": 0.3, "return": 90.0})  # worse success
    assert not keep_if_best(run, {"frames": 30, "success_rate": 0.5, "return": 50.0})  # a tie: the earlier stays
    actor, payload = load_policy(tmp_path)
    assert payload["selected"]["frames"] == 10 and payload["state"]["frames"] == 0
    assert all(torch.equal(actor.state_dict()[k], v) for k, v in kept.items())
    assert keep_if_best(run, {"frames": 40, "success_rate": 0.5, "return": 60.0})  # same success, higher return
    assert torch.load(tmp_path / BEST_CHECKPOINT, weights_only=False)["selected"]["frames"] == 40
    assert run.state["best"]["frames"] == 40


def test_off_writes_nothing_and_evaluation_acts_from_last(tmp_path):
    run = _run(tmp_path, keep_best=False)
    assert not keep_if_best(run, {"frames": 10, "success_rate": 1.0, "return": 1.0})
    assert not (tmp_path / BEST_CHECKPOINT).exists()
    assert policy_checkpoint(tmp_path) == tmp_path / CHECKPOINT
    (tmp_path / BEST_CHECKPOINT).parent.mkdir(parents=True)
    (tmp_path / BEST_CHECKPOINT).write_bytes(b"")
    assert policy_checkpoint(tmp_path) == tmp_path / BEST_CHECKPOINT
    assert policy_checkpoint(tmp_path / CHECKPOINT) == tmp_path / CHECKPOINT  # a file is taken as given


def test_a_fresh_start_removes_an_earlier_runs_pick(tmp_path):
    run = _run(tmp_path)
    keep_if_best(run, {"frames": 10, "success_rate": 1.0, "return": 1.0})
    assert (tmp_path / BEST_CHECKPOINT).is_file()
    resume(run)  # no last.pt to resume from: a fresh run
    assert not (tmp_path / BEST_CHECKPOINT).exists()


def test_validation_episodes_are_disjoint_from_the_test_episodes():
    for name in ("cpu", "paper"):
        rl = OmegaConf.load(REPO / "configs" / "rl" / f"{name}.yaml")
        if "defaults" in rl:
            rl = OmegaConf.merge(OmegaConf.load(REPO / "configs" / "rl" / "cpu.yaml"), rl)
        val = set(range(rl.val_seed, rl.val_seed + rl.eval_episodes))
        test = set(range(rl.eval_seed, rl.eval_seed + rl.eval_trials))
        assert not val & test, name


def test_a_resumed_run_compares_with_the_newest_pick(tmp_path):
    """best.pt written after the last checkpoint (evaluations more frequent than checkpoints): the
    resumed run's best is best.pt's, so a worse evaluation cannot replace it."""
    run = _run(tmp_path)
    keep_if_best(run, {"frames": 10, "success_rate": 0.5, "return": 5.0})
    checkpointed = dict(run.state["best"])
    keep_if_best(run, {"frames": 20, "success_rate": 0.9, "return": 9.0})
    run.state["best"] = checkpointed  # what last.pt (saved at frame 10) holds
    assert newest_best(run)["frames"] == 20
    run.state["best"] = newest_best(run)
    assert not keep_if_best(run, {"frames": 30, "success_rate": 0.7, "return": 7.0})
    run.rl["keep_best"] = False
    assert newest_best(run) == run.state["best"]


def test_a_missing_policy_checkpoint_is_named_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match=r"no checkpoints/last.pt \(train it"):
        load_policy(tmp_path)
    with pytest.raises(ConfigError, match=r"checkpoints/best.pt does not exist"):
        load_policy(tmp_path / BEST_CHECKPOINT)
