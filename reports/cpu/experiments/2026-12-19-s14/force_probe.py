"""Does the corrected z′(−force) still carry what the F/T sensor reads? A fixed clean-z probe of force.

    .venv/bin/python force_probe.py <run> [<run> …] [--data data/default]

The position probes (``zoo.fidelity``, ``near_hole_probe.py``) read peg-to-hole offsets; a policy
that inserts by feel also needs the contact force. This fits, as ``zoo.fidelity`` fits its probe
(ridge, λ = 1, on standardised clean training-split z in the task region, never refitted), a
probe z → the latest normalised F/T reading (6 channels: the window's last step), and reads it on
the test split's clean z and on z′(−force) — force dropped and the run's own re-fusion /
correction applied, what ``force Comp.`` hands the policy once force is rejected. RMSE in the
normalised units (1 = one clean-data std), over the near-hole states (tip ≤ 4 mm from the axis,
≤ 2 cm above the entrance) and over all; "mean" is the RMSE of predicting the training mean.
"""
import argparse

import torch
from hydra.utils import instantiate

from zoo.cli import compose
from zoo.evaluation.metrics import load_run
from zoo.fidelity import _in_region, iter_split_batches, near_hole, ridge_fit, ridge_predict

torch.set_num_threads(1)


@torch.no_grad()
def latents(model, refs):
    """clean z (N,D), z′(−force) (N,D), last F/T reading (N,6), offsets (N,3)."""
    out = {"clean": [], "z-force": [], "ft": [], "y": []}
    for b, y in iter_split_batches(model, refs):
        experts = model.encode_experts(b)
        out["clean"].append(model.fuse(experts))
        out["z-force"].append(model.correct(experts, "force"))
        out["ft"].append(b["force"][:, -1, :6].double())
        out["y"].append(y)
    return {k: torch.cat(v) for k, v in out.items()}


parser = argparse.ArgumentParser()
parser.add_argument("runs", nargs="+")
parser.add_argument("--data", default="data/default")
args = parser.parse_args()
dm = instantiate(compose("fit", [f"data.dir={args.data}"]).data, _convert_="all")
dm.prepare_data()
dm.setup()
print("| run | latent | RMSE near | RMSE all | mean-predictor RMSE near / all |")
print("|---|---|---:|---:|---|")
for run in args.runs:
    model = load_run(run)
    model.eval()
    tr = latents(model, dm.splits["train"])
    keep = _in_region(tr["y"], 30.0)
    z_train, ft_train = tr["clean"][keep], tr["ft"][keep]
    mu, sd = z_train.mean(dim=0), z_train.std(dim=0).clamp_min(1e-6)
    probe = ridge_fit((z_train - mu) / sd, ft_train, 1.0)
    te = latents(model, dm.splits["test"])
    keep = _in_region(te["y"], 30.0)
    ft, near = te["ft"][keep], near_hole(te["y"][keep])
    base = ((ft - ft_train.mean(dim=0)) ** 2).sum(dim=1)
    for cond in ("clean", "z-force"):
        se = ((ridge_predict(probe, (te[cond][keep] - mu) / sd) - ft) ** 2).sum(dim=1)
        print(f"| {run} | {cond} | {se[near].mean().sqrt():.3f} | {se.mean().sqrt():.3f} | "
              f"{base[near].mean().sqrt():.3f} / {base.mean().sqrt():.3f} |")
print(f"\n{int(near.sum())} near-hole of {len(near)} test states in the task region")
