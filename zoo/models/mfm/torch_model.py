"""MFM as a plain ``nn.Module``: a factorized Wasserstein autoencoder (Tsai et al., 2019).

* Encoders: the same four modality encoders as CCM. Their Gaussian experts are fused by the
  configured fusion (``poe`` or ``concat``); the fused *mean* is the deterministic multimodal
  **discriminative code** d (B, 128). It feeds the self-supervised heads and is the policy state.
* **Generative codes**: one per reconstructed modality m ∈ {rgb, depth, force}, g_m = MLP(raw_m)
  (B, ``gen_dim``) from that modality's encoder output alone.
* **Decoders** reconstruct m from [d, g_m] (same architectures as CCM's).
* **WAE regulariser**: MMD between each code (d and every g_m) and samples of N(0, I), kernel
  k(x, y) = exp(−||x − y||² / dim) (unbiased estimator).
* **Missing-modality inference networks**: for every droppable m one MLP I_m maps the other
  modalities' encoder outputs (zeroed where absent, plus presence flags) to (d̂, ĝ_m), trained
  to regress the full-modality codes (MSE; targets detached so I_m cannot distort them).

State with a modality m missing (dropped or non-finite): d̂ from I_m. With several missing, the
mean of their networks' d̂ (each sees the others zeroed and flagged absent) — a documented
fallback; MFM itself defines one missing modality at a time.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from zoo.datamodules.contract import DROPPABLE
from zoo.models.ccm.torch_model import recon_losses
from zoo.models.components.base import Experts, ZooModel, to_float32
from zoo.models.components.decoders import ForceDecoder, ImageDecoder
from zoo.models.components.encoders import LATENT_DIM, make_encoders
from zoo.models.components.fusion import make_fusion
from zoo.models.components.heads import SelfSupervisedHeads, self_supervised_losses

DEFAULT_WEIGHTS: dict[str, float] = {
    "rgb": 1.0,
    "rgb_masked": 1.0,
    "depth": 1.0,
    "depth_masked": 1.0,
    "force": 1.0,
    "flow": 10.0,
    "flow_mask": 1.0,
    "contact": 1.0,
    "paired": 0.5,
    "unpaired": 0.5,
    "ee": 1.0,
    "mmd": 1.0,  # sum over the codes of MMD(code, N(0, I))
    "inference": 1.0,  # sum over missing-modality networks of MSE to the full codes
}


def mmd_to_prior(code: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Unbiased MMD² between ``code`` (B, k) and B samples of N(0, I), kernel exp(−||x−y||²/k)."""
    n, k = code.shape
    if n < 2:
        return code.new_zeros(())
    prior = torch.randn_like(code) if generator is None else torch.randn(
        code.shape, generator=generator, dtype=code.dtype).to(code.device)

    def kernel(a, b):
        return torch.exp(-torch.cdist(a, b).pow(2) / k)

    off = 1.0 - torch.eye(n, device=code.device, dtype=code.dtype)
    kxx = (kernel(code, code) * off).sum() / (n * (n - 1))
    kyy = (kernel(prior, prior) * off).sum() / (n * (n - 1))
    kxy = kernel(code, prior).mean()
    return kxx + kyy - 2 * kxy


def mlp(dims, final_act: bool = False) -> nn.Sequential:
    layers = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:], strict=False)):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2 or final_act:
            layers.append(nn.LeakyReLU(0.1, inplace=True))
    return nn.Sequential(*layers)


class MFM(ZooModel):
    def __init__(
        self,
        fusion: str = "poe",
        fusion_kwargs: Mapping | None = None,
        latent_dim: int = LATENT_DIM,
        gen_dim: int = 64,
        inference_hidden: int = 384,
        weights: Mapping[str, float] | None = None,
        decoder_widths=(256, 256, 64, 32, 16),
    ) -> None:
        super().__init__()
        self.latent_dim, self.gen_dim = latent_dim, gen_dim
        self.weights = self.merge_weights(weights, DEFAULT_WEIGHTS)
        self.encoders = make_encoders(latent_dim)
        self.fusion = make_fusion(fusion, latent_dim=latent_dim, **dict(fusion_kwargs or {}))
        raw_dim = 2 * latent_dim
        self.generative = nn.ModuleDict({m: mlp([raw_dim, 256, gen_dim]) for m in DROPPABLE})
        code_dim = latent_dim + gen_dim
        self.decoders = nn.ModuleDict(
            {
                "rgb": ImageDecoder(code_dim, 3, decoder_widths),
                "depth": ImageDecoder(code_dim, 1, decoder_widths),
                "force": ForceDecoder(code_dim),
            }
        )
        self.heads = SelfSupervisedHeads(latent_dim, self.encoders["rgb"].skip_channels)
        n_other = len(self.modalities) - 1
        self.inference = nn.ModuleDict(
            {
                m: mlp([n_other * (raw_dim + 1), inference_hidden, inference_hidden, latent_dim + gen_dim])
                for m in DROPPABLE
            }
        )

    # --- encoding -------------------------------------------------------------------------

    def _inferred(self, experts: Experts, missing: str, present: dict) -> torch.Tensor:
        """I_missing on the other modalities: (B, d + gen_dim)."""
        b = experts.batch_size
        ref = next(iter(experts.raw.values()))
        parts = []
        for o in self.modalities:
            if o == missing:
                continue
            keep = present.get(o)
            if o in experts.raw and keep is not None:
                parts.append(torch.where(keep[:, None], experts.raw[o], torch.zeros_like(experts.raw[o])))
                parts.append(keep[:, None].to(ref.dtype))
            else:
                parts.append(ref.new_zeros(b, 2 * self.latent_dim))
                parts.append(ref.new_zeros(b, 1))
        return self.inference[missing](torch.cat(parts, dim=1))

    def codes(self, experts: Experts, drop=()) -> dict[str, torch.Tensor]:
        """Discriminative code ``disc`` (B, d) and generative codes ``gen_<m>`` for the
        reconstructed modalities; missing ones come from the inference networks."""
        present = self.present_after_drop(experts, drop)
        for m in self.modalities:
            present.setdefault(m, torch.zeros(experts.batch_size, dtype=torch.bool, device=next(iter(experts.present.values())).device))
        full = self.fusion({m: g for m, g in experts.gaussians.items()}, present).mean
        missing = {m: ~present[m] for m in DROPPABLE}
        n_missing = sum(v.to(full.dtype) for v in missing.values())
        disc_sum = torch.zeros_like(full)
        out = {}
        for m in DROPPABLE:
            if not bool(missing[m].any()):
                out[f"gen_{m}"] = self.generative[m](experts.raw[m])
                continue
            inferred = self._inferred(experts, m, present)
            d_hat, g_hat = inferred[:, : self.latent_dim], inferred[:, self.latent_dim :]
            disc_sum = disc_sum + torch.where(missing[m][:, None], d_hat, torch.zeros_like(d_hat))
            if m in experts.raw:
                own = self.generative[m](torch.where(present[m][:, None], experts.raw[m], torch.zeros_like(experts.raw[m])))
                g_hat = torch.where(missing[m][:, None], g_hat, own)
            out[f"gen_{m}"] = g_hat
        disc = torch.where((n_missing > 0)[:, None], disc_sum / n_missing.clamp_min(1)[:, None], full)
        out["disc"] = disc
        return out

    def fuse(self, experts: Experts, drop=()) -> torch.Tensor:
        return self.codes(experts, drop)["disc"]

    # --- decoding -------------------------------------------------------------------------
    def decode_codes(self, codes: dict) -> dict:
        return {m: dec(torch.cat([codes["disc"], codes[f"gen_{m}"]], dim=1)) for m, dec in self.decoders.items()}

    def decode_experts(self, experts: Experts, drop=()) -> dict:
        return self.decode_codes(self.codes(experts, drop))

    # --- training -------------------------------------------------------------------------
    def losses(self, batch, robot_mask, generator=None, sample: bool = True, all_distances: bool = False):
        experts = self.encode_experts(batch, keep_skips=True)
        codes = to_float32(self.codes(experts))  # float32 losses under bf16 autocast
        disc = codes["disc"]
        out = self.decode_codes(codes)
        terms = recon_losses(out, batch, robot_mask)
        ss_out = self.heads(disc, batch["action"], experts.rgb_skips)
        g, p = dict(experts.gaussians), dict(experts.present)
        for m in ("force", "proprio"):
            x, ok = self.prepare_input(m, batch[f"unpaired_{m}"])
            g[m], p[m] = self.encoders[m](x), ok
        disc_unpaired = self.fusion(g, p).mean
        terms.update(self_supervised_losses(ss_out, batch, self.heads.pair_logits(disc_unpaired)))
        terms["mmd"] = sum(mmd_to_prior(c) for c in codes.values())
        inference, distances = 0.0, {}
        present = dict(experts.present)
        for m in DROPPABLE:
            inferred = self._inferred(experts, m, present).float()
            target = torch.cat([disc, codes[f"gen_{m}"]], dim=1).detach()
            inference = inference + F.mse_loss(inferred, target)
            distances[m] = ((inferred[:, : self.latent_dim] - disc) ** 2).sum(dim=1).mean().detach()
        terms["inference"] = inference
        terms["loss"] = sum(self.weights[k] * v for k, v in terms.items() if self.weights[k] != 0)
        return terms, {"recon": out, "ss": ss_out, "distances": distances}

    def active_terms(self) -> tuple[str, ...]:
        return tuple(k for k, w in self.weights.items() if w != 0)
