"""Selection on the validation split only: term subsets of the dumped standardised terms
(dump_terms.py), scored as zoo scores them (per modality the max over its terms), with conformal
thresholds calibrated on HALF of the validation episodes and the clean false-rejection rate measured
on the other half (20 random 8/8 episode splits; the calibration frames and the frames measured are
never the same episodes, as with the test split).

    .venv/bin/python select_val.py /tmp/s11_terms_val.pt <zoo.fit run dir>   (stride 4, as dumped)

Per recipe: AUROC per kind (paper's and held-out), the mean false-rejection rate over the splits
(any modality rejected on a clean frame), and the right-modality share on the paper's kinds (the
modality with the largest margin over its threshold, as ThresholdFitter.detect picks).
"""
import math, sys
import numpy as np, torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.cli import CONFIG_DIR
from zoo.corruptions import HELD_OUT_KINDS, KINDS
from zoo.models.detection import rank_auroc

d = torch.load(sys.argv[1]); rows = d["rows"]
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("refit", overrides=[f"run={sys.argv[2]}", "data.dir=data/default", "out_dir=/tmp/zs", "run_dir=/tmp/zs"])
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("fit")
episode = np.asarray(dm.datasets["val"].table.episode)[::4]
n = len(rows["clean"]["rgb:novelty"]); assert len(episode) == n, (len(episode), n)
episodes = np.unique(episode)
ALPHA = 0.01


def score(name, terms):
    return torch.stack([rows[name][f"{m_t}"] for m_t in terms]).amax(0)


def conformal(values, a):
    k = math.ceil((len(values) + 1) * (1 - a))
    return float(values.sort().values[min(k, len(values)) - 1])


def youden(clean, corrupted):
    """The threshold maximising TPR − FPR (ThresholdFitter.fit_roc's rule), among the observed values."""
    v = torch.cat([clean, corrupted]).sort().values
    j = torch.stack([(corrupted > t).float().mean() - (clean > t).float().mean() for t in v])
    return float(v[int(j.argmax())])


def evaluate(rec, mode="conformal"):
    mods = list(rec)
    clean = {m: score("clean", [f"{m}:{t}" for t in rec[m]]) for m in mods}
    bad = {(m, k): {mm: score(f"{m}/{k}", [f"{mm}:{t}" for t in rec[mm]]) for mm in mods}
           for m in mods for k in KINDS[m] + HELD_OUT_KINDS[m]}
    auroc = {f"{m}/{k}": rank_auroc(clean[m], v[m]) for (m, k), v in bad.items()}
    rng = np.random.default_rng(0); frs, per_m, right = [], {m: [] for m in mods}, {m: [] for m in mods}
    for _ in range(20):
        cal = np.isin(episode, rng.choice(episodes, len(episodes) // 2, replace=False))
        c = torch.from_numpy(cal)
        if mode == "conformal":
            thr = {m: conformal(clean[m][c], ALPHA / len(mods)) for m in mods}
        else:  # roc: clean vs the paper's kinds of the calibration half
            thr = {m: youden(clean[m][c], torch.cat([bad[(m, k)][m][c] for k in KINDS[m]])) for m in mods}
        rej = {m: clean[m][torch.from_numpy(~cal)] > thr[m] for m in mods}
        frs.append(float(torch.stack(list(rej.values())).any(0).float().mean()))
        for m in mods:
            per_m[m].append(float(rej[m].float().mean()))
            x = torch.cat([torch.stack([bad[(m, k)][mm] - thr[mm] for mm in mods]) for k in KINDS[m]], dim=1)
            right[m].append(float(((x.amax(0) > 0) & (x.argmax(0) == mods.index(m))).float().mean()))
    return auroc, float(np.mean(frs)), float(np.max(frs)), {m: np.mean(v) for m, v in per_m.items()}, \
        {m: np.mean(v) for m, v in right.items()}


F4 = ["err", "range", "novelty", "roughness"]
recipes = {
    "consistency (s10)": {"rgb": ["novelty", "pose"], "depth": ["novelty", "pose"], "force": F4},
    "consistency_texture": {"rgb": ["novelty", "pose", "texture"], "depth": ["novelty", "pose", "texture"], "force": F4},
    "rgb texture only added": {"rgb": ["novelty", "pose", "texture"], "depth": ["novelty", "pose"], "force": F4},
    "depth texture only added": {"rgb": ["novelty", "pose"], "depth": ["novelty", "pose", "texture"], "force": F4},
}
for name, mode in [(n, "conformal") for n in recipes] + [(n, "roc") for n in list(recipes)[:2]]:
    rec = recipes[name]
    auroc, fr, fr_max, per_m, right = evaluate(rec, mode)
    what = f"conformal bonferroni α={ALPHA}" if mode == "conformal" else "roc"
    print(f"== {name}: clean FR ({what}, split-half) mean {fr:.4f} max {fr_max:.4f}; per modality "
          + " ".join(f"{m} {v:.4f}" for m, v in per_m.items()) + "; right modality " + " ".join(f"{m} {v:.3f}" for m, v in right.items()))
    for m in rec:
        print("  ", m, " ".join(f"{k}:{auroc[m + '/' + k]:.3f}" for k in KINDS[m] + HELD_OUT_KINDS[m]))
for m in ("rgb", "depth"):
    v = rows["clean"][f"{m}:texture"]
    print(m, "texture clean z quantiles .5/.9/.99/1:", [round(float(v.quantile(q)), 2) for q in (0.5, 0.9, 0.99, 1.0)])
