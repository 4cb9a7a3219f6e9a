"""Session 20: which stale frames does detection miss? (issue 11's held-out ``stuck_frame`` kinds)

``stuck_frame`` hands each sample the frame ⌈B/2⌉ places on in its evaluation batch (zoo.corruptions):
another time of the same episode or another episode. A stale frame taken where the arm is now shows
what a fresh one would. The script scores every test sample (every ``stride``-th, batches as
zoo.evaluate makes them) clean and with rgb (depth) stale, and sets the AUROC and the share
rejected at the checkpoint's threshold against how far the stale frame's end effector was from the
current one (mm, from the unnormalised proprioception).

    .venv/bin/python reports/cpu/experiments/2026-12-24-s20/stale_frames.py RUN_DIR [data_dir] [stride]
"""
import os
import sys

import torch
from hydra import compose, initialize_config_dir
from torchmetrics.functional.classification import binary_auroc

from zoo.corruptions import corrupt
from zoo.datamodules.contract import DROPPABLE
from zoo.evaluation.metrics import _loader, model_datamodule
from zoo.models.registry import load_model

run = sys.argv[1]
data_dir = sys.argv[2] if len(sys.argv) > 2 else "data/default"
stride = int(sys.argv[3]) if len(sys.argv) > 3 else 4
BINS_MM = (0.0, 2.0, 5.0, 10.0, 20.0, 50.0, float("inf"))
torch.set_num_threads(1)
model = load_model(f"{run}/checkpoints/last.ckpt").eval()
fitter = model.detector.thresholds
with initialize_config_dir(config_dir=f"{os.getcwd()}/configs", version_base=None):
    cfg = compose("evaluate", overrides=["runs=[x]", f"data.dir={data_dir}"])
dm = model_datamodule(cfg.data, model, "test")
mean, std = dm.normalizer.proprio_mean[:3], dm.normalizer.proprio_std[:3].clamp_min(1e-6)
print(f"run {run}: score {fitter.score_name}, mode {fitter.mode}; test split every {stride}th frame")

clean = {m: [] for m in ("rgb", "depth")}
stale = {m: [] for m in ("rgb", "depth")}
right = {m: [] for m in ("rgb", "depth")}  # the stale modality is the one rejected
shift_mm = []
with torch.no_grad():
    for batch in _loader(dm, "test", stride):
        det = model.detect(batch)
        ee = batch["proprio"][:, :3] * std + mean  # metres
        other = torch.roll(ee, shifts=-((len(ee) + 1) // 2), dims=0)  # the stale frame's (as _ho_stuck rolls)
        shift_mm.append(1000.0 * (ee - other).norm(dim=1))
        for m in clean:
            clean[m].append(det.scores[m].float())
            bad = model.detect(corrupt(batch, m, "stuck_frame"))
            stale[m].append(bad.scores[m].float())
            right[m].append(bad.rejected == DROPPABLE.index(m))
shift = torch.cat(shift_mm)
print(f"{len(shift)} samples; stale frame's end-effector shift (mm) q10/q50/q90: "
      + "/".join(f"{q:.1f}" for q in torch.quantile(shift, torch.tensor([0.1, 0.5, 0.9])).tolist()))
print("| modality | shift (mm) | samples | AUROC against every clean sample | the stale modality rejected |")
print("|---|---|---:|---:|---:|")
for m in clean:
    c, s = torch.cat(clean[m]), torch.cat(stale[m])
    ok = torch.cat(right[m])
    labels = torch.cat([torch.zeros(len(c)), torch.ones(len(s))]).long()
    rows = [("all", torch.ones_like(shift, dtype=torch.bool))]
    rows += [(f"{lo:g}–{hi:g}", (shift >= lo) & (shift < hi)) for lo, hi in zip(BINS_MM[:-1], BINS_MM[1:], strict=True)]
    for name, sel in rows:
        if not sel.any():
            continue
        scores = torch.cat([c, s[sel]])
        auroc = float(binary_auroc(scores, torch.cat([labels[: len(c)], labels[len(c):][sel]])))
        print(f"| {m} | {name} | {int(sel.sum())} | {auroc:.3f} | {float(ok[sel].float().mean()):.3f} |")
