"""The paper's sensor corruptions ("Corrupted Sensor Inputs"), applied to contract batches.

Every corruption works on *normalised* contract tensors (see :mod:`zoo.datamodules.contract`):
rgb (B,3,128,128) and depth (B,1,128,128) in [0, 1], force (B,32,6) in [0, 1] where 0 is the 3rd
training percentile. Randomness comes only from the ``torch.Generator`` passed in, so the same
generator seed gives the same corrupted batch.

==========  ==============  ===============================================================
modality    kind            what it does (per sample, parameters drawn from the generator)
==========  ==============  ===============================================================
rgb         ``occlusion``   1–3 black boxes, side 15–40 px, centred on robot-mask pixels
                            (anywhere when no mask / an empty mask is given)
rgb         ``lighting``    global gain in [0.3, 0.6] (dark) or [1.6, 2.5] (bright), a per-
                            channel colour cast in [0.8, 1.2] and an offset in [-0.1, 0.1],
                            clipped to [0, 1]
rgb         ``rotation``    in-plane rotation by ±[15°, 45°] about the image centre (OpenCV
                            ``warpAffine``, bilinear, border 0)
depth       ``occlusion``   1–3 boxes as for rgb, each filled with 0 (near) or 1 (far)
depth       ``rotation``    as for rgb
force       ``blackout``    every reading set to 0 (the 3rd training percentile)
force       ``noise_<v>``   additive Gaussian noise of *variance* v ∈ {0.5, 0.25, 0.1}
                            (std √v) on all 6 dims of the normalised force, **not clipped**
==========  ==============  ===============================================================

Held-out faults (:data:`HELD_OUT_KINDS`, not the paper's): realistic camera, depth-sensor and F/T
faults, chosen and parameterised up front from what such sensors do (never tuned on any split),
so that detection can be measured on faults nobody fitted thresholds or trained for. They are only
applied when named (``kinds=HELD_OUT_KINDS``, the reproduction's generalisation stage); fitting,
evaluation and RL rollouts default to the paper's :data:`KINDS`.

==========  ==================  ==========================================================
modality    kind                what it does (per sample)
==========  ==================  ==========================================================
rgb         ``gaussian_noise``  additive read noise, std in [0.04, 0.12], clipped
rgb         ``motion_blur``     a linear blur kernel of 7–15 px at a random angle
rgb         ``jpeg``            JPEG compression at quality 5–20 (OpenCV), blockiness
rgb         ``dead_pixels``     0.5–2 % of the pixels stuck at 0 or 1 (all channels)
rgb         ``stuck_frame``     a stale frame: the one ⌈B/2⌉ samples on in the batch
rgb         ``colour_shift``    white balance off: red and blue gains in [0.6, 0.85] or
                                [1.15, 1.4] (green kept), clipped
depth       ``holes``           2–6 missing-depth holes (0) of 6–24 px anywhere, plus 1–3 %
                                of the pixels dropped to 0
depth       ``speckle``         multiplicative noise x·(1 + N(0, σ²)), σ in [0.03, 0.1]
depth       ``bias``            mis-calibration: scale in [0.9, 0.97] or [1.03, 1.1] and
                                an offset of ±[0.02, 0.06]
depth       ``stuck_frame``     as for rgb
force       ``bias``            a constant offset of ±[0.1, 0.3] per dim (all 6)
force       ``drift``           an offset ramping over the 32-step window to ±[0.2, 0.5]
force       ``spikes``          1–4 steps with impulses of ±[0.5, 1.5] on every dim
force       ``stuck``           a frozen sensor: every step repeats the window's oldest one
force       ``gain``            gain error about 0.5: (x − 0.5)·g + 0.5, g in [0.2, 0.5] or
                                [2, 3] per dim
==========  ==================  ==========================================================

Unseen faults (:data:`UNSEEN_KINDS`): a second set, written down in session 10 *after* the
``pose`` / force-reading scores were designed with the held-out faults above in view (on the
validation split), so that the generalisation claim rests on faults no score was designed
against. Parameterised up front, measured on the test split only:

==========  ==================  ==========================================================
modality    kind                what it does (per sample)
==========  ==================  ==========================================================
rgb         ``channel_drop``    one colour channel dead (reads 0): a broken cable pin
rgb         ``frame_tear``      the rows below a random line (30–70 % of the height) from a
                                stale frame (as ``stuck_frame``): a torn frame
rgb         ``smudge``          a milky lens smudge: a disc of radius 12–30 px anywhere,
                                blurred (11 px box) and blended half-way to 0.8
depth       ``misregistration`` the depth image shifted by 4–10 px in x and y (random
                                signs), edges replicated: the camera's extrinsics slipped
depth       ``quantisation``    depth rounded to steps of 0.03–0.08 (coarse disparity)
depth       ``frame_tear``      as for rgb
force       ``dead_channel``    1–3 of the 6 channels hold the window's oldest reading
force       ``lag``             the window delayed by 8–16 steps (older readings repeat the
                                oldest): a stalled sensor buffer
force       ``quantisation``    readings rounded to steps of 0.05–0.1 (a coarse ADC)
==========  ==================  ==========================================================

Design choice (the paper is silent): force noise is not clipped to [0, 1]. The corruption models
a faulty sensor whose readings leave the training range; clipping would fold part of the noise
back onto in-distribution values (and make the 0.1 variant nearly indistinguishable from
contact noise). Only the corrupted modality's tensor is replaced: every other key of the
returned dict is the same tensor object as in the input, and the input is never mutated.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from zoo.datamodules.contract import DROPPABLE

__all__ = ["ALL_KINDS", "HELD_OUT_KINDS", "UNSEEN_KINDS", "VALID_KINDS", "KINDS", "corrupt", "corrupt_random", "kinds_for"]

#: Box side range in pixels (inclusive) and number of boxes per sample (inclusive).
BOX_SIDE = (15, 40)
BOX_COUNT = (1, 3)
#: Rotation magnitude range in degrees (the sign is drawn separately).
ROTATION_DEG = (15.0, 45.0)
#: Lighting: dark and bright gain ranges, colour-cast range, offset range.
LIGHT_DARK = (0.3, 0.6)
LIGHT_BRIGHT = (1.6, 2.5)
LIGHT_CAST = (0.8, 1.2)
LIGHT_OFFSET = (-0.1, 0.1)
#: Force noise variances (the paper's [0.5, 0.25, 0.1]).
NOISE_VARIANCES = {"noise_0.5": 0.5, "noise_0.25": 0.25, "noise_0.1": 0.1}

#: modality -> corruption kind names.
KINDS: dict[str, tuple[str, ...]] = {
    "rgb": ("occlusion", "lighting", "rotation"),
    "depth": ("occlusion", "rotation"),
    "force": ("blackout", *NOISE_VARIANCES),
}


# --- random helpers (CPU generator, results moved to the data's device) -----------------------
def _uniform(n: int, low: float, high: float, g: torch.Generator | None) -> torch.Tensor:
    return torch.rand(n, generator=g, dtype=torch.float64) * (high - low) + low


def _randint(low: int, high_inclusive: int, g: torch.Generator | None, n: int = 1) -> torch.Tensor:
    return torch.randint(low, high_inclusive + 1, (n,), generator=g)


def _sign(n: int, g: torch.Generator | None) -> torch.Tensor:
    return torch.where(torch.rand(n, generator=g) < 0.5, -1.0, 1.0).to(torch.float64)


def _mask_pixels(robot_mask, height: int, width: int) -> torch.Tensor | None:
    """(N, 2) (row, col) indices of robot pixels, or None for no/empty mask."""
    if robot_mask is None:
        return None
    mask = torch.as_tensor(robot_mask).to(torch.bool).cpu()
    mask = mask.reshape(mask.shape[-2], mask.shape[-1]) if mask.dim() >= 2 else mask
    if tuple(mask.shape) != (height, width):
        raise ValueError(f"robot_mask has shape {tuple(mask.shape)}, expected (1, {height}, {width})")
    idx = mask.nonzero()
    return idx if len(idx) else None


# --- image corruptions -------------------------------------------------------------------------
def _occlusion(x: torch.Tensor, g, robot_mask, fills: tuple[float, ...]) -> torch.Tensor:
    out = x.clone()
    _, _, height, width = x.shape
    pixels = _mask_pixels(robot_mask, height, width)
    for i in range(x.shape[0]):
        for _ in range(int(_randint(*BOX_COUNT, g))):
            side = int(_randint(*BOX_SIDE, g))
            if pixels is not None:
                r, c = pixels[int(torch.randint(len(pixels), (1,), generator=g))].tolist()
            else:
                r, c = int(torch.randint(height, (1,), generator=g)), int(torch.randint(width, (1,), generator=g))
            fill = fills[int(torch.randint(len(fills), (1,), generator=g))] if len(fills) > 1 else fills[0]
            r0, c0 = max(r - side // 2, 0), max(c - side // 2, 0)
            out[i, :, r0:r + side - side // 2, c0:c + side - side // 2] = fill
    return out


def _lighting(x: torch.Tensor, g, robot_mask) -> torch.Tensor:
    b, ch = x.shape[:2]
    bright = torch.rand(b, generator=g) < 0.5
    gain = torch.where(bright, _uniform(b, *LIGHT_BRIGHT, g), _uniform(b, *LIGHT_DARK, g))
    cast = _uniform(b * ch, *LIGHT_CAST, g).reshape(b, ch)
    offset = _uniform(b, *LIGHT_OFFSET, g)
    scale = (gain[:, None] * cast).to(x.dtype).to(x.device).reshape(b, ch, 1, 1)
    shift = offset.to(x.dtype).to(x.device).reshape(b, 1, 1, 1)
    return (x * scale + shift).clamp(0.0, 1.0)


def _rotation(x: torch.Tensor, g, robot_mask) -> torch.Tensor:
    b, ch, height, width = x.shape
    angles = _sign(b, g) * _uniform(b, *ROTATION_DEG, g)
    arr = x.detach().cpu().numpy()
    out = np.empty_like(arr)
    centre = ((width - 1) / 2.0, (height - 1) / 2.0)
    for i in range(b):
        rot = cv2.getRotationMatrix2D(centre, float(angles[i]), 1.0)
        img = np.ascontiguousarray(arr[i].transpose(1, 2, 0))  # (H, W, C)
        warped = cv2.warpAffine(img, rot, (width, height), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        out[i] = warped.reshape(height, width, ch).transpose(2, 0, 1)
    return torch.from_numpy(out).to(device=x.device, dtype=x.dtype)


# --- force corruptions -------------------------------------------------------------------------
def _blackout(x: torch.Tensor, g, robot_mask) -> torch.Tensor:
    return torch.zeros_like(x)


def _noise(variance: float) -> Callable:
    std = math.sqrt(variance)

    def apply(x: torch.Tensor, g, robot_mask) -> torch.Tensor:
        noise = torch.randn(x.shape, generator=g, dtype=torch.float32)
        return x + (noise * std).to(device=x.device, dtype=x.dtype)

    return apply


_APPLY: dict[str, dict[str, Callable]] = {
    "rgb": {
        "occlusion": lambda x, g, m: _occlusion(x, g, m, fills=(0.0,)),
        "lighting": _lighting,
        "rotation": _rotation,
    },
    "depth": {
        "occlusion": lambda x, g, m: _occlusion(x, g, m, fills=(0.0, 1.0)),
        "rotation": _rotation,
    },
    "force": {"blackout": _blackout, **{k: _noise(v) for k, v in NOISE_VARIANCES.items()}},
}
assert {m: tuple(k) for m, k in _APPLY.items()} == KINDS


# --- held-out faults (not the paper's; never used for fitting by default, nor in RL rollouts) ---
#: rgb: additive read noise std, motion-blur length (px), JPEG quality, dead-pixel share,
#: white-balance gain ranges (red/blue channels; green fixed)
HO_NOISE_STD = (0.04, 0.12)
HO_BLUR_LEN = (7, 15)
HO_JPEG_QUALITY = (5, 20)
HO_DEAD_SHARE = (0.005, 0.02)
HO_WB_GAIN = ((0.6, 0.85), (1.15, 1.4))
#: depth: holes per image and their side (px), pixel dropout share, speckle std, scale and offset
HO_HOLES = (2, 6)
HO_HOLE_SIDE = (6, 24)
HO_DROPOUT = (0.01, 0.03)
HO_SPECKLE_STD = (0.03, 0.1)
HO_DEPTH_SCALE = ((0.9, 0.97), (1.03, 1.1))
HO_DEPTH_OFFSET = (0.02, 0.06)
#: force (normalised units): bias, drift end value, spike count and size, gain about 0.5
HO_FORCE_BIAS = (0.1, 0.3)
HO_FORCE_DRIFT = (0.2, 0.5)
HO_SPIKES = (1, 4)
HO_SPIKE_SIZE = (0.5, 1.5)
HO_FORCE_GAIN = ((0.2, 0.5), (2.0, 3.0))


def _two_ranges(n: int, ranges, g) -> torch.Tensor:
    low = torch.rand(n, generator=g) < 0.5
    return torch.where(low, _uniform(n, *ranges[0], g), _uniform(n, *ranges[1], g))


def _to(x: torch.Tensor, v: torch.Tensor, *shape) -> torch.Tensor:
    return v.to(dtype=x.dtype, device=x.device).reshape(*shape)


def _ho_noise(x, g, robot_mask):
    std = _to(x, _uniform(x.shape[0], *HO_NOISE_STD, g), -1, 1, 1, 1)
    return (x + std * torch.randn(x.shape, generator=g).to(x)).clamp(0.0, 1.0)


def _ho_blur(x, g, robot_mask):
    arr = x.detach().cpu().numpy()
    out = np.empty_like(arr)
    for i in range(x.shape[0]):
        length = int(_randint(*HO_BLUR_LEN, g))
        angle = float(_uniform(1, 0.0, 180.0, g))
        kernel = np.zeros((length, length), np.float32)
        kernel[length // 2, :] = 1.0
        rot = cv2.getRotationMatrix2D(((length - 1) / 2.0, (length - 1) / 2.0), angle, 1.0)
        kernel = cv2.warpAffine(kernel, rot, (length, length))
        kernel /= max(float(kernel.sum()), 1e-6)
        img = np.ascontiguousarray(arr[i].transpose(1, 2, 0))
        out[i] = cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT).reshape(img.shape).transpose(2, 0, 1)
    return torch.from_numpy(out).to(device=x.device, dtype=x.dtype)


def _ho_jpeg(x, g, robot_mask):
    arr = (x.detach().cpu().clamp(0, 1).numpy() * 255.0).round().astype(np.uint8)
    out = np.empty(arr.shape, np.float32)
    for i in range(x.shape[0]):
        quality = int(_randint(*HO_JPEG_QUALITY, g))
        img = np.ascontiguousarray(arr[i].transpose(1, 2, 0))
        ok, enc = cv2.imencode(".jpg", img, [int(cv2.IMWRITE_JPEG_QUALITY), quality])
        dec = cv2.imdecode(enc, cv2.IMREAD_UNCHANGED).reshape(img.shape)
        out[i] = dec.transpose(2, 0, 1) / 255.0
    return torch.from_numpy(out).to(device=x.device, dtype=x.dtype)


def _ho_dead(x, g, robot_mask):
    b, _, h, w = x.shape
    share = _uniform(b, *HO_DEAD_SHARE, g).reshape(b, 1, 1, 1)
    dead = torch.rand(b, 1, h, w, generator=g, dtype=torch.float64) < share
    value = (torch.rand(b, 1, h, w, generator=g) < 0.5).to(x.dtype)
    return torch.where(dead.to(x.device), value.to(x.device), x)


def _ho_stuck(x, g, robot_mask):
    """A stale frame: each sample gets the frame of the sample ⌈B/2⌉ places on in the batch (the
    evaluation batches are in time order within episodes: an older frame or another episode's)."""
    return torch.roll(x, shifts=-((x.shape[0] + 1) // 2), dims=0).clone()


def _ho_colour(x, g, robot_mask):
    b = x.shape[0]
    gains = torch.stack([_two_ranges(b, HO_WB_GAIN, g), torch.ones(b, dtype=torch.float64),
                         _two_ranges(b, HO_WB_GAIN, g)], dim=1)
    return (x * _to(x, gains, b, 3, 1, 1)).clamp(0.0, 1.0)


def _ho_holes(x, g, robot_mask):
    out = x.clone()
    b, _, h, w = x.shape
    for i in range(b):
        for _ in range(int(_randint(*HO_HOLES, g))):
            side = int(_randint(*HO_HOLE_SIDE, g))
            r, c = int(torch.randint(h, (1,), generator=g)), int(torch.randint(w, (1,), generator=g))
            out[i, :, max(r - side // 2, 0):r + side - side // 2, max(c - side // 2, 0):c + side - side // 2] = 0.0
    share = _uniform(b, *HO_DROPOUT, g).reshape(b, 1, 1, 1)
    drop = (torch.rand(b, 1, h, w, generator=g, dtype=torch.float64) < share).to(x.device)
    return torch.where(drop, torch.zeros_like(out), out)


def _ho_speckle(x, g, robot_mask):
    std = _to(x, _uniform(x.shape[0], *HO_SPECKLE_STD, g), -1, 1, 1, 1)
    return (x * (1 + std * torch.randn(x.shape, generator=g).to(x))).clamp(0.0, 1.0)


def _ho_depth_bias(x, g, robot_mask):
    b = x.shape[0]
    scale = _to(x, _two_ranges(b, HO_DEPTH_SCALE, g), b, 1, 1, 1)
    offset = _to(x, _sign(b, g) * _uniform(b, *HO_DEPTH_OFFSET, g), b, 1, 1, 1)
    return (x * scale + offset).clamp(0.0, 1.0)


def _ho_force_bias(x, g, robot_mask):
    b, _, d = x.shape
    bias = _sign(b * d, g) * _uniform(b * d, *HO_FORCE_BIAS, g)
    return x + _to(x, bias, b, 1, d)


def _ho_force_drift(x, g, robot_mask):
    b, t, d = x.shape
    end = _sign(b * d, g) * _uniform(b * d, *HO_FORCE_DRIFT, g)
    ramp = torch.linspace(0.0, 1.0, t, dtype=torch.float64).reshape(1, t, 1)
    return x + _to(x, ramp * end.reshape(b, 1, d), b, t, d)


def _ho_force_spikes(x, g, robot_mask):
    out = x.clone()
    b, t, d = x.shape
    for i in range(b):
        for _ in range(int(_randint(*HO_SPIKES, g))):
            step = int(torch.randint(t, (1,), generator=g))
            size = _sign(d, g) * _uniform(d, *HO_SPIKE_SIZE, g)
            out[i, step] += _to(x, size, d)
    return out


def _ho_force_stuck(x, g, robot_mask):
    """A frozen sensor: every step of the window repeats its oldest reading."""
    return x[:, :1].expand_as(x).clone()


def _ho_force_gain(x, g, robot_mask):
    b, _, d = x.shape
    gain = _to(x, _two_ranges(b * d, HO_FORCE_GAIN, g), b, 1, d)
    return (x - 0.5) * gain + 0.5


_APPLY_HELD_OUT: dict[str, dict[str, Callable]] = {
    "rgb": {"gaussian_noise": _ho_noise, "motion_blur": _ho_blur, "jpeg": _ho_jpeg,
            "dead_pixels": _ho_dead, "stuck_frame": _ho_stuck, "colour_shift": _ho_colour},
    "depth": {"holes": _ho_holes, "speckle": _ho_speckle, "bias": _ho_depth_bias, "stuck_frame": _ho_stuck},
    "force": {"bias": _ho_force_bias, "drift": _ho_force_drift, "spikes": _ho_force_spikes,
              "stuck": _ho_force_stuck, "gain": _ho_force_gain},
}
#: modality -> held-out fault kinds (realistic sensor faults outside the paper's list; see the
#: module docstring). Only used when named explicitly (``kinds=HELD_OUT_KINDS``): fitting and RL
#: rollouts default to :data:`KINDS`.
HELD_OUT_KINDS: dict[str, tuple[str, ...]] = {m: tuple(k) for m, k in _APPLY_HELD_OUT.items()}
for _m in _APPLY:
    _APPLY[_m].update(_APPLY_HELD_OUT[_m])
#: the paper's kinds and the held-out faults, per modality (the paper's first): what fitting,
#: selection and the generalisation stage draw from
ALL_KINDS: dict[str, tuple[str, ...]] = {m: KINDS[m] + HELD_OUT_KINDS[m] for m in KINDS}

# --- unseen faults (see the module docstring) --------------------------------------------------
UN_TEAR = (0.3, 0.7)
UN_SMUDGE_RADIUS = (12, 30)
UN_SMUDGE_HAZE = 0.8
UN_SHIFT = (4, 10)
UN_DEPTH_STEP = (0.03, 0.08)
UN_DEAD_CHANNELS = (1, 3)
UN_LAG = (8, 16)
UN_FORCE_STEP = (0.05, 0.1)


def _un_channel_drop(x, g, robot_mask):
    out = x.clone()
    dead = torch.randint(x.shape[1], (x.shape[0],), generator=g)
    out[torch.arange(x.shape[0]), dead.to(x.device)] = 0.0
    return out


def _un_tear(x, g, robot_mask):
    stale = _ho_stuck(x, g, robot_mask)
    h = x.shape[-2]
    line = (_uniform(x.shape[0], *UN_TEAR, g) * h).long().to(x.device).reshape(-1, 1, 1, 1)
    rows = torch.arange(h, device=x.device).reshape(1, 1, h, 1)
    return torch.where(rows >= line, stale, x)


def _un_smudge(x, g, robot_mask):
    b, _, h, w = x.shape
    blurred = F.avg_pool2d(F.pad(x, (5, 5, 5, 5), mode="replicate"), 11, stride=1)
    hazy = 0.5 * blurred + 0.5 * UN_SMUDGE_HAZE
    r = _uniform(b, *UN_SMUDGE_RADIUS, g).reshape(b, 1, 1)
    cy, cx = (torch.rand(b, generator=g, dtype=torch.float64) * h).reshape(b, 1, 1), \
        (torch.rand(b, generator=g, dtype=torch.float64) * w).reshape(b, 1, 1)
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    disc = ((yy - cy) ** 2 + (xx - cx) ** 2 <= r * r).unsqueeze(1).to(x.device)
    return torch.where(disc, hazy, x)


def _un_shift(x, g, robot_mask):
    out = torch.empty_like(x)
    h, w = x.shape[-2:]
    for i in range(x.shape[0]):
        dy, dx = (int(_randint(*UN_SHIFT, g)) * int(_sign(1, g)) for _ in range(2))
        padded = F.pad(x[i:i + 1], (abs(dx), abs(dx), abs(dy), abs(dy)), mode="replicate")
        out[i] = padded[0, :, abs(dy) - dy:abs(dy) - dy + h, abs(dx) - dx:abs(dx) - dx + w]
    return out


def _quantised(x, g, steps):
    step = _to(x, _uniform(x.shape[0], *steps, g), -1, *([1] * (x.dim() - 1)))
    return torch.round(x / step) * step


def _un_depth_quantisation(x, g, robot_mask):
    return _quantised(x, g, UN_DEPTH_STEP).clamp(0.0, 1.0)


def _un_dead_channel(x, g, robot_mask):
    b, _, d = x.shape
    n = _randint(*UN_DEAD_CHANNELS, g, b)
    dead = torch.stack([torch.randperm(d, generator=g) < int(k) for k in n]).to(x.device)  # (B, D)
    return torch.where(dead[:, None, :], x[:, :1].expand_as(x), x)


def _un_lag(x, g, robot_mask):
    out = torch.empty_like(x)
    t = x.shape[1]
    for i in range(x.shape[0]):
        lag = int(_randint(*UN_LAG, g))
        out[i, lag:] = x[i, :t - lag]
        out[i, :lag] = x[i, :1]
    return out


def _un_force_quantisation(x, g, robot_mask):
    return _quantised(x, g, UN_FORCE_STEP)


_APPLY_UNSEEN: dict[str, dict[str, Callable]] = {
    "rgb": {"channel_drop": _un_channel_drop, "frame_tear": _un_tear, "smudge": _un_smudge},
    "depth": {"misregistration": _un_shift, "quantisation": _un_depth_quantisation, "frame_tear": _un_tear},
    "force": {"dead_channel": _un_dead_channel, "lag": _un_lag, "quantisation": _un_force_quantisation},
}
#: modality -> unseen fault kinds (see the module docstring): only ever named explicitly, measured
#: on the test split
UNSEEN_KINDS: dict[str, tuple[str, ...]] = {m: tuple(k) for m, k in _APPLY_UNSEEN.items()}
for _m in _APPLY:
    _APPLY[_m].update(_APPLY_UNSEEN[_m])
#: every kind :func:`corrupt` accepts, per modality
VALID_KINDS: dict[str, tuple[str, ...]] = {m: ALL_KINDS[m] + UNSEEN_KINDS[m] for m in KINDS}


def kinds_for(modality: str) -> tuple[str, ...]:
    """The corruption kinds of ``modality``; ValueError listing the valid modalities otherwise."""
    if modality not in KINDS:
        hint = " (proprio is never corrupted)" if modality == "proprio" else ""
        raise ValueError(f"cannot corrupt modality {modality!r}{hint}; valid modalities: {list(KINDS)}")
    return KINDS[modality]


def _check(batch: Mapping[str, torch.Tensor], modality: str, kind: str | None = None) -> None:
    kinds_for(modality)
    kinds = VALID_KINDS[modality]
    if kind is not None and kind not in kinds:
        raise ValueError(f"unknown {modality} corruption kind {kind!r}; valid kinds: {list(kinds)}")
    if modality not in batch:
        raise ValueError(f"batch has no {modality!r} key to corrupt; keys: {sorted(batch)}")


def corrupt(batch: Mapping[str, torch.Tensor], modality: str, kind: str,
            generator: torch.Generator | None = None, robot_mask: torch.Tensor | None = None) -> dict:
    """A new batch with ``batch[modality]`` corrupted by ``kind`` (every sample).

    ``generator`` is a CPU ``torch.Generator`` (None: torch's global generator, not reproducible).
    ``robot_mask`` ((1,128,128) bool, the dataset-wide union of robot pixels) places occlusion
    boxes around the robot. Other keys are the input's tensor objects; the input is not mutated.
    """
    _check(batch, modality, kind)
    out = dict(batch)
    out[modality] = _APPLY[modality][kind](batch[modality], generator, robot_mask)
    return out


def corrupt_random(batch: Mapping[str, torch.Tensor], modality: str,
                   generator: torch.Generator | None = None, robot_mask: torch.Tensor | None = None,
                   kinds: tuple[str, ...] | None = None, return_kinds: bool = False):
    """Corrupt ``modality`` with a kind drawn uniformly per sample (the rollout protocol).

    Returns the new batch, or ``(new_batch, kinds_drawn)`` with ``return_kinds=True`` where
    ``kinds_drawn[i]`` names sample i's corruption. ``kinds`` restricts the draw (default: all of
    ``KINDS[modality]``).
    """
    _check(batch, modality)
    kinds = KINDS[modality] if kinds is None else tuple(kinds)
    for kind in kinds:
        _check(batch, modality, kind)
    if not kinds:
        raise ValueError(f"no corruption kinds to draw from; valid kinds: {list(KINDS[modality])}")
    x = batch[modality]
    draws = torch.randint(len(kinds), (x.shape[0],), generator=generator)
    new = x.clone()
    for k, kind in enumerate(kinds):  # fixed kind order: reproducible from the generator
        idx = (draws == k).nonzero().flatten()
        if len(idx):
            dev_idx = idx.to(x.device)
            new[dev_idx] = _APPLY[modality][kind](x[dev_idx], generator, robot_mask)
    out = dict(batch)
    out[modality] = new
    if return_kinds:
        return out, [kinds[int(k)] for k in draws]
    return out


assert set(KINDS) == set(DROPPABLE)
