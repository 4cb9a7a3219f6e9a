"""Peg-insertion environment throughput (env steps/s, single process).

For each mode (``fast`` and ``full`` RGB-D 128x128, and ``render=False``) runs ``--repeats``
timed runs of ``--steps`` env steps each with the scripted expert (noise 0.03; episodes reset as
they end, resets included in the timing) and prints the median steps/s as a Markdown table.

    MUJOCO_GL=egl python bench/env_throughput.py --steps 300 --repeats 3
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from zoo.envs import PegInsertionEnv, ScriptedExpert  # noqa: E402

MODES = {
    "fast (RGB-D 128²)": dict(render=True, render_quality="fast"),
    "fast + robot_mask": dict(render=True, render_quality="fast", with_mask=True),
    "full (RGB-D 128²)": dict(render=True, render_quality="full"),
    "render=False": dict(render=False),
}


def run(kwargs: dict, steps: int, repeats: int, seed: int = 0) -> tuple[list[float], float]:
    env = PegInsertionEnv(**kwargs)
    expert = ScriptedExpert(noise_std=0.03, seed=seed)
    obs = env.reset(seed=seed)
    for _ in range(20):  # warm-up (numba JIT, GL context)
        obs, _, te, tr, _ = env.step(expert.act(obs))
        if te or tr:
            obs = env.reset()
            expert.reset()
    rates, resets, reset_time = [], 0, 0.0
    for r in range(repeats):
        obs = env.reset(seed=seed + r)
        expert.reset()
        t0 = time.perf_counter()
        for _ in range(steps):
            obs, _, te, tr, _ = env.step(expert.act(obs))
            if te or tr:
                t1 = time.perf_counter()
                obs = env.reset()
                expert.reset()
                reset_time += time.perf_counter() - t1
                resets += 1
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    return rates, (reset_time / resets * 1e3 if resets else float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--modes", nargs="*", default=list(MODES), choices=list(MODES))
    args = ap.parse_args()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    print(
        f"# env throughput: {args.repeats} x {args.steps} steps, expert actions, "
        f"{platform.processor() or platform.machine()}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}"
    )
    print()
    print("| mode | steps/s (median) | min–max | ms/step | reset ms |")
    print("|---|---:|---:|---:|---:|")
    for name in args.modes:
        rates, reset_ms = run(MODES[name], args.steps, args.repeats)
        med = statistics.median(rates)
        print(
            f"| {name} | {med:.1f} | {min(rates):.1f}–{max(rates):.1f} | {1e3 / med:.1f} | {reset_ms:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
