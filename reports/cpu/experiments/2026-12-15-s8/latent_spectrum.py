"""Spectrum of a representation's latent on its demo states, and how much of the expert's action a
linear read-out of the top-k principal components explains (R² per action dimension).

    cd <repro worktree> && .venv/bin/python latent_spectrum.py ccm recon_ccm mfm …

Labels are fits under runs/reproduce/cpu_ccm_s5/models/<label>; data: data/default (train split,
expert steps: the SAC demo buffer's 3091 states).
"""
import sys, torch, numpy as np
from zoo.models.registry import load_model
from zoo.rl.transforms import freeze
from zoo.rl.sac import load_demos
torch.set_num_threads(1)
for name in sys.argv[1:]:
    m = freeze(load_model(f"runs/reproduce/cpu_ccm_s5/models/{name}/checkpoints/last.ckpt"))
    td = load_demos(m, data_dir="data/default", progress=False)
    z = td["state"].double()
    ev, V = torch.linalg.eigh(torch.cov(z.T)); ev = ev.flip(0); V = V.flip(1)
    print(name, "eig/eig0:", " ".join(f"{x:.1e}" for x in (ev/ev[0])[[0,1,2,3,5,10,20,40,80,127]].tolist()))
    a = td["action"].double()
    # how much of action variance in top-k PCs (linear)
    P = (z - z.mean(0)) @ V
    for k in (1,3,10,30,128):
        X = torch.cat([P[:, :k], torch.ones(len(z),1,dtype=z.dtype)],1)
        w = torch.linalg.lstsq(X, a).solution
        r2 = 1 - ((X@w-a)**2).sum(0)/((a-a.mean(0))**2).sum(0)
        print("  k",k,"R2 action", r2.numpy().round(3))
