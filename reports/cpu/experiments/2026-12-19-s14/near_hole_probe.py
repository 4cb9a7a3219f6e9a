"""The fixed clean-z probe over the near-hole test states: lateral AND height error, per condition.

    .venv/bin/python near_hole_probe.py <run> [<run> …] [--data data/default]

``zoo.fidelity`` reports the fixed probe's lateral error over every test state in the task region.
Inserting needs the height too (when the peg is on the rim, when it is in), and most test states
are the approach in free space. This reads the same probe (``zoo.fidelity``'s protocol: ridge on
standardised clean training-split z, λ = 1, never refitted) on the near-hole states only (tip within
4 mm of the axis, ≤ 2 cm above the entrance) and gives both errors in mm, for clean z, each
``z-<m>`` (m dropped, the run's own re-fusion / correction) and ``<m> Comp.`` (corrupted, detect →
reject → correct).
"""
import argparse

import torch
from hydra.utils import instantiate

from zoo.cli import compose
from zoo.evaluation.metrics import load_run
from zoo.fidelity import _in_region, _latents, near_hole, ridge_fit, ridge_predict

torch.set_num_threads(1)
parser = argparse.ArgumentParser()
parser.add_argument("runs", nargs="+")
parser.add_argument("--data", default="data/default")
args = parser.parse_args()
dm = instantiate(compose("fit", [f"data.dir={args.data}"]).data, _convert_="all")
dm.prepare_data()
dm.setup()
print("| run | condition | lateral near (mm) | height near (mm) | lateral all (mm) | height all (mm) |")
print("|---|---|---:|---:|---:|---:|")
for run in args.runs:
    model = load_run(run)
    model.eval()
    train, y_train, _ = _latents(model, dm.splits["train"], corrupted=False, seed=0, max_batches=None)
    keep = _in_region(y_train, 30.0)
    z_train, y_train = train["clean"][keep], y_train[keep]
    mu, sd = z_train.mean(dim=0), z_train.std(dim=0).clamp_min(1e-6)
    probe = ridge_fit((z_train - mu) / sd, y_train, 1.0)
    test, y_test, _ = _latents(model, dm.splits["test"], corrupted=True, seed=1, max_batches=None)
    keep = _in_region(y_test, 30.0)
    y_test = y_test[keep].double()
    near = near_hole(y_test)
    for cond, z in test.items():
        if not (cond == "clean" or cond.startswith("z-") or cond.endswith(" Comp.")) or "Not" in cond:
            continue
        err = (ridge_predict(probe, (z[keep] - mu) / sd) - y_test) * 1000.0
        lat, hgt = err[:, :2].norm(dim=1), err[:, 2].abs()
        print(f"| {run} | {cond} | {lat[near].mean():.2f} | {hgt[near].mean():.2f} | {lat.mean():.2f} | "
              f"{hgt.mean():.2f} |")
print(f"\n{int(near.sum())} near-hole of {len(near)} test states in the task region")
