"""Selection of a guard against corrupted inputs to the correction (VALIDATION split, issue 10).

usage: python gate_val.py <run with a fitted correction> [out.txt]

wrong_drop_val.py showed the correction amplifying a corrupted expert left among its inputs (rgb
corrupted, depth rejected: 26 mm against 12 re-fused). Candidates, each falling back to the plain
re-fusion where it fires: `box` (a standardised feature outside the clean training range
[min, max] by more than `margin` σ), `clip` (no fallback: the standardised features clipped to
±c), `delta` (the correction's ‖Δ‖ above the largest clean training residual ‖z − z′‖). Rows: the
fixed clean-z probe's lateral error (mm) per condition (every 4th validation frame within 30 mm),
and on clean inputs how often each guard fires.
"""
import sys

import torch
from common import split_batches

from zoo.corruptions import corrupt_random
from zoo.datamodules.contract import DROPPABLE
from zoo.fidelity import lateral_mm, ridge_fit, ridge_predict
from zoo.models.correction import correction_features
from zoo.rl.sac import resolve_checkpoint
from zoo.rl.transforms import load_frozen

torch.set_num_threads(1)
model = load_frozen(resolve_checkpoint(sys.argv[1]))
corr = model.correction
g = torch.Generator().manual_seed(0)
mask = model.robot_mask.cpu()
mods = model.net.modalities


def parts(ex, m):
    zd = model.fuse(ex, drop=(m,))
    x, _ = correction_features(ex, zd, m, mods)
    xs = (x - getattr(corr, f"mean_{m}").double()) / getattr(corr, f"std_{m}").double()
    return zd.double(), xs


def delta(xs, m):
    return ridge_predict(getattr(corr, f"weight_{m}").double(), xs)


# clean training statistics of the guards
lo, hi, dmax, ztr, ytr = {}, {}, {}, [], []
with torch.no_grad():
    for _b, ex, y in split_batches(model, "train"):
        z = model.fuse(ex).double()
        ztr.append(z), ytr.append(y)
        for m in DROPPABLE:
            zd, xs = parts(ex, m)
            lo[m] = torch.minimum(lo[m], xs.min(0).values) if m in lo else xs.min(0).values
            hi[m] = torch.maximum(hi[m], xs.max(0).values) if m in hi else xs.max(0).values
            dmax[m] = max(dmax.get(m, 0.0), float((z - zd).norm(dim=1).max()))
ztr, ytr = torch.cat(ztr), torch.cat(ytr)
keep = (ytr[:, :2] * 1000).norm(dim=1) <= 30
mu, sd = ztr[keep].mean(0), ztr[keep].std(0).clamp_min(1e-6)
probe = ridge_fit((ztr[keep] - mu) / sd, ytr[keep], 1.0)

GUARDS = {"none": None, "box 0": ("box", 0.0), "box 1": ("box", 1.0), "box 3": ("box", 3.0),
          "clip 3": ("clip", 3.0), "clip 5": ("clip", 5.0), "delta 1.0": ("delta", 1.0), "delta 1.5": ("delta", 1.5)}


def guarded(zd, xs, m, guard):
    if guard is None:
        return zd + delta(xs, m), torch.zeros(len(zd), dtype=torch.bool)
    kind, v = guard
    if kind == "clip":
        return zd + delta(xs.clamp(-v, v), m), torch.zeros(len(zd), dtype=torch.bool)
    d = delta(xs, m)
    fire = ((xs < lo[m] - v) | (xs > hi[m] + v)).any(dim=1) if kind == "box" else d.norm(dim=1) > v * dmax[m]
    return torch.where(fire[:, None], zd, zd + d), fire


rows, ys, fires = {}, [], {k: [] for k in GUARDS}
with torch.no_grad():
    for b, ex, y in split_batches(model, "val", stride=4):
        ys.append(y)
        rows.setdefault("clean z", []).append(model.fuse(ex).double())
        for m in DROPPABLE:  # clean input, m dropped (a false rejection)
            zd, xs = parts(ex, m)
            for name, guard in GUARDS.items():
                z, fire = guarded(zd, xs, m, guard)
                rows.setdefault(f"clean, drop {m}: {name}", []).append(z)
                fires[name].append(fire)
        for c in DROPPABLE:
            bad = model.encode_experts(corrupt_random(b, c, generator=g, robot_mask=mask))
            for m in DROPPABLE:
                zd, xs = parts(bad, m)
                rows.setdefault(f"{c} corrupted, drop {m}: re-fused", []).append(zd)
                for name, guard in GUARDS.items():
                    rows.setdefault(f"{c} corrupted, drop {m}: {name}", []).append(guarded(zd, xs, m, guard)[0])
y = torch.cat(ys)
kv = (y[:, :2] * 1000).norm(dim=1) <= 30
err = {k: lateral_mm(ridge_predict(probe, (torch.cat(v)[kv] - mu) / sd), y[kv]) for k, v in rows.items()}
lines = [f"run {sys.argv[1]}; {int(kv.sum())} validation samples within 30 mm; clean z {err['clean z']:.2f} mm",
         "", "guard fires on clean inputs (any drop): " + ", ".join(f"{k} {float(torch.cat(v).float().mean()):.3f}"
                                                                  for k, v in fires.items() if GUARDS[k]), "",
         "condition | re-fused | " + " | ".join(GUARDS), "---|" + "---:|" * (len(GUARDS) + 1)]
for c in ("clean", *DROPPABLE):
    for m in DROPPABLE:
        head = f"{c}, drop {m}" if c == "clean" else f"{c} corrupted, drop {m}"
        refused = err.get(f"{head}: re-fused", float("nan"))
        lines.append(f"{head} | {refused:.2f} | " + " | ".join(f"{err[f'{head}: {k}']:.2f}" for k in GUARDS))
print("\n".join(lines))
if len(sys.argv) > 2:
    open(sys.argv[2], "w").write("\n".join(lines) + "\n")
