"""The environment's module layout: the reward needs no simulator, robosuite sees its environment
variables, and ``zoo.envs.peg_insertion`` still exports what it did before the split."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np


def _run(code: str, env: dict | None = None) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_reward_module_imports_neither_robosuite_nor_mujoco():
    code = (
        "import json, sys\n"
        "import zoo.envs.reward, zoo.envs\n"
        "print(json.dumps({m: m in sys.modules for m in ('robosuite', 'mujoco')}))"
    )
    assert _run(code) == {"robosuite": False, "mujoco": False}


def test_demos_use_the_reward_module():
    from zoo.envs import reward
    from zoo.rl import sac

    assert sac.compute_reward is reward.compute_reward and sac.is_success is reward.is_success


def test_mujoco_gl_is_set_before_robosuite_and_mujoco_are_imported():
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    code = (
        "import json, os\n"
        "import zoo.envs.peg_insertion\n"
        "import mujoco.gl_context as gl\n"
        "import robosuite.utils.binding_utils as bu\n"
        "print(json.dumps([os.environ['MUJOCO_GL'], gl._MUJOCO_GL, bu._MUJOCO_GL]))"
    )
    assert _run(code, env) == ["egl", "egl", "egl"]


def test_peg_insertion_keeps_its_names():
    import zoo.envs
    from zoo.envs import peg_insertion, reward, scene

    assert zoo.envs.PegInsertionEnv is peg_insertion.PegInsertionEnv
    for name in ("compute_reward", "is_success", "SUCCESS_DEPTH", "SUCCESS_LATERAL", "REACH_HEIGHT",
                 "SUCCESS_REWARD"):
        assert getattr(peg_insertion, name) is getattr(reward, name), name
    for name in ("PEG_SIZE", "HOLE_SIZE", "HOLE_DEPTH"):
        assert getattr(peg_insertion, name) is getattr(scene, name), name
    assert all(hasattr(peg_insertion, name) for name in peg_insertion.__all__)
    assert peg_insertion.RENDER_QUALITIES == ("fast", "full")
    assert np.isclose(peg_insertion.PegInsertionEnv.metadata["metres_per_action_unit"], 0.05)
