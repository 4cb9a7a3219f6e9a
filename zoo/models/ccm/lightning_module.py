"""CCM and its ablations (recon_ccm, ss_ccm, ccm_no_dist, ccm_no_force) as one LightningModule.

The ablations differ only in the model config (``configs/model/<name>.yaml``):
``reconstruction`` / ``self_supervised`` switches, loss ``weights``, ``zero_force`` and, for
``ss_ccm``, ``detector_checkpoint`` (the Recon CCM checkpoint detection uses; carried only).
"""

from __future__ import annotations

from zoo.models.ccm.torch_model import CCM
from zoo.models.lightning_base import ZooLightningModule

#: model-config keys that are not CCM constructor arguments
_META_KEYS = ("name", "family", "detector_checkpoint")


class CCMLightningModule(ZooLightningModule):
    family = "ccm"

    def build_net(self, model, fusion):
        fusion_name, fusion_kwargs = self.fusion_args(fusion)
        kwargs = {k: v for k, v in model.items() if k not in _META_KEYS}
        return CCM(fusion=fusion_name, fusion_kwargs=fusion_kwargs, **kwargs)

    @property
    def detector_checkpoint(self) -> str | None:
        """SS CCM: path of the Recon CCM checkpoint used for corruption detection."""
        return self.hparams["model"].get("detector_checkpoint")
