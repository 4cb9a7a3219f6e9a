"""Does calibrating the conformal thresholds on the memory's held-out training episodes too (beside
the validation episodes) lower the clean false rejections on episodes calibration never saw?
Validation split only: 20 random 8/8 splits of its 16 episodes; calibrate on 8 validation episodes
(+ the held-out training episodes), measure on the other 8.

    .venv/bin/python calibration_val.py <zoo.fit run dir> <score> /tmp/s11_terms_val.pt   (stride 4)
"""
import math, sys
import numpy as np, torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.cli import CONFIG_DIR
from zoo.corruptions import KINDS
from zoo.evaluation.metrics import load_run
from zoo.models.detection import ThresholdCallback
from zoo.models.detection.callback import memory_split
from zoo.rl.train import _plain
torch.set_num_threads(1)
run, score = sys.argv[1], sys.argv[2]
rows = torch.load(sys.argv[3])["rows"]
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("refit", overrides=[f"run={run}", "data.dir=data/default", "out_dir=/tmp/zs", "run_dir=/tmp/zs"])
model = load_run(run); model.eval()
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("fit")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
thr = _plain(cfg.callbacks.thresholds); thr.pop("_target_", None); thr["score"] = score; thr["mode"] = "roc"
ThresholdCallback(**thr).fit_thresholds(model, dm.val_dataloader(), dm.train_dataloader(), model.robot_mask)
f = model.thresholds
_, holdout = memory_split(dm.train_dataloader(), thr["memory_frames"], None)


def modality_scores(feats):
    """Per modality, the max over its terms of the standardised log-feature (|z| two-sided): the
    quantity dump_terms.py dumps per term."""
    out = {}
    for m in f.modalities:
        zs = []
        for ft, two in f.recipe.terms[m]:
            raw = feats[m][ft].float(); raw = raw.mean(1) if raw.dim() > 1 else raw
            med, sc = f.feature_stats[m][ft]
            z = (f._log_feature(raw) - med) / sc
            zs.append(z.abs() if two else z)
        out[m] = torch.stack(zs).amax(0)
    return out


with torch.no_grad():
    held = {m: [] for m in f.modalities}
    for i, b in enumerate(holdout):
        for m, v in modality_scores(model.detection_features(b)).items():
            held[m].append(v[::4])  # every 4th frame (the validation dump is strided by 4 too)
    first = modality_scores(model.detection_features(next(iter(dm.strided_dataloader("val", 4)))))
held = {m: torch.cat(v) for m, v in held.items()}
print("held-out training frames used:", len(held["rgb"]))
# the same scores on the validation dump: max over each modality's terms of the standardised z
clean = {m: torch.stack([rows["clean"][f"{m}:{t}"] for t, _ in f.recipe.terms[m]]).amax(0) for m in f.modalities}
print("check: first validation scores recomputed vs dumped",
      {m: (round(float(first[m][:4].sum()), 3), round(float(clean[m][:4].sum()), 3)) for m in first})
ep = np.asarray(dm.datasets["val"].table.episode)[::4]; eps = np.unique(ep)


def conformal(v, a):
    v = v.sort().values; k = math.ceil((len(v) + 1) * (1 - a)); return float(v[min(k, len(v)) - 1])


mods = list(f.modalities)
bad = {m: [{mm: torch.stack([rows[f"{m}/{k}"][f"{mm}:{t}"] for t, _ in f.recipe.terms[mm]]).amax(0) for mm in mods}
           for k in KINDS[m]] for m in mods}


def right_modality(t):
    """Per modality: the share of its paper-kind corrupted validation frames on which it is the one
    rejected (largest margin over its threshold)."""
    out = {}
    for m in mods:
        x = torch.cat([torch.stack([b[mm] - t[mm] for mm in mods]) for b in bad[m]], dim=1)
        out[m] = float(((x.amax(0) > 0) & (x.argmax(0) == mods.index(m))).float().mean())
    return out


for ncal in (8, 12):
    rng = np.random.default_rng(0); res = {"val only": [], "val + held-out training episodes": []}
    right = {name: [] for name in res}
    for _ in range(100):
        cal = torch.from_numpy(np.isin(ep, rng.choice(eps, ncal, replace=False)))
        for name in res:
            t = {m: conformal(torch.cat([clean[m][cal]] + ([held[m]] if "held" in name else [])), 0.01 / 3)
                 for m in f.modalities}
            res[name].append(float(torch.stack([clean[m][~cal] > t[m] for m in f.modalities]).any(0).float().mean()))
            right[name].append(right_modality(t))
    for name, v in res.items():
        r = {m: round(float(np.mean([x[m] for x in right[name]])), 3) for m in mods}
        print(f"{ncal} validation episodes, {name}: FR on the other {16 - ncal} mean {np.mean(v):.4f} "
              f"median {np.median(v):.4f} 90% {np.quantile(v, 0.9):.4f}; right modality (all 16) {r}")
