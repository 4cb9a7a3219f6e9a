"""``python -m zoo.rl.train run=<representation run dir> seed=… rl.total_frames=… hydra.run.dir=OUT``.

SAC on the frozen zoo model's 128-d state (configs/rl_train.yaml, profiles configs/rl/). The run
directory OUT receives

* ``checkpoints/last.pt`` — actor, critics (+ targets), α, optimisers, counters, the online replay
  buffer (latents only) and RNG state; rerunning with the same OUT resumes from it (the episode in
  progress at the interruption is restarted);
* ``curve.csv`` — deterministic evaluations: frames, success rate, mean return, wall seconds;
* ``summary.json`` — final counters (frames, updates, episodes, unstable episodes, wall time);
* TensorBoard scalars under ``${tb_root}/${run_name}`` (next to the representation runs):
  ``train/return``, ``train/success_rate`` (last 20 training episodes), ``train/unstable_episodes``,
  ``eval/success_rate``, ``eval/return``, ``loss/actor``, ``loss/qvalue``, ``loss/alpha``, ``alpha``,
  ``perf/frames_per_s``.

With ``rl.demos=true`` the dataset's expert transitions (:func:`zoo.rl.sac.load_demos`) are kept in
a separate buffer and each update batch draws ``rl.demo_ratio`` of its samples from it.
Errors a user can fix (no checkpoint, compensated mode without thresholds, …) exit with code 2
before any training starts.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from torch.utils.tensorboard import SummaryWriter
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from zoo.cli import load_for_resume, run_hydra
from zoo.rl.env import make_zoo_env
from zoo.rl.policy import CHECKPOINT, representation_id  # CHECKPOINT: home zoo/rl/policy.py
from zoo.rl.sac import (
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
from zoo.rl.transforms import load_frozen, validate_mode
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


def make_update(loss, updater, optims, actor=None, bc_weight: float = 0.0, compile: bool = False):
    """``update(batch, demos=None) -> loss terms`` (detached TensorDict): one SAC gradient step, the
    TorchRL-recipe way — ``SACLoss`` (actor + twin-Q + α) plus ``bc_weight`` × the behaviour-cloning
    loss on ``demos`` (the demo part of ``batch``), backward, every optimiser steps, ``SoftUpdate``.
    No host syncs inside (no ``.item()``): callers read the returned terms when they log.
    ``compile``: ``torch.compile`` the loss forward (off by default: see bench/README.md)."""
    optimizers = list(optims.values())
    use_bc = float(bc_weight) > 0 and actor is not None

    def objective(batch, demos):
        td_loss = loss(batch)
        total = td_loss["loss_actor"] + td_loss["loss_qvalue"] + td_loss["loss_alpha"]
        if use_bc and demos is not None:
            bc = behaviour_cloning_loss(actor, demos)
            td_loss.set("loss_bc", bc)
            total = total + float(bc_weight) * bc
        return td_loss, total

    objective_fn = torch.compile(objective) if compile else objective

    def update(batch, demos=None):
        td_loss, total = objective_fn(batch, demos)
        for o in optimizers:
            o.zero_grad(set_to_none=True)
        total.backward()
        for o in optimizers:
            o.step()
        updater.step()
        return td_loss.detach()

    return update


def build_agent(rl: dict, state_dim: int = 128):
    actor, qvalue = make_agent(state_dim, int(rl["hidden"]), int(rl["layers"]), bool(rl["critic_layer_norm"]))
    loss, updater = make_loss(actor, qvalue, gamma=rl["gamma"], tau=rl["tau"], alpha_init=rl["alpha_init"])
    return actor, qvalue, loss, updater


@torch.no_grad()
def evaluate_policy(env, actor, episodes: int, seed: int, horizon: int, progress=None) -> dict:
    """Deterministic rollouts, task seeds ``seed + i``: success rate, mean return, unstable count,
    and the share of steps where detection rejected something."""
    successes, returns, unstable, rejected, steps = [], [], 0, 0, 0
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for i in range(int(episodes)):
            env.set_seed(int(seed) + i)
            td = env.rollout(int(horizon), actor, break_when_any_done=True)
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


def train(cfg) -> dict:
    """Train per a composed configs/rl_train.yaml. Returns the summary dict."""
    check_rl_train_config(cfg)  # every bad value in one line before anything is loaded or trained
    c = _plain(cfg)
    rl = c["rl"]
    if c.get("threads"):
        torch.set_num_threads(int(c["threads"]))
    seed = int(c["seed"])
    validate_mode(rl["mode"], rl.get("corrupt"))
    rep_ckpt = resolve_checkpoint(c["run"]).resolve()
    # clear errors (thresholds, normalisation) before any environment or training starts
    model = load_frozen(rep_ckpt, need_thresholds=rl["mode"] == "compensated")
    out = Path(c["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    np.random.seed(seed)

    actor, qvalue, loss, updater = build_agent(rl)
    optims = make_optimizers(loss, lr=float(rl["lr"]), fused=rl.get("fused_adam"))
    rep_id = representation_id(model)
    # modality-dropout replay (beyond the paper): a share of transitions also stored with z′
    dropout = float(rl.get("modality_dropout", 0.0) or 0.0)
    dropout_modalities = tuple(rl.get("dropout_modalities") or model.net.detectable)
    demo_ratio = float(rl["demo_ratio"]) if rl["demos"] else 0.0
    bc_weight = float(rl.get("bc_weight", 0.0) or 0.0)
    n_demo = int(round(int(rl["batch_size"]) * demo_ratio))
    n_online = int(rl["batch_size"]) - n_demo
    update = make_update(loss, updater, optims, actor, bc_weight if n_demo > 0 else 0.0,
                         compile=bool(rl.get("compile_update", False)))
    rb = make_replay_buffer(int(rl["buffer_size"]), n_online)
    demos = None
    if rl["demos"]:
        t0 = time.time()
        demos = load_demos(model, rl.get("data_dir"), tuple(rl["demo_splits"]), bool(rl["demo_only_expert"]),
                           progress=bool(c["progress"]), dropout=dropout, dropout_modalities=dropout_modalities,
                           generator=torch.Generator().manual_seed(seed + 11),
                           bad_data=str(rl.get("demo_bad_data", "refuse")))
        n_succ = int(demos["next", "terminated"].sum())
        print(f"[zoo.rl.train] {len(demos)} demo transitions ({n_succ} successful episode ends), "
              f"encoded in {time.time() - t0:.0f} s")
    state = {"frames": 0, "updates": 0, "episodes": 0, "unstable": 0, "wall": 0.0,
             "recent_success": [], "recent_return": [], "curve": [], "next_eval": int(rl["eval_every"]),
             "next_ckpt": int(rl["checkpoint_every"])}
    ckpt_path = out / CHECKPOINT
    if c.get("resume", True) and ckpt_path.is_file():
        payload = load_for_resume(ckpt_path, weights_only=False)  # holds the replay buffer
        if payload is not None:
            loss.load_state_dict(payload["loss"])
            for k, o in optims.items():
                o.load_state_dict(payload["optim"][k])
            state.update(payload["state"])
            if payload.get("buffer") is not None and len(payload["buffer"]):
                rb.extend(payload["buffer"])
            torch.set_rng_state(payload["rng"])
            print(f"[zoo.rl.train] resuming from {ckpt_path} at {state['frames']} frames")

    total = int(rl["total_frames"])
    remaining = total - int(state["frames"])
    horizon = int(rl["env"].get("horizon", 200))
    num_envs = int(rl["num_envs"])
    env = make_env(model if num_envs <= 1 else str(rep_ckpt), rl["env"], rl["mode"], rl.get("corrupt"),
                   seed=seed + int(state["frames"]), num_envs=num_envs, drop_states=dropout > 0)  # a resumed run draws new episodes
    eval_env = make_zoo_env(model, rl["env"], mode=rl["mode"], corrupt=rl.get("corrupt"), seed=seed) \
        if int(rl["eval_every"]) > 0 and int(rl["eval_episodes"]) > 0 else None
    writer = SummaryWriter(str(Path(c["tb_root"]) / c["run_name"]))
    gen = torch.Generator().manual_seed(seed + 7)

    def save():
        _save(ckpt_path, {
            "config": c, "representation": str(rep_ckpt), "representation_id": rep_id, "loss": loss.state_dict(),
            "actor": actor.state_dict(), "optim": {k: o.state_dict() for k, o in optims.items()},
            "state": state, "buffer": rb[:len(rb)].clone() if len(rb) else None, "rng": torch.get_rng_state(),
        })

    def run_eval():
        ev = evaluate_policy(eval_env, actor, int(rl["eval_episodes"]), int(rl["eval_seed"]), horizon)
        state["curve"].append({"frames": state["frames"], "success_rate": ev["success_rate"],
                               "return": ev["return"], "wall_s": round(state["wall"], 1)})
        writer.add_scalar("eval/success_rate", ev["success_rate"], state["frames"])
        writer.add_scalar("eval/return", ev["return"], state["frames"])
        with (out / "curve.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=["frames", "success_rate", "return", "wall_s"])
            w.writeheader()
            w.writerows(state["curve"])
        return ev

    if remaining > 0:
        init_random = max(0, int(rl["init_random_frames"]) - int(state["frames"]))
        collector = make_collector(env, actor, int(rl["frames_per_batch"]), remaining, init_random)
        bar = tqdm(total=total, initial=int(state["frames"]), desc="SAC frames", unit="fr",
                   disable=not c["progress"], dynamic_ncols=True)
        t_start = time.time() - float(state["wall"])
        last_log = {}
        for data in collector:
            n = int(data.numel())
            state["frames"] += n
            rb.extend(transitions(data, dropout, dropout_modalities, gen))
            nxt = data["next"]
            done = nxt["done"].reshape(-1)
            if bool(done.any()):
                succ = nxt["terminated"].reshape(-1)[done].tolist()
                ret = nxt["episode_reward"].reshape(-1)[done].tolist()
                state["unstable"] += int(nxt["unstable"].reshape(-1)[done].sum())
                state["episodes"] += len(succ)
                state["recent_success"] = (state["recent_success"] + [float(s) for s in succ])[-20:]
                state["recent_return"] = (state["recent_return"] + ret)[-20:]
                writer.add_scalar("train/return", float(np.mean(ret)), state["frames"])
                writer.add_scalar("train/success_rate", float(np.mean(state["recent_success"])), state["frames"])
                writer.add_scalar("train/unstable_episodes", state["unstable"], state["frames"])
            if state["frames"] >= int(rl["init_random_frames"]) and len(rb) >= min(n_online, 64):
                n_updates = int(math.floor(float(rl["utd"]) * n + 1e-9))
                for _ in range(n_updates):
                    batch, demo_batch = rb.sample(), None
                    if demos is not None and n_demo > 0:
                        idx = torch.randint(len(demos), (n_demo,), generator=gen)
                        demo_batch = demos[idx]
                        batch = torch.cat([batch.select(*demos.keys(True, True)), demo_batch])
                    td_loss = update(batch, demo_batch)
                    state["updates"] += 1
                last_log = {k: float(td_loss[k].detach()) for k in ("loss_actor", "loss_qvalue", "loss_alpha", "loss_bc")
                            if k in td_loss.keys()}
                for k, v in last_log.items():
                    writer.add_scalar(f"loss/{k.removeprefix('loss_')}", v, state["frames"])
                writer.add_scalar("alpha", float(td_loss["alpha"].detach()), state["frames"])
            state["wall"] = time.time() - t_start
            writer.add_scalar("perf/frames_per_s", state["frames"] / max(state["wall"], 1e-6), state["frames"])
            bar.update(n)
            post = {"ep": state["episodes"], "succ": f"{np.mean(state['recent_success'] or [0]):.2f}",
                    "upd": state["updates"]}
            if state["curve"]:
                post["eval"] = f"{state['curve'][-1]['success_rate']:.2f}"
            bar.set_postfix(post, refresh=False)
            if eval_env is not None and state["frames"] >= state["next_eval"]:
                state["next_eval"] += int(rl["eval_every"])
                ev = run_eval()
                tqdm.write(f"[zoo.rl.train] {state['frames']} frames: eval success {ev['success_rate']:.2f} "
                           f"return {ev['return']:.1f} ({state['wall']:.0f} s)")
            if state["frames"] >= state["next_ckpt"]:
                state["next_ckpt"] += int(rl["checkpoint_every"])
                save()
        bar.close()
        collector.shutdown()
        if eval_env is not None and (not state["curve"] or state["curve"][-1]["frames"] != state["frames"]):
            run_eval()
        save()
    writer.flush()
    writer.close()
    try:
        env.close()
    except Exception:  # noqa: BLE001
        pass
    summary = {k: state[k] for k in ("frames", "updates", "episodes", "unstable")}
    summary.update(wall_s=round(float(state["wall"]), 1), demos=len(demos) if demos is not None else 0,
                   representation=str(rep_ckpt), curve=state["curve"],
                   train_success_last20=float(np.mean(state["recent_success"])) if state["recent_success"] else None)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _run(cfg) -> None:
    s = train(cfg)
    print("[zoo.rl.train] done:", json.dumps({k: v for k, v in s.items() if k != "curve"}))


def main() -> None:
    run_hydra("rl_train", _run)


if __name__ == "__main__":
    main()
