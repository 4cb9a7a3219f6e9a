"""The compensation-fidelity table alone (fixed clean probe, zoo.fidelity), for representation runs.

    .venv/bin/python reports/cpu/experiments/2026-12-15-s7/fidelity_only.py OUT.json RUN [RUN …]

The same protocol as ``python -m zoo.evaluate`` (its fidelity part; every 4th test frame), without
Table II's per-kind detection, so a fit can be checked in ~3 min. Data: ``data/default``.
"""

import json
import sys

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from zoo.evaluation.metrics import load_run
from zoo.fidelity import compensation_fidelity, fidelity_markdown

torch.set_num_threads(1)
with initialize_config_dir(config_dir=str(__import__("pathlib").Path("configs").resolve()), version_base=None):
    cfg = compose("evaluate", overrides=["data.dir=data/default"])
datamodule = instantiate(cfg.data, _convert_="all")
datamodule.prepare_data()
datamodule.setup("test")
out = {}
for run in sys.argv[2:]:
    model = load_run(run)
    datamodule.normalizer.load_state_dict(model.normalizer.state_dict())
    out[run] = compensation_fidelity(model, datamodule.splits["train"], datamodule.splits["test"], stride=4)
json.dump(out, open(sys.argv[1], "w"), indent=1)
print(fidelity_markdown(out))
