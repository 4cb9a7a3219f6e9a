"""bf16 autocast of one SAC update against fp32, interleaved in one process (issue 12, section 4).

    .venv/bin/python reports/cpu/experiments/2026-12-15-s7/bf16_sac_update.py

The CPU profile's sizes (256×2 MLPs, twin Q, batch 256, 128-d state), synthetic replay data,
zoo.rl.train.make_update with fused Adam; 5 blocks of 40 updates per variant, median updates/s.
"""

import statistics
import time

import torch
from tensordict import TensorDict

from zoo.rl.sac import make_agent, make_loss, make_optimizers
from zoo.rl.train import make_update

torch.set_num_threads(1)
BATCH = 256


def make_step(bf16: bool):
    torch.manual_seed(0)
    actor, qvalue = make_agent(128, 256, 2, True)
    loss, updater = make_loss(actor, qvalue)
    update = make_update(loss, updater, make_optimizers(loss))
    flags = torch.zeros(BATCH, 1, dtype=torch.bool)
    batch = TensorDict({"state": torch.randn(BATCH, 128), "action": torch.rand(BATCH, 3) * 2 - 1,
                        "next": {"state": torch.randn(BATCH, 128), "reward": torch.rand(BATCH, 1), "done": flags,
                                 "terminated": flags.clone(), "truncated": flags.clone()}}, batch_size=[BATCH])

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            return update(batch)

    return step


steps = {"fp32": make_step(False), "bf16": make_step(True)}
for s in steps.values():
    for _ in range(10):
        s()
rates: dict[str, list[float]] = {k: [] for k in steps}
for _ in range(5):
    for k, s in steps.items():
        t = time.perf_counter()
        for _ in range(40):
            s()
        rates[k].append(40 / (time.perf_counter() - t))
for k, v in rates.items():
    print(f"{k}: {statistics.median(v):.1f} updates/s (blocks {', '.join(f'{x:.1f}' for x in v)})")
print(f"bf16 / fp32: x{statistics.median(rates['bf16']) / statistics.median(rates['fp32']):.2f}")
