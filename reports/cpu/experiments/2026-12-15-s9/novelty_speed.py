"""Nearest-neighbour search speed of a refit checkpoint's CleanMemory: every stored frame vs each cell's distinct values.

    .venv/bin/python novelty_speed.py <checkpoint of a zoo.refit under detection.score=local_novelty>

The checkpoint must store every frame (the reproduction's refits of this session do: they predate
the per-cell deduplication). ms per frame at batch 1 and 64 on random images (timing does not
depend on the content), 1 thread, the current search on both memories.
"""
import time, torch
from zoo.models.detection.memory import CleanMemory, _distinct_per_cell
torch.set_num_threads(1)
import sys
raw = torch.load(sys.argv[1], map_location="cpu", weights_only=False)["state_dict"]["thresholds.memory._extra_state"]
assert "distinct" not in raw, "this checkpoint stores distinct values only; nothing to compare"
full = CleanMemory()
full.memory = {k: v.to(torch.uint8) for k, v in raw.items()}
print({k: tuple(v.shape) for k, v in full.memory.items()})
ded = CleanMemory(); ded.memory = {k: _distinct_per_cell(v) for k, v in full.memory.items()}
print({k: tuple(v.shape) for k, v in ded.memory.items()})
x = {"rgb": torch.rand(64, 3, 128, 128), "depth": torch.rand(64, 1, 128, 128)}
for B in (1, 64):
    for name, mem in (("every stored frame", full), ("distinct per cell", ded)):
        for mod in ("rgb", "depth"):
            mem.novelty(mod, x[mod][:B])
            t = time.perf_counter(); n = 5 if B == 64 else 20
            for _ in range(n): v = mem.novelty(mod, x[mod][:B])
            print(f"B={B} {mod} {name}: {(time.perf_counter() - t) / n / B * 1e3:.2f} ms/frame")
    assert torch.allclose(full.novelty("rgb", x["rgb"][:8]), ded.novelty("rgb", x["rgb"][:8]), atol=1e-5)
