"""How much of the next end-effector position the ee head explains, read from the posterior mean
(section 2).

    .venv/bin/python reports/cpu/experiments/2026-12-15-s7/ee_head_check.py RUN [RUN …]

First 8 validation batches of data/default (the run's normalisation): the head's MSE on z-scored
ee_next, the target variance, and the MSE of the current position used as the prediction.
"""

import sys

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from zoo.evaluation.metrics import load_run

torch.set_num_threads(1)
with initialize_config_dir(config_dir=str(__import__("pathlib").Path("configs").resolve()), version_base=None):
    cfg = compose("evaluate", overrides=["data.dir=data/default"])
datamodule = instantiate(cfg.data, _convert_="all")
datamodule.prepare_data()
datamodule.setup("fit")
for run in sys.argv[1:]:
    model = load_run(run).eval()
    datamodule.normalizer.load_state_dict(model.normalizer.state_dict())
    pred, target, current = [], [], []
    with torch.no_grad():
        for i, batch in enumerate(datamodule.val_dataloader()):
            if i >= 8:
                break
            experts = model.net.encode_experts(batch, keep_skips=True)
            out = model.net.heads(model.net.posterior(experts).mean, batch["action"], experts.rgb_skips)
            pred.append(out["ee_next"])
            target.append(batch["ee_next"])
            current.append(batch["proprio"][:, :3])
    pred, target, current = torch.cat(pred), torch.cat(target), torch.cat(current)
    var = float(target.var(dim=0).mean())
    mse = float(((pred - target) ** 2).mean())
    print(f"{run}: head MSE {mse:.4f} (explains {1 - mse / var:.0%}), target variance {var:.4f}, "
          f"current position as the prediction {float(((current - target) ** 2).mean()):.4f} "
          f"(explains {1 - float(((current - target) ** 2).mean()) / var:.0%})")
