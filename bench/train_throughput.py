"""Training throughput of CCM and MFM on CPU: samples/s and achieved GFLOP/s vs a float32 matmul.

    .venv/bin/python bench/train_throughput.py [--batch 64] [--steps 3] [--models ccm mfm] [--fusion poe]

One training step = forward + backward of the full loss + an Adam step, on a synthetic contract
batch (``random_batch``) at full size (128×128 images). FLOPs of one step come from
``torch.utils.flop_counter.FlopCounterMode`` (matmuls and convolutions, forward and backward);
achieved GFLOP/s = FLOPs per step / measured seconds per step. The reference is a square float32
matmul (n = 2048) timed in the same process with the same thread count.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from zoo.datamodules.contract import random_batch
from zoo.models import build_model


def matmul_gflops(n: int = 2048, repeats: int = 10) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(2):
        a @ b
    t = time.perf_counter()
    for _ in range(repeats):
        a @ b
    dt = (time.perf_counter() - t) / repeats
    return 2 * n**3 / dt / 1e9


def train_step(module, opt, batch):
    terms, _ = module.net.losses(batch, module.robot_mask)
    opt.zero_grad(set_to_none=True)
    terms["loss"].backward()
    opt.step()


def bench_model(name: str, fusion: str, batch_size: int, steps: int) -> dict:
    torch.manual_seed(0)
    module = build_model(name, fusion).train()
    opt = torch.optim.Adam(module.parameters(), lr=1e-4)
    batch = random_batch(batch_size, torch.Generator().manual_seed(0))
    with FlopCounterMode(display=False) as counter:
        train_step(module, opt, batch)  # also the warm-up
    flops = counter.get_total_flops()
    t = time.perf_counter()
    for _ in range(steps):
        train_step(module, opt, batch)
    dt = (time.perf_counter() - t) / steps
    return {
        "model": name,
        "fusion": fusion,
        "parameters_M": round(sum(p.numel() for p in module.net.parameters()) / 1e6, 2),
        "batch": batch_size,
        "s_per_step": round(dt, 3),
        "samples_per_s": round(batch_size / dt, 1),
        "gflop_per_step": round(flops / 1e9, 1),
        "gflop_per_s": round(flops / dt / 1e9, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--models", nargs="+", default=["ccm", "mfm"])
    parser.add_argument("--fusion", default="poe")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--json", action="store_true", help="print JSON rows only")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    ref = matmul_gflops()
    rows = [bench_model(m, args.fusion, args.batch, args.steps) for m in args.models]
    ref_after = matmul_gflops()
    ref = max(ref, ref_after)
    for r in rows:
        r["matmul_gflop_per_s"] = round(ref, 1)
        r["fraction_of_matmul"] = round(r["gflop_per_s"] / ref, 2)
    if args.json:
        print(json.dumps(rows))
        return
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {platform.processor() or platform.machine()}")
    print(f"float32 matmul (n=2048): {ref:.1f} GFLOP/s")
    print("| model | fusion | params (M) | batch | s/step | samples/s | GFLOP/step | GFLOP/s | % of matmul |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['model']} | {r['fusion']} | {r['parameters_M']} | {r['batch']} | {r['s_per_step']} | "
              f"{r['samples_per_s']} | {r['gflop_per_step']} | {r['gflop_per_s']} | {100 * r['fraction_of_matmul']:.0f}% |")


if __name__ == "__main__":
    main()
