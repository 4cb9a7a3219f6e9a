"""The robosuite side of the peg-insertion task: :class:`PegInsertionTask` (a ``ManipulationEnv``).

Controller (OSC position, no orientation control), the scene of :mod:`zoo.envs.scene`, physics
and offscreen-buffer settings, the wrist F/T history at the physics substep rate, and the reset
(hole and start pose drawn from ``task_rng``, peg made vertical by damped-least-squares IK, OSC
orientation goal pinned). Use :class:`zoo.envs.peg_insertion.PegInsertionEnv`, the clean API; the
specification is docs/environment.md.
"""

from __future__ import annotations

from zoo.envs import preimport  # noqa: F401  (sets MUJOCO_GL / NUMBA_CACHE_DIR before robosuite)

# isort: split

from collections import OrderedDict

import mujoco
import numpy as np
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.tasks import ManipulationTask

from zoo.envs.reward import is_success
from zoo.envs.scene import (
    CAMERA_NAME,
    HOLE_DEPTH,
    HOLE_NOMINAL_XY,
    PEG_SIZE,
    TABLE_TOP_Z,
    attach_peg,
    camera_element,
    hole_body,
    table_arena,
)

__all__ = ["PegInsertionTask", "osc_position_config", "SIM_TIMESTEP", "FORCE_HISTORY"]

SIM_TIMESTEP = 0.002
FORCE_HISTORY = 32


def osc_position_config(output_max: float) -> dict:
    """robosuite ``BASIC`` composite controller for the Panda with the arm part ``OSC_POSITION``
    (``output_max`` metres of goal displacement per action unit) and no other part."""
    cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
    arm = cfg["body_parts"]["right"]
    arm["type"] = "OSC_POSITION"
    arm["output_max"] = [output_max] * 3
    arm["output_min"] = [-output_max] * 3
    arm.pop("gripper", None)
    cfg["body_parts"] = {"right": arm}  # the Panda has no torso/head/base/legs/left arm
    return cfg


class PegInsertionTask(ManipulationEnv):
    """robosuite environment; use :class:`~zoo.envs.peg_insertion.PegInsertionEnv` (the clean API) instead."""

    CAMERA = CAMERA_NAME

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

        cfg = osc_position_config(output_max)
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
        arena = table_arena(self.table_full_size)
        hole, self.hole_geom_names = hole_body(self.hole_xy)
        arena.worldbody.append(hole)
        arena.worldbody.append(camera_element(self.CAMERA, self.hole_xy, self.camera_fovy))
        attach_peg(robot.robot_model, robot.gripper["right"])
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
        return 0.0  # the wrapper computes zoo.envs.reward.compute_reward(peg_to_hole)

    # -- privileged state --------------------------------------------------------------------
    def hole_entrance(self) -> np.ndarray:
        return self.sim.data._data.xpos[self.hole_bid] + np.array([0.0, 0.0, HOLE_DEPTH])

    def peg_to_hole(self) -> np.ndarray:
        return self.sim.data._data.site_xpos[self.peg_tip_sid] - self.hole_entrance()

    def peg_contact(self) -> bool:
        return bool(self.check_contact("peg", self.hole_geom_names))

    def _check_success(self):
        return is_success(self.peg_to_hole())

