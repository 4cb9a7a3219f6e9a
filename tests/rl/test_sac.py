"""SAC factories: one collector batch + one update; demos; train → checkpoint → resume → evaluate."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from rl_helpers import fit_thresholds, fresh_model, save_checkpoint

from zoo.rl.sac import (
    TRANSITION_KEYS,
    load_demos,
    make_agent,
    make_collector,
    make_env,
    make_loss,
    make_optimizers,
    make_replay_buffer,
    transitions,
)
from zoo.rl.transforms import is_frozen

REPO = Path(__file__).resolve().parents[2]


def test_one_collector_batch_and_one_sac_update():
    model = fresh_model()
    frozen_before = {k: v.clone() for k, v in model.state_dict().items() if isinstance(v, torch.Tensor)}
    env = make_env(model, {"horizon": 20}, seed=0)
    actor, qvalue = make_agent(128, hidden=32)
    loss, updater = make_loss(actor, qvalue)
    optims = make_optimizers(loss)
    collector = make_collector(env, actor, frames_per_batch=8, total_frames=8)
    data = next(iter(collector))
    assert data.numel() == 8 and data["state"].shape[-1] == 128
    rb = make_replay_buffer(100, 8)
    rb.extend(transitions(data))
    stored = set(rb[:].keys(True, True)) - {"index"}
    assert stored == set(TRANSITION_KEYS)  # latents, never images
    batch = rb.sample()
    actor_before = [p.clone() for p in actor.parameters()]
    td = loss(batch)
    (td["loss_actor"] + td["loss_qvalue"] + td["loss_alpha"]).backward()
    for o in optims.values():
        o.step()
    updater.step()
    assert all(torch.isfinite(td[k]) for k in ("loss_actor", "loss_qvalue", "loss_alpha"))
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, actor.parameters(), strict=True))
    # the representation model did not move and got no gradients
    assert is_frozen(model) and all(p.grad is None for p in model.parameters())
    for k, v in model.state_dict().items():
        if not isinstance(v, torch.Tensor):  # the thresholds' extra state (their score choice)
            continue
        assert torch.equal(v, frozen_before[k]) or (v.isnan().all() and frozen_before[k].isnan().all()), k
    collector.shutdown()
    env.close()


def test_twin_critics_in_one_vmap_call_or_one_after_the_other_give_the_same_update():
    """rl.qvalue_vmap: SACLoss's twin critics as one vmap call or (deactivate_vmap) one by one: the
    same loss terms and, after one update each from the same weights and batch, the same weights."""
    from tensordict import TensorDict

    from zoo.rl.train import make_update

    batch = TensorDict({"state": torch.randn(32, 128), "action": torch.rand(32, 3) * 2 - 1,
                        "next": {"state": torch.randn(32, 128), "reward": torch.rand(32, 1),
                                 "done": torch.zeros(32, 1, dtype=torch.bool),
                                 "terminated": torch.zeros(32, 1, dtype=torch.bool),
                                 "truncated": torch.zeros(32, 1, dtype=torch.bool)}}, [32])
    runs = {}
    for vmap in (True, False):
        torch.manual_seed(0)
        actor, qvalue = make_agent(128, hidden=32)
        loss, updater = make_loss(actor, qvalue, qvalue_vmap=vmap)
        assert loss.deactivate_vmap is (not vmap)
        torch.manual_seed(1)  # the same sampled actions in both
        terms = make_update(loss, updater, make_optimizers(loss))(batch)
        runs[vmap] = terms, [p.detach().clone() for p in loss.parameters()]
    for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
        torch.testing.assert_close(runs[True][0][key], runs[False][0][key], rtol=1e-5, atol=1e-6)
    for a, b in zip(runs[True][1], runs[False][1], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_behaviour_cloning_loss_pulls_the_deterministic_action_to_the_expert():
    from tensordict import TensorDict

    from zoo.rl.train import behaviour_cloning_loss

    torch.manual_seed(0)
    actor, qvalue = make_agent(128, hidden=32)
    loss, _ = make_loss(actor, qvalue)
    optim = make_optimizers(loss)["actor"]  # the optimiser SAC steps: BC must reach its parameters
    demos = TensorDict({"state": torch.randn(16, 128), "action": torch.rand(16, 3) * 1.6 - 0.8}, [16])
    before = float(behaviour_cloning_loss(actor, demos).detach())
    for _ in range(100):
        optim.zero_grad()
        behaviour_cloning_loss(actor, demos).backward()
        optim.step()
    assert float(behaviour_cloning_loss(actor, demos).detach()) < 0.1 * before


def test_demos_are_encoded_transitions_with_recomputed_rewards(synthetic_dataset_dir):
    from zoo.envs.reward import compute_reward

    model = fresh_model()
    demos = load_demos(model, synthetic_dataset_dir, splits=("train", "val", "test"), only_expert=False,
                       progress=False)
    assert set(demos.keys(True, True)) == set(TRANSITION_KEYS)
    assert demos["state"].shape[-1] == 128 and torch.isfinite(demos["state"]).all()
    # rewards are the env's reward function of peg_to_hole_next, not the stored reward column
    import h5py

    from zoo.datamodules.hdf5 import dataset_path

    with h5py.File(dataset_path(synthetic_dataset_dir, 0)) as f:
        p_next = np.concatenate([g["peg_to_hole_next"][()] for g in f["episodes"].values()])
    allowed = set(np.round(compute_reward(p_next.astype(np.float64)), 5).tolist())
    assert set(np.round(demos["next", "reward"].squeeze(-1).numpy().astype(np.float64), 5).tolist()) <= allowed
    assert not demos["next", "truncated"].any()
    # in order, transition by transition: the reward of step t is compute_reward(peg_to_hole_next[t])
    from zoo.envs.reward import is_success
    from zoo.rl.sac import data_settings, read_split_episodes

    d, fr, seed = data_settings(model, synthetic_dataset_dir)
    expected = []
    for ep in read_split_episodes(d, ("train", "val", "test"), fr, seed, ("peg_to_hole_next",)):
        p = ep["peg_to_hole_next"].astype(np.float64)
        term = np.asarray(is_success(p), bool).reshape(-1)
        keep = np.ones(len(p), bool)
        keep[-1] = bool(term[-1])
        if term.any():
            keep &= np.arange(len(p)) <= int(np.argmax(term))
        expected.append(compute_reward(p[keep]))
    np.testing.assert_allclose(demos["next", "reward"].squeeze(-1).numpy(), np.concatenate(expected), rtol=1e-5)


def _run(module, *args, timeout=240):
    return subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow
def test_train_checkpoint_resume_and_evaluate(tmp_path):
    model = fit_thresholds(fresh_model(), fire=("force",))
    ckpt = save_checkpoint(model, tmp_path / "rep.ckpt")
    out = tmp_path / "rl"
    common = [f"run={ckpt}", "rl.demos=false", "rl.frames_per_batch=10", "rl.batch_size=8", "rl.hidden=32",
              "rl.env.horizon=8", "rl.eval_every=20", "rl.eval_episodes=1", "rl.checkpoint_every=10",
              "progress=false", f"tb_root={tmp_path / 'tb'}", f"hydra.run.dir={out}"]
    r = _run("zoo.rl.train", "rl.total_frames=20", *common)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 20 and s["updates"] == 20 and (out / "checkpoints" / "last.pt").is_file()
    assert (out / "curve.csv").is_file() and any((tmp_path / "tb").rglob("events.out.tfevents*"))
    r = _run("zoo.rl.train", "rl.total_frames=30", *common)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "resuming from" in r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 30 and s["updates"] == 30
    assert (out / "checkpoints" / "best.pt").is_file() and s["best"]["frames"] in (20, 30)  # rl.keep_best (cpu)
    ev = tmp_path / "eval"
    r = _run("zoo.rl.evaluate", f"policies=[{out}]", "rl.eval_trials=1", "conditions=[normal,force_comp]",
             "progress=false", f"hydra.run.dir={ev}")
    assert r.returncode == 0, r.stderr[-2000:]
    md = (ev / "success.md").read_text()
    assert "Normal" in md and "Force Comp." in md and "96.7" in md
    assert (ev / "success.csv").read_text().count("\n") == 3 and (ev / "success.png").is_file()
    assert ",best.pt" in (ev / "success.csv").read_text()  # acted from the kept-best actor


def test_compensated_without_thresholds_fails_before_training(tmp_path):
    ckpt = save_checkpoint(fresh_model(), tmp_path / "rep.ckpt")
    r = _run("zoo.rl.train", f"run={ckpt}", "rl.mode=compensated", "rl.corrupt=rgb", "rl.demos=false",
             f"hydra.run.dir={tmp_path / 'rl'}", f"tb_root={tmp_path / 'tb'}", timeout=120)
    assert r.returncode == 2
    assert "thresholds" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "rl" / "checkpoints").exists()


def test_networks_keep_checkpoint_keys_and_initial_weights():
    """The torchrl MLPs hold the modules of the nn.Sequential networks policy checkpoints were saved
    from: the same state_dict keys and, drawn in the same order, the same initial weights."""
    def sequential(n_in, n_out, hidden, layers, layer_norm):  # the networks before torchrl's MLP
        mods, d = [], n_in
        for _ in range(layers):
            mods += [torch.nn.Linear(d, hidden), *([torch.nn.LayerNorm(hidden)] if layer_norm else []), torch.nn.ReLU()]
            d = hidden
        return torch.nn.Sequential(*mods, torch.nn.Linear(d, n_out))

    torch.manual_seed(0)
    actor, qvalue = make_agent(128, hidden=32)
    torch.manual_seed(0)
    old_actor, old_critic = sequential(128, 6, 32, 2, False), sequential(131, 1, 32, 2, True)
    want = {f"module.0.module.0.{k}": v for k, v in old_actor.state_dict().items()}
    assert list(actor.state_dict()) == list(want)
    assert all(torch.equal(actor.state_dict()[k], v) for k, v in want.items())
    want = {f"module.net.{k}": v for k, v in old_critic.state_dict().items()}
    assert list(qvalue.state_dict()) == list(want)
    assert all(torch.equal(qvalue.state_dict()[k], v) for k, v in want.items())


def test_agent_sizes_come_from_the_specs():
    from zoo.rl.env import action_spec
    from zoo.rl.sac import ACTION_DIM
    from zoo.rl.train import build_agent
    from zoo.rl.transforms import state_dim

    assert ACTION_DIM == action_spec().shape[-1] == 3 and state_dim(fresh_model()) == 128
    rl = {"hidden": 16, "layers": 1, "critic_layer_norm": True, "gamma": 0.99, "tau": 0.005, "alpha_init": 0.2}
    actor, qvalue, loss, _ = build_agent(rl, state_dim=64, action_dim=2)
    assert actor.state_dict()["module.0.module.0.0.weight"].shape == (16, 64)
    assert actor.state_dict()["module.0.module.0.2.weight"].shape == (4, 16)  # loc and scale per action dim
    assert qvalue.state_dict()["module.net.0.weight"].shape == (16, 66)
    assert float(loss.target_entropy) == -2.0


def test_whitened_state_without_demos_is_refused_before_training(tmp_path):
    ckpt = save_checkpoint(fresh_model(), tmp_path / "rep.ckpt")
    r = _run("zoo.rl.train", f"run={ckpt}", "rl.state_norm=whiten", "rl.demos=false",
             f"hydra.run.dir={tmp_path / 'rl'}", f"tb_root={tmp_path / 'tb'}", timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "rl.state_norm=whiten is fitted on the clean demo latents: it needs rl.demos=true" in r.stderr.strip()
    assert not (tmp_path / "rl" / "checkpoints").exists()


@pytest.mark.slow
def test_whitened_policy_trains_on_demo_statistics_and_evaluates_from_its_checkpoint(tmp_path, synthetic_dataset_dir):
    from zoo.rl.sac import StateWhitening

    model = fit_thresholds(fresh_model())
    ckpt = save_checkpoint(model, tmp_path / "rep.ckpt")
    out = tmp_path / "rl"
    # with modality-dropout replay (its z′ copies among the demos): still the clean demo latents' statistics
    r = _run("zoo.rl.train", f"run={ckpt}", "rl.state_norm=whiten", f"rl.data_dir={synthetic_dataset_dir}",
             "rl.modality_dropout=1.0", "rl.demo_splits=[train,val,test]", "rl.demo_only_expert=false", "rl.total_frames=20",
             "rl.frames_per_batch=10", "rl.batch_size=8", "rl.hidden=32", "rl.env.horizon=8", "rl.eval_every=20",
             "rl.eval_episodes=1", "progress=false", f"tb_root={tmp_path / 'tb'}", f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr[-2000:]
    payload = torch.load(out / "checkpoints" / "best.pt", map_location="cpu", weights_only=False)
    demos = load_demos(model, synthetic_dataset_dir, splits=("train", "val", "test"), only_expert=False,
                       progress=False)
    actor_mean = next(v for k, v in payload["actor"].items() if k.endswith("0.mean"))
    assert torch.allclose(actor_mean, demos["state"].mean(0), atol=1e-5)  # fitted on the demo latents
    from zoo.rl.evaluate import load_policy

    actor, _ = load_policy(out)
    norm = next(m for m in actor.modules() if isinstance(m, StateWhitening))
    assert torch.equal(norm.mean, actor_mean) and not torch.equal(norm.transform, torch.eye(128))
    ev = tmp_path / "eval"
    r = _run("zoo.rl.evaluate", f"policies=[{out}]", "rl.eval_trials=1", "conditions=[normal]", "progress=false",
             f"hydra.run.dir={ev}")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Normal" in (ev / "success.md").read_text()
