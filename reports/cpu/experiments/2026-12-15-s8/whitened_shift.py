"""How far z′(−m) lies from z in the whitened coordinates a whitened-input policy reads.

    .venv/bin/python whitened_shift.py <representation .ckpt> <zoo.rl.train run dir of a whiten policy>

On every training-split frame of data/default: the clean whitened state's RMS per dimension, the
share of entries beyond the clamp, and for each dropped modality the RMS shift per dimension in
units of the clean demo latents' standard deviation (1 = one σ along every principal direction).
"""
import sys, torch
from zoo.models.registry import load_model
from zoo.rl.transforms import freeze
from zoo.rl.sac import StateWhitening
from zoo.rl.evaluate import load_policy
from zoo.datamodules.contract import DROPPABLE
torch.set_num_threads(1)
rep, pol = sys.argv[1], sys.argv[2]
m = freeze(load_model(rep))
actor, payload = load_policy(pol)
norm = next(x for x in actor.modules() if isinstance(x, StateWhitening))
from zoo.rl.sac import encode_raw, read_split_episodes, data_settings
d, fr, seed = data_settings(m, "data/default")
zs, zd = [], []
for ep in read_split_episodes(d, ("train",), fr, seed, ("rgb", "depth", "force", "proprio")):
    z, z_drop = encode_raw(m, ep, "normal", 64, with_drops=True)
    zs.append(z); zd.append(z_drop)
z = torch.cat(zs); zdrop = torch.cat(zd)
raw = (z - norm.mean) @ norm.transform
print(f"{pol}: clean whitened |y|/sqrt(D) {raw.norm(dim=1).mean() / 128**.5:.2f}, share |y|>clip {(raw.abs() > norm.clip).float().mean():.4f}")
for i, mod in enumerate(DROPPABLE):
    if mod not in m.net.detectable: continue
    y = (zdrop[:, i] - norm.mean) @ norm.transform
    dy = (y - raw)
    print(f"  z'(-{mod}): shift |Δy|/sqrt(D) {dy.norm(dim=1).mean() / 128**.5:.2f} (σ units), share |y|>clip {(y.abs() > norm.clip).float().mean():.4f}, raw |Δz| {(zdrop[:, i] - z).norm(dim=1).mean():.3f}")
