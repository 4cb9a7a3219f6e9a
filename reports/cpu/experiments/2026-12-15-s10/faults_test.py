"""Detection on the held-out or unseen sensor faults, test split (never used for fitting or selection).

    .venv/bin/python faults_test.py <zoo.fit or zoo.refit run dir> <held_out|unseen> [data dir] [stride]

zoo.evaluation.metrics.evaluate_model restricted to zoo.corruptions.HELD_OUT_KINDS or UNSEEN_KINDS:
AUROC per kind with its 95% episode-bootstrap interval, the right-modality share per kind under the
run's thresholds, clean false rejections; since session 13 also the share of samples each fault left
unchanged and the AUROC over the changed ones (absent from the earlier records). One JSON line.
"""
import json
import sys

import torch
from hydra.utils import instantiate

from zoo.cli import compose
from zoo.corruptions import HELD_OUT_KINDS, UNSEEN_KINDS
from zoo.evaluation.metrics import evaluate_model, load_run

torch.set_num_threads(1)
run, which = sys.argv[1], sys.argv[2]
kinds = {"held_out": HELD_OUT_KINDS, "unseen": UNSEEN_KINDS}[which]
data_dir = sys.argv[3] if len(sys.argv) > 3 else "data/default"
stride = int(sys.argv[4]) if len(sys.argv) > 4 else 4
model = load_run(run)
dm = instantiate(compose("evaluate", ["runs=[x]", f"data.dir={data_dir}"]).data, _convert_="all")
dm.prepare_data()
dm.setup("test")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
r = evaluate_model(model, dm, split="test", stride=stride, bootstrap=200, kinds=dict(kinds))
print(json.dumps({"run": run, "faults": which, "score": r["score"], "mode": r["threshold_mode"],
                  "samples": r["samples"], "auroc_kind": r["auroc_kind"], "auroc_kind_ci": r["auroc_kind_ci"],
                  "auroc_kind_changed": r["auroc_kind_changed"], "unchanged_kind": r["unchanged_kind"],
                  "accuracy_kind": r["accuracy_kind"], "false_rejection": r["false_rejection"]}))
