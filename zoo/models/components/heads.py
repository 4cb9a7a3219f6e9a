"""Self-supervised heads (predecessor "Making Sense of Vision and Touch"; docs/architecture.md, §3).

* :class:`ActionFusion` — action MLP (3 → 32 → 32), concatenated with the latent and fused by a
  2-layer MLP into the action-conditional feature (B, d).
* :class:`FlowDecoder` — FlowNet-style: the tiled action feature joins the RGB encoder's last
  feature map; 4 deconv stages with skip connections to the RGB encoder's conv maps and
  coarse-to-fine flow predictions; at 32×32 one conv predicts the unmasked flow and another the
  flow mask logits; flow = unmasked · sigmoid(mask). Both are upsampled (bilinear) to 128×128.
* :class:`SelfSupervisedHeads` — the above plus the contact-next head (1-layer on the action
  feature), the pairing head (1-layer on the latent) and the next end-effector position head
  (4-layer MLP on the action feature).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from zoo.datamodules.contract import ACTION_DIM, IMAGE_SIZE
from zoo.models.components.base import to_float32
from zoo.models.components.decoders import deconv
from zoo.models.components.encoders import init_weights


def predict_flow(c_in: int) -> nn.Conv2d:
    return nn.Conv2d(c_in, 2, kernel_size=3, padding=1, bias=False)


def upsample_flow() -> nn.ConvTranspose2d:
    return nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False)


class ActionFusion(nn.Module):
    def __init__(self, latent_dim: int, action_dim: int = ACTION_DIM) -> None:
        super().__init__()
        self.action_encoder = nn.Sequential(
            nn.Linear(action_dim, 32), nn.LeakyReLU(0.1, inplace=True),
            nn.Linear(32, 32), nn.LeakyReLU(0.1, inplace=True),
        )
        self.fusion = nn.Sequential(
            nn.Linear(latent_dim + 32, 128), nn.LeakyReLU(0.1, inplace=True),
            nn.Linear(128, latent_dim), nn.LeakyReLU(0.1, inplace=True),
        )

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.fusion(torch.cat([z, self.action_encoder(action)], dim=1))


class FlowDecoder(nn.Module):
    """Skips: the RGB encoder's maps (16@64², 32@32², 64@16², 64@8², 128@4², d@2²)."""

    def __init__(self, latent_dim: int, skip_channels=(16, 32, 64, 64, 128, 128)) -> None:
        super().__init__()
        c2, c3, c4, c5, c6 = skip_channels[1:6]
        self.in_conv = nn.Sequential(nn.Conv2d(c6 + latent_dim, 64, 1), nn.LeakyReLU(0.1, inplace=True))
        self.predict6 = predict_flow(64)
        self.up6 = upsample_flow()
        self.deconv5 = deconv(64, 32)
        cat5 = c5 + 32 + 2
        self.predict5 = predict_flow(cat5)
        self.up5 = upsample_flow()
        self.deconv4 = deconv(cat5, 32)
        cat4 = c4 + 32 + 2
        self.predict4 = predict_flow(cat4)
        self.up4 = upsample_flow()
        self.deconv3 = deconv(cat4, 32)
        cat3 = c3 + 32 + 2
        self.predict3 = predict_flow(cat3)
        self.up3 = upsample_flow()
        self.deconv2 = deconv(cat3, 32)
        cat2 = c2 + 32 + 2
        self.predict2 = predict_flow(cat2)
        self.predict2_mask = nn.Conv2d(cat2, 1, kernel_size=3, padding=1, bias=False)
        init_weights(self)

    def forward(self, act_feat: torch.Tensor, skips) -> dict[str, torch.Tensor]:
        _, s2, s3, s4, s5, s6 = skips
        tiled = act_feat[:, :, None, None].expand(-1, -1, *s6.shape[-2:])
        x = self.in_conv(torch.cat([s6, tiled], 1))
        flow = self.predict6(x)
        x = torch.cat([s5, self.deconv5(x), self.up6(flow)], 1)
        flow = self.predict5(x)
        x = torch.cat([s4, self.deconv4(x), self.up5(flow)], 1)
        flow = self.predict4(x)
        x = torch.cat([s3, self.deconv3(x), self.up4(flow)], 1)
        flow = self.predict3(x)
        x = torch.cat([s2, self.deconv2(x), self.up3(flow)], 1)
        mask_logits = self.predict2_mask(x)
        flow32 = self.predict2(x) * torch.sigmoid(mask_logits)  # (B, 2, 32, 32)
        size = (IMAGE_SIZE, IMAGE_SIZE)
        return {
            "flow": F.interpolate(flow32, size=size, mode="bilinear", align_corners=False),
            "flow_mask_logits": F.interpolate(mask_logits, size=size, mode="bilinear", align_corners=False),
        }


class SelfSupervisedHeads(nn.Module):
    """Action-conditional flow, contact-next, next end-effector position, and pairing."""

    def __init__(self, latent_dim: int, skip_channels=(16, 32, 64, 64, 128, 128)) -> None:
        super().__init__()
        self.action_fusion = ActionFusion(latent_dim)
        self.flow = FlowDecoder(latent_dim, skip_channels)
        self.contact = nn.Linear(latent_dim, 1)
        self.pairing = nn.Linear(latent_dim, 1)
        self.ee = nn.Sequential(
            nn.Linear(latent_dim, 128), nn.LeakyReLU(0.1, inplace=True),
            nn.Linear(128, 64), nn.LeakyReLU(0.1, inplace=True),
            nn.Linear(64, 32), nn.LeakyReLU(0.1, inplace=True),
            nn.Linear(32, 3),
        )

    def pair_logits(self, z: torch.Tensor) -> torch.Tensor:
        return self.pairing(z).squeeze(1)

    def forward(self, z: torch.Tensor, action: torch.Tensor, rgb_skips) -> dict[str, torch.Tensor]:
        feat = self.action_fusion(z, action)
        out = self.flow(feat, rgb_skips)
        out["contact_logits"] = self.contact(feat).squeeze(1)
        out["ee_next"] = self.ee(feat)
        out["pair_logits"] = self.pair_logits(z)
        return out


def self_supervised_losses(out: dict, batch: dict, unpaired_logits: torch.Tensor) -> dict[str, torch.Tensor]:
    """Unweighted terms: flow EPE, flow-mask BCE, contact BCE, ee MSE, paired/unpaired BCE (float32)."""
    out, unpaired_logits = to_float32(out), unpaired_logits.float()
    epe = torch.linalg.vector_norm(out["flow"] - batch["flow"], dim=1).mean()
    return {
        "flow": epe,
        "flow_mask": F.binary_cross_entropy_with_logits(out["flow_mask_logits"], batch["flow_mask"]),
        "contact": F.binary_cross_entropy_with_logits(out["contact_logits"], batch["contact_next"]),
        "ee": F.mse_loss(out["ee_next"], batch["ee_next"]),
        "paired": F.binary_cross_entropy_with_logits(out["pair_logits"], torch.ones_like(out["pair_logits"])),
        "unpaired": F.binary_cross_entropy_with_logits(unpaired_logits, torch.zeros_like(unpaired_logits)),
    }
