"""Fit thresholds under a score once (ROC), then dump every term's standardised z on a split (clean and
every paper / held-out kind) to a .pt file, for combine_terms.py.

    .venv/bin/python dump_terms.py <zoo.fit run dir> <score> <out.pt> val <stride>

Session 11: used with the score consistency_texture (rgb/depth: novelty, pose, texture; force: err,
range, novelty, roughness); the UNSEEN kinds are not dumped (they stay for the test split alone).
"""
import sys, torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.evaluation.metrics import load_run, _loader
from zoo.models.detection import ThresholdCallback
from zoo.corruptions import ALL_KINDS, corrupt
from zoo.rl.train import _plain
from zoo.cli import CONFIG_DIR
torch.set_num_threads(1)
run, score, out, split, stride = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5])
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("refit", overrides=[f"run={run}", "data.dir=data/default", "out_dir=/tmp/zs", "run_dir=/tmp/zs"])
model = load_run(run); model.eval()
dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("fit"); dm.setup("test")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
thr = _plain(cfg.callbacks.thresholds); thr.pop("_target_", None); thr["score"] = score; thr["mode"] = "roc"
ThresholdCallback(**thr).fit_thresholds(model, dm.val_dataloader(), dm.train_dataloader(), model.robot_mask)
f = model.thresholds
def terms(feats):
    out = {}
    for m in ("rgb", "depth", "force"):
        for ft, two in f.recipe.terms[m]:
            raw = feats[m][ft].float(); raw = raw.mean(1) if raw.dim() > 1 else raw
            med, sc = f.feature_stats[m][ft]
            z = (f._log_feature(raw) - med) / sc
            out[f"{m}:{ft}"] = z.abs() if two else z
    return out
g = torch.Generator().manual_seed(0)
rows = {"clean": {}}
with torch.no_grad():
    for b in _loader(dm, split, stride):
        for k, v in terms(model.detection_features(b)).items(): rows["clean"].setdefault(k, []).append(v)
        for m, ks in ALL_KINDS.items():
            for kind in ks:
                for k, v in terms(model.detection_features(corrupt(b, m, kind, g, model.robot_mask))).items():
                    rows.setdefault(f"{m}/{kind}", {}).setdefault(k, []).append(v)
torch.save({"stats": f.feature_stats, "rows": {n: {k: torch.cat(v) for k, v in d.items()} for n, d in rows.items()}}, out)
print("saved", out)
