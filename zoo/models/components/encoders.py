"""Per-modality encoders, each ending in a diagonal Gaussian expert of dimension ``d``.

Output-shape contract (every encoder, see :attr:`ModalityEncoder.output_shapes`):

* ``encoder(x) -> Gaussian(mean, var)`` with ``mean`` and ``var`` both ``(B, d)``, ``var > 0``
  (``softplus(raw) + 1e-8``, as in the predecessor code);
* ``encoder.raw(x) -> (B, 2d)``: the final linear layer's output (MFM uses it as a feature);
* image encoders also return their conv feature maps (skip connections for the flow decoder)
  from :meth:`ImageEncoder.forward_with_skips`.

Architectures (docs/architecture.md, §3) follow the vision-and-touch (2019) image and depth encoders, a
5-layer 2-D CNN on the (1, 32, 6) F/T history (the paper's replacement for the causal 1-D
conv), and a proprio MLP 32 → 64 → 128 → 2d.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from zoo.datamodules.contract import BATCH_SHAPES

LATENT_DIM = 128
VAR_EPS = 1e-8


class Gaussian(NamedTuple):
    """A diagonal Gaussian: ``mean`` and ``var`` of shape (B, d)."""

    mean: torch.Tensor
    var: torch.Tensor


def gaussian_from_raw(raw: torch.Tensor) -> Gaussian:
    """Split (B, 2d) into mean (B, d) and variance softplus(·) + 1e-8 (B, d), in float32 (also
    under bf16 autocast: a product of experts sums precisions up to 1e8)."""
    mean, pre_var = raw.float().chunk(2, dim=-1)
    return Gaussian(mean, F.softplus(pre_var) + VAR_EPS)


def conv2d(c_in: int, c_out: int, kernel_size: int = 3, stride: int = 1) -> nn.Sequential:
    """'Same'-padded conv + LeakyReLU(0.1) (predecessor ``conv2d``)."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel_size, stride=stride, padding=(kernel_size - 1) // 2),
        nn.LeakyReLU(0.1, inplace=True),
    )


def init_weights(module: nn.Module) -> None:
    """Kaiming-normal conv weights, zero biases (predecessor ``init_weights``)."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d | nn.ConvTranspose2d):
            nn.init.kaiming_normal_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


class ModalityEncoder(nn.Module):
    """Base class: maps one modality (B, *input_shape) to a Gaussian expert (B, d)."""

    modality: str = ""
    #: per-sample input shape (the batch contract's)
    input_shape: tuple[int, ...] = ()

    def __init__(self, latent_dim: int = LATENT_DIM) -> None:
        super().__init__()
        self.latent_dim = latent_dim

    @property
    def output_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-sample output shapes: the expert's mean and variance, and the raw 2d vector."""
        return {"mean": (self.latent_dim,), "var": (self.latent_dim,), "raw": (2 * self.latent_dim,)}

    def raw(self, x: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, x: torch.Tensor) -> Gaussian:
        return gaussian_from_raw(self.raw(x))


class ImageEncoder(ModalityEncoder):
    """Conv stack at stride 2 (128 → 2 px) then a linear layer to 2d; keeps the feature maps.

    RGB: channels 16, 32, 64, 64, 128, d with kernels 7, 5, 5, 3, 3, 3.
    Depth: channels 32, 64, 64, 64, 128, d with kernels 3, 3, 4, 3, 3, 3.
    """

    def __init__(self, in_channels: int, channels, kernels, latent_dim: int = LATENT_DIM) -> None:
        super().__init__(latent_dim)
        chans = [in_channels, *channels[:-1], latent_dim]
        self.convs = nn.ModuleList(
            conv2d(chans[i], chans[i + 1], kernels[i], stride=2) for i in range(len(kernels))
        )
        self.skip_channels = tuple(chans[1:])
        spatial = BATCH_SHAPES["rgb"][-1] // 2 ** len(kernels)
        self.linear = nn.Linear(latent_dim * spatial * spatial, 2 * latent_dim)
        init_weights(self)

    def forward_with_skips(self, x: torch.Tensor) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """Returns (raw (B, 2d), feature maps of every conv layer)."""
        skips = []
        x = x.contiguous(memory_format=torch.channels_last)  # ~2x faster convs on CPU (oneDNN)
        for conv in self.convs:
            x = conv(x)
            skips.append(x)
        return self.linear(x.flatten(1)), tuple(skips)

    def raw(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with_skips(x)[0]


class RGBEncoder(ImageEncoder):
    modality = "rgb"
    input_shape = BATCH_SHAPES["rgb"]

    def __init__(self, latent_dim: int = LATENT_DIM) -> None:
        super().__init__(3, (16, 32, 64, 64, 128, latent_dim), (7, 5, 5, 3, 3, 3), latent_dim)


class DepthEncoder(ImageEncoder):
    modality = "depth"
    input_shape = BATCH_SHAPES["depth"]

    def __init__(self, latent_dim: int = LATENT_DIM) -> None:
        super().__init__(1, (32, 64, 64, 64, 128, latent_dim), (3, 3, 4, 3, 3, 3), latent_dim)


class ForceEncoder(ModalityEncoder):
    """5-layer 2-D CNN on the F/T history as a one-channel (1, 32, 6) image.

    Strides halve the time axis every layer and the F/T axis twice:
    (1,32,6) → (16,16,6) → (32,8,6) → (64,4,3) → (128,2,2) → (d,1,1) → linear 2d.
    """

    modality = "force"
    input_shape = BATCH_SHAPES["force"]

    def __init__(self, latent_dim: int = LATENT_DIM) -> None:
        super().__init__(latent_dim)
        spec = [  # (c_in, c_out, stride)
            (1, 16, (2, 1)),
            (16, 32, (2, 1)),
            (32, 64, (2, 2)),
            (64, 128, (2, 2)),
            (128, latent_dim, (2, 2)),
        ]
        layers = []
        for c_in, c_out, stride in spec:
            layers += [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.LeakyReLU(0.1, inplace=True)]
        self.convs = nn.Sequential(*layers)
        self.linear = nn.Linear(latent_dim, 2 * latent_dim)
        init_weights(self)

    def raw(self, x: torch.Tensor) -> torch.Tensor:
        x = x.unsqueeze(1).contiguous(memory_format=torch.channels_last)
        return self.linear(self.convs(x).flatten(1))


class ProprioEncoder(ModalityEncoder):
    """MLP P → 32 → 64 → 128 → 2d (LeakyReLU 0.1)."""

    modality = "proprio"
    input_shape = BATCH_SHAPES["proprio"]

    def __init__(self, latent_dim: int = LATENT_DIM) -> None:
        super().__init__(latent_dim)
        dims = [self.input_shape[0], 32, 64, 128]
        layers = []
        for a, b in zip(dims[:-1], dims[1:], strict=False):
            layers += [nn.Linear(a, b), nn.LeakyReLU(0.1, inplace=True)]
        self.mlp = nn.Sequential(*layers)
        self.linear = nn.Linear(128, 2 * latent_dim)

    def raw(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(self.mlp(x))


ENCODERS: dict[str, type[ModalityEncoder]] = {
    "rgb": RGBEncoder,
    "depth": DepthEncoder,
    "force": ForceEncoder,
    "proprio": ProprioEncoder,
}


def make_encoders(latent_dim: int = LATENT_DIM) -> nn.ModuleDict:
    """One encoder per modality, keyed by modality name."""
    return nn.ModuleDict({name: cls(latent_dim) for name, cls in ENCODERS.items()})
