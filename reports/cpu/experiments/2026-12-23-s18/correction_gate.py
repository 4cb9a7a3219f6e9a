"""Share of clean frames where the correction's range gate keeps the plain re-fusion, per dropped modality:
test split vs the closed-loop frames (uncorrupted observations of session 17's force/rgb/depth Comp. roll-outs)."""
import sys, torch, numpy as np
import zoo
from zoo.datamodules.episodes import index_episodes, split_episodes
from zoo.datamodules.checks import read_checked_episodes
from zoo.models.correction import correction_features, RANGE_SLACK
from zoo.rl.correct import frame_batches
torch.set_num_threads(1)
# usage: gate.py CHECKPOINT [zoo.rl.correct run dir ...] (their frames.pt: clean closed-loop observations)
m = zoo.load_model(sys.argv[1]).eval()
corr = m.correction
def gated(e, zd, d):
    x, usable = correction_features(e, zd, d, corr.modalities)
    low, high, std = (getattr(corr, f"{p}_{d}").double() for p in ("low", "high", "std"))
    inside = ((x >= low - RANGE_SLACK*std) & (x <= high + RANGE_SLACK*std)).all(1)
    return ~(usable & inside)
@torch.no_grad()
def share(batches):
    out = {d: [] for d in ("rgb", "depth", "force")}
    for b in batches:
        e = m.encode_experts(b)
        for d in out:
            out[d].append(gated(e, m.fuse(e, drop=(d,)), d))
    return {d: f"{torch.cat(v).float().mean():.3f}" for d, v in out.items()}, len(torch.cat(out["rgb"]))
splits = split_episodes(index_episodes("data/default"), [0.6, 0.2, 0.2], 0)
KEYS = ("rgb", "depth", "force", "proprio")
def test_batches():
    for ep in read_checked_episodes(splits["test"], KEYS, "refuse", label="x"):
        for i in range(0, len(ep["proprio"]), 128):
            yield m.normalize({k: torch.as_tensor(np.asarray(ep[k][i:i+128])) for k in KEYS})
print("test split", share(test_batches()))
for run in sys.argv[2:]:
    frames = torch.load(f"{run}/frames.pt", weights_only=False)
    print(f"closed-loop frames of {run}", share(frame_batches(m, frames)))
