"""What the session's validation scripts share: a split's frames through a model, batch by batch."""
import numpy as np
import torch

from zoo.rl.sac import data_settings, read_split_episodes

KEYS = ("rgb", "depth", "force", "proprio")


@torch.no_grad()
def split_batches(model, split: str, stride: int = 1, batch: int = 64):
    """(normalised batch, experts, peg_to_hole (B, 3) float64) over every ``stride``-th frame of each
    episode of ``split`` (the model's own data split and normalisation)."""
    data_dir, fractions, seed = data_settings(model, None)
    for ep in read_split_episodes(data_dir, split, fractions, seed, (*KEYS, "peg_to_hole")):
        idx = np.arange(0, len(ep["proprio"]), stride)
        for i in range(0, len(idx), batch):
            j = idx[i:i + batch]
            b = model.normalize({k: torch.as_tensor(np.asarray(ep[k][j])) for k in KEYS})
            yield b, model.encode_experts(b), torch.as_tensor(ep["peg_to_hole"][j]).double()


def collect(model, split: str, rows, stride: int = 1) -> tuple[dict, torch.Tensor]:
    """{name: (N, ·) float64} from ``rows(batch, experts) -> {name: tensor}`` over the split, and y."""
    out, ys = {}, []
    for b, ex, y in split_batches(model, split, stride):
        for k, v in rows(b, ex).items():
            out.setdefault(k, []).append(v)
        ys.append(y)
    return {k: torch.cat(v).double() for k, v in out.items()}, torch.cat(ys)


def in_region(y: torch.Tensor, region_mm: float = 30.0) -> torch.Tensor:
    """(N,) bool: lateral offset within ``region_mm`` of the hole axis (the fidelity table's states)."""
    return (y[:, :2] * 1000).norm(dim=1) <= region_mm


def clean_probe(z_train: torch.Tensor, y_train: torch.Tensor):
    """The fidelity table's fixed probe on clean training z (standardised ridge, λ = 1, states within
    30 mm) and the latent's ‖Δz‖ per mm: (read(z, y) -> lateral mm, scale per mm)."""
    from zoo.fidelity import lateral_mm, ridge_fit, ridge_predict

    keep = in_region(y_train)
    z, y = z_train[keep], y_train[keep]
    mu, sd = z.mean(0), z.std(0).clamp_min(1e-6)
    probe = ridge_fit((z - mu) / sd, y, 1.0)
    scale = float(ridge_fit(y[:, :2] * 1000, z, 1e-6)[:2].norm() / 2 ** 0.5)
    return (lambda zz, yy: lateral_mm(ridge_predict(probe, (zz - mu) / sd), yy)), scale


def train_and_val(model, rows):
    """``rows`` over the clean training and validation splits, and the fixed probe of the training
    split's ``z`` row: (train, y_train, val, y_val, read, scale) (see :func:`collect`, :func:`clean_probe`)."""
    with torch.no_grad():
        tr, ytr = collect(model, "train", rows)
        va, yva = collect(model, "val", rows)
    return (tr, ytr, va, yva, *clean_probe(tr["z"], ytr))
