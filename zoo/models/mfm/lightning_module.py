"""MFM (factorized Wasserstein autoencoder baseline) as a LightningModule."""

from __future__ import annotations

from zoo.models.lightning_base import ZooLightningModule
from zoo.models.mfm.torch_model import MFM


class MFMLightningModule(ZooLightningModule):
    family = "mfm"

    def build_net(self, model, fusion):
        fusion_name, fusion_kwargs = self.fusion_args(fusion)
        kwargs = {k: v for k, v in model.items() if k not in ("name", "family")}
        return MFM(fusion=fusion_name, fusion_kwargs=fusion_kwargs, **kwargs)
