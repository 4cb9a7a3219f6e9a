"""TorchRL env over the peg-insertion simulator and the frozen-model transforms."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from rl_helpers import fit_thresholds, fresh_model
from torchrl.envs.utils import check_env_specs

from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ZooError
from zoo.rl.env import PegInsertionTorchEnv, make_zoo_env
from zoo.rl.transforms import SensorCorruption, ZooEncoder, is_frozen


def _encoder(env) -> ZooEncoder:
    return next(t for t in env.transform if isinstance(t, ZooEncoder))


def test_base_env_specs_and_truncation_at_horizon():
    env = PegInsertionTorchEnv({"horizon": 3}, seed=0)
    check_env_specs(env)
    td = env.rollout(10, break_when_any_done=True)  # zero-ish random actions never succeed in 3 steps
    assert td.batch_size == torch.Size([3])
    nxt = td["next"]
    assert nxt["truncated"].squeeze(-1).tolist() == [False, False, True]
    assert not nxt["terminated"].any()
    assert nxt["done"].squeeze(-1).tolist() == [False, False, True]
    env.close()


class _FakeSim:
    """Stands in for PegInsertionEnv.step: success at step 2 or instability at step 2."""

    def __init__(self, real, event):
        self.real, self.event, self.t = real, event, 0

    def __call__(self, action):
        obs, r, term, trunc, info = self.real(action)
        self.t += 1
        if self.t == 2 and self.event == "success":
            return obs, 1.0, True, False, {**info, "success": True}
        if self.t == 2 and self.event == "unstable":
            return obs, 0.0, False, True, {**info, "unstable": True, "success": False}
        return obs, r, term, trunc, info


@pytest.mark.parametrize("event", ["success", "unstable"])
def test_termination_vs_truncation(event):
    env = PegInsertionTorchEnv({"horizon": 50}, seed=0)
    env.sim.step = _FakeSim(env.sim.step, event)
    td = env.rollout(10, break_when_any_done=True)
    last = td["next"][-1]
    assert td.batch_size == torch.Size([2])
    assert bool(last["done"])
    if event == "success":
        assert bool(last["terminated"]) and not bool(last["truncated"]) and bool(last["success"])
    else:
        assert bool(last["truncated"]) and not bool(last["terminated"]) and bool(last["unstable"])
        assert env.unstable_episodes == 1
    env.close()


def test_transformed_env_specs_reset_encoded_and_frozen():
    model = fresh_model()
    env = make_zoo_env(model, {"horizon": 4}, mode="normal", seed=0, keep_raw=True)
    check_env_specs(env)
    enc = _encoder(env)
    assert enc.model is model and is_frozen(model)
    assert not any(p.requires_grad for p in model.parameters())
    env.train()  # the transform may be put in train mode; the frozen model stays in eval mode
    assert is_frozen(model)
    td = env.reset()
    assert td["state"].shape == (128,) and torch.isfinite(td["state"]).all()
    batch = {k: td[k][None] for k in ("rgb", "depth", "force", "proprio")}
    with torch.no_grad():
        expected = model.encode(batch)[0]
    torch.testing.assert_close(td["state"], expected)
    # the default env carries latents only
    lean = make_zoo_env(model, {"horizon": 4}, mode="normal", seed=0)
    td = lean.reset()
    assert "state" in td.keys() and not {"rgb", "depth", "force", "proprio"} & set(td.keys())
    assert "rgb" not in lean.observation_spec.keys()
    env.close()
    lean.close()


@pytest.mark.parametrize("modality", DROPPABLE)
def test_compensated_rejects_the_corrupted_modality(modality):
    model = fit_thresholds(fresh_model(), fire=(modality,))
    env = make_zoo_env(model, {"horizon": 10}, mode="compensated", corrupt=modality, seed=1, keep_raw=True)
    td = env.rollout(2, break_when_any_done=False)
    corr = next(t for t in env.transform if isinstance(t, SensorCorruption))
    assert len(corr.history) == 3  # reset + 2 steps, a kind drawn each time
    for obs in (td, td["next"]):
        batch = {k: obs[k] for k in ("rgb", "depth", "force", "proprio")}
        with torch.no_grad():
            without = model.encode(batch, drop=(modality,))
            full = model.encode(batch)
        assert (obs["rejected"] == DROPPABLE.index(modality)).all()
        torch.testing.assert_close(obs["state"], without)  # the corrupted expert is absent
        assert not torch.allclose(obs["state"], full)
    # uncompensated: the corrupted input goes straight through
    env_u = make_zoo_env(model, {"horizon": 10}, mode="uncompensated", corrupt=modality, seed=1, keep_raw=True)
    td = env_u.reset()
    batch = {k: td[k][None] for k in ("rgb", "depth", "force", "proprio")}
    with torch.no_grad():
        torch.testing.assert_close(td["state"], model.encode(batch)[0])
    assert int(td["rejected"]) == -1
    env.close()
    env_u.close()


def test_compensated_without_thresholds_is_a_clear_error():
    with pytest.raises(ZooError, match="thresholds"):
        make_zoo_env(fresh_model(), {"horizon": 5}, mode="compensated", corrupt="rgb")


def test_nan_observation_is_rejected_and_the_episode_goes_on():
    model = fresh_model("loose")
    env = make_zoo_env(model, {"horizon": 20}, mode="compensated", seed=0)
    real = env.base_env.sim.step

    def nan_force(action):
        obs, r, term, trunc, info = real(action)
        obs["force"] = np.full_like(obs["force"], np.nan)
        return obs, r, term, trunc, info

    env.base_env.sim.step = nan_force
    td = env.rollout(3, break_when_any_done=True)
    assert td.batch_size == torch.Size([3])  # not ended by the NaN
    assert not td["next", "done"].any()
    assert (td["next", "rejected"] == DROPPABLE.index("force")).all()
    assert torch.isfinite(td["next", "state"]).all()
    env.close()


@pytest.mark.parametrize("mode,corrupt,drop_states", [
    ("normal", None, False), ("normal", None, True), ("compensated", None, False),
    ("compensated", "rgb", False), ("uncompensated", "force", False), ("uncompensated", "depth", True),
])
def test_every_latent_only_env_variant_passes_check_env_specs(mode, corrupt, drop_states):
    """The envs SAC trains and is evaluated on (latents only, no raw sensors), not just keep_raw."""
    model = fresh_model("loose")
    env = make_zoo_env(model, {"horizon": 4}, mode=mode, corrupt=corrupt, seed=0, drop_states=drop_states)
    check_env_specs(env)
    td = env.rollout(2)
    assert td["next", "state"].shape[-1] == 128
    assert ("state_drop" in td.keys()) == drop_states
    if drop_states:
        assert td["state_drop"].shape[-2:] == (len(DROPPABLE), 128)
    env.close()
