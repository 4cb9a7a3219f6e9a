"""Batched (lockstep) Table I evaluation: the same per-trial results as one trial at a time."""

from __future__ import annotations

import pytest
import torch
from rl_helpers import fresh_model, saved_policy
from tensordict import TensorDict

from zoo.rl.env import make_zoo_env
from zoo.rl.evaluate import EnvPool, rollout_trials, summarize_trials
from zoo.rl.train import build_agent, evaluate_policy
from zoo.rl.transforms import freeze

RL = {"hidden": 32, "layers": 2, "critic_layer_norm": True, "gamma": 0.99, "tau": 0.005, "alpha_init": 0.2}
ENV = {"horizon": 6, "render_quality": "fast"}
SEEDS = [11, 12, 13]


@pytest.fixture(scope="module")
def agent():
    torch.manual_seed(0)
    actor, *_ = build_agent(RL)
    return actor.eval()


@pytest.fixture(scope="module")
def tight_model():
    return freeze(fresh_model("tight"))  # compensated mode rejects a modality at every step


def _one_by_one(model, actor, mode, corrupt):
    """Today's path, one fresh transformed env per trial (its corruption generator seeded by the trial)."""
    out = []
    for s in SEEDS:
        env = make_zoo_env(model, ENV, mode=mode, corrupt=corrupt, seed=s)
        out.append(evaluate_policy(env, actor, 1, s, ENV["horizon"]))
        env.close()
    return out


@pytest.mark.parametrize("mode,corrupt", [("normal", None), ("compensated", "rgb")])
def test_batched_matches_one_by_one(tight_model, agent, mode, corrupt):
    ref = _one_by_one(tight_model, agent, mode, corrupt)
    pool = EnvPool()
    try:
        batched = rollout_trials(tight_model, agent, ENV, mode, corrupt, SEEDS, ENV["horizon"], batch=2, pool=pool)
        alone = rollout_trials(tight_model, agent, ENV, mode, corrupt, SEEDS[1:2], ENV["horizon"], batch=1, pool=pool)
    finally:
        pool.close()
    assert [t["seed"] for t in batched] == SEEDS
    for r, t in zip(ref, batched, strict=True):
        assert r["successes"] == int(t["success"]) and r["unstable"] == int(t["unstable"])
        assert t["steps"] == ENV["horizon"]
        assert r["rejected_share"] == t["rejected"] / t["steps"]
        # the batched encoder's sums differ from batch-1 calls in the last bits (~1e-7): same outcome,
        # returns equal to float rounding
        assert t["return"] == pytest.approx(r["return"], rel=1e-5, abs=1e-5)
    if mode == "compensated":
        assert all(t["rejected"] == t["steps"] for t in batched)
    assert alone[0]["return"] == pytest.approx(batched[1]["return"], rel=1e-5, abs=1e-5)
    assert {k: alone[0][k] for k in ("success", "steps", "rejected")} == \
        {k: batched[1][k] for k in ("success", "steps", "rejected")}
    s = summarize_trials(batched)
    assert s["episodes"] == 3 and s["successes"] == sum(r["successes"] for r in ref)


def test_worker_processes_give_the_same_rows_as_one_process(tmp_path):
    """rl.eval_workers spreads whole chunks of eval_batch trials over spawned processes: every row —
    successes, rejected share and the median final peg position of failed trials (floats from the
    simulator, compared exactly) — equals the one-process run's."""
    from zoo.cli import compose
    from zoo.rl.evaluate import evaluate

    policy = saved_policy(tmp_path)
    base = [f"policies=[{policy}]", "rl.eval_trials=3", "rl.eval_batch=2", "conditions=[normal,rgb_comp]",
            "progress=false"]
    one = evaluate(compose("rl_evaluate", [*base, f"out_dir={tmp_path / 'one'}"]))
    two = evaluate(compose("rl_evaluate", [*base, f"out_dir={tmp_path / 'two'}", "rl.eval_workers=2"]))
    assert [r["condition"] for r in two] == ["normal", "rgb_comp"] and all(r["trials"] == 3 for r in two)
    assert one == two
    assert (tmp_path / "two" / "success.csv").read_text() == (tmp_path / "one" / "success.csv").read_text()


class _FakeEnv:
    """Done after ``2 + seed % 3`` steps (success when the seed is even); counts its steps."""

    def __init__(self):
        self.steps, self.t, self.seed = 0, 0, 0

    def set_seed(self, s):
        self.seed = int(s)

    def _obs(self):
        g = torch.Generator().manual_seed(self.seed * 100 + self.t)
        return {"rgb": torch.randint(0, 256, (3, 128, 128), generator=g, dtype=torch.uint8),
                "depth": torch.rand(1, 128, 128, generator=g) + 0.2, "force": torch.randn(32, 6, generator=g),
                "proprio": torch.randn(13, generator=g)}

    def reset(self):
        self.t = 0
        return TensorDict(self._obs(), batch_size=[])

    def step(self, td):
        assert td["action"].shape == (3,)
        self.t += 1
        self.steps += 1
        done = self.t >= 2 + self.seed % 3
        flag = torch.tensor([done])
        nxt = TensorDict({**self._obs(), "reward": torch.tensor([1.0]), "done": flag,
                          "terminated": flag & (self.seed % 2 == 0), "unstable": torch.tensor([False]),
                          "peg_to_hole": torch.tensor([1e-3 * self.seed, 0.0, 0.01 * self.t])}, [])
        return td.set("next", nxt)


class _FakePool:
    def __init__(self):
        self.envs = [_FakeEnv() for _ in range(4)]

    def get(self, env_kwargs, n):
        return self.envs[:n]


def test_finished_trials_stop_stepping(agent):
    model = freeze(fresh_model())
    pool = _FakePool()
    calls = []
    orig = agent.forward

    def counting(td, *a, **k):
        calls.append(td.batch_size[0])
        return orig(td, *a, **k)

    agent.forward = counting
    try:
        out = rollout_trials(model, agent, {}, "normal", "depth", [3, 4, 5], horizon=50, pool=pool)
    finally:
        del agent.forward
    assert [t["steps"] for t in out] == [2, 3, 4]
    assert [e.steps for e in pool.envs[:3]] == [2, 3, 4]
    assert calls == [3, 3, 2, 1]  # one actor call per step, for the trials still running
    assert [t["success"] for t in out] == [False, True, False]
    assert [t["return"] for t in out] == [2.0, 3.0, 4.0]
    # where the failed trials (seeds 3 and 5) left the peg: 3 and 5 mm beside the hole, 20 / 40 mm above it
    s = summarize_trials(out)
    assert s["failed_lateral_mm"] == pytest.approx(4.0) and s["failed_height_mm"] == pytest.approx(30.0)


def test_oracle_mode_rejects_exactly_the_corrupted_modality(agent):
    """``oracle`` (a perfect detector, beyond the paper): z′ without the corrupted modality, the same
    as re-fusing the encoder pass without it, whatever the thresholds say; it needs a corrupted one
    and is an evaluation mode only (training and the env refuse it)."""
    from zoo.errors import ConfigError
    from zoo.rl.transforms import ZooEncoder, encode_state, validate_mode

    model = freeze(fresh_model())  # thresholds unfitted: oracle never asks the detector
    env = _FakeEnv()
    env.set_seed(3)
    obs = env.reset()
    batch = model.normalize({k: obs[k][None] for k in ("rgb", "depth", "force", "proprio")})
    z, rejected = encode_state(model, batch, "oracle", corrupted="depth")
    with torch.no_grad():
        want = model.fuse(model.encode_experts(batch), drop=("depth",))
        full = model.fuse(model.encode_experts(batch))
    assert torch.allclose(z, want.float()) and not torch.allclose(z, full.float())
    assert rejected.tolist() == [1]  # DROPPABLE.index("depth")
    out = rollout_trials(model, agent, {}, "oracle", "force", [3, 4], horizon=50, pool=_FakePool())
    assert all(t["rejected"] == t["steps"] > 0 for t in out)
    with pytest.raises(ConfigError, match="needs one"):
        rollout_trials(model, agent, {}, "oracle", None, [3], horizon=5, pool=_FakePool())
    with pytest.raises(ConfigError, match="unknown rl mode 'oracle'"):
        validate_mode("oracle", "rgb")  # training modes
    with pytest.raises(ConfigError, match="unknown rl mode"):
        ZooEncoder(model, mode="oracle")
