"""TorchRL environment over :class:`zoo.envs.peg_insertion.PegInsertionEnv`.

:class:`PegInsertionTorchEnv` is a plain TorchRL ``EnvBase`` (batch size ``[]``):

* ``terminated`` = success (the peg is inserted), ``truncated`` = horizon reached **or** a
  simulator instability (``unstable`` is then True in the step's output); ``done`` = either.
  (robosuite's GymWrapper reports the horizon as ``terminated``, which would stop SAC from
  bootstrapping at the time limit — docs/architecture.md, §5.)
* observation keys (raw sensors, as the simulator gives them): ``rgb`` (3,128,128) uint8,
  ``depth`` (1,128,128) m, ``force`` (32,6), ``proprio`` (13,); plus the bookkeeping flags
  ``success`` (1,) bool and ``unstable`` (1,) bool. ``peg_to_hole`` (3,) is privileged state, kept
  only for logging/probing (no policy reads it).
* action: (3,) Cartesian Δx in [-1, 1]; reward (1,): the env's shaped reward
  (:func:`zoo.envs.reward.compute_reward`).

Seeding: ``set_seed(s)`` makes the *next* reset use task seed ``s``; later resets continue the
env's own generator, so a seeded env replays the same sequence of episodes.

:func:`make_zoo_env` chains the frozen-model transforms of :mod:`zoo.rl.transforms` on top, so the
environment a policy sees emits only the 128-d ``state`` (never images).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import Compose, EnvBase, ExcludeTransform, RewardSum, TransformedEnv

from zoo.datamodules.contract import ACTION_DIM
from zoo.rl.transforms import (
    SensorCorruption,
    ZooEncoder,
    ZooNormalize,
    load_frozen,
    validate_mode,
)

__all__ = ["PegInsertionTorchEnv", "RAW_KEYS", "action_spec", "make_zoo_env"]

#: Raw sensor keys the encoder transforms consume.
RAW_KEYS = ("rgb", "depth", "force", "proprio")


def action_spec(device="cpu") -> Bounded:
    """The task's action: commanded Cartesian Δx in [-1, 1]^3 (the batch contract's ``action``)."""
    return Bounded(-1.0, 1.0, shape=(ACTION_DIM,), dtype=torch.float32, device=device)


class PegInsertionTorchEnv(EnvBase):
    """TorchRL ``EnvBase`` with truncation (see the module docstring). ``env_kwargs`` go to
    :class:`~zoo.envs.peg_insertion.PegInsertionEnv` (``render`` is forced on: the zoo model
    needs RGB-D)."""

    def __init__(self, env_kwargs: Mapping | None = None, seed: int | None = None, device="cpu"):
        super().__init__(device=device, batch_size=torch.Size([]))
        from zoo.envs.peg_insertion import PegInsertionEnv

        kwargs = dict(env_kwargs or {})
        kwargs["render"] = True
        kwargs.setdefault("render_quality", "fast")
        kwargs.pop("with_mask", None)
        self.env_kwargs = kwargs
        self._env = PegInsertionEnv(**kwargs)
        self.horizon = self._env.horizon
        s = self._env.image_size
        self.observation_spec = Composite(
            rgb=Bounded(0, 255, shape=(3, s, s), dtype=torch.uint8, device=device),
            depth=Unbounded(shape=(1, s, s), dtype=torch.float32, device=device),
            force=Unbounded(shape=(32, 6), dtype=torch.float32, device=device),
            proprio=Unbounded(shape=(13,), dtype=torch.float32, device=device),
            peg_to_hole=Unbounded(shape=(3,), dtype=torch.float32, device=device),
            success=Categorical(2, shape=(1,), dtype=torch.bool, device=device),
            unstable=Categorical(2, shape=(1,), dtype=torch.bool, device=device),
            shape=(),
        )
        self.action_spec = action_spec(device)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool, device=device),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool, device=device),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool, device=device),
            shape=(),
        )
        self._next_seed = seed
        #: episodes ended by a simulator instability since construction
        self.unstable_episodes = 0

    @property
    def sim(self):
        """The underlying :class:`PegInsertionEnv`."""
        return self._env

    def _obs(self, obs: Mapping, success: bool, unstable: bool) -> dict:
        dev = self.device
        out = {k: torch.as_tensor(np.asarray(obs[k]), device=dev) for k in (*RAW_KEYS, "peg_to_hole")}
        out["success"] = torch.tensor([success], device=dev)
        out["unstable"] = torch.tensor([unstable], device=dev)
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        seed, self._next_seed = self._next_seed, None
        obs = self._env.reset(seed=seed)
        out = self._obs(obs, False, False)
        false = torch.zeros(1, dtype=torch.bool, device=self.device)
        out.update(done=false.clone(), terminated=false.clone(), truncated=false.clone())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy().astype(np.float64)
        obs, reward, terminated, truncated, info = self._env.step(action)
        unstable = bool(info.get("unstable", False))
        self.unstable_episodes += int(unstable)
        out = self._obs(obs, bool(info.get("success", False)), unstable)
        dev = self.device
        out["reward"] = torch.tensor([float(reward)], dtype=torch.float32, device=dev)
        out["terminated"] = torch.tensor([bool(terminated)], device=dev)
        out["truncated"] = torch.tensor([bool(truncated)], device=dev)
        out["done"] = torch.tensor([bool(terminated or truncated)], device=dev)
        return TensorDict(out, batch_size=self.batch_size, device=dev)

    def _set_seed(self, seed: int | None) -> None:
        self._next_seed = None if seed is None else int(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:  # noqa: D401
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # older signature
            super().close()


def make_zoo_env(model, env_kwargs: Mapping | None = None, mode: str = "normal", corrupt: str | None = None,
                 seed: int = 0, keep_raw: bool = False, reward_sum: bool = True, drop_states: bool = False):
    """One environment emitting the frozen model's 128-d ``state``.

    ``model``: a loaded zoo model or a checkpoint path (loaded here, e.g. inside a ParallelEnv worker).
    ``mode``: ``normal`` | ``compensated`` | ``uncompensated`` (:data:`zoo.rl.transforms.MODES`).
    ``corrupt``: None or a droppable modality corrupted at every step (a kind drawn per step).
    ``keep_raw``: keep the (normalised) sensor tensors in the output (tests, debugging); by default
    they are excluded so collectors and replay buffers carry latents only.
    ``drop_states``: also emit ``state_drop`` (3, 128), z′ per dropped modality (modality-dropout replay).
    """
    validate_mode(mode, corrupt)
    if isinstance(model, str | bytes) or hasattr(model, "__fspath__"):
        torch.set_num_threads(max(1, torch.get_num_threads()))
        model = load_frozen(model, need_thresholds=(mode == "compensated"))
    base = PegInsertionTorchEnv(env_kwargs, seed=seed)
    transforms = [ZooNormalize(model)]
    if corrupt is not None:
        transforms.append(SensorCorruption(corrupt, seed=seed, robot_mask=model.robot_mask))
    transforms.append(ZooEncoder(model, mode, drop_states=drop_states))
    if not keep_raw:
        transforms.append(ExcludeTransform(*RAW_KEYS))
    if reward_sum:
        transforms.append(RewardSum())
    return TransformedEnv(base, Compose(*transforms))
