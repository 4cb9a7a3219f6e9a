"""local_misses_rgb_occlusion.png: clean | occluded pairs of test frames the `local` score did not reject as rgb.

    .venv/bin/python figure_local_misses.py <zoo.refit run dir under detection.score=local> [data dir]
"""
import sys
from zoo.cli import CONFIG_DIR
import torch, numpy as np, cv2
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.evaluation.metrics import load_run, _loader
from zoo.corruptions import corrupt
torch.set_num_threads(1)
run = sys.argv[1]
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("evaluate", overrides=["runs=[x]", f"data.dir={sys.argv[2] if len(sys.argv) > 2 else 'data/default'}"])
model = load_run(run); model.eval()
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("test")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
g = torch.Generator().manual_seed(0); mask = model.robot_mask.cpu()
tiles=[]; n=0
with torch.no_grad():
    for batch in _loader(dm, "test", 4):
        bad = corrupt(batch, "rgb", "occlusion", g, mask)
        det = model.detect(bad)
        z = model.encode(batch); zb = model.encode(bad); zd = model.encode(batch, drop=("rgb",))
        for j in torch.nonzero(det.rejected != 1).flatten()[:4].tolist():
            print("miss dz", float((zb[j]-z[j]).norm()), "drop dz", float((zd[j]-z[j]).norm()))
            a = (batch["rgb"][j].permute(1,2,0).numpy()*255).astype(np.uint8); b=(bad["rgb"][j].permute(1,2,0).numpy()*255).astype(np.uint8)
            tiles.append(np.concatenate([a,b],1)); n+=1
        for j in torch.nonzero(det.rejected == 1).flatten()[:2].tolist():
            print("hit dz", float((zb[j]-z[j]).norm()), "drop dz", float((zd[j]-z[j]).norm()))
        if n >= 8: break
    m = (mask.reshape(128,128).numpy()*255).astype(np.uint8)
cv2.imwrite("local_misses_rgb_occlusion.png", cv2.cvtColor(np.concatenate(tiles[:8],0), cv2.COLOR_RGB2BGR))
