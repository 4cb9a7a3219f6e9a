"""The LightningModule every zoo model shares: logging, optimisers, checkpointed state, public API.

Checkpointed besides the weights: ``normalizer`` (:class:`SensorNormalizer`, training-split
stats) and ``robot_mask`` ((1,128,128) bool buffer, union of robot pixels), both copied from the
DataModule in ``setup("fit")``; and the hyperparameters — plain dicts/str only, so a checkpoint
loads with ``torch.load(weights_only=True)`` (see :func:`zoo.load_model`).

Logged under the same tags by every model: ``train/<term>``, ``val/<term>`` (unweighted loss
terms, plus ``loss``: the weighted total), ``val/latent_distance/<modality>`` (mean
||z − z'_m||² with m dropped), and ``val/reconstruction`` image grids (rows: RGB, its
reconstruction, depth, its reconstruction; first 4 validation samples).
"""

from __future__ import annotations

from collections.abc import Mapping

import lightning as L
import torch
from hydra.utils import instantiate
from lightning.fabric.utilities.apply_func import move_data_to_device
from omegaconf import DictConfig, ListConfig, OmegaConf

from zoo.datamodules.contract import DROPPABLE, IMAGE_SIZE, validate_batch
from zoo.datamodules.normalization import SensorNormalizer
from zoo.errors import ZooError
from zoo.models.checkpoints import load_model
from zoo.models.components.base import ZooModel
from zoo.models.correction import MIN_SAMPLES, RefusionCorrection
from zoo.models.detection import (
    Detection,
    ThresholdFitter,
    detection_features,
    reconstruction_errors,
)

DEFAULT_OPTIMIZER = {"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-4, "betas": [0.9, 0.999]}


def _plain(x):
    """OmegaConf containers → plain dict/list (weights_only-safe checkpoints)."""
    if isinstance(x, DictConfig | ListConfig):
        return OmegaConf.to_container(x, resolve=True)
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    return x


class ZooLightningModule(L.LightningModule):
    family = ""

    def __init__(self, model: Mapping, fusion: Mapping, optimizer: Mapping | None = None,
                 config: Mapping | None = None) -> None:
        super().__init__()
        model, fusion = _plain(model), _plain(fusion)
        optimizer = _plain(optimizer) if optimizer is not None else dict(DEFAULT_OPTIMIZER)
        config = _plain(config) if config is not None else None
        self.save_hyperparameters({"model": model, "fusion": fusion, "optimizer": optimizer, "config": config})
        self.net: ZooModel = self.build_net(model, fusion)
        self.net.to(memory_format=torch.channels_last)  # conv weights NHWC: oneDNN's fast path
        self.normalizer = SensorNormalizer()
        self.register_buffer("robot_mask", torch.ones(1, IMAGE_SIZE, IMAGE_SIZE, dtype=torch.bool))
        #: OOD thresholds (NaN until :class:`~zoo.models.detection.ThresholdCallback` fits them)
        self.thresholds = ThresholdFitter(modalities=self.net.detectable)
        #: the learned re-fusion correction (beyond the paper): identity until fitted (CorrectionCallback after
        #: zoo.fit, or zoo.refit correction.fit=true)
        self.correction = RefusionCorrection(self.net.modalities)
        # the SS CCM's Recon CCM detector, loaded on first use; kept outside the module tree (no
        # submodule registration) so its weights never enter this model's state dict/checkpoint
        object.__setattr__(self, "_detector", None)
        self._val_images: dict | None = None
        self._drop_generator = torch.Generator().manual_seed(int((config or {}).get("seed", 0) or 0))

    # --- construction -----------------------------------------------------------------------
    def build_net(self, model: dict, fusion: dict) -> ZooModel:  # pragma: no cover - abstract
        raise NotImplementedError

    @staticmethod
    def fusion_args(fusion: Mapping) -> tuple[str, dict]:
        fusion = dict(fusion)
        return fusion.pop("name"), fusion

    @property
    def model_name(self) -> str:
        return self.hparams["model"]["name"]

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.net.parameters())

    def setup(self, stage: str) -> None:
        if stage != "fit" or self._trainer is None:
            return
        dm = getattr(self.trainer, "datamodule", None)
        if dm is None:
            return
        norm = getattr(dm, "normalizer", None)
        if norm is not None and getattr(norm, "fitted", True):
            self.normalizer.load_state_dict(norm.state_dict())
        mask = getattr(dm, "robot_mask", None)
        if mask is not None:
            mask = torch.as_tensor(mask).to(torch.bool).reshape(1, IMAGE_SIZE, IMAGE_SIZE)
            self.robot_mask.copy_(mask.to(self.robot_mask.device))

    # --- public API (docs/architecture.md, §3) ---------------------------------------------
    def normalize(self, raw: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Raw sensors → contract tensors with the training-split statistics of this checkpoint."""
        return self.normalizer(raw)

    def encode_experts(self, batch, modalities=None):
        """One encoder pass (see :class:`zoo.models.components.base.Experts`)."""
        keys = self.net.modalities if modalities is None else tuple(modalities)
        validate_batch(batch, keys)
        return self.net.encode_experts(batch, keys)

    def fuse(self, experts, drop=()) -> torch.Tensor:
        """(B, 128) state from :meth:`encode_experts` output, leaving ``drop`` out."""
        return self.net.fuse(experts, drop)

    def encode(self, batch, drop=(), return_info: bool = False):
        """(B, 128) fused posterior mean (MFM: discriminative code) without ``drop``.

        Non-finite sensor tensors make that sample's expert missing; the report is returned with
        ``return_info=True`` and kept in ``model.last_nonfinite``.
        """
        return self.net.encode(batch, drop, return_info=return_info)

    @property
    def last_nonfinite(self) -> dict[str, torch.Tensor]:
        return self.net.last_nonfinite

    def reconstruct(self, batch, drop=()) -> dict[str, torch.Tensor]:
        """rgb (B,3,128,128), depth (B,1,128,128), force (B,32,3) from the fused state."""
        return self.net.reconstruct(batch, self.robot_mask, drop)

    def reconstruction_errors(self, batch, drop=(), experts=None) -> dict[str, torch.Tensor]:
        """Per-sample L2 errors of the detectable modalities (:func:`zoo.models.detection.reconstruction_errors`):
        rgb (B,), depth (B,), force (B,3); +inf where the input is non-finite. ``experts``: reuse an
        encoder pass."""
        if experts is None:
            rec = self.reconstruct(batch, drop)
        else:
            rec = self.net.reconstruct_from_experts(experts, self.robot_mask, drop)
        rec = {m: v for m, v in rec.items() if m in self.net.detectable}
        return reconstruction_errors(batch, rec)

    # --- detect → reject → correct (docs/architecture.md, §3) -------------------------------
    @property
    def detector(self) -> ZooLightningModule:
        """The model whose reconstructions and thresholds detect corruption: itself, or for SS CCM
        the Recon CCM checkpoint named in ``model.detector_checkpoint`` (loaded once)."""
        if getattr(self.net, "has_reconstruction", True):
            return self
        if self._detector is None:
            path = self.hparams["model"].get("detector_checkpoint")
            if not path:
                raise ZooError(
                    f"{self.model_name} has no reconstruction decoders: set model.detector_checkpoint to a "
                    "Recon CCM checkpoint (…/checkpoints/last.ckpt) to detect corruption"
                )
            object.__setattr__(self, "_detector", load_model(path, map_location=self.device))
        return self._detector

    def detection_features(self, batch, features=None, experts=None, local=None,
                           memory=None) -> dict[str, dict[str, torch.Tensor]]:
        """``{m: {feature: (B,)}}`` (:func:`zoo.models.detection.detection_features`; default: what
        this model's thresholds score) from one encoder pass (``experts``: reuse one; ``local`` /
        ``memory``: the per-location statistics / cells of the ``local_*`` / ``novelty`` features,
        default this model's)."""
        if features is None:
            features = self.thresholds.features_needed()
        features = {m: tuple(fs) for m, fs in dict(features).items() if m in self.net.detectable}
        if experts is None:
            experts = self.encode_experts(batch)
        return detection_features(self, batch, experts, features, local=local, memory=memory)

    def detection_scores(self, batch, experts=None) -> dict[str, torch.Tensor]:
        """Per-modality scores the thresholds are applied to (the ``detection.score`` they were
        fitted under): ``fused``: :meth:`reconstruction_errors`; otherwise standardised (B,)."""
        fitter = self.thresholds
        if fitter.recipe.legacy:
            return self.reconstruction_errors(batch, experts=experts)
        return fitter.scores_from_features(self.detection_features(batch, experts=experts))

    def detect(self, batch, experts=None, score: str | None = None) -> Detection:
        """Per-modality scores and flags and the rejected modality (see :class:`Detection`).
        ``score``: the ``detection.score`` expected (:class:`~zoo.models.detection.ScoreMismatch`
        when the thresholds were fitted under another); None: the fitted one."""
        detector = self.detector
        if detector is not self:
            experts = None  # another model: its own encoder pass
        detector.thresholds.check_score(score)
        scores = detector.detection_scores(batch, experts=experts)
        proprio_finite = torch.isfinite(batch["proprio"]).flatten(1).all(dim=1)
        usable = None
        if experts is not None:  # the encoder pass knows which experts are usable
            usable = torch.stack(list(experts.present.values()), dim=1).any(dim=1)
        with torch.no_grad():
            return detector.thresholds.detect(scores, proprio_finite=proprio_finite, usable=usable)

    def correct(self, experts, modality: str) -> torch.Tensor:
        """(B, 128) state without ``modality``: the re-fusion of the others (the paper's correction),
        then :attr:`correction`'s learned map where one is fitted (:mod:`zoo.models.correction`)."""
        return self.correction.apply(experts, self.fuse(experts, drop=(modality,)), modality)

    @torch.no_grad()
    def fit_correction(self, batches, lam: float = 1.0, min_samples: int = MIN_SAMPLES, kind: str = "ridge",
                       mlp: dict | None = None) -> dict[str, int]:
        """Fit :attr:`correction` (:class:`~zoo.models.correction.RefusionCorrection`, ``kind`` ridge | mlp)
        on clean normalised batches, e.g. the training split's loader; returns {modality: samples used}."""
        def passes():
            for batch in batches:
                batch = move_data_to_device(batch, self.device)
                experts = self.encode_experts(batch)
                yield experts, self.fuse(experts), {m: self.fuse(experts, drop=(m,)) for m in self.correction.droppable}
        return self.correction.fit(passes(), lam, min_samples, kind=kind, mlp=mlp)

    def compensate(self, batch, score: str | None = None, experts=None) -> tuple[torch.Tensor, Detection]:
        """Detect → reject → correct in one encoder pass: (z (B,128), detection).

        Each sample's rejected modality is left out of the fusion (:meth:`correct`); a clean sample
        gets the full-modality z. Samples with no usable modality (no expert, proprio included, is
        finite) get NaN rows (``det.unusable``) — as :meth:`encode` gives them. ``experts``: reuse
        an :meth:`encode_experts` pass of ``batch``.
        """
        experts = self.encode_experts(batch) if experts is None else experts
        det = self.detect(batch, experts=experts, score=score)
        z = self.fuse(experts)
        for index, modality in enumerate(DROPPABLE):
            rejected = det.rejected == index
            if bool(rejected.any()):
                z = torch.where(rejected[:, None], self.correct(experts, modality), z)
        z = torch.where(det.unusable[:, None], torch.full_like(z, float("nan")), z)
        return z, det

    # --- training ---------------------------------------------------------------------------
    def forward(self, batch, drop=()):
        return self.encode(batch, drop)

    def _log_terms(self, prefix: str, terms: dict, batch_size: int, on_step: bool) -> None:
        for k, v in terms.items():
            self.log(f"{prefix}/{k}", v.detach(), on_step=on_step, on_epoch=not on_step, batch_size=batch_size,
                     prog_bar=(k == "loss"), sync_dist=not on_step)

    def training_step(self, batch, batch_idx):
        b = validate_batch(batch)
        terms, _ = self.net.losses(batch, self.robot_mask, generator=self._drop_generator)
        self._log_terms("train", terms, b, on_step=True)
        return terms["loss"]

    def validation_step(self, batch, batch_idx):
        b = validate_batch(batch)
        terms, extras = self.net.losses(batch, self.robot_mask, sample=False, all_distances=True)
        self._log_terms("val", terms, b, on_step=False)
        for m, d in extras["distances"].items():
            self.log(f"val/latent_distance/{m}", d, on_epoch=True, batch_size=b, sync_dist=True)
        if batch_idx == 0 and "recon" in extras:
            n = min(4, b)
            self._val_images = {
                "rgb": batch["rgb"][:n].detach().cpu(),
                "rgb_recon": extras["recon"]["rgb"]["full"][:n].detach().cpu(),
                "depth": batch["depth"][:n].detach().cpu(),
                "depth_recon": extras["recon"]["depth"]["full"][:n].detach().cpu(),
            }
        return terms["loss"]

    def on_validation_epoch_end(self) -> None:
        images, self._val_images = self._val_images, None
        if images is None or self.logger is None or self.trainer.sanity_checking:
            return
        experiment = getattr(self.logger, "experiment", None)
        if not hasattr(experiment, "add_image"):
            return
        rows = []
        for key in ("rgb", "rgb_recon", "depth", "depth_recon"):
            x = images[key].clamp(0, 1)
            if x.shape[1] == 1:
                x = x.expand(-1, 3, -1, -1)
            rows.append(torch.cat(list(x), dim=2))  # (3, H, n·W)
        experiment.add_image("val/reconstruction", torch.cat(rows, dim=1), self.global_step)

    def configure_optimizers(self):
        return instantiate(dict(self.hparams["optimizer"]))(self.parameters())


def latent_distance_tags() -> list[str]:
    return [f"val/latent_distance/{m}" for m in DROPPABLE]
