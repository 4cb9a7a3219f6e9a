"""SAC update under bf16 autocast vs fp32, interleaved blocks in one process (run from the repo root).

    .venv/bin/python reports/cpu/experiments/2026-12-15-s9/sac_bf16_autocast.py

The CPU profile's sizes (bench/rl_throughput.py's _sac_step, fused Adam); prints updates/s of each
and a torch.profiler table of the bf16 update. Measured here (2-core Intel Xeon, AMX, load ~3):
fp32 27.4, bf16 31.0 updates/s (x1.13) -- not adopted.
"""
import sys, time, torch, statistics
sys.path.insert(0, "bench")
torch.set_num_threads(1)
from rl_throughput import _sac_step
base = _sac_step("update() + fused Adam")
bf = _sac_step("update() + fused Adam")
def bf16():
    with torch.autocast("cpu", dtype=torch.bfloat16):
        return bf()
# NB: autocast around the whole update includes backward + optimizer step (backward runs in the autocast-recorded dtypes anyway)
for _ in range(10): base(); bf16()
ts = {"fp32": [], "bf16": []}
for _ in range(5):
    for k, f in (("fp32", base), ("bf16", bf16)):
        s = time.perf_counter()
        for _ in range(20): f()
        ts[k].append((time.perf_counter() - s) / 20)
for k, v in ts.items(): print(k, "%.1f updates/s" % (1 / statistics.median(v)))
from torch.profiler import profile, ProfilerActivity
with profile(activities=[ProfilerActivity.CPU]) as p:
    for _ in range(20): bf16()
print(p.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
