"""Real-simulation tests of the peg-insertion environment (no mocks)."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from zoo.envs import PegInsertionEnv, ScriptedExpert, compute_reward, is_success
from zoo.envs.reward import SUCCESS_DEPTH, SUCCESS_REWARD
from zoo.envs.scene import HOLE_SIZE, PEG_SIZE

S = 128


@pytest.fixture(scope="module")
def env():
    e = PegInsertionEnv(render=True, render_quality="fast", with_mask=True)
    yield e
    e.close()


@pytest.fixture(scope="module")
def state_env():
    e = PegInsertionEnv(render=False, horizon=200)
    yield e
    e.close()


def test_geometry_constants():
    assert PEG_SIZE == (0.014, 0.014, 0.075)
    assert HOLE_SIZE - PEG_SIZE[0] == pytest.approx(0.002)  # 1 mm clearance on every side


def test_observation_keys_shapes_dtypes(env):
    obs = env.reset(seed=0)
    expected = {
        "rgb": ((3, S, S), np.uint8),
        "depth": ((1, S, S), np.float32),
        "force": ((32, 6), np.float32),
        "proprio": ((13,), np.float32),
        "contact": ((), np.bool_),
        "peg_to_hole": ((3,), np.float32),
        "state": ((16,), np.float32),
        "robot_mask": ((1, S, S), np.bool_),
    }
    assert set(obs) == set(expected)
    for key, (shape, dtype) in expected.items():
        arr = np.asarray(obs[key])
        assert arr.shape == shape, key
        assert arr.dtype == dtype, key
    near, far = env.depth_range
    assert near > 0 and far > near
    assert obs["depth"].min() >= near and obs["depth"].max() <= far
    assert obs["depth"].min() < far  # something in range is visible
    assert np.isfinite(obs["force"]).all() and np.abs(obs["force"]).max() < 1e-6  # tared at reset
    assert obs["rgb"].std() > 5  # not a blank frame
    q = obs["proprio"][3:7]
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-4)
    assert not obs["contact"]
    # start: several cm above the hole, a few cm off laterally
    p = obs["peg_to_hole"]
    assert 0.05 < p[2] < 0.11
    assert np.abs(p[:2]).max() <= 0.031
    # state layout: ee pos | ee lin vel | peg_to_hole | contact | latest F/T
    st = obs["state"]
    np.testing.assert_allclose(st[0:3], obs["proprio"][0:3])
    np.testing.assert_allclose(st[3:6], obs["proprio"][7:10])
    np.testing.assert_allclose(st[6:9], p)
    assert st[9] == 0.0
    np.testing.assert_allclose(st[10:16], obs["force"][-1])


def test_peg_vertical_at_reset(env):
    env.reset(seed=3)
    d = env.sim.data._data
    R = d.site_xmat[env.robosuite_env.eef_sid].reshape(3, 3)
    assert R[2, 2] == pytest.approx(-1.0, abs=1e-4)  # tool z axis points straight down


def test_image_row_zero_is_top(env):
    obs = env.reset(seed=1)
    depth = obs["depth"][0]
    # the camera looks down at the table: near table at the bottom, far table/background at the top
    assert depth[-10:].mean() < depth[:10].mean()
    # rgb is the OpenGL frame (row 0 = bottom) flipped, from the same camera
    raw = env.sim.render(width=S, height=S, camera_name=env.robosuite_env.CAMERA)
    np.testing.assert_array_equal(obs["rgb"], raw[::-1].transpose(2, 0, 1))
    # the robot comes down from the top of the frame
    mask = obs["robot_mask"][0]
    assert mask[: S // 2].sum() > mask[S // 2 :].sum()


def test_robot_mask_matches_frame(env):
    obs = env.reset(seed=2)
    mask = obs["robot_mask"][0]
    assert 50 < mask.sum() < 0.8 * mask.size
    depth = obs["depth"][0]
    # robot pixels are nearer than the clipped background, and the mask is not the table
    assert np.median(depth[mask]) < env.depth_range[1] - 0.05
    assert depth[mask].mean() < depth[~mask].mean()


def _drive_to(env, obs, target_p2h, steps=40, gain=1.0):
    for _ in range(steps):
        a = np.clip((np.asarray(target_p2h) - obs["peg_to_hole"]) / 0.05 * gain, -1, 1)
        obs, *_ = env.step(a)
    return obs


def test_force_in_contact_above_free_space(state_env):
    env = state_env
    obs = env.reset(seed=4)
    # free space: move around above the hole
    free = []
    obs = _drive_to(env, obs, (0.018, 0.0, 0.03), steps=25)
    for _ in range(10):
        obs, *_ = env.step(np.array([0.0, 0.0, 0.05]))
        free.append(np.linalg.norm(obs["force"][:, :3], axis=1))
    assert not obs["contact"]
    # press the peg tip down on the hole wall (the rim is HOLE_SIZE/2 .. HOLE_SIZE/2 + 2 cm off-axis)
    contact_forces = []
    for _ in range(15):
        obs, *_ = env.step(np.array([0.0, 0.0, -0.5]))
        if obs["contact"]:
            contact_forces.append(np.linalg.norm(obs["force"][:, :3], axis=1))
    assert obs["contact"]
    assert len(contact_forces) >= 5
    free_med = np.median(np.concatenate(free))
    contact_med = np.median(np.concatenate(contact_forces[-5:]))
    assert contact_med > 5 * max(free_med, 1e-3)
    assert contact_med > 2.0  # newtons
    assert obs["state"][9] == 1.0


def test_force_history_at_substep_rate(state_env):
    env = state_env
    env.reset(seed=5)
    for _ in range(3):
        obs, *_ = env.step(np.array([1.0, -1.0, 0.5]))
    f = obs["force"]
    # 25 physics substeps per control step: the history changes within a control step
    assert len(np.unique(f.round(6), axis=0)) > 25


def test_same_seed_same_episode_and_different_seeds_differ(env):
    a = env.reset(seed=11)
    hole_a = env.hole_position
    b = env.reset(seed=11)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    np.testing.assert_array_equal(hole_a, env.hole_position)
    act = np.array([0.3, -0.2, -0.4])
    sa = env.step(act)[0]
    env.reset(seed=11)
    sb = env.step(act)[0]
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
    starts, holes = [], []
    for s in (12, 13, 14):
        starts.append(env.reset(seed=s)["proprio"][:3])
        holes.append(env.hole_position)
    assert len({tuple(np.round(p, 6)) for p in starts}) == 3
    # the default hole is fixed (hole_range=0); the start pose is what the seed draws
    assert len({tuple(np.round(h, 9)) for h in holes}) == 1


def test_hole_range_randomises_the_hole():
    e2 = PegInsertionEnv(render=False, hole_range=0.025)
    try:
        holes = []
        for s in (12, 13, 14):
            e2.reset(seed=s)
            holes.append(e2.hole_position)
    finally:
        e2.close()
    assert len({tuple(np.round(h, 6)) for h in holes}) == 3
    assert np.abs(np.array(holes)[:, :2] - np.array(holes)[0, :2]).max() <= 0.05


def test_seeded_constructor_is_reproducible(state_env):
    e2 = PegInsertionEnv(render=False, seed=7)
    try:
        first = e2.reset()["peg_to_hole"]
        np.testing.assert_array_equal(first, state_env.reset(seed=7)["peg_to_hole"])
    finally:
        e2.close()


def test_truncation_at_horizon():
    env = PegInsertionEnv(render=False, horizon=5)
    try:
        env.reset(seed=0)
        for t in range(1, 6):
            obs, reward, terminated, truncated, info = env.step(np.zeros(3))
            assert not terminated
            assert truncated == (t == 5)
            assert 0.0 <= reward <= 1.0 or (reward == SUCCESS_REWARD and info["success"])
            assert info["unstable"] is False
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(3))
        env.reset()  # a new episode starts cleanly
        assert not env.step(np.zeros(3))[3]
    finally:
        env.close()


def test_termination_on_success(state_env):
    env = state_env
    expert = ScriptedExpert(noise_std=0.0, seed=0)
    obs = env.reset(seed=21)
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(expert.act(obs))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["success"] and reward == SUCCESS_REWARD
    assert info["insertion_depth"] >= SUCCESS_DEPTH
    assert is_success(obs["peg_to_hole"])


@pytest.mark.parametrize(
    "action",
    [np.zeros(2), np.zeros((1, 3)), np.array([0.0, np.nan, 0.0]), [np.inf, 0, 0], "abc", None],
)
def test_bad_action_raises(state_env, action):
    state_env.reset(seed=0)
    with pytest.raises(ValueError):
        state_env.step(action)


def test_bad_render_quality_raises():
    with pytest.raises(ValueError, match="fast"):
        PegInsertionEnv(render_quality="ultra")


def test_instability_ends_episode_cleanly(state_env, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    env = state_env
    obs0 = env.reset(seed=8)
    obs1, *_ = env.step(np.zeros(3))
    env.sim.data.qvel[:] = np.nan
    obs, reward, terminated, truncated, info = env.step(np.zeros(3))
    assert truncated and not terminated
    assert info["unstable"] is True and info["success"] is False
    for k, v in obs.items():
        assert np.all(np.isfinite(np.asarray(v, dtype=float))), k
        np.testing.assert_array_equal(v, obs1[k])  # the last good observation
    assert np.isfinite(reward)
    obs = env.reset(seed=8)  # the env recovers on reset
    np.testing.assert_array_equal(obs["peg_to_hole"], obs0["peg_to_hole"])
    assert not env.step(np.zeros(3))[4]["unstable"]


def test_config_is_plain_and_rebuilds(state_env):
    cfg = state_env.config
    json.dumps(cfg)
    assert cfg["render"] is False and cfg["horizon"] == 200 and cfg["render_quality"] == "fast"
    cfg["render"] = False
    e2 = PegInsertionEnv(**cfg)
    try:
        assert e2.config == state_env.config
    finally:
        e2.close()


def test_full_quality_render():
    env = PegInsertionEnv(render=True, render_quality="full")
    try:
        obs = env.reset(seed=0)
        assert obs["rgb"].shape == (3, S, S) and obs["rgb"].std() > 5
        assert "robot_mask" not in obs
        obs, *_ = env.step(np.zeros(3))
        assert obs["depth"].shape == (1, S, S)
    finally:
        env.close()


def test_reward_and_success_pure_functions():
    assert is_success([0.0, 0.0, -0.03]) and not is_success([0.0, 0.0, -0.02])
    assert not is_success([0.01, 0.0, -0.03])
    assert compute_reward([0.0, 0.0, -0.026]) == SUCCESS_REWARD
    # success ends the episode: it must be worth more than collecting the best non-success reward
    # (< 1 per step) for ever at the RL configs' gamma
    from zoo.cli import compose

    assert SUCCESS_REWARD >= 1.0 / (1.0 - compose("rl_train", ["run=x"]).rl.gamma)
    far = compute_reward([0.2, 0.2, 0.3])
    hover = compute_reward([0.0, 0.0, 0.02])
    half = compute_reward([0.0, 0.0, -0.0125])
    assert 0.0 <= far < 0.1 and hover == pytest.approx(0.5) and half == pytest.approx(0.75)
    # monotone along the nominal approach: above -> hover -> entrance -> deep
    path = [
        [0.03, 0.0, 0.1],
        [0.005, 0.0, 0.05],
        [0.001, 0.0, 0.02],
        [0.0, 0.0, 0.0],
        [0.0, 0.0, -0.02],
    ]
    r = [compute_reward(p) for p in path]
    assert all(x < y for x, y in zip(r, r[1:], strict=False))
    # vectorised over (..., 3), identical to the scalar version
    batch = np.random.default_rng(0).uniform(-0.05, 0.1, size=(4, 5, 3))
    rb = compute_reward(batch)
    assert rb.shape == (4, 5) and ((rb >= 0) & ((rb <= 1) | (rb == SUCCESS_REWARD))).all()
    np.testing.assert_allclose(rb[1, 2], compute_reward(batch[1, 2]))
    assert is_success(batch).shape == (4, 5)
    with pytest.raises(ValueError):
        compute_reward([0.0, 0.0])


def test_closing_another_env_leaves_this_envs_images_intact():
    """Two rendering envs in one process (SAC's training and evaluation envs): closing one must not
    change what the other renders (robosuite leaves the GL context choice to the caller)."""
    with PegInsertionEnv() as b:
        b.reset(seed=2)
        ref = b.step(np.zeros(3))[0]
        other = PegInsertionEnv()
        other.reset(seed=1)
        other.close()
        b.reset(seed=2)
        again = b.step(np.zeros(3))[0]
    np.testing.assert_array_equal(again["rgb"], ref["rgb"])
    np.testing.assert_array_equal(again["depth"], ref["depth"])


def test_config_for_is_the_built_config_without_a_simulator(state_env):
    """What ``zoo.collect``'s parent records when its workers simulate: the same dict, the same errors."""
    assert PegInsertionEnv.config_for(render=False, horizon=200) == state_env.config
    built = PegInsertionEnv(render=True, with_mask=True, hole_range=0.01, seed=3)
    try:
        assert PegInsertionEnv.config_for(render=True, with_mask=True, hole_range=0.01, seed=3) == built.config
    finally:
        built.close()
    with pytest.raises(ValueError, match="fast"):
        PegInsertionEnv.config_for(render_quality="ultra")
    with pytest.raises(ValueError, match="with_mask"):
        PegInsertionEnv.config_for(render=False, with_mask=True)
    with pytest.raises(TypeError, match="hole_rnage"):
        PegInsertionEnv.config_for(hole_rnage=0.01)
