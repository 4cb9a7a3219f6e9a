"""Dataset collection wall time per worker count (``zoo.collect``'s ``workers``).

    MUJOCO_GL=egl .venv/bin/python bench/collect_workers.py [--episodes 12] [--workers 1 2]

Collects the embedded default's first ``--episodes`` episodes (``configs/data/default.yaml``:
same seed, exploration and environment) once per ``--workers`` value, one after the other in
this process, each into a fresh temporary directory. Spawning the workers (each imports robosuite
and builds a simulator) and writing the file are inside the timing. Prints the wall time, the
rate and the ratio to the first run, and whether every array of every episode equals the first
run's: the worker count must not change the file.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")


def read_arrays(path) -> dict:
    """episode index -> its per-step arrays."""
    from zoo.datamodules.hdf5 import EPISODES, complete_episodes, open_dataset, read_episode_group

    with open_dataset(path) as f:
        return {i: read_episode_group(f[EPISODES][n]).steps for i, n in complete_episodes(f).items()}


def same_arrays(a: dict, b: dict) -> bool:
    import numpy as np

    return a.keys() == b.keys() and all(np.array_equal(a[i][k], b[i][k]) for i in a for k in a[i])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    from omegaconf import OmegaConf

    from zoo.collect import collect
    from zoo.provenance import cpu_name

    repo = os.path.join(os.path.dirname(__file__), "..")
    default = OmegaConf.to_container(OmegaConf.load(os.path.join(repo, "configs", "data", "default.yaml")),
                                     resolve=True)["default_collection"]
    default = {**default, "episodes": args.episodes}
    print(f"CPU {cpu_name()}, {os.cpu_count()} cores, load average {os.getloadavg()}, {args.episodes} episodes "
          f"of the embedded default")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.workers:
            t = time.perf_counter()
            path = collect(os.path.join(tmp, f"w{n}"), **default, progress=False, workers=n)
            wall = time.perf_counter() - t
            runs.append((n, wall, read_arrays(path)))
            print(f"  workers {n}: {wall:.1f} s, load average {os.getloadavg()}", flush=True)
    print("\n| workers | wall s | s per episode | × first | file equal to the first run's |")
    print("|---:|---:|---:|---:|---|")
    for n, wall, arrays in runs:
        print(f"| {n} | {wall:.1f} | {wall / args.episodes:.2f} | {runs[0][1] / wall:.2f} | "
              f"{same_arrays(arrays, runs[0][2])} |")


if __name__ == "__main__":
    main()
