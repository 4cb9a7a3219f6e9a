"""bf16 autocast of zoo.rl.transforms.encode_state against fp32, interleaved (issue 12, section 4).

    .venv/bin/python reports/cpu/experiments/2026-12-15-s7/bf16_encode.py RUN

RUN: a CCM run with thresholds (e.g. <zoo.reproduce>/models/ccm). Random inputs at batch 1 (the
SAC collector) and 10 (the lockstep evaluation), normal and compensated modes; 15 warm-up calls,
then 5 blocks of 10 calls per precision, median time; |dz| is the mean ‖z_bf16 − z_fp32‖.
"""

import statistics
import sys
import time

import torch

from zoo.evaluation.metrics import load_run
from zoo.rl.transforms import encode_state

torch.set_num_threads(1)
model = load_run(sys.argv[1]).eval()
g = torch.Generator().manual_seed(0)
for size in (1, 10):
    batch = {"rgb": torch.rand(size, 3, 128, 128, generator=g), "depth": torch.rand(size, 1, 128, 128, generator=g),
             "force": torch.rand(size, 32, 6, generator=g), "proprio": torch.randn(size, 6, generator=g)}
    for mode in ("normal", "compensated"):
        def run(bf16, mode=mode, batch=batch):
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                return encode_state(model, batch, mode)[0]

        for bf16 in (False, True):
            for _ in range(15):
                run(bf16)
        times: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(5):
            for bf16 in (False, True):
                t = time.perf_counter()
                for _ in range(10):
                    run(bf16)
                times[bf16].append((time.perf_counter() - t) / 10)
        fp32, bf16 = statistics.median(times[False]), statistics.median(times[True])
        z32, z16 = run(False), run(True)
        print(f"batch {size} {mode}: fp32 {fp32 * 1e3:.1f} ms, bf16 {bf16 * 1e3:.1f} ms, x{fp32 / bf16:.2f}; "
              f"|dz| {float((z32 - z16).norm(dim=1).mean()):.4f}, |z| {float(z32.norm(dim=1).mean()):.3f}")
