"""usage: compare_corrections.py NAME=CHECKPOINT ... (from the repository root). The first NAME also prints the
plain re-fusion; the scale is the clean training latents' per-mm lateral ‖Δz‖ (no 30 mm region cut). Prints, on the test split, ‖ẑ − z‖ in
mm-equivalents for each dropped modality (re-fusion, then each checkpoint's correction) on all / contact / free /
near-hole frames."""
import sys, math, torch, numpy as np
import zoo
from zoo.datamodules.episodes import index_episodes, split_episodes
from zoo.datamodules.checks import read_checked_episodes
from zoo.models.correction import ridge_fit
from zoo.fidelity import near_hole
torch.set_num_threads(1)
models = {name: zoo.load_model(p).eval() for name, p in (a.split("=") for a in sys.argv[1:])}
splits = split_episodes(index_episodes("data/default"), [0.6, 0.2, 0.2], 0)
KEYS = ("rgb", "depth", "force", "proprio")
@torch.no_grad()
def run(m, refs, drops):
    out = {k: [] for k in ("z", "contact", "y", *(f"p{d}" for d in drops), *(f"c{d}" for d in drops))}
    for ep in read_checked_episodes(refs, (*KEYS, "peg_to_hole", "contact"), "refuse", label="x"):
        for i in range(0, len(ep["proprio"]), 128):
            b = m.normalize({k: torch.as_tensor(np.asarray(ep[k][i:i+128])) for k in KEYS})
            e = m.encode_experts(b); out["z"].append(m.fuse(e))
            for d in drops:
                out[f"p{d}"].append(m.fuse(e, drop=(d,))); out[f"c{d}"].append(m.correct(e, d))
            out["contact"].append(torch.as_tensor(np.asarray(ep["contact"][i:i+128])).float().reshape(-1))
            out["y"].append(torch.as_tensor(np.asarray(ep["peg_to_hole"][i:i+128])))
    return {k: torch.cat(v) for k, v in out.items()}
drops = ("rgb", "depth", "force")
first = True
for name, m in models.items():
    if first:
        tr = run(m, splits["train"], ())
        scale = float(ridge_fit(tr["y"][:, :2].double() * 1000, tr["z"].double(), 1e-6)[:2].norm() / math.sqrt(2))
    te = run(m, splits["test"], drops)
    c, nh = te["contact"] > 0.5, near_hole(te["y"])
    for d in drops:
        for kind in (["p"] if first else []) + ["c"]:
            err = (te[f"{kind}{d}"] - te["z"]).norm(dim=1) / scale
            label = "re-fusion" if kind == "p" else name
            print(f"z-{d:6s} {label:14s} all {err.mean():.2f} contact {err[c].mean():.2f} free {err[~c].mean():.2f} near-hole {err[nh].mean():.2f}")
    first = False
print("scale", scale, "test", len(te["z"]), "contact", int(c.sum()), "near-hole", int(nh.sum()))
