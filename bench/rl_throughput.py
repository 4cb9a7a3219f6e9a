"""RL throughput on CPU: env frames/s through the frozen-encoder transform per mode, SAC updates/s.

    .venv/bin/python bench/rl_throughput.py --run runs/demo/ccm [--steps 100] [--updates 100]
        [--num-envs 1 2] [--sac-only] [--compile] [--blocks 5]

Env: one ``make_zoo_env`` (fast RGB-D 128², horizon 200), uniformly random actions, episodes reset
as they end, after a warm-up of 30 steps (oneDNN specialises the convolutions during the first
~15 calls at a new input shape; those run ~20x slower). Modes: raw env (no model), normal,
uncompensated (rgb corrupted every step), compensated (rgb corrupted, detect → reject → correct;
needs fitted thresholds, else an untrained-model stand-in with quantile thresholds is used and
said so). ``--num-envs 1 2``: the same modes through ``zoo.rl.sac.make_env`` (N > 1: a
``ParallelEnv`` of N worker processes, frames = steps × N). SAC: ``SACLoss`` + Adam + ``SoftUpdate``
at the CPU profile's sizes (256×2 MLPs, batch 256, 128-d state), synthetic replay data; variants
timed in interleaved blocks in one process (median of ``--blocks``): ``before`` (the update loop as
it was: 3 for-loop Adams, inline), ``update()`` (:func:`zoo.rl.train.make_update`), ``+ fused Adam``,
``+ no vmap`` (``rl.qvalue_vmap=false``: the twin critics one after the other instead of one
``vmap`` call), ``+ bf16 autocast`` (``rl.precision=bf16-mixed``), ``+ whitened state`` (``rl.state_norm=whiten``: a 128×128 whitening in front of the actor and
the critics), ``+ compile`` (``torch.compile`` of the loss forward, with ``--compile``).
"""

from __future__ import annotations

import argparse
import time

import torch


def env_fps(env, steps: int, warmup: int = 30) -> float:
    env.rollout(warmup, break_when_any_done=False)
    t = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)
    return steps / (time.perf_counter() - t)


def _sac_step(variant: str, batch: int = 256, hidden: int = 256):
    from tensordict import TensorDict

    from zoo.rl.sac import fit_state_whitening, make_agent, make_loss, make_optimizers
    from zoo.rl.train import make_update

    torch.manual_seed(0)
    # "whitened": both networks read the state through a StateWhitening (rl.state_norm=whiten)
    norm = fit_state_whitening(torch.randn(1024, 128)) if "whitened" in variant else None
    actor, qvalue = make_agent(128, hidden, 2, True, state_norm=norm)
    loss, updater = make_loss(actor, qvalue, qvalue_vmap="no vmap" not in variant)
    optims = make_optimizers(loss, fused="fused" in variant)
    b = TensorDict({"state": torch.randn(batch, 128), "action": torch.rand(batch, 3) * 2 - 1,
                    "next": {"state": torch.randn(batch, 128), "reward": torch.rand(batch, 1),
                             "done": torch.zeros(batch, 1, dtype=torch.bool),
                             "terminated": torch.zeros(batch, 1, dtype=torch.bool),
                             "truncated": torch.zeros(batch, 1, dtype=torch.bool)}}, batch_size=[batch])
    if variant != "before":
        update = make_update(loss, updater, optims, compile="compile" in variant,
                             precision="bf16-mixed" if "bf16" in variant else "32-true")
        return lambda: update(b)

    def step():  # the update loop of zoo.rl.train before make_update
        td = loss(b)
        for o in optims.values():
            o.zero_grad(set_to_none=True)
        (td["loss_actor"] + td["loss_qvalue"] + td["loss_alpha"]).backward()
        for o in optims.values():
            o.step()
        updater.step()

    return step


SAC_VARIANTS = ("before", "update()", "update() + fused Adam", "update() + fused Adam + no vmap",
                "update() + fused Adam + whitened state", "update() + fused Adam + no vmap + bf16 autocast")


def sac_ups(updates: int, variants=SAC_VARIANTS, blocks: int = 5) -> dict[str, float]:
    """updates/s per variant: warm-up, then ``blocks`` interleaved blocks of ``updates // blocks``."""
    import statistics

    steps = {}
    for v in variants:
        steps[v] = _sac_step(v)
        for _ in range(10 if "compile" not in v else 20):
            steps[v]()
    per = max(1, updates // blocks)
    times: dict[str, list[float]] = {v: [] for v in variants}
    for _ in range(blocks):
        for v in variants:
            t = time.perf_counter()
            for _ in range(per):
                steps[v]()
            times[v].append((time.perf_counter() - t) / per)
    return {v: 1.0 / statistics.median(ts) for v, ts in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", default="runs/demo/ccm")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--updates", type=int, default=100)
    ap.add_argument("--num-envs", type=int, nargs="*", default=[], help="also time make_env(num_envs=N)")
    ap.add_argument("--sac-only", action="store_true")
    ap.add_argument("--compile", action="store_true", help="also the torch.compile'd update")
    ap.add_argument("--blocks", type=int, default=5)
    args = ap.parse_args()
    import os

    print(f"torch threads: {torch.get_num_threads()}; load average {os.getloadavg()}")
    if args.sac_only:
        return print_sac(args)
    from zoo.rl.env import PegInsertionTorchEnv, make_zoo_env
    from zoo.rl.sac import make_env, resolve_checkpoint
    from zoo.rl.transforms import load_frozen

    ckpt = resolve_checkpoint(args.run)
    model = load_frozen(ckpt)
    rows = [("raw env (no model)", env_fps(PegInsertionTorchEnv({"horizon": 200}, seed=0), args.steps))]
    rows.append(("normal", env_fps(make_zoo_env(model, {"horizon": 200}, "normal", seed=0), args.steps)))
    rows.append(("uncompensated (rgb corrupted)",
                 env_fps(make_zoo_env(model, {"horizon": 200}, "uncompensated", "rgb", seed=0), args.steps)))
    note = ""
    if not model.thresholds.fitted:  # same network cost with stand-in thresholds
        note = " (checkpoint thresholds unfitted: stand-in quantile thresholds)"
        errs = {"rgb": torch.rand(64), "depth": torch.rand(64), "force": torch.rand(64, 3)}
        model.thresholds.fit_quantile(errs)
        model.thresholds.fit_train_stats(errs)
    rows.append(("compensated (rgb corrupted)" + note,
                 env_fps(make_zoo_env(model, {"horizon": 200}, "compensated", "rgb", seed=0), args.steps)))
    for n in args.num_envs:
        for mode, corrupt in (("normal", None), ("compensated", "rgb")):
            if mode == "compensated" and note and n > 1:
                continue  # the stand-in thresholds live in this process only
            env = make_env(model if n <= 1 else str(ckpt), {"horizon": 200}, mode, corrupt, seed=0, num_envs=n)
            rows.append((f"make_env num_envs={n}: {mode}" + (" (rgb corrupted)" if corrupt else ""),
                         n * env_fps(env, args.steps)))
            env.close()
    raw = rows[0][1]
    print("| env mode | frames/s | ms/frame | × raw env |\n|---|---:|---:|---:|")
    for name, fps in rows:
        print(f"| {name} | {fps:.1f} | {1000 / fps:.1f} | {fps / raw:.2f} |")
    print_sac(args)


def print_sac(args) -> None:
    variants = SAC_VARIANTS + (("update() + fused Adam + compile",) if args.compile else ())
    ups = sac_ups(args.updates, variants, args.blocks)
    base = ups["before"]
    print("\n| SAC update (batch 256, 256x2 MLPs, twin Q) | updates/s | ms/update | × before |\n|---|---:|---:|---:|")
    for v, u in ups.items():
        print(f"| {v} | {u:.1f} | {1000 / u:.1f} | {u / base:.2f} |")


if __name__ == "__main__":
    main()
