"""Is the learned correction too linear for the frames where CCM fit 1's policy hovers? An offline check.

    .venv/bin/python nonlinear_correction.py <representation run> --data data/default \
        --fit-frames DIR [DIR …] --test-frames DIR --scale S

The correction (zoo/models/correction.py) maps z′(−force) and the remaining experts' raw outputs
(F = 900 features) linearly onto z − z′(−force). Closed-loop refits on fit 1 (zoo.rl.correct) gave
force Comp. 66.7 (round 1), 56.7 (round 2 alone) and 36.7 (rounds 1 + 2 aggregated): more of the
policy's own frames did not help. One reading: contact depends on the product "at rim height" ×
"over the rim", which no linear map of these features holds for every state at once, so each refit
trades some states for others. This script fits, on the same inputs and targets (training split +
``--fit-frames``' frames.pt), the linear ridge and ridges on random Fourier features
[x, √(2/D) cos(x Ω / σ + b)] (x standardised; Ω ~ N(0, 1), σ a multiple of the median pairwise
distance), and reads them on the closed-loop frames of another round (``--test-frames``, frames
no fit saw; its correct.json gives each condition's share). Per fit: ‖z_corrected − z‖ in the
latent's mm-equivalents (``--scale``: zoo.fidelity's ‖Δz‖ per mm of the representation, from its
fidelity record) and a fixed clean-z force probe (z → the latest
normalised Fz, fitted on clean training z, never refitted) on the force-Comp. frames — against the
actual Fz there. The hyperparameters are picked on the last 30% of the fit frames (held out of that
pick's fit), never on the test frames.
"""
import argparse
import json
from pathlib import Path

import torch

from zoo.models.correction import correction_features, ridge_fit, ridge_predict
from zoo.rl.correct import _train_loader, frame_batches
from zoo.rl.transforms import load_frozen

torch.set_num_threads(1)
torch.manual_seed(0)


@torch.no_grad()
def encode(model, batches):
    """{x (N, F), y = z − z′(−force), z, zd (N, D), fz (N,) latest normalised Fz} over the batches."""
    out = {k: [] for k in ("x", "y", "z", "zd", "fz")}
    for b in batches:
        e = model.encode_experts(b)
        z, zd = model.fuse(e), model.fuse(e, drop=("force",))
        x, usable = correction_features(e, zd, "force", model.correction.modalities)
        keep = usable & torch.isfinite(x).all(1) & torch.isfinite(z).all(1)
        for k, v in (("x", x), ("y", (z - zd).double()), ("z", z.double()), ("zd", zd.double()),
                     ("fz", b["force"][:, -1, 2].double())):
            out[k].append(v[keep])
    return {k: torch.cat(v) for k, v in out.items()}


def cat(*parts):
    return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}


def take(d, idx):
    return {k: v[idx] for k, v in d.items()}


class Features:
    """x standardised by the fit set, optionally with D random Fourier features of bandwidth σ."""

    def __init__(self, x, rff=0, sigma_mult=1.0):
        self.mean, self.std = x.mean(0), x.std(0).clamp_min(1e-6)
        self.rff = rff
        if rff:
            xs = (x - self.mean) / self.std
            i = torch.randint(len(xs), (2000,))
            med = torch.cdist(xs[i[:1000]], xs[i[1000:]]).median()
            self.omega = torch.randn(x.shape[1], rff, dtype=torch.float64) / (sigma_mult * med)
            self.b = torch.rand(rff, dtype=torch.float64) * 2 * torch.pi

    def __call__(self, x):
        xs = (x - self.mean) / self.std
        if not self.rff:
            return xs
        return torch.cat([xs, (2.0 / self.rff) ** 0.5 * torch.cos(xs @ self.omega + self.b)], 1)


def fit(train, rff, sigma_mult, lam):
    f = Features(train["x"], rff, sigma_mult)
    return f, ridge_fit(f(train["x"]), train["y"], lam)


def metrics(f, w, d, scale, probe, sl):
    corr = d["zd"] + ridge_predict(w, f(d["x"]))
    shift = (corr - d["z"]).norm(dim=1) / scale
    out = {"shift_mm": float(shift.mean()), "refused_shift_mm": float(((d["zd"] - d["z"]).norm(dim=1) / scale).mean())}
    if sl is not None:
        fz = ridge_predict(probe, corr[sl])[:, 0]
        out.update(fz_probe=float(fz.mean()), fz_actual=float(d["fz"][sl].mean()),
                   fz_rmse=float((fz - d["fz"][sl]).pow(2).mean().sqrt()))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--data", default="data/default")
    ap.add_argument("--fit-frames", type=Path, nargs="+", required=True)
    ap.add_argument("--test-frames", type=Path, required=True)
    ap.add_argument("--scale", type=float, required=True, help="zoo.fidelity's scale_per_mm of the representation")
    args = ap.parse_args()
    model = load_frozen(args.run / "checkpoints" / "last.ckpt")
    train = encode(model, _train_loader(model, args.data))
    fit_frames = [f for d in args.fit_frames for f in torch.load(d / "frames.pt", weights_only=False)]
    test_frames = torch.load(args.test_frames / "frames.pt", weights_only=False)
    closed = encode(model, frame_batches(model, fit_frames))
    test = encode(model, frame_batches(model, test_frames))
    rec = json.loads((args.test_frames / "correct.json").read_text())["rollouts"]
    n_before = sum(r["frames"] for c, r in rec.items() if c != "force_comp" and list(rec).index(c) < list(rec).index("force_comp"))
    force_sl = slice(n_before, n_before + rec["force_comp"]["frames"])  # assumes no frame was dropped by `keep`
    assert len(test["x"]) == len(test_frames), "a test frame had a missing expert: the condition slices would shift"
    scale = args.scale
    probe = ridge_fit(train["z"], train["fz"][:, None], 1.0)
    print(f"train {len(train['x'])}, closed-loop fit frames {len(closed['x'])}, test frames {len(test['x'])} "
          f"(force_comp {force_sl}); scale {scale:.4f} per mm")
    # pick σ multiple and λ on the last 30% of the closed-loop fit frames (later trials), fitted without them
    cut = int(0.7 * len(closed["x"]))
    sel_fit, sel_val = cat(train, take(closed, slice(0, cut))), take(closed, slice(cut, None))
    grid = [(0, 1.0, lam) for lam in (1.0, 10.0, 100.0)] + \
        [(2048, s, lam) for s in (0.5, 1.0, 2.0) for lam in (0.1, 1.0, 10.0)]
    picks = {}
    for rff, s, lam in grid:
        f, w = fit(sel_fit, rff, s, lam)
        m = metrics(f, w, sel_val, scale, probe, None)
        print(f"select rff={rff} sigma×{s} lam={lam}: val shift {m['shift_mm']:.3f} mm-eq")
        key = "linear" if not rff else "rff"
        if key not in picks or m["shift_mm"] < picks[key][0]:
            picks[key] = (m["shift_mm"], rff, s, lam)
    rows = {"re-fusion only (paper)": None, "linear, training split (zoo.refit)": (train, 0, 1.0, 1.0),
            "linear, training + closed-loop (zoo.rl.correct)": (cat(train, closed), 0, 1.0, 1.0)}
    _, rff, s, lam = picks["linear"]
    rows[f"linear λ={lam}, training + closed-loop"] = (cat(train, closed), 0, 1.0, lam)
    _, rff, s, lam = picks["rff"]
    rows[f"RFF D={rff} σ×{s} λ={lam}, training + closed-loop"] = (cat(train, closed), rff, s, lam)
    print("\n| correction of z′(−force) | test shift (mm-eq) | force-Comp. frames: shift | probe Fz | actual Fz | Fz RMSE |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, spec in rows.items():
        if spec is None:
            zero = torch.zeros(test["x"].shape[1] + 1, test["y"].shape[1], dtype=torch.float64)
            f, w = Features(test["x"]), zero
        else:
            f, w = fit(*spec)
        a, b = metrics(f, w, test, scale, probe, force_sl), metrics(f, w, take(test, force_sl), scale, probe, slice(None))
        print(f"| {name} | {a['shift_mm']:.3f} | {b['shift_mm']:.3f} | {b['fz_probe']:+.3f} | {b['fz_actual']:+.3f} | "
              f"{b['fz_rmse']:.3f} |")


if __name__ == "__main__":
    main()
