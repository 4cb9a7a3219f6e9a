"""Square peg-in-hole with a Franka Panda in robosuite 1.5.2 (Lee et al., ICRA 2021, "Experimental Setup").

Task
----
A square peg (1.4 x 1.4 x 7.5 cm) is fixed to the Panda's flange (robosuite ``NullGripper``; the peg
sits under the null gripper's root body, i.e. inside the wrist F/T sensor's subtree). A square hole
(1.6 x 1.6 cm opening = 1 mm clearance on every side, 5 cm deep) is built from 4 static boxes on
the table. Per reset the hole moves uniformly within +-``hole_range`` in x/y around a nominal spot
(default 0: a fixed hole, see "Why a fixed hole"), and the end effector starts
``start_lateral_range`` (+-3 cm) off the hole in x/y with the peg tip ``start_height_range``
(6-10 cm) above the hole entrance, peg exactly vertical (damped-least-squares IK at reset; the OSC
orientation goal is pinned to that vertical pose).

Why a fixed hole: the camera sees ~2.6 mm per pixel at the hole, and success needs the peg within
1 mm of the hole axis. With the hole randomised +-2.5 cm, a linear probe located the hole from the
2-epoch CCM latent to 6.0 mm lateral MAE only (5.2 mm after 12 epochs) and demo-seeded SAC stayed
at 0% success; with the hole fixed (the start still randomised) the probe error is 2.3 mm and the
offset comes from proprioception, which the latent carries. ``hole_range`` > 0 remains available.

Control
-------
Operational-space position control (robosuite ``BASIC`` composite controller, arm part
``OSC_POSITION``, kp 150, critically damped), **20 Hz** control, simulation timestep 2 ms
(25 physics substeps per control step). The action is a 3-D Cartesian displacement
``dx in [-1, 1]^3`` (world/base axes) scaled by ``output_max`` = **0.05 m per unit**: the OSC goal
is set 5 cm * a from the current position; at steady state one step at ``a = 1`` moves ~1.2 cm.
Default horizon 200 steps (10 s).

Observations (dict of numpy arrays)
-----------------------------------
========== ================= =================================================================
key        shape / dtype     meaning
========== ================= =================================================================
rgb        (3,128,128) u8    fixed camera ``peg_cam``, channels first, row 0 = top of the image
depth      (1,128,128) f32   metric depth along the optical axis (m), clipped to ``depth_range``
                             = (0.15, 0.75) m; background / far geometry reads 0.75
force      (32,6) f32        last 32 wrist F/T readings (Fx,Fy,Fz N; Tx,Ty,Tz N*m) sampled at the
                             **physics substep rate** (2 ms; 25 per control step), sensor (flange)
                             frame, bias tared at reset, oldest first
proprio    (13,) f32         ee position (3, world m) | ee orientation quaternion xyzw (4) |
                             ee linear velocity (3, m/s) | ee angular velocity (3, rad/s)
contact    () bool           peg geom touching a hole wall (``check_contact``)
peg_to_hole (3,) f32         peg tip (bottom centre) minus hole entrance centre (top-surface
                             centre), world m; privileged state (expert, reward, labels)
state      (16,) f32         true low-dimensional state: ee pos (0:3) | ee lin vel (3:6) |
                             peg_to_hole (6:9) | contact (9) | latest tared F/T (10:16)
robot_mask (1,128,128) bool  robot + peg pixels (segmentation pass, same camera);
                             only with ``with_mask=True``
========== ================= =================================================================
With ``render=False`` the ``rgb``/``depth``/``robot_mask`` keys are absent (state-only use).

Reward and success (pure functions of ``peg_to_hole`` = p, see :func:`compute_reward`)
------------------------------------------------------------------------------------
``lat = ||p_xy||``, ``h = p_z`` (height of the peg tip above the hole entrance).

* success: ``h <= -0.025`` (peg tip >= 2.5 cm below the rim) and ``lat <= 0.004`` m
* reward = ``SUCCESS_REWARD`` (100) on success, else ``0.3 r_reach + 0.2 r_align + 0.5 r_insert``
  in [0, 1):

  - reach  ``r_reach = 1 - tanh(10 * sqrt(lat^2 + max(h - 0.02, 0)^2))`` (distance to the
    approach column that starts 2 cm above the hole),
  - align  ``r_align = 1 - tanh(200 * lat)`` (1 mm lateral error -> 0.80),
  - insert ``r_insert = clip(-h / 0.025, 0, 1)`` if ``lat <= 0.004`` else 0.

Success ends the episode, so its reward must outweigh staying just short of it: at 1.0 (the first
version) SAC learned to hold the peg 15 mm deep and collect ~0.75 per step (discounted value ~75
at gamma 0.99) rather than finish (value 1). 100 = 1 / (1 - 0.99) is the value of holding the
peg inserted for ever, the upper bound of every non-success return at the zoo's gamma.

Episode end: ``terminated`` = success; ``truncated`` = horizon reached or simulation instability
(NaN/Inf in qpos/qvel/observation, a MuJoCo bad-state warning, or an exception inside the
simulator); on instability ``info["unstable"] = True`` and the last good observation is returned.

Actions outside [-1, 1] are clipped; a wrong shape or a non-finite value raises ``ValueError``;
stepping a finished episode raises ``RuntimeError`` (call ``reset``).

Contact: peg and hole walls use ``solref = (0.04, 1)``, ``solimp = (0.9, 0.95, 0.001)``, friction
0.5. With a stiff ``solref`` of 0.01 the peg chattered on the rim (contact on/off every 5
substeps, 300-1100 N spikes); with these values pressing at ``a_z = -0.3`` gives a steady
~80 N with continuous contact.

Camera
------
One fixed camera ``peg_cam`` (added to the arena), 0.36 m from a point 11 cm above the nominal
hole centre, azimuth 35 deg, elevation 45 deg, fovy 45 deg: at 128 px the hole entrance is
~0.40 m away, i.e. ~2.6 mm per pixel across the view (<= 3.2 mm/px along the foreshortened table
direction); the peg and the lower arm/flange stay in frame for every start pose.

Rendering
---------
``render_quality="fast"`` (CPU default): collision geoms only, MSAA off (``offsamples=0``),
shadows, reflections and skybox off. ``"full"``: visual meshes. ``render=False``: no cameras.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault(
    "NUMBA_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "zoo", "numba")
)

import copy  # noqa: E402
from collections import OrderedDict  # noqa: E402
from typing import Any  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from robosuite.controllers import load_composite_controller_config  # noqa: E402
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv  # noqa: E402
from robosuite.models.arenas import TableArena  # noqa: E402
from robosuite.models.tasks import ManipulationTask  # noqa: E402
from robosuite.utils.mjcf_utils import (  # noqa: E402
    array_to_string,
    find_elements,
    new_body,
    new_element,
    new_geom,
    new_site,
)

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

# ----------------------------------------------------------------------------------------------
# Geometry and task constants (metres)
# ----------------------------------------------------------------------------------------------
PEG_SIZE = (0.014, 0.014, 0.075)  # full extents of the square peg
HOLE_SIZE = 0.016  # square opening (1 mm clearance on every side)
HOLE_DEPTH = 0.05  # wall height above the table = how deep the peg can go
WALL_THICKNESS = 0.02
TABLE_TOP_Z = 0.8
HOLE_NOMINAL_XY = (-0.06, 0.0)  # ~0.5 m in front of the Panda base
SUCCESS_DEPTH = 0.025  # peg tip at least this far below the rim
SUCCESS_LATERAL = 0.004  # and laterally inside (the clearance is 1 mm; 4 mm is a loose bound)
REACH_HEIGHT = 0.02  # the reach stage targets a point this far above the hole entrance
SUCCESS_REWARD = 100.0  # = 1 / (1 - 0.99): success (which ends the episode) beats hovering short of it
RENDER_QUALITIES = ("fast", "full")
OUTPUT_MAX = 0.05  # metres of OSC goal displacement per action unit
SIM_TIMESTEP = 0.002
FORCE_HISTORY = 32
STATE_DIM = 16
PROPRIO_DIM = 13
DEFAULT_DEPTH_RANGE = (0.15, 0.75)
# peg / hole contact parameters (MuJoCo solref = (timeconst, dampratio), solimp)
CONTACT_FRICTION = (0.5, 5e-3, 1e-4)
CONTACT_SOLREF = (0.04, 1.0)
CONTACT_SOLIMP = (0.9, 0.95, 0.001)
# fixed camera: looks at a point CAMERA_TARGET_HEIGHT above the nominal hole centre on the table,
# from CAMERA_DISTANCE away at the given azimuth (from +x towards +y) and elevation (degrees)
CAMERA_TARGET_HEIGHT = 0.11
CAMERA_DISTANCE = 0.36
CAMERA_AZIMUTH = 35.0
CAMERA_ELEVATION = 45.0

_BAD_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)


# ----------------------------------------------------------------------------------------------
# Reward / success: pure functions of peg_to_hole (vectorised over (..., 3))
# ----------------------------------------------------------------------------------------------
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
    """Staged reward in [0, 1] (see the module docstring): 0.3 reach + 0.2 align + 0.5 insertion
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


# ----------------------------------------------------------------------------------------------
# The robosuite task
# ----------------------------------------------------------------------------------------------
def _look_at_xyaxes(pos, target) -> np.ndarray:
    fwd = np.asarray(target, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)  # camera y (up); camera looks along -z = fwd
    return np.concatenate([x, y])


class _PegInsertionTask(ManipulationEnv):
    """robosuite environment; use :class:`PegInsertionEnv` (the clean API) instead."""

    CAMERA = "peg_cam"

    def __init__(
        self,
        task_rng: np.random.Generator,
        hole_range: float,
        start_lateral_range: float,
        start_height_range: tuple[float, float],
        render: bool,
        render_quality: str,
        output_max: float,
        control_freq: float,
        camera_fovy: float,
    ):
        # NOTE: robosuite's base env owns ``self.rng``; ours is ``self.task_rng``.
        self.task_rng = task_rng
        self.hole_range = float(hole_range)
        self.start_lateral_range = float(start_lateral_range)
        self.start_height_range = tuple(float(v) for v in start_height_range)
        self.render_quality = render_quality
        self.camera_fovy = float(camera_fovy)
        self.table_full_size = (0.8, 0.8, 0.05)
        self.hole_xy = np.array(HOLE_NOMINAL_XY, dtype=np.float64)
        self.ft_bias = np.zeros(6)
        self.ft_buffer = np.zeros((FORCE_HISTORY, 6))
        self.ft_index = 0  # next write slot of the ring buffer
        self._ft_recording = False

        cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
        arm = cfg["body_parts"]["right"]
        arm["type"] = "OSC_POSITION"
        arm["output_max"] = [output_max] * 3
        arm["output_min"] = [-output_max] * 3
        arm.pop("gripper", None)
        cfg["body_parts"] = {"right": arm}  # the Panda has no torso/head/base/legs/left arm

        full = render_quality == "full"
        super().__init__(
            robots="Panda",
            controller_configs=cfg,
            gripper_types=None,
            base_types="default",
            initialization_noise=None,  # noise tilts the peg ~1 deg and jams it on the rim
            use_camera_obs=False,  # the wrapper renders itself (one RGB-D pass)
            has_renderer=False,
            has_offscreen_renderer=render,
            render_camera=None,
            render_collision_mesh=not full,
            render_visual_mesh=full,
            control_freq=control_freq,
            lite_physics=True,
            horizon=10**9,
            ignore_done=True,
            hard_reset=False,
            renderer="mujoco",
        )

    # -- model ------------------------------------------------------------------------------
    def _load_model(self):
        super()._load_model()
        robot = self.robots[0]
        robot.robot_model.set_base_xpos(
            robot.robot_model.base_xpos_offset["table"](self.table_full_size[0])
        )
        arena = TableArena(
            table_full_size=self.table_full_size,
            table_friction=(1.0, 5e-3, 1e-4),
            table_offset=(0.0, 0.0, TABLE_TOP_Z),
        )
        arena.set_origin([0, 0, 0])

        # hole: 4 static boxes; body origin on the table top at the hole centre
        half, t, hd = HOLE_SIZE / 2, WALL_THICKNESS, HOLE_DEPTH / 2
        walls = [
            ((0.0, half + t / 2, hd), (half + t, t / 2, hd)),
            ((0.0, -half - t / 2, hd), (half + t, t / 2, hd)),
            ((half + t / 2, 0.0, hd), (t / 2, half, hd)),
            ((-half - t / 2, 0.0, hd), (t / 2, half, hd)),
        ]
        hole = new_body(name="hole", pos=(*self.hole_xy, TABLE_TOP_Z))
        self.hole_geom_names = []
        for i, (pos, size) in enumerate(walls):
            name = f"hole_wall{i}"
            self.hole_geom_names.append(name)
            hole.append(
                new_geom(
                    name=name,
                    type="box",
                    size=size,
                    pos=pos,
                    group=0,
                    rgba=(0.15, 0.35, 0.8, 1),
                    friction=CONTACT_FRICTION,
                    solref=CONTACT_SOLREF,
                    solimp=CONTACT_SOLIMP,
                    density=500,
                )
            )
            hole.append(
                new_geom(
                    name=f"hole_wall{i}_vis",
                    type="box",
                    size=size,
                    pos=pos,
                    group=1,
                    rgba=(0.15, 0.35, 0.8, 1),
                    contype=0,
                    conaffinity=0,
                    density=0,
                )
            )
        arena.worldbody.append(hole)

        # fixed camera looking at the hole region and the lower arm / peg
        target = np.array([self.hole_xy[0], self.hole_xy[1], TABLE_TOP_Z + CAMERA_TARGET_HEIGHT])
        az, el, dist = np.deg2rad(CAMERA_AZIMUTH), np.deg2rad(CAMERA_ELEVATION), CAMERA_DISTANCE
        cam_pos = target + dist * np.array(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
        )
        arena.worldbody.append(
            new_element(
                tag="camera",
                name=self.CAMERA,
                pos=array_to_string(cam_pos),
                xyaxes=array_to_string(_look_at_xyaxes(cam_pos, target)),
                fovy=str(self.camera_fovy),
            )
        )

        # peg under the null gripper's root body (inside the F/T sensor subtree)
        gripper = robot.gripper["right"]
        root = find_elements(
            root=robot.robot_model.worldbody,
            tags="body",
            attribs={"name": gripper.root_body},
            return_first=True,
        )
        assert root is not None, "null gripper root body not found"
        px, py, pz = (s / 2 for s in PEG_SIZE)
        root.append(
            new_geom(
                name="peg",
                type="box",
                size=(px, py, pz),
                pos=(0, 0, pz),
                group=0,
                rgba=(0.9, 0.6, 0.1, 1),
                friction=CONTACT_FRICTION,
                solref=CONTACT_SOLREF,
                solimp=CONTACT_SOLIMP,
                density=700,
            )
        )
        root.append(
            new_geom(
                name="peg_vis",
                type="box",
                size=(px, py, pz),
                pos=(0, 0, pz),
                group=1,
                rgba=(0.9, 0.6, 0.1, 1),
                contype=0,
                conaffinity=0,
                density=0,
            )
        )
        root.append(
            new_site(name="peg_tip", pos=(0, 0, PEG_SIZE[2]), size=(0.002,), rgba=(1, 0, 0, 0))
        )

        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[robot.robot_model])

    def _initialize_sim(self, xml_string=None):
        super()._initialize_sim(xml_string)
        m = self.sim.model._model
        m.opt.timestep = SIM_TIMESTEP
        self.model_timestep = SIM_TIMESTEP
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, 256)
        m.vis.global_.offheight = max(m.vis.global_.offheight, 256)
        if self.render_quality == "fast":
            m.vis.quality.offsamples = 0
            m.vis.quality.shadowsize = 0

    def _setup_references(self):
        super()._setup_references()
        m = self.sim.model._model
        robot = self.robots[0]
        self.peg_geom_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "peg")
        self.peg_tip_sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "peg_tip")
        self.hole_bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hole")
        self.cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, self.CAMERA)
        self.eef_site_name = robot.gripper["right"].important_sites["grip_site"]
        self.eef_sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, self.eef_site_name)
        sens = robot.gripper["right"].important_sensors
        f_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, sens["force_ee"])
        t_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, sens["torque_ee"])
        self.force_adr = int(m.sensor_adr[f_id])
        self.torque_adr = int(m.sensor_adr[t_id])
        root_bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.robot_model.root_body)
        self.robot_geom_lookup = np.zeros(m.ngeom + 1, dtype=bool)  # index objid (+ -1 -> last)
        self.robot_geom_lookup[: m.ngeom] = m.body_rootid[m.geom_bodyid] == root_bid
        self.arm_qpos_idx = np.asarray(robot._ref_joint_pos_indexes)
        self.arm_dof_idx = np.asarray(robot._ref_joint_vel_indexes)

    def _setup_observables(self):
        return OrderedDict()  # the wrapper builds observations itself (cheaper)

    # -- F/T at the substep rate ------------------------------------------------------------
    def ft_raw(self) -> np.ndarray:
        sd = self.sim.data._data.sensordata
        return np.concatenate(
            [sd[self.force_adr : self.force_adr + 3], sd[self.torque_adr : self.torque_adr + 3]]
        )

    def _update_observables(self, force=False):
        # base step() calls this once after every physics substep
        if self._ft_recording and not force:
            self.ft_buffer[self.ft_index] = self.ft_raw() - self.ft_bias
            self.ft_index = (self.ft_index + 1) % FORCE_HISTORY

    def ft_history(self) -> np.ndarray:
        return np.roll(self.ft_buffer, -self.ft_index, axis=0)  # oldest first

    # -- reset ------------------------------------------------------------------------------
    def _target_rotation(self, R_home: np.ndarray) -> np.ndarray:
        """Peg exactly vertical (eef z = -world z), yaw snapped to the nearest world axis."""
        z = np.array([0.0, 0.0, -1.0])
        x = R_home[:, 0].copy()
        x[2] = 0.0
        k = int(np.argmax(np.abs(x[:2])))
        x = np.zeros(3)
        x[k] = np.sign(R_home[k, 0]) or 1.0
        y = np.cross(z, x)
        return np.stack([x, y, z], axis=1)

    def _solve_ik(self, target_pos, target_R, iters=200):
        m, d = self.sim.model._model, self.sim.data._data
        q = d.qpos[self.arm_qpos_idx].copy()
        lo = m.jnt_range[m.dof_jntid[self.arm_dof_idx], 0]
        hi = m.jnt_range[m.dof_jntid[self.arm_dof_idx], 1]
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        for _ in range(iters):
            d.qpos[self.arm_qpos_idx] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            pos = d.site_xpos[self.eef_sid]
            R = d.site_xmat[self.eef_sid].reshape(3, 3)
            e_p = target_pos - pos
            e_r = 0.5 * sum(np.cross(R[:, i], target_R[:, i]) for i in range(3))
            err = np.concatenate([e_p, e_r])
            if np.linalg.norm(e_p) < 1e-7 and np.linalg.norm(e_r) < 1e-6:
                break
            mujoco.mj_jacSite(m, d, jacp, jacr, self.eef_sid)
            J = np.vstack([jacp[:, self.arm_dof_idx], jacr[:, self.arm_dof_idx]])
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), err)
            q = np.clip(q + dq, lo, hi)
        d.qpos[self.arm_qpos_idx] = q
        return q

    def _reset_internal(self):
        self._ft_recording = False
        super()._reset_internal()  # robot to its home pose, controllers rebuilt
        sim, m, d = self.sim, self.sim.model._model, self.sim.data._data
        rng = self.task_rng
        self.hole_xy = np.array(HOLE_NOMINAL_XY) + rng.uniform(-self.hole_range, self.hole_range, 2)
        m.body_pos[self.hole_bid] = (*self.hole_xy, TABLE_TOP_Z)
        off = rng.uniform(-self.start_lateral_range, self.start_lateral_range, 2)
        h = rng.uniform(*self.start_height_range)
        target = np.array([*(self.hole_xy + off), TABLE_TOP_Z + HOLE_DEPTH + h + PEG_SIZE[2]])
        mujoco.mj_kinematics(m, d)
        R_t = self._target_rotation(d.site_xmat[self.eef_sid].reshape(3, 3))
        q = self._solve_ik(target, R_t)
        d.qvel[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        sim.forward()

        robot = self.robots[0]
        ctrl = self.arm_ctrl = robot.part_controllers["right"]
        ctrl.update(force=True)
        ctrl.update_initial_joints(q)  # nullspace target + goal reset at the new pose
        ctrl.update(force=True)
        ctrl.reset_goal()
        # pin the orientation goal (in the controller's base frame) to the vertical pose
        pinned = ctrl.origin_ori.T @ R_t
        ctrl.goal_ori = pinned.copy()
        ctrl.compute_goal_ori = lambda delta, goal_update_mode=None, _p=pinned: _p.copy()

        # tare the F/T sensor at rest and fill the history with the tared value
        self.ft_bias = self.ft_raw().copy()
        self.ft_buffer[:] = 0.0
        self.ft_index = 0
        self._ft_recording = True

    def reward(self, action=None):
        return 0.0  # the wrapper computes compute_reward(peg_to_hole)

    # -- privileged state --------------------------------------------------------------------
    def hole_entrance(self) -> np.ndarray:
        return self.sim.data._data.xpos[self.hole_bid] + np.array([0.0, 0.0, HOLE_DEPTH])

    def peg_to_hole(self) -> np.ndarray:
        return self.sim.data._data.site_xpos[self.peg_tip_sid] - self.hole_entrance()

    def peg_contact(self) -> bool:
        return bool(self.check_contact("peg", self.hole_geom_names))

    def _check_success(self):
        return is_success(self.peg_to_hole())


# ----------------------------------------------------------------------------------------------
# Clean API
# ----------------------------------------------------------------------------------------------
class PegInsertionEnv:
    """Square peg-in-hole (Panda, OSC position, 20 Hz). See the module docstring for details.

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
        if render_quality not in RENDER_QUALITIES:
            raise ValueError(
                f"unknown render_quality {render_quality!r}; valid values: {list(RENDER_QUALITIES)}"
            )
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if with_mask and not render:
            raise ValueError("with_mask=True needs render=True")
        if not (0 < depth_range[0] < depth_range[1]):
            raise ValueError(f"depth_range must be 0 < near < far, got {depth_range}")
        self._config = {
            "render": bool(render),
            "render_quality": str(render_quality),
            "image_size": int(image_size),
            "with_mask": bool(with_mask),
            "horizon": int(horizon),
            "control_freq": float(control_freq),
            "seed": None if seed is None else int(seed),
            "hole_range": float(hole_range),
            "start_lateral_range": float(start_lateral_range),
            "start_height_range": [float(v) for v in start_height_range],
            "output_max": float(output_max),
            "depth_range": [float(v) for v in depth_range],
            "camera_fovy": float(camera_fovy),
        }
        self.render = bool(render)
        self.render_quality = render_quality
        self.image_size = int(image_size)
        self.with_mask = bool(with_mask)
        self.horizon = int(horizon)
        self.control_freq = float(control_freq)
        self.depth_range = (float(depth_range[0]), float(depth_range[1]))
        self.output_max = float(output_max)
        self.task_rng = np.random.default_rng(seed)
        self._env = _PegInsertionTask(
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

    @property
    def robosuite_env(self) -> _PegInsertionTask:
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
