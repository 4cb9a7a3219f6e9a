"""Force novelty's nearest-reading search, and ``compensate`` around it, before and after session 21.

    OMP_NUM_THREADS=1 .venv/bin/python bench/reading_search.py --run runs/demo/ccm [--calls 30]
        [--batch-sizes 1 10 32]

In one process, 1 torch thread, on the run's clean memory (its checkpointed F/T readings) and
test-split batches of the default dataset: the median wall time of
``CleanMemory.reading_novelty`` on clean windows, on force noise (σ² = 0.5) and on force blackout,
and of the run's ``compensate`` on clean batches and on force noise (under its own
``detection.score``), each with session 20's search (a float32 |q|² − 2q·k + |k|² product over
every stored reading, :func:`threshold_fit.session20_searches`) and with the k-d tree, the two
calls one after the other. Ratios are within this run only.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
from threshold_fit import session20_searches

from zoo.cli import compose
from zoo.corruptions import corrupt
from zoo.evaluation.metrics import load_run, model_datamodule
from zoo.provenance import cpu_name


def _median_s(fn, calls: int) -> float:
    fn()  # warm-up: builds the tree, specialises the convolutions
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True, help="a zoo.fit run directory with a fitted clean memory")
    parser.add_argument("--data-dir", default="data/default")
    parser.add_argument("--calls", type=int, default=30)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 10, 32])
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_run(args.run).eval()
    memory = model.thresholds.memory
    memory.require("force", "novelty")
    cfg = compose("fit", [f"data.dir={args.data_dir}", f"data.batch_size={max(args.batch_sizes)}", "run_dir=/tmp/unused"])
    dm = model_datamodule(cfg.data, model, stage="test")
    full = next(iter(dm.test_dataloader()))
    print(f"{cpu_name()}, torch {torch.__version__}, 1 thread, load {os.getloadavg()[0]:.1f}; run {args.run}, "
          f"score {model.thresholds.score_name}, {len(memory.memory['force'])} stored readings")
    print("| call | batch | session 20 ms | k-d tree ms | × faster |\n|---|---:|---:|---:|---:|")
    g = torch.Generator().manual_seed(0)
    for b in args.batch_sizes:
        clean = {k: v[:b] for k, v in full.items()}
        inputs = {"clean": clean, "force noise_0.5": corrupt(clean, "force", "noise_0.5", g),
                  "force blackout": corrupt(clean, "force", "blackout", g)}
        calls = [(f"reading_novelty, {name}", lambda x=x: memory.reading_novelty("force", x["force"]))
                 for name, x in inputs.items()]
        calls += [(f"compensate, {name}", lambda x=inputs[name]: model.compensate(x))
                  for name in ("clean", "force noise_0.5")]
        with torch.no_grad():
            for name, fn in calls:
                with session20_searches():
                    before = _median_s(fn, args.calls)
                after = _median_s(fn, args.calls)
                print(f"| {name} | {b} | {before * 1e3:.2f} | {after * 1e3:.2f} | {before / after:.1f} |", flush=True)


if __name__ == "__main__":
    main()
