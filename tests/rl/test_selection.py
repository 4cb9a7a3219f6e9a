"""What the training-time evaluations select from, never what the run trains: ``rl.actor_ema`` (an
exponential moving average of the actor's weights, evaluated beside the online actor, ``keep_best`` can
pick it) and ``rl.eval_stochastic`` (validation with sampled actions, and Table I then samples too)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import torch
from rl_helpers import fit_thresholds, fresh_model, save_checkpoint

from zoo.cli import compose
from zoo.errors import ConfigError
from zoo.rl.evaluate import load_policy, sampled_actions
from zoo.rl.policy import BEST_CHECKPOINT, CHECKPOINT
from zoo.rl.sac import make_agent
from zoo.rl.train import keep_if_best, make_actor_ema, train
from zoo.validation import check_rl_train_config


def test_the_average_moves_by_its_decay_and_is_off_at_zero():
    torch.manual_seed(0)
    actor, _ = make_agent(128, hidden=16, layers=1)
    assert make_actor_ema(actor, 0.0) is None
    ema = make_actor_ema(actor, 0.9)
    start = [p.detach().clone() for p in actor.parameters()]
    ema.update_parameters(actor)  # the first step copies the weights
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(1.0)
    ema.update_parameters(actor)  # then avg <- 0.9 avg + 0.1 theta
    for avg, p in zip(ema.module.parameters(), start, strict=True):
        torch.testing.assert_close(avg, p + 0.1)
    assert ema.module.state_dict().keys() == actor.state_dict().keys()  # loads as a policy


def test_keep_best_can_keep_the_average_and_evaluation_acts_from_it(tmp_path):
    torch.manual_seed(0)
    actor, _ = make_agent(128, hidden=16, layers=1)
    ema = make_actor_ema(actor, 0.5)
    ema.update_parameters(actor)
    with torch.no_grad():
        for p in ema.module.parameters():
            p.mul_(2.0)  # the average now differs from the online actor
    rl = {"hidden": 16, "layers": 1, "critic_layer_norm": True, "gamma": 0.99, "tau": 0.005, "alpha_init": 0.2,
          "keep_best": True, "env": {"horizon": 8}}
    run = SimpleNamespace(rl=rl, c={"rl": rl, "seed": 0}, state={"frames": 0, "best": None}, out=tmp_path,
                          rep_ckpt=tmp_path / "rep.ckpt", actor=actor, ckpt_path=tmp_path / CHECKPOINT,
                          rep_id={"model": "ccm", "latent_dim": 128, "weights_sha256": "x"})
    assert keep_if_best(run, {"frames": 10, "success_rate": 0.2, "return": 1.0, "actor": "online"})
    assert keep_if_best(run, {"frames": 10, "success_rate": 0.6, "return": 1.0, "actor": "ema"}, ema.module)
    loaded, payload = load_policy(tmp_path)
    assert payload["selected"]["actor"] == "ema"
    for k, v in ema.module.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    assert (tmp_path / BEST_CHECKPOINT).is_file()


@pytest.mark.parametrize("bad", ["1.0", "-0.1", "true", "fast"])
def test_a_decay_outside_zero_to_one_is_refused_in_one_line(bad):
    with pytest.raises(ConfigError, match=r"rl.actor_ema must be a decay in \[0, 1\)"):
        check_rl_train_config(compose("rl_train", ["run=x", f"rl.actor_ema={bad}"]))
    assert compose("rl_train", ["run=x"]).rl.actor_ema == 0.0  # off by default (the paper)


def test_eval_stochastic_is_true_false_or_null():
    assert compose("rl_train", ["run=x"]).rl.eval_stochastic is None  # the policy's mode, as before
    with pytest.raises(ConfigError, match="rl.eval_stochastic must be true, false or null, got 'sometimes'"):
        check_rl_train_config(compose("rl_train", ["run=x", "rl.eval_stochastic=sometimes"]))


def _train(tmp_path, name, *extra):
    """A 20-frame zoo.rl.train run in this process (the same code path as the CLI, without three
    interpreter start-ups): its directory and last.pt."""
    out = tmp_path / name
    ckpt = tmp_path / "rep.ckpt"
    if not ckpt.is_file():
        save_checkpoint(fit_thresholds(fresh_model(), fire=("force",)), ckpt)
    cfg = compose("rl_train", [f"run={ckpt}", "rl.demos=false", "rl.frames_per_batch=10", "rl.batch_size=8",
                               "rl.hidden=32", "rl.total_frames=20", "rl.env.horizon=8", "rl.eval_every=10",
                               "rl.eval_episodes=1", "rl.checkpoint_every=20", "progress=false", "threads=1",
                               f"tb_root={tmp_path / 'tb'}", f"out_dir={out}", f"run_name={name}", *extra])
    train(cfg)
    return out, torch.load(out / CHECKPOINT, map_location="cpu", weights_only=False)


def test_the_average_and_sampled_validation_train_exactly_as_plain_sac(tmp_path):
    plain_out, plain = _train(tmp_path, "plain")
    ema_out, ema = _train(tmp_path, "ema", "rl.actor_ema=0.5")
    sampled_out, sampled = _train(tmp_path, "sampled", "rl.eval_stochastic=true")
    # the same online actor and replay: the average only watched, the sampled validation drew outside
    # the training's RNG stream
    for other in (ema, sampled):
        for k, v in plain["actor"].items():
            assert torch.equal(other["actor"][k], v), k
        assert torch.equal(plain["buffer"]["action"], other["buffer"]["action"])
    # Table I (zoo.rl.evaluate, rl.eval_stochastic=null) samples for the policy selected that way only
    assert sampled_actions({"eval_stochastic": None}, sampled) and not sampled_actions({"eval_stochastic": None}, plain)
    assert not sampled_actions({"eval_stochastic": False}, sampled) and sampled_actions({"eval_stochastic": True}, plain)
    assert not sampled_actions({}, {"config": {"rl": {}}})  # a policy from before the key: its mode
    assert plain["actor_ema"] is None and ema["actor_ema"] is not None
    header = (ema_out / "curve.csv").read_text().splitlines()[0]
    assert header == "frames,success_rate,return,wall_s,ema_success_rate,ema_return"
    summary = json.loads((ema_out / "summary.json").read_text())
    assert summary["best"]["actor"] in ("online", "ema") and len(summary["curve"]) == 2
    assert "actor" not in json.loads((plain_out / "summary.json").read_text())["best"]
