"""``python -m zoo.collect``: run the scripted expert (mixed with random exploration) and record a dataset.

    python -m zoo.collect data.dir=data/mine episodes=100 seed=3 noise=0.05

Writes ``<data.dir>/peg_insertion_seed<seed>.h5`` (format: :mod:`zoo.datamodules.hdf5`). Rerun
after Ctrl-C or ``kill -9`` with the same arguments and it resumes: finished episodes are kept,
nothing is duplicated; a larger ``episodes`` extends the run.

Exploration, so that free-space, contact and failure states all appear: a fraction of episodes is
purely random (``explore.random_episode_fraction``); in the others, random bursts of
``explore.burst_len`` steps start with probability ``explore.burst_prob`` per step. The expert
inserts so cleanly that it rarely touches the hole, so in a share ``explore.rim_probe_fraction``
of the episodes it is shown a hole shifted by ``explore.rim_probe_offset`` (m, random direction):
it lands the peg on the rim, and once it has been in contact for ``explore.rim_probe_steps`` steps
it sees the true hole again and slides in — contact-rich data like a misaligned insertion.
Actions taken under exploration are recorded with ``expert = False``.

Optical-flow labels come from OpenCV (Farnebäck) on the rendered frames t → t+1, restricted to
the robot's pixels at t (from the segmentation render). Why not analytic flow from the simulator:
that needs every pixel's 3-D point and its body's motion (a second geometric pass over the mesh
per frame); the background is static, so on robot pixels image flow is what the flow head must
predict, and restricting to them removes Farnebäck's noise on the still background.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import time
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
from omegaconf import OmegaConf
from tqdm.auto import tqdm

from zoo.cli import run_hydra
from zoo.config_values import check_seed, check_workers
from zoo.datamodules.hdf5 import (
    STEP_ARRAYS,
    Episode,
    EpisodeWriter,
    complete_episodes,
    dataset_path,
    open_dataset,
    unstable_episodes,
)
from zoo.envs import ScriptedExpert
from zoo.errors import ConfigError
from zoo.provenance import package_versions  # re-exported; home: zoo/provenance.py

FARNEBACK = dict(pyr_scale=0.5, levels=3, winsize=15, iterations=3, poly_n=5, poly_sigma=1.2, flags=0)


def optical_flow(rgb_t: np.ndarray, rgb_next: np.ndarray, robot_mask_t: np.ndarray) -> np.ndarray:
    """Farnebäck flow (2,H,W) float32 in pixels between two (3,H,W) uint8 frames, zero off the robot."""
    gray_t = cv2.cvtColor(np.ascontiguousarray(rgb_t.transpose(1, 2, 0)), cv2.COLOR_RGB2GRAY)
    gray_n = cv2.cvtColor(np.ascontiguousarray(rgb_next.transpose(1, 2, 0)), cv2.COLOR_RGB2GRAY)
    flow = cv2.calcOpticalFlowFarneback(gray_t, gray_n, None, **FARNEBACK)  # (H,W,2)
    return flow.transpose(2, 0, 1) * robot_mask_t.astype(np.float32)


def episode_seed(run_seed: int, index: int) -> int:
    """A reproducible per-episode seed, independent of which episodes ran before."""
    return int(np.random.SeedSequence([run_seed, index]).generate_state(1)[0])


def resolve_workers(workers: int | str, todo: int) -> int:
    """``workers`` as a process count: ``"auto"`` is one per usable CPU core; never more than the
    ``todo`` episodes left, never fewer than one."""
    if check_workers(workers) == "auto":
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(int(workers), todo))


def _check_config(episodes: int, noise: float, explore: Mapping, seed: int = 0, data_dir=None, workers=1) -> None:
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ConfigError(f"episodes must be a positive integer, got {episodes!r}")
    check_workers(workers)
    check_seed(seed, "seed")
    if data_dir is not None and Path(str(data_dir)).exists() and not Path(str(data_dir)).is_dir():
        raise ConfigError(f"data.dir={data_dir} is a file, not a directory: give the folder to collect into")
    if not isinstance(noise, int | float) or isinstance(noise, bool):
        raise ConfigError(f"noise must be a number in [0, 1), got {noise!r}")
    if not (0.0 <= float(noise) < 1.0):
        raise ConfigError(f"noise must be in [0, 1), got {noise!r}")
    for key in ("random_episode_fraction", "burst_prob", "rim_probe_fraction"):
        value = float(explore.get(key, 0.0))
        if not (0.0 <= value <= 1.0):
            raise ConfigError(f"explore.{key} must be in [0, 1], got {value!r}")
    for key in ("burst_len", "rim_probe_offset", "rim_probe_steps"):
        lo, hi = explore.get(key, (1, 1))
        if not (0 < lo <= hi):
            raise ConfigError(f"explore.{key} must be [min, max] with 0 < min <= max, got {[lo, hi]!r}")


def run_episode(env, expert, index: int, run_seed: int, noise: float, explore: Mapping) -> Episode | None:
    """One episode with the expert and random exploration; ``None`` if the simulation went unstable."""
    seed = episode_seed(run_seed, index)
    rng = np.random.default_rng(seed)
    expert.reset(seed=seed)
    obs = env.reset(seed=seed)
    random_episode = rng.random() < float(explore.get("random_episode_fraction", 0.0))
    burst_prob = float(explore.get("burst_prob", 0.0))
    burst_lo, burst_hi = (int(v) for v in explore.get("burst_len", (1, 1)))
    burst_left = 0
    probe_offset = np.zeros(3, np.float32)
    probe_contact_left = 0
    if not random_episode and rng.random() < float(explore.get("rim_probe_fraction", 0.0)):
        radius = rng.uniform(*explore["rim_probe_offset"])
        angle = rng.uniform(0, 2 * np.pi)
        probe_offset[:2] = radius * np.cos(angle), radius * np.sin(angle)
        probe_contact_left = int(rng.integers(explore["rim_probe_steps"][0], explore["rim_probe_steps"][1] + 1))
    steps: dict[str, list] = {k: [] for k in STEP_ARRAYS}
    success = False
    while True:
        probing = probe_contact_left > 0
        seen = {**obs, "peg_to_hole": obs["peg_to_hole"] + probe_offset} if probing else obs
        expert_action = expert.act(seen)  # always queried so its internal phase follows the episode
        if probing and obs["contact"]:
            probe_contact_left -= 1
        if burst_left == 0 and not random_episode and rng.random() < burst_prob:
            burst_left = int(rng.integers(burst_lo, burst_hi + 1))
        if random_episode or burst_left > 0:
            action = rng.uniform(-1.0, 1.0, size=3).astype(np.float32)
            burst_left = max(0, burst_left - 1)
            from_expert = False
        else:
            action, from_expert = expert_action, not probing
        next_obs, reward, terminated, truncated, info = env.step(action)
        if info.get("unstable", False):
            return None
        for key in ("rgb", "depth", "force", "proprio", "contact", "peg_to_hole"):
            steps[key].append(obs[key])
        steps["action"].append(action)
        steps["expert"].append(from_expert)
        steps["reward"].append(reward)
        steps["terminated"].append(terminated)
        steps["contact_next"].append(next_obs["contact"])
        steps["ee_next"].append(next_obs["proprio"][:3])
        steps["peg_to_hole_next"].append(next_obs["peg_to_hole"])
        steps["flow"].append(optical_flow(obs["rgb"], next_obs["rgb"], obs["robot_mask"][0]))
        steps["flow_mask"].append(obs["robot_mask"])
        obs = next_obs
        if terminated:
            success = True
        if terminated or truncated:
            break
    arrays = {k: np.stack(v).astype(STEP_ARRAYS[k][1]) for k, v in steps.items()}
    return Episode(index=index, seed=seed, steps=arrays, success=success, unstable=False, collected_at=time.time())


# --- episodes in worker processes ------------------------------------------------------------
# Each episode depends only on its own seed (:func:`episode_seed`; the simulator and the expert are
# reset from it), so episodes can run in any process and in any order: the file is the same. Workers
# are spawned (MuJoCo's EGL context and torch do not survive a fork), each builds one simulator, and
# the parent alone writes the file, in episode order.
_WORKER: dict = {}


def _start_worker(env_kwargs: Mapping, noise: float) -> None:
    from zoo.envs import PegInsertionEnv

    cv2.setNumThreads(1)  # one core per worker: OpenCV's own threads would only oversubscribe
    _WORKER["sim"] = PegInsertionEnv(with_mask=True, **env_kwargs)
    _WORKER["expert"] = ScriptedExpert(noise_std=noise)


def _worker_episode(job: tuple) -> tuple[int, Episode | None]:
    index, run_seed, noise, explore = job
    return index, run_episode(_WORKER["sim"], _WORKER["expert"], index, run_seed, noise, explore)


def _episodes(todo: list[int], workers: int, env_kwargs: Mapping, seed: int, noise: float, explore: Mapping,
              sim=None):
    """Yield ``(index, episode or None)`` for every index of ``todo``, in that order: in this
    process on ``sim`` (one worker), else in ``workers`` spawned processes."""
    if workers == 1:
        expert = ScriptedExpert(noise_std=noise)
        for index in todo:
            yield index, run_episode(sim, expert, index, seed, noise, explore)
        return
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers, initializer=_start_worker, initargs=(dict(env_kwargs), noise)) as pool:
        yield from pool.imap(_worker_episode, [(i, seed, noise, dict(explore)) for i in todo])


def collect(
    data_dir: str | Path,
    episodes: int,
    seed: int = 0,
    noise: float = 0.03,
    explore: Mapping | None = None,
    env: Mapping | None = None,
    progress: bool = True,
    workers: int | str = 1,
) -> Path:
    """Collect (or resume collecting) ``episodes`` episodes into ``<data_dir>/peg_insertion_seed<seed>.h5``.

    ``workers``: processes that run episodes (``"auto"``: one per CPU core; the configs' default).
    The file does not depend on it: every episode is seeded on its own and written in episode
    order. More than one spawns processes, so a calling script needs the usual
    ``if __name__ == "__main__":`` guard."""
    from zoo.envs import PegInsertionEnv  # robosuite and MuJoCo: only to collect

    explore = dict(explore or {})
    env_kwargs = dict(env or {})
    _check_config(episodes, noise, explore, seed, data_dir, workers)  # before any file is created
    # the file's env_config, checked, without a simulator (spawned workers build their own)
    env_config = PegInsertionEnv.config_for(with_mask=True, **env_kwargs)
    path = dataset_path(data_dir, seed)
    collect_config = {"episodes": episodes, "seed": seed, "noise": noise, "explore": explore}
    writer = EpisodeWriter(
        path,
        root_attrs={
            "seed": seed,
            "env_config": env_config,
            "collect_config": collect_config,
            "versions": package_versions(),
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "optical_flow": "opencv-farneback " + json.dumps({k: v for k, v in FARNEBACK.items() if k != "flags"}),
        },
    )
    todo = [i for i in range(episodes) if i not in writer.done and i not in writer.unstable]
    n_workers = resolve_workers(workers, len(todo))
    bar = tqdm(total=episodes, initial=episodes - len(todo), desc=f"collect {path.name}", unit="ep", disable=not progress)
    successes = done_now = 0
    if len(todo) < episodes:
        print(f"resuming {path}: {episodes - len(todo)} of {episodes} episode(s) already done, collecting {len(todo)}",
              file=sys.stderr)
    sim = PegInsertionEnv(with_mask=True, **env_kwargs) if n_workers == 1 and todo else None  # else: the parent only writes
    start = time.perf_counter()
    try:
        for index, ep in _episodes(todo, n_workers, env_kwargs, seed, noise, explore, sim):
            if ep is None:
                writer.mark_unstable(index)
            else:
                writer.write(ep)
                successes += ep.success
            done_now += 1
            bar.set_postfix(success=f"{successes}/{done_now}", unstable=len(writer.unstable), refresh=False)
            bar.update(1)
    except BaseException:
        writer.close()  # the journal stays for a resume; the directory lock goes
        raise
    finally:
        bar.close()
        if sim is not None:
            sim.close()
    writer.finish()
    if done_now:
        print(f"collected {done_now} episode(s) in {time.perf_counter() - start:.0f} s with {n_workers} worker "
              f"process(es)", file=sys.stderr)
    return path


def summarise(data_dir: str | Path) -> dict[str, float]:
    """Episode/step counts, success and contact rates and size of every dataset file in ``data_dir``."""
    files = sorted(Path(data_dir).glob("*.h5"))
    totals = dict(files=len(files), episodes=0, steps=0, successes=0, contact_steps=0, expert_steps=0, unstable=0, mb=0.0)
    for p in files:
        with open_dataset(p) as f:
            totals["unstable"] += len(unstable_episodes(f))
            for name in complete_episodes(f).values():
                g = f["episodes"][name]
                totals["episodes"] += 1
                totals["steps"] += int(g.attrs["length"])
                totals["successes"] += bool(g.attrs["success"])
                totals["contact_steps"] += int(g["contact"][()].sum())
                totals["expert_steps"] += int(g["expert"][()].sum())
        totals["mb"] += p.stat().st_size / 2**20
    return totals


def format_summary(t: Mapping[str, float]) -> str:
    eps, steps = max(t["episodes"], 1), max(t["steps"], 1)
    return (
        f"{t['episodes']} episodes, {t['steps']} steps in {t['files']} file(s), {t['mb']:.1f} MiB; "
        f"success {t['successes']}/{t['episodes']} ({100 * t['successes'] / eps:.0f}%), "
        f"contact steps {100 * t['contact_steps'] / steps:.0f}%, expert actions {100 * t['expert_steps'] / steps:.0f}%, "
        f"unstable episodes dropped: {t['unstable']}"
    )


def _run(cfg) -> None:
    start = time.perf_counter()
    path = collect(
        cfg.data.dir, episodes=cfg.episodes, seed=cfg.seed, noise=cfg.noise,
        explore=OmegaConf.to_container(cfg.explore, resolve=True), env=OmegaConf.to_container(cfg.env, resolve=True),
        progress=cfg.progress, workers=cfg.workers,
    )
    print(f"wrote {path} in {time.perf_counter() - start:.0f} s")
    print(format_summary(summarise(cfg.data.dir)))


def main() -> None:
    run_hydra("collect", _run)


if __name__ == "__main__":
    main()
