"""The peg-insertion scene as MJCF: table arena, hole, fixed camera and the peg on the flange.

Builders only (robosuite's MJCF utilities, no simulation); :meth:`zoo.envs.task.PegInsertionTask._load_model`
assembles them. Geometry, contact and camera choices: docs/environment.md ("Task", "Contact",
"Camera").
"""

from __future__ import annotations

from zoo.envs import preimport  # noqa: F401  (sets MUJOCO_GL / NUMBA_CACHE_DIR before robosuite)

# isort: split

import xml.etree.ElementTree as ET

import numpy as np
from robosuite.models.arenas import TableArena
from robosuite.utils.mjcf_utils import (
    array_to_string,
    find_elements,
    new_body,
    new_element,
    new_geom,
    new_site,
)

__all__ = ["PEG_SIZE", "HOLE_SIZE", "HOLE_DEPTH", "WALL_THICKNESS", "TABLE_TOP_Z", "HOLE_NOMINAL_XY",
           "CAMERA_NAME", "table_arena", "hole_body", "camera_element", "attach_peg"]

# ----------------------------------------------------------------------------------------------
# Geometry (metres)
# ----------------------------------------------------------------------------------------------
PEG_SIZE = (0.014, 0.014, 0.075)  # full extents of the square peg
HOLE_SIZE = 0.016  # square opening (1 mm clearance on every side)
HOLE_DEPTH = 0.05  # wall height above the table = how deep the peg can go
WALL_THICKNESS = 0.02
TABLE_TOP_Z = 0.8
HOLE_NOMINAL_XY = (-0.06, 0.0)  # ~0.5 m in front of the Panda base
TABLE_FRICTION = (1.0, 5e-3, 1e-4)
# peg / hole contact parameters (MuJoCo solref = (timeconst, dampratio), solimp)
CONTACT_FRICTION = (0.5, 5e-3, 1e-4)
CONTACT_SOLREF = (0.04, 1.0)
CONTACT_SOLIMP = (0.9, 0.95, 0.001)
HOLE_RGBA = (0.15, 0.35, 0.8, 1)
PEG_RGBA = (0.9, 0.6, 0.1, 1)
# fixed camera: looks at a point CAMERA_TARGET_HEIGHT above the nominal hole centre on the table,
# from CAMERA_DISTANCE away at the given azimuth (from +x towards +y) and elevation (degrees)
CAMERA_NAME = "peg_cam"
CAMERA_TARGET_HEIGHT = 0.11
CAMERA_DISTANCE = 0.36
CAMERA_AZIMUTH = 35.0
CAMERA_ELEVATION = 45.0


def table_arena(table_full_size) -> TableArena:
    """The table, its top at ``TABLE_TOP_Z``, arena origin at the world origin."""
    arena = TableArena(
        table_full_size=table_full_size,
        table_friction=TABLE_FRICTION,
        table_offset=(0.0, 0.0, TABLE_TOP_Z),
    )
    arena.set_origin([0, 0, 0])
    return arena


def _solid_box(name: str, size, pos, rgba, density: float) -> tuple[ET.Element, ET.Element]:
    """A box as two geoms: ``name`` collides (group 0, the peg/hole contact parameters),
    ``name_vis`` is its visual twin (group 1, no contact, no mass)."""
    collision = new_geom(
        name=name,
        type="box",
        size=size,
        pos=pos,
        group=0,
        rgba=rgba,
        friction=CONTACT_FRICTION,
        solref=CONTACT_SOLREF,
        solimp=CONTACT_SOLIMP,
        density=density,
    )
    visual = new_geom(
        name=f"{name}_vis",
        type="box",
        size=size,
        pos=pos,
        group=1,
        rgba=rgba,
        contype=0,
        conaffinity=0,
        density=0,
    )
    return collision, visual


def hole_body(hole_xy) -> tuple[ET.Element, list[str]]:
    """The hole: 4 static boxes, body origin on the table top at the hole centre ``hole_xy``.
    Returns the body and the names of its collision geoms (the walls)."""
    half, t, hd = HOLE_SIZE / 2, WALL_THICKNESS, HOLE_DEPTH / 2
    walls = [
        ((0.0, half + t / 2, hd), (half + t, t / 2, hd)),
        ((0.0, -half - t / 2, hd), (half + t, t / 2, hd)),
        ((half + t / 2, 0.0, hd), (t / 2, half, hd)),
        ((-half - t / 2, 0.0, hd), (t / 2, half, hd)),
    ]
    hole = new_body(name="hole", pos=(*hole_xy, TABLE_TOP_Z))
    names = []
    for i, (pos, size) in enumerate(walls):
        name = f"hole_wall{i}"
        names.append(name)
        for geom in _solid_box(name, size, pos, HOLE_RGBA, density=500):
            hole.append(geom)
    return hole, names


def _look_at_xyaxes(pos, target) -> np.ndarray:
    fwd = np.asarray(target, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)  # camera y (up); camera looks along -z = fwd
    return np.concatenate([x, y])


def camera_element(name: str, hole_xy, fovy: float) -> ET.Element:
    """The fixed camera looking at the hole region and the lower arm / peg."""
    target = np.array([hole_xy[0], hole_xy[1], TABLE_TOP_Z + CAMERA_TARGET_HEIGHT])
    az, el, dist = np.deg2rad(CAMERA_AZIMUTH), np.deg2rad(CAMERA_ELEVATION), CAMERA_DISTANCE
    cam_pos = target + dist * np.array(
        [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
    )
    return new_element(
        tag="camera",
        name=name,
        pos=array_to_string(cam_pos),
        xyaxes=array_to_string(_look_at_xyaxes(cam_pos, target)),
        fovy=str(fovy),
    )


def attach_peg(robot_model, gripper) -> None:
    """The peg (and its ``peg_tip`` site at the bottom centre) under the null gripper's root
    body, i.e. inside the wrist F/T sensor's subtree."""
    root = find_elements(
        root=robot_model.worldbody,
        tags="body",
        attribs={"name": gripper.root_body},
        return_first=True,
    )
    assert root is not None, "null gripper root body not found"
    px, py, pz = (s / 2 for s in PEG_SIZE)
    for geom in _solid_box("peg", (px, py, pz), (0, 0, pz), PEG_RGBA, density=700):
        root.append(geom)
    root.append(
        new_site(name="peg_tip", pos=(0, 0, PEG_SIZE[2]), size=(0.002,), rgba=(1, 0, 0, 0))
    )
