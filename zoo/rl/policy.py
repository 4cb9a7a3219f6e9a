"""Which representation a policy was trained on, and the refusal to run it on another; where a
policy's checkpoint lives in its run directory (:data:`CHECKPOINT`, :data:`BEST_CHECKPOINT`,
:func:`policy_checkpoint`).

A SAC policy reads the 128-d latent of one frozen representation; the same actor on another
model's latent is a silent wrong answer. ``zoo.rl.train`` stores :func:`representation_id` in
every policy checkpoint; :func:`check_representation` compares it with the model a policy is
about to be run on and refuses a mismatch in one line naming both.

The identity is the model name, the latent size and a SHA-256 over everything that determines
z: the torch model's weights and the sensor normalisation statistics (not the detection
thresholds, so a threshold refit keeps the policies trained on that representation valid).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from zoo.errors import ConfigError

__all__ = ["CHECKPOINT", "BEST_CHECKPOINT", "policy_checkpoint", "existing_policy_checkpoint", "representation_id", "check_representation",
           "RepresentationMismatchError"]

#: A ``zoo.rl.train`` run's checkpoint, relative to its run directory (``OUT``).
CHECKPOINT = Path("checkpoints") / "last.pt"
#: With ``rl.keep_best``: the actor of the training-time evaluation with the highest validation success
#: (validation episodes ``rl.val_seed + i``, never the test episodes of ``zoo.rl.evaluate``).
BEST_CHECKPOINT = Path("checkpoints") / "best.pt"


def policy_checkpoint(run) -> Path:
    """The checkpoint a policy is *acted* from: ``run`` itself when it is a file, else the run
    directory's :data:`BEST_CHECKPOINT` when its training kept one (``rl.keep_best``), else its
    :data:`CHECKPOINT`. (Resuming training always reads :data:`CHECKPOINT`.)"""
    p = Path(str(run))
    if p.is_file() or p.suffix == ".pt":  # a checkpoint file, present or not (the caller says it is missing)
        return p
    return p / BEST_CHECKPOINT if (p / BEST_CHECKPOINT).is_file() else p / CHECKPOINT


def existing_policy_checkpoint(run) -> Path:
    """:func:`policy_checkpoint`, or a one-line :class:`~zoo.errors.ConfigError` naming what is missing."""
    path = policy_checkpoint(run)
    if not path.is_file():
        what = f"no {CHECKPOINT}" if path == Path(str(run)) / CHECKPOINT else f"{path} does not exist"
        raise ConfigError(f"policy {run}: {what} (train it with python -m zoo.rl.train)")
    return path


class RepresentationMismatchError(ConfigError):
    """A policy is asked to act on a representation it was not trained on."""


def _digest(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for key in sorted(tensors):
        t = tensors[key].detach().cpu()
        h.update(key.encode())
        h.update(str(t.dtype).encode())
        h.update(t.float().numpy().tobytes())  # C order whatever the memory format (channels-last convs)
    return h.hexdigest()


def representation_id(model) -> dict:
    """{"model": name, "latent_dim": D, "weights_sha256": …} of a loaded zoo model."""
    tensors = {f"net.{k}": v for k, v in model.net.state_dict().items()}
    tensors.update({f"normalizer.{k}": v for k, v in model.normalizer.state_dict().items()})
    return {"model": model.model_name, "latent_dim": int(model.net.latent_dim), "weights_sha256": _digest(tensors)}


def check_representation(payload: dict, model, policy: str, representation: str) -> None:
    """Refuse (:class:`RepresentationMismatchError`) when the policy checkpoint ``payload`` was
    trained on another representation than ``model`` (loaded from ``representation``)."""
    want = payload.get("representation_id")
    have = representation_id(model)
    if want is None:
        raise RepresentationMismatchError(
            f"policy {policy} records no representation identity (trained before identities were stored): "
            f"retrain it on {representation}")
    diff = [k for k in ("model", "latent_dim", "weights_sha256") if want.get(k) != have[k]]
    if diff:
        shown = ", ".join(f"{k} {str(want.get(k))[:12]} vs {str(have[k])[:12]}" for k in diff)
        raise RepresentationMismatchError(
            f"policy {policy} was trained on {payload.get('representation')} ({want.get('model')}), not on "
            f"{representation} ({have['model']}): {shown}")
