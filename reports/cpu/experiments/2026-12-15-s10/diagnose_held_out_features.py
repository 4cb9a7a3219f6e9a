"""Which features see the held-out faults that local_novelty misses (validation split): AUROC of each raw
feature and of prototype memory features (pose-conditioned image cells, nearest clean F/T readings).

    .venv/bin/python diagnose_held_out_features.py <refit run dir with a local_novelty memory> [split]
"""
import json
import sys
import time

import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from zoo.cli import CONFIG_DIR
from zoo.corruptions import corrupt
from zoo.evaluation.metrics import _loader, load_run
from zoo.models.detection import rank_auroc
from zoo.models.detection.callback import _subsampled

torch.set_num_threads(1)
run = sys.argv[1]; split = sys.argv[2] if len(sys.argv) > 2 else "val"; stride = 4
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("refit", overrides=[f"run={run}", "data.dir=data/default", "out_dir=/tmp/zs", "run_dir=/tmp/zs"])
model = load_run(run); model.eval()
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("fit"); dm.setup("test")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
t = time.time()
mem = {"proprio": [], "rgb": [], "depth": [], "force": []}
with torch.no_grad():
    for b in _subsampled(dm.train_dataloader(), 4096, in_order=True):
        mem["proprio"].append(b["proprio"]); mem["force"].append(b["force"])
        for m in ("rgb", "depth"): mem[m].append(F.avg_pool2d(b[m], 8))
mem = {k: torch.cat(v) for k, v in mem.items()}
print("memory", {k: tuple(v.shape) for k, v in mem.items()}, round(time.time() - t), "s", flush=True)
steps = mem["force"].reshape(-1, 6)
steps = steps[torch.randperm(len(steps), generator=torch.Generator().manual_seed(0))[:30000]]
K = 32
def cand(b):
    out = {}
    p = b["proprio"]
    d_pos = torch.cdist(p[:, :3], mem["proprio"][:, :3])  # (B,N)
    d_all = torch.cdist(p, mem["proprio"])
    for name, d in (("pos", d_pos), ("all", d_all)):
        nn_idx = d.topk(K, largest=False).indices  # (B,K)
        for m in ("rgb", "depth"):
            q = F.avg_pool2d(torch.nan_to_num(b[m]), 8)  # (B,C,16,16)
            nb = mem[m][nn_idx]  # (B,K,C,16,16)
            dist = (q[:, None] - nb).square().sum(2).sqrt()  # (B,K,16,16)
            cell_min = dist.amin(1, keepdim=False)[:, None]  # (B,1,16,16)
            out[f"{m}:pose_{name}_win"] = F.avg_pool2d(cell_min, 2, stride=1).flatten(1).amax(1)
            out[f"{m}:pose_{name}_frame"] = dist.mean((2, 3)).amin(1)  # nearest whole frame
        w = torch.nan_to_num(b["force"]).flatten(1)
        nbw = mem["force"].flatten(1)[nn_idx]  # (B,K,192)
        out[f"force:cond_{name}_win"] = (w[:, None] - nbw).norm(dim=2).amin(1)
    w = torch.nan_to_num(b["force"])
    out["force:nn_win"] = torch.cdist(w.flatten(1), mem["force"].flatten(1)).amin(1)
    ds = torch.cdist(w.reshape(-1, 6), steps).amin(1).reshape(len(w), -1)
    out["force:nn_step_med"] = ds.median(1).values
    out["force:nn_step_max"] = ds.amax(1)
    out["force:diffstd"] = w.diff(dim=1).std(dim=(1, 2))
    return out
feats = {m: ("err", "err_loo", "mask_loo", "patch_loo", "ssim_loo", "novelty", "local_residual", "local_input") for m in ("rgb", "depth")}
feats["force"] = ("err", "err_loo", "range", "contrast")
kinds = [("rgb", "stuck_frame"), ("depth", "stuck_frame"), ("force", "bias"), ("force", "drift"), ("force", "stuck"),
         ("force", "gain"), ("rgb", "occlusion"), ("depth", "occlusion"), ("force", "noise_0.1"), ("force", "blackout")]
g = torch.Generator().manual_seed(0); mask = model.robot_mask.cpu()
clean, bad = {}, {k: {} for k in kinds}
def add(store, b, m_only=None):
    f = model.detection_features(b, features=feats)
    for m, d in f.items():
        for n, v in d.items():
            v = v.amax(1) if v.dim() > 1 else v
            store.setdefault(f"{m}:{n}", []).append(v)
    for n, v in cand(b).items():
        store.setdefault(n, []).append(v)
with torch.no_grad():
    for b in _loader(dm, split, stride):
        add(clean, b)
        for (m, k) in kinds:
            add(bad[(m, k)], corrupt(b, m, k, g, mask))
clean = {n: torch.cat(v) for n, v in clean.items()}
print("n", len(clean["rgb:err"]), round(time.time() - t), "s")
for (m, k), d in bad.items():
    row = {}
    for n, v in d.items():
        if not n.startswith(m + ":"): continue
        a = rank_auroc(clean[n], torch.cat(v)); row[n.split(":")[1]] = round(a, 3)
    print(f"{m}/{k}", json.dumps(row), flush=True)
