"""The batch contract every DataModule yields and every model reads (docs/architecture.md, §2).

A batch is a ``dict[str, Tensor]``. Shapes below omit the leading batch dimension B.

==================  ================  ==========================================================
key                 shape             meaning
==================  ================  ==========================================================
``rgb``             (3, 128, 128)     RGB in [0, 1] (training min–max per channel)
``depth``           (1, 128, 128)     metric depth, clipped to the scene range, min–max to [0, 1]
``force``           (32, 6)           last 32 F/T readings (Fx, Fy, Fz, Tx, Ty, Tz); each dim
                                      clipped to its 3rd–97th training percentile, to [0, 1]
``proprio``         (6,)              end-effector position (3) and linear velocity (3),
                                      z-scored with training mean/std
``action``          (3,)              commanded Cartesian displacement Δx, in [-1, 1]
``flow``            (2, 128, 128)     optical flow rgb_t → rgb_{t+1} in pixels (dx, dy)
``flow_mask``       (1, 128, 128)     1 where the robot moves (flow defined), else 0
``contact``         ()                peg–hole contact at t, {0, 1}
``contact_next``    ()                peg–hole contact at t+1, {0, 1}
``ee_next``         (3,)              end-effector position at t+1, normalised like proprio[:3]
``unpaired_force``  (32, 6)           force from another episode, end-effector ≥ 6 cm away
``unpaired_proprio``(6,)              proprio of that same other sample
==================  ================  ==========================================================

The dataset-wide robot mask (union of robot pixels, (1, 128, 128) bool) is not part of the
batch: DataModules expose it as ``robot_mask`` and models keep it in a buffer.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

IMAGE_SIZE = 128
FORCE_HISTORY = 32
FORCE_DIMS = 6
PROPRIO_DIM = 6
ACTION_DIM = 3

#: Modalities a model encodes; ``proprio`` is never dropped.
MODALITIES = ("rgb", "depth", "force", "proprio")
#: Modalities that can be corrupted, detected and dropped.
DROPPABLE = ("rgb", "depth", "force")

#: key -> per-sample shape. All float32.
BATCH_SHAPES: dict[str, tuple[int, ...]] = {
    "rgb": (3, IMAGE_SIZE, IMAGE_SIZE),
    "depth": (1, IMAGE_SIZE, IMAGE_SIZE),
    "force": (FORCE_HISTORY, FORCE_DIMS),
    "proprio": (PROPRIO_DIM,),
    "action": (ACTION_DIM,),
    "flow": (2, IMAGE_SIZE, IMAGE_SIZE),
    "flow_mask": (1, IMAGE_SIZE, IMAGE_SIZE),
    "contact": (),
    "contact_next": (),
    "ee_next": (3,),
    "unpaired_force": (FORCE_HISTORY, FORCE_DIMS),
    "unpaired_proprio": (PROPRIO_DIM,),
}

#: Keys needed to encode (what an observation at run time carries).
OBSERVATION_KEYS = MODALITIES


class BatchContractError(ValueError):
    """A batch does not follow the contract: names the key, the expected and the actual value."""


def validate_batch(batch: Mapping[str, torch.Tensor], keys=None) -> int:
    """Check ``keys`` of ``batch`` (default: all contract keys) and return the batch size B.

    Raises :class:`BatchContractError` naming the key and the expected and actual shape/dtype.
    Values (NaN/Inf) are not checked here: that is detection's job.
    """
    keys = tuple(BATCH_SHAPES) if keys is None else tuple(keys)
    batch_size = None
    for key in keys:
        if key not in BATCH_SHAPES:
            raise BatchContractError(f"unknown batch key {key!r}; contract keys: {sorted(BATCH_SHAPES)}")
        if key not in batch:
            raise BatchContractError(
                f"batch is missing key {key!r} (expected shape (B, {', '.join(map(str, BATCH_SHAPES[key]))}))"
            )
        value = batch[key]
        if not isinstance(value, torch.Tensor):
            raise BatchContractError(f"batch[{key!r}] must be a torch.Tensor, got {type(value).__name__}")
        expected = BATCH_SHAPES[key]
        if value.dim() != len(expected) + 1 or tuple(value.shape[1:]) != expected:
            raise BatchContractError(
                f"batch[{key!r}] has shape {tuple(value.shape)}, expected (B, {', '.join(map(str, expected))})"
            )
        if value.dtype != torch.float32:
            raise BatchContractError(f"batch[{key!r}] has dtype {value.dtype}, expected torch.float32")
        if batch_size is None:
            batch_size = value.shape[0]
        elif value.shape[0] != batch_size:
            raise BatchContractError(
                f"batch[{key!r}] has batch size {value.shape[0]}, other keys have {batch_size}"
            )
    return 0 if batch_size is None else batch_size


def random_batch(batch_size: int = 4, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """A synthetic batch that follows the contract (values in the contract's ranges), for tests."""
    g = generator
    out: dict[str, torch.Tensor] = {}
    for key, shape in BATCH_SHAPES.items():
        full = (batch_size, *shape)
        if key in ("rgb", "depth", "force", "unpaired_force"):
            out[key] = torch.rand(full, generator=g)
        elif key == "action":
            out[key] = torch.rand(full, generator=g) * 2 - 1
        elif key in ("contact", "contact_next"):
            out[key] = (torch.rand(full, generator=g) > 0.5).float()
        elif key == "flow_mask":
            out[key] = (torch.rand(full, generator=g) > 0.8).float()
        else:
            out[key] = torch.randn(full, generator=g)
    return out
