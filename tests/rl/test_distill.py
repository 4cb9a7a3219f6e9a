"""Compensation-aware action distillation (``zoo.rl.distill``, beyond the paper)."""

from __future__ import annotations

import json

import pytest
import torch
from rl_helpers import fresh_model, save_checkpoint

from tests.conftest import write_synthetic_dataset
from zoo.cli import compose
from zoo.errors import ConfigError

RL = {"hidden": 32, "layers": 2, "critic_layer_norm": True, "gamma": 0.99, "tau": 0.005, "alpha_init": 0.2,
      "env": {"horizon": 5}}


def _policy(tmp_path):
    """A representation trained on a synthetic dataset (thresholds fitted) and an untrained policy on it."""
    from zoo.rl.policy import representation_id
    from zoo.rl.train import CHECKPOINT, _save, build_agent

    data = write_synthetic_dataset(tmp_path / "data" / "syn", episodes=10).parent
    model = fresh_model("loose")
    model.hparams["config"] = {"data": {"dir": str(data), "split_fractions": [0.6, 0.2, 0.2], "split_seed": 0}}
    (tmp_path / "rep" / "checkpoints").mkdir(parents=True)
    rep = save_checkpoint(model, tmp_path / "rep" / "checkpoints" / "last.ckpt")
    torch.manual_seed(1)
    actor, *_ = build_agent(RL)
    with torch.no_grad():  # a policy whose action depends strongly on z, so that z′ moves it
        actor.module[0].module[0][0].weight.mul_(8.0)
    payload = {"config": {"rl": RL, "seed": 0}, "representation": str(rep), "actor": actor.state_dict(),
               "representation_id": representation_id(model), "state": {"frames": 0}}
    _save(tmp_path / "policy" / CHECKPOINT, payload)
    return tmp_path / "policy"


def test_distillation_moves_the_actions_on_dropped_and_compensated_states_to_the_clean_ones(tmp_path):
    from zoo.rl.distill import distill
    from zoo.rl.evaluate import load_policy
    from zoo.rl.policy import check_representation
    from zoo.rl.transforms import load_frozen

    policy = _policy(tmp_path)
    out = tmp_path / "distilled"
    cfg = compose("rl_distill", [f"policy={policy}", f"out_dir={out}", "distill.steps=300", "distill.lr=3e-3",
                                 "distill.batch=32", "distill.keep_weight=1"])
    s = distill(cfg)
    before, after = s["action_change_val"]["before"], s["action_change_val"]["after"]
    assert set(before) == {"z", "drop_rgb", "drop_depth", "drop_force", "compensated_rgb", "compensated_depth",
                           "compensated_force"}
    assert before["z"] == 0.0
    for k in ("drop_rgb", "drop_depth", "drop_force"):
        assert before[k] > 0.05 and after[k] < 0.6 * before[k], (k, before[k], after[k])  # measured on val states
    actor, payload = load_policy(out)  # a zoo.rl.train-format policy on the same representation
    model = load_frozen(payload["representation"])
    check_representation(payload, model, str(out), payload["representation"])
    assert payload["distilled_from"] == str(policy.resolve())
    orig, _ = load_policy(policy)
    assert not torch.equal(actor.module[0].module[0][0].weight, orig.module[0].module[0][0].weight)
    # a finished distillation is not redone (an interrupted reproduction resumes); other settings are
    assert distill(cfg) == json.loads((out / "summary.json").read_text())
    # the encoded states are reused (same numbers) and refused when encoded under other settings
    again = distill(compose("rl_distill", [f"policy={policy}", f"out_dir={tmp_path / 'again'}", "distill.steps=1",
                                           f"distill.states={out}"]))
    assert again["action_change_val"]["before"] == before
    with pytest.raises(ConfigError, match="encoded with other seed than this distillation"):
        distill(compose("rl_distill", [f"policy={policy}", f"out_dir={tmp_path / 'x'}", f"distill.states={out}",
                                       "distill.seed=5"]))


def test_closed_loop_rounds_label_visited_states_with_the_original_clean_action(tmp_path):
    """distill.rounds: the actor is rolled out in the simulator, every state it acted on is kept with
    the original actor's action on that step's clean z, and the fine-tuning pulls the actor there."""
    from zoo.rl.distill import VISITED, _mean_action, distill
    from zoo.rl.evaluate import load_policy

    policy = _policy(tmp_path)
    first = tmp_path / "offline"
    distill(compose("rl_distill", [f"policy={policy}", f"out_dir={first}", "distill.steps=5", "distill.batch=8",
                                   "distill.inputs=[drop]"]))
    out = tmp_path / "closed_loop"
    s = distill(compose("rl_distill", [
        f"policy={policy}", f"out_dir={out}", "distill.steps=0", f"distill.init={first}", f"distill.states={first}",
        "distill.inputs=[drop]", "distill.rounds=1", "distill.round_trials=2", "distill.round_steps=150",
        "distill.round_conditions=[normal,depth_comp]", "distill.batch=16", "distill.lr=3e-3", "distill.visited_weight=5"]))
    (r,) = s["rounds"]
    horizon = 5  # RL["env"]: an untrained policy does not insert in 5 steps, so every trial runs all of them
    assert r["visited_states"] == 2 * 2 * horizon and set(r["success_before_fine_tune"]) == {"normal", "depth_comp"}
    assert r["seeds"] == [300000, 300001]
    saved = torch.load(out / VISITED)
    inputs, targets = saved["inputs"], saved["targets"]
    assert inputs.shape == (20, 128) and targets.shape == (20, 3)
    orig, _ = load_policy(policy)
    teacher = orig.module[0].module
    with torch.no_grad():
        # normal-mode rollouts come first: there the input *is* the clean z, so its label is the
        # original actor's action on it — not the student's, whose actions the rollout followed
        assert torch.allclose(targets[:10], _mean_action(teacher, inputs[:10]), atol=1e-6)
        student = load_policy(out)[0].module[0].module
        before = (_mean_action(teacher, inputs[10:]) - targets[10:]).norm(dim=1).mean()
        after = (_mean_action(student, inputs[10:]) - targets[10:]).norm(dim=1).mean()
    assert after < 0.7 * before, (float(before), float(after))
    # the start is refused unless it was distilled from the same policy
    other = _policy(tmp_path / "other")
    with pytest.raises(ConfigError, match="distill.init=.*distilled from .* not from distill's policy"):
        distill(compose("rl_distill", [f"policy={other}", f"out_dir={tmp_path / 'x'}", f"distill.init={first}",
                                       "distill.steps=0", "distill.inputs=[drop]", "distill.rounds=0"]))


@pytest.mark.parametrize("override, message", [
    ("distill.inputs=[bogus]", "distill.inputs: \\['bogus'\\]"),
    ("distill.steps=-1", "distill.steps must be an integer ≥ 0, got -1"),
    ("distill.steps=0", "distill.steps=0 with distill.rounds=0 and no distill.init: nothing to distil"),
    ("distill.rounds=1.5", "distill.rounds must be an integer ≥ 0, got 1.5"),
    ("distill.round_conditions=[normal,bogus]", "distill.round_conditions: unknown \\['bogus'\\]"),
    ("distill.visited_weight=-1", "visited_weight ≥ 0, got 0.0003, 5.0, -1"),
    ("distill.lr=0", "distill.lr must be > 0"),
    ("distill.lr=abc", "distill.lr must be > 0"),
    ("distill.keep_weight=-1", "distill.keep_weight and distill.visited_weight ≥ 0, got 0.0003, -1"),
])
def test_distill_bad_settings_fail_before_any_work(tmp_path, override, message):
    from zoo.rl.distill import distill

    cfg = compose("rl_distill", [f"policy={tmp_path / 'nowhere'}", f"out_dir={tmp_path / 'o'}", override])
    with pytest.raises(ConfigError, match=message):
        distill(cfg)
    assert not (tmp_path / "o").exists()
