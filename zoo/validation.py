"""Config checks run before any work starts: each bad value is one :class:`~zoo.errors.ConfigError`
line naming the key (the CLIs print ``error: …`` and exit 2).

* :func:`check_int` / :func:`check_seed` — integers with a lower bound (``seed=abc``,
  ``data.num_workers=-1``, ``data.batch_size=-4``, collect ``seed=-1``);
* :func:`check_fit_config` — ``zoo.fit``: seed, data values, the SS CCM detector checkpoint;
* :func:`check_rl_train_config` / :func:`check_rl_evaluate_config` — ``zoo.rl.train`` /
  ``zoo.rl.evaluate``: frame and trial counts, seeds, a resumable or evaluable policy checkpoint;
* :func:`check_policy_checkpoint` — a ``zoo.rl.train`` ``last.pt`` (not a foreign file).
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from pathlib import Path

from zoo.errors import ConfigError

#: Keys a ``zoo.rl.train`` checkpoint (``checkpoints/last.pt``) holds.
POLICY_KEYS = ("config", "representation", "loss", "actor", "optim", "state")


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


def check_int(value, key: str, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int (an integral float counts), else a one-line :class:`ConfigError`."""
    bound = f" ≥ {minimum}" if minimum is not None else ""
    if maximum is not None:
        bound = f" in [{minimum}, {maximum}]" if minimum is not None else f" ≤ {maximum}"
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if isinstance(value, float) and value.is_integer():
        ok, value = True, int(value)
    if not ok:
        raise ConfigError(f"{key} must be an integer{bound}, got {value!r}")
    value = int(value)
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        raise ConfigError(f"{key} must be an integer{bound}, got {value!r}")
    return value


def check_seed(value, key: str = "seed") -> int:
    """A seed numpy and Lightning accept: an integer in [0, 2³² − 1]."""
    return check_int(value, key, minimum=0, maximum=2**32 - 1)


def check_data_config(data, prefix: str = "data") -> None:
    """The DataModule's integer values, before anything is read (the DataModule checks again)."""
    if data is None:
        return
    for key, lo in (("batch_size", 1), ("num_workers", 0), ("split_seed", 0)):
        value = _get(data, key)
        if value is not None:
            check_int(value, f"{prefix}.{key}", minimum=lo)
    from zoo.datamodules.checks import check_mode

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
        from zoo.models.registry import load_model

        detector = load_model(det)  # a one-line CheckpointError when it is not a zoo checkpoint
        if not getattr(detector.net, "has_reconstruction", True):
            raise ConfigError(f"model.detector_checkpoint={det} is a {detector.model_name} checkpoint without "
                              "reconstruction decoders: give a recon_ccm (or ccm) checkpoint")


def check_policy_checkpoint(path) -> dict:
    """The payload of a ``zoo.rl.train`` checkpoint, or a one-line :class:`ConfigError` for a
    foreign or unreadable file (tensors are memory-mapped, so this is cheap)."""
    import torch

    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    except Exception:  # noqa: BLE001  not a zip checkpoint: try the plain loader
        try:
            payload = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as err:  # noqa: BLE001
            raise ConfigError(f"{path}: not a readable zoo.rl.train checkpoint ({type(err).__name__})") from None
    missing = [k for k in POLICY_KEYS if not isinstance(payload, Mapping) or k not in payload]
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
                          "init_random_frames": 0})
    if rl.get("demos") and rl.get("data_dir") not in (None, ""):
        check_data_config({"dir": rl.get("data_dir")}, prefix="rl.data")
    out = _get(cfg, "out_dir")
    if out and _get(cfg, "resume", True):
        from zoo.rl.train import CHECKPOINT

        ckpt = Path(str(out)) / CHECKPOINT
        if ckpt.is_file():
            check_policy_checkpoint(ckpt)


def check_rl_evaluate_config(cfg) -> None:
    """``zoo.rl.evaluate``'s config, before any policy is loaded or rolled out."""
    rl = _get(cfg, "rl") or {}
    _check_rl_values(rl, {"eval_trials": 1, "eval_seed": 0})
    policies = _get(cfg, "policies")
    if policies is None or policies == "???":
        raise ConfigError("policies is not set: give zoo.rl.train run directories, e.g. policies=[runs/rl/ccm-s0]")
    if isinstance(policies, str):
        policies = [policies]
    if not len(policies):
        raise ConfigError("policies is empty: give at least one zoo.rl.train run directory")
    from zoo.rl.train import CHECKPOINT

    for p in policies:
        path = Path(str(p))
        path = path if path.is_file() else path / CHECKPOINT
        if not path.is_file():
            raise ConfigError(f"policy {p}: no {CHECKPOINT} (train it with python -m zoo.rl.train)")
        check_policy_checkpoint(path)


def absolute_paths(cfg, keys) -> None:
    """Make the (dotted) path ``keys`` of ``cfg`` absolute in place, so a run's saved config names its
    data and checkpoints however the folder it is read from."""
    from omegaconf import OmegaConf

    for key in keys:
        value = _get(cfg, key)
        if value in (None, "", "???"):
            continue
        path = Path(str(value)).expanduser()
        if not path.is_absolute():
            OmegaConf.update(cfg, key, str(path.resolve()), merge=False)
