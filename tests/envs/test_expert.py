"""The scripted expert on the real simulator."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from zoo.envs import PegInsertionEnv, ScriptedExpert


@pytest.fixture(scope="module")
def env():
    e = PegInsertionEnv(render=False, horizon=200)
    yield e
    e.close()


def _run(env, expert, seed):
    obs = env.reset(seed=seed)
    expert.reset()
    for _ in range(env.horizon):
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        if terminated or truncated:
            break
    return info["success"]


def test_action_contract(env):
    expert = ScriptedExpert(noise_std=0.5, seed=0)
    obs = env.reset(seed=0)
    for _ in range(5):
        a = expert.act(obs)
        assert a.shape == (3,) and a.dtype == np.float32
        assert np.all(np.abs(a) <= 1.0)
        obs = env.step(a)[0]


def test_noise_is_seeded_and_reset_clears_state(env):
    obs = env.reset(seed=1)
    a1 = [ScriptedExpert(noise_std=0.1, seed=3).act(obs) for _ in range(2)]
    np.testing.assert_array_equal(a1[0], a1[1])
    e = ScriptedExpert()
    for _ in range(30):
        obs = env.step(e.act(obs))[0]
    assert e.phase != "reach"
    e.reset()
    assert e.phase == "reach"
    with pytest.raises(ValueError):
        ScriptedExpert(noise_std=-1.0)


def test_expert_succeeds_fast(env):
    expert = ScriptedExpert(noise_std=0.03, seed=0)
    wins = sum(_run(env, expert, 100 + i) for i in range(5))
    assert wins >= 4


@pytest.mark.slow
def test_expert_success_rate_20_episodes(env):
    expert = ScriptedExpert(noise_std=0.03, seed=1)
    wins = sum(_run(env, expert, 500 + i) for i in range(20))
    assert wins >= 18  # >= 90 %
