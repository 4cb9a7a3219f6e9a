"""What bounds the frames/s of the frozen encoder in the RL loop: one batch-1 encoder pass per env step.

    OMP_NUM_THREADS=1 MUJOCO_GL=egl .venv/bin/python bench/encoder_limit.py --run <zoo.fit run dir>
        [--calls 100] [--steps 100]

In one process, 1 torch thread: the in-run fp32 matmul rate (2048², the reference of every rate
below); each conv layer of the rgb and depth encoders at batch 1 (channels_last, as the encoder
runs them), its FLOPs, ms and GFLOP/s; the force encoder and the whole ``encode_experts`` + fusion
pass; and the raw environment's ms per step. Every env step needs the state of its own observation
before the policy can act, so within one environment the encoder cannot overlap the physics: the
ceiling of the normal mode is ``raw / (raw + encode)`` frames per raw frame, whatever the
transform's overhead. When the conv layers already run near the matmul rate, only a smaller
model, or stepping several environments on several cores, moves that ceiling.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
from rl_throughput import env_fps  # bench/ is the script's directory, so its siblings import
from torch.utils.flop_counter import FlopCounterMode
from train_throughput import matmul_gflops

from zoo.provenance import cpu_name


def _ms(fn, calls: int, blocks: int = 5) -> float:
    for _ in range(max(3, calls // 10)):
        fn()
    per = []
    for _ in range(blocks):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        per.append((time.perf_counter() - t) / calls * 1000)
    return statistics.median(per)


def counted(fn):
    """(fn's output, its FLOPs as torch's FlopCounterMode counts them: 2 per multiply-add)."""
    with FlopCounterMode(display=False) as counter:
        out = fn()
    return out, float(counter.get_total_flops())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", default="runs/demo/ccm")
    ap.add_argument("--calls", type=int, default=100)
    ap.add_argument("--steps", type=int, default=100)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from zoo.rl.env import PegInsertionTorchEnv
    from zoo.rl.sac import resolve_checkpoint
    from zoo.rl.transforms import load_frozen

    print(f"cpu: {cpu_name()}; torch threads 1; load average {os.getloadavg()}")
    mm_rate = matmul_gflops(2048, repeats=max(5, args.calls // 10))
    print(f"fp32 matmul 2048²: {mm_rate:.1f} GFLOP/s")

    model = load_frozen(resolve_checkpoint(args.run))
    net = model.net
    x = {"rgb": torch.rand(1, 3, 128, 128), "depth": torch.rand(1, 1, 128, 128), "force": torch.randn(1, 32, 6),
         "proprio": torch.randn(1, 6)}
    print("\n| layer | output | MFLOP | ms | GFLOP/s | × matmul rate |\n|---|---|---:|---:|---:|---:|")
    total_ms = total_flop = 0.0
    with torch.inference_mode():
        for m in ("rgb", "depth"):
            t = x[m].contiguous(memory_format=torch.channels_last)
            for i, block in enumerate(net.encoders[m].convs):
                out, flop = counted(lambda block=block, t=t: block(t))
                ms = _ms(lambda block=block, t=t: block(t), args.calls)
                total_ms, total_flop = total_ms + ms, total_flop + flop
                rate = flop / ms / 1e6
                print(f"| {m} conv {i} | {tuple(out.shape[1:])} | {flop / 1e6:.1f} | {ms:.3f} | {rate:.1f} | "
                      f"{rate / mm_rate:.2f} |")
                t = out
        force_ms = _ms(lambda: net.encoders["force"].raw(x["force"]), args.calls)
        batch = {k: v for k, v in x.items() if k in net.modalities}
        encode_ms = _ms(lambda: net.fuse(net.encode_experts(batch)), args.calls)
    print(f"| image convs, all | | {total_flop / 1e6:.1f} | {total_ms:.3f} | {total_flop / total_ms / 1e6:.1f} | "
          f"{total_flop / total_ms / 1e6 / mm_rate:.2f} |")
    print(f"\nforce encoder {force_ms:.3f} ms; encode_experts + fusion (every modality) {encode_ms:.3f} ms")
    raw_ms = 1000 / env_fps(PegInsertionTorchEnv({"horizon": 200}, seed=0), args.steps)
    print(f"raw env {raw_ms:.2f} ms/step; ceiling of the normal mode raw / (raw + encode) = "
          f"{raw_ms / (raw_ms + encode_ms):.2f} × raw (target 0.80: needs encode ≤ {raw_ms / 4:.2f} ms)")


if __name__ == "__main__":
    main()
