"""Correct in the loop: SAC (TorchRL) on the frozen zoo representation.

* :mod:`zoo.rl.env` — TorchRL ``EnvBase`` over the peg-insertion simulator (horizon → truncated,
  success → terminated) and :func:`~zoo.rl.env.make_zoo_env` (the env a policy sees: 128-d state);
* :mod:`zoo.rl.transforms` — the frozen model as transforms (normalise → corrupt → encode;
  modes normal / compensated / uncompensated), reset observations included;
* :mod:`zoo.rl.sac` — ``make_env / make_agent / make_loss / make_optimizers / make_collector /
  make_replay_buffer`` and the dataset demos;
* :mod:`zoo.rl.train`, :mod:`zoo.rl.evaluate` — the Hydra CLIs (configs/rl_train.yaml,
  configs/rl_evaluate.yaml, profiles configs/rl/{cpu,paper}.yaml); :mod:`zoo.rl.probe` — linear probe.
"""

import torch

from zoo.errors import ConfigError

#: How the frozen model turns sensors into the policy's state (:mod:`zoo.rl.transforms`).
MODES = ("normal", "compensated", "uncompensated")
#: Evaluation also knows ``oracle``: the truly corrupted modality rejected (a perfect detector).
EVAL_MODES = (*MODES, "oracle")
#: ``rl.state_norm``: how the SAC networks read the state — ``none`` (z as it is, the paper) or
#: ``whiten`` (:class:`zoo.rl.sac.StateWhitening`, beyond the paper).
STATE_NORMS = ("none", "whiten")
#: ``rl.precision``: the SAC loss forward in float32 (default) or under bf16 autocast
#: (:func:`zoo.rl.train.make_update`; bench/README.md measures both).
UPDATE_PRECISIONS = ("32-true", "bf16-mixed")
#: ``rl.device``: where the SAC networks, their updates and the replay buffer live (the environments
#: and the frozen representation stay on the CPU; :mod:`zoo.rl.train` moves states and actions).
SAC_DEVICE_TYPES = ("cpu", "cuda")

__all__ = ["EVAL_MODES", "MODES", "SAC_DEVICE_TYPES", "STATE_NORMS", "UPDATE_PRECISIONS", "sac_device",
           "state_norm_kind", "update_precision", "update_precision_warning"]


def state_norm_kind(rl) -> str:
    """``rl.state_norm`` of an ``rl`` config mapping (absent in policies trained before it existed:
    ``none``), one of :data:`STATE_NORMS`, else a one-line :class:`~zoo.errors.ConfigError`."""
    kind = str(rl.get("state_norm") or "none")
    if kind not in STATE_NORMS:
        raise ConfigError(f"rl.state_norm={kind!r}: valid choices are {', '.join(STATE_NORMS)}")
    return kind


def update_precision(rl) -> str:
    """``rl.precision`` of an ``rl`` config mapping (absent in policies trained before it existed:
    ``32-true``), one of :data:`UPDATE_PRECISIONS`, else a one-line :class:`~zoo.errors.ConfigError`."""
    precision = str(rl.get("precision") or "32-true")
    if precision not in UPDATE_PRECISIONS:
        raise ConfigError(f"rl.precision={precision!r}: valid choices are {', '.join(UPDATE_PRECISIONS)}")
    return precision


def sac_device(rl):
    """``rl.device`` of an ``rl`` config mapping as a ``torch.device``: ``cpu`` (the default, also for
    policies trained before it existed) or ``cuda`` / ``cuda:<index>`` on a machine whose torch sees that
    GPU; anything else is a one-line :class:`~zoo.errors.ConfigError` before anything is built."""
    name = str(rl.get("device") or "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        device = None
    if device is None or device.type not in SAC_DEVICE_TYPES:
        raise ConfigError(f"rl.device={name!r}: valid choices are cpu, cuda, cuda:<index>")
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ConfigError(f"rl.device={name}: torch {torch.__version__} sees no CUDA device on this machine "
                              "(use rl.device=cpu)")
        if device.index is not None and device.index >= count:
            raise ConfigError(f"rl.device={name}: this machine has {count} CUDA device(s), indices 0-{count - 1}")
    return device


def update_precision_warning(precision: str, bf16_flags: tuple[str, ...]) -> str | None:
    """What to warn about ``rl.precision`` on a CPU with these bf16 flags
    (:func:`zoo.provenance.cpu_bf16_flags`): bf16 autocast without bf16 units runs, emulated and
    slower than float32; None when there is nothing to say."""
    if precision == "bf16-mixed" and not bf16_flags:
        return ("rl.precision=bf16-mixed on a CPU without bf16 units (no avx512_bf16/amx_bf16): it ran 0.10x the "
                "float32 updates/s on one such CPU (bench/README.md)")
    return None
