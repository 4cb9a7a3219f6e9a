"""Where a force-Comp. rollout goes wrong: per-step peg position and the policy's action on what it
is handed (z′, force rejected and corrected) beside its action on the clean z of the same frame.

    .venv/bin/python force_comp_trajectories.py <reproduce dir> <label> [<label> …] [--refit texture_corrected]
        [--trials 10] [--condition force_comp] [--probe-data data/default]

For each CCM fit ``<label>`` (its plain-SAC policy ``rl/<label>-seed0`` on the refit checkpoint
``refit/<refit>/<label>``, as ``rl_evaluate/<label>+<refit>-seed0`` runs it), ``--trials`` task seeds
(Table I's: 0, 1, …) are rolled out in lockstep under ``--condition`` exactly as zoo.rl.evaluate's
:func:`rollout_trials` does (same corruption generators, deterministic actions), and every step
also encodes the uncorrupted frame in normal mode to ask what the same policy would have done on
clean z. Printed per fit: success, where the peg ended, and — binned by the peg tip's height above
the hole's entrance — the lateral offset, the policy's lateral / vertical action, and the action
change ‖π(z′) − π(z)‖ split into its lateral and vertical parts (action units: 1 = a 5 cm step).
With ``--probe-data``, a fixed clean-z force probe (z → the latest normalised F/T reading, fitted on
that dataset's training split) is read per bin on the state acted on and on the clean z, against the
frame's actual reading: does the corrected z′ carry a force that is not there?

Trials step in lockstep as in ``rollout_trials``, but a finished trial leaves the batch before the
next encoding (there: after it), so the batched encoder's rounding can differ and a trial's outcome
can, rarely, differ from Table I's.
"""
import argparse
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from zoo.cli import compose
from zoo.fidelity import _in_region, iter_split_batches, ridge_fit, ridge_predict
from zoo.rl.env import RAW_KEYS
from zoo.rl.evaluate import CONDITIONS, EnvPool, _encode_rows, load_policy, reset_trials
from zoo.rl.transforms import load_frozen

torch.set_num_threads(1)
REGION_MM = 30.0  # the probe's training states: ≤ 30 mm off the axis (zoo.fidelity's task region)
BINS_MM = [(-np.inf, 0.0), (0.0, 5.0), (5.0, 20.0), (20.0, 60.0), (60.0, np.inf)]


def latest_ft(model, obs) -> torch.Tensor:
    """(k,6) the latest F/T reading of each (uncorrupted) observation, normalised as the model sees it."""
    return model.normalize({k: torch.stack([o[k] for o in obs]) for k in RAW_KEYS})["force"][:, -1, :6]


@torch.no_grad()
def rollouts(model, actor, env_kwargs, condition, seeds, frames: list | None = None):
    """Per trial a dict of arrays over its steps t: p (T,3) peg_to_hole (m) after the step; a (T,3) the
    action taken on the condition's state s (T,128); a_clean (T,3) the action on the same frame's clean
    z (T,128); ft (T,6) that frame's actual latest F/T reading (normalised). ``frames`` (a list): every
    uncorrupted raw observation acted on is appended ({RAW_KEYS: tensor})."""
    mode, corrupt = CONDITIONS[condition]
    pool = EnvPool()
    envs, generators, obs = reset_trials(pool, env_kwargs, seeds)
    active = list(range(len(seeds)))
    logs = [{"p": [], "a": [], "a_clean": [], "s": [], "z": [], "ft": [], "success": False} for _ in seeds]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        state, _, clean = _encode_rows(model, obs, active, mode, corrupt, generators, None, True)
        ft = latest_ft(model, obs)
        for _ in range(int(env_kwargs.get("horizon", 200))):
            if not active:
                break
            if frames is not None:
                frames += [{k: o[k].clone() for k in RAW_KEYS} for o in obs]
            a = actor(TensorDict({"state": state}, batch_size=[len(active)]))["action"]
            a_clean = actor(TensorDict({"state": clean}, batch_size=[len(active)]))["action"]
            nxt = [envs[j].step(TensorDict({"action": a[k]}, batch_size=[]))["next"] for k, j in enumerate(active)]
            keep = []
            for k, j in enumerate(active):
                log = logs[j]
                for key, v in (("p", nxt[k]["peg_to_hole"].reshape(-1)[:3]), ("a", a[k]), ("a_clean", a_clean[k]),
                               ("s", state[k]), ("z", clean[k]), ("ft", ft[k])):
                    log[key].append(v.numpy().copy())
                if bool(nxt[k]["done"].any()):
                    log["success"] = bool(nxt[k]["terminated"].any())
                else:
                    keep.append(k)
            active = [active[k] for k in keep]
            obs = [nxt[k] for k in keep]
            if active:
                state, _, clean = _encode_rows(model, obs, active, mode, corrupt, generators, None, True)
                ft = latest_ft(model, obs)
    pool.close()
    return [{k: (np.array(v) if isinstance(v, list) else v) for k, v in log.items()} for log in logs]


@torch.no_grad()
def force_probe(model, data_dir):
    """z → the latest normalised F/T reading (6), ridge (λ = 1) on clean training-split z in the task
    region, standardised with its statistics (near_hole_probes.py's protocol); never refitted."""
    dm = instantiate(compose("fit", [f"data.dir={data_dir}"]).data, _convert_="all")
    dm.prepare_data()
    dm.setup()
    zs, fts, ys = [], [], []
    for b, y in iter_split_batches(model, dm.splits["train"]):
        zs.append(model.fuse(model.encode_experts(b)))
        fts.append(b["force"][:, -1, :6].double())
        ys.append(y)
    z, ft, y = torch.cat(zs), torch.cat(fts), torch.cat(ys)
    keep = _in_region(y, REGION_MM)
    mu, sd = z[keep].mean(dim=0), z[keep].std(dim=0).clamp_min(1e-6)
    w = ridge_fit((z[keep] - mu) / sd, ft[keep], 1.0)
    return lambda x: ridge_predict(w, (torch.as_tensor(x, dtype=z.dtype) - mu) / sd).numpy()


def summarise(name, logs, probe=None):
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
    if probe is None:
        return
    s, z, ft = (np.concatenate([lg[k] for lg in logs]) for k in ("s", "z", "ft"))
    read_s, read_z = probe(s), probe(z)
    print("\nForce probe (z → latest normalised F/T, 1 = one clean-data std) on the state acted on and on the same "
          "frame's clean z, against the actual reading:\n")
    print("| tip height above the entrance (mm) | actual Fz | probe Fz on the state | on clean z | "
          "RMSE (6 ch.) on the state | on clean z |")
    print("|---|---:|---:|---:|---:|---:|")
    for lo, hi in BINS_MM:
        m = (height >= lo) & (height < hi)
        if not m.any():
            continue
        rmse = [np.sqrt(((r[m] - ft[m]) ** 2).sum(axis=1).mean()) for r in (read_s, read_z)]
        print(f"| {lo:g} – {hi:g} | {ft[m, 2].mean():+.2f} | {read_s[m, 2].mean():+.2f} | {read_z[m, 2].mean():+.2f} | "
              f"{rmse[0]:.2f} | {rmse[1]:.2f} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("reproduce_dir", type=Path)
    ap.add_argument("labels", nargs="+")
    ap.add_argument("--refit", default="texture_corrected")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--condition", default="force_comp")
    ap.add_argument("--probe-data", default=None, help="a dataset dir: also read a clean-z force probe (slow)")
    args = ap.parse_args()
    for label in args.labels:
        actor, payload = load_policy(args.reproduce_dir / "rl" / f"{label}-seed0")
        rep = args.reproduce_dir / "refit" / args.refit / label / "checkpoints" / "last.ckpt"
        model = load_frozen(rep)
        env_kwargs = dict(payload["config"]["rl"]["env"])
        logs = rollouts(model, actor, env_kwargs, args.condition, list(range(args.trials)))
        probe = force_probe(model, args.probe_data) if args.probe_data else None
        summarise(f"{label} + {args.refit}, {args.condition}", logs, probe)


if __name__ == "__main__":
    main()
