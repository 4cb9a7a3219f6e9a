"""Prototype (validation split, the dumped terms): image terms adjusted for how far the memory's
nearest pose frames are (a least-squares fit of each term on a log neighbour distance, on the
calibration half); clean false rejections on the other half. Tried, not kept (FR 3.0-3.5% against 3.4%).

    .venv/bin/python reports/cpu/experiments/2026-12-15-s11/coverage_val.py   (from the repository root)
"""
import math, numpy as np, torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.cli import CONFIG_DIR
from zoo.corruptions import HELD_OUT_KINDS, KINDS
from zoo.models.detection import rank_auroc
d = torch.load("reports/cpu/experiments/2026-12-15-s11/terms_val.pt"); rows = d["rows"]
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("refit", overrides=["run=runs/reproduce/cpu_ccm_s5/models/ccm", "data.dir=data/default", "out_dir=/tmp/zs", "run_dir=/tmp/zs"])
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("fit")
val, tr = dm.datasets["val"], dm.datasets["train"]
vi = np.arange(0, len(val), 4); ep = np.asarray(val.table.episode)[vi]
P = lambda ds, idx: torch.stack([torch.as_tensor(ds[int(i)]["proprio"]) for i in idx])
vp, tp = P(val, vi), P(tr, np.arange(0, len(tr), 1))
dist = torch.cdist(vp[:, :3], tp[:, :3]).topk(128, largest=False).values
covs = {"log mean128": dist.mean(1).log(), "log nn": dist[:, 0].clamp_min(1e-3).log(), "log 128th": dist[:, -1].log()}
F4 = ["err", "range", "novelty", "roughness"]; IMG = ["novelty", "pose", "texture"]
rec = {"rgb": IMG, "depth": IMG, "force": F4}
def run(cov, adjust):
    rng = np.random.default_rng(0); frs, right = [], {m: [] for m in rec}; au = {}
    eps = np.unique(ep)
    for it in range(20):
        cal = torch.from_numpy(np.isin(ep, rng.choice(eps, 8, replace=False)))
        def term(name, m, t):
            z = rows[name][f"{m}:{t}"].double()
            if m in adjust and t in adjust[m]:
                zc, c = rows["clean"][f"{m}:{t}"].double()[cal], cov[cal].double()
                A = torch.stack([torch.ones_like(c), c], 1); coef = torch.linalg.lstsq(A, zc[:, None]).solution[:, 0]
                res = zc - A @ coef; sc = float((res - res.median()).abs().quantile(0.99)) / 2.326
                z = (z - (coef[0] + coef[1] * cov.double()) - res.median()) / sc
            return z
        sc = {(name, m): torch.stack([term(name, m, t) for t in rec[m]]).amax(0) for name in rows for m in rec if name == "clean" or name.split("/")[0] in rec}
        thr = {}
        for m in rec:
            v = sc[("clean", m)][cal].sort().values; k = math.ceil((len(v) + 1) * (1 - 0.01 / 3)); thr[m] = float(v[min(k, len(v)) - 1])
        frs.append(float(torch.stack([sc[("clean", m)][~cal] > thr[m] for m in rec]).any(0).float().mean()))
        for m in rec:
            x = torch.cat([torch.stack([sc[(f"{m}/{k}", mm)] - thr[mm] for mm in rec]) for k in KINDS[m]], 1)
            right[m].append(float(((x.amax(0) > 0) & (x.argmax(0) == list(rec).index(m))).float().mean()))
            if it == 0:
                for k in KINDS[m] + HELD_OUT_KINDS[m]: au[f"{m}/{k}"] = rank_auroc(sc[("clean", m)], sc[(f"{m}/{k}", m)])
    return np.mean(frs), np.max(frs), {m: round(np.mean(v), 3) for m, v in right.items()}, au
for name, cov in covs.items():
    for adj in ({"rgb": IMG, "depth": IMG}, {"rgb": ["novelty", "pose"], "depth": ["novelty", "pose"]}):
        fr, frmax, right, au = run(cov, adj)
        print(f"{name} adjust {adj}: FR mean {fr:.4f} max {frmax:.4f} right {right}")
        print("   ", " ".join(f"{k}:{v:.3f}" for k, v in au.items() if not k.startswith("force")))
