"""Exactly repeated consecutive F/T readings in clean validation windows (no model).

    .venv/bin/python force_repeats_val.py [data dir]

Per clean validation sample: the number of consecutive steps of its 32-step force window whose six
readings equal the previous step's bit for bit; prints how many windows have any, and at which
episode steps they are.
"""
import sys

import numpy as np
import torch
from hydra.utils import instantiate

from zoo.cli import compose

torch.set_num_threads(1)
data_dir = sys.argv[1] if len(sys.argv) > 1 else "data/default"
dm = instantiate(compose("fit", [f"data.dir={data_dir}"]).data, _convert_="all")
dm.prepare_data()
dm.setup("fit")
table = dm.datasets["val"].table
force = torch.as_tensor(np.asarray(table.arrays["force"]))
repeats = (force[:, 1:] == force[:, :-1]).all(dim=2).sum(dim=1).numpy()
step, contact = np.asarray(table.step), np.asarray(table.in_contact)
some = repeats > 0
print(f"{len(repeats)} clean validation windows; {some.sum()} ({100 * some.mean():.1f}%) with repeated readings")
if some.any():
    print(f"their episode steps: min {step[some].min()}, max {step[some].max()}; in contact: {contact[some].mean():.2f}")
