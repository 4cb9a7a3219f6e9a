"""Reconstruction decoders (paper, "Decoder Architectures").

* :class:`ImageDecoder` — a 5-layer deconvolutional decoder from a code (B, c) to (B, C, 128, 128):
  a linear layer to (w0, 4, 4), four shared stride-2 deconvs (4 → 64 px), then two parallel
  final deconvs (64 → 128 px): one reconstructs the whole image (``full``), the other the robot
  mask region (``masked``; its loss only counts pixels inside the dataset-wide robot mask).
  Outputs go through a sigmoid (targets are in [0, 1]).
* :class:`ForceDecoder` — a 4-layer deconvolutional decoder to the 3 force dims (B, 32, 3).

:func:`compose_masked` merges the two image heads into one reconstruction (masked head inside
the robot mask, full head elsewhere); detection uses it.
"""

from __future__ import annotations

import torch
from torch import nn

from zoo.datamodules.contract import FORCE_HISTORY, IMAGE_SIZE
from zoo.models.components.encoders import init_weights

#: force dims the force decoder reconstructs (Fx, Fy, Fz)
FORCE_RECON_DIMS = 3


def deconv(c_in: int, c_out: int, act: bool = True) -> nn.Module:
    layer = nn.ConvTranspose2d(c_in, c_out, kernel_size=4, stride=2, padding=1)
    return nn.Sequential(layer, nn.LeakyReLU(0.1, inplace=True)) if act else layer


class ImageDecoder(nn.Module):
    def __init__(self, in_dim: int, out_channels: int, widths=(256, 256, 64, 32, 16)) -> None:
        super().__init__()
        self.out_channels = out_channels
        self.w0 = widths[0]
        self.linear = nn.Sequential(nn.Linear(in_dim, widths[0] * 4 * 4), nn.LeakyReLU(0.1, inplace=True))
        self.trunk = nn.Sequential(*(deconv(a, b) for a, b in zip(widths[:-1], widths[1:], strict=False)))
        self.head_full = deconv(widths[-1], out_channels, act=False)
        self.head_masked = deconv(widths[-1], out_channels, act=False)
        init_weights(self)

    @property
    def output_shape(self) -> tuple[int, int, int]:
        return (self.out_channels, IMAGE_SIZE, IMAGE_SIZE)

    def forward(self, code: torch.Tensor) -> dict[str, torch.Tensor]:
        h = self.linear(code).view(-1, self.w0, 4, 4).contiguous(memory_format=torch.channels_last)
        h = self.trunk(h)
        return {"full": torch.sigmoid(self.head_full(h)), "masked": torch.sigmoid(self.head_masked(h))}


def compose_masked(out: dict[str, torch.Tensor], robot_mask: torch.Tensor) -> torch.Tensor:
    """One reconstruction: the masked head inside ``robot_mask`` (1,H,W bool), the full head elsewhere."""
    return torch.where(robot_mask.unsqueeze(0), out["masked"], out["full"])


class ForceDecoder(nn.Module):
    """Linear to (128, 4, 3), then 4 deconvs along time: 4 → 8 → 16 → 32 steps, last keeps size."""

    def __init__(self, in_dim: int, width: int = 128) -> None:
        super().__init__()
        self.linear = nn.Sequential(nn.Linear(in_dim, width * 4 * FORCE_RECON_DIMS), nn.LeakyReLU(0.1, inplace=True))
        self.width = width

        def up(a, b, act=True):
            layer = nn.ConvTranspose2d(a, b, kernel_size=(4, 3), stride=(2, 1), padding=(1, 1))
            return nn.Sequential(layer, nn.LeakyReLU(0.1, inplace=True)) if act else layer

        self.deconvs = nn.Sequential(
            up(width, 64),
            up(64, 32),
            up(32, 16),
            nn.ConvTranspose2d(16, 1, kernel_size=3, stride=1, padding=1),
        )
        init_weights(self)

    @property
    def output_shape(self) -> tuple[int, int]:
        return (FORCE_HISTORY, FORCE_RECON_DIMS)

    def forward(self, code: torch.Tensor) -> torch.Tensor:
        h = self.linear(code).view(-1, self.width, 4, FORCE_RECON_DIMS).contiguous(memory_format=torch.channels_last)
        return torch.sigmoid(self.deconvs(h)).squeeze(1)
