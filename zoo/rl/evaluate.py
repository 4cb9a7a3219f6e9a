"""``python -m zoo.rl.evaluate policies=[OUT,…] rl.eval_trials=N hydra.run.dir=E``: Table I.

For every trained policy (a ``zoo.rl.train`` run directory) and every condition — Normal, and the
image / depth / force corrupted at every step (a kind drawn per step, :mod:`zoo.corruptions`), each
Compensated (detect → reject → correct) and Not Compensated (fed straight through) — the success
rate over N deterministic trials. Trial i of every condition uses task seed ``rl.eval_seed + i``
(same start pose and hole position in every condition) and its own corruption generator seeded from
that task seed. The trials run ``rl.eval_batch`` at a time (null: all) as environments in lockstep
(:func:`rollout_trials`): one batched normalise / corrupt / encode-or-compensate call and one actor
call per step for the trials still running; a trial's result depends on the batching only through
float rounding. ``rl.eval_workers=N`` runs those chunks in N spawned processes (the same rows:
each chunk is computed exactly as in one process). Writes

* ``E/success.csv`` — one row per policy and condition: successes, trials, rate, unstable episodes,
  share of steps where detection rejected a modality;
* ``E/success.md`` — the paper's Table I layout, one row per representation (mean ± std over the
  policies sharing it, i.e. seeds), the paper's CCM row beside;
* ``E/success.png`` — the same as a bar chart.

``compensated`` conditions need fitted detection thresholds: a representation without them fails
with a clear error before any rollout (exit code 2).
"""

from __future__ import annotations

import csv
import json
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from zoo.cli import run_hydra
from zoo.errors import ConfigError
from zoo.paper import PAPER_CCM, PAPER_NAMES, PAPER_TABLE_I  # the paper's numbers: zoo/paper.py
from zoo.rl import EVAL_MODES
from zoo.rl.env import RAW_KEYS, PegInsertionTorchEnv
from zoo.rl.policy import check_representation, existing_policy_checkpoint, policy_checkpoint
from zoo.rl.sac import resolve_checkpoint
from zoo.rl.train import _plain, build_agent
from zoo.rl.transforms import (
    check_thresholds,
    corrupt_rows,
    corruption_generator,
    encode_state,
    load_frozen,
    validate_mode,
)
from zoo.validation import check_rl_evaluate_config

#: condition name → (mode, corrupted modality): Table I's seven (:data:`zoo.paper.TABLE_I_CONDITIONS`),
#: then the diagnostic ones beyond the paper (:data:`DIAGNOSTIC_CONDITIONS`).
CONDITIONS: dict[str, tuple[str, str | None]] = {
    "normal": ("normal", None),
    "rgb_comp": ("compensated", "rgb"),
    "rgb_uncomp": ("uncompensated", "rgb"),
    "depth_comp": ("compensated", "depth"),
    "depth_uncomp": ("uncompensated", "depth"),
    "force_comp": ("compensated", "force"),
    "force_uncomp": ("uncompensated", "force"),
    # beyond the paper, to tell detection errors from correction errors:
    "normal_comp": ("compensated", None),  # clean sensors, detector on: what false rejections cost
    "rgb_oracle": ("oracle", "rgb"),       # the corrupted modality always rejected: a perfect detector,
    "depth_oracle": ("oracle", "depth"),   # so Comp. − Oracle is what detection errors cost and
    "force_oracle": ("oracle", "force"),   # Oracle − Normal what re-fusing without the modality costs
}
DIAGNOSTIC_CONDITIONS = ("normal_comp", "rgb_oracle", "depth_oracle", "force_oracle")
HEADERS = {"normal": "Normal", "rgb_comp": "Image Comp.", "rgb_uncomp": "Image Not Comp.",
           "depth_comp": "Depth Comp.", "depth_uncomp": "Depth Not Comp.",
           "force_comp": "Force Comp.", "force_uncomp": "Force Not Comp.",
           "normal_comp": "Normal, detector on †", "rgb_oracle": "Image Oracle †",
           "depth_oracle": "Depth Oracle †", "force_oracle": "Force Oracle †"}


def load_policy(run_dir, representation=None):
    """(actor, payload) from a ``zoo.rl.train`` run directory (its kept-best actor when training kept
    one, else ``last.pt``: :func:`zoo.rl.policy.policy_checkpoint`) or a checkpoint file.
    ``representation`` (a run dir / .ckpt): the payload's representation is that checkpoint instead,
    e.g. a ``zoo.refit`` of the same weights (:func:`zoo.rl.policy.check_representation` refuses others)."""
    path = existing_policy_checkpoint(run_dir)
    payload = torch.load(path, map_location="cpu", weights_only=False)
    # the actor's input size is the latent size of the representation it was trained on
    actor, *_ = build_agent(payload["config"]["rl"], int((payload.get("representation_id") or {}).get("latent_dim", 128)))
    actor.load_state_dict(payload["actor"])
    if representation:
        payload["representation"] = str(Path(resolve_checkpoint(representation)).resolve())
    return actor.eval(), payload


class EnvPool:
    """Raw :class:`~zoo.rl.env.PegInsertionTorchEnv` instances, created on demand and reused across
    policies and conditions (an episode depends only on its reset seed)."""

    def __init__(self) -> None:
        self._envs: dict[str, list] = {}

    def get(self, env_kwargs, n: int) -> list:
        key = json.dumps(dict(env_kwargs or {}), sort_keys=True, default=str)
        envs = self._envs.setdefault(key, [])
        while len(envs) < n:
            envs.append(PegInsertionTorchEnv(env_kwargs))
        return envs[:n]

    def close(self) -> None:
        for envs in self._envs.values():
            for env in envs:
                env.close()
        self._envs.clear()


def _encode_rows(model, obs: list, rows: list[int], mode: str, corrupt, generators, kinds=None,
                 clean: bool = False):
    """(state (k,128), rejected (k,), clean z (k,128) or None) of the observations ``obs`` of trials
    ``rows``: corrupted and encoded as ``mode`` does; ``clean`` also encodes the uncorrupted
    observations in normal mode (what :mod:`zoo.rl.distill`'s closed-loop rounds label with)."""
    batch = model.normalize({k: torch.stack([o[k] for o in obs]) for k in RAW_KEYS})
    batch = {k: v.contiguous() for k, v in batch.items()}
    uncorrupted = dict(batch)
    if corrupt is not None:
        batch[corrupt] = corrupt_rows(batch[corrupt], corrupt, [generators[j] for j in rows], model.robot_mask,
                                      kinds)
    z, rejected = encode_state(model, batch, mode, corrupted=corrupt)[:2]
    if not clean:
        return z, rejected, None
    same = corrupt is None and mode == "normal"
    return z, rejected, z if same else encode_state(model, uncorrupted, "normal")[0]


def reset_trials(pool: EnvPool, env_kwargs, seeds: list[int]) -> tuple[list, list, list]:
    """(environments, corruption generators, first observations) of one lockstep chunk of trials: trial
    ``s`` resets with task seed ``s`` and corrupts with :func:`corruption_generator` ``(s)``."""
    envs = pool.get(env_kwargs, len(seeds))
    for env, s in zip(envs, seeds, strict=True):
        env.set_seed(s)
    return envs, [corruption_generator(s) for s in seeds], [env.reset() for env in envs]


@torch.no_grad()
def rollout_trials(model, actor, env_kwargs, mode: str, corrupt, seeds, horizon: int, batch: int | None = None,
                   pool: EnvPool | None = None, progress=None, kinds=None, stochastic: bool = False,
                   visited: list | None = None, frames: list | None = None) -> list[dict]:
    """Deterministic rollouts of one trial per task seed in ``seeds``, ``batch`` trials at a time
    (None: all) as environments in lockstep: per step one batched normalise / corrupt / encode (or
    compensate) call and one actor call for the trials still running; a finished trial stops
    stepping. Trial ``s`` corrupts with its own generator (:func:`zoo.rl.transforms.corruption_generator`)
    and resets with task seed ``s``, so its result depends on ``batch`` only through the float
    rounding of the batched encoder (~1e-7), which a 200-step contact task can still amplify into
    another outcome (measured: 25 vs 28 successes of 30 for one policy, 30 vs 10 in lockstep). Per trial:
    ``{"seed", "success", "return", "unstable", "rejected" (steps with a rejection), "steps",
    "final_peg_to_hole" (3 floats, m: where the episode left the peg, privileged state)}``.

    ``stochastic`` (``rl.eval_stochastic``, beyond the paper's silence on it): actions sampled from
    the policy instead of its mode, the torch RNG seeded with each chunk's first task seed (results
    then depend on ``batch``).

    ``visited`` (a list): every state the actor acted on is appended as a pair (state (k,128), the
    clean observation's normal-mode z (k,128)), one pair per step and chunk — the closed-loop
    states :func:`zoo.rl.distill.distill` labels with the original policy's clean action.

    ``frames`` (a list): every *uncorrupted* raw observation the actor acted on is appended
    ({RAW_KEYS: tensor}), one per trial and step — what :mod:`zoo.rl.correct` refits the re-fusion
    correction on."""
    validate_mode(mode, corrupt, EVAL_MODES)
    seeds = [int(s) for s in seeds]
    batch = len(seeds) if not batch else max(1, int(batch))
    own_pool = pool is None
    pool = EnvPool() if own_pool else pool
    results: list[dict] = []
    try:
        with set_exploration_type(ExplorationType.RANDOM if stochastic else ExplorationType.DETERMINISTIC):
            for start in range(0, len(seeds), batch):
                chunk = seeds[start:start + batch]
                if stochastic:
                    torch.manual_seed(chunk[0])
                envs, generators, obs = reset_trials(pool, env_kwargs, chunk)
                active = list(range(len(chunk)))
                record = visited is not None
                state, _, clean = _encode_rows(model, obs, active, mode, corrupt, generators, kinds, record)
                rewards: list[list] = [[] for _ in chunk]
                out = [{"seed": s, "success": False, "unstable": False, "rejected": 0, "steps": 0} for s in chunk]
                current = obs  # the raw observations of the active trials, in their order
                for _ in range(int(horizon)):
                    if not active:
                        break
                    if record:
                        visited.append((state, clean))
                    if frames is not None:
                        frames += [{k: o[k].clone() for k in RAW_KEYS} for o in current]
                    action = actor(TensorDict({"state": state}, batch_size=[len(active)]))["action"]
                    nxt = [envs[j].step(TensorDict({"action": action[k]}, batch_size=[]))["next"]
                           for k, j in enumerate(active)]
                    state, rejected, clean = _encode_rows(model, nxt, active, mode, corrupt, generators, kinds, record)
                    keep = []
                    for k, j in enumerate(active):
                        td, r = nxt[k], out[j]
                        rewards[j].append(td["reward"])
                        r["steps"] += 1
                        r["rejected"] += int(rejected[k] >= 0)
                        r["unstable"] |= bool(td["unstable"].any())
                        r["final_peg_to_hole"] = [float(v) for v in td["peg_to_hole"].reshape(-1)[:3]]
                        if bool(td["done"].any()):
                            r["success"] = bool(td["terminated"].any())
                            if progress is not None:
                                progress.update(1)
                        else:
                            keep.append(k)
                    active = [active[k] for k in keep]
                    current = [nxt[k] for k in keep]
                    state = state[keep]
                    clean = None if clean is None else clean[keep]
                if progress is not None and active:
                    progress.update(len(active))  # reached the step limit without a done flag
                for j, r in enumerate(out):
                    r["return"] = float(torch.stack(rewards[j]).sum()) if rewards[j] else 0.0
                results += out
                if progress is not None:
                    n_ok = sum(r["success"] for r in results)
                    progress.set_postfix(success=f"{n_ok}/{len(results)}", refresh=False)
    finally:
        if own_pool:
            pool.close()
    return results


def summarize_trials(trials: list[dict]) -> dict:
    """The :func:`zoo.rl.train.evaluate_policy` summary of :func:`rollout_trials` results."""
    steps = sum(t["steps"] for t in trials)
    # where failed episodes left the peg: a lateral miss (jammed beside the hole) or a height above it
    # with the axis aligned (hovering) — what a success rate alone cannot tell apart
    failed = np.array([t["final_peg_to_hole"] for t in trials if not t["success"] and t.get("final_peg_to_hole")])
    lateral = float(np.median(np.linalg.norm(failed[:, :2], axis=1)) * 1e3) if len(failed) else float("nan")
    height = float(np.median(failed[:, 2]) * 1e3) if len(failed) else float("nan")
    return {"failed_lateral_mm": round(lateral, 2), "failed_height_mm": round(height, 2),
            "success_rate": float(np.mean([t["success"] for t in trials])) if trials else float("nan"),
            "return": float(np.mean([t["return"] for t in trials])) if trials else float("nan"),
            "episodes": len(trials), "successes": int(sum(t["success"] for t in trials)),
            "unstable": int(sum(t["unstable"] for t in trials)),
            "rejected_share": sum(t["rejected"] for t in trials) / max(steps, 1)}


def sampled_actions(rl: dict, payload: dict) -> bool:
    """Whether a policy's trials sample its actions: ``rl.eval_stochastic`` of the evaluation when it is set
    (true / false, for every policy), else (null, the default) the policy's own ``rl.eval_stochastic``,
    the action mode its training-time evaluations selected it under (false, its mode, for every policy
    trained before that key reached training)."""
    if rl.get("eval_stochastic") is not None:
        return bool(rl["eval_stochastic"])
    return bool((payload.get("config") or {}).get("rl", {}).get("eval_stochastic") or False)


def evaluate(cfg) -> list[dict]:
    check_rl_evaluate_config(cfg)  # every bad value in one line before any policy is loaded or rolled out
    c = _plain(cfg)
    if c.get("threads"):
        torch.set_num_threads(int(c["threads"]))
    rl = c["rl"]
    policies = c["policies"]
    if isinstance(policies, str):
        policies = [policies]
    conditions = list(c["conditions"])
    bad = [x for x in conditions if x not in CONDITIONS]
    if bad:
        raise ConfigError(f"unknown conditions {bad}; valid: {', '.join(CONDITIONS)}")
    trials = int(rl["eval_trials"])
    # representation: the same weights with other thresholds (e.g. a refit); check_representation below
    # refuses other weights
    loaded = [(str(p), *load_policy(p, c.get("representation"))) for p in policies]
    models = {}
    for _, _, payload in loaded:  # every representation once; thresholds checked before any rollout
        rep = payload["representation"]
        if rep not in models:
            models[rep] = load_frozen(rep)
            if any(CONDITIONS[x][0] == "compensated" for x in conditions):
                check_thresholds(models[rep], rep)
    for path, _, payload in loaded:  # never a policy on a representation it was not trained on
        check_representation(payload, models[payload["representation"]], path, payload["representation"])
    rows = []
    out = Path(c["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(loaded) * len(conditions) * trials, desc="evaluation episodes", disable=not c["progress"],
               dynamic_ncols=True)
    seeds = [int(rl["eval_seed"]) + i for i in range(trials)]
    batch = int(rl.get("eval_batch") or trials)
    jobs = [TrialJob(path, payload["representation"], cond, tuple(seeds[i:i + batch]), sampled_actions(rl, payload))
            for path, _, payload in loaded for cond in conditions for i in range(0, trials, batch)]
    loaded_by_key = {(path, payload["representation"]): (models[payload["representation"]], actor, payload)
                     for path, actor, payload in loaded}
    done: list[dict] = []
    for job, chunk in _run_jobs(jobs, loaded_by_key, int(rl.get("eval_workers") or 1), int(c.get("threads") or 1), bar):
        done += chunk
        if job.seeds[-1] != seeds[-1]:
            continue  # the next chunk of this policy and condition follows (jobs come in order)
        path, cond = job.policy, job.condition
        ev, done = summarize_trials(done), []
        payload = loaded_by_key[(path, job.representation)][2]
        rep, model = job.representation, models[job.representation]
        rows.append({"policy": path, "representation": rep, "model": model.model_name,
                     "seed": payload["config"].get("seed"), "condition": cond, "trials": ev["episodes"],
                     "successes": ev["successes"], "success_rate": ev["success_rate"],
                     "unstable": ev["unstable"], "rejected_share": round(ev["rejected_share"], 4),
                     "failed_lateral_mm": ev["failed_lateral_mm"], "failed_height_mm": ev["failed_height_mm"],
                     "actions": "sampled" if sampled_actions(rl, payload) else "deterministic",
                     "train_frames": payload["state"]["frames"],
                     "checkpoint": policy_checkpoint(path).name})
        _write(out, rows, conditions)
    bar.close()
    return rows


@dataclass(frozen=True)
class TrialJob:
    """One chunk of trials (``rl.eval_batch`` task seeds in lockstep) of one policy and condition."""
    policy: str
    representation: str
    condition: str
    seeds: tuple[int, ...]
    stochastic: bool


def rollout_condition(model, actor, payload: dict, condition: str, seeds, batch: int | None, pool: EnvPool,
                      stochastic: bool = False, visited: list | None = None, frames: list | None = None) -> list[dict]:
    """:func:`rollout_trials` of one :data:`CONDITIONS` entry in the environment (and horizon) the
    policy ``payload`` was trained with."""
    env_kwargs = dict(payload["config"]["rl"]["env"])
    mode, corrupt = CONDITIONS[condition]
    return rollout_trials(model, actor, env_kwargs, mode, corrupt, list(seeds), int(env_kwargs.get("horizon", 200)),
                          batch=batch, pool=pool, stochastic=stochastic, visited=visited, frames=frames)


def _rollout_job(job: TrialJob, model, actor, payload, pool: EnvPool) -> list[dict]:
    return rollout_condition(model, actor, payload, job.condition, job.seeds, len(job.seeds), pool, job.stochastic)


def _run_jobs(jobs: list[TrialJob], loaded: dict, workers: int, threads: int, bar):
    """Yield (job, its trials) for every job, in order, run in ``workers`` processes (1: here).

    Why processes: a trial's result depends only on its seed and on the chunk it runs in (the
    batched encoder's float rounding), and each process steps its own environments, so spreading
    whole chunks over processes changes no result (``tests/rl/test_eval_batch.py``) while the
    environments — robosuite's Python OSC controller and the renderer, single-threaded — run on
    every core. Workers are spawned fresh: each loads the representation and policy from disk."""
    if workers <= 1:
        pool = EnvPool()  # environments shared by every policy and condition
        try:
            for job in jobs:
                bar.set_description(f"{Path(job.policy).name} {job.condition}")
                trials = _rollout_job(job, *loaded[(job.policy, job.representation)], pool)
                bar.update(len(trials))
                yield job, trials
        finally:
            pool.close()
        return
    ctx = torch.multiprocessing.get_context("spawn")
    with ctx.Pool(min(workers, len(jobs)), initializer=_worker_init, initargs=(threads,)) as procs:
        for job, trials in zip(jobs, procs.imap(_worker_run, jobs, chunksize=1), strict=True):
            bar.set_description(f"{Path(job.policy).name} {job.condition}")
            bar.update(len(trials))
            yield job, trials


_WORKER: dict = {}


def _worker_init(threads: int) -> None:
    torch.set_num_threads(threads)
    _WORKER.update(models={}, policies={}, pool=EnvPool())


def _worker_run(job: TrialJob) -> list[dict]:
    models, policies = _WORKER["models"], _WORKER["policies"]
    if job.representation not in models:
        models[job.representation] = load_frozen(job.representation)
    if job.policy not in policies:
        policies[job.policy] = load_policy(job.policy)
    actor, payload = policies[job.policy]
    return _rollout_job(job, models[job.representation], actor, payload, _WORKER["pool"])


def _write(out: Path, rows: list[dict], conditions: list[str]) -> None:
    with (out / "success.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    groups: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    n_pol: dict[str, set] = defaultdict(set)
    for r in rows:
        key = f"{r['model']} ({Path(r['representation']).parent.parent.name or r['representation']})"
        groups[key][r["condition"]].append(100.0 * r["success_rate"])
        n_pol[key].add(r["policy"])
    lines = ["# Success rate (%) under corrupted sensors (Table I layout)", "",
             f"Trials per condition and policy: {rows[0]['trials']}; mean ± std over policies (seeds); "
             f"{' / '.join(sorted({r.get('actions', 'deterministic') for r in rows}))} actions; "
             "a corruption kind drawn at every step.", "",
             "| representation | policies | " + " | ".join(HEADERS[x] for x in conditions) + " |",
             "|---|---:|" + "---:|" * len(conditions)]
    for key, per in groups.items():
        cells = []
        for x in conditions:
            v = per.get(x, [])
            cells.append("–" if not v else (f"{np.mean(v):.1f}" if len(v) == 1 else f"{np.mean(v):.1f} ± {np.std(v):.1f}"))
        lines.append(f"| {key} | {len(n_pol[key])} | " + " | ".join(cells) + " |")
    for name in dict.fromkeys(r["model"] for r in rows):
        if name in PAPER_TABLE_I:
            paper = PAPER_TABLE_I[name]
            cells = ["n/a" if paper.get(x) is None else f"*{paper[x]}*" for x in conditions]
            lines.append(f"| *paper {PAPER_NAMES.get(name, name)} (Lee et al. 2021)* | 3 | " + " | ".join(cells) + " |")
    unstable = sum(r["unstable"] for r in rows)
    lines += ["", f"Simulator instabilities (episodes truncated and counted as failures): {unstable}."]
    (out / "success.md").write_text("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(10, 4))
        series = list(groups.items()) + [("paper CCM", {x: [PAPER_CCM[x]] for x in conditions if x in PAPER_CCM})]
        width = 0.8 / len(series)
        xs = np.arange(len(conditions))
        for i, (key, per) in enumerate(series):
            means = [np.mean(per[x]) if per.get(x) else 0.0 for x in conditions]
            stds = [np.std(per[x]) if per.get(x) else 0.0 for x in conditions]
            ax.bar(xs + i * width, means, width, yerr=stds, label=key, alpha=0.5 if key == "paper CCM" else 1.0)
        ax.set_xticks(xs + width * (len(series) - 1) / 2, [HEADERS[x] for x in conditions], rotation=20)
        ax.set_ylabel("success rate (%)")
        ax.set_ylim(0, 105)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "success.png", dpi=120)
        plt.close(fig)
    except Exception as err:  # noqa: BLE001
        print(f"warning: bar chart not written ({err})", file=sys.stderr)


def _run(cfg) -> None:
    rows = evaluate(cfg)
    print((Path(cfg.out_dir) / "success.md").read_text())
    print(json.dumps({"rows": len(rows)}))


def main() -> None:
    run_hydra("rl_evaluate", _run)


if __name__ == "__main__":
    main()
