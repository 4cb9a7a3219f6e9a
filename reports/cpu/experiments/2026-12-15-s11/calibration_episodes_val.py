"""Clean false rejections on validation episodes left out of conformal calibration, against the
number of validation episodes calibrated on (200 random draws; consistency_texture terms).

    .venv/bin/python reports/cpu/experiments/2026-12-15-s11/calibration_episodes_val.py   (from the repository root)
"""
import math, numpy as np, torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.cli import CONFIG_DIR
d = torch.load("reports/cpu/experiments/2026-12-15-s11/terms_val.pt"); rows = d["rows"]
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("refit", overrides=["run=runs/reproduce/cpu_ccm_s5/models/ccm", "data.dir=data/default", "out_dir=/tmp/zs", "run_dir=/tmp/zs"])
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("fit")
ep = np.asarray(dm.datasets["val"].table.episode)[::4]; eps = np.unique(ep)
rec = {"rgb": ["novelty", "pose", "texture"], "depth": ["novelty", "pose", "texture"], "force": ["err", "range", "novelty", "roughness"]}
clean = {m: torch.stack([rows["clean"][f"{m}:{t}"] for t in rec[m]]).amax(0) for m in rec}
def conf(v, a):
    v = v.sort().values; k = math.ceil((len(v) + 1) * (1 - a)); return float(v[min(k, len(v)) - 1])
for a in (0.01, 0.005):
    for ncal in (4, 8, 12, 14):
        rng = np.random.default_rng(0); fr = []
        for _ in range(200):
            cal = torch.from_numpy(np.isin(ep, rng.choice(eps, ncal, replace=False)))
            thr = {m: conf(clean[m][cal], a / 3) for m in rec}
            fr.append(float(torch.stack([clean[m][~cal] > thr[m] for m in rec]).any(0).float().mean()))
        print(f"alpha {a} cal episodes {ncal}: FR mean {np.mean(fr):.4f} median {np.median(fr):.4f} 90% {np.quantile(fr, .9):.4f}")
