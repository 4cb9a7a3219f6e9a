"""Config checks run before any work starts: each bad value is one :class:`~zoo.errors.ConfigError`
line naming the key (the CLIs print ``error: …`` and exit 2).

* :func:`check_int` / :func:`check_seed` — integers with a lower bound (``seed=abc``,
  ``data.num_workers=-1``, ``data.batch_size=-4``, collect ``seed=-1``; home:
  :mod:`zoo.config_values`, which the data layer imports);
* :func:`check_fit_config` — ``zoo.fit``: seed, data values, the SS CCM detector checkpoint;
* :func:`check_rl_train_config` / :func:`check_rl_evaluate_config` — ``zoo.rl.train`` /
  ``zoo.rl.evaluate``: frame and trial counts, seeds, a resumable or evaluable policy checkpoint;
* :func:`check_policy_checkpoint` — a ``zoo.rl.train`` ``last.pt`` (not a foreign file).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from omegaconf import OmegaConf

from zoo.config_values import check_int, check_seed  # re-exported; home: zoo/config_values.py
from zoo.datamodules.checks import check_mode
from zoo.errors import ConfigError
from zoo.models.registry import load_model
from zoo.rl import sac_device, state_norm_kind, update_precision
from zoo.rl.policy import CHECKPOINT, existing_policy_checkpoint

#: Keys a ``zoo.rl.train`` checkpoint (``checkpoints/last.pt``: :data:`zoo.rl.policy.CHECKPOINT`) holds.
POLICY_KEYS = ("config", "representation", "loss", "actor", "optim", "state")
#: what a policy needs to act (evaluation): a distilled policy (zoo.rl.distill) has no SAC loss/optimiser
ACTING_KEYS = ("config", "representation", "actor", "state")


def _get(cfg, dotted: str, default=None):
    node = cfg
    for part in dotted.split("."):
        if node is None:
            return default
        try:
            node = node.get(part, None) if hasattr(node, "get") else getattr(node, part, None)
        except Exception:  # noqa: BLE001  an unresolvable interpolation is checked where it is used
            return default
    return default if node is None else node


def check_data_config(data, prefix: str = "data") -> None:
    """The DataModule's integer values, before anything is read (the DataModule checks again)."""
    if data is None:
        return
    for key, lo in (("batch_size", 1), ("num_workers", 0), ("split_seed", 0)):
        value = _get(data, key)
        if value is not None:
            check_int(value, f"{prefix}.{key}", minimum=lo)
    check_mode(_get(data, "bad_data"))
    d = _get(data, "dir")
    if d not in (None, "") and Path(str(d)).expanduser().exists() and not Path(str(d)).expanduser().is_dir():
        raise ConfigError(f"{prefix}.dir={d} is a file, not a directory: give the folder holding the *.h5 files")


def check_fit_config(cfg) -> None:
    """``zoo.fit``'s composed config, before the DataModule or the model is built."""
    check_seed(_get(cfg, "seed"), "seed")
    check_data_config(_get(cfg, "data"))
    model = _get(cfg, "model") or {}
    thresholds = _get(cfg, "callbacks.thresholds")
    if model.get("reconstruction", True) is False and thresholds is not None:
        det = model.get("detector_checkpoint")
        name = model.get("name", "this model")
        if det in (None, "", "???"):
            raise ConfigError(
                f"model={name} has no reconstruction decoders: set model.detector_checkpoint=<recon_ccm run>/"
                "checkpoints/last.ckpt (its thresholds detect corruption), or callbacks.thresholds=null to skip detection"
            )
        detector = load_model(det)  # a one-line CheckpointError when it is not a zoo checkpoint
        if not getattr(detector.net, "has_reconstruction", True):
            raise ConfigError(f"model.detector_checkpoint={det} is a {detector.model_name} checkpoint without "
                              "reconstruction decoders: give a recon_ccm (or ccm) checkpoint")


def check_policy_checkpoint(path, resumable: bool = True) -> dict:
    """The payload of a ``zoo.rl.train`` checkpoint, or a one-line :class:`ConfigError` for a
    foreign or unreadable file (tensors are memory-mapped, so this is cheap). ``resumable``: it must
    also hold the SAC loss and optimisers (resuming training); False: enough to act (evaluation)."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    except Exception:  # noqa: BLE001  not a zip checkpoint: try the plain loader
        try:
            payload = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as err:  # noqa: BLE001
            raise ConfigError(f"{path}: not a readable zoo.rl.train checkpoint ({type(err).__name__})") from None
    missing = [k for k in (POLICY_KEYS if resumable else ACTING_KEYS) if not isinstance(payload, Mapping) or k not in payload]
    if missing:
        raise ConfigError(f"{path}: not a zoo.rl.train checkpoint (no {', '.join(missing)}); move it away or "
                          "give another run")
    if not isinstance(payload["config"], Mapping) or "rl" not in payload["config"]:
        raise ConfigError(f"{path}: not a zoo.rl.train checkpoint (its config has no rl settings)")
    return payload


def _check_rl_values(rl, keys: Mapping[str, int]) -> None:
    for key, lo in keys.items():
        value = _get(rl, key)
        if value is not None:
            check_int(value, f"rl.{key}", minimum=lo)


def check_rl_train_config(cfg) -> None:
    """``zoo.rl.train``'s config, before the representation is loaded or an env is built."""
    check_seed(_get(cfg, "seed"), "seed")
    rl = _get(cfg, "rl") or {}
    _check_rl_values(rl, {"total_frames": 1, "frames_per_batch": 1, "batch_size": 1, "buffer_size": 1,
                          "num_envs": 1, "eval_every": 0, "eval_episodes": 0, "checkpoint_every": 1,
                          "init_random_frames": 0, "val_seed": 0})
    check_eval_stochastic(rl)
    decay = 0.0 if rl.get("actor_ema") is None else rl.get("actor_ema")
    if isinstance(decay, bool) or not isinstance(decay, int | float) or not 0.0 <= float(decay) < 1.0:
        raise ConfigError(f"rl.actor_ema must be a decay in [0, 1) (0: off), got {decay!r}")
    if not isinstance(rl.get("keep_best", False), bool):
        raise ConfigError(f"rl.keep_best must be true or false, got {rl.get('keep_best')!r}")
    state_norm_kind(rl)
    update_precision(rl)
    sac_device(rl)
    if rl.get("demos") and rl.get("data_dir") not in (None, ""):
        check_data_config({"dir": rl.get("data_dir")}, prefix="rl.data")
    out = _get(cfg, "out_dir")
    if out and _get(cfg, "resume", True):
        ckpt = Path(str(out)) / CHECKPOINT
        if ckpt.is_file():
            check_policy_checkpoint(ckpt)


def check_eval_stochastic(rl) -> None:
    """``rl.eval_stochastic``: true, false or null (see configs/rl/cpu.yaml)."""
    if rl.get("eval_stochastic") not in (None, True, False):
        raise ConfigError(f"rl.eval_stochastic must be true, false or null, got {rl.get('eval_stochastic')!r}")


def check_rl_evaluate_config(cfg) -> None:
    """``zoo.rl.evaluate``'s config, before any policy is loaded or rolled out."""
    rl = _get(cfg, "rl") or {}
    check_eval_stochastic(rl)
    _check_rl_values(rl, {"eval_trials": 1, "eval_seed": 0, "eval_batch": 1, "eval_workers": 1})
    policies = _get(cfg, "policies")
    if policies is None or policies == "???":
        raise ConfigError("policies is not set: give zoo.rl.train run directories, e.g. policies=[runs/rl/ccm-s0]")
    if isinstance(policies, str):
        policies = [policies]
    if not len(policies):
        raise ConfigError("policies is empty: give at least one zoo.rl.train run directory")
    for p in policies:
        check_policy_checkpoint(existing_policy_checkpoint(p), resumable=False)


def absolute_paths(cfg, keys) -> None:
    """Make the (dotted) path ``keys`` of ``cfg`` absolute in place, so a run's saved config names its
    data and checkpoints however the folder it is read from."""
    for key in keys:
        value = _get(cfg, key)
        if value in (None, "", "???"):
            continue
        path = Path(str(value)).expanduser()
        if not path.is_absolute():
            OmegaConf.update(cfg, key, str(path.resolve()), merge=False)
