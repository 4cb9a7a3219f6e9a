"""Offline: what of z − z′(−force) does the ridge correction miss, and can a nonlinear map of the
remaining experts + raw proprio recover it? Contact vs free-space frames, test split."""
import sys, math, torch, numpy as np
from torch import nn
import zoo
from zoo.datamodules.episodes import index_episodes, split_episodes
from zoo.datamodules.checks import read_checked_episodes
from zoo.models.correction import correction_features, ridge_fit, ridge_predict
from zoo.fidelity import near_hole
torch.manual_seed(0)
ckpt = sys.argv[1]
m = zoo.load_model(ckpt); m.eval()
splits = split_episodes(index_episodes("data/default"), [0.6, 0.2, 0.2], 0)
KEYS = ("rgb", "depth", "force", "proprio")
@torch.no_grad()
def run(refs):
    out = {k: [] for k in ("z", "zp", "zc", "x", "prop", "contact", "y")}
    for ep in read_checked_episodes(refs, (*KEYS, "peg_to_hole", "contact"), "refuse", label="x"):
        for i in range(0, len(ep["proprio"]), 128):
            raw = {k: torch.as_tensor(np.asarray(ep[k][i:i+128])) for k in KEYS}
            b = m.normalize(raw)
            e = m.encode_experts(b)
            z = m.fuse(e); zp = m.fuse(e, drop=("force",)); zc = m.correct(e, "force")
            x, _ = correction_features(e, zp, "force", m.net.modalities)
            out["z"].append(z); out["zp"].append(zp); out["zc"].append(zc); out["x"].append(x.float())
            out["prop"].append(b["proprio"]); out["contact"].append(torch.as_tensor(np.asarray(ep["contact"][i:i+128])).float().reshape(-1))
            out["y"].append(torch.as_tensor(np.asarray(ep["peg_to_hole"][i:i+128])))
    return {k: torch.cat(v) for k, v in out.items()}
tr, te = run(splits["train"]), run(splits["test"])
lat = tr["y"][:, :2].double() * 1000
scale = float(ridge_fit(lat, tr["z"].double(), 1e-6)[:2].norm() / math.sqrt(2))
print("scale", scale, "train", len(tr["z"]), "test", len(te["z"]), "test contact share", te["contact"].mean().item())
def report(name, zhat, d=te):
    err = (zhat - d["z"]).norm(dim=1) / scale
    c = d["contact"] > 0.5; nh = near_hole(d["y"])
    print(f"{name:28s} all {err.mean():.2f}  contact {err[c].mean():.2f}  free {err[~c].mean():.2f}  near-hole {err[nh].mean():.2f}")
report("plain z'(-force)", te["zp"]); report("ridge corrected", te["zc"])
# contact probe on clean z (logistic), read on each z'
zm, zs = tr["z"].mean(0), tr["z"].std(0).clamp_min(1e-6)
probe = nn.Linear(128, 1); opt = torch.optim.LBFGS(probe.parameters(), max_iter=200)
def closure():
    opt.zero_grad(); l = nn.functional.binary_cross_entropy_with_logits(probe((tr["z"]-zm)/zs).squeeze(1), tr["contact"]) + 1e-3*probe.weight.square().sum(); l.backward(); return l
opt.step(closure)
@torch.no_grad()
def cacc(z, d=te):
    p = probe((z-zm)/zs).squeeze(1) > 0; c = d["contact"] > 0.5
    return f"acc {(p==c).float().mean():.3f} contact-recall {p[c].float().mean():.3f} free-false {p[~c].float().mean():.3f}"
print("contact probe clean z    ", cacc(te["z"])); print("contact probe plain z'   ", cacc(te["zp"])); print("contact probe ridge z'   ", cacc(te["zc"]))
# nonlinear: MLP on [standardised correction features, proprio] -> z - z'
def feats(d, mu=None, sd=None):
    f = d["x"] if NOPROP else torch.cat([d["x"], d["prop"]], 1)
    return f
NOPROP=True
ftr, fte = feats(tr), feats(te)
mu, sd = ftr.mean(0), ftr.std(0).clamp_min(1e-6)
ytr = (tr["z"] - tr["zp"]); ysd = ytr.std(0).clamp_min(1e-8); ymu = ytr.mean(0)
NOPROP=True
ftr, fte = feats(tr), feats(te); mu, sd = ftr.mean(0), ftr.std(0).clamp_min(1e-6)
for hidden, wd in ((256, 1e-4), (128, 1e-4)):
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(ftr.shape[1], hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, 128))
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=wd)
    X, Y = (ftr-mu)/sd, (ytr-ymu)/ysd
    for step in range(3000):
        idx = torch.randint(0, len(X), (256,))
        l = (net(X[idx]) - Y[idx]).square().mean(); opt.zero_grad(); l.backward(); opt.step()
    with torch.no_grad():
        zh = te["zp"] + net((fte-mu)/sd)*ysd + ymu
        zh_tr = tr["zp"] + net(X)*ysd + ymu
    report(f"MLP h{hidden} wd{wd}", zh); report(f"  (train) MLP", zh_tr, tr)
    print("contact probe MLP z'     ", cacc(zh))
