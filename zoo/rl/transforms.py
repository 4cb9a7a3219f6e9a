"""The frozen zoo model as TorchRL transforms: raw sensors → (corruption) → 128-d ``state``.

A :class:`~zoo.rl.env.PegInsertionTorchEnv` observation goes through

1. :class:`ZooNormalize` — raw sensors → contract tensors with the checkpoint's training-split
   statistics (``model.normalize``; proprio 13 → 6);
2. :class:`SensorCorruption` (optional) — the paper's rollout protocol: at **every step** a
   corruption kind of the chosen modality is drawn (``zoo.corruptions.corrupt_random``) and applied
   to the normalised tensor, boxes placed around the model's dataset-wide robot mask;
3. :class:`ZooEncoder` — the frozen model turns the (possibly corrupted) observation into
   ``state`` (128,) float32 and ``rejected`` (1,) int64 (index into ``DROPPABLE``, −1 none):

   ========================  =====================================================================
   mode                      state
   ========================  =====================================================================
   ``normal``                ``model.encode(obs)`` (z from every modality)
   ``uncompensated``         ``model.encode(obs)`` too: a corrupted input is fed straight through
   ``compensated``           ``model.compensate(obs)``: detect → reject → correct at every step
   ========================  =====================================================================

Every transform handles ``_reset`` as well as ``_call``: reset observations are encoded too
(torchrl 0.15's ``ModuleTransform`` does not do that, pytorch/rl #2595).

A non-finite sensor reading (NaN/Inf) never reaches the policy as a number: in ``compensated``
mode detection scores it +inf and rejects that modality; in the other modes ``model.encode``
leaves the non-finite expert out. A sample with nothing usable gets the prior-only state (zeros).

The model is frozen (:func:`freeze`): eval mode, ``requires_grad`` off, and it stays in eval mode
when the transform is put in train mode.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Transform

from zoo.corruptions import corrupt_random, kinds_for
from zoo.datamodules.contract import DROPPABLE, PROPRIO_DIM
from zoo.errors import ConfigError, ZooError
from zoo.models.registry import load_model
from zoo.rl import MODES  # one definition of the modes

__all__ = ["MODES", "ZooNormalize", "SensorCorruption", "ZooEncoder", "freeze", "load_frozen",
           "validate_mode", "encode_state", "is_frozen", "corruption_generator", "corrupt_rows", "state_dim"]

SENSOR_KEYS = ("rgb", "depth", "force", "proprio")


class ThresholdsMissingError(ZooError):
    """Compensated mode asked of a model whose detection thresholds are not fitted."""


def validate_mode(mode: str, corrupt: str | None = None, modes: tuple[str, ...] = MODES) -> None:
    """``mode`` one of ``modes`` (training and the env: :data:`MODES`; evaluation: :data:`EVAL_MODES`)
    and ``corrupt`` a droppable modality or None; ``oracle`` needs the corrupted modality."""
    if mode not in modes:
        raise ConfigError(f"unknown rl mode {mode!r}; valid modes: {', '.join(modes)}")
    if corrupt is not None and corrupt not in DROPPABLE:
        raise ConfigError(f"cannot corrupt {corrupt!r}; valid modalities: {', '.join(DROPPABLE)} (or null)")
    if mode == "oracle" and corrupt is None:
        raise ConfigError("rl mode 'oracle' rejects the corrupted modality: it needs one (corrupt=rgb|depth|force)")


def freeze(model):
    """Eval mode and ``requires_grad_(False)`` on every parameter; returns the model."""
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def is_frozen(model) -> bool:
    return (not model.training) and not any(p.requires_grad for p in model.parameters()) and \
        not any(m.training for m in model.modules())


def check_thresholds(model, source: str = "the model") -> None:
    if not model.detector.thresholds.fitted:
        raise ThresholdsMissingError(
            f"{source} has no fitted detection thresholds (NaN buffers), which rl mode 'compensated' needs: "
            "use a representation run trained with the threshold callback (its checkpoints/last.ckpt is saved "
            "after fitting), or evaluate only normal/uncompensated conditions")


def load_frozen(path, need_thresholds: bool = False):
    """``zoo.load_model(path)`` frozen; ``need_thresholds``: fail clearly when detection is unfitted."""
    model = freeze(load_model(str(path)))
    if not model.normalizer.fitted:
        raise ZooError(f"{path}: the checkpoint carries no normalisation statistics")
    if need_thresholds:
        check_thresholds(model, str(path))
    return model


def _flat(td: TensorDictBase, key: str, feat: int) -> torch.Tensor:
    x = td.get(key)
    return x.reshape(-1, *x.shape[x.dim() - feat:])


def _unflat(x: torch.Tensor, batch_shape) -> torch.Tensor:
    return x.reshape(*batch_shape, *x.shape[1:])


@torch.no_grad()
def encode_state(model, batch: dict, mode: str, with_drops: bool = False, corrupted: str | None = None):
    """(state (B,128), rejected (B,) long) from a normalised contract batch (see module docstring).

    ``mode="oracle"`` (evaluation only): z′ without the ``corrupted`` modality, a perfect detector.

    ``with_drops``: also return ``state_drop`` (B, len(DROPPABLE), 128): z′ with each droppable
    modality left out of the same encoder pass, for modality-dropout replay.

    z′ is ``model.correct``: the re-fusion, plus the learned correction where the model has one."""
    experts = model.encode_experts(batch)  # the one encoder pass of every mode
    if mode == "compensated":
        z, det = model.compensate(batch, experts=experts)
        rejected = det.rejected.long()
        if bool(det.unusable.any()):
            z = torch.where(det.unusable[:, None], torch.zeros_like(z), z)
    elif mode == "oracle":
        z = model.correct(experts, corrupted)
        rejected = torch.full((z.shape[0],), DROPPABLE.index(corrupted), dtype=torch.long)
    else:
        z = model.fuse(experts)
        rejected = torch.full((z.shape[0],), -1, dtype=torch.long)
    z = torch.nan_to_num(z, nan=0.0, posinf=0.0, neginf=0.0)  # nothing non-finite reaches the policy
    if not with_drops:
        return z.float(), rejected
    drops = torch.stack([model.correct(experts, m) for m in DROPPABLE], dim=1)
    return z.float(), rejected, torch.nan_to_num(drops, nan=0.0, posinf=0.0, neginf=0.0).float()


class _ObsTransform(Transform):
    """Applies ``_call`` to step *and* reset observations."""

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)


class _FrozenModelTransform(_ObsTransform):
    def __init__(self, model, in_keys, out_keys):
        super().__init__(in_keys=list(in_keys), out_keys=list(out_keys))
        self.model = freeze(model)

    def train(self, mode: bool = True):
        super().train(mode)
        self.model.eval()  # the frozen model never leaves eval mode
        return self


class ZooNormalize(_FrozenModelTransform):
    """Raw rgb (u8) / depth (m) / force / proprio (13,) → contract tensors (float32; proprio (6,))."""

    def __init__(self, model):
        super().__init__(model, SENSOR_KEYS, SENSOR_KEYS)

    def _call(self, td: TensorDictBase) -> TensorDictBase:
        batch_shape = td.batch_size
        raw = {"rgb": _flat(td, "rgb", 3), "depth": _flat(td, "depth", 3), "force": _flat(td, "force", 2),
               "proprio": _flat(td, "proprio", 1)}
        with torch.no_grad():
            norm = self.model.normalize(raw)
        for k, v in norm.items():
            td.set(k, _unflat(v.contiguous(), batch_shape))
        return td

    def transform_observation_spec(self, spec: Composite) -> Composite:
        dev = spec.device
        for k in ("rgb", "depth", "force"):
            spec[k] = Unbounded(shape=spec[k].shape, dtype=torch.float32, device=dev)
        lead = spec["proprio"].shape[:-1]
        spec["proprio"] = Unbounded(shape=(*lead, PROPRIO_DIM), dtype=torch.float32, device=dev)
        return spec


class SensorCorruption(_ObsTransform):
    """Corrupt ``modality`` of the normalised observation at every step with a kind drawn per step
    (``zoo.corruptions.corrupt_random``, reset observations included). Seeded and reproducible."""

    def __init__(self, modality: str, seed: int = 0, robot_mask: torch.Tensor | None = None, kinds=None):
        kinds_for(modality)  # validates
        super().__init__(in_keys=[modality], out_keys=[modality])
        self.modality = modality
        self.kinds = None if kinds is None else tuple(kinds)
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(10_007 * self.seed + 17)
        self.robot_mask = None if robot_mask is None else robot_mask.detach().cpu().bool()
        #: the kinds drawn so far, most recent last (bounded)
        self.history: list[str] = []

    def _call(self, td: TensorDictBase) -> TensorDictBase:
        m = self.modality
        feat = {"rgb": 3, "depth": 3, "force": 2}[m]
        x = _flat(td, m, feat)
        out, kinds = corrupt_random({m: x}, m, generator=self.generator, robot_mask=self.robot_mask,
                                    kinds=self.kinds, return_kinds=True)
        self.history = (self.history + kinds)[-1000:]
        td.set(m, _unflat(out[m], td.batch_size))
        return td


def corruption_generator(seed: int) -> torch.Generator:
    """The generator :class:`SensorCorruption` (``seed``) draws from: a trial seeded ``seed`` gets the
    same per-step corruptions whether it runs alone or in a batch (:func:`corrupt_rows`)."""
    return torch.Generator().manual_seed(10_007 * int(seed) + 17)


def corrupt_rows(x: torch.Tensor, modality: str, generators, robot_mask: torch.Tensor | None = None,
                 kinds=None) -> torch.Tensor:
    """Row i of the normalised ``modality`` tensor ``x`` (N, …) corrupted as a one-sample
    :class:`SensorCorruption` step drawing from ``generators[i]`` would (a kind drawn per row)."""
    mask = None if robot_mask is None else robot_mask.detach().cpu().bool()
    kinds = None if kinds is None else tuple(kinds)
    rows = [corrupt_random({modality: x[i:i + 1]}, modality, generator=g, robot_mask=mask, kinds=kinds)[modality]
            for i, g in enumerate(generators)]
    return torch.cat(rows) if rows else x.clone()


def state_dim(model) -> int:
    """The size of the policy's ``state`` (:class:`ZooEncoder`'s spec): the representation's latent_dim."""
    return int(model.hparams["model"].get("latent_dim", 128))


class ZooEncoder(_FrozenModelTransform):
    """Normalised (possibly corrupted) observation → ``state`` (128,) and ``rejected`` (1,) (mode: see
    the module docstring). ``compensated`` needs fitted detection thresholds (checked here).

    ``drop_states``: also emit ``state_drop`` (len(DROPPABLE), 128), z′ with each droppable
    modality left out (modality-dropout replay, :func:`zoo.rl.sac.dropout_augment`)."""

    def __init__(self, model, mode: str = "normal", drop_states: bool = False):
        validate_mode(mode)
        out = ["state", "rejected"] + (["state_drop"] if drop_states else [])
        super().__init__(model, SENSOR_KEYS, out)
        if mode == "compensated":
            check_thresholds(model)
        self.mode = mode
        self.drop_states = bool(drop_states)
        self.latent_dim = state_dim(model)

    def _call(self, td: TensorDictBase) -> TensorDictBase:
        batch = {"rgb": _flat(td, "rgb", 3), "depth": _flat(td, "depth", 3), "force": _flat(td, "force", 2),
                 "proprio": _flat(td, "proprio", 1)}
        z, rejected, *drops = encode_state(self.model, batch, self.mode, with_drops=self.drop_states)
        td.set("state", _unflat(z, td.batch_size))
        td.set("rejected", _unflat(rejected[:, None], td.batch_size))
        if drops:
            td.set("state_drop", _unflat(drops[0], td.batch_size))
        return td

    def transform_observation_spec(self, spec: Composite) -> Composite:
        dev = spec.device
        lead = spec.shape
        spec["state"] = Unbounded(shape=(*lead, self.latent_dim), dtype=torch.float32, device=dev)
        spec["rejected"] = Bounded(-1, len(DROPPABLE) - 1, shape=(*lead, 1), dtype=torch.long, device=dev)
        if self.drop_states:
            spec["state_drop"] = Unbounded(shape=(*lead, len(DROPPABLE), self.latent_dim), dtype=torch.float32,
                                           device=dev)
        return spec
