"""Compensation-aware action distillation (``zoo.rl.distill``, beyond the paper)."""

from __future__ import annotations

import json

import pytest
import torch
from rl_helpers import saved_policy as _policy

from zoo.cli import compose
from zoo.errors import ConfigError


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
    first_round, last, kept = s["rounds"]
    horizon = 5  # SMALL_RL["env"]: an untrained policy does not insert in 5 steps, so every trial runs all of them
    assert first_round["visited_states"] == 2 * 2 * horizon and set(first_round["success"]) == {"normal", "depth_comp"}
    assert first_round["seeds"] == [300000, 300001] and last["seeds"] == [301000, 301001]
    assert "fine_tune_s" not in last  # keep_best: the last actor measured, not trained further
    assert kept == {"kept": 1, "mean_success": 0.0}  # every round 0%: ties go to the later actor
    saved = torch.load(out / VISITED)
    inputs, targets = saved["inputs"], saved["targets"]
    assert inputs.shape == (40, 128) and targets.shape == (40, 3)  # both roll-outs' states, labelled
    orig, _ = load_policy(policy)
    teacher = orig.module[0].module
    with torch.no_grad():
        # normal-mode rollouts come first in a round: there the input *is* the clean z, so its label is
        # the original actor's action on it — not the student's, whose actions the rollout followed
        for rows in (slice(0, 10), slice(20, 30)):
            assert torch.allclose(targets[rows], _mean_action(teacher, inputs[rows]), atol=1e-6)
        student = load_policy(out)[0].module[0].module
        before = (_mean_action(teacher, inputs[10:20]) - targets[10:20]).norm(dim=1).mean()
        after = (_mean_action(student, inputs[10:20]) - targets[10:20]).norm(dim=1).mean()
    assert after < 0.7 * before, (float(before), float(after))
    # more rounds from this one go on with its visited states (aggregation continues)
    more = distill(compose("rl_distill", [
        f"policy={policy}", f"out_dir={tmp_path / 'more'}", "distill.steps=0", f"distill.init={out}",
        f"distill.states={first}", "distill.inputs=[drop]", "distill.rounds=1", "distill.round_trials=1",
        "distill.round_steps=2", "distill.round_conditions=[normal]", "distill.batch=4", "distill.keep_best=false",
        "distill.round_seed=400000"]))
    assert more["rounds"][0]["visited_states"] == 40 + horizon and len(more["rounds"]) == 1
    (out / VISITED).write_bytes(b"truncated")  # a broken earlier run: one line, not a pickle traceback
    with pytest.raises(ConfigError, match="visited.pt is unreadable"):
        distill(compose("rl_distill", [f"policy={policy}", f"out_dir={tmp_path / 'broken'}", "distill.steps=0",
                                       f"distill.init={out}", f"distill.states={first}", "distill.inputs=[drop]",
                                       "distill.rounds=1", "distill.round_trials=1", "distill.round_steps=2"]))
    # the start is refused unless it was distilled from the same policy
    other = _policy(tmp_path / "other")
    with pytest.raises(ConfigError, match="distill.init=.*distilled from .* not from distill's policy"):
        distill(compose("rl_distill", [f"policy={other}", f"out_dir={tmp_path / 'x'}", f"distill.init={first}",
                                       "distill.steps=0", "distill.inputs=[drop]", "distill.rounds=0"]))


def test_distillation_on_a_refit_of_the_policys_weights_acts_there_and_never_reuses_the_originals_states(tmp_path):
    """representation=: the same weights refit (here: thresholds that reject every modality) are what
    the compensated inputs are encoded with and what the distilled policy acts on; states encoded on
    the original checkpoint are refused (same weights' identity, other thresholds), other weights too."""
    from rl_helpers import fit_thresholds, save_checkpoint

    from zoo import load_model
    from zoo.rl.distill import distill
    from zoo.rl.evaluate import load_policy
    from zoo.rl.policy import RepresentationMismatchError

    policy = _policy(tmp_path)
    original = tmp_path / "rep" / "checkpoints" / "last.ckpt"
    refit = tmp_path / "refit" / "checkpoints" / "last.ckpt"
    refit.parent.mkdir(parents=True)
    save_checkpoint(fit_thresholds(load_model(str(original)), fire=("rgb", "depth", "force")), refit)
    settings = ["distill.steps=5", "distill.batch=8", "distill.inputs=[compensated]"]
    on_original = distill(compose("rl_distill", [f"policy={policy}", f"out_dir={tmp_path / 'o'}", *settings]))
    out = tmp_path / "on_refit"
    on_refit = distill(compose("rl_distill", [f"policy={policy}", f"out_dir={out}", f"representation={refit.parent.parent}",
                                              *settings]))
    assert on_refit["representation"] == str(refit.resolve()) == load_policy(out)[1]["representation"]
    assert on_original["representation"] == str(original)
    # other thresholds, other compensated states: the action change before distilling differs
    assert on_refit["action_change_val"]["before"] != on_original["action_change_val"]["before"]
    with pytest.raises(ConfigError, match="encoded with other representation than this distillation"):
        distill(compose("rl_distill", [f"policy={policy}", f"out_dir={tmp_path / 'x'}", f"representation={refit}",
                                       f"distill.states={tmp_path / 'o'}", *settings]))
    other = tmp_path / "other.ckpt"
    model = load_model(str(original))
    with torch.no_grad():
        next(model.parameters()).add_(1.0)
    save_checkpoint(model, other)
    with pytest.raises(RepresentationMismatchError):
        distill(compose("rl_distill", [f"policy={policy}", f"out_dir={tmp_path / 'y'}", f"representation={other}",
                                       *settings]))


@pytest.mark.parametrize("override, message", [
    ("distill.inputs=[bogus]", "distill.inputs: \\['bogus'\\]"),
    ("distill.steps=-1", "distill.steps must be an integer ≥ 0, got -1"),
    ("distill.steps=0", "distill.steps=0 with distill.rounds=0 and no distill.init: nothing to distil"),
    ("distill.rounds=1.5", "distill.rounds must be an integer ≥ 0, got 1.5"),
    ("distill.round_conditions=[normal,bogus]", "distill.round_conditions: unknown \\['bogus'\\]"),
    ("distill.keep_best=maybe", "distill.keep_best must be true or false, got 'maybe'"),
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
