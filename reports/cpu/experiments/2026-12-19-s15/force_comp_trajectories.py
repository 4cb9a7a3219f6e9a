"""Where a force-Comp. rollout goes wrong: per-step peg position and the policy's action on what it
is handed (z′, force rejected and corrected) beside its action on the clean z of the same frame.

    .venv/bin/python force_comp_trajectories.py <reproduce dir> <label> [<label> …] [--refit texture_corrected]
        [--trials 10] [--condition force_comp]

For each CCM fit ``<label>`` (its plain-SAC policy ``rl/<label>-seed0`` on the refit checkpoint
``refit/<refit>/<label>``, as ``rl_evaluate/<label>+<refit>-seed0`` runs it), ``--trials`` task seeds
(Table I's: 0, 1, …) are rolled out in lockstep under ``--condition`` exactly as zoo.rl.evaluate's
:func:`rollout_trials` does (same corruption generators, deterministic actions), and every step
also encodes the uncorrupted frame in normal mode to ask what the same policy would have done on
clean z. Printed per fit: success, where the peg ended, and — binned by the peg tip's height above
the hole's entrance — the lateral offset, the policy's lateral / vertical action, and the action
change ‖π(z′) − π(z)‖ split into its lateral and vertical parts (action units: 1 = a 5 cm step).
"""
import argparse
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from zoo.rl.evaluate import CONDITIONS, EnvPool, _encode_rows, load_policy
from zoo.rl.transforms import corruption_generator, load_frozen

torch.set_num_threads(1)
BINS_MM = [(-np.inf, 0.0), (0.0, 5.0), (5.0, 20.0), (20.0, 60.0), (60.0, np.inf)]


@torch.no_grad()
def rollouts(model, actor, env_kwargs, condition, seeds):
    """Per trial a dict of arrays over its steps: peg_to_hole (T,3) m after the step, a (T,3) the
    action taken on the condition's state, a_clean (T,3) the action on the same frame's clean z."""
    mode, corrupt = CONDITIONS[condition]
    pool = EnvPool()
    envs = pool.get(env_kwargs, len(seeds))
    generators = [corruption_generator(s) for s in seeds]
    obs = []
    for env, s in zip(envs, seeds, strict=True):
        env.set_seed(s)
        obs.append(env.reset())
    active = list(range(len(seeds)))
    logs = [{"p": [], "a": [], "a_clean": [], "success": False} for _ in seeds]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        state, _, clean = _encode_rows(model, obs, active, mode, corrupt, generators, None, True)
        for _ in range(int(env_kwargs.get("horizon", 200))):
            if not active:
                break
            a = actor(TensorDict({"state": state}, batch_size=[len(active)]))["action"]
            a_clean = actor(TensorDict({"state": clean}, batch_size=[len(active)]))["action"]
            nxt = [envs[j].step(TensorDict({"action": a[k]}, batch_size=[]))["next"] for k, j in enumerate(active)]
            state, _, clean = _encode_rows(model, nxt, active, mode, corrupt, generators, None, True)
            keep = []
            for k, j in enumerate(active):
                log = logs[j]
                log["p"].append(nxt[k]["peg_to_hole"].reshape(-1)[:3].numpy().copy())
                log["a"].append(a[k].numpy().copy())
                log["a_clean"].append(a_clean[k].numpy().copy())
                if bool(nxt[k]["done"].any()):
                    log["success"] = bool(nxt[k]["terminated"].any())
                else:
                    keep.append(k)
            active = [active[k] for k in keep]
            state, clean = state[keep], clean[keep]
    pool.close()
    return [{k: (np.array(v) if isinstance(v, list) else v) for k, v in log.items()} for log in logs]


def summarise(name, logs):
    ok = sum(lg["success"] for lg in logs)
    fails = [lg for lg in logs if not lg["success"]]
    end = ", ".join(f"{np.linalg.norm(lg['p'][-1][:2]) * 1e3:.1f}/{lg['p'][-1][2] * 1e3:.1f}" for lg in fails)
    print(f"\n### {name}: {ok}/{len(logs)} inserted; failed trials' final lateral/height (mm): {end or '–'}")
    print("| tip height above the entrance (mm) | steps | lateral offset (mm) | a lateral toward hole | a vertical | "
          "‖Δa‖ lateral | Δa vertical (z′ − clean) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    p = np.concatenate([lg["p"] for lg in logs])
    a = np.concatenate([lg["a"] for lg in logs])
    da = a - np.concatenate([lg["a_clean"] for lg in logs])
    # peg_to_hole is the tip minus the entrance: a lateral action along −p closes the gap
    toward = np.sum(a[:, :2] * -p[:, :2], axis=1) / np.maximum(np.linalg.norm(p[:, :2], axis=1), 1e-9)
    height = p[:, 2] * 1e3  # tip above the entrance (negative: inside the hole)
    for lo, hi in BINS_MM:
        m = (height >= lo) & (height < hi)
        if not m.any():
            continue
        print(f"| {lo:g} – {hi:g} | {int(m.sum())} | {np.linalg.norm(p[m, :2], axis=1).mean() * 1e3:.2f} | "
              f"{toward[m].mean():+.3f} | {a[m, 2].mean():+.3f} | {np.linalg.norm(da[m, :2], axis=1).mean():.3f} | "
              f"{da[m, 2].mean():+.3f} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("reproduce_dir", type=Path)
    ap.add_argument("labels", nargs="+")
    ap.add_argument("--refit", default="texture_corrected")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--condition", default="force_comp")
    args = ap.parse_args()
    for label in args.labels:
        actor, payload = load_policy(args.reproduce_dir / "rl" / f"{label}-seed0")
        rep = args.reproduce_dir / "refit" / args.refit / label / "checkpoints" / "last.ckpt"
        model = load_frozen(rep)
        env_kwargs = dict(payload["config"]["rl"]["env"])
        logs = rollouts(model, actor, env_kwargs, args.condition, list(range(args.trials)))
        summarise(f"{label} + {args.refit}, {args.condition}", logs)


if __name__ == "__main__":
    main()
