"""Reward and success of the peg-insertion task: pure numpy functions of ``peg_to_hole``.

``peg_to_hole`` is the peg tip (bottom centre) minus the hole entrance centre, world metres, as
the simulator observes it and the dataset stores it, so rewards can be recomputed from stored
data (:func:`zoo.rl.sac.load_demos`). This module imports neither robosuite nor MuJoCo. The
formulas and why success is worth ``SUCCESS_REWARD``: docs/environment.md, "Reward and success".
"""

from __future__ import annotations

import numpy as np

__all__ = ["compute_reward", "is_success", "SUCCESS_DEPTH", "SUCCESS_LATERAL", "REACH_HEIGHT",
           "SUCCESS_REWARD"]

SUCCESS_DEPTH = 0.025  # peg tip at least this far below the rim
SUCCESS_LATERAL = 0.004  # and laterally inside (the clearance is 1 mm; 4 mm is a loose bound)
REACH_HEIGHT = 0.02  # the reach stage targets a point this far above the hole entrance
SUCCESS_REWARD = 100.0  # = 1 / (1 - 0.99): success (which ends the episode) beats hovering short of it


def _split(peg_to_hole) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(peg_to_hole, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"peg_to_hole must have shape (..., 3), got {p.shape}")
    lat = np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2)
    return lat, p[..., 2]


def is_success(peg_to_hole) -> bool | np.ndarray:
    """Peg tip >= ``SUCCESS_DEPTH`` (2.5 cm) below the hole rim and within ``SUCCESS_LATERAL``
    (4 mm) of the hole axis. Returns a bool for a (3,) input, a bool array for (..., 3)."""
    lat, h = _split(peg_to_hole)
    ok = (h <= -SUCCESS_DEPTH) & (lat <= SUCCESS_LATERAL)
    return bool(ok) if np.ndim(ok) == 0 else ok


def compute_reward(peg_to_hole, contact=None) -> float | np.ndarray:
    """Staged reward in [0, 1] (docs/environment.md): 0.3 reach + 0.2 align + 0.5 insertion
    depth, and ``SUCCESS_REWARD`` on success. ``contact`` is accepted for API symmetry and ignored, so the reward
    is a pure function of the stored ``peg_to_hole``. Vectorised over (..., 3)."""
    del contact
    lat, h = _split(peg_to_hole)
    r_reach = 1.0 - np.tanh(10.0 * np.sqrt(lat**2 + np.maximum(h - REACH_HEIGHT, 0.0) ** 2))
    r_align = 1.0 - np.tanh(200.0 * lat)
    r_insert = np.where(lat <= SUCCESS_LATERAL, np.clip(-h / SUCCESS_DEPTH, 0.0, 1.0), 0.0)
    r = 0.3 * r_reach + 0.2 * r_align + 0.5 * r_insert
    r = np.where((h <= -SUCCESS_DEPTH) & (lat <= SUCCESS_LATERAL), SUCCESS_REWARD, np.clip(r, 0.0, 1.0))
    return float(r) if np.ndim(r) == 0 else r
