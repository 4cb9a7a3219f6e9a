"""Square peg-in-hole with a Franka Panda in robosuite 1.5.2 (Lee et al., ICRA 2021, "Experimental Setup").

:class:`PegInsertionEnv` is the API: fixed-camera RGB-D rendering (and the robot mask), the
observation dict, stepping with clipping / validation, and the episode end (success, horizon,
simulator instability). The specification (task, control, observations, reward, contact, camera,
rendering) is docs/environment.md. The other concerns live beside this module:
:mod:`zoo.envs.task` (the robosuite environment), :mod:`zoo.envs.scene` (the MJCF scene),
:mod:`zoo.envs.reward` (reward and success, pure numpy) and :mod:`zoo.envs.preimport` (what must
be set before robosuite is imported). The geometry and reward constants are re-exported here.
"""

from __future__ import annotations

from zoo.envs import preimport  # noqa: F401  (sets MUJOCO_GL / NUMBA_CACHE_DIR before robosuite)

# isort: split

import copy
import inspect
from typing import Any

import mujoco
import numpy as np

from zoo.envs.reward import (
    REACH_HEIGHT,
    SUCCESS_DEPTH,
    SUCCESS_LATERAL,
    SUCCESS_REWARD,
    compute_reward,
    is_success,
)
from zoo.envs.scene import HOLE_DEPTH, HOLE_SIZE, PEG_SIZE
from zoo.envs.task import PegInsertionTask

__all__ = [
    "PegInsertionEnv",
    "compute_reward",
    "is_success",
    "RENDER_QUALITIES",
    "PEG_SIZE",
    "HOLE_SIZE",
    "HOLE_DEPTH",
    "SUCCESS_DEPTH",
    "SUCCESS_LATERAL",
    "REACH_HEIGHT",
    "SUCCESS_REWARD",
]

RENDER_QUALITIES = ("fast", "full")
OUTPUT_MAX = 0.05  # metres of OSC goal displacement per action unit
STATE_DIM = 16
PROPRIO_DIM = 13
DEFAULT_DEPTH_RANGE = (0.15, 0.75)

_BAD_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)


class PegInsertionEnv:
    """Square peg-in-hole (Panda, OSC position, 20 Hz). Specification: docs/environment.md.

    Args:
        render: render the fixed RGB-D camera (``False`` = state/force/proprio only).
        render_quality: ``"fast"`` (collision geoms, no MSAA/shadows/reflections/skybox) or ``"full"``.
        image_size: square image side in pixels (128).
        with_mask: also return ``robot_mask`` (second, segmentation render pass).
        horizon: episode length in control steps (200).
        control_freq: control frequency in Hz (20).
        seed: seed of the task generator (hole / start positions).
        hole_range: hole x/y randomisation half-width, m (0: fixed hole).
        start_lateral_range: ee start x/y offset half-width from the hole, m (0.03).
        start_height_range: peg-tip start height above the hole entrance, m ((0.06, 0.10)).
        output_max: metres of OSC goal displacement per action unit (0.05).
        depth_range: (near, far) metric depth clip range, m ((0.15, 0.75)).
        camera_fovy: vertical field of view of the camera, degrees (45).
    """

    metadata = {"control_freq": 20, "metres_per_action_unit": OUTPUT_MAX}

    def __init__(
        self,
        render: bool = True,
        render_quality: str = "fast",
        image_size: int = 128,
        with_mask: bool = False,
        horizon: int = 200,
        control_freq: float = 20,
        seed: int | None = None,
        hole_range: float = 0.0,
        start_lateral_range: float = 0.03,
        start_height_range: tuple[float, float] = (0.06, 0.10),
        output_max: float = OUTPUT_MAX,
        depth_range: tuple[float, float] = DEFAULT_DEPTH_RANGE,
        camera_fovy: float = 45.0,
    ):
        # the arguments, checked; the first statement, so that locals() holds exactly them
        self._config = _checked_config({k: v for k, v in locals().items() if k != "self"})
        c = self._config  # the attributes read the checked values, so they cannot disagree with .config
        self.render, self.render_quality, self.image_size = c["render"], c["render_quality"], c["image_size"]
        self.with_mask, self.horizon, self.control_freq = c["with_mask"], c["horizon"], c["control_freq"]
        self.depth_range, self.output_max = tuple(c["depth_range"]), c["output_max"]
        self.task_rng = np.random.default_rng(seed)
        self._env = PegInsertionTask(
            task_rng=self.task_rng,
            hole_range=hole_range,
            start_lateral_range=start_lateral_range,
            start_height_range=start_height_range,
            render=self.render,
            render_quality=render_quality,
            output_max=output_max,
            control_freq=control_freq,
            camera_fovy=camera_fovy,
        )
        # robosuite's constructor already ran one internal reset (drawing from the generator):
        # restart it so that ``PegInsertionEnv(seed=s).reset()`` == ``reset(seed=s)``
        self.task_rng = np.random.default_rng(seed)
        self._env.task_rng = self.task_rng
        self.sim = self._env.sim
        self._t = 0
        self._done = True
        self._last_obs: dict[str, Any] | None = None
        if self.render:
            self._setup_render()

    # -- properties -------------------------------------------------------------------------
    @property
    def config(self) -> dict:
        """Plain, JSON-serialisable dict of the constructor arguments."""
        return copy.deepcopy(self._config)

    @classmethod
    def config_for(cls, **kwargs) -> dict:
        """The :attr:`config` of ``PegInsertionEnv(**kwargs)``, checked the same way (the same errors),
        without building a simulator: for a process that only records what its workers simulate."""
        bound = inspect.signature(cls.__init__).bind(None, **kwargs)  # an unknown name: the constructor's TypeError
        bound.apply_defaults()
        return _checked_config({k: v for k, v in bound.arguments.items() if k != "self"})

    @property
    def robosuite_env(self) -> PegInsertionTask:
        return self._env

    @property
    def action_dim(self) -> int:
        return 3

    @property
    def action_low(self) -> np.ndarray:
        return -np.ones(3, dtype=np.float32)

    @property
    def action_high(self) -> np.ndarray:
        return np.ones(3, dtype=np.float32)

    @property
    def timestep(self) -> int:
        return self._t

    @property
    def hole_position(self) -> np.ndarray:
        """Hole entrance (top-surface centre), world m."""
        return self._env.hole_entrance().copy()

    # -- rendering --------------------------------------------------------------------------
    def _setup_render(self):
        ctx = self.sim._render_context_offscreen
        ctx.vopt.geomgroup[:] = 0
        if self.render_quality == "fast":
            ctx.vopt.geomgroup[0] = 1
            for flag in (
                mujoco.mjtRndFlag.mjRND_SHADOW,
                mujoco.mjtRndFlag.mjRND_REFLECTION,
                mujoco.mjtRndFlag.mjRND_SKYBOX,
            ):
                ctx.scn.flags[flag] = 0
        else:
            ctx.vopt.geomgroup[1] = 1
        m = self.sim.model._model
        self._znear = m.vis.map.znear * m.stat.extent
        self._zfar = m.vis.map.zfar * m.stat.extent

    def _render(self) -> dict[str, np.ndarray]:
        s = self.image_size
        ctx = self.sim._render_context_offscreen
        # robosuite renders into whatever GL context is current: with several envs alive (SAC's
        # training and evaluation envs) that is the last one created, and once another env is
        # closed there is none and the images come out black. Make ours current every time.
        ctx.gl_ctx.make_current()
        ctx.render(width=s, height=s, camera_id=self._env.cam_id, segmentation=False)
        rgb, zbuf = ctx.read_pixels(s, s, depth=True)
        n, f = self._znear, self._zfar
        depth = n / (1.0 - zbuf * (1.0 - n / f))  # OpenGL z-buffer -> metric depth
        depth = np.clip(depth, *self.depth_range).astype(np.float32)
        out = {
            "rgb": np.ascontiguousarray(rgb[::-1].transpose(2, 0, 1)),  # flip OpenGL rows
            "depth": np.ascontiguousarray(depth[::-1])[None],
        }
        if self.with_mask:
            ctx.render(width=s, height=s, camera_id=self._env.cam_id, segmentation=True)
            seg = ctx.read_pixels(s, s, segmentation=True)
            is_geom = seg[..., 0] == int(mujoco.mjtObj.mjOBJ_GEOM)
            mask = is_geom & self._env.robot_geom_lookup[seg[..., 1]]
            out["robot_mask"] = np.ascontiguousarray(mask[::-1])[None]
        return out

    # -- observations -----------------------------------------------------------------------
    def _observe(self) -> dict[str, Any]:
        env = self._env
        m, d = self.sim.model._model, self.sim.data._data
        sid = env.eef_sid
        pos = d.site_xpos[sid].copy()
        q_wxyz = np.zeros(4)
        mujoco.mju_mat2Quat(q_wxyz, d.site_xmat[sid])
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, sid, vel, 0)  # [rot, lin], world
        lin, ang = vel[3:], vel[:3]
        p2h = env.peg_to_hole()
        contact = env.peg_contact()
        force = env.ft_history()
        obs: dict[str, Any] = {}
        if self.render:
            obs.update(self._render())
        obs["force"] = force.astype(np.float32)
        obs["proprio"] = np.concatenate([pos, q_wxyz[[1, 2, 3, 0]], lin, ang]).astype(np.float32)
        obs["contact"] = np.bool_(contact)
        obs["peg_to_hole"] = p2h.astype(np.float32)
        obs["state"] = np.concatenate([pos, lin, p2h, [float(contact)], force[-1]]).astype(
            np.float32
        )
        return obs

    @staticmethod
    def _finite(obs: dict[str, Any]) -> bool:
        return all(
            np.all(np.isfinite(v))
            for k, v in obs.items()
            if k in ("depth", "force", "proprio", "peg_to_hole", "state")
        )

    def _sim_ok(self) -> bool:
        d = self.sim.data._data
        return bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))

    def _warning_counts(self) -> tuple[int, ...]:
        d = self.sim.data._data
        return tuple(int(d.warning[w].number) for w in _BAD_WARNINGS)

    # -- API --------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> dict[str, Any]:
        """Start a new episode; ``seed`` reseeds the task generator (same seed => same episode)."""
        if seed is not None:
            self.task_rng = np.random.default_rng(int(seed))
            self._env.task_rng = self.task_rng
        self._env.reset()
        self._t = 0
        self._done = False
        obs = self._observe()
        self._last_obs = obs
        return {k: np.copy(v) for k, v in obs.items()}

    def _validate_action(self, action) -> np.ndarray:
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"action must be a numeric array of shape (3,), got {action!r}") from e
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,) (Cartesian dx), got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        return np.clip(a, -1.0, 1.0)

    def step(self, action):
        """Apply a Cartesian displacement action in [-1, 1]^3 (values outside are clipped).

        Returns ``(obs, reward, terminated, truncated, info)``."""
        a = self._validate_action(action)
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        before = self._warning_counts()
        unstable, obs, err = False, None, None
        try:
            with np.errstate(all="ignore"):
                self._env.step(a)
            if not self._sim_ok() or self._warning_counts() != before:
                unstable = True
            else:
                obs = self._observe()
                unstable = not self._finite(obs)
        except Exception as e:  # noqa: BLE001 - any simulator failure ends the episode cleanly
            unstable, err = True, f"{type(e).__name__}: {e}"
        self._t += 1
        if unstable:
            obs = self._last_obs
            p2h = obs["peg_to_hole"]
            info = {
                "success": False,
                "insertion_depth": float(max(0.0, -p2h[2])),
                "unstable": True,
                "timestep": self._t,
            }
            if err is not None:
                info["error"] = err
            self._done = True
            return {k: np.copy(v) for k, v in obs.items()}, 0.0, False, True, info
        p2h = obs["peg_to_hole"].astype(np.float64)
        success = bool(is_success(p2h))
        reward = float(compute_reward(p2h))
        terminated = success
        truncated = (not terminated) and self._t >= self.horizon
        self._done = terminated or truncated
        self._last_obs = obs
        info = {
            "success": success,
            "insertion_depth": float(max(0.0, -p2h[2])),
            "unstable": False,
            "timestep": self._t,
        }
        return {k: np.copy(v) for k, v in obs.items()}, reward, terminated, truncated, info

    def close(self) -> None:
        env, self._env = getattr(self, "_env", None), None
        if env is not None:
            try:
                env.close()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def _checked_config(a: dict) -> dict:
    """:class:`PegInsertionEnv`'s constructor arguments ``a`` (every name, defaults applied), checked
    and as the plain, JSON-serialisable dict :attr:`PegInsertionEnv.config` returns."""
    if a["render_quality"] not in RENDER_QUALITIES:
        raise ValueError(f"unknown render_quality {a['render_quality']!r}; valid values: {list(RENDER_QUALITIES)}")
    if int(a["horizon"]) < 1:
        raise ValueError(f"horizon must be >= 1, got {a['horizon']}")
    if a["with_mask"] and not a["render"]:
        raise ValueError("with_mask=True needs render=True")
    near, far = a["depth_range"]
    if not (0 < near < far):
        raise ValueError(f"depth_range must be 0 < near < far, got {a['depth_range']}")
    return {
        "render": bool(a["render"]),
        "render_quality": str(a["render_quality"]),
        "image_size": int(a["image_size"]),
        "with_mask": bool(a["with_mask"]),
        "horizon": int(a["horizon"]),
        "control_freq": float(a["control_freq"]),
        "seed": None if a["seed"] is None else int(a["seed"]),
        "hole_range": float(a["hole_range"]),
        "start_lateral_range": float(a["start_lateral_range"]),
        "start_height_range": [float(v) for v in a["start_height_range"]],
        "output_max": float(a["output_max"]),
        "depth_range": [float(v) for v in a["depth_range"]],
        "camera_fovy": float(a["camera_fovy"]),
    }
