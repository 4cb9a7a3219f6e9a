"""``python -m zoo.rl.train run=<representation run dir> seed=… rl.total_frames=… hydra.run.dir=OUT``.

SAC on the frozen zoo model's 128-d state (configs/rl_train.yaml, profiles configs/rl/). The run
directory OUT receives

* ``checkpoints/last.pt`` — actor, critics (+ targets), α, optimisers, counters, the online replay
  buffer (latents only) and RNG state; rerunning with the same OUT resumes from it (the episode in
  progress at the interruption is restarted);
* ``checkpoints/best.pt`` (``rl.keep_best``) — the actor of the training-time evaluation with the
  highest success rate (then mean return), for ``zoo.rl.evaluate`` / ``zoo.rl.distill``, which act
  from it when it exists (:func:`zoo.rl.policy.policy_checkpoint`);
* ``curve.csv`` — evaluations of the policy's mode (``rl.eval_stochastic``: of sampled actions) on the
  validation episodes (task seeds
  ``rl.val_seed + i``, disjoint from ``zoo.rl.evaluate``'s test episodes ``rl.eval_seed + i``):
  frames, success rate, mean return, wall seconds (with ``rl.actor_ema``: the averaged actor's
  success rate and return beside them);
* ``summary.json`` — final counters (frames, updates, episodes, unstable episodes, wall time);
* TensorBoard scalars under ``${tb_root}/${run_name}`` (next to the representation runs):
  ``train/return``, ``train/success_rate`` (last 20 training episodes), ``train/unstable_episodes``,
  ``eval/success_rate``, ``eval/return``, ``loss/actor``, ``loss/qvalue``, ``loss/alpha``, ``alpha``,
  ``perf/frames_per_s``.

With ``rl.demos=true`` the dataset's expert transitions (:func:`zoo.rl.sac.load_demos`) are kept in
a separate buffer and each update batch draws ``rl.demo_ratio`` of its samples from it.
Errors a user can fix (no checkpoint, compensated mode without thresholds, …) exit with code 2
before any training starts.

:func:`train` is TorchRL's SAC recipe in named pieces over one :class:`SACRun`: :func:`setup`
(checks, frozen model, seeds, agent sized from the specs, optimisers, update step, replay buffer),
:func:`load_demo_buffer`, :func:`resume`, :func:`make_envs`, :func:`collect_and_update` (the loop:
:func:`record_episodes`, :func:`update_steps`, :func:`run_evaluation`, :func:`save_checkpoint`) and
:func:`finish`; they run, and draw random numbers, in the order the single function did.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from torch.utils.tensorboard import SummaryWriter
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from zoo.cli import load_for_resume, run_hydra
from zoo.errors import ConfigError
from zoo.provenance import cpu_bf16_flags
from zoo.rl import (  # noqa: F401 (state_norm_kind re-exported; home: zoo/rl/__init__.py)
    sac_device,
    state_norm_kind,
    update_precision,
    update_precision_warning,
)
from zoo.rl.env import action_spec, make_zoo_env
from zoo.rl.policy import BEST_CHECKPOINT, CHECKPOINT, representation_id  # home: zoo/rl/policy.py
from zoo.rl.sac import (
    ACTION_DIM,
    StateWhitening,
    fit_state_whitening,
    load_demos,
    make_agent,
    make_collector,
    make_env,
    make_loss,
    make_optimizers,
    make_replay_buffer,
    resolve_checkpoint,
    transitions,
)
from zoo.rl.transforms import load_frozen, state_dim, validate_mode
from zoo.validation import check_rl_train_config


def _plain(cfg):
    return OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)


def behaviour_cloning_loss(actor, demos) -> torch.Tensor:
    """Mean squared error between the actor's deterministic action (tanh of the Gaussian mean) and
    the expert's action on demo states: the demo-regularised actor loss of Nair et al. 2018 (no Q
    filter). Differentiable in the actor's parameters."""
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        pred = actor(demos.select("state").clone())["action"]
    return (pred - demos["action"]).pow(2).sum(-1).mean()


def make_update(loss, updater, optims, actor=None, bc_weight: float = 0.0, compile: bool = False,
                precision: str = "32-true"):
    """``update(batch, demos=None) -> loss terms`` (detached TensorDict): one SAC gradient step, the
    TorchRL-recipe way — ``SACLoss`` (actor + twin-Q + α) plus ``bc_weight`` × the behaviour-cloning
    loss on ``demos`` (the demo part of ``batch``), backward, every optimiser steps, ``SoftUpdate``.
    No host syncs inside (no ``.item()``): callers read the returned terms when they log.
    ``compile``: ``torch.compile`` the loss forward (off by default: see bench/README.md).
    ``precision="bf16-mixed"``: the loss forward under ``torch.autocast(<the parameters' device>,
    bfloat16)`` (its backward follows the forward's dtypes); parameters, gradients, Adam state, the
    target networks and the returned terms stay float32. Off by default (``rl.precision``)."""
    precision = update_precision({"precision": precision})
    optimizers = list(optims.values())
    use_bc = float(bc_weight) > 0 and actor is not None
    device_type = next(iter(loss.parameters())).device.type
    bf16 = precision == "bf16-mixed"

    def objective(batch, demos):
        with torch.autocast(device_type, dtype=torch.bfloat16, enabled=bf16):
            td_loss = loss(batch)
            total = td_loss["loss_actor"] + td_loss["loss_qvalue"] + td_loss["loss_alpha"]
            if use_bc and demos is not None:
                bc = behaviour_cloning_loss(actor, demos)
                td_loss.set("loss_bc", bc)
                total = total + float(bc_weight) * bc
        return td_loss, total.float()

    objective_fn = torch.compile(objective) if compile else objective

    def update(batch, demos=None):
        td_loss, total = objective_fn(batch, demos)
        for o in optimizers:
            o.zero_grad(set_to_none=True)
        total.backward()
        for o in optimizers:
            o.step()
        updater.step()
        td_loss = td_loss.detach()
        return td_loss.to(torch.float32) if bf16 else td_loss

    return update


def build_agent(rl: dict, state_dim: int = 128, action_dim: int = ACTION_DIM, states=None, device=None):
    """(actor, qvalue, loss, updater) of the ``rl`` config, for ``state_dim``-d states and
    ``action_dim``-d actions (defaults: 128, the env's 3). ``rl.state_norm=whiten``: the networks'
    :class:`~zoo.rl.sac.StateWhitening` is fitted on ``states`` (N, state_dim) — training passes the
    clean demo latents — or, with ``states`` None, left at identity for a checkpoint to fill.
    ``device`` (``rl.device``; None: where they are built, the CPU): the networks are moved there
    before the loss copies them into its target critics and places α beside them."""
    kind = state_norm_kind(rl)
    norm = None
    if kind == "whiten":
        clip = float(rl.get("state_clip", 10.0))
        norm = StateWhitening(state_dim, clip) if states is None else \
            fit_state_whitening(states, float(rl.get("state_norm_floor", 1e-6)), clip)
    actor, qvalue = make_agent(state_dim, int(rl["hidden"]), int(rl["layers"]), bool(rl["critic_layer_norm"]),
                               action_dim, state_norm=norm)
    if device is not None:
        actor, qvalue = actor.to(device), qvalue.to(device)
    loss, updater = make_loss(actor, qvalue, gamma=rl["gamma"], tau=rl["tau"], alpha_init=rl["alpha_init"],
                              action_dim=action_dim, qvalue_vmap=rl.get("qvalue_vmap"))
    return actor, qvalue, loss, updater


@torch.no_grad()
def evaluate_policy(env, actor, episodes: int, seed: int, horizon: int, progress=None,
                    stochastic: bool = False) -> dict:
    """Rollouts of the policy's mode, task seeds ``seed + i``: success rate, mean return, unstable count,
    and the share of steps where detection rejected something. ``stochastic`` (``rl.eval_stochastic``):
    sampled actions instead, drawn from the torch RNG seeded with ``seed`` inside ``fork_rng``, so the
    caller's RNG stream (the training's) is left as it was. An ``actor`` on another device than
    the env (``rl.device=cuda``) gets each step's state moved to it, and its action moved back."""
    successes, returns, unstable, rejected, steps = [], [], 0, 0, 0
    actor_device = next(actor.parameters()).device
    cast = actor_device != torch.device(env.device or "cpu")
    mode = ExplorationType.RANDOM if stochastic else ExplorationType.DETERMINISTIC
    gpus = [actor_device] if actor_device.type == "cuda" else []
    with set_exploration_type(mode), torch.random.fork_rng(devices=gpus, enabled=stochastic):
        if stochastic:
            torch.manual_seed(int(seed))
        for i in range(int(episodes)):
            env.set_seed(int(seed) + i)
            td = env.rollout(int(horizon), actor, break_when_any_done=True, auto_cast_to_device=cast)
            nxt = td["next"]
            successes.append(bool(nxt["terminated"].any()))
            returns.append(float(nxt["reward"].sum()))
            unstable += int(bool(nxt["unstable"].any()))
            rejected += int((nxt["rejected"] >= 0).sum())
            steps += int(nxt["reward"].numel())
            if progress is not None:
                progress.update(1)
                progress.set_postfix(success=f"{sum(successes)}/{len(successes)}", refresh=False)
    return {"success_rate": float(np.mean(successes)) if successes else float("nan"),
            "return": float(np.mean(returns)) if returns else float("nan"),
            "episodes": len(successes), "successes": int(sum(successes)), "unstable": unstable,
            "rejected_share": rejected / max(steps, 1)}


def _save(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".pt.tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # atomic: an interruption never leaves a truncated last.pt


# --- the run, piece by piece (TorchRL's SAC recipe: setup, replay, collector, updates, evaluation) ---
@dataclass
class SACRun:
    """What one ``zoo.rl.train`` run holds between its pieces: the plain config ``c`` (``rl``: its
    ``rl`` node), the frozen representation, the agent and its optimisers, the replay buffer and the
    demos, the counters ``state`` (checkpointed), and, once made, the envs and the TensorBoard writer."""

    c: dict
    rl: dict
    seed: int
    device: torch.device
    out: Path
    rep_ckpt: Path
    model: object
    rep_id: dict
    actor: object
    qvalue: object
    loss: object
    updater: object
    optims: dict
    update: object
    rb: object
    dropout: float
    dropout_modalities: tuple
    n_demo: int
    n_online: int
    state: dict
    demos: object = None
    env: object = None
    eval_env: object = None
    writer: object = None
    gen: object = None
    horizon: int = 200
    td_loss: object = None  # the last update's loss terms (logged once per collector batch)
    actor_ema: object = None  # rl.actor_ema > 0: the exponential moving average of the actor (AveragedModel)

    @property
    def ckpt_path(self) -> Path:
        return self.out / CHECKPOINT

    @property
    def remaining(self) -> int:
        return int(self.rl["total_frames"]) - int(self.state["frames"])


def setup(cfg) -> SACRun:
    """Checks, the frozen representation, seeds, the agent sized from the specs (state: the
    representation's latent_dim, action: the env's action spec), optimisers, the update step and the
    online replay buffer. Draws from the global RNG in the order the run has always drawn."""
    check_rl_train_config(cfg)  # every bad value in one line before anything is loaded or trained
    c = _plain(cfg)
    rl = c["rl"]
    if c.get("threads"):
        torch.set_num_threads(int(c["threads"]))
    seed = int(c["seed"])
    device = sac_device(rl)
    validate_mode(rl["mode"], rl.get("corrupt"))
    rep_ckpt = resolve_checkpoint(c["run"]).resolve()
    # clear errors (thresholds, normalisation) before any environment or training starts
    model = load_frozen(rep_ckpt, need_thresholds=rl["mode"] == "compensated")
    out = Path(c["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    np.random.seed(seed)

    # modality-dropout replay (beyond the paper): a share of transitions also stored with z′
    dropout = float(rl.get("modality_dropout", 0.0) or 0.0)
    # rl.state_norm=whiten is fitted on the clean demo latents: they are encoded here, before the
    # networks (load_demo_buffer then keeps them); the encoding draws nothing from the global RNG
    whiten = state_norm_kind(rl) != "none"
    if whiten and not rl["demos"]:
        raise ConfigError(f"rl.state_norm={rl['state_norm']} is fitted on the clean demo latents: it needs "
                          "rl.demos=true")
    dropout_modalities = tuple(rl.get("dropout_modalities") or model.net.detectable)
    demos, clean = None, None
    if whiten:  # with modality dropout the demos also hold z′ copies: the statistics are the clean rows'
        demos, clean_rows = _encode_demos(c, rl, model, seed, dropout, dropout_modalities, return_clean=True)
        clean = demos["state"][clean_rows]
    actor, qvalue, loss, updater = build_agent(rl, state_dim(model), int(action_spec().shape[-1]), states=clean,
                                               device=device)
    optims = make_optimizers(loss, lr=float(rl["lr"]), fused=rl.get("fused_adam"))
    rep_id = representation_id(model)
    demo_ratio = float(rl["demo_ratio"]) if rl["demos"] else 0.0
    bc_weight = float(rl.get("bc_weight", 0.0) or 0.0)
    n_demo = int(round(int(rl["batch_size"]) * demo_ratio))
    n_online = int(rl["batch_size"]) - n_demo
    precision = update_precision(rl)
    warning = update_precision_warning(precision, cpu_bf16_flags())
    if warning:
        print(f"[zoo.rl.train] warning: {warning}")
    update = make_update(loss, updater, optims, actor, bc_weight if n_demo > 0 else 0.0,
                         compile=bool(rl.get("compile_update", False)), precision=precision)
    rb = make_replay_buffer(int(rl["buffer_size"]), n_online, device=device)
    actor_ema = make_actor_ema(actor, float(rl.get("actor_ema") or 0.0))
    state = {"frames": 0, "updates": 0, "episodes": 0, "unstable": 0, "wall": 0.0,
             "recent_success": [], "recent_return": [], "curve": [], "next_eval": int(rl["eval_every"]),
             "next_ckpt": int(rl["checkpoint_every"]), "best": None}
    return SACRun(c=c, rl=rl, seed=seed, device=device, out=out, rep_ckpt=rep_ckpt, model=model, rep_id=rep_id,
                  actor=actor, qvalue=qvalue, loss=loss, updater=updater, optims=optims, update=update, rb=rb,
                  dropout=dropout, dropout_modalities=dropout_modalities, n_demo=n_demo, n_online=n_online,
                  state=state, demos=demos, actor_ema=actor_ema)


def make_actor_ema(actor, decay: float):
    """``rl.actor_ema`` (beyond the paper): None for 0, else an exponential moving average of ``actor``'s
    weights, ``avg ← decay · avg + (1 − decay) · θ`` after every gradient step (torch's ``AveragedModel``;
    its ``.module`` acts like the actor). It only watches: the online actor still collects and is
    trained, so the run draws and trains exactly as without it; the training-time evaluations also
    evaluate the average, and ``rl.keep_best`` picks from both.

    Why: at this budget the deterministic policy swings between 0 and 100% validation success from one
    evaluation to the next (``reports/cpu``: 0 → 1.0 → 0 at 2,500-frame intervals), while the training
    episodes succeed steadily; averaging the iterates is the usual remedy for such noise (Polyak and
    Juditsky 1992; weight averaging in deep RL, Nikishin et al. 2018)."""
    if not decay:
        return None
    return AveragedModel(actor, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=False)


def _encode_demos(c: dict, rl: dict, model, seed: int, dropout: float, dropout_modalities: tuple,
                  return_clean: bool = False):
    """``rl.demos``: the dataset's expert transitions encoded by the frozen ``model``, with the
    modality-dropout copies of ``dropout`` (None without demos; ``return_clean``: also the mask of
    the rows that are not copies, as :func:`~zoo.rl.sac.load_demos` gives it)."""
    if not rl["demos"]:
        return None
    t0 = time.time()
    out = load_demos(model, rl.get("data_dir"), tuple(rl["demo_splits"]), bool(rl["demo_only_expert"]),
                     progress=bool(c["progress"]), dropout=dropout, dropout_modalities=dropout_modalities,
                     generator=torch.Generator().manual_seed(seed + 11),
                     bad_data=str(rl.get("demo_bad_data", "refuse")), return_clean=return_clean)
    demos = out[0] if return_clean else out
    n_succ = int(demos["next", "terminated"].sum())
    print(f"[zoo.rl.train] {len(demos)} demo transitions ({n_succ} successful episode ends), "
          f"encoded in {time.time() - t0:.0f} s")
    return out


def load_demo_buffer(run: SACRun) -> None:
    """``rl.demos``: the dataset's expert transitions, encoded by the frozen model (their own buffer;
    already there when :func:`setup` needed them), then kept where the networks are (``rl.device``:
    they are sampled every update)."""
    if run.demos is None:
        run.demos = _encode_demos(run.c, run.rl, run.model, run.seed, run.dropout, run.dropout_modalities)
    if run.demos is not None:
        run.demos = run.demos.to(run.device)


def resume(run: SACRun) -> None:
    """With ``resume`` and ``OUT/checkpoints/last.pt``: losses, optimisers, counters (the kept-best
    evaluation too), the online replay buffer and the RNG state as saved (an unreadable file is moved
    aside: a fresh start, which also removes a stale ``best.pt``)."""
    payload = None
    if run.c.get("resume", True) and run.ckpt_path.is_file():
        payload = load_for_resume(run.ckpt_path, weights_only=False)  # holds the replay buffer
    if payload is None:  # a fresh start: an earlier run's kept-best actor is not this run's
        (run.out / BEST_CHECKPOINT).unlink(missing_ok=True)
        return
    run.loss.load_state_dict(payload["loss"])
    if run.actor_ema is not None and payload.get("actor_ema") is not None:
        run.actor_ema.load_state_dict(payload["actor_ema"])
    for k, o in run.optims.items():
        o.load_state_dict(payload["optim"][k])
    run.state.update(payload["state"])
    run.state["best"] = newest_best(run)
    if payload.get("buffer") is not None and len(payload["buffer"]):
        run.rb.extend(payload["buffer"])
    torch.set_rng_state(payload["rng"])
    if run.device.type == "cuda" and payload.get("cuda_rng") is not None:
        torch.cuda.set_rng_state(payload["cuda_rng"], run.device)
    print(f"[zoo.rl.train] resuming from {run.ckpt_path} at {run.state['frames']} frames")


def make_envs(run: SACRun) -> None:
    """The training env(s) (seeded past the frames done: a resumed run draws new episodes), the
    evaluation env (``rl.eval_every`` > 0), the TensorBoard writer and the replay-side generator."""
    rl, seed = run.rl, run.seed
    run.horizon = int(rl["env"].get("horizon", 200))
    num_envs = int(rl["num_envs"])
    run.env = make_env(run.model if num_envs <= 1 else str(run.rep_ckpt), rl["env"], rl["mode"], rl.get("corrupt"),
                       seed=seed + int(run.state["frames"]), num_envs=num_envs, drop_states=run.dropout > 0)
    run.eval_env = make_zoo_env(run.model, rl["env"], mode=rl["mode"], corrupt=rl.get("corrupt"), seed=seed) \
        if int(rl["eval_every"]) > 0 and int(rl["eval_episodes"]) > 0 else None
    run.writer = SummaryWriter(str(Path(run.c["tb_root"]) / run.c["run_name"]))
    run.gen = torch.Generator().manual_seed(seed + 7)


def _acting_payload(run: SACRun, state: dict, actor=None) -> dict:
    """What ``zoo.rl.evaluate`` needs to act: config, representation and its identity, the weights of
    ``actor`` (None: the online actor), ``state``."""
    return {"config": run.c, "representation": str(run.rep_ckpt), "representation_id": run.rep_id,
            "actor": (run.actor if actor is None else actor).state_dict(), "state": state}


def save_checkpoint(run: SACRun) -> None:
    """``OUT/checkpoints/last.pt`` (atomically): everything :func:`resume` reads, and what
    ``zoo.rl.evaluate`` needs (:func:`_acting_payload`)."""
    _save(run.ckpt_path, {
        **_acting_payload(run, run.state), "loss": run.loss.state_dict(),
        "optim": {k: o.state_dict() for k, o in run.optims.items()},
        "buffer": run.rb[:len(run.rb)].clone() if len(run.rb) else None, "rng": torch.get_rng_state(),
        "actor_ema": run.actor_ema.state_dict() if run.actor_ema is not None else None,
        # rl.device=cuda: the actor's and the loss's draws come from the GPU's generator
        "cuda_rng": torch.cuda.get_rng_state(run.device) if run.device.type == "cuda" else None,
    })


def keep_if_best(run: SACRun, point: dict, actor=None) -> bool:
    """``rl.keep_best``: when the evaluation ``point`` beats the best so far (success rate, then mean
    return; a tie keeps the earlier one), write ``actor`` (None: the online actor; ``rl.actor_ema``
    passes its average too, ``point["actor"]`` says which) to ``OUT/checkpoints/best.pt`` (what
    ``zoo.rl.evaluate`` needs, its ``state`` the counters at that evaluation). Returns whether it did.

    Why: on this budget deterministic SAC policies swing between 0 and 100% success from one
    evaluation to the next (reports/cpu/ccm_2026-12-14: three seeds ended at 0 / 0 / 40% on their
    evaluation episodes at 20k frames, two of them after 100% at 15k), so the last iterate is a lottery; selection on validation episodes is the
    usual model selection (as robomimic's best-rollout checkpoint), the paper is silent on it."""
    best = run.state.get("best")
    if not run.rl.get("keep_best") or (
            best is not None and (point["success_rate"], point["return"]) <= (best["success_rate"], best["return"])):
        return False
    run.state["best"] = dict(point)
    _save(run.out / BEST_CHECKPOINT, {
        **_acting_payload(run, {k: v for k, v in run.state.items() if k != "curve"}, actor), "selected": dict(point)})
    return True


def newest_best(run: SACRun) -> dict | None:
    """The kept-best evaluation a resumed run compares against: its checkpoint's, or the one of
    ``best.pt`` when that was written after ``last.pt`` (``rl.eval_every`` ≠ ``rl.checkpoint_every``),
    so a resumed run never replaces a better pick with a worse one."""
    best, kept = run.state.get("best"), run.out / BEST_CHECKPOINT
    if not (run.rl.get("keep_best") and kept.is_file()):
        return best
    try:
        selected = torch.load(kept, map_location="cpu", weights_only=False).get("selected")
    except Exception:  # noqa: BLE001  an unreadable pick: the next evaluation writes a new one
        return None
    if selected and (best is None or selected["frames"] > best["frames"]):
        return dict(selected)
    return best


def run_evaluation(run: SACRun) -> dict:
    """An evaluation of the policy's mode (``rl.eval_stochastic``: of sampled actions) on ``rl.eval_episodes``
    validation episodes (task seeds ``rl.val_seed + i``): a point of ``curve.csv`` and TensorBoard, kept
    if best (:func:`keep_if_best`).
    With ``rl.actor_ema`` the averaged actor is evaluated on the same episodes (``ema_success_rate``,
    ``ema_return``) and is a candidate for ``best.pt`` after the online one."""
    rl, state = run.rl, run.state
    episodes, seed = int(rl["eval_episodes"]), int(rl["val_seed"])
    sampled = bool(rl.get("eval_stochastic") or False)
    ev = evaluate_policy(run.eval_env, run.actor, episodes, seed, run.horizon, stochastic=sampled)
    point = {"frames": state["frames"], "success_rate": ev["success_rate"], "return": ev["return"],
             "wall_s": round(state["wall"], 1)}
    candidates = [("online", run.actor, ev)]
    if run.actor_ema is not None:
        ev_ema = evaluate_policy(run.eval_env, run.actor_ema.module, episodes, seed, run.horizon, stochastic=sampled)
        point.update(ema_success_rate=ev_ema["success_rate"], ema_return=ev_ema["return"])
        candidates.append(("ema", run.actor_ema.module, ev_ema))
        run.writer.add_scalar("eval/ema_success_rate", ev_ema["success_rate"], state["frames"])
        run.writer.add_scalar("eval/ema_return", ev_ema["return"], state["frames"])
    state["curve"].append(point)
    for which, actor, e in candidates:  # the online actor first: a tie keeps it
        pick = {"frames": state["frames"], "success_rate": e["success_rate"], "return": e["return"],
                "wall_s": point["wall_s"], **({"actor": which} if run.actor_ema is not None else {})}
        if keep_if_best(run, pick, actor):
            run.writer.add_scalar("eval/best_success_rate", pick["success_rate"], state["frames"])
    run.writer.add_scalar("eval/success_rate", ev["success_rate"], state["frames"])
    run.writer.add_scalar("eval/return", ev["return"], state["frames"])
    with (run.out / "curve.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(point))
        w.writeheader()
        w.writerows(state["curve"])
    return ev


def record_episodes(run: SACRun, data) -> None:
    """Counters and TensorBoard scalars of the episodes that ended in the collector batch ``data``."""
    state = run.state
    nxt = data["next"]
    done = nxt["done"].reshape(-1)
    if not bool(done.any()):
        return
    succ = nxt["terminated"].reshape(-1)[done].tolist()
    ret = nxt["episode_reward"].reshape(-1)[done].tolist()
    state["unstable"] += int(nxt["unstable"].reshape(-1)[done].sum())
    state["episodes"] += len(succ)
    state["recent_success"] = (state["recent_success"] + [float(s) for s in succ])[-20:]
    state["recent_return"] = (state["recent_return"] + ret)[-20:]
    run.writer.add_scalar("train/return", float(np.mean(ret)), state["frames"])
    run.writer.add_scalar("train/success_rate", float(np.mean(state["recent_success"])), state["frames"])
    run.writer.add_scalar("train/unstable_episodes", state["unstable"], state["frames"])


def update_steps(run: SACRun, n: int) -> None:
    """After ``n`` new frames: ``rl.utd`` × n gradient steps (once ``rl.init_random_frames`` are
    collected and the buffer holds a batch), each on online replay plus ``n_demo`` demo samples, then
    the last step's losses to TensorBoard."""
    rl, state = run.rl, run.state
    if not (state["frames"] >= int(rl["init_random_frames"]) and len(run.rb) >= min(run.n_online, 64)):
        return
    n_updates = int(math.floor(float(rl["utd"]) * n + 1e-9))
    for _ in range(n_updates):
        batch, demo_batch = run.rb.sample(), None
        if run.demos is not None and run.n_demo > 0:
            idx = torch.randint(len(run.demos), (run.n_demo,), generator=run.gen)
            demo_batch = run.demos[idx]
            batch = torch.cat([batch.select(*run.demos.keys(True, True)), demo_batch])
        run.td_loss = run.update(batch, demo_batch)
        if run.actor_ema is not None:
            run.actor_ema.update_parameters(run.actor)
        state["updates"] += 1
    td_loss = run.td_loss
    if td_loss is None:  # no update yet (rl.utd × frames_per_batch < 1)
        return
    last_log = {k: float(td_loss[k].detach()) for k in ("loss_actor", "loss_qvalue", "loss_alpha", "loss_bc")
                if k in td_loss.keys()}
    for k, v in last_log.items():
        run.writer.add_scalar(f"loss/{k.removeprefix('loss_')}", v, state["frames"])
    run.writer.add_scalar("alpha", float(td_loss["alpha"].detach()), state["frames"])


def collect_and_update(run: SACRun) -> None:
    """The training loop: collector batches (stochastic actions; ``rl.init_random_frames`` random ones
    first) into the replay buffer, the updates after each, evaluations every ``rl.eval_every`` and
    checkpoints every ``rl.checkpoint_every`` frames; a last evaluation and checkpoint at the end."""
    rl, state = run.rl, run.state
    total = int(rl["total_frames"])
    init_random = max(0, int(rl["init_random_frames"]) - int(state["frames"]))
    collector = make_collector(run.env, run.actor, int(rl["frames_per_batch"]), run.remaining, init_random,
                               policy_device=run.device)
    bar = tqdm(total=total, initial=int(state["frames"]), desc="SAC frames", unit="fr",
               disable=not run.c["progress"], dynamic_ncols=True)
    t_start = time.time() - float(state["wall"])
    for data in collector:
        n = int(data.numel())
        state["frames"] += n
        run.rb.extend(transitions(data, run.dropout, run.dropout_modalities, run.gen))
        record_episodes(run, data)
        update_steps(run, n)
        state["wall"] = time.time() - t_start
        run.writer.add_scalar("perf/frames_per_s", state["frames"] / max(state["wall"], 1e-6), state["frames"])
        bar.update(n)
        post = {"ep": state["episodes"], "succ": f"{np.mean(state['recent_success'] or [0]):.2f}",
                "upd": state["updates"]}
        if state["curve"]:
            post["eval"] = f"{state['curve'][-1]['success_rate']:.2f}"
        bar.set_postfix(post, refresh=False)
        if run.eval_env is not None and state["frames"] >= state["next_eval"]:
            state["next_eval"] += int(rl["eval_every"])
            ev = run_evaluation(run)
            tqdm.write(f"[zoo.rl.train] {state['frames']} frames: eval success {ev['success_rate']:.2f} "
                       f"return {ev['return']:.1f} ({state['wall']:.0f} s)")
        if state["frames"] >= state["next_ckpt"]:
            state["next_ckpt"] += int(rl["checkpoint_every"])
            save_checkpoint(run)
    bar.close()
    collector.shutdown()
    if run.eval_env is not None and (not state["curve"] or state["curve"][-1]["frames"] != state["frames"]):
        run_evaluation(run)
    save_checkpoint(run)


def finish(run: SACRun) -> dict:
    """Close the writer and the env; ``OUT/summary.json`` (returned)."""
    state = run.state
    run.writer.flush()
    run.writer.close()
    try:
        run.env.close()
    except Exception:  # noqa: BLE001
        pass
    summary = {k: state[k] for k in ("frames", "updates", "episodes", "unstable")}
    summary.update(wall_s=round(float(state["wall"]), 1), demos=len(run.demos) if run.demos is not None else 0,
                   representation=str(run.rep_ckpt), curve=state["curve"], best=state.get("best"),
                   train_success_last20=float(np.mean(state["recent_success"])) if state["recent_success"] else None)
    (run.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def train(cfg) -> dict:
    """Train per a composed configs/rl_train.yaml. Returns the summary dict."""
    run = setup(cfg)
    load_demo_buffer(run)
    resume(run)
    make_envs(run)
    if run.remaining > 0:
        collect_and_update(run)
    return finish(run)


def _run(cfg) -> None:
    s = train(cfg)
    print("[zoo.rl.train] done:", json.dumps({k: v for k, v in s.items() if k != "curve"}))


def main() -> None:
    run_hydra("rl_train", _run)


if __name__ == "__main__":
    main()
