"""Detection-score selection on the VALIDATION split (never the test split).

    .venv/bin/python score_selection.py <zoo.fit run dir> <score,score,...> val <stride> [data dir]

Each score's thresholds fitted once (roc, ThresholdCallback, configs/callbacks/default.yaml), then
features computed once on every <stride>-th validation frame, clean and under every corruption kind
(the paper's and the held-out ones); conformal (alpha=0.01, max split) thresholds are fitted on those
same clean validation scores (in-sample: the false-rejection rate is about alpha by construction).
Prints one JSON line per score: AUROC per kind, the right-modality share per kind under each
threshold mode, clean false rejections. show_selection.py prints it as a table."""
import sys, json, time, copy, torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from zoo.evaluation.metrics import load_run, _loader
from zoo.models.detection import ThresholdCallback, rank_auroc
from zoo.corruptions import ALL_KINDS, corrupt
from zoo.datamodules.contract import DROPPABLE
from zoo.rl.train import _plain
from zoo.cli import CONFIG_DIR
torch.set_num_threads(1)
run, scores, split, stride = sys.argv[1], sys.argv[2].split(","), sys.argv[3], int(sys.argv[4])
data_dir = sys.argv[5] if len(sys.argv) > 5 else "data/default"
with initialize_config_dir(str(CONFIG_DIR), version_base=None):
    cfg = compose("refit", overrides=[f"run={run}", f"data.dir={data_dir}", "out_dir=/tmp/zoo_score_selection", "run_dir=/tmp/zoo_score_selection"])
dm = None
for score in scores:
    t = time.time()
    model = load_run(run); model.eval()
    if dm is None:
        dm = instantiate(cfg.data, _convert_="all"); dm.prepare_data(); dm.setup("fit"); dm.setup("test")
        dm.normalizer.load_state_dict(model.normalizer.state_dict())
    thr = _plain(cfg.callbacks.thresholds); thr.pop("_target_", None); thr["score"] = score; thr["mode"] = "roc"
    ThresholdCallback(**thr).fit_thresholds(model, dm.val_dataloader(), dm.train_dataloader(), model.robot_mask)
    t_fit = time.time() - t
    fitter = model.thresholds
    g = torch.Generator().manual_seed(0); mask = model.robot_mask.cpu()
    clean = {m: [] for m in DROPPABLE}; bad = {(m, k): {mm: [] for mm in DROPPABLE} for m, ks in ALL_KINDS.items() for k in ks}
    with torch.no_grad():
        for batch in _loader(dm, split, stride):
            s = fitter.scores_from_features(model.detection_features(batch))
            for m in DROPPABLE: clean[m].append(s[m])
            for (m, k), store in bad.items():
                b = corrupt(batch, m, k, g, mask)
                s = fitter.scores_from_features(model.detection_features(b))
                for mm in DROPPABLE: store[mm].append(s[mm])
    clean = {m: torch.cat(v) for m, v in clean.items()}
    bad = {key: {m: torch.cat(v) for m, v in d.items()} for key, d in bad.items()}
    conf = copy.deepcopy(fitter); conf.fit_conformal(clean, 0.01, "max")
    out = {"score": score, "n": len(clean["rgb"]), "fit_s": round(t_fit), "s": round(time.time() - t), "auroc": {}, "acc": {}}
    for name, f in (("roc", fitter), ("conformal", conf)):
        out[f"fr_{name}"] = float((f.detect(clean).rejected >= 0).float().mean())
    for (m, k), d in bad.items():
        out["auroc"][f"{m}/{k}"] = round(rank_auroc(clean[m], d[m]), 4)
        for name, f in (("roc", fitter), ("conformal", conf)):
            out["acc"][f"{name}:{m}/{k}"] = round(float((f.detect(d).rejected == DROPPABLE.index(m)).float().mean()), 3)
    print(json.dumps(out), flush=True)
