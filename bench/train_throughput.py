"""Training throughput of CCM and MFM on CPU: samples/s and achieved GFLOP/s vs a float32 matmul.

    .venv/bin/python bench/train_throughput.py [--batch 64] [--steps 3] [--models ccm mfm] [--fusion poe]
        [--precision 32-true bf16-mixed] [--compile]

One training step = forward + backward of the full loss + an Adam step, on a synthetic contract
batch (``random_batch``) at full size (128×128 images). FLOPs of one step come from
``torch.utils.flop_counter.FlopCounterMode`` (matmuls and convolutions, forward and backward);
achieved GFLOP/s = FLOPs per step / measured seconds per step. The reference is a square float32
matmul (n = 2048) timed in the same process with the same thread count (and, for reference, the
same matmul in bfloat16). ``--precision bf16-mixed`` runs the loss forward under
``torch.autocast("cpu", torch.bfloat16)`` as ``zoo.fit`` does with ``trainer.precision=bf16-mixed``
(weights and Adam stay float32); its "% of matmul" is still against the float32 matmul, and
``x_fp32`` is its speed-up over the float32 row of the same model in the same run. ``--compile``
adds rows with ``torch.compile`` of the loss function.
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


def matmul_gflops(n: int = 2048, repeats: int = 10, dtype=torch.float32) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    for _ in range(2):
        a @ b
    t = time.perf_counter()
    for _ in range(repeats):
        a @ b
    dt = (time.perf_counter() - t) / repeats
    return 2 * n**3 / dt / 1e9


def train_step(module, opt, batch, bf16: bool = False, losses=None):
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16, cache_enabled=False):
        terms, _ = (losses or module.net.losses)(batch, module.robot_mask)
    opt.zero_grad(set_to_none=True)
    terms["loss"].backward()
    opt.step()


def bench_model(name: str, fusion: str, batch_size: int, steps: int, precision: str = "32-true",
                compile: bool = False) -> dict:
    torch.manual_seed(0)
    module = build_model(name, fusion).train()
    opt = torch.optim.Adam(module.parameters(), lr=1e-4)
    batch = random_batch(batch_size, torch.Generator().manual_seed(0))
    bf16 = precision == "bf16-mixed"
    with FlopCounterMode(display=False) as counter:
        train_step(module, opt, batch)  # FLOPs of the float32 step (the same work in bf16)
    flops = counter.get_total_flops()
    losses = torch.compile(module.net.losses) if compile else None
    compile_s = time.perf_counter()
    train_step(module, opt, batch, bf16, losses)  # warm-up (and compilation)
    compile_s = time.perf_counter() - compile_s
    t = time.perf_counter()
    for _ in range(steps):
        train_step(module, opt, batch, bf16, losses)
    dt = (time.perf_counter() - t) / steps
    return {
        "model": name,
        "fusion": fusion,
        "precision": precision + (" + compile" if compile else ""),
        "first_step_s": round(compile_s, 1),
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
    parser.add_argument("--precision", nargs="+", default=["32-true"], choices=["32-true", "bf16-mixed"])
    parser.add_argument("--compile", action="store_true", help="also rows with torch.compile of the loss")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--json", action="store_true", help="print JSON rows only")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    ref = matmul_gflops()
    ref_bf16 = matmul_gflops(dtype=torch.bfloat16) if "bf16-mixed" in args.precision else float("nan")
    rows = [bench_model(m, args.fusion, args.batch, args.steps, p, c)
            for m in args.models for c in ((False, True) if args.compile else (False,)) for p in args.precision]
    ref = max(ref, matmul_gflops())
    if "bf16-mixed" in args.precision:
        ref_bf16 = max(ref_bf16, matmul_gflops(dtype=torch.bfloat16))
    for r in rows:
        r["matmul_gflop_per_s"] = round(ref, 1)
        r["bf16_matmul_gflop_per_s"] = round(ref_bf16, 1)
        r["fraction_of_matmul"] = round(r["gflop_per_s"] / ref, 2)
        base = next((b for b in rows if b["model"] == r["model"] and b["precision"] == "32-true"), None)
        r["x_fp32"] = round(base["s_per_step"] / r["s_per_step"], 2) if base else float("nan")
    if args.json:
        print(json.dumps(rows))
        return
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {platform.processor() or platform.machine()}")
    print(f"float32 matmul (n=2048): {ref:.1f} GFLOP/s; bfloat16: {ref_bf16:.1f} GFLOP/s")
    print("| model | fusion | precision | params (M) | batch | s/step | samples/s | GFLOP/step | GFLOP/s | "
          "% of fp32 matmul | × fp32 row | first step s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['model']} | {r['fusion']} | {r['precision']} | {r['parameters_M']} | {r['batch']} | "
              f"{r['s_per_step']} | {r['samples_per_s']} | {r['gflop_per_step']} | {r['gflop_per_s']} | "
              f"{100 * r['fraction_of_matmul']:.0f}% | {r['x_fp32']} | {r['first_step_s']} |")


if __name__ == "__main__":
    main()
