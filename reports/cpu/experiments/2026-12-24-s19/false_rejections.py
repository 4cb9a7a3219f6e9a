"""Session 19: where do the clean false rejections of `consistency_texture` come from?

For a refit checkpoint (default: the reproduction's conformal one), every clean frame of the validation
and test splits is scored term by term (the standardised log-features the score takes the max of); the
script prints, per modality, the share of clean frames above the checkpoint's threshold, which term is
the max on those frames, and how they spread over episodes.

    .venv/bin/python reports/cpu/experiments/2026-12-24-s19/false_rejections.py RUN_DIR [data_dir]
"""
import sys
from collections import Counter

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from zoo.models.registry import load_model

run, data_dir = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "data/default")
torch.set_num_threads(1)
model = load_model(f"{run}/checkpoints/last.ckpt").eval()
fitter = model.detector.thresholds
with initialize_config_dir(config_dir=f"{__import__('os').getcwd()}/configs", version_base=None):
    cfg = compose("evaluate", overrides=["runs=[x]", f"data.dir={data_dir}"])
dm = instantiate(cfg.data, _convert_="all")
dm.prepare_data()
dm.setup("test")
dm.normalizer.load_state_dict(model.normalizer.state_dict())
print("score", fitter.score_name, "mode", fitter.mode, "alpha", fitter.alpha, "split", fitter.split)
print("thresholds", {m: float(fitter.threshold(m).flatten()[0]) for m in fitter.modalities})


def terms(batch):
    return fitter.term_scores(model.detection_features(batch, fitter.features_needed(), local=fitter.local,
                                                       memory=fitter.memory))


for split in ("val", "test"):
    per = {m: [] for m in fitter.modalities}
    rej = []
    with torch.no_grad():
        for batch in getattr(dm, f"{split}_dataloader")():
            t = terms(batch)
            for m in per:
                per[m].append(t[m])
            rej.append(model.detect(batch).rejected)
    ep = torch.as_tensor(dm.datasets[split].table.episode).long()
    rej = torch.cat(rej)
    print(f"\n== {split}: {len(rej)} clean frames, {len(set(ep.tolist()))} episodes; any rejected {float((rej >= 0).float().mean()):.4f}")
    for m in fitter.modalities:
        s = torch.cat(per[m])
        thr = float(fitter.threshold(m).flatten()[0])
        mx = s.max(1).values
        over = mx > thr
        names = [f for f, _ in fitter.recipe.terms[m]]
        which = Counter(names[i] for i in s.argmax(1)[over].tolist())
        eps = Counter(ep[over].tolist())
        qs = torch.quantile(mx[torch.isfinite(mx)], torch.tensor([0.5, 0.99, 0.999])).tolist()
        print(f"{m}: over threshold {float(over.float().mean()):.4f} ({int(over.sum())}); max term {dict(which)}; "
              f"episodes {dict(eps)}; score q50/q99/q99.9 {qs[0]:.2f}/{qs[1]:.2f}/{qs[2]:.2f} thr {thr:.2f}")
        for i, n in enumerate(names):
            print(f"   term {n}: share over threshold {float((s[:, i] > thr).float().mean()):.4f}, q99 {float(torch.quantile(s[:, i], 0.99)):.2f}")
