"""Stop training at the first non-finite loss or gradient, before the optimiser step.

:class:`FiniteGuard` (``callbacks.finite_guard`` in ``configs/callbacks/default.yaml``) checks the
loss before every backward pass and every gradient before every optimiser step. The first NaN/Inf
raises :class:`NonFiniteTrainingError` — one line naming the step and the loss term(s) (or the
parameter whose gradient broke) — so the weights are never updated with it and no checkpoint holding
non-finite weights is written (``ModelCheckpoint`` saves after the step). Under fp16 mixed precision
the gradient scaler owns non-finite gradients (it skips those steps), so only the loss is checked.
"""

from __future__ import annotations

import math

import torch
from lightning.pytorch.callbacks import Callback

from zoo.errors import ZooError


class NonFiniteTrainingError(ZooError):
    """A training loss or gradient became NaN/Inf."""


def _fmt(value: float) -> str:
    return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else f"{value:.4g}"


def logged_step_terms(trainer, prefix: str = "train/") -> dict[str, float]:
    """The loss terms the module logged in the current training step (``train/<term>``)."""
    out: dict[str, float] = {}
    results = getattr(trainer, "_results", None)
    if results is not None:
        for key, metric in results.items():
            fx, _, name = key.partition(".")
            value = getattr(metric, "_forward_cache", None)
            if fx == "training_step" and name.startswith(prefix) and isinstance(value, torch.Tensor) \
                    and value.numel() == 1:
                out[name[len(prefix):]] = float(value)
    if not out:  # fall back to what the loggers last received
        for key, value in trainer.callback_metrics.items():
            if key.startswith(prefix) and torch.as_tensor(value).numel() == 1:
                out[key[len(prefix):]] = float(value)
    return out


class FiniteGuard(Callback):
    """Raise :class:`NonFiniteTrainingError` at the first non-finite training loss or gradient."""

    def __init__(self, check_gradients: bool = True) -> None:
        self.check_gradients = bool(check_gradients)

    @staticmethod
    def _where(trainer) -> str:
        return f"step {trainer.global_step} (epoch {trainer.current_epoch})"

    def on_before_backward(self, trainer, pl_module, loss: torch.Tensor) -> None:
        if bool(torch.isfinite(loss.detach()).all()):
            return
        terms = logged_step_terms(trainer)
        bad = {k: v for k, v in terms.items() if k != "loss" and not math.isfinite(v)}
        named = ", ".join(f"{k}={_fmt(v)}" for k, v in bad.items()) if bad else \
            "every logged term is finite (their weighted sum is not)"
        raise NonFiniteTrainingError(
            f"training stopped at {self._where(trainer)}: the loss is {_fmt(float(loss.detach().float().mean()))}, "
            f"non-finite loss term(s): {named}; the weights were not updated and no checkpoint of this step was "
            "written (check the data, data.bad_data, or lower the learning rate)"
        )

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        if not self.check_gradients or getattr(trainer.precision_plugin, "scaler", None) is not None:
            return
        named = [(n, p.grad) for n, p in pl_module.named_parameters() if p.grad is not None]
        if not named:
            return
        finite = torch.stack([torch.isfinite(g).all() for _, g in named])
        if bool(finite.all()):
            return
        broken = [n for (n, _), ok in zip(named, finite.tolist(), strict=True) if not ok]
        first = dict(named)[broken[0]]
        terms = logged_step_terms(trainer)
        loss = ", ".join(f"{k}={_fmt(v)}" for k, v in terms.items()) or "not logged"
        raise NonFiniteTrainingError(
            f"training stopped at {self._where(trainer)}: non-finite gradient of {broken[0]} "
            f"({int((~torch.isfinite(first)).sum())} values; {len(broken)} parameter(s) in all) with loss terms "
            f"{loss}; the weights were not updated and no checkpoint of this step was written"
        )
