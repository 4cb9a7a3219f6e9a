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


@pytest.mark.parametrize("override, message", [
    ("distill.inputs=[bogus]", "distill.inputs: \\['bogus'\\]"),
    ("distill.steps=0", "distill.steps must be an integer ≥ 1, got 0"),
    ("distill.lr=0", "distill.lr must be > 0"),
    ("distill.lr=abc", "distill.lr must be > 0"),
    ("distill.keep_weight=-1", "distill.keep_weight ≥ 0"),
])
def test_distill_bad_settings_fail_before_any_work(tmp_path, override, message):
    from zoo.rl.distill import distill

    cfg = compose("rl_distill", [f"policy={tmp_path / 'nowhere'}", f"out_dir={tmp_path / 'o'}", override])
    with pytest.raises(ConfigError, match=message):
        distill(cfg)
    assert not (tmp_path / "o").exists()
