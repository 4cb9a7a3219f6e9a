"""Scripted peg-insertion expert (privileged: reads ``peg_to_hole``).

Phases (metres, m/s; action units are 5 cm of OSC goal displacement, see docs/environment.md):

1. **reach**  move the peg tip to ``HOVER`` = 2 cm above the hole entrance (P-control on the
   offset with velocity damping, clipped to ``MAX_ACTION``);
2. **align**  hold the hover height and centre laterally until the lateral error is
   < ``ALIGN_TOL`` (0.7 mm) and the ee speed < ``ALIGN_SPEED`` (1 cm/s);
3. **insert** descend at a capped speed (``DESCENT_SPEED`` = 3 cm/s above the rim,
   ``INSERT_SPEED`` = 6 cm/s once the tip is inside) while still correcting x/y;
4. **search** if the peg sits on the rim (contact, no depth progress for ``STUCK_STEPS``
   steps), wiggle laterally along a growing spiral around the hole axis; after
   ``MAX_SEARCH_STEPS`` without progress lift back to the hover point and re-align.

Gaussian action noise of std ``noise_std`` is added to every action, then clipped to [-1, 1].
"""

from __future__ import annotations

import numpy as np

__all__ = ["ScriptedExpert"]

UNIT = 0.05  # metres of OSC goal displacement per action unit
HOVER = 0.02
ALIGN_TOL = 0.0007
ALIGN_SPEED = 0.01
DESCENT_SPEED = 0.03  # m/s above the entrance
INSERT_SPEED = 0.06  # m/s once the tip is inside the hole (the walls keep it aligned)
INSIDE_DEPTH = 0.003  # tip this far below the rim counts as inside
MAX_ACTION = 1.0
STUCK_STEPS = 6
MAX_SEARCH_STEPS = 30
RIM_HEIGHT = 0.002  # tip above this height (relative to the entrance) counts as "on the rim"
CONTACT_FORCE = 5.0  # N, |F| above this also counts as contact


class ScriptedExpert:
    """Reach → align → insert → (search) expert. ``act(obs)`` returns a (3,) float32 in [-1, 1]."""

    def __init__(self, noise_std: float = 0.0, seed: int | None = None, control_freq: float = 20.0):
        if noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        self.noise_std = float(noise_std)
        self.dt = 1.0 / float(control_freq)
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Clear the internal phase state (and reseed the noise when ``seed`` is given)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.phase = "reach"
        self._best_h = np.inf
        self._stuck = 0
        self._search_t = 0

    # ------------------------------------------------------------------------------------------
    def _clean_action(self, obs) -> np.ndarray:
        p = np.asarray(obs["peg_to_hole"], dtype=np.float64)
        v = np.asarray(obs["proprio"], dtype=np.float64)[7:10]
        contact = bool(np.asarray(obs.get("contact", False)))
        force = obs.get("force")
        if force is not None:
            contact = contact or float(np.linalg.norm(np.asarray(force)[-1, :3])) > CONTACT_FORCE
        lat = float(np.hypot(p[0], p[1]))
        speed = float(np.linalg.norm(v))
        h = float(p[2])

        if self.phase in ("reach", "align"):
            if h < HOVER - 0.004 and lat > 0.002:
                target_z = HOVER + 0.005  # below the hover height but off-axis: climb first
                xy_gain = 0.0 if h < 0.0 else 1.0
            else:
                target_z = HOVER
                xy_gain = 1.0
            err = np.array([-p[0] * xy_gain, -p[1] * xy_gain, target_z - h])
            a = err / UNIT * 1.2 - 0.25 * v / UNIT * self.dt * 20
            if self.phase == "reach" and lat < 0.003 and abs(h - HOVER) < 0.003:
                self.phase = "align"
            if self.phase == "align" and lat < ALIGN_TOL and speed < ALIGN_SPEED:
                self.phase = "insert"
                self._best_h, self._stuck = h, 0
            return a

        # insert / search: capped descent, keep correcting x/y
        if h < self._best_h - 0.0005:
            self._best_h, self._stuck, self._search_t = h, 0, 0
            if self.phase == "search":
                self.phase = "insert"
        elif contact and h > -RIM_HEIGHT:
            self._stuck += 1
        if self.phase == "insert" and self._stuck >= STUCK_STEPS:
            self.phase, self._search_t = "search", 0
        if lat > 0.004 and h > 0.0:
            self.phase = "reach"  # drifted off the axis above the hole: go back and re-align
            return self._clean_action(obs)

        xy = -p[:2] / UNIT * 1.5 - 0.1 * v[:2] / UNIT
        if self.phase == "search":
            self._search_t += 1
            t = self._search_t
            r = 0.0005 + 0.00005 * t  # growing spiral radius
            ang = 0.9 * t
            xy = xy + np.array([np.cos(ang), np.sin(ang)]) * r / UNIT * 2.0
            if t > MAX_SEARCH_STEPS:
                self.phase = "reach"
        vz_target = -(INSERT_SPEED if h < -INSIDE_DEPTH else DESCENT_SPEED)
        z = (vz_target * self.dt * 3.0) / UNIT - 0.3 * (v[2] - vz_target) / UNIT * self.dt * 20
        if self.phase == "search":
            z = min(z, -0.1)  # keep a light downward press while wiggling
        return np.array([xy[0], xy[1], z])

    def act(self, obs) -> np.ndarray:
        a = self._clean_action(obs)
        if self.noise_std > 0:
            a = a + self.rng.normal(0.0, self.noise_std, size=3)
        return np.clip(a, -MAX_ACTION, MAX_ACTION).astype(np.float32)

    __call__ = act
