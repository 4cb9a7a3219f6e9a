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
