"""The fitted RefusionCorrection of a refit run read on the VALIDATION split (issue 10).

usage: python correction_val.py <refit run dir with correction.fit=true> [out.txt]

The fixed clean-z probe (the fidelity table's protocol: standardised ridge λ = 1 fitted on clean
training z, states within 30 mm) on validation z, z'(-m) re-fused (the paper) and z'(-m)
corrected (model.correct); lateral error in mm and the shift in mm-equivalents.
"""
import math
import sys

import torch
from common import collect

from zoo.datamodules.contract import DROPPABLE
from zoo.fidelity import lateral_mm, ridge_fit, ridge_predict
from zoo.rl.sac import resolve_checkpoint
from zoo.rl.transforms import load_frozen

torch.set_num_threads(1)
model = load_frozen(resolve_checkpoint(sys.argv[1]))


def rows(b, ex):
    out = {"z": model.fuse(ex)}
    for m in DROPPABLE:
        out[f"z-{m}"], out[f"corrected z-{m}"] = model.fuse(ex, drop=(m,)), model.correct(ex, m)
    return out


with torch.no_grad():
    tr, ytr = collect(model, "train", rows)
    va, yva = collect(model, "val", rows)
keep_tr = (ytr[:, :2] * 1000).norm(dim=1) <= 30
keep_va = (yva[:, :2] * 1000).norm(dim=1) <= 30
mu, sd = tr["z"][keep_tr].mean(0), tr["z"][keep_tr].std(0).clamp_min(1e-6)
probe = ridge_fit((tr["z"][keep_tr] - mu) / sd, ytr[keep_tr], 1.0)
scale = float(ridge_fit(ytr[keep_tr, :2] * 1000, tr["z"][keep_tr], 1e-6)[:2].norm() / math.sqrt(2))
lines = [f"run {sys.argv[1]}: {model.correction.extra_repr()}; val {int(keep_va.sum())} samples within 30 mm",
         "condition | lateral error (mm), clean probe | shift (mm-equiv.)", "---|---:|---:"]
for cond, z in va.items():
    err = lateral_mm(ridge_predict(probe, (z[keep_va] - mu) / sd), yva[keep_va])
    shift = float((z[keep_va] - va["z"][keep_va]).norm(dim=1).mean()) / scale
    lines.append(f"{cond} | {err:.2f} | {shift:.2f}")
print("\n".join(lines))
if len(sys.argv) > 2:
    open(sys.argv[2], "w").write("\n".join(lines) + "\n")
