"""SAC on the frozen representation, in the TorchRL recipe style (``make_*`` factories).

* :func:`make_env` — one :func:`zoo.rl.env.make_zoo_env` or, with ``num_envs > 1``, a
  ``ParallelEnv`` of them (each worker loads the frozen model from the checkpoint path and
  encodes its own observations);
* :func:`make_agent` — 2-layer tanh-Gaussian actor on the 128-d ``state`` and a Q critic
  (state ⊕ action → 2×``hidden`` MLP with LayerNorm → 1), TorchRL ``MLP`` s; SACLoss makes the twin
  copies; the action size is the env's (:func:`zoo.rl.env.action_spec`); optionally both read the
  state through a fitted :class:`StateWhitening` (``rl.state_norm``, beyond the paper);
* :func:`make_loss` — ``SACLoss`` (2 Q nets, auto-tuned entropy, target entropy −|A|) + ``SoftUpdate``;
* :func:`make_optimizers` — Adam for actor, critics and α;
* :func:`make_collector` — TorchRL ``Collector`` (stochastic actions during collection);
* :func:`make_replay_buffer` — ``TensorDictReplayBuffer`` over a ``LazyTensorStorage`` holding
  only :data:`TRANSITION_KEYS` (latents, actions, rewards, flags — never images);
* :func:`load_demos` — the collected dataset's transitions encoded by the same frozen model
  (batched), rewards recomputed with :func:`zoo.envs.reward.compute_reward` from
  ``peg_to_hole_next``.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ParallelEnv
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate
from tqdm.auto import tqdm

from zoo.datamodules.checks import check_mode, read_checked_episodes
from zoo.datamodules.contract import DROPPABLE
from zoo.datamodules.peg_insertion import index_episodes, split_episodes
from zoo.envs.reward import compute_reward, is_success
from zoo.errors import ConfigError
from zoo.rl.env import action_spec, make_zoo_env
from zoo.rl.transforms import encode_state, state_dim

__all__ = ["TRANSITION_KEYS", "make_env", "make_agent", "make_loss", "make_optimizers", "make_collector",
           "make_replay_buffer", "load_demos", "resolve_checkpoint", "read_split_episodes", "dropout_augment",
           "transitions", "StateWhitening", "fit_state_whitening"]

#: What a replay buffer stores per transition.
TRANSITION_KEYS = ("state", "action", ("next", "state"), ("next", "reward"), ("next", "done"),
                   ("next", "terminated"), ("next", "truncated"))
#: the env's action size (:func:`zoo.rl.env.action_spec`: Δx in [-1, 1]^3)
ACTION_DIM = int(action_spec().shape[-1])


def resolve_checkpoint(run) -> Path:
    """A representation run directory (``…/checkpoints/last.ckpt``) or a ``.ckpt`` file."""
    if run is None or str(run) in ("", "???"):
        raise ConfigError("run is not set: give the representation run directory, e.g. run=runs/demo/ccm")
    p = Path(str(run)).expanduser()
    if p.is_file():
        return p
    cand = p / "checkpoints" / "last.ckpt"
    if cand.is_file():
        return cand
    raise ConfigError(f"run={run}: no checkpoint at {cand} (train one with python -m zoo.fit)")


# --- environments -------------------------------------------------------------------------------
def _env_worker(model_path: str, env_kwargs: dict, mode: str, corrupt, seed: int, drop_states: bool = False):
    torch.set_num_threads(1)
    return make_zoo_env(model_path, env_kwargs, mode=mode, corrupt=corrupt, seed=seed, drop_states=drop_states)


def make_env(model, env_kwargs: Mapping | None = None, mode: str = "normal", corrupt: str | None = None,
             seed: int = 0, num_envs: int = 1, drop_states: bool = False):
    """``num_envs == 1``: a single transformed env in this process (``model`` may be a loaded model or a
    path). ``num_envs > 1``: ``ParallelEnv`` (``model`` must be a checkpoint path), worker i seeded
    ``seed + i``. ``drop_states``: the observations also carry ``state_drop`` (:func:`dropout_augment`)."""
    env_kwargs = dict(env_kwargs or {})
    if int(num_envs) <= 1:
        env = make_zoo_env(model, env_kwargs, mode=mode, corrupt=corrupt, seed=seed, drop_states=drop_states)
        env.set_seed(seed)
        return env
    if not isinstance(model, str | Path):
        raise ConfigError("rl.num_envs > 1 needs the model as a checkpoint path (each worker loads it)")
    fns = [functools.partial(_env_worker, str(model), env_kwargs, mode, corrupt, seed + i, drop_states)
           for i in range(num_envs)]
    env = ParallelEnv(int(num_envs), fns, mp_start_method="spawn")
    env.set_seed(seed)
    return env


# --- networks -----------------------------------------------------------------------------------
def _mlp(n_in: int, n_out: int, hidden: int, layers: int, layer_norm: bool) -> MLP:
    """``layers`` × (Linear → LayerNorm if ``layer_norm`` → ReLU) → Linear. The torchrl ``MLP`` holds the
    same modules in the same order as the ``nn.Sequential`` it replaced: the same state_dict keys
    (existing policy checkpoints load) and, drawn in the same order, the same initial weights."""
    return MLP(in_features=n_in, out_features=n_out, num_cells=[hidden] * layers, activation_class=nn.ReLU,
               norm_class=nn.LayerNorm if layer_norm else None,
               norm_kwargs={"normalized_shape": hidden} if layer_norm else None)


class StateWhitening(nn.Module):
    """``(state − mean) @ transform``, clamped to ±``clip``: (…, D) → (…, D).

    Why (beyond the paper, which is silent on input scaling): CCM's latent varies almost along one
    direction — on its demo states the first principal component has 180–530× the variance of the
    second (three fits) and carries no information about the expert's action (a linear read-out of
    it: R² ≤ 0.02), while the action lives in components 10⁻³–10⁻⁶ as wide
    (reports/cpu/experiments/2026-12-15-s8). An MLP reading such an input sees the uninformative
    direction first. PCA whitening fitted on the clean demo latents gives every direction unit
    variance; eigenvalues below ``floor`` × the largest are raised to it (they are rounding, not
    signal); the clamp bounds what an out-of-distribution latent (z′, a corrupted input) can feed
    the networks. Buffers: saved with the policy, so an evaluation reads the state exactly as
    training did. The policy then also reads the directions in which z′ is least faithful: on its
    own it compensates worse (ibid.); distilled on z′ (``zoo.rl.distill``) it does not."""

    def __init__(self, dim: int, clip: float = 10.0):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("transform", torch.eye(dim))
        self.register_buffer("clip", torch.tensor(float(clip)))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return ((state - self.mean) @ self.transform).clamp(-self.clip, self.clip)


def fit_state_whitening(states: torch.Tensor, floor: float = 1e-6, clip: float = 10.0) -> StateWhitening:
    """The :class:`StateWhitening` of (N, D) clean latents: their mean and ``V diag(λ')^-1/2`` of their
    covariance ``V diag(λ) Vᵀ``, ``λ' = max(λ, floor·max λ)`` (float64 eigendecomposition)."""
    states = torch.as_tensor(states).detach().double().reshape(-1, states.shape[-1])
    if len(states) < 2 or not torch.isfinite(states).all():
        raise ConfigError(f"rl.state_norm=whiten: needs ≥ 2 finite demo states to fit, got {len(states)}"
                          f"{'' if torch.isfinite(states).all() else ' with non-finite values'}")
    eig, vec = torch.linalg.eigh(torch.cov(states.T))
    eig = eig.clamp_min(float(floor) * float(eig.max().clamp_min(1e-30)))
    norm = StateWhitening(states.shape[-1], clip)
    norm.mean.copy_(states.mean(0).float())
    norm.transform.copy_((vec / eig.sqrt()).float())
    return norm


class _Critic(nn.Module):
    """Q(state, action); its MLP stays under ``net`` (checkpoint keys ``module.net.<i>.*``), the
    optional :class:`StateWhitening` under ``norm``."""

    def __init__(self, state_dim: int, hidden: int, layers: int, layer_norm: bool, action_dim: int = ACTION_DIM,
                 norm: StateWhitening | None = None):
        super().__init__()
        self.net = _mlp(state_dim + action_dim, 1, hidden, layers, layer_norm)
        self.norm = nn.Identity() if norm is None else norm  # Identity: no checkpoint keys

    def forward(self, state, action):
        return self.net(torch.cat([self.norm(state), action], dim=-1))


def make_agent(state_dim: int = 128, hidden: int = 256, layers: int = 2, critic_layer_norm: bool = True,
               action_dim: int = ACTION_DIM, state_norm: StateWhitening | None = None):
    """(actor, qvalue): ``ProbabilisticActor`` (TanhNormal on [-1,1]^action_dim, reads ``state``) and a
    ``ValueOperator`` (reads ``state``, ``action``; writes ``state_action_value``). ``state_norm``: both
    networks read the state through (their own copies of) it; None: the state as it is (the paper)."""
    mlp = _mlp(state_dim, 2 * action_dim, hidden, layers, False)
    extractor = NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4)
    net = nn.Sequential(mlp, extractor) if state_norm is None else \
        nn.Sequential(copy.deepcopy(state_norm), mlp, extractor)
    module = TensorDictModule(net, in_keys=["state"], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(
        module, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal,
        distribution_kwargs={"low": -torch.ones(action_dim), "high": torch.ones(action_dim)},
        return_log_prob=False,
    )
    qvalue = ValueOperator(_Critic(state_dim, hidden, layers, critic_layer_norm, action_dim,
                                   None if state_norm is None else copy.deepcopy(state_norm)),
                           in_keys=["state", "action"])
    return actor, qvalue


def make_loss(actor, qvalue, gamma: float = 0.99, tau: float = 0.005, alpha_init: float = 0.2,
              action_dim: int = ACTION_DIM, qvalue_vmap: bool | None = None):
    """(SACLoss with 2 Q nets and a delayed target, SoftUpdate); target entropy −``action_dim``.
    ``qvalue_vmap``: the twin critics run as one ``vmap`` call (TorchRL's default) or, False, one
    after the other (``deactivate_vmap``: the same values up to float rounding); None: ``QVALUE_VMAP``."""
    vmap = QVALUE_VMAP if qvalue_vmap is None else bool(qvalue_vmap)
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=float(alpha_init),
                   target_entropy=-float(action_dim), delay_qvalue=True, deactivate_vmap=not vmap)
    loss.make_value_estimator(gamma=float(gamma))
    return loss, SoftUpdate(loss, tau=float(tau))


def make_optimizers(loss, lr: float = 3e-4, alpha_lr: float | None = None,
                    fused: bool | None = None) -> dict[str, torch.optim.Optimizer]:
    """Adam for actor, critics and α. ``fused``: torch's single-kernel Adam (``fused=True``; equal
    to the for-loop Adam up to float rounding); None: ``FUSED_ADAM``."""
    fused = FUSED_ADAM if fused is None else bool(fused)
    kw = {"fused": True} if fused else {}
    return {
        "actor": torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=lr, **kw),
        "critic": torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), lr=lr, **kw),
        "alpha": torch.optim.Adam([loss.log_alpha], lr=lr if alpha_lr is None else alpha_lr, **kw),
    }


#: default of :func:`make_loss` ``qvalue_vmap``: the critics one after the other ran ×1.08–1.14 the
#: one vmap call's updates/s in two runs of bench/rl_throughput.py's interleaved blocks on the 2-core
#: AMD EPYC (bench/README.md, session 21)
QVALUE_VMAP = False

#: default of :func:`make_optimizers` ``fused``: 1.00–1.11× the for-loop Adam's updates/s in 4
#: interleaved runs of bench/rl_throughput.py on the 2-core CPU (bench/README.md), never slower
FUSED_ADAM = True


def make_collector(env, actor, frames_per_batch: int, total_frames: int, init_random_frames: int = 0,
                   policy_device=None):
    """TorchRL's collector over ``env`` (on the CPU) acting with ``actor``. ``policy_device``: where the
    actor lives when that is not the CPU (``rl.device=cuda``): states go there, actions come back and
    the collected batches stay on the CPU. None or the CPU: the collector as it always was."""
    devices = {}
    if policy_device is not None and torch.device(policy_device).type != "cpu":
        devices = {"policy_device": policy_device, "env_device": "cpu", "storing_device": "cpu"}
    return Collector(env, actor, frames_per_batch=int(frames_per_batch), total_frames=int(total_frames),
                     init_random_frames=int(init_random_frames) or None,
                     auto_register_policy_transforms=False, **devices)


def make_replay_buffer(size: int, batch_size: int, device="cpu"):
    """The online replay buffer (uniform sampling of ``batch_size``), its storage on ``device`` (``rl.device``:
    batches are sampled where the networks update)."""
    return TensorDictReplayBuffer(storage=LazyTensorStorage(int(size), device=device), batch_size=int(batch_size))


def transitions(td, dropout: float = 0.0, modalities: Sequence[str] = (), generator=None) -> TensorDict:
    """The :data:`TRANSITION_KEYS` of a collector batch, flattened to one batch dim; with
    ``dropout`` > 0 also its modality-dropout copies (:func:`dropout_augment`)."""
    td = td.reshape(-1) if td.batch_dims != 1 else td
    base = td.select(*TRANSITION_KEYS).clone()
    if dropout <= 0:
        return base
    return torch.cat([base, dropout_augment(td, dropout, modalities, generator)])


def dropout_augment(td, share: float, modalities: Sequence[str], generator=None) -> TensorDict:
    """Modality-dropout copies of transitions (an extra row of Table I, beyond the paper).

    ``td`` (N,) carries ``state_drop`` and ``("next", "state_drop")`` (N, len(DROPPABLE), D): z′ with
    each droppable modality left out. A share ``share`` of the N transitions (drawn with
    ``generator``) is copied with ``state`` and ``next.state`` replaced by z′ for one modality of
    ``modalities`` drawn per copy — the same modality at t and t+1, as a failed sensor stays failed.
    Returns those copies with :data:`TRANSITION_KEYS` only.
    """
    if not modalities:
        raise ConfigError("modality dropout needs at least one modality to drop")
    n = td.shape[0]
    keep = (torch.rand(n, generator=generator) < float(share)).nonzero().flatten()
    pick = torch.tensor([DROPPABLE.index(m) for m in modalities])[
        torch.randint(len(modalities), (len(keep),), generator=generator)]
    out = td[keep].select(*TRANSITION_KEYS).clone()
    out.set("state", td.get("state_drop")[keep, pick])
    out.set(("next", "state"), td.get(("next", "state_drop"))[keep, pick])
    return out


# --- dataset demos ------------------------------------------------------------------------------
def data_settings(model, data_dir=None) -> tuple[Path, tuple[float, float, float], int]:
    """(data dir, split fractions, split seed) of the representation's training config."""
    cfg = (model.hparams.get("config") or {}).get("data", {}) if hasattr(model, "hparams") else {}
    d = data_dir or cfg.get("dir") or cfg.get("data_dir") or "data/default"
    fr = tuple(cfg.get("split_fractions", (0.8, 0.1, 0.1)))
    path = Path(str(d)).expanduser()
    ckpt = getattr(model, "checkpoint_path", None)
    if not data_dir and not path.is_absolute() and ckpt:
        # a run's relative data.dir (older checkpoints) is resolved against the run — its folder and
        # the folders above it, where the fit ran — never against the current folder
        ckpt = Path(ckpt)
        run = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent
        found = [base / path for base in (run, *run.parents) if (base / path).is_dir()]
        if not found:
            raise ConfigError(f"the representation's data.dir {str(d)!r} (relative) is found neither in {run} nor in "
                              f"a folder above it: give the dataset with rl.data_dir=…")
        path = found[0]
    return path, fr, int(cfg.get("split_seed", 0))


def read_split_episodes(data_dir, split: str | Sequence[str], fractions, split_seed: int, keys: Sequence[str],
                        bad_data: str = "refuse"):
    """Yield ``{key: np.ndarray}`` per episode of the split(s) (the DataModule's episode split).

    Every episode is checked (:mod:`zoo.datamodules.checks`): a non-finite or out-of-range value is
    a one-line :class:`~zoo.errors.DatasetError` naming file, episode, array and count, or with
    ``bad_data="drop"`` the episode is skipped (its transitions chain frames) and one warning counts them.
    """
    check_mode(bad_data)  # a bad value fails before the directory is read
    if not Path(str(data_dir)).is_dir():
        raise ConfigError(f"demo data directory {data_dir} does not exist (set rl.data_dir=…)")
    splits = split_episodes(index_episodes(data_dir), fractions, split_seed)
    names = [split] if isinstance(split, str) else list(split)
    refs = [ref for name in names for ref in splits[name]]
    yield from read_checked_episodes(refs, keys, bad_data, label=f"{data_dir} demos")


@torch.no_grad()
def encode_raw(model, raw: Mapping[str, np.ndarray], mode: str = "normal", batch: int = 64,
               drop: Sequence[str] = (), with_drops: bool = False):
    """(T,128) states of raw per-step arrays (rgb u8, depth m, force, proprio (13,)), batched;
    ``with_drops``: ``(states, state_drop (T, len(DROPPABLE), 128))`` (see ``encode_state``)."""
    n = len(raw["proprio"])
    out, drops = [], []
    for i in range(0, n, batch):
        sl = {k: torch.as_tensor(np.asarray(raw[k][i:i + batch])) for k in ("rgb", "depth", "force", "proprio")}
        b = model.normalize(sl)
        if drop:
            out.append(torch.nan_to_num(model.encode(b, drop=tuple(drop))).float())
        else:
            z, _, *d = encode_state(model, b, mode, with_drops=with_drops)
            out.append(z)
            drops += d
    z = torch.cat(out) if out else torch.zeros(0, state_dim(model))
    return (z, torch.cat(drops) if drops else torch.zeros(0, len(DROPPABLE), state_dim(model))) if with_drops else z


def load_demos(model, data_dir=None, splits=("train",), only_expert: bool = True, batch: int = 64,
               progress: bool = True, dropout: float = 0.0, dropout_modalities: Sequence[str] = (),
               generator=None, bad_data: str = "refuse", return_clean: bool = False):
    """Dataset transitions as replay-buffer entries (:data:`TRANSITION_KEYS`), states from ``model``.

    Per episode: transition t uses obs t and obs t+1 (the next episode step); the last step is kept
    only when it terminated (success: its next state is never bootstrapped), otherwise dropped (no
    next frame is stored). ``only_expert``: keep the steps whose action is the scripted expert's.
    Rewards are recomputed with ``compute_reward(peg_to_hole_next)``; terminated = success at t+1.
    ``dropout`` > 0: also the modality-dropout copies of :func:`dropout_augment`. ``bad_data``:
    ``refuse`` (one-line error) or ``drop`` (skip the episode, reported) for non-finite or
    out-of-range values (:func:`read_split_episodes`). ``return_clean``: ``(demos, clean (N,) bool)``,
    ``clean`` marking the rows that are not dropout copies (the copies follow each episode's rows).
    """
    d, fr, seed = data_settings(model, data_dir)
    keys = ("rgb", "depth", "force", "proprio", "action", "expert", "peg_to_hole_next", "terminated")
    parts, clean = [], []
    episodes = list(read_split_episodes(d, splits, fr, seed, keys, bad_data=bad_data))
    for ep in tqdm(episodes, desc="encoding demos", disable=not progress, leave=False):
        z, z_drop = encode_raw(model, ep, "normal", batch, with_drops=True) if dropout > 0 else \
            (encode_raw(model, ep, "normal", batch), None)
        T = len(z)
        p_next = ep["peg_to_hole_next"].astype(np.float64)
        term = np.asarray(is_success(p_next), bool).reshape(T)
        idx = np.arange(T)
        keep = np.ones(T, bool)
        keep[-1] = bool(term[-1])
        if only_expert:
            keep &= ep["expert"].astype(bool)
        # nothing after a success is a valid transition of this task
        if term.any():
            keep &= idx <= int(np.argmax(term))
        idx = idx[keep]
        if not len(idx):
            continue
        nxt = np.minimum(idx + 1, T - 1)
        reward = torch.as_tensor(compute_reward(p_next[idx]), dtype=torch.float32).reshape(-1, 1)
        t = torch.as_tensor(term[idx]).reshape(-1, 1)
        part = TensorDict({
            "state": z[idx], "action": torch.as_tensor(ep["action"][idx]).float().clamp(-1, 1),
            "next": {"state": z[nxt], "reward": reward, "done": t.clone(), "terminated": t.clone(),
                     "truncated": torch.zeros_like(t)},
        }, batch_size=[len(idx)])
        clean.append(torch.ones(len(idx), dtype=torch.bool))
        if z_drop is not None:
            part.set("state_drop", z_drop[idx])
            part.set(("next", "state_drop"), z_drop[nxt])
            copies = dropout_augment(part, dropout, dropout_modalities, generator)
            part = torch.cat([part.select(*TRANSITION_KEYS), copies])
            clean.append(torch.zeros(len(copies), dtype=torch.bool))
        parts.append(part)
    if not parts:
        raise ConfigError(f"{d}: no demo transitions found in split(s) {list(splits)}")
    return (torch.cat(parts), torch.cat(clean)) if return_clean else torch.cat(parts)
