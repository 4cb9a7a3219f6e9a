"""The analysis behind detection.score=local (session 5). Run: python local_maps_analysis.py maps.pt, where maps.pt is
written by local_maps_dump.py (python local_maps_dump.py runs/exp/A_paper maps.pt): per-cell standardised residual,
squared-error and input maps; AUROC of their worst windows (w cells of 4 px) on val and test, per kind."""
import sys, torch, torch.nn.functional as F
from zoo.models.detection import rank_auroc
D = torch.load(sys.argv[1])
tr = D["train"]["clean"]
def auc(c, b): return float(rank_auroc(c.float(), b.float()))
def wmax(a, w, stride=None):
    return F.avg_pool2d(a, w, stride=stride or max(1, w // 2)).flatten(1).amax(1)
def st(m):
    return {f: (tr[m][f].float().mean(0, keepdim=True), tr[m][f].float().std(0, keepdim=True).clamp_min(1e-3)) for f in ("signed", "sq", "x")}
ST = {m: st(m) for m in ("rgb", "depth")}
def terms(d, m, w=2):
    s = ST[m]; z = lambda f: (d[f].float() - s[f][0]) / s[f][1]
    zs, zq, zx = z("signed"), z("sq"), z("x")
    return {"zsigned": torch.maximum(wmax(zs, w), wmax(-zs, w)), "zsq": wmax(zq, w),
            "zx": torch.maximum(wmax(zx, w), wmax(-zx, w))}
# tail scale on train clean (as ScoreRecipe.scale="tail": median, q99 deviation -> 2.326)
def fit_scale(v):
    v = torch.log(v.clamp_min(1e-6)); med = v.median(); q = torch.quantile(v - med, 0.99) / 2.326
    return med, q
def combine(tt, sc, names):
    return torch.stack([(torch.log(tt[n].clamp_min(1e-6)) - sc[n][0]) / sc[n][1] for n in names], 1).amax(1)
combos = [["zsigned"], ["zsq"], ["zx"], ["zsigned", "zsq"], ["zsigned", "zx"], ["zsq", "zx"], ["zsigned", "zsq", "zx"]]
for w in (1, 2, 3):
  for m in ("rgb", "depth"):
    sc = {n: fit_scale(v) for n, v in terms(tr[m], m, w).items()}
    for split in ("val", "test"):
        S = D[split]; kinds = [k for k in S if k.startswith(m + "/")]
        paper = [k for k in kinds if k.split("/")[1] in ("occlusion", "lighting", "rotation")]
        print(f"== w{w} {m} {split}: pooled-paper | " + " ".join(k.split('/')[1][:9] for k in kinds))
        ct = terms(S["clean"][m], m, w)
        for names in combos:
            c = combine(ct, sc, names)
            bad = {k: combine(terms(S[k][m], m, w), sc, names) for k in kinds}
            pooled = auc(c, torch.cat([bad[k] for k in paper]))
            print(f"  {'+'.join(names):22s} {pooled:.3f} | " + " ".join(f"{auc(c, bad[k]):.3f}" for k in kinds))
