"""Selection of the learned re-fusion correction on the VALIDATION split (issue 10).

usage: python align_val.py <zoo.fit run dir> [out.txt]

For each dropped modality m, a ridge map from what remains after m is dropped to the clean
full-modality z, z ≈ z'(-m) + [features] A + c (the residual: λ → ∞ is the paper's re-fusion),
fitted on the clean TRAINING split. Read on the validation split: the fixed clean-z probe's
lateral error (the fidelity table's protocol: standardised ridge λ = 1, states within 30 mm) and
the shift in mm-equivalents, for two feature sets (z' alone; z' and the remaining experts'
means and log-variances) and a λ grid. The test split is not read.
"""
import sys

import torch
from common import in_region, train_and_val

from zoo.datamodules.contract import DROPPABLE
from zoo.fidelity import ridge_fit, ridge_predict
from zoo.rl.sac import resolve_checkpoint
from zoo.rl.transforms import load_frozen

torch.set_num_threads(1)
run = sys.argv[1]
model = load_frozen(resolve_checkpoint(run))


def rows(b, ex):
    out = {"z": model.fuse(ex), **{f"z-{m}": model.fuse(ex, drop=(m,)) for m in DROPPABLE}}
    for m, g in ex.gaussians.items():
        out[f"mu_{m}"], out[f"lv_{m}"] = g.mean, g.var.log()
    return out


tr, ytr, va, yva, probe, scale = train_and_val(model, rows)
keep_va = in_region(yva)
read = lambda z: probe(z[keep_va], yva[keep_va])  # noqa: E731
shift = lambda z: float((z[keep_va] - va["z"][keep_va]).norm(dim=1).mean()) / scale  # noqa: E731
modalities = list(model.net.modalities)
lines = [f"run {run}; train {int(in_region(ytr).sum())} / val {int(keep_va.sum())} samples within 30 mm; scale {scale:.4f}/mm",
         f"clean z: {read(va['z']):.2f} mm"]


def features(d, m, kind):
    parts = [d[f"z-{m}"]]
    if kind == "experts":
        parts += [d[f"{p}_{o}"] for o in modalities if o != m for p in ("mu", "lv")]
    return torch.cat(parts, dim=1)


for m in DROPPABLE:
    lines.append(f"drop {m}: re-fusion (paper) {read(va[f'z-{m}']):.2f} mm, {shift(va[f'z-{m}']):.2f} mm-eq")
    for kind in ("z'", "experts"):
        xtr, xva = features(tr, m, kind), features(va, m, kind)
        fmu, fsd = xtr.mean(0), xtr.std(0).clamp_min(1e-6)
        for lam in (1e-2, 1e-1, 1, 10, 100, 1000):
            w = ridge_fit((xtr - fmu) / fsd, tr["z"] - tr[f"z-{m}"], lam)
            z_hat = va[f"z-{m}"] + ridge_predict(w, (xva - fmu) / fsd)
            lines.append(f"  {kind:8s} λ={lam:<7g} {read(z_hat):6.2f} mm  {shift(z_hat):5.2f} mm-eq")
text = "\n".join(lines)
print(text)
if len(sys.argv) > 2:
    open(sys.argv[2], "w").write(text + "\n")
