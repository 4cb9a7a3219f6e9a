"""Simulation: the robosuite peg-insertion task and its scripted expert (docs/environment.md).

``PegInsertionEnv`` is imported on first use, so ``zoo.envs``, :mod:`zoo.envs.reward` and
:mod:`zoo.envs.expert` stay importable without robosuite / MuJoCo (e.g. to recompute rewards
from a dataset).
"""

from zoo.envs.expert import ScriptedExpert
from zoo.envs.reward import compute_reward, is_success

__all__ = ["PegInsertionEnv", "ScriptedExpert", "compute_reward", "is_success"]


def __getattr__(name: str):
    if name == "PegInsertionEnv":  # imports robosuite and MuJoCo
        from zoo.envs.peg_insertion import PegInsertionEnv

        return PegInsertionEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
