"""``rl.device``: where the SAC networks, their updates and the replay buffer live.

On a CPU-only machine the CUDA path is checked for what can be checked there (the config is refused in
one line; ``cpu`` keeps the collector and the agent as they always were); the last test
runs one collector batch and SAC updates with the networks on the GPU and the env on the CPU wherever
torch sees one.
"""

from __future__ import annotations

import pytest
import torch
from rl_helpers import fresh_model

from zoo.cli import compose
from zoo.errors import ConfigError
from zoo.rl import sac_device
from zoo.validation import check_rl_train_config

CUDA = torch.cuda.is_available()


def test_rl_device_defaults_to_the_cpu_and_refuses_what_it_cannot_use_in_one_line(monkeypatch):
    assert compose("rl_train", ["run=x"]).rl.device == "cpu"
    assert sac_device({}) == torch.device("cpu")  # a policy trained before rl.device existed
    assert sac_device({"device": "cpu"}) == torch.device("cpu")
    for bad in ("tpu", "gpu", "cuda:x"):
        with pytest.raises(ConfigError, match=rf"rl.device='{bad}': valid choices are cpu, cuda, cuda:<index>"):
            sac_device({"device": bad})
    with pytest.raises(ConfigError, match="rl.device='mps'"):
        check_rl_train_config(compose("rl_train", ["run=x", "rl.device=mps"]))

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match="rl.device=cuda: torch .* sees no CUDA device on this machine") as err:
        check_rl_train_config(compose("rl_train", ["run=x", "rl.device=cuda"]))
    assert "\n" not in str(err.value)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    with pytest.raises(ConfigError, match=r"rl.device=cuda:1: this machine has 1 CUDA device\(s\), indices 0-0"):
        sac_device({"device": "cuda:1"})
    assert sac_device({"device": "cuda:0"}) == torch.device("cuda:0")


def test_on_the_cpu_the_collector_and_the_replay_buffer_are_unchanged():
    from zoo.rl.sac import make_agent, make_collector, make_env, make_replay_buffer

    actor, _ = make_agent(128, hidden=32)
    for device in (None, torch.device("cpu")):
        env = make_env(fresh_model(), {"horizon": 20}, seed=0)  # a collector's shutdown closes its env
        collector = make_collector(env, actor, frames_per_batch=4, total_frames=4, policy_device=device)
        # no device arguments reach TorchRL: its collector then follows the env and the policy, as before
        assert collector.policy_device in (None, torch.device("cpu"))
        assert next(iter(collector))["action"].device == torch.device("cpu")
        collector.shutdown()
    assert make_replay_buffer(10, 2).storage.device == torch.device("cpu")


@pytest.mark.skipif(not CUDA, reason="needs a CUDA device (rl.device=cuda)")
def test_sac_on_the_gpu_acts_in_a_cpu_env_and_updates_there():
    from zoo.rl.sac import (
        make_collector,
        make_env,
        make_optimizers,
        make_replay_buffer,
        transitions,
    )
    from zoo.rl.train import build_agent, evaluate_policy, make_update

    rl = {"hidden": 32, "layers": 2, "critic_layer_norm": True, "gamma": 0.99, "tau": 0.005, "alpha_init": 0.2}
    device = sac_device({"device": "cuda"})
    actor, _, loss, updater = build_agent(rl, device=device)
    assert {p.device.type for p in loss.parameters()} == {"cuda"}
    env = make_env(fresh_model(), {"horizon": 10}, seed=0)
    collector = make_collector(env, actor, frames_per_batch=8, total_frames=8, policy_device=device)
    data = next(iter(collector))
    collector.shutdown()
    assert data["action"].device.type == "cpu" and data.numel() == 8  # stored on the CPU
    rb = make_replay_buffer(100, 8, device=device)
    rb.extend(transitions(data))
    update = make_update(loss, updater, make_optimizers(loss), precision="bf16-mixed")
    td = update(rb.sample())
    assert td["loss_qvalue"].device.type == "cuda" and torch.isfinite(td["loss_qvalue"])
    ev = evaluate_policy(make_env(fresh_model(), {"horizon": 10}, seed=1), actor, episodes=1, seed=0, horizon=10)
    assert ev["episodes"] == 1
