"""``python -m zoo.rl.correct policy=RUN [representation=RUN] hydra.run.dir=OUT``: the learned
re-fusion correction refit on the frames a policy meets in closed loop (beyond the paper).

Why: the correction (:mod:`zoo.models.correction`) is a ridge map fitted on the clean training split,
i.e. on the expert demos' frames. A policy acting on the corrected z′ visits frames that those demos
hardly hold. On CCM fit 1 of the CPU profile, its plain-SAC policy inserts by feel, landing on the
rim and sliding in. With force rejected it hovers 6 mm above the rim and 4–5 mm off the axis, and
there the corrected z′(−force) reads a contact force of 0.23 clean-data std that is not there
(actual +0.01). It inserted 0 of 30 force-Comp. trials
(reports/cpu/experiments/2026-12-19-s15). The map refit on those frames as well inserted 20 of 30,
with the other fits unchanged at 30 of 30.

What: the policy is rolled out (``zoo.rl.evaluate``'s lockstep roll-outs, deterministic actions) under
each of ``correct.conditions`` for ``correct.trials`` trials, task seeds ``correct.seed + 1000·c + i``
(c: the condition's index; Table I uses 100000 + i, validation 200000 + i and distillation rounds
300000 + …, so the default 400000 shares no trial with any of them). Every *uncorrupted* frame the
policy acted on is kept. The correction is then refit in closed form on the training split plus
those frames (plus ``correct.frames_from``: earlier rounds' frames, DAgger's aggregation), with its
targets as always the clean z − z′(−m) of each frame. It uses the checkpoint's own λ unless
``correct.lam`` is set. The weights, the detection thresholds and the policy are unchanged, so
``zoo.rl.evaluate`` accepts the result as the policy's representation. Writes

* ``OUT/checkpoints/last.ckpt`` — the representation with the refit correction
  (``zoo.rl.evaluate policies=[RUN] representation=OUT``);
* ``OUT/frames.pt`` — this round's frames (raw sensors, a list of dicts), for ``correct.frames_from``;
* ``OUT/correct.json`` — per condition the roll-outs' successes and frame counts, the samples each
  modality's map was fitted on, λ and the settings.

The correction now depends on the policy whose frames it saw: evaluate it with that policy.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import torch

from zoo.cli import compose, run_hydra
from zoo.errors import ConfigError
from zoo.evaluation.metrics import model_datamodule
from zoo.models.correction import check_correction_kind
from zoo.refit import save_with_thresholds
from zoo.rl.env import RAW_KEYS
from zoo.rl.evaluate import CONDITIONS, EnvPool, load_policy, rollout_condition, summarize_trials
from zoo.rl.policy import check_representation
from zoo.rl.sac import data_settings, resolve_checkpoint
from zoo.rl.train import _plain
from zoo.rl.transforms import check_thresholds, load_frozen

__all__ = ["FRAMES", "correct", "frame_batches"]

FRAMES = "frames.pt"


def frame_batches(model, frames: list[dict], size: int = 64):
    """Normalised contract batches (what the training split's loader yields) of raw observations."""
    for i in range(0, len(frames), size):
        chunk = frames[i:i + size]
        yield model.normalize({k: torch.stack([f[k] for f in chunk]) for k in RAW_KEYS})


def _settings(k: dict) -> dict:
    """``correct`` checked: every bad value in one line, before any policy is loaded."""
    bad = [x for x in k.get("conditions") or [] if x not in CONDITIONS]
    if not k.get("conditions") or bad:
        raise ConfigError(f"correct.conditions: zoo.rl.evaluate conditions, e.g. [rgb_comp,depth_comp,force_comp]; "
                          f"unknown {bad}" if bad else "correct.conditions: none given")
    for key in ("trials", "batch"):
        if not isinstance(k.get(key), int) or isinstance(k.get(key), bool) or k[key] < 1:
            raise ConfigError(f"correct.{key} must be an integer ≥ 1, got {k.get(key)!r}")
    if not isinstance(k.get("seed"), int) or isinstance(k.get("seed"), bool):
        raise ConfigError(f"correct.seed must be an integer, got {k.get('seed')!r}")
    if k.get("lam") is not None and not (isinstance(k["lam"], int | float) and k["lam"] > 0):
        raise ConfigError(f"correct.lam must be null (the checkpoint's λ) or > 0, got {k['lam']!r}")
    check_correction_kind(k.get("kind") or "ridge", k.get("mlp"))
    missing = [d for d in k.get("frames_from") or [] if not (Path(str(d)) / FRAMES).is_file()]
    if missing:
        raise ConfigError(f"correct.frames_from: no {FRAMES} in {missing} (zoo.rl.correct run directories)")
    return k


def _train_loader(model, data_dir):
    """The representation's clean training split, read in order, normalised with its own statistics."""
    path, fractions, split_seed = data_settings(model, data_dir)
    cfg = compose("fit", [f"data.dir={path}", f"data.split_fractions=[{','.join(map(str, fractions))}]",
                          f"data.split_seed={split_seed}"])
    dm = model_datamodule(cfg.data, model)
    return dm.strided_dataloader("train", 1)


def correct(cfg) -> dict:
    """Refit the policy's representation's correction on its closed-loop frames; returns the record."""
    c = _plain(cfg)
    k = _settings(dict(c["correct"]))
    if c.get("threads"):
        torch.set_num_threads(int(c["threads"]))
    # representation: the policy's weights refit (zoo.refit: other thresholds, a learned correction)
    actor, payload = load_policy(c["policy"], c.get("representation"))
    rep = payload["representation"]
    model = load_frozen(rep)
    check_representation(payload, model, str(c["policy"]), rep)  # the policy's own weights only
    if any(CONDITIONS[x][0] == "compensated" for x in k["conditions"]):
        check_thresholds(model, rep)
    lam = float(k["lam"] if k.get("lam") is not None else (model.correction.lam or 1.0))
    kind, mlp = str(k.get("kind") or model.correction.kind or "ridge"), dict(k.get("mlp") or {})
    earlier = [f for d in k.get("frames_from") or [] for f in torch.load(Path(str(d)) / FRAMES, weights_only=False)]
    frames: list[dict] = []
    record = {"policy": str(Path(str(c["policy"])).resolve()), "representation": rep, "settings": k, "lam": lam,
              "rollouts": {}, "earlier_frames": len(earlier)}
    pool = EnvPool()
    try:
        for i, cond in enumerate(k["conditions"]):
            seeds = [int(k["seed"]) + 1000 * i + j for j in range(int(k["trials"]))]
            n = len(frames)
            trials = rollout_condition(model, actor, payload, cond, seeds, int(k["batch"]), pool, frames=frames)
            ev = summarize_trials(trials)
            record["rollouts"][cond] = {"seeds": [seeds[0], seeds[-1]], "successes": ev["successes"],
                                        "trials": ev["episodes"], "frames": len(frames) - n}
    finally:
        pool.close()
    loader = itertools.chain(_train_loader(model, c.get("data_dir")), frame_batches(model, earlier + frames))
    record.update(kind=kind, samples=model.fit_correction(loader, lam, kind=kind, mlp=mlp))
    out = Path(str(c["out_dir"]))
    dst = save_with_thresholds(Path(resolve_checkpoint(rep)), model, out)
    torch.save(frames, out / FRAMES)
    (out / "correct.json").write_text(json.dumps(record, indent=1) + "\n")
    print(f"[zoo.rl.correct] wrote {dst}: {json.dumps(record['rollouts'])}; samples {record['samples']}")
    return record


def main() -> None:
    run_hydra("rl_correct", correct)


if __name__ == "__main__":
    main()
