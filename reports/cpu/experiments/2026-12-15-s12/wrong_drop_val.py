"""What the correction does when detection rejects the WRONG modality (VALIDATION split, issue 10).

usage: python wrong_drop_val.py <run with a fitted correction> [out.txt]

For each corrupted modality c (a kind of zoo.corruptions drawn per sample, seeded) and each
dropped modality m: the fixed clean-z probe's lateral error (mm) of z'(-m) re-fused (the paper) and
corrected (model.correct), on every 4th validation frame within 30 mm. m = c is a right rejection;
m != c leaves the corrupted expert among the correction's inputs.
"""
import sys

import torch
from common import collect

from zoo.corruptions import corrupt_random
from zoo.datamodules.contract import DROPPABLE
from zoo.fidelity import lateral_mm, ridge_fit, ridge_predict
from zoo.rl.sac import resolve_checkpoint
from zoo.rl.transforms import load_frozen

torch.set_num_threads(1)
model = load_frozen(resolve_checkpoint(sys.argv[1]))
g = torch.Generator().manual_seed(0)
mask = model.robot_mask.cpu()


def clean_rows(b, ex):
    return {"z": model.fuse(ex)}


def corrupted_rows(b, ex):
    out = {"z": model.fuse(ex)}
    for c in DROPPABLE:
        bad = model.encode_experts(corrupt_random(b, c, generator=g, robot_mask=mask))
        out[f"{c} as is"] = model.fuse(bad)
        for m in DROPPABLE:
            out[f"{c} corrupted, drop {m}: re-fused"] = model.fuse(bad, drop=(m,))
            out[f"{c} corrupted, drop {m}: corrected"] = model.correct(bad, m)
    return out


with torch.no_grad():
    tr, ytr = collect(model, "train", clean_rows)
    va, yva = collect(model, "val", corrupted_rows, stride=4)
keep_tr = (ytr[:, :2] * 1000).norm(dim=1) <= 30
keep_va = (yva[:, :2] * 1000).norm(dim=1) <= 30
mu, sd = tr["z"][keep_tr].mean(0), tr["z"][keep_tr].std(0).clamp_min(1e-6)
probe = ridge_fit((tr["z"][keep_tr] - mu) / sd, ytr[keep_tr], 1.0)
lines = [f"run {sys.argv[1]}; {int(keep_va.sum())} validation samples within 30 mm", "condition | lateral error (mm)", "---|---:"]
for cond, z in va.items():
    lines.append(f"{cond} | {lateral_mm(ridge_predict(probe, (z[keep_va] - mu) / sd), yva[keep_va]):.2f}")
print("\n".join(lines))
if len(sys.argv) > 2:
    open(sys.argv[2], "w").write("\n".join(lines) + "\n")
