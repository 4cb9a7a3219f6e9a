"""``python -m zoo.rl.probe run=<representation run dir> [data_dir=…] [out=FILE.json]``.

A linear probe from the frozen latent to the peg-to-hole offset — the cheap check, before any RL,
that z carries what insertion needs (docs/architecture.md, §5). Closed-form ridge least squares in torch
(no sklearn): fitted on the representation's training split, reported on its test split (the
DataModule's episode split), as the error in mm: lateral (‖Δxy‖) and vertical (|Δz|) mean
absolute errors and the 3-D RMSE. For z (every modality) and each z' with one modality dropped,
plus a reference probe from the raw proprio (ee position + velocity: no hole information).
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import torch
from tqdm.auto import tqdm

from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ConfigError, exit_on_user_error
from zoo.fidelity import ridge_fit, ridge_predict
from zoo.rl.sac import data_settings, read_split_episodes, resolve_checkpoint
from zoo.rl.transforms import load_frozen


def probe_errors(pred: torch.Tensor, y: torch.Tensor) -> dict[str, float]:
    d = (pred - y.double()) * 1000.0  # mm
    return {"lateral_mae_mm": float(d[:, :2].norm(dim=1).mean()), "vertical_mae_mm": float(d[:, 2].abs().mean()),
            "rmse_3d_mm": float(d.pow(2).sum(dim=1).mean().sqrt())}


def encode_split(model, data_dir, split: str, fractions, seed: int, progress=True):
    """{'z': …, 'z-rgb': …, 'z-depth': …, 'z-force': …, 'proprio': …} features and y (N,3) m."""
    feats: dict[str, list] = {}
    ys = []
    keys = ("rgb", "depth", "force", "proprio", "peg_to_hole")
    eps = list(read_split_episodes(data_dir, split, fractions, seed, keys))
    with torch.no_grad():
        for ep in tqdm(eps, desc=f"encoding {split}", disable=not progress, leave=False):
            for i in range(0, len(ep["proprio"]), 64):
                raw = {k: torch.as_tensor(np.asarray(ep[k][i:i + 64])) for k in ("rgb", "depth", "force", "proprio")}
                b = model.normalize(raw)
                experts = model.encode_experts(b)
                feats.setdefault("z", []).append(model.fuse(experts))
                for m in DROPPABLE:
                    feats.setdefault(f"z-{m}", []).append(model.correct(experts, m))
                feats.setdefault("proprio (reference)", []).append(torch.nan_to_num(b["proprio"]))
                ys.append(torch.as_tensor(ep["peg_to_hole"][i:i + 64]))
    return {k: torch.cat(v) for k, v in feats.items()}, torch.cat(ys)


def run_probe(run, data_dir=None, lam: float = 1e-3, progress: bool = True) -> dict:
    ckpt = resolve_checkpoint(run)
    model = load_frozen(ckpt)
    d, fr, seed = data_settings(model, data_dir)
    t0 = time.time()
    xtr, ytr = encode_split(model, d, "train", fr, seed, progress)
    xte, yte = encode_split(model, d, "test", fr, seed, progress)
    res = {"checkpoint": str(ckpt), "data_dir": str(d), "train_samples": len(ytr), "test_samples": len(yte),
           "ridge_lambda": lam, "test_target_std_mm": (yte.double().std(dim=0) * 1000).tolist(), "probes": {}}
    mean_pred = ytr.double().mean(dim=0, keepdim=True).expand_as(yte)
    res["probes"]["train mean (no input)"] = probe_errors(mean_pred, yte)
    for name in xtr:
        w = ridge_fit(xtr[name], ytr, lam)
        res["probes"][name] = probe_errors(ridge_predict(w, xte[name]), yte)
    res["wall_s"] = round(time.time() - t0, 1)
    return res


def probe_table(res: dict) -> str:
    """The probe errors of :func:`run_probe` as a markdown table."""
    lines = ["| features | lateral MAE (mm) | vertical MAE (mm) | 3-D RMSE (mm) |", "|---|---:|---:|---:|"]
    for k, v in res["probes"].items():
        lines.append(f"| {k} | {v['lateral_mae_mm']:.2f} | {v['vertical_mae_mm']:.2f} | {v['rmse_3d_mm']:.2f} |")
    return "\n".join(lines)


@exit_on_user_error
def main(argv=None) -> None:
    """``python -m zoo.rl.probe run=DIR [data_dir=DIR] [lam=1e-3] [out=FILE]``."""
    argv = sys.argv[1:] if argv is None else argv
    bad = [a for a in argv if "=" not in a or a.split("=", 1)[0] not in ("run", "data_dir", "lam", "out")]
    if bad:
        raise ConfigError(f"unknown argument(s) {bad}; usage: python -m zoo.rl.probe run=DIR [data_dir=DIR] [lam=1e-3] [out=FILE]")
    args = dict(a.split("=", 1) for a in argv)
    res = run_probe(args.get("run"), args.get("data_dir"), float(args.get("lam", 1e-3)))
    print(probe_table(res))
    print(json.dumps({k: v for k, v in res.items() if k != "probes"}))
    if "out" in args:
        with open(args["out"], "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
