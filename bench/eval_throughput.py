"""Table I evaluation throughput: one trial at a time (the old path) vs trials in lockstep (batched).

    MUJOCO_GL=egl .venv/bin/python bench/eval_throughput.py --run RUN [--trials 10] [--old-trials 2]
        [--horizon 30] [--conditions normal rgb_comp ...]

For each of Table I's seven conditions (``zoo.paper.TABLE_I_CONDITIONS``; ``--conditions`` picks
others of ``zoo.rl.evaluate.CONDITIONS`` but the old path's, which has no ``oracle`` mode), in one
process, one torch thread:

* ``old``: ``make_zoo_env`` + ``zoo.rl.train.evaluate_policy`` (one env, one trial after another,
  batch-1 encoder calls through the TorchRL transforms) — what ``zoo.rl.evaluate`` ran before;
* ``batched``: ``zoo.rl.evaluate.rollout_trials`` with all ``--trials`` in lockstep;
* ``raw env``: the same number of ``PegInsertionTorchEnv`` steps with no model (the limit).

The policy is an untrained actor, so every episode runs the full ``--horizon`` (equal work per
trial in both paths); environment construction is excluded from both. Frames/s per condition and
the Table I time per policy projected to 7 conditions × 20 trials × 200 steps.
"""

from __future__ import annotations

import argparse
import os
import time

import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", required=True, help="representation run dir or .ckpt (with fitted thresholds)")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--old-trials", type=int, default=2)
    ap.add_argument("--horizon", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--conditions", nargs="+", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from omegaconf import OmegaConf

    from zoo.paper import TABLE_I_CONDITIONS
    from zoo.rl.env import PegInsertionTorchEnv, make_zoo_env
    from zoo.rl.evaluate import CONDITIONS, EnvPool, rollout_trials
    from zoo.rl.sac import resolve_checkpoint
    from zoo.rl.train import build_agent, evaluate_policy
    from zoo.rl.transforms import load_frozen

    model = load_frozen(resolve_checkpoint(args.run), need_thresholds=True)
    rl = OmegaConf.to_container(OmegaConf.load(os.path.join(os.path.dirname(__file__), "..", "configs", "rl",
                                                            "cpu.yaml")))
    torch.manual_seed(0)
    actor = build_agent(rl)[0].eval()
    env_kwargs = {"horizon": args.horizon, "render_quality": "fast", "hole_range": 0.0}
    conditions = args.conditions or list(TABLE_I_CONDITIONS)
    if bad := [c for c in conditions if c not in CONDITIONS or CONDITIONS[c][0] == "oracle"]:
        ap.error(f"--conditions: {bad} not timed (the old path has modes normal, compensated, uncompensated)")
    print(f"torch threads {torch.get_num_threads()}, load average {os.getloadavg()}, trials {args.trials} "
          f"(old path {args.old_trials}), horizon {args.horizon}")
    pool = EnvPool()
    pool.get(env_kwargs, args.trials)
    raw_env = PegInsertionTorchEnv(env_kwargs, seed=0)
    raw_env.rollout(5, break_when_any_done=False)
    seeds = [1000 + i for i in range(args.trials)]
    rows = []
    for cond in conditions:
        mode, corrupt = CONDITIONS[cond]
        env = make_zoo_env(model, env_kwargs, mode=mode, corrupt=corrupt, seed=0)
        evaluate_policy(env, actor, 1, 999, 5)  # warm-up (oneDNN specialises per input shape)
        t = time.perf_counter()
        ev = evaluate_policy(env, actor, args.old_trials, 1000, args.horizon)
        old_fps = args.old_trials * args.horizon / (time.perf_counter() - t)
        env.close()
        rollout_trials(model, actor, env_kwargs, mode, corrupt, seeds, 3, pool=pool)  # warm-up
        t = time.perf_counter()
        out = rollout_trials(model, actor, env_kwargs, mode, corrupt, seeds, args.horizon, pool=pool)
        new_fps = sum(o["steps"] for o in out) / (time.perf_counter() - t)
        t = time.perf_counter()
        n = 0
        while n < args.trials * args.horizon:
            raw_env.rollout(args.horizon, break_when_any_done=False)
            n += args.horizon
        raw_fps = n / (time.perf_counter() - t)
        assert ev["episodes"] == args.old_trials
        rows.append((cond, old_fps, new_fps, raw_fps))
        print(f"  {cond}: old {old_fps:.1f}, batched {new_fps:.1f}, raw env {raw_fps:.1f} frames/s", flush=True)
    pool.close()
    raw_env.close()
    print("| condition | old frames/s | batched frames/s | raw env frames/s | batched × old | batched / raw |")
    print("|---|---:|---:|---:|---:|---:|")
    for cond, o, b, r in rows:
        print(f"| {cond} | {o:.1f} | {b:.1f} | {r:.1f} | {b / o:.2f} | {b / r:.2f} |")
    frames = 20 * 200  # per condition of one policy's Table I
    t_old = sum(frames / o for _, o, _, _ in rows)
    t_new = sum(frames / b for _, _, b, _ in rows)
    t_raw = sum(frames / r for _, _, _, r in rows)
    print(f"\nTable I per policy ({len(rows)} conditions × 20 trials × 200 steps, projected): old {t_old / 60:.1f} min, "
          f"batched {t_new / 60:.1f} min ({t_new / t_old:.2f} of old), raw env {t_raw / 60:.1f} min")


if __name__ == "__main__":
    main()
