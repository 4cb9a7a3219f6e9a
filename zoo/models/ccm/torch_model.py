"""CCM as a plain ``nn.Module`` (no Lightning).

Four encoders → Gaussian experts → fusion (PoE with N(0, I) prior, or concat) → z (d = 128).
From z: reconstruction decoders (RGB and depth with full and robot-mask heads, force Fx/Fy/Fz)
and the self-supervised heads (action-conditional flow + mask, contact-next, next end-effector
position, pairing). Loss (see :data:`DEFAULT_WEIGHTS`):

    ELBO terms (reconstruction + self-supervised + kl·KL[q(z|o) || N(0, I)])
    + distance · ||E[z] − E[z']||²,   z' = the posterior with one of ``drop_choices`` left out,
                                       drawn at random every step
    + crossmodal · Σ recon(decode(z'))  (optional, off by default)

The distance uses posterior means (the state the policy sees). ``distance`` (a mapping, see
:data:`DEFAULT_DISTANCE`) chooses how it is computed; the defaults are the paper's:

* ``drops``: ``random`` — one modality of ``drop_choices`` dropped per step (the paper);
  ``all`` — the mean over every single-modality drop (the same objective in expectation, without
  the sampling noise; re-fusion costs ~0.1 ms, no encoder rerun).
* ``target``: ``joint`` — gradients flow through z and z' (the paper's ||z − z'||²);
  ``detached`` — z is a stop-gradient target: only the remaining experts move towards it, so the
  term cannot be won by moving the full-modality z towards the reduced one. A semi-gradient (the
  target moves with the same experts): measured here (drops=all, weight 10, lr 3e-4) the loss rose
  from 12 to >100 within 20 steps, while ``joint`` with the same settings trained normally.
* ``scale``: ``none`` — absolute squared distance; ``latent`` — divided by the batch's spread of z
  (E‖z − mean z‖², detached), a relative shift: shrinking every latent no longer lowers it.

``weights.crossmodal`` > 0 adds crossmodal reconstruction (MVAE's sub-sampled ELBO idea, Wu &
Goodman 2018): every modality is also reconstructed from a sample of the subset posterior z'
(the drawn ``dropped`` modality left out), so the remaining experts must carry what the dropped
one showed; its value is the sum of the weighted reconstruction terms from z'.

The ablations are switches of
this class: ``reconstruction=False`` (SS CCM), ``self_supervised=False`` (Recon CCM),
``weights.distance=0`` (CCM No Dist), ``zero_force=True`` (CCM No Force: force is zeroed before
its encoder everywhere, training and ``encode`` alike).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F

from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ConfigError
from zoo.models.components.base import Experts, ZooModel, to_float32
from zoo.models.components.decoders import (
    FORCE_RECON_DIMS,
    ForceDecoder,
    ImageDecoder,
)
from zoo.models.components.encoders import LATENT_DIM, Gaussian, make_encoders
from zoo.models.components.fusion import make_fusion
from zoo.models.components.heads import SelfSupervisedHeads, self_supervised_losses

#: Default loss weights (predecessor code for the self-supervised terms and KL; 1 elsewhere).
DEFAULT_WEIGHTS: dict[str, float] = {
    "rgb": 1.0,  # full-image RGB reconstruction MSE
    "rgb_masked": 1.0,  # robot-mask-region RGB MSE
    "depth": 1.0,
    "depth_masked": 1.0,
    "force": 1.0,  # Fx, Fy, Fz reconstruction MSE
    "flow": 10.0,  # end-point error
    "flow_mask": 1.0,  # BCE
    "contact": 1.0,  # BCE on contact_next
    "paired": 0.5,  # BCE, paired sample → 1
    "unpaired": 0.5,  # BCE, force/proprio from another episode → 0
    "ee": 1.0,  # MSE on ee_next
    "kl": 0.05,
    "distance": 1.0,  # ||z − z'||²
    "crossmodal": 0.0,  # reconstruction from z' (0: off, the paper)
}
#: How the latent distance is computed (module docstring); the defaults are the paper's.
DEFAULT_DISTANCE: dict[str, str] = {"drops": "random", "target": "joint", "scale": "none"}
DISTANCE_CHOICES: dict[str, tuple[str, ...]] = {"drops": ("random", "all"), "target": ("joint", "detached"),
                                                "scale": ("none", "latent")}
RECON_TERMS = ("rgb", "rgb_masked", "depth", "depth_masked", "force")
SS_TERMS = ("flow", "flow_mask", "contact", "paired", "unpaired", "ee")


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the pixels inside ``mask`` (1,H,W bool); 0 if the mask is empty."""
    m = mask.to(pred.dtype).unsqueeze(0)
    denom = (m.sum() * pred.shape[0] * pred.shape[1]).clamp_min(1.0)
    return ((pred - target) ** 2 * m).sum() / denom


def kl_to_standard_normal(q: Gaussian) -> torch.Tensor:
    """KL[q || N(0, I)] summed over dims, mean over the batch."""
    return 0.5 * (q.var + q.mean**2 - 1.0 - q.var.log()).sum(dim=1).mean()


def recon_losses(out: dict, batch: Mapping, robot_mask: torch.Tensor) -> dict[str, torch.Tensor]:
    out = to_float32(out)
    terms = {}
    for m in ("rgb", "depth"):
        if m in out:
            terms[m] = F.mse_loss(out[m]["full"], batch[m])
            terms[f"{m}_masked"] = masked_mse(out[m]["masked"], batch[m], robot_mask)
    if "force" in out:
        terms["force"] = F.mse_loss(out["force"], batch["force"][..., :FORCE_RECON_DIMS])
    return terms


class CCM(ZooModel):
    def __init__(
        self,
        fusion: str = "poe",
        fusion_kwargs: Mapping | None = None,
        latent_dim: int = LATENT_DIM,
        reconstruction: bool = True,
        self_supervised: bool = True,
        zero_force: bool = False,
        drop_choices=DROPPABLE,
        weights: Mapping[str, float] | None = None,
        decoder_widths=(256, 256, 64, 32, 16),
        distance: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__()
        self.distance = self.merge_distance(distance)
        self.latent_dim = latent_dim
        self.zero_force = zero_force
        self.drop_choices = tuple(drop_choices)
        self.weights = self.merge_weights(weights, DEFAULT_WEIGHTS)
        self.encoders = make_encoders(latent_dim)
        self.fusion = make_fusion(fusion, latent_dim=latent_dim, **dict(fusion_kwargs or {}))
        self.has_reconstruction = reconstruction
        self.has_self_supervised = self_supervised
        if reconstruction:
            self.decoders = torch.nn.ModuleDict(
                {
                    "rgb": ImageDecoder(latent_dim, 3, decoder_widths),
                    "depth": ImageDecoder(latent_dim, 1, decoder_widths),
                    "force": ForceDecoder(latent_dim),
                }
            )
        if self_supervised:
            self.heads = SelfSupervisedHeads(latent_dim, self.encoders["rgb"].skip_channels)

    # --- encoding -------------------------------------------------------------------------
    def prepare_input(self, modality, x):
        x, ok = super().prepare_input(modality, x)
        if self.zero_force and modality == "force":
            x = torch.zeros_like(x)
            ok = torch.ones_like(ok)
        return x, ok


    def posterior(self, experts: Experts, drop=()) -> Gaussian:
        present = self.present_after_drop(experts, drop)
        return self.fusion(experts.gaussians, present)

    def fuse(self, experts: Experts, drop=()) -> torch.Tensor:
        return self.posterior(experts, drop).mean

    # --- decoding -------------------------------------------------------------------------
    def decode(self, z: torch.Tensor) -> dict:
        if not self.has_reconstruction:
            raise RuntimeError(
                "this model has no reconstruction decoders (ss_ccm): use the Recon CCM checkpoint "
                "named in its config (model.detector_checkpoint) for reconstruction/detection"
            )
        return {m: dec(z) for m, dec in self.decoders.items()}

    def decode_experts(self, experts: Experts, drop=()) -> dict:
        return self.decode(self.fuse(experts, drop))

    @property
    def detectable(self) -> tuple[str, ...]:
        return tuple(m for m in DROPPABLE if not (self.zero_force and m == "force"))

    # --- training -------------------------------------------------------------------------
    def losses(self, batch, robot_mask, generator: torch.Generator | None = None, sample: bool = True,
               all_distances: bool = False) -> tuple[dict[str, torch.Tensor], dict]:
        """Unweighted loss terms, plus extras (reconstructions and latent distances).

        Returns ``(terms, extras)``; the weighted sum is ``terms['loss']``.
        """
        experts = self.encode_experts(batch, keep_skips=self.has_self_supervised)
        q = self.posterior(experts)
        z = q.mean + q.var.sqrt() * torch.randn_like(q.mean) if sample else q.mean
        terms: dict[str, torch.Tensor] = {"kl": kl_to_standard_normal(q)}
        extras: dict = {}
        if self.has_reconstruction:
            out = self.decode(z)
            terms.update(recon_losses(out, batch, robot_mask))
            if self.zero_force:
                terms.pop("force")  # nothing to reconstruct
            extras["recon"] = out
        if self.has_self_supervised:
            ss_out = self.heads(z, batch["action"], experts.rgb_skips)
            unpaired = self.encode_unpaired(experts, batch)
            qu = self.posterior(unpaired)
            zu = qu.mean + qu.var.sqrt() * torch.randn_like(qu.mean) if sample else qu.mean
            terms.update(self_supervised_losses(ss_out, batch, self.heads.pair_logits(zu)))
            extras["ss"] = ss_out
        # latent distance ||E z − E z'||²: one modality dropped at random, or every one
        idx = int(torch.randint(len(self.drop_choices), (1,), generator=generator))
        dropped = self.drop_choices[idx]
        drops = self.drop_choices if self.distance["drops"] == "all" else (dropped,)
        # validation logs the plain ||z − z'||² of every drop, whatever the loss uses (one re-fusion each)
        distances = self.latent_distances(experts, q, DROPPABLE if all_distances else drops)
        terms["distance"] = torch.stack([distances[m] for m in drops]).mean() / self.distance_scale(q)
        extras["distances"] = distances
        extras["dropped"] = dropped
        if self.has_reconstruction and self.weights["crossmodal"] != 0:
            qd = self.posterior(experts, (dropped,))
            zd = qd.mean + qd.var.sqrt() * torch.randn_like(qd.mean) if sample else qd.mean
            cross = recon_losses(self.decode(zd), batch, robot_mask)
            if self.zero_force:
                cross.pop("force")
            terms["crossmodal"] = sum(self.weights[k] * v for k, v in cross.items())
        terms["loss"] = sum(self.weights[k] * v for k, v in terms.items() if self.weights[k] != 0)
        return terms, extras

    @staticmethod
    def merge_distance(distance: Mapping[str, str] | None) -> dict[str, str]:
        """:data:`DEFAULT_DISTANCE` overridden by ``distance``; unknown keys or values are errors."""
        merged = {**DEFAULT_DISTANCE, **dict(distance or {})}
        for key, value in merged.items():
            if key not in DISTANCE_CHOICES:
                raise ConfigError(f"unknown model.distance key {key!r}; valid: {', '.join(DISTANCE_CHOICES)}")
            if value not in DISTANCE_CHOICES[key]:
                raise ConfigError(f"model.distance.{key}={value!r}; valid: {', '.join(DISTANCE_CHOICES[key])}")
        return merged

    def latent_distances(self, experts: Experts, q: Gaussian, drops) -> dict[str, torch.Tensor]:
        """{m: E_batch ||z − z'_m||²} for each m in ``drops``; z is a stop-gradient target when
        ``distance.target`` is ``detached`` (same value, other gradient)."""
        target = q.mean.detach() if self.distance["target"] == "detached" else q.mean
        return {m: ((target - self.fuse(experts, (m,))) ** 2).sum(dim=1).mean() for m in drops}

    def distance_scale(self, q: Gaussian) -> torch.Tensor | float:
        """What the distance term is divided by: 1, or with ``distance.scale=latent`` the batch
        spread of z, E||z − mean z||² (detached)."""
        if self.distance["scale"] != "latent":
            return 1.0
        centred = q.mean.detach() - q.mean.detach().mean(dim=0, keepdim=True)
        return (centred**2).sum(dim=1).mean().clamp_min(1e-6)

    def encode_unpaired(self, experts: Experts, batch) -> Experts:
        """The same experts with force and proprio re-encoded from ``unpaired_*`` (no image pass)."""
        g, p = dict(experts.gaussians), dict(experts.present)
        for m in ("force", "proprio"):
            x, ok = self.prepare_input(m, batch[f"unpaired_{m}"])
            g[m] = self.encoders[m](x)
            p[m] = ok
        return Experts(g, p, experts.nonfinite)

    def active_terms(self) -> tuple[str, ...]:
        terms = ["kl", "distance"]
        if self.has_reconstruction:
            terms += [t for t in RECON_TERMS if not (self.zero_force and t == "force")]
            terms.append("crossmodal")
        if self.has_self_supervised:
            terms += list(SS_TERMS)
        return tuple(t for t in terms if self.weights[t] != 0)

