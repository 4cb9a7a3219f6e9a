"""Simulation: the robosuite peg-insertion task and its scripted expert."""

from zoo.envs.expert import ScriptedExpert
from zoo.envs.peg_insertion import PegInsertionEnv, compute_reward, is_success

__all__ = ["PegInsertionEnv", "ScriptedExpert", "compute_reward", "is_success"]
