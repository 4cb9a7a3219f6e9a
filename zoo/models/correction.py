"""The learned re-fusion correction: z′(−m) mapped back onto the clean latent (beyond the paper).

The paper corrects by re-fusion alone: the rejected expert is left out of the product, z′(−m).
A policy trained on clean z then reads z′ through what it learned on clean z, and z′ is not the
clean z of the same state. Measured on the CPU profile's CCM (reports/cpu/experiments/2026-12-15-s12):
a linear probe of the peg-to-hole offset fitted on clean z reads z′(−rgb) 4.8 mm off against
1.2 mm for z, while a probe refitted on z′ reads it at ~1.2 mm. The information is in z′; it is
misaligned.

:class:`RefusionCorrection` holds, per droppable modality m, an affine map fitted by ridge
regression on the clean training split:

    z_corrected = z′(−m) + [x_m, 1] · W_m,      x_m = (features_m − μ_m) / σ_m

``features_m`` (F_m,) = z′(−m) and the raw encoder outputs (``Experts.raw``: for CCM an expert's
mean and pre-softplus variance) of every remaining modality; the corrupted expert is never an
input. The target is the residual z − z′(−m), so a large λ shrinks the map to the paper's
re-fusion.

The map never extrapolates: a sample keeps the plain re-fusion where a remaining expert is
missing (a non-finite input) or where any feature lies outside the range [min, max] it had on the
clean training split (``low_m``, ``high_m``). Why: when detection rejects the wrong modality, the
corrupted expert is among the inputs, and a linear map fitted on clean inputs amplifies it. On
validation, with the image corrupted and depth rejected, the fixed probe read the corrected z 26 mm
off against 12 mm re-fused; with the range check 12.4 mm. The check passes 90% of clean
validation inputs (reports/cpu/experiments/2026-12-15-s12, gate_val.txt).

Unfitted (before :class:`CorrectionCallback` after ``zoo.fit`` or ``zoo.refit correction.fit=true``
has run, with ``callbacks.correction=null``, and in every checkpoint from before it),
:meth:`RefusionCorrection.apply` returns z′ unchanged. The buffers are sized when fitted (``(0,)``
before), so an unfitted model's checkpoint grows by nothing. A fitted CCM adds 3 × (900 × 128)
floats (1.4 MB).
"""

from __future__ import annotations

from collections.abc import Iterable

import lightning as L
import torch
from torch import nn

from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ZooError
from zoo.models.components.base import Experts

__all__ = ["MIN_SAMPLES", "CorrectionCallback", "RefusionCorrection", "ridge_fit", "ridge_predict",
           "correction_features"]


def ridge_fit(x: torch.Tensor, y: torch.Tensor, lam: float = 1e-3) -> torch.Tensor:
    """W ((D+1), K) minimising ‖[x 1] W − y‖² + lam ‖W‖² (bias unpenalised), float64."""
    x = torch.cat([x.double(), torch.ones(len(x), 1, dtype=torch.float64)], dim=1)
    reg = lam * torch.eye(x.shape[1], dtype=torch.float64)
    reg[-1, -1] = 0.0
    return torch.linalg.solve(x.T @ x + reg, x.T @ y.double())


def ridge_predict(w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """[x 1] W for the W of :func:`ridge_fit`, float64."""
    return torch.cat([x.double(), torch.ones(len(x), 1, dtype=torch.float64)], dim=1) @ w


def correction_features(experts: Experts, z_drop: torch.Tensor, dropped: str,
                        modalities: Iterable[str]) -> tuple[torch.Tensor, torch.Tensor]:
    """(features (B, F) float64, usable (B,) bool): z′(−dropped) and the raw outputs of every other
    modality's expert in ``modalities`` order; ``usable`` False where one of those is missing."""
    others = [o for o in modalities if o != dropped]
    parts = [z_drop] + [experts.raw[o] for o in others]
    usable = torch.stack([experts.present[o] for o in others], dim=1).all(dim=1)
    return torch.cat([p.double() for p in parts], dim=1), usable


#: the clean training range is widened by this many feature standard deviations on each side: enough for
#: the float noise of another batch composition (oneDNN's convolutions are not bitwise batch-invariant)
RANGE_SLACK = 1e-3

#: the fewest clean training samples a modality's map is fitted from (fewer: a one-line error)
MIN_SAMPLES = 32


class RefusionCorrection(nn.Module):
    """Per droppable modality m: ``mean_m``, ``std_m``, ``low_m``, ``high_m`` (F_m,) and ``weight_m``
    (F_m + 1, D) buffers (module docstring); ``(0,)``-sized until :meth:`fit`. ``lam`` (extra state):
    the ridge λ on the standardised features."""

    BUFFERS = ("mean", "std", "low", "high", "weight")

    def __init__(self, modalities: Iterable[str], droppable: Iterable[str] = DROPPABLE) -> None:
        super().__init__()
        self.modalities = tuple(modalities)
        self.droppable = tuple(m for m in droppable if m in self.modalities)
        self.lam: float | None = None
        for m in self.droppable:
            for prefix in self.BUFFERS:
                self.register_buffer(f"{prefix}_{m}", torch.zeros(0))

    def fitted(self, modality: str) -> bool:
        return modality in self.droppable and getattr(self, f"weight_{modality}").numel() > 0

    @property
    def any_fitted(self) -> bool:
        return any(self.fitted(m) for m in self.droppable)

    # --- use ----------------------------------------------------------------------------------
    def apply(self, experts: Experts, z_drop: torch.Tensor, dropped: str) -> torch.Tensor:
        """(B, D) z′(−dropped) corrected; unchanged where unfitted, a remaining expert is missing or a
        feature is outside its clean training range."""
        if not self.fitted(dropped):
            return z_drop
        x, usable = correction_features(experts, z_drop, dropped, self.modalities)
        mean, std, low, high, weight = (getattr(self, f"{p}_{dropped}").double() for p in self.BUFFERS)
        if x.shape[1] != len(mean):
            raise ZooError(f"refusion correction for {dropped}: {x.shape[1]} features, fitted on {len(mean)}")
        slack = RANGE_SLACK * std  # float noise of a batch-size-dependent encoder pass, not a margin
        usable = usable & ((x >= low - slack) & (x <= high + slack)).all(dim=1)
        delta = ridge_predict(weight, (x - mean) / std).to(z_drop.dtype)
        return torch.where(usable[:, None], z_drop + delta, z_drop)

    # --- fitting ------------------------------------------------------------------------------
    @torch.no_grad()
    def fit(self, passes: Iterable[tuple[Experts, torch.Tensor, dict[str, torch.Tensor]]], lam: float = 1.0,
            min_samples: int = MIN_SAMPLES) -> dict[str, int]:
        """Fit every droppable modality's map from clean encoder passes.

        ``passes``: ``(experts, z (B, D), {m: z′(−m) (B, D)})`` per batch; samples with every
        expert present and a finite z are used. Closed form from float64 sums (one pass, any
        number of batches). Returns {m: samples used}; fewer than ``min_samples`` is an error.
        """
        lam = float(lam)
        if not lam > 0:
            raise ZooError(f"refusion correction: lam must be > 0 (a ridge penalty), got {lam}")
        sums: dict[str, dict[str, torch.Tensor]] = {}
        for experts, z, z_drops in passes:
            for m in self.droppable:
                x, usable = correction_features(experts, z_drops[m], m, self.modalities)
                y = (z - z_drops[m]).double()
                keep = usable & torch.isfinite(x).all(dim=1) & torch.isfinite(y).all(dim=1)
                x, y = x[keep], y[keep]
                s = sums.setdefault(m, {"n": torch.zeros((), dtype=torch.float64)})
                for key, v in (("x", x.sum(0)), ("y", y.sum(0)), ("xx", x.T @ x), ("xy", x.T @ y)):
                    s[key] = s[key] + v if key in s else v
                if len(x):
                    s["low"] = torch.minimum(s["low"], x.min(0).values) if "low" in s else x.min(0).values
                    s["high"] = torch.maximum(s["high"], x.max(0).values) if "high" in s else x.max(0).values
                s["n"] = s["n"] + len(x)
        counts = {m: int(sums[m]["n"]) if m in sums else 0 for m in self.droppable}
        short = {m: n for m, n in counts.items() if n < min_samples}
        if short:
            raise ZooError(f"refusion correction: too few clean samples with every expert present to fit "
                           f"{short} (need ≥ {min_samples} each)")
        for m in self.droppable:
            s, n = sums[m], sums[m]["n"]
            mean_x, mean_y = s["x"] / n, s["y"] / n
            cov_xx = s["xx"] / n - torch.outer(mean_x, mean_x)
            cov_xy = s["xy"] / n - torch.outer(mean_x, mean_y)
            std = cov_xx.diagonal().clamp_min(0).sqrt().clamp_min(1e-6)
            # ridge on the standardised, centred features: the bias is then ȳ (unpenalised)
            corr = cov_xx / torch.outer(std, std)
            a = torch.linalg.solve(n * corr + lam * torch.eye(len(std), dtype=torch.float64), n * cov_xy / std[:, None])
            weight = torch.cat([a, mean_y[None]], dim=0)
            for prefix, value in (("mean", mean_x), ("std", std), ("low", s["low"]), ("high", s["high"]),
                                  ("weight", weight)):
                setattr(self, f"{prefix}_{m}", value.float().to(getattr(self, f"{prefix}_{m}").device))
        self.lam = lam
        return counts

    # --- checkpoints ----------------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        return {"lam": self.lam}

    def set_extra_state(self, state) -> None:
        lam = dict(state or {}).get("lam")
        self.lam = None if lam is None else float(lam)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        state_dict.setdefault(prefix + "_extra_state", {"lam": None})  # a checkpoint from before the correction
        for m in self.droppable:
            for p in self.BUFFERS:
                key = f"{prefix}{p}_{m}"
                stored = state_dict.setdefault(key, torch.zeros(0))
                setattr(self, f"{p}_{m}", torch.empty_like(stored, device=getattr(self, f"{p}_{m}").device))
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    def extra_repr(self) -> str:
        fitted = [m for m in self.droppable if self.fitted(m)]
        return f"fitted={fitted or 'none'}, lam={self.lam}"


class CorrectionCallback(L.Callback):
    """Fits ``pl_module.correction`` at the end of ``trainer.fit`` on the datamodule's clean training
    split, read in order (``strided_dataloader("train", 1)``: every sample once, not the weighted
    sampler's draws); ``metrics``: ``correction/samples_<m>``. zoo.fit re-saves the checkpoint after."""

    def __init__(self, lam: float = 1.0) -> None:
        super().__init__()
        self.lam = float(lam)
        if not self.lam > 0:
            raise ZooError(f"callbacks.correction.lam must be > 0 (a ridge penalty), got {lam}")
        self.metrics: dict[str, float] = {}

    #: the fewest clean training samples :meth:`RefusionCorrection.fit` accepts
    min_samples = MIN_SAMPLES

    def on_fit_start(self, trainer, pl_module) -> None:
        """Too small a training split is refused before training, not after it."""
        dm = getattr(trainer, "datamodule", None)
        train = getattr(dm, "datasets", {}).get("train") if dm is not None else None
        if train is not None and len(train) < self.min_samples:
            raise ZooError(f"callbacks.correction: the training split holds {len(train)} samples, fewer than the "
                           f"{self.min_samples} the re-fusion correction needs; collect more or set "
                           "callbacks.correction=null")

    def on_fit_end(self, trainer, pl_module) -> None:
        dm = getattr(trainer, "datamodule", None)
        if dm is not None and hasattr(pl_module, "fit_correction"):
            self.fit_correction(pl_module, dm)

    def fit_correction(self, pl_module, dm) -> dict[str, int]:
        """Fit ``pl_module.correction`` on the set-up DataModule ``dm``'s training split (also without
        a Trainer: ``zoo.refit``); returns {modality: samples used}."""
        was_training = pl_module.training
        pl_module.eval()
        try:
            counts = pl_module.fit_correction(dm.strided_dataloader("train", 1), self.lam, self.min_samples)
        finally:
            pl_module.train(was_training)
        self.metrics = {f"correction/samples_{m}": float(n) for m, n in counts.items()}
        return counts
