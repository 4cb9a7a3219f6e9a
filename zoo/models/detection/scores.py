"""Detection scores: what is thresholded, per modality (``detection.score=``).

Everything starts from one encoder pass (:class:`~zoo.models.components.base.Experts`):

* **features** (:func:`detection_features`), per modality and sample, +inf where the modality's
  input is non-finite:

  ==============  ==========================================================================
  ``err``         mean squared reconstruction error decoded from the fused z (the paper's);
                  rgb/depth (B,), force (B,3): per force dim (Fx, Fy, Fz) over the 32 steps
  ``err_loo``     the same, decoded from z′(−m): the experts re-fused *without* m, i.e. how
                  far m is from what the other sensors predict for it (crossmodal)
  ``mask``        rgb/depth: the fused-z error over the robot-mask pixels only
  ``mask_loo``    rgb/depth: the z′(−m) error over the robot-mask pixels
  ``ssim``        rgb/depth: 1 − SSIM (7×7 box window, 2×-downsampled images) of the fused-z
                  reconstruction: structure, not brightness — for lighting changes
  ``ssim_loo``    1 − SSIM of the z′(−m) reconstruction
  ``contrast``    ``err_loo / err``: how much better m reconstructs when it is fused in
  ``patch``       rgb/depth: the worst 16×16 window (stride 8) of the fused-z squared error:
                  a local fault (a box, a hole) that the whole-image mean dilutes
  ``patch_loo``   the same window of the z′(−m) error: a local fault compared with what the
                  other sensors (proprioception places the arm) predict there, which z′ cannot
                  have absorbed from the faulty input
  ``intensity``   rgb/depth: the input's mean value, no decoding: exposure / calibration
                  (two-sided: too dark and too bright)
  ``local_*``     rgb/depth: ``local_residual``, ``local_error``, ``local_input`` — the worst 8 px
                  window of the fused-z residual, squared error and input, each standardised per
                  image location by clean training statistics (:mod:`zoo.models.detection.local`)
  ``novelty``     rgb/depth: the worst 12 px window of each 4 px cell's distance to the nearest
                  clean training cell at the same location; force: the median over the window's
                  steps of each 6-D reading's distance to the nearest clean training reading; no
                  decoding (:mod:`zoo.models.detection.memory`)
  ``pose``        rgb/depth: the image against the clean training frames whose end effector was
                  nearest to where proprioception puts it (worst 16 px window of the per-cell
                  distance to the nearest of them): a stale frame shows the arm elsewhere
  ``texture``     rgb/depth: the same neighbours' per-cell log high-frequency energy against the
                  input's (worst 16 px window of the smallest absolute log ratio): noise, dead
                  pixels, speckle and compression add fine detail, blur removes it
  ``range``       force: max − min over the whole window (every step and dim), no decoding:
                  a dead sensor reports one value on every channel (two-sided: also a burst)
  ``roughness``   force: the std of the step-to-step differences over the window (every dim), no
                  decoding: a frozen sensor repeats one reading (two-sided: also noise)
  ==============  ==========================================================================

* **scores** (:data:`SCORES`): a recipe per modality. ``fused`` is the paper's rule unchanged:
  the ``err`` values themselves (force per dim, 2-of-3 vote) and a z-score tie-break. Every
  other recipe standardises ``log(feature)`` with robust statistics of *clean training* samples
  (median and 1.4826·MAD, fitted with the thresholds and checkpointed) and takes, per modality,
  the maximum over its terms; a two-sided term (``±``) scores ``|z|``: a fault can make an input
  "too easy" (a constant force window, a smooth image) and an error lower than clean data ever
  has is out of distribution too. The result is one scalar per modality in σ units, so scores
  of different modalities are comparable (the rejected modality is chosen by the margin over its
  threshold, in those units).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ConfigError
from zoo.models.components.decoders import compose_masked
from zoo.models.detection.local import LOCAL_FEATURES, local_maps
from zoo.models.detection.memory import MEMORY_FEATURES, POSE_FEATURES

__all__ = ["FEATURES", "SCORES", "DEFAULT_SCORE", "ScoreRecipe", "reconstruction_errors", "ReconstructionErrors",
           "detection_features", "image_maps", "check_score"]

#: Force dims the decoder reconstructs (Fx, Fy, Fz).
FORCE_RECON_DIMS = 3
IMAGE_FEATURES = ("err", "err_loo", "mask", "mask_loo", "ssim", "ssim_loo", "contrast", "patch", "patch_loo",
                  "intensity", *LOCAL_FEATURES, *MEMORY_FEATURES)
FORCE_FEATURES = ("err", "err_loo", "contrast", "range", "roughness", "novelty")
#: modality -> the features :func:`detection_features` can compute for it
FEATURES: dict[str, tuple[str, ...]] = {"rgb": IMAGE_FEATURES, "depth": IMAGE_FEATURES, "force": FORCE_FEATURES}
_LOO = {"err_loo", "mask_loo", "ssim_loo", "contrast", "patch_loo"}
_FUSED = {"err", "mask", "ssim", "contrast", "patch", *LOCAL_FEATURES}
#: the patch feature's window and stride (px): about the size of the smallest box fault (15 px)
PATCH, PATCH_STRIDE = 16, 8


@dataclass(frozen=True)
class ScoreRecipe:
    """Per modality: ``(feature, two_sided)`` terms; the modality's score is the max over them of
    the standardised log-feature (``|z|`` for a two-sided term). ``legacy``: the paper's rule.
    ``scale``: how a term is standardised on clean training data — ``mad`` (1.4826·MAD) or
    ``tail`` (its clean 99% deviation at 2.326 units: a term with a heavy clean tail, e.g. the image
    mean of a moving scene, cannot push clean scores above those of a term that separates well)."""

    terms: Mapping[str, tuple[tuple[str, bool], ...]]
    doc: str
    legacy: bool = False
    scale: str = "mad"

    def features(self, m: str) -> tuple[str, ...]:
        return tuple(f for f, _ in self.terms.get(m, ()))


def _same(terms) -> dict[str, tuple[tuple[str, bool], ...]]:
    return {m: tuple(terms) for m in DROPPABLE}


#: force's terms under the consistency scores: fused-z error, max − min ±, reading novelty, roughness ±
_CONSISTENCY_FORCE = (("err", False), ("range", True), ("novelty", False), ("roughness", True))

#: ``detection.score=`` choices
SCORES: dict[str, ScoreRecipe] = {
    "fused": ScoreRecipe(_same([("err", False)]), "the paper's: MSE from the fused z, force 2-of-3 per-dim vote",
                         legacy=True),
    "fused_z": ScoreRecipe(_same([("err", False)]), "standardised log MSE from the fused z"),
    "loo": ScoreRecipe(_same([("err_loo", False)]), "crossmodal leave-one-out: MSE of m decoded from z′(−m)"),
    "contrast": ScoreRecipe(_same([("contrast", False)]), "LOO error over fused error"),
    "loo_fused": ScoreRecipe(_same([("err_loo", False), ("err", False)]), "max of the LOO and fused terms"),
    "loo_fused_2s": ScoreRecipe(_same([("err_loo", True), ("err", True)]), "the same, two-sided"),
    "crossmodal": ScoreRecipe(
        {"rgb": (("err_loo", False), ("mask_loo", False), ("ssim_loo", False), ("err", True), ("ssim", True)),
         "depth": (("err_loo", False), ("mask_loo", False), ("ssim_loo", False)),
         "force": (("err_loo", False), ("err", False))},
        "per modality: the LOO errors (full, robot-mask, SSIM) one-sided; rgb's fused errors two-sided "
        "(blur, noise and compression make an image too easy); force's fused error one-sided"),
    "crossmodal_2s": ScoreRecipe(
        {"rgb": (("err_loo", False), ("mask_loo", False), ("ssim_loo", False), ("err", True), ("ssim", True)),
         "depth": (("err_loo", False), ("mask_loo", False), ("ssim_loo", False), ("err", True), ("ssim", True)),
         "force": (("err_loo", False), ("err", True))},
        "LOO errors (full, robot-mask, SSIM) one-sided, every fused error two-sided"),
    "sensor": ScoreRecipe(
        {"rgb": (("err", False), ("patch", False), ("ssim", True), ("intensity", True)),
         "depth": (("err", False), ("patch", False), ("intensity", True)),
         "force": (("err", False), ("range", True))},
        "beyond the paper: the paper's fused-z error plus a local one (worst 16×16 window) and sensor-health "
        "statistics of the input itself (image mean two-sided; rgb SSIM two-sided; force max − min two-sided), "
        "each term scaled by its clean tail", scale="tail"),
    "local": ScoreRecipe(
        {"rgb": (("local_residual", False), ("local_error", False), ("local_input", False)),
         "depth": (("local_residual", False), ("local_error", False), ("local_input", False)),
         "force": (("err", False), ("range", True))},
        "beyond the paper: per image location, the worst 8 px window of the fused-z residual, squared error "
        "and input, standardised by clean training statistics of that location (the camera is fixed); force "
        "as in sensor (fused-z error, max − min two-sided); each term scaled by its clean tail", scale="tail"),
    "novelty": ScoreRecipe(
        {"rgb": (("novelty", False),), "depth": (("novelty", False),),
         "force": (("err", False), ("range", True))},
        "beyond the paper: per image location, the distance of the input's cells to the nearest clean training "
        "cell there (a memory bank; no decoding); force as in local; each term scaled by its clean tail",
        scale="tail"),
    "local_novelty": ScoreRecipe(
        {"rgb": (("local_residual", False), ("local_error", False), ("local_input", False), ("novelty", False)),
         "depth": (("local_residual", False), ("local_error", False), ("local_input", False), ("novelty", False)),
         "force": (("err", False), ("range", True))},
        "beyond the paper: the local terms and novelty together (max over them)", scale="tail"),
    "consistency": ScoreRecipe(
        {m: (("novelty", False), ("pose", False)) for m in ("rgb", "depth")} | {"force": _CONSISTENCY_FORCE},
        "beyond the paper: the input against memories of clean training data, no image decoding — per image "
        "location (novelty) and with the end effector where proprioception puts it (pose: a stale frame); "
        "force readings against the clean readings (novelty: offsets, drift, gain), plus force's fused-z "
        "error, max − min and step-to-step roughness (both two-sided: a frozen sensor)", scale="tail"),
    "consistency_texture": ScoreRecipe(
        {m: (("novelty", False), ("pose", False), ("texture", False)) for m in ("rgb", "depth")}
        | {"force": _CONSISTENCY_FORCE},
        "beyond the paper: consistency plus the images' fine detail against the clean frames of the same "
        "end-effector position (texture: noise, dead pixels, speckle, compression, blur)", scale="tail"),
}
DEFAULT_SCORE = "fused"  # the paper's; see configs/fit.yaml for the in-loop comparison


def check_score(score: str) -> str:
    if score not in SCORES:
        raise ConfigError(f"detection.score: unknown score {score!r}; valid scores: {list(SCORES)}")
    return score


# --- errors ------------------------------------------------------------------------------------
def _nonfinite_per_sample(x: Tensor) -> Tensor:
    return ~torch.isfinite(x).flatten(1).all(dim=1)


def _inf_where(bad: Tensor, err: Tensor) -> Tensor:
    if err.dim() > 1:
        bad = bad[:, None].expand_as(err)
    return torch.where(bad | ~torch.isfinite(err), torch.full_like(err, float("inf")), err)


def reconstruction_errors(batch: Mapping[str, Tensor], recon: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Per-sample mean squared reconstruction errors for the modalities present in ``recon``.

    ``recon``: rgb (B,3,H,W), depth (B,1,H,W), force (B,32,3) (a (B,32,6) reconstruction is cut to
    its first 3 dims). Returns rgb (B,), depth (B,), force (B,3). A non-finite input anywhere in a
    modality (or a non-finite error) gives that modality's sample error +inf (all 3 force dims).
    """
    out: dict[str, Tensor] = {}
    for m in DROPPABLE:
        if m not in recon:
            continue
        if m not in batch:
            raise ValueError(f"reconstruction has {m!r} but the batch does not; batch keys: {sorted(batch)}")
        x, r = batch[m], recon[m]
        bad = _nonfinite_per_sample(x)
        if m == "force":
            target = x[..., :FORCE_RECON_DIMS]
            r = r[..., :FORCE_RECON_DIMS]
            err = ((torch.nan_to_num(target) - r) ** 2).mean(dim=1)  # (B, 3)
        else:
            err = ((torch.nan_to_num(x) - r) ** 2).flatten(1).mean(dim=1)  # (B,)
        out[m] = _inf_where(bad, err)
    return out


class ReconstructionErrors(nn.Module):
    """Module form of :func:`reconstruction_errors`: ``forward(batch, recon) -> dict``."""

    def forward(self, batch: Mapping[str, Tensor], recon: Mapping[str, Tensor]) -> dict[str, Tensor]:
        return reconstruction_errors(batch, recon)


def _masked_mse(x: Tensor, r: Tensor, mask: Tensor) -> Tensor:
    m = mask.to(x.dtype).reshape(1, 1, *x.shape[-2:])
    denom = (m.sum() * x.shape[1]).clamp_min(1.0)
    return (((x - r) ** 2) * m).flatten(1).sum(dim=1) / denom


def _one_minus_ssim(x: Tensor, r: Tensor, window: int = 7) -> Tensor:
    """(B,) 1 − mean SSIM (Wang et al. 2004, C1 = 0.01², C2 = 0.03², data range 1) over a
    ``window``×``window`` box window, on images 2×-downsampled first (structure at the scale of the
    scene's parts; ~10× cheaper than a Gaussian window at full size on a CPU)."""
    x, r = F.avg_pool2d(x.float().clamp(0, 1), 2), F.avg_pool2d(r.float(), 2)

    def blur(t):
        return F.avg_pool2d(t, window, stride=1)

    c1, c2 = 0.01**2, 0.03**2
    mx, my = blur(x), blur(r)
    sxx, syy, sxy = blur(x * x) - mx * mx, blur(r * r) - my * my, blur(x * r) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return (1.0 - s.flatten(1).mean(dim=1)).clamp_min(0.0)


def _worst_patch(x: Tensor, r: Tensor) -> Tensor:
    """(B,) the largest mean squared error over :data:`PATCH`-px windows (stride :data:`PATCH_STRIDE`)."""
    e = ((x.float() - r.float()) ** 2).mean(dim=1, keepdim=True)
    return F.avg_pool2d(e, PATCH, stride=PATCH_STRIDE).flatten(1).amax(dim=1)


def _per_modality_decoders(model, m: str) -> bool:
    net = model.net
    decoders = getattr(net, "decoders", None)
    return decoders is not None and m in decoders and hasattr(net, "posterior")


def _decode_one(model, experts, m: str, drop: tuple[str, ...]) -> Tensor:
    """Modality m's reconstruction from the experts fused without ``drop`` (CCM: m's decoder only)."""
    if _per_modality_decoders(model, m):
        out = model.net.decoders[m](model.net.fuse(experts, drop))
        return out if m == "force" else compose_masked(out, model.robot_mask)
    return model.net.reconstruct_from_experts(experts, model.robot_mask, drop)[m]


def _fused_reconstructions(model, experts, modalities) -> dict[str, Tensor]:
    """The fused-z reconstructions of ``modalities`` only: a model with a decoder per modality
    (CCM) runs just those (the 128² image decoders are most of a detection pass's cost, and a
    score such as ``novelty`` needs force's alone); otherwise one full decode."""
    if not modalities:
        return {}
    if all(_per_modality_decoders(model, m) for m in modalities):
        return {m: _decode_one(model, experts, m, ()) for m in modalities}
    return model.net.reconstruct_from_experts(experts, model.robot_mask)


def image_maps(model, batch: Mapping[str, Tensor], modalities) -> dict[str, dict[str, Tensor]]:
    """``{m: local_maps(x_m, x̂_m)}`` for the image ``modalities`` of a clean batch (one encoder pass,
    fused-z reconstructions): what :class:`~zoo.models.detection.local.LocalStatistics` is fitted on."""
    fused = model.net.reconstruct_from_experts(model.encode_experts(batch), model.robot_mask)
    return {m: local_maps(torch.nan_to_num(batch[m], nan=0.0, posinf=0.0, neginf=0.0), fused[m]) for m in modalities}


def detection_features(model, batch: Mapping[str, Tensor], experts, features: Mapping[str, tuple[str, ...]],
                       local=None, memory=None) -> dict[str, dict[str, Tensor]]:
    """``{m: {feature: (B,) or force err (B,3)}}`` for the requested ``features`` (see the module
    docstring) from one encoder pass of ``model`` (a zoo LightningModule with reconstruction).
    ``local``: the :class:`~zoo.models.detection.local.LocalStatistics` the ``local_*`` features are
    standardised with and ``memory`` the :class:`~zoo.models.detection.memory.CleanMemory` of the
    ``novelty`` / ``pose`` / ``texture`` features (None: ``model.thresholds``' own; a threshold fit
    passes the ones it fits)."""
    fused = _fused_reconstructions(model, experts, [m for m, fs in features.items() if set(fs) & _FUSED])
    mask = model.robot_mask
    neighbours = None  # the pose memory's nearest frames: searched once, for every pose feature and modality
    out: dict[str, dict[str, Tensor]] = {}
    for m, fs in features.items():
        if not fs:
            continue
        unknown = set(fs) - set(FEATURES[m])
        if unknown:
            raise ValueError(f"unknown {m} detection features {sorted(unknown)}; valid: {list(FEATURES[m])}")
        x = batch[m]
        bad = _nonfinite_per_sample(x)
        x = torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        loo = _decode_one(model, experts, m, (m,)) if set(fs) & _LOO else None
        res: dict[str, Tensor] = {}

        def mse(r, x=x, m=m):
            if m == "force":
                return ((x[..., :FORCE_RECON_DIMS] - r[..., :FORCE_RECON_DIMS]) ** 2).mean(dim=1)
            return ((x - r) ** 2).flatten(1).mean(dim=1)

        wanted_local = [f for f in fs if f in LOCAL_FEATURES]
        if wanted_local:
            stats = model.thresholds.local if local is None else local
            res.update(stats.features(m, local_maps(x, fused[m]), wanted_local))
        for f in fs:
            if f in LOCAL_FEATURES:
                res[f] = _inf_where(bad, res[f].float())
                continue
            if f == "err":
                v = mse(fused[m])
            elif f == "err_loo":
                v = mse(loo)
            elif f == "contrast":
                num, den = mse(loo), mse(fused[m])
                if m == "force":
                    num, den = num.mean(dim=1), den.mean(dim=1)
                v = num / den.clamp_min(1e-12)
            elif f == "mask":
                v = _masked_mse(x, fused[m], mask)
            elif f == "mask_loo":
                v = _masked_mse(x, loo, mask)
            elif f == "ssim":
                v = _one_minus_ssim(x, fused[m])
            elif f == "patch":
                v = _worst_patch(x, fused[m])
            elif f == "patch_loo":
                v = _worst_patch(x, loo)
            elif f == "intensity":
                v = x.flatten(1).mean(dim=1)
            elif f == "range":
                v = x.flatten(1).amax(dim=1) - x.flatten(1).amin(dim=1)
            elif f == "roughness":
                v = x.diff(dim=1).flatten(1).std(dim=1)
            elif f == "novelty":
                v = (model.thresholds.memory if memory is None else memory).novelty(m, x)
            elif f in POSE_FEATURES:
                store = model.thresholds.memory if memory is None else memory
                store.require(m, f)  # its one-line error before the shared neighbour search
                if neighbours is None:
                    neighbours = store.pose_neighbours(batch["proprio"])
                v = getattr(store, f)(m, x, batch["proprio"], neighbours)
            else:  # ssim_loo
                v = _one_minus_ssim(x, loo)
            res[f] = _inf_where(bad, v.float())
        out[m] = res
    return out
