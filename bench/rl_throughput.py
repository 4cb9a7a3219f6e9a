"""RL throughput on CPU: env frames/s through the frozen-encoder transform per mode, SAC updates/s.

    .venv/bin/python bench/rl_throughput.py --run runs/demo/ccm [--steps 100] [--updates 100]

Env: one ``make_zoo_env`` (fast RGB-D 128², horizon 200), uniformly random actions, episodes reset
as they end, after a warm-up of 30 steps (oneDNN specialises the convolutions during the first
~15 calls at a new input shape; those run ~20x slower). Modes: raw env (no model), normal,
uncompensated (rgb corrupted every step), compensated (rgb corrupted, detect → reject → correct;
needs fitted thresholds, else an untrained-model stand-in with quantile thresholds is used and
said so). SAC: ``SACLoss`` + Adam + ``SoftUpdate`` at the CPU profile's sizes (256×2 MLPs, batch
256, 128-d state), synthetic replay data.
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


def sac_ups(updates: int, batch: int = 256, hidden: int = 256) -> float:
    from tensordict import TensorDict

    from zoo.rl.sac import make_agent, make_loss, make_optimizers

    actor, qvalue = make_agent(128, hidden, 2, True)
    loss, updater = make_loss(actor, qvalue)
    optims = make_optimizers(loss)
    b = TensorDict({"state": torch.randn(batch, 128), "action": torch.rand(batch, 3) * 2 - 1,
                    "next": {"state": torch.randn(batch, 128), "reward": torch.rand(batch, 1),
                             "done": torch.zeros(batch, 1, dtype=torch.bool),
                             "terminated": torch.zeros(batch, 1, dtype=torch.bool),
                             "truncated": torch.zeros(batch, 1, dtype=torch.bool)}}, batch_size=[batch])

    def step():
        td = loss(b)
        for o in optims.values():
            o.zero_grad(set_to_none=True)
        (td["loss_actor"] + td["loss_qvalue"] + td["loss_alpha"]).backward()
        for o in optims.values():
            o.step()
        updater.step()

    for _ in range(10):
        step()
    t = time.perf_counter()
    for _ in range(updates):
        step()
    return updates / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", default="runs/demo/ccm")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--updates", type=int, default=100)
    args = ap.parse_args()
    from zoo.rl.env import PegInsertionTorchEnv, make_zoo_env
    from zoo.rl.sac import resolve_checkpoint
    from zoo.rl.transforms import load_frozen

    model = load_frozen(resolve_checkpoint(args.run))
    print(f"torch threads: {torch.get_num_threads()}")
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
    print("| env mode | frames/s | ms/frame |\n|---|---:|---:|")
    for name, fps in rows:
        print(f"| {name} | {fps:.1f} | {1000 / fps:.1f} |")
    ups = sac_ups(args.updates)
    print(f"\n| SAC update (batch 256, 256x2 MLPs, twin Q) | {ups:.1f} updates/s | {1000 / ups:.1f} ms |")


if __name__ == "__main__":
    main()
