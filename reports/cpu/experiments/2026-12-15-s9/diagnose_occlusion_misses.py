"""Why does the `local` score miss rgb/depth occlusion? Per test sample: decision, changed pixels, features.

    .venv/bin/python diagnose_occlusion_misses.py <zoo.refit run dir under detection.score=local> [data dir]
"""
import sys
from zoo.cli import CONFIG_DIR
import sys, torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.evaluation.metrics import load_run, _loader
from zoo.corruptions import corrupt
from zoo.datamodules.contract import DROPPABLE
torch.set_num_threads(1)
run, split = sys.argv[1], "test"
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("evaluate", overrides=["runs=[x]", f"data.dir={sys.argv[2] if len(sys.argv) > 2 else 'data/default'}"])
model = load_run(run); model.eval()
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("test")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
g = torch.Generator().manual_seed(0)
mask = model.robot_mask.cpu()
rows = []
feats = {"rgb": ("local_residual", "local_error", "local_input"), "depth": ("local_residual", "local_error", "local_input"), "force": ("err", "range")}
with torch.no_grad():
    for i, batch in enumerate(_loader(dm, split, 4)):
        clean_det = model.detect(batch)
        for m in ("rgb", "depth"):
            bad = corrupt(batch, m, "occlusion", g, mask)
            det = model.detect(bad)
            f = model.detection_features(bad)
            diff = (bad[m] - batch[m]).abs().amax(dim=1)  # (B,H,W)
            changed = (diff > 0.1).flatten(1).float().mean(1)
            boxed = (bad[m] == (0.0)).all(dim=1) | (bad[m] == 1.0).all(dim=1)
            for j in range(len(det.rejected)):
                rows.append(dict(m=m, rej=int(det.rejected[j]), score={k: float(v[j]) for k, v in det.scores.items()},
                                 f={k: float(v[j]) for k, v in f[m].items()}, changed=float(changed[j]),
                                 meandiff=float(diff[j].mean())))
        if i == 0:
            print("thresholds", {m: float(model.thresholds.threshold(m)[0]) for m in DROPPABLE})
torch.save(rows, "occl_rows.pt")
import statistics as st
for m in ("rgb", "depth"):
    r = [x for x in rows if x["m"] == m]
    right = [x for x in r if x["rej"] == DROPPABLE.index(m)]
    wrong = [x for x in r if x["rej"] != DROPPABLE.index(m)]
    print(m, "n", len(r), "acc", len(right) / len(r), "missed(none)", sum(x["rej"] == -1 for x in wrong), "other", sum(x["rej"] >= 0 for x in wrong))
    for name, grp in (("right", right), ("wrong", wrong)):
        if grp:
            print(" ", name, "changed px frac median", st.median(x["changed"] for x in grp), "meandiff", st.median(x["meandiff"] for x in grp),
                  {k: round(st.median(x["f"][k] for x in grp), 2) for k in grp[0]["f"]}, "score", round(st.median(x["score"][m] for x in grp), 2))
    for x in wrong[:15]:
        print("   ", x["rej"], round(x["changed"], 4), {k: round(v, 2) for k, v in x["score"].items()}, {k: round(v, 1) for k, v in x["f"].items()})
