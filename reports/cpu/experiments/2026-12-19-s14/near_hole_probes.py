"""Fixed clean-z probes over the near-hole test states: position (lateral, height) and contact force.

    .venv/bin/python near_hole_probes.py <run> [<run> …] [--data data/default]

``zoo.fidelity`` reports its fixed probe's lateral error over every test state in the task region;
inserting also needs the height (rim or in) and, for a policy that inserts by feel, the contact
force, and most test states are the approach in free space. Both probes here follow
``zoo.fidelity``'s protocol — ridge (λ = 1) on clean training-split z in the task region (≤ 30 mm
off the axis), each dimension standardised with the clean training latents, never refitted — and
are read on the near-hole states (tip ≤ 4 mm from the axis, ≤ 2 cm above the entrance) and on all:

1. **Position**: z → peg-to-hole offset; lateral and height error (mm) for clean z, each ``z-<m>``
   (m dropped, the run's own re-fusion / correction) and ``<m> Comp.`` (corrupted, detect → reject
   → correct).
2. **Force**: z → the latest normalised F/T reading (6 channels, the window's last step); RMSE
   (1 = one clean-data std) on clean z and on ``z-force`` — what ``force Comp.`` hands the policy
   once force is rejected; "mean" is the RMSE of predicting the training mean.
"""
import argparse

import torch
from hydra.utils import instantiate

from zoo.cli import compose
from zoo.evaluation.metrics import load_run
from zoo.fidelity import _in_region, _latents, iter_split_batches, near_hole, ridge_fit, ridge_predict

torch.set_num_threads(1)
REGION_MM = 30.0


def standardised_probe(z_train, target):
    """(probe, standardise): ridge λ = 1 on clean training z, standardised with its own statistics."""
    mu, sd = z_train.mean(dim=0), z_train.std(dim=0).clamp_min(1e-6)
    return ridge_fit((z_train - mu) / sd, target, 1.0), lambda z: (z - mu) / sd


def position_rows(run, model, dm):
    train, y_train, _ = _latents(model, dm.splits["train"], corrupted=False, seed=0, max_batches=None)
    keep = _in_region(y_train, REGION_MM)
    probe, standard = standardised_probe(train["clean"][keep], y_train[keep])
    test, y_test, _ = _latents(model, dm.splits["test"], corrupted=True, seed=1, max_batches=None)
    keep = _in_region(y_test, REGION_MM)
    y_test = y_test[keep].double()
    near = near_hole(y_test)
    for cond, z in test.items():
        if cond == "clean" or cond.startswith("z-") or (cond.endswith(" Comp.") and "Not" not in cond):
            err = (ridge_predict(probe, standard(z[keep])) - y_test) * 1000.0
            lat, hgt = err[:, :2].norm(dim=1), err[:, 2].abs()
            print(f"| {run} | {cond} | {lat[near].mean():.2f} | {hgt[near].mean():.2f} | {lat.mean():.2f} | "
                  f"{hgt.mean():.2f} |")
    return int(near.sum()), len(near)


@torch.no_grad()
def force_latents(model, refs):
    """clean z (N,D), z′(−force) (N,D), the last F/T reading (N,6), offsets (N,3)."""
    out = {"clean": [], "z-force": [], "ft": [], "y": []}
    for b, y in iter_split_batches(model, refs):
        experts = model.encode_experts(b)
        out["clean"].append(model.fuse(experts))
        out["z-force"].append(model.correct(experts, "force"))
        out["ft"].append(b["force"][:, -1, :6].double())
        out["y"].append(y)
    return {k: torch.cat(v) for k, v in out.items()}


def force_rows(run, model, dm):
    tr = force_latents(model, dm.splits["train"])
    keep = _in_region(tr["y"], REGION_MM)
    probe, standard = standardised_probe(tr["clean"][keep], tr["ft"][keep])
    mean_ft = tr["ft"][keep].mean(dim=0)
    te = force_latents(model, dm.splits["test"])
    keep = _in_region(te["y"], REGION_MM)
    ft, near = te["ft"][keep], near_hole(te["y"][keep])
    base = ((ft - mean_ft) ** 2).sum(dim=1)
    for cond in ("clean", "z-force"):
        se = ((ridge_predict(probe, standard(te[cond][keep])) - ft) ** 2).sum(dim=1)
        print(f"| {run} | {cond} | {se[near].mean().sqrt():.3f} | {se.mean().sqrt():.3f} | "
              f"{base[near].mean().sqrt():.3f} / {base.mean().sqrt():.3f} |")


parser = argparse.ArgumentParser()
parser.add_argument("runs", nargs="+")
parser.add_argument("--data", default="data/default")
args = parser.parse_args()
dm = instantiate(compose("fit", [f"data.dir={args.data}"]).data, _convert_="all")
dm.prepare_data()
dm.setup()
models = {run: load_run(run).eval() for run in args.runs}
print("## Position probe\n\n| run | condition | lateral near (mm) | height near (mm) | lateral all (mm) | "
      "height all (mm) |\n|---|---|---:|---:|---:|---:|")
for run, model in models.items():
    n_near, n = position_rows(run, model, dm)
print(f"\n{n_near} near-hole of {n} test states in the task region\n")
print("## Force probe\n\n| run | latent | RMSE near | RMSE all | mean-predictor RMSE near / all |\n|---|---|---:|---:|---|")
for run, model in models.items():
    force_rows(run, model, dm)
