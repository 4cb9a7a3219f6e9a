"""The learned re-fusion correction refit on the training split plus the frames a policy meets in
closed loop (a DAgger-style round for the correction, not the policy).

    .venv/bin/python closed_loop_correction.py <reproduce dir> <label> --out DIR [--refit texture_corrected]
        [--trials 10] [--seed 400000] [--data data/default] [--src RUN] [--frames-from DIR …]

Why: on CCM fit 1 the corrected z′(−force) reads a contact force that is not there on the frames
where that fit's policy hovers (4–5 mm off the axis, ~6 mm above the entrance; force_comp_trajectories.py),
frames of a kind the expert demos of the training split hardly hold. The correction is a ridge map
fitted on clean training frames (zoo/models/correction.py); here it is refitted, with the same λ
and the same clean targets (z − z′(−m) of the same frame), on the training split and on the
uncorrupted frames of ``--trials`` roll-outs per compensated condition (rgb_comp, depth_comp,
force_comp) of the label's plain-SAC seed-0 policy on its ``--refit`` checkpoint. The roll-outs use
task seeds ``--seed + 1000·c + i`` (Table I uses 100000 + i, validation 200000 + i, distillation
rounds 300000 + …), so nothing is tuned on Table I's trials. Weights, detection thresholds and the
policy are unchanged; the result is ``DIR/checkpoints/last.ckpt``, for
``python -m zoo.rl.evaluate policies=[<reproduce dir>/rl/<label>-seed0] representation=DIR``.

More rounds (DAgger's aggregation): ``--src`` an earlier round's DIR (its correction is what the
policy then meets), ``--frames-from`` earlier rounds' DIRs (their ``frames.pt``, every round's raw
uncorrupted frames, kept in the refit set) and another ``--seed`` block.
"""
import argparse
import itertools
import json
from pathlib import Path

import torch
from force_comp_trajectories import rollouts
from hydra.utils import instantiate

from zoo.cli import compose
from zoo.refit import save_with_thresholds
from zoo.rl.correct import (
    frame_batches,  # the same batching zoo.rl.correct (this script, as a CLI) uses
)
from zoo.rl.evaluate import load_policy
from zoo.rl.transforms import load_frozen

torch.set_num_threads(1)
CONDITIONS = ("rgb_comp", "depth_comp", "force_comp")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("reproduce_dir", type=Path)
    ap.add_argument("label")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--refit", default="texture_corrected")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=400000)
    ap.add_argument("--data", default="data/default")
    ap.add_argument("--src", type=Path, default=None, help="the checkpoint's run dir (default: the label's refit)")
    ap.add_argument("--frames-from", type=Path, nargs="*", default=[], help="earlier rounds' DIRs: their frames too")
    args = ap.parse_args()
    src = (args.src or args.reproduce_dir / "refit" / args.refit / args.label) / "checkpoints" / "last.ckpt"
    model = load_frozen(src)
    actor, payload = load_policy(args.reproduce_dir / "rl" / f"{args.label}-seed0")
    env_kwargs = dict(payload["config"]["rl"]["env"])
    earlier = [f for d in args.frames_from for f in torch.load(d / "frames.pt")]
    frames, record = [], {"source": str(src), "lam": model.correction.lam, "rollouts": {},
                          "earlier_frames": len(earlier), "frames_from": [str(d) for d in args.frames_from]}
    for c, cond in enumerate(CONDITIONS):
        seeds = [args.seed + 1000 * c + i for i in range(args.trials)]
        n = len(frames)
        logs = rollouts(model, actor, env_kwargs, cond, seeds, frames)
        record["rollouts"][cond] = {"seeds": [seeds[0], seeds[-1]], "success": sum(lg["success"] for lg in logs),
                                    "frames": len(frames) - n}
        print(f"[closed-loop correction] {cond}: {record['rollouts'][cond]}", flush=True)
    dm = instantiate(compose("fit", [f"data.dir={args.data}"]).data, _convert_="all")
    dm.prepare_data()
    dm.setup()
    train = dm.strided_dataloader("train", 1)
    counts = model.fit_correction(itertools.chain(train, frame_batches(model, earlier + frames)), model.correction.lam)
    record.update(samples=counts, visited_frames=len(frames))
    dst = save_with_thresholds(src, model, args.out)
    torch.save(frames, args.out / "frames.pt")  # this round's frames, for later rounds
    (args.out / "closed_loop_correction.json").write_text(json.dumps(record, indent=1) + "\n")
    print(f"[closed-loop correction] wrote {dst}: {json.dumps(record)}")


if __name__ == "__main__":
    main()
