"""SAC update precision: does ``rl.precision=bf16-mixed`` learn what float32 learns, and how much faster?

    .venv/bin/python bench/sac_precision.py --run <zoo.fit run> [--updates 1500] [--threads 1]

A fixed-data check (no environment): the representation's clean expert transitions of the training
split (:func:`zoo.rl.sac.load_demos`, as ``zoo.rl.train`` seeds its replay) feed ``--updates`` SAC
updates of the CPU profile's agent (``configs/rl/cpu.yaml``: 256×2 MLPs, batch 256, BC weight 10 on
the whole batch), four times, each batch sequence the same:

* ``fp32 s0`` — float32, networks initialised with seed 0 (the reference);
* ``bf16 s0`` — the same initialisation, the loss forward under bf16 autocast;
* ``fp32 s0 vmap`` — float32, the same initialisation, the twin critics as one ``vmap`` call
  (``rl.qvalue_vmap=true``): the same numbers up to float32 rounding, so what rounding alone grows
  into over the updates (SAC's feedback amplifies any difference);
* ``fp32 s1`` — float32, initialised with seed 1: the spread that a different seed alone gives.

Printed: the mean of each loss term over the last 10 % of updates, and on the validation split's
transitions the mean Q of the first critic and the deterministic action: ``|Δa|`` of each run
against ``fp32 s0`` (mean L2 over states, action units: one unit = a 5 cm goal step). bf16 is
within noise when its differences from ``fp32 s0`` are small against ``fp32 s1``'s. Speed is
``bench/rl_throughput.py --sac-only``'s (interleaved blocks; the runs here are sequential).
"""

from __future__ import annotations

import argparse
import os

import torch
from omegaconf import OmegaConf


def run_updates(rl, demos, held, precision: str, init_seed: int, updates: int, batch: int,
                vmap: bool = False) -> dict:
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from zoo.rl.sac import make_optimizers
    from zoo.rl.train import build_agent, make_update

    torch.manual_seed(init_seed)
    actor, qvalue, loss, updater = build_agent({**rl, "qvalue_vmap": vmap}, demos["state"].shape[-1])
    update = make_update(loss, updater, make_optimizers(loss, lr=float(rl["lr"])), actor, float(rl["bc_weight"]),
                         precision=precision)
    order = torch.Generator().manual_seed(1234)  # the same batches for every run
    terms: dict[str, list[float]] = {}
    tail = max(1, updates // 10)
    for i in range(updates):
        b = demos[torch.randint(len(demos), (batch,), generator=order)]
        torch.manual_seed(10_000 + i)  # SACLoss samples actions: the same draws in every run
        out = update(b, b)
        if i >= updates - tail:
            for k, v in out.items():
                terms.setdefault(k, []).append(float(v))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        action = actor(held.select("state").clone())["action"]
        q = qvalue(held.select("state", "action").clone())["state_action_value"]
    return {"terms": {k: sum(v) / len(v) for k, v in terms.items()},
            "action": action, "q": float(q.mean())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", required=True, help="a zoo.fit run directory (its best checkpoint is used)")
    ap.add_argument("--updates", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from zoo.cli import compose
    from zoo.provenance import cpu_bf16_flags, cpu_name
    from zoo.rl.sac import load_demos, resolve_checkpoint
    from zoo.rl.transforms import load_frozen

    rl = compose("rl_train", ["run=unused"]).rl
    model = load_frozen(resolve_checkpoint(args.run))
    demos = load_demos(model, splits=("train",), progress=False)
    held = load_demos(model, splits=("val",), progress=False)
    print(f"CPU {cpu_name()} (bf16 flags: {' '.join(cpu_bf16_flags()) or 'none'}), torch {torch.__version__}, "
          f"{torch.get_num_threads()} thread(s), load average {os.getloadavg()}")
    print(f"{len(demos)} training / {len(held)} validation transitions of {args.run}; {args.updates} updates "
          f"at batch {args.batch}, BC weight {rl['bc_weight']}")
    rl = OmegaConf.to_container(rl, resolve=True)
    runs = {name: run_updates(rl, demos, held, precision, seed, args.updates, args.batch, vmap)
            for name, precision, seed, vmap in (("fp32 s0", "32-true", 0, False), ("bf16 s0", "bf16-mixed", 0, False),
                                                ("fp32 s0 vmap", "32-true", 0, True), ("fp32 s1", "32-true", 1, False))}
    ref = runs["fp32 s0"]
    keys = sorted(ref["terms"])
    print("\n| run | " + " | ".join(keys) + " | mean Q (val) | |Δa| vs fp32 s0 (val) |")
    print("|---|" + "---:|" * (len(keys) + 2))
    for name, r in runs.items():
        da = float((r["action"] - ref["action"]).norm(dim=-1).mean())
        print(f"| {name} | "
              + " | ".join(f"{r['terms'][k]:.4f}" for k in keys) + f" | {r['q']:.3f} | {da:.4f} |")


if __name__ == "__main__":
    main()
