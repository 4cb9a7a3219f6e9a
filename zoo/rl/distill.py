"""``python -m zoo.rl.distill policy=RUN hydra.run.dir=OUT``: compensation-aware action distillation.

Beyond the paper (its rows are marked †, never replacing the paper's). Why: with a perfect
detector (``zoo.rl.evaluate`` condition ``<m>_oracle``: the corrupted modality rejected at every
step) the paper-loss CCM's policy inserted the peg in 0–7% of trials, against 90% on clean
sensors: what fails is the *correction*. The re-fused z′(−m) is a few mm of task state away
from z (``zoo.evaluate``'s fidelity table), the actor's action moves by ~0.1 units (5 mm of goal
step) and a 1 mm-clearance insertion does not survive a persistent 5 mm bias.

What: the actor network f (state → TanhNormal parameters) is fine-tuned on the representation's
*training* states so that the deterministic action tanh(loc) of every state the policy meets under
a corrupted sensor equals the original policy's action on the clean z:

    L = mean over inputs s̃ of ‖tanh loc f(s̃) − tanh loc f₀(z)‖²  +  keep · ‖tanh loc f(z) − tanh loc f₀(z)‖²

f₀ is the frozen original actor. ``distill.inputs``:

* ``drop`` — z′(−m) for every droppable m (what a correct rejection gives);
* ``compensated`` — ``compensate(corrupt_m(x))`` for every m with a paper corruption kind drawn per
  sample: what detect → reject → correct actually gives, misses and wrong rejections included.

``distill.rounds`` > 0 adds closed-loop (DAgger-style) rounds after the offline fine-tuning. Why:
offline, the distilled actions moved by only ~0.02 units (1 mm of goal step) on clean states, yet one
distilled policy then failed every clean trial 3 mm beside the hole: the states a policy visits
when it acts on z′ (or after a small drift) are not the dataset's states, and an error there
compounds over 200 steps. Each round rolls the *current* actor out in the simulator under every
``distill.round_conditions`` entry (``zoo.rl.evaluate`` conditions, ``round_trials`` trials each,
task seeds ``round_seed + 1000·round + i``: disjoint from Table I's and the validation seeds), keeps
every state it acted on together with the clean observation's z, labels each with the *original*
actor's action on that clean z, and fine-tunes ``round_steps`` more steps on the training states
plus every state visited so far (weight ``visited_weight``). Every round's rollout success rates
are in ``summary.json`` (a curve on the rounds' own seeds, not a Table I number). With
``distill.keep_best`` one more roll-out measures the last actor, and the actor with the highest
mean success over the round conditions is the result (as ``rl.keep_best`` does for SAC: one
round's fine-tuning can undo another's; the measurement uses the rounds' seeds, never Table I's).
``distill.init`` starts from the actor of an earlier distillation of the same policy (its offline
fine-tuning done; then ``distill.steps=0`` skips it here) and, when that one ran rounds, from its
visited states too (``visited.pt``): more rounds continue its aggregation (use another
``round_seed``, so that they meet new task seeds).

Only the policy changes: the representation, its thresholds and the representation identity are
the original's (``zoo.rl.evaluate`` still refuses any other representation). The scale head is
not a target: only deterministic actions are evaluated. Writes

* ``OUT/checkpoints/last.pt`` — a policy in the ``zoo.rl.train`` format (``zoo.rl.evaluate
  policies=[OUT]``, ``zoo.evaluate policies=[OUT]``); no replay buffer or optimiser (not resumable
  as SAC);
* ``OUT/states.pt`` — the encoded states (``distill.states=OUT`` reuses them: encoding the 5.7k
  training frames under every input takes ~10 min on the 2-core CPU, the fine-tuning ~1 min);
* ``OUT/summary.json`` — written last: with ``resume`` (default) a rerun with the same policy and
  settings returns it and redoes nothing (an interrupted ``zoo.reproduce`` resumes so); per input kind, the mean action change ‖μ(s̃) − μ₀(z)‖ on the
  *validation* split's states before and after, the loss curve and the settings.
"""

from __future__ import annotations

import copy
import json
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from zoo.cli import run_hydra
from zoo.corruptions import corrupt_random
from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ConfigError
from zoo.rl.evaluate import CONDITIONS, EnvPool, load_policy, rollout_condition, summarize_trials
from zoo.rl.policy import check_representation, policy_checkpoint
from zoo.rl.sac import data_settings, read_split_episodes
from zoo.rl.train import CHECKPOINT, _plain, _save
from zoo.rl.transforms import check_thresholds, encode_state, load_frozen

__all__ = ["INPUTS", "distill", "distill_states", "action_change"]

#: ``distill.inputs`` choices (see the module docstring)
INPUTS = ("drop", "compensated")
#: the encoded train/val states of a run (reused with ``distill.states=<run dir>``)
STATES = "states.pt"
#: the closed-loop rounds' visited states and their labels
VISITED = "visited.pt"
_SENSORS = ("rgb", "depth", "force", "proprio")


@torch.no_grad()
def distill_states(model, data_dir, split: str, fractions, split_seed: int, inputs, batch: int = 64,
                   seed: int = 0, bad_data: str = "refuse", stride: int = 1) -> dict[str, torch.Tensor]:
    """States of one dataset split: ``{"z": (N,128), "<input>_<m>": (N,128)}`` for every requested
    input kind and droppable modality (every ``stride``-th frame of every episode)."""
    generator = torch.Generator().manual_seed(int(seed))
    out: dict[str, list[torch.Tensor]] = {}
    for ep in read_split_episodes(data_dir, split, fractions, split_seed, _SENSORS, bad_data=bad_data):
        n = len(ep["proprio"])
        for i in range(0, n, batch * stride):
            rows = slice(i, min(n, i + batch * stride), stride)
            b = model.normalize({k: torch.as_tensor(np.asarray(ep[k][rows])) for k in _SENSORS})
            z, _, drops = encode_state(model, b, "normal", with_drops=True)
            out.setdefault("z", []).append(z)
            for j, m in enumerate(DROPPABLE):
                if "drop" in inputs:
                    out.setdefault(f"drop_{m}", []).append(drops[:, j])
                if "compensated" in inputs:
                    bad = corrupt_random(b, m, generator, model.robot_mask)
                    out.setdefault(f"compensated_{m}", []).append(encode_state(model, bad, "compensated")[0])
    if not out:
        raise ConfigError(f"the {split} split of {data_dir} holds no episodes to distil on")
    return {k: torch.cat(v) for k, v in out.items()}


def _reuse_states(path: Path, key: dict) -> tuple[dict, dict]:
    """(train, val) states saved by an earlier run (its ``states.pt``), refused unless they were
    encoded from the same representation, data, inputs, stride and seed."""
    file = path / STATES if path.is_dir() else path
    if not file.is_file():
        raise ConfigError(f"distill.states={path}: no {STATES} there (a zoo.rl.distill run directory)")
    saved = torch.load(file, map_location="cpu", weights_only=False)
    diff = [k for k in key if saved.get("key", {}).get(k) != key[k]]
    if diff:
        raise ConfigError(f"distill.states={path}: encoded with other {', '.join(diff)} than this distillation")
    return saved["train"], saved["val"]


def _mean_action(net, state: torch.Tensor) -> torch.Tensor:
    """(B,3) deterministic action tanh(loc) of the actor network (``ProbabilisticActor.module[0]``)."""
    return torch.tanh(net(state)[0])


def _fine_tune(net, opt, steps: int, offline, visited, batch: int, keep: float, visited_weight: float) -> list[dict]:
    """``steps`` Adam steps of the actor network; each draws ``batch`` training states (every input
    kind toward the original clean action, plus ``keep`` × the clean z's own) and, when ``visited``
    ((M,128) inputs, (M,3) targets) is given, ``batch`` closed-loop states (× ``visited_weight``).
    Returns the loss curve (every 100th step and the last)."""
    stacked, clean, target = offline
    curve = []
    net.train()
    for step in range(steps):
        idx = torch.randint(0, len(target), (batch,))
        tgt = target[idx]
        pred = _mean_action(net, stacked[idx].reshape(-1, stacked.shape[-1])).reshape(batch, stacked.shape[1], -1)
        loss = ((pred - tgt[:, None]) ** 2).sum(-1).mean() + keep * ((_mean_action(net, clean[idx]) - tgt) ** 2).sum(-1).mean()
        if visited is not None:
            v = torch.randint(0, len(visited[1]), (batch,))
            loss = loss + visited_weight * ((_mean_action(net, visited[0][v]) - visited[1][v]) ** 2).sum(-1).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % 100 == 0 or step == steps - 1:
            curve.append({"step": step, "loss": round(float(loss.detach()), 6)})
    net.eval()
    return curve


def _start_from(actor, run: Path, policy: str) -> None:
    """Load the actor of the earlier distillation ``run`` (``distill.init``), refused unless it was
    distilled from the same ``policy`` (its ``summary.json``)."""
    summary = run / "summary.json"
    if not summary.is_file() or not (run / CHECKPOINT).is_file():
        raise ConfigError(f"distill.init={run}: not a finished zoo.rl.distill run (no summary.json or {CHECKPOINT})")
    source = json.loads(summary.read_text()).get("policy")
    if source != policy:
        raise ConfigError(f"distill.init={run}: distilled from {source}, not from distill's policy {policy}")
    actor.load_state_dict(torch.load(run / CHECKPOINT, map_location="cpu", weights_only=False)["actor"])


def _load_visited(path: Path) -> dict[str, torch.Tensor]:
    """An earlier run's ``visited.pt`` ({"inputs": (M,128), "targets": (M,3)}), or a one-line
    :class:`ConfigError` when it is unreadable or not that."""
    try:
        saved = torch.load(path, map_location="cpu")
    except Exception as err:  # noqa: BLE001 (truncated, not a torch file, …)
        raise ConfigError(f"distill.init: {path} is unreadable ({type(err).__name__}); rerun that distillation") from None
    ok = isinstance(saved, dict) and all(torch.is_tensor(saved.get(k)) for k in ("inputs", "targets"))
    if not ok or saved["inputs"].dim() != 2 or saved["targets"].shape != (len(saved["inputs"]), 3):
        raise ConfigError(f"distill.init: {path} does not hold visited states (inputs (M,D), targets (M,3))")
    return saved


@torch.no_grad()
def action_change(actor, states: dict[str, torch.Tensor], reference: torch.Tensor) -> dict[str, float]:
    """Mean ‖a(s̃) − reference‖ per input (the deterministic actor's actions; reference (N,3))."""
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        act = {k: actor(TensorDict({"state": v}, batch_size=[len(v)]))["action"] for k, v in states.items()}
    return {k: round(float((a - reference).norm(dim=1).mean()), 4) for k, a in act.items()}


def distill(cfg) -> dict:
    c = _plain(cfg)
    d = c["distill"]
    inputs = list(d["inputs"])
    bad = [x for x in inputs if x not in INPUTS]
    if bad or not inputs:
        raise ConfigError(f"distill.inputs: {bad or 'empty'}; give one or more of {list(INPUTS)}")
    if not isinstance(d["keep_best"], bool):
        raise ConfigError(f"distill.keep_best must be true or false, got {d['keep_best']!r}")
    for key, low in (("steps", 0), ("batch", 1), ("encode_batch", 1), ("stride", 1), ("rounds", 0),
                     ("round_trials", 1), ("round_steps", 1), ("round_batch", 1), ("round_seed", 0)):
        if isinstance(d[key], bool) or not isinstance(d[key], int) or d[key] < low:
            raise ConfigError(f"distill.{key} must be an integer ≥ {low}, got {d[key]!r}")
    if d["steps"] == 0 and d["rounds"] == 0 and not d.get("init"):
        raise ConfigError("distill.steps=0 with distill.rounds=0 and no distill.init: nothing to distil")
    conditions = list(d["round_conditions"] or [])
    if bad_cond := [x for x in conditions if x not in CONDITIONS]:
        raise ConfigError(f"distill.round_conditions: unknown {bad_cond}; valid: {', '.join(CONDITIONS)}")
    if d["rounds"] and not conditions:
        raise ConfigError("distill.rounds > 0 needs at least one distill.round_conditions entry")
    def number(key):  # a non-number (distill.lr=abc) is the same one-line error, not a ValueError
        v = d[key]
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan")

    if not number("lr") > 0 or not number("keep_weight") >= 0 or not number("visited_weight") >= 0:
        raise ConfigError(f"distill.lr must be > 0, distill.keep_weight and distill.visited_weight ≥ 0, got "
                          f"{d['lr']!r}, {d['keep_weight']!r}, {d['visited_weight']!r}")
    if c.get("threads"):
        torch.set_num_threads(int(c["threads"]))
    out = Path(c["out_dir"])
    done = out / "summary.json"
    # representation: the policy's weights refit (zoo.refit: other thresholds, a learned correction)
    actor, payload = load_policy(c["policy"], c.get("representation"))
    rep = payload["representation"]
    if c.get("resume", True) and done.is_file() and (out / CHECKPOINT).is_file():
        summary = json.loads(done.read_text())  # finished before with these settings: nothing to redo
        if summary.get("settings") == d and summary.get("policy") == str(Path(str(c["policy"])).resolve()) \
                and summary.get("representation") == rep:
            return summary
    torch.manual_seed(int(d["seed"]))
    model = load_frozen(rep)
    check_representation(payload, model, str(c["policy"]), rep)  # distil only on the policy's own weights
    if "compensated" in inputs or (d["rounds"] and any(CONDITIONS[x][0] == "compensated" for x in conditions)):
        check_thresholds(model, rep)
    data_dir, fractions, split_seed = data_settings(model, c.get("data_dir"))
    t0 = time.perf_counter()
    # the checkpoint path too: a refit shares the weights' identity but not the thresholds or correction
    key = {"representation_id": payload["representation_id"], "representation": rep, "data_dir": str(data_dir),
           "inputs": sorted(inputs),
           "stride": int(d["stride"]), "seed": int(d["seed"])}
    if d.get("states"):  # the encoded states of an earlier distillation (encoding is most of the time)
        train, val = _reuse_states(Path(str(d["states"])), key)
    else:
        kw = {"batch": int(d["encode_batch"]), "bad_data": d["bad_data"], "stride": int(d["stride"])}
        train = distill_states(model, data_dir, "train", fractions, split_seed, inputs, seed=int(d["seed"]), **kw)
        val = distill_states(model, data_dir, "val", fractions, split_seed, inputs, seed=int(d["seed"]) + 1, **kw)
    out.mkdir(parents=True, exist_ok=True)
    torch.save({"key": key, "train": train, "val": val}, out / STATES)
    encode_s = time.perf_counter() - t0

    net = actor.module[0].module
    teacher = copy.deepcopy(net).eval()  # f₀: the original actor, the label of every state
    with torch.no_grad():
        target_train = _mean_action(teacher, train["z"])
        target_val = _mean_action(teacher, val["z"])
    before = action_change(actor, val, target_val)
    if d.get("init"):
        _start_from(actor, Path(str(d["init"])), str(Path(str(c["policy"])).resolve()))
    keys = [k for k in train if k != "z"]
    offline = (torch.stack([train[k] for k in keys], dim=1), train["z"], target_train)  # (N,K,128), (N,128), (N,3)
    opt = torch.optim.Adam(net.parameters(), lr=float(d["lr"]))
    fit = {"batch": int(d["batch"]), "keep": float(d["keep_weight"]), "visited_weight": float(d["visited_weight"])}
    rounds, visited_in, visited_target, measured = [], [], [], []
    if d.get("init") and (Path(str(d["init"])) / VISITED).is_file():  # go on with the earlier rounds' states
        earlier = _load_visited(Path(str(d["init"])) / VISITED)
        visited_in.append(earlier["inputs"])
        visited_target.append(earlier["targets"])
    curve = _fine_tune(net, opt, int(d["steps"]), offline,
                       (torch.cat(visited_in), torch.cat(visited_target)) if visited_in else None, **fit)
    if d["rounds"]:
        pool = EnvPool()
        try:
            # round r rolls out the actor after r fine-tunings; with keep_best one more roll-out
            # measures the last one (no fine-tuning after it)
            for r in range(int(d["rounds"]) + int(bool(d["keep_best"]))):
                t_round = time.perf_counter()
                actor.eval()
                seeds = [int(d["round_seed"]) + 1000 * r + i for i in range(int(d["round_trials"]))]
                success = {}
                for cond in conditions:
                    pairs: list = []
                    trials = rollout_condition(model, actor, payload, cond, seeds, int(d["round_batch"]), pool,
                                               visited=pairs)
                    success[cond] = summarize_trials(trials)["success_rate"]
                    with torch.no_grad():
                        visited_target.append(_mean_action(teacher, torch.cat([b for _, b in pairs])))
                    visited_in.append(torch.cat([a for a, _ in pairs]))
                measured.append((float(np.mean(list(success.values()))), r, copy.deepcopy(actor.state_dict())))
                row = {"round": r, "seeds": [seeds[0], seeds[-1]], "success": success,
                       "rollout_s": round(time.perf_counter() - t_round, 1)}
                if r < int(d["rounds"]):
                    visited = (torch.cat(visited_in), torch.cat(visited_target))
                    t_fit = time.perf_counter()
                    curve += [{"round": r, **x} for x in _fine_tune(net, opt, int(d["round_steps"]), offline, visited, **fit)]
                    row.update(visited_states=len(visited[0]), fine_tune_s=round(time.perf_counter() - t_fit, 1),
                               action_change_val=action_change(actor.eval(), val, target_val))
                rounds.append(row)
                print(json.dumps(row), flush=True)
        finally:
            pool.close()
        torch.save({"inputs": torch.cat(visited_in), "targets": torch.cat(visited_target)}, out / VISITED)
        if d["keep_best"]:  # the actor with the highest mean success over the round conditions (ties: the later)
            best = max(measured, key=lambda m: (m[0], m[1]))
            actor.load_state_dict(best[2])
            rounds.append({"kept": best[1], "mean_success": round(best[0], 4)})
    actor.eval()
    after = action_change(actor, val, target_val)

    new = {k: payload[k] for k in ("config", "representation", "representation_id", "state")}
    new["actor"] = actor.state_dict()
    new["distilled_from"] = str(Path(str(c["policy"])).resolve())
    new["distill"] = d
    _save(out / CHECKPOINT, new)
    summary = {"policy": new["distilled_from"], "policy_checkpoint": str(policy_checkpoint(c["policy"]).resolve()),
               "representation": rep, "settings": d, "train_states": len(target_train),
               "val_states": len(target_val), "encode_s": round(encode_s, 1),
               "train_s": round(time.perf_counter() - t0 - encode_s, 1),
               "action_change_val": {"before": before, "after": after}, "rounds": rounds, "curve": curve}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _run(cfg) -> None:
    s = distill(cfg)
    print(json.dumps({"out": str(cfg.out_dir), "action_change_val": s["action_change_val"]}, indent=1))


def main() -> None:
    run_hydra("rl_distill", _run)


if __name__ == "__main__":
    main()
