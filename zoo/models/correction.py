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

``kind="mlp"`` (beyond the ridge; ``callbacks.correction.kind``) adds, per modality, a small MLP
(two SiLU hidden layers) on the same standardised features, fitted by AdamW to what the ridge leaves
of z − z′(−m), so that z_corrected = z′(−m) + ridge(x_m) + mlp(x_m); its last layer starts at zero
(the ridge). Why: the force residual is not linear in the other experts. Where the peg touches the
rim, contact is a nonlinear function of the pose (the hole is fixed), and the ridge leaves the
corrected z′(−force) 5.3 mm-equivalents from z on contact frames. Measured on session 17's CCM
(test split, reports/cpu/experiments/2026-12-23-s18), ‖z_corrected − z‖ of z′(−force) in
mm-equivalents, ridge → ridge + MLP: 1.78 → 1.36 over all frames, 5.29 → 3.63 on contact frames,
1.93 → 1.12 near the hole (rgb and depth: 0.81 → 0.78, 0.56 → 0.53). The same range check gates
it. Its fit holds the features in memory: N × F floats per modality, 20 MB for each modality of the
CPU profile's training split. A fitted CCM adds 3 × (900 × 256 + 256 × 256 + 256 × 128) floats (3.9 MB).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import lightning as L
import torch
import torch.nn.functional as F
from torch import nn

from zoo.config_values import check_int, check_number, check_seed
from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ConfigError, ZooError
from zoo.models.components.base import Experts

__all__ = ["KINDS", "MIN_SAMPLES", "MLP_DEFAULTS", "CorrectionCallback", "RefusionCorrection", "check_correction_kind",
           "correction_features", "ridge_fit", "ridge_predict"]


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

#: correction maps: the ridge alone, or the ridge plus an MLP on its residual (module docstring)
KINDS = ("ridge", "mlp")

#: the residual MLP's fit (``callbacks.correction.mlp``): hidden width; AdamW steps, at most ``steps`` and at
#: most ``epochs`` passes over the samples (the CPU profile's 5.7k training samples: 3000 steps; a small
#: split, e.g. a test's, fewer), batch, lr, weight decay; seed
MLP_DEFAULTS = {"hidden": 256, "steps": 3000, "epochs": 150, "batch": 256, "lr": 1e-3, "weight_decay": 1e-4, "seed": 0}


#: the residual MLP's AdamW as one fused kernel per step: equal to the for-each AdamW's weights up to
#: float rounding, and faster here (bench/correction_fit.py, bench/README.md session 21)
MLP_FUSED_ADAMW = True


def check_correction_kind(kind: str, mlp: dict | None) -> dict:
    """The MLP settings of ``kind`` (MLP_DEFAULTS updated by ``mlp``); one-line errors for a bad kind or key."""
    if kind not in KINDS:
        raise ConfigError(f"refusion correction kind {kind!r} unknown; valid: {', '.join(KINDS)}")
    unknown = sorted(set(mlp or {}) - set(MLP_DEFAULTS))
    if unknown:
        raise ConfigError(f"refusion correction mlp: unknown keys {unknown}; valid: {', '.join(MLP_DEFAULTS)}")
    settings = {**MLP_DEFAULTS, **(mlp or {})}
    for key in ("hidden", "steps", "batch"):
        settings[key] = check_int(settings[key], f"refusion correction mlp.{key}", minimum=1)
    settings["seed"] = check_seed(settings["seed"], "refusion correction mlp.seed")
    # epochs ≥ 1 (a fraction of a pass is fine), lr > 0, weight_decay ≥ 0
    check_number(settings["epochs"], "refusion correction mlp.epochs", minimum=1)
    check_number(settings["lr"], "refusion correction mlp.lr", minimum=0, exclusive=True)
    check_number(settings["weight_decay"], "refusion correction mlp.weight_decay", minimum=0)
    return settings


def _fit_residual_mlp(x: torch.Tensor, r: torch.Tensor, settings: dict) -> dict[str, torch.Tensor]:
    """An MLP (F → hidden → hidden → D, SiLU) fitted by AdamW to the standardised residual r (N, D) of
    the standardised features x (N, F); returns its weights and r's mean / std as the residual buffers."""
    g = torch.Generator().manual_seed(int(settings["seed"]))
    hidden = int(settings["hidden"])
    r_mean, r_std = r.mean(0), r.std(0).clamp_min(1e-8)
    y = (r - r_mean) / r_std
    net = nn.Sequential(nn.Linear(x.shape[1], hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
                        nn.Linear(hidden, r.shape[1]))
    with torch.no_grad():
        for layer in net[:-1:2]:
            nn.init.kaiming_uniform_(layer.weight, a=5 ** 0.5, generator=g)
            layer.bias.zero_()
        net[-1].weight.zero_()  # the fit starts from the ridge alone
        net[-1].bias.zero_()
    opt = torch.optim.AdamW(net.parameters(), lr=float(settings["lr"]), weight_decay=float(settings["weight_decay"]),
                            fused=MLP_FUSED_ADAMW)
    batch = min(int(settings["batch"]), len(x))
    steps = min(int(settings["steps"]), math.ceil(float(settings["epochs"]) * len(x) / batch))
    with torch.enable_grad():
        for _ in range(steps):
            idx = torch.randint(0, len(x), (batch,), generator=g)
            loss = F.mse_loss(net(x[idx]), y[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    layers = [net[0], net[2], net[4]]
    out = {f"w{i + 1}": layer.weight.detach().clone() for i, layer in enumerate(layers)}
    out.update({f"b{i + 1}": layer.bias.detach().clone() for i, layer in enumerate(layers)})
    return {**out, "rmean": r_mean, "rstd": r_std}


def _residual_mlp(p: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """(B, D) the residual MLP of buffers ``p`` on standardised features x (B, F)."""
    h = F.silu(F.linear(x, p["w1"], p["b1"]))
    h = F.silu(F.linear(h, p["w2"], p["b2"]))
    return F.linear(h, p["w3"], p["b3"]) * p["rstd"] + p["rmean"]


class RefusionCorrection(nn.Module):
    """Per droppable modality m: ``mean_m``, ``std_m``, ``low_m``, ``high_m`` (F_m,) and ``weight_m``
    (F_m + 1, D) buffers (module docstring); ``(0,)``-sized until :meth:`fit`; with ``kind="mlp"``
    also the residual MLP's (``MLP_BUFFERS``: ``mlp_w1_m`` (H, F_m) … ``mlp_rstd_m`` (D,)). ``lam``
    and ``kind`` (extra state): the ridge λ on the standardised features, and the kind fitted."""

    BUFFERS = ("mean", "std", "low", "high", "weight")
    MLP_BUFFERS = tuple(f"mlp_{k}" for k in ("w1", "b1", "w2", "b2", "w3", "b3", "rmean", "rstd"))

    def __init__(self, modalities: Iterable[str], droppable: Iterable[str] = DROPPABLE) -> None:
        super().__init__()
        self.modalities = tuple(modalities)
        self.droppable = tuple(m for m in droppable if m in self.modalities)
        self.lam: float | None = None
        self.kind: str | None = None
        for m in self.droppable:
            for prefix in self.BUFFERS + self.MLP_BUFFERS:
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
        x = (x - mean) / std
        delta = ridge_predict(weight, x).to(z_drop.dtype)
        if getattr(self, f"mlp_w1_{dropped}").numel():
            mlp = {p[4:]: getattr(self, f"{p}_{dropped}") for p in self.MLP_BUFFERS}
            delta = delta + _residual_mlp(mlp, x.to(mlp["w1"].dtype)).to(z_drop.dtype)
        return torch.where(usable[:, None], z_drop + delta, z_drop)

    # --- fitting ------------------------------------------------------------------------------
    @torch.no_grad()
    def fit(self, passes: Iterable[tuple[Experts, torch.Tensor, dict[str, torch.Tensor]]], lam: float = 1.0,
            min_samples: int = MIN_SAMPLES, kind: str = "ridge", mlp: dict | None = None) -> dict[str, int]:
        """Fit every droppable modality's map from clean encoder passes.

        ``passes``: ``(experts, z (B, D), {m: z′(−m) (B, D)})`` per batch; samples with every
        expert present and a finite z are used. The ridge: closed form from float64 sums (one pass,
        any number of batches). ``kind="mlp"``: the samples are also kept (float32) for the residual
        MLP (settings ``mlp``, see :data:`MLP_DEFAULTS`). Returns {m: samples used}; fewer than
        ``min_samples`` is an error.
        """
        lam = float(lam)
        if not lam > 0:
            raise ZooError(f"refusion correction: lam must be > 0 (a ridge penalty), got {lam}")
        settings = check_correction_kind(kind, mlp)
        kept: dict[str, list[tuple[torch.Tensor, torch.Tensor]]] = {m: [] for m in self.droppable}
        sums: dict[str, dict[str, torch.Tensor]] = {}
        for experts, z, z_drops in passes:
            for m in self.droppable:
                x, usable = correction_features(experts, z_drops[m], m, self.modalities)
                y = (z - z_drops[m]).double()
                keep = usable & torch.isfinite(x).all(dim=1) & torch.isfinite(y).all(dim=1)
                x, y = x[keep], y[keep]
                if kind == "mlp":
                    kept[m].append((x.float().cpu(), y.float().cpu()))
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
            values = {"mean": mean_x, "std": std, "low": s["low"], "high": s["high"], "weight": weight}
            values.update({p: torch.zeros(0) for p in self.MLP_BUFFERS})
            if kind == "mlp":
                x = torch.cat([k[0] for k in kept[m]]).double()
                y = torch.cat([k[1] for k in kept[m]]).double()
                x = (x - mean_x) / std
                residual = (y - ridge_predict(weight, x)).float()
                kept[m] = []  # free the samples before the next modality's fit
                values.update({f"mlp_{k}": v for k, v in _fit_residual_mlp(x.float(), residual, settings).items()})
            for prefix, value in values.items():
                setattr(self, f"{prefix}_{m}", value.float().to(getattr(self, f"{prefix}_{m}").device))
        self.lam, self.kind = lam, kind
        return counts

    # --- checkpoints ----------------------------------------------------------------------------
    def get_extra_state(self) -> dict:
        return {"lam": self.lam, "kind": self.kind}

    def set_extra_state(self, state) -> None:
        state = dict(state or {})
        lam = state.get("lam")
        self.lam = None if lam is None else float(lam)
        # a checkpoint from before the MLP fitted the ridge alone
        self.kind = state.get("kind") or (None if self.lam is None else "ridge")

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        state_dict.setdefault(prefix + "_extra_state", {"lam": None})  # a checkpoint from before the correction
        for m in self.droppable:
            for p in self.BUFFERS + self.MLP_BUFFERS:
                key = f"{prefix}{p}_{m}"
                stored = state_dict.setdefault(key, torch.zeros(0))
                setattr(self, f"{p}_{m}", torch.empty_like(stored, device=getattr(self, f"{p}_{m}").device))
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    def extra_repr(self) -> str:
        fitted = [m for m in self.droppable if self.fitted(m)]
        return f"fitted={fitted or 'none'}, kind={self.kind}, lam={self.lam}"


class CorrectionCallback(L.Callback):
    """Fits ``pl_module.correction`` at the end of ``trainer.fit`` on the datamodule's clean training
    split, read in order (``strided_dataloader("train", 1)``: every sample once, not the weighted
    sampler's draws); ``metrics``: ``correction/samples_<m>``. zoo.fit re-saves the checkpoint after.
    ``kind`` / ``mlp``: :data:`KINDS` and the residual MLP's settings (:data:`MLP_DEFAULTS`)."""

    def __init__(self, lam: float = 1.0, kind: str = "ridge", mlp: dict | None = None) -> None:
        super().__init__()
        self.lam = float(lam)
        if not self.lam > 0:
            raise ZooError(f"callbacks.correction.lam must be > 0 (a ridge penalty), got {lam}")
        self.kind, self.mlp = str(kind), dict(mlp or {})
        check_correction_kind(self.kind, self.mlp)  # a bad kind or key: one line before any training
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
            counts = pl_module.fit_correction(dm.strided_dataloader("train", 1), self.lam, self.min_samples,
                                              kind=self.kind, mlp=self.mlp)
        finally:
            pl_module.train(was_training)
        self.metrics = {f"correction/samples_{m}": float(n) for m, n in counts.items()}
        return counts
