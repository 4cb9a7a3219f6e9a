"""Prototype input features on the validation split: high-frequency energy (two-sided: mean, worst and
best 8 px cell of the squared difference to a 3×3 box blur) and pose with 32 / 128 / 512 neighbours.

    .venv/bin/python diagnose_input_features.py <refit run dir>
"""
import sys, json, time, torch, torch.nn.functional as F
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.evaluation.metrics import load_run, _loader
from zoo.models.detection import rank_auroc
from zoo.models.detection.callback import _subsampled
from zoo.corruptions import ALL_KINDS, corrupt
from zoo.cli import CONFIG_DIR
torch.set_num_threads(1)
run = sys.argv[1]; split = "val"; stride = 4
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("refit", overrides=[f"run={run}", "data.dir=data/default", "out_dir=/tmp/zs", "run_dir=/tmp/zs"])
model = load_run(run); model.eval()
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("fit"); dm.setup("test")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
mem = {"proprio": [], "rgb": [], "depth": []}
with torch.no_grad():
    for b in _subsampled(dm.train_dataloader(), 4096, in_order=True):
        mem["proprio"].append(b["proprio"])
        for m in ("rgb", "depth"): mem[m].append(F.avg_pool2d(b[m], 8))
mem = {k: torch.cat(v) for k, v in mem.items()}
def hf(x):
    x = torch.nan_to_num(x)
    lap = x - F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), 3, stride=1)
    e = lap.square().mean(1, keepdim=True)
    return {"hf_mean": e.flatten(1).mean(1).log(), "hf_cellmax": F.avg_pool2d(e, 8).flatten(1).amax(1).log(),
            "hf_cellmin": F.avg_pool2d(e, 8).flatten(1).amin(1).log()}
def pose(b, m, K, mask_hole=False):
    p = b["proprio"]
    idx = torch.cdist(p[:, :3], mem["proprio"][:, :3]).topk(K, largest=False).indices
    q = F.avg_pool2d(torch.nan_to_num(b[m]), 8)
    d = (q[:, None] - mem[m][idx]).square().sum(2).sqrt().amin(1, keepdim=True)
    return F.avg_pool2d(d, 2, stride=1).flatten(1).amax(1)
def feats(b):
    out = {}
    for m in ("rgb", "depth"):
        for k, v in hf(b[m]).items(): out[f"{m}:{k}"] = v
        for K in (32, 128, 512): out[f"{m}:pose{K}"] = pose(b, m, K)
    return out
kinds = [(m, k) for m in ("rgb", "depth") for k in ALL_KINDS[m]]
g = torch.Generator().manual_seed(0); rmask = model.robot_mask.cpu()
clean, bad = {}, {k: {} for k in kinds}
with torch.no_grad():
    for b in _loader(dm, split, stride):
        for n, v in feats(b).items(): clean.setdefault(n, []).append(v)
        for (m, k) in kinds:
            for n, v in feats(corrupt(b, m, k, g, rmask)).items(): bad[(m, k)].setdefault(n, []).append(v)
clean = {n: torch.cat(v) for n, v in clean.items()}
for (m, k), d in bad.items():
    row = {}
    for n, v in d.items():
        if not n.startswith(m + ":"): continue
        a = rank_auroc(clean[n], torch.cat(v)); row[n.split(":")[1]] = round(max(a, 1 - a) if n.split(":")[1].startswith("hf") else a, 3)
    print(f"{m}/{k}", json.dumps(row), flush=True)
# clean tail: which frames have the largest pose32 score
for m in ("rgb", "depth"):
    v = clean[f"{m}:pose32"]; print(m, "pose32 clean quantiles", [round(float(v.quantile(q)), 3) for q in (0.5, 0.9, 0.99, 1.0)])
