"""Residual maps x - x̂ (fused-z reconstruction), 4x4-pooled: rgb signed (3,32,32) and squared (1,32,32);
depth signed (1,32,32) and squared (1,32,32); for clean train/val/test and each corruption kind."""
import sys, torch, torch.nn.functional as F
from hydra.utils import instantiate
from zoo.cli import compose
from zoo.corruptions import ALL_KINDS, KINDS, corrupt
from zoo.evaluation.metrics import load_run
torch.set_num_threads(1)
run = sys.argv[1]; out = sys.argv[2]
model = load_run(run); model.eval()
cfg = compose("evaluate", [f"runs=[{run}]", "data.dir=data/default"])
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("test")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
mask = model.robot_mask.cpu()
g = torch.Generator().manual_seed(0)
def maps(batch):
    ex = model.encode_experts(batch)
    rec = model.net.reconstruct_from_experts(ex, model.robot_mask)
    o = {}
    for m in ("rgb", "depth"):
        x = torch.nan_to_num(batch[m].float()); r = rec[m].float()
        d = x - r
        o[m] = {"signed": F.avg_pool2d(d, 4).half(), "sq": F.avg_pool2d((d ** 2).mean(1, keepdim=True), 4).half(),
                "x": F.avg_pool2d(x, 4).half()}
    return o
res = {}
for split, stride, corr in (("train", 16, None), ("val", 8, KINDS), ("test", 8, ALL_KINDS)):
    rows = {"clean": []}
    for bi, batch in enumerate(dm.strided_dataloader(split, stride)):
        with torch.no_grad():
            rows["clean"].append(maps(batch))
            for m in ("rgb", "depth"):
                for k in (corr or {}).get(m, ()):
                    rows.setdefault(f"{m}/{k}", []).append(maps(corrupt(batch, m, k, g, mask)))
        print(split, bi, flush=True)
    res[split] = {key: {m: {f: torch.cat([d[m][f] for d in lst]) for f in lst[0][m]} for m in lst[0]}
                  for key, lst in rows.items()}
torch.save(res, out)
