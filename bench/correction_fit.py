"""The residual MLP of the re-fusion correction: AdamW steps/s, fused against for-each.

    OMP_NUM_THREADS=1 .venv/bin/python bench/correction_fit.py --run runs/demo/ccm [--steps 300] [--blocks 4]

In one process, 1 torch thread: ``zoo.models.correction._fit_residual_mlp`` at the settings of
``MLP_DEFAULTS`` (hidden 256, batch 256) on synthetic standardised features as wide as the run's
(z′ plus every other expert's raw output, read off one real encoder pass) and 5,686 samples (the
CPU profile's training split), ``--steps`` steps per block, the two AdamW variants in interleaved
blocks; the median ms per step of each, their ratio, and the largest weight difference between
them after the same steps from the same seed. The correction's fit runs this three times (one
MLP per droppable modality) at 3000 steps each.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

import zoo.models.correction as correction
from zoo.cli import compose
from zoo.evaluation.metrics import load_run, model_datamodule
from zoo.provenance import cpu_name


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True, help="a zoo.fit run directory")
    parser.add_argument("--data-dir", default="data/default")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--blocks", type=int, default=4)
    parser.add_argument("--samples", type=int, default=5686)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_run(args.run).eval()
    cfg = compose("fit", [f"data.dir={args.data_dir}", "data.batch_size=4", "run_dir=/tmp/unused"])
    batch = next(iter(model_datamodule(cfg.data, model, stage="test").test_dataloader()))
    with torch.no_grad():
        experts = model.encode_experts(batch)
        z = model.fuse(experts, drop=("rgb",))
    width = correction.correction_features(experts, z, "rgb", model.net.modalities)[0].shape[1]
    g = torch.Generator().manual_seed(0)
    x = torch.randn(args.samples, width, generator=g)
    r = torch.randn(args.samples, z.shape[1], generator=g)
    settings = {**correction.MLP_DEFAULTS, "steps": args.steps}
    print(f"{cpu_name()}, torch {torch.__version__}, 1 thread, load {os.getloadavg()[0]:.1f}; features {width}, "
          f"residual {z.shape[1]}, {args.samples} samples, {args.steps} steps per block")
    times: dict[bool, list[float]] = {True: [], False: []}
    weights = {}
    for _ in range(args.blocks):
        for fused in (False, True):
            correction.MLP_FUSED_ADAMW = fused
            start = time.perf_counter()
            weights[fused] = correction._fit_residual_mlp(x, r, settings)
            times[fused].append((time.perf_counter() - start) / args.steps)
    diff = max(float((weights[True][k] - weights[False][k]).abs().max()) for k in weights[True])
    foreach, fused = (statistics.median(times[f]) * 1e3 for f in (False, True))
    print("| AdamW | ms/step | × for-each |\n|---|---:|---:|")
    print(f"| for-each | {foreach:.2f} | 1.00 |\n| fused | {fused:.2f} | {foreach / fused:.2f} |")
    print(f"largest weight difference after {args.steps} steps: {diff:.2e}")


if __name__ == "__main__":
    main()
