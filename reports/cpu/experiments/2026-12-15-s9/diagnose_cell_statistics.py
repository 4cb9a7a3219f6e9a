"""The `local` statistics of one fit: per-cell clean std of the rgb input, the mask share, and one missed box's z map.

    .venv/bin/python diagnose_cell_statistics.py <zoo.refit run dir under detection.score=local> [data dir]
"""
import torch
import sys
from zoo.cli import CONFIG_DIR
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.evaluation.metrics import load_run, _loader
from zoo.corruptions import corrupt
from zoo.models.detection.local import local_maps
import torch.nn.functional as F
torch.set_num_threads(1)
run = sys.argv[1]
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("evaluate", overrides=["runs=[x]", f"data.dir={sys.argv[2] if len(sys.argv) > 2 else 'data/default'}"])
model = load_run(run); model.eval()
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("test")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
g = torch.Generator().manual_seed(0); mask = model.robot_mask.cpu()
st = model.thresholds.local.stats["rgb"]
mean, std = st["input"]
np.set_printoptions(linewidth=250, precision=2, suppress=True)
print("input std (R channel, every 2nd cell):"); print(std[0, ::2, ::2].numpy())
print("mask frac", float(mask.float().mean()))
fit = model.thresholds
with torch.no_grad():
    batch = next(iter(_loader(dm, "test", 4)))
    bad = corrupt(batch, "rgb", "occlusion", g, mask)
    det = model.detect(bad)
    j = int(torch.nonzero(det.rejected != 1)[0])
    f = model.detection_features(bad)
    fc = model.detection_features(batch)
    print({k: float(v[j]) for k, v in f["rgb"].items()}, "clean", {k: float(v[j]) for k, v in fc["rgb"].items()})
    mp = local_maps(bad["rgb"], model.net.reconstruct_from_experts(model.encode_experts(bad), model.robot_mask)["rgb"])
    z = (mp["input"] - mean) / std
    print("input z R channel (every 2nd cell)"); print(z[j, 0, ::2, ::2].numpy())
    # clean distribution of features over this batch
    print("clean local_input over batch", torch.quantile(fc["rgb"]["local_input"], torch.tensor([0.5, 0.9, 0.99])))
    print("recipe stats", {k: v for k, v in fit.state_dict().items() if "rgb" in k})
