"""Offline comparison of term subsets on the validation split (selection only; never the test split).

    .venv/bin/python combine_terms.py terms_val.pt      (terms_val.pt from dump_terms.py)

Per modality the score is the max over a subset of the dumped terms (their standardised z, the
statistics of the fit in dump_terms.py); AUROC per kind, the clean false-rejection rate at Youden
thresholds fitted on the same frames (in-sample, so optimistic: for ranking subsets only), and the
right-modality share (the modality with the largest margin over its threshold, in units of its clean
0.99-quantile)."""
import sys, itertools, torch, json
from zoo.models.detection import rank_auroc
from zoo.corruptions import KINDS, HELD_OUT_KINDS
d = torch.load(sys.argv[1]); rows = d["rows"]
def score(name, m, terms, scale=None):
    z = torch.stack([rows[name][f"{m}:{t}"] for t in terms]).amax(0)
    return z
def youden(c, x):
    v = torch.cat([c, x]).sort().values; best, bt = -1, None
    for t in v[::max(1, len(v)//400)]:
        j = float((x > t).float().mean() - (c > t).float().mean())
        if j > best: best, bt = j, t
    return bt
def evaluate(rec):
    res = {"auroc": {}, "acc": {}}
    clean = {m: score("clean", m, rec[m]) for m in rec}
    # score scale: clean val 0.99 quantile per modality (in-sample) then max rule
    scale = {m: float(clean[m].quantile(0.99)) for m in rec}
    thr = {}
    for m in rec:
        xs = torch.cat([score(f"{m}/{k}", m, rec[m]) for k in KINDS[m]])
        thr[m] = youden(clean[m], xs)
    fr = torch.stack([clean[m] > thr[m] for m in rec]).any(0).float().mean()
    for m in rec:
        for k in KINDS[m] + HELD_OUT_KINDS[m]:
            x = {mm: score(f"{m}/{k}", mm, rec[mm]) for mm in rec}
            res["auroc"][f"{m}/{k}"] = round(rank_auroc(clean[m], x[m]), 3)
            margin = torch.stack([(x[mm] - thr[mm]) / scale[mm] for mm in rec])
            rej = (margin.amax(0) > 0) & (margin.argmax(0) == list(rec).index(m))
            res["acc"][f"{m}/{k}"] = round(float(rej.float().mean()), 2)
    return float(fr), res
base_img = ["local_residual", "local_error", "local_input", "novelty", "pose", "detail"]
F4 = ["err", "range", "novelty", "roughness"]
LN = ["local_residual", "local_error", "local_input", "novelty"]
cands = {
  "local_novelty": {"rgb": LN, "depth": LN, "force": ["err", "range"]},
  "all (local + novelty + pose + detail)": {"rgb": LN + ["pose", "detail"], "depth": LN + ["pose", "detail"], "force": F4},
  "novelty + pose + detail": {"rgb": ["novelty", "pose", "detail"], "depth": ["novelty", "pose", "detail"], "force": F4},
  "local + novelty + pose": {"rgb": LN + ["pose"], "depth": LN + ["pose"], "force": F4},
  "V1 rgb ln+pose+detail, depth ln+pose": {"rgb": LN + ["pose", "detail"], "depth": LN + ["pose"], "force": F4},
  "V2 rgb nov+pose+detail, depth nov+pose": {"rgb": ["novelty", "pose", "detail"], "depth": ["novelty", "pose"], "force": F4},
  "V3 rgb nov+pose+detail, depth ln+pose": {"rgb": ["novelty", "pose", "detail"], "depth": LN + ["pose"], "force": F4},
  "V4 = consistency: novelty + pose, force F4": {"rgb": ["novelty", "pose"], "depth": ["novelty", "pose"], "force": F4},
}
for name, rec in cands.items():
    fr, r = evaluate(rec)
    au = r["auroc"]
    print(f"== {name} FR(roc, val in-sample) {fr:.3f}")
    for m in KINDS:
        print("  ", m, " ".join(f"{k}:{au[m+'/'+k]:.3f}/{r['acc'][m+'/'+k]:.2f}" for k in KINDS[m] + HELD_OUT_KINDS[m]))
for m in ("rgb", "depth", "force"):
    print(m, {k.split(":")[1]: [round(float(v.quantile(q)), 2) for q in (0.5, 0.99)] for k, v in rows["clean"].items() if k.startswith(m)})
