"""Offline: how much of ||z - z'(-m)|| comes from the N(0,I) prior expert in the PoE?"""
import sys, math, torch
from zoo.models.registry import load_model
from zoo.fidelity import iter_split_batches, lateral_mm, ridge_fit, ridge_predict, _in_region
from zoo.datamodules.contract import DROPPABLE
from zoo.models.components.fusion import PoEFusion
from zoo.datamodules.peg_insertion import index_episodes, split_episodes
torch.set_num_threads(1)
model = load_model(sys.argv[1]).eval()
refs = index_episodes("data/default"); splits = split_episodes(refs, [0.6, 0.2, 0.2], 0)

def fuse(g, drop, prior):
    """The model's own PoE product with the prior expert's precision `prior`, leaving `drop` out."""
    some = next(iter(g.values())).mean
    present = {m: torch.full((len(some),), m not in drop) for m in g}
    return PoEFusion(tuple(g), some.shape[1], prior_precision=prior)(g, present).mean

@torch.no_grad()
def lat(split, stride):
    out = {}; ys = []; prec = {}
    for b, y in iter_split_batches(model, splits[split], stride=stride):
        ex = model.encode_experts(b); g = ex.gaussians
        ys.append(y)
        for prior in (1, 0):
            for drop in [(), *[(m,) for m in DROPPABLE]]:
                out.setdefault((prior, drop), []).append(fuse(g, drop, prior))
        for m, e in g.items():
            prec.setdefault(m, []).append((1 / e.var))
    return {k: torch.cat(v).double() for k, v in out.items()}, torch.cat(ys), {m: torch.cat(v) for m, v in prec.items()}

tr, ytr, prec = lat("train", 2)
te, yte, _ = lat("test", 4)
k = _in_region(ytr, 30); tr = {a: v[k] for a, v in tr.items()}; ytr = ytr[k]
k = _in_region(yte, 30); te = {a: v[k] for a, v in te.items()}; yte = yte[k]
print("expert precision mean / median per modality:", {m: (round(float(p.mean()), 3), round(float(p.median()), 3)) for m, p in prec.items()})
for prior in (1, 0):
    z = tr[(prior, ())]; mu, sd = z.mean(0), z.std(0).clamp_min(1e-6)
    probe = ridge_fit((z - mu) / sd, ytr, 1.0)
    lateral = ytr[:, :2].double() * 1000
    scale = float(ridge_fit(lateral, z, 1e-6)[:2].norm() / math.sqrt(2))
    row = [f"prior={prior} scale/mm={scale:.4f} |z|={float(te[(prior,())].norm(dim=1).mean()):.3f}"]
    for drop in [(), *[(m,) for m in DROPPABLE]]:
        zc = te[(prior, drop)]
        err = lateral_mm(ridge_predict(probe, (zc - mu) / sd), yte)
        shift = float((zc - te[(prior, ())]).norm(dim=1).mean())
        # best per-sample scalar a: min ||z - a z'|| -> residual share
        z0 = te[(prior, ())]; a = (z0 * zc).sum(1) / (zc * zc).sum(1).clamp_min(1e-12)
        res = float((z0 - a[:, None] * zc).norm(dim=1).mean())
        row.append(f"{'-'+drop[0] if drop else 'clean'}: {err:.2f} mm shift {shift/scale:.2f} mm-eq (after scalar {res/scale:.2f}, a={float(a.mean()):.2f})")
    print("\n  ".join(row))
