"""The fitted RefusionCorrection of a refit run read on the VALIDATION split (issue 10).

usage: python correction_val.py <refit run dir with correction.fit=true> [out.txt]

The fixed clean-z probe (the fidelity table's protocol: standardised ridge λ = 1 fitted on clean
training z, states within 30 mm) on validation z, z'(-m) re-fused (the paper) and z'(-m)
corrected (model.correct); lateral error in mm and the shift in mm-equivalents.
"""
import sys

import torch
from common import in_region, train_and_val

from zoo.datamodules.contract import DROPPABLE
from zoo.rl.sac import resolve_checkpoint
from zoo.rl.transforms import load_frozen

torch.set_num_threads(1)
model = load_frozen(resolve_checkpoint(sys.argv[1]))


def rows(b, ex):
    out = {"z": model.fuse(ex)}
    for m in DROPPABLE:
        out[f"z-{m}"], out[f"corrected z-{m}"] = model.fuse(ex, drop=(m,)), model.correct(ex, m)
    return out


tr, ytr, va, yva, probe, scale = train_and_val(model, rows)
keep_va = in_region(yva)
lines = [f"run {sys.argv[1]}: {model.correction.extra_repr()}; val {int(keep_va.sum())} samples within 30 mm",
         "condition | lateral error (mm), clean probe | shift (mm-equiv.)", "---|---:|---:"]
for cond, z in va.items():
    err = probe(z[keep_va], yva[keep_va])
    shift = float((z[keep_va] - va["z"][keep_va]).norm(dim=1).mean()) / scale
    lines.append(f"{cond} | {err:.2f} | {shift:.2f}")
print("\n".join(lines))
if len(sys.argv) > 2:
    open(sys.argv[2], "w").write("\n".join(lines) + "\n")
