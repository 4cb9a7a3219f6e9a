"""Table I evaluation wall time with the trial chunks spread over worker processes (``rl.eval_workers``).

    MUJOCO_GL=egl .venv/bin/python bench/eval_workers.py --policy RUN [--workers 1 2] [--trials 20]
        [--batch 10] [--conditions normal rgb_comp ...]

Runs ``zoo.rl.evaluate`` on one trained policy once per ``--workers`` value, one after the other in
this process (spawned workers for N > 1; torch threads 1 in every process), and prints the wall
time of each, its ratio to the first, and whether every row (successes, rejected share, where
the failed trials ended) equals the first run's: the workers must change no result. Spawning the
workers (each imports torch and robosuite and loads the policy) is inside the timing.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time


def same_rows(a: list[dict], b: list[dict]) -> bool:
    """Row lists equal, where a NaN equals a NaN (``failed_*_mm`` of a condition with no failed trial)."""
    def same(x, y) -> bool:
        return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
    return len(a) == len(b) and all(ra.keys() == rb.keys() and all(same(ra[k], rb[k]) for k in ra)
                                    for ra, rb in zip(a, b, strict=True))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", required=True, help="a zoo.rl.train (or zoo.rl.distill) run directory")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--batch", type=int, default=10)
    ap.add_argument("--conditions", nargs="+",
                    default=["normal", "rgb_comp", "rgb_uncomp", "depth_comp", "depth_uncomp", "force_comp",
                             "force_uncomp"])
    args = ap.parse_args()
    import torch

    from zoo.cli import compose
    from zoo.provenance import cpu_name
    from zoo.rl.evaluate import evaluate

    torch.set_num_threads(1)
    print(f"CPU {cpu_name()}, {os.cpu_count()} cores, load average {os.getloadavg()}, {args.trials} trials × "
          f"{len(args.conditions)} conditions, eval_batch {args.batch}")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.workers:
            cfg = compose("rl_evaluate", [f"policies=[{args.policy}]", f"rl.eval_trials={args.trials}",
                                          f"rl.eval_batch={args.batch}", f"rl.eval_workers={n}", "progress=false",
                                          f"conditions=[{','.join(args.conditions)}]", f"out_dir={tmp}/w{n}"])
            t = time.perf_counter()
            rows = evaluate(cfg)
            wall = time.perf_counter() - t
            runs.append((n, wall, rows))
            print(f"  workers {n}: {wall:.1f} s, load average {os.getloadavg()}", flush=True)
    print("\n| workers | wall s | × first | rows equal to the first run's |")
    print("|---:|---:|---:|---|")
    for n, wall, rows in runs:
        print(f"| {n} | {wall:.1f} | {runs[0][1] / wall:.2f} | {same_rows(rows, runs[0][2])} |")


if __name__ == "__main__":
    main()
