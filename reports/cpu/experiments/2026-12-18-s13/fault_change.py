"""How much each fault changes its input, test split (no model: the inputs alone).

    .venv/bin/python fault_change.py [data dir] [stride]

For every kind of zoo.corruptions.ALL_KINDS and UNSEEN_KINDS, per test sample (normalised contract batch, every
stride-th frame): the largest absolute change max|x_bad − x_clean| over the modality's elements.
Prints per kind the share of samples changed by less than each tolerance: a fault that leaves the
input as it was cannot be detected from that input, whatever the score.
"""
import json
import sys

import torch
from hydra.utils import instantiate

from zoo.cli import compose
from zoo.corruptions import ALL_KINDS, UNSEEN_KINDS, corrupt
from zoo.models.registry import build_model

torch.set_num_threads(1)
data_dir = sys.argv[1] if len(sys.argv) > 1 else "data/default"
stride = int(sys.argv[2]) if len(sys.argv) > 2 else 4
TOLS = (1e-3, 1e-2, 3e-2, 1e-1)
dm = instantiate(compose("fit", [f"data.dir={data_dir}"]).data, _convert_="all")
dm.prepare_data()
dm.setup("test")
mask = build_model("ccm").robot_mask.cpu()
g = torch.Generator().manual_seed(0)
KINDS = {m: ALL_KINDS[m] + UNSEEN_KINDS[m] for m in ALL_KINDS}
change = {m: {k: [] for k in ks} for m, ks in KINDS.items()}
for batch in dm.strided_dataloader("test", stride):
    for m, ks in KINDS.items():
        for k in ks:
            bad = corrupt(batch, m, k, g, mask)
            d = (bad[m] - batch[m]).abs().flatten(1).amax(dim=1)
            change[m][k].append(d)
out = {}
for m, ks in change.items():
    for k, v in ks.items():
        d = torch.cat(v)
        out[f"{m}/{k}"] = {"n": len(d), "median_change": float(d.median()),
                           **{f"share_below_{t:g}": float((d < t).float().mean()) for t in TOLS}}
        print(f"{m:5s} {k:18s} n={len(d)} median max|Δ|={float(d.median()):.4f} "
              + " ".join(f"<{t:g}: {100 * float((d < t).float().mean()):5.1f}%" for t in TOLS))
print(json.dumps(out))
