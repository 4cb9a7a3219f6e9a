"""RL-test helpers: a fresh (untrained) CCM with normalisation statistics and, optionally, thresholds."""

from __future__ import annotations

import torch

from zoo.datamodules.contract import DROPPABLE

STATS = {
    "rgb_min": [0.0] * 3, "rgb_max": [255.0] * 3, "depth_min": [0.15], "depth_max": [0.75],
    "force_lo": [-20.0, -20.0, -20.0, -2.0, -2.0, -2.0], "force_hi": [20.0, 20.0, 20.0, 2.0, 2.0, 2.0],
    "proprio_mean": [0.0, 0.0, 1.0, 0.0, 0.0, 0.0], "proprio_std": [0.1, 0.1, 0.1, 0.05, 0.05, 0.05],
}


def fresh_model(thresholds: str | None = None):
    """Untrained CCM (plumbing only). ``thresholds``: None (unfitted), ``"loose"`` (nothing fires on
    clean-ish inputs) or ``"tight"`` (every modality fires: a corrupted one is rejected by z-score)."""
    from zoo.models.registry import build_model

    torch.manual_seed(0)
    model = build_model("ccm")
    model.normalizer.set_stats(STATS)
    model.robot_mask.zero_()
    model.robot_mask[:, 40:100, 30:100] = True
    if thresholds is not None:
        g = torch.Generator().manual_seed(0)
        errs = {"rgb": torch.rand(64, generator=g), "depth": torch.rand(64, generator=g),
                "force": torch.rand(64, 3, generator=g)}
        scale = 1e6 if thresholds == "loose" else 1e-9
        model.thresholds.fit_quantile({m: errs[m] * scale for m in DROPPABLE}, q=0.99)
        model.thresholds.fit_train_stats(errs)
    return model.eval()


def fit_thresholds(model, fire=()):
    """Thresholds so that the modalities in ``fire`` are flagged on any input and the others never."""
    from zoo.datamodules.contract import DROPPABLE

    errs = {"rgb": torch.ones(8), "depth": torch.ones(8), "force": torch.ones(8, 3)}
    clean = {m: errs[m] * (1e-12 if m in fire else 1e12) for m in DROPPABLE}
    model.thresholds.fit_quantile(clean, q=0.5)
    model.thresholds.fit_train_stats(errs)
    return model


def save_checkpoint(model, path):
    """A checkpoint ``zoo.load_model`` reads (hyper-parameters + state dict)."""
    torch.save({"hyper_parameters": dict(model.hparams), "state_dict": model.state_dict()}, path)
    return path


#: a small SAC config whose episodes last 5 steps (the policies of :func:`saved_policy`)
SMALL_RL = {"hidden": 32, "layers": 2, "critic_layer_norm": True, "gamma": 0.99, "tau": 0.005, "alpha_init": 0.2,
            "env": {"horizon": 5}}


def saved_policy(tmp_path):
    """A representation trained on a synthetic dataset (thresholds fitted) and an untrained policy on it."""
    from tests.conftest import write_synthetic_dataset
    from zoo.rl.policy import representation_id
    from zoo.rl.train import CHECKPOINT, _save, build_agent

    data = write_synthetic_dataset(tmp_path / "data" / "syn", episodes=10).parent
    model = fresh_model("loose")
    model.hparams["config"] = {"data": {"dir": str(data), "split_fractions": [0.6, 0.2, 0.2], "split_seed": 0}}
    (tmp_path / "rep" / "checkpoints").mkdir(parents=True)
    rep = save_checkpoint(model, tmp_path / "rep" / "checkpoints" / "last.ckpt")
    torch.manual_seed(1)
    actor, *_ = build_agent(SMALL_RL)
    with torch.no_grad():  # a policy whose action depends strongly on z, so that z′ moves it
        actor.module[0].module[0][0].weight.mul_(8.0)
    payload = {"config": {"rl": SMALL_RL, "seed": 0}, "representation": str(rep), "actor": actor.state_dict(),
               "representation_id": representation_id(model), "state": {"frames": 0}}
    _save(tmp_path / "policy" / CHECKPOINT, payload)
    return tmp_path / "policy"
