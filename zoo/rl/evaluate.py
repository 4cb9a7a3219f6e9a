"""``python -m zoo.rl.evaluate policies=[OUT,…] rl.eval_trials=N hydra.run.dir=E``: Table I.

For every trained policy (a ``zoo.rl.train`` run directory) and every condition — Normal, and the
image / depth / force corrupted at every step (a kind drawn per step, :mod:`zoo.corruptions`), each
Compensated (detect → reject → correct) and Not Compensated (fed straight through) — the success
rate over N deterministic trials. Trial i of every condition uses task seed ``rl.eval_seed + i``
(same start pose and hole position in every condition). Writes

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
from pathlib import Path

import numpy as np
import torch

from zoo.errors import ConfigError

#: condition name → (mode, corrupted modality)
CONDITIONS: dict[str, tuple[str, str | None]] = {
    "normal": ("normal", None),
    "rgb_comp": ("compensated", "rgb"),
    "rgb_uncomp": ("uncompensated", "rgb"),
    "depth_comp": ("compensated", "depth"),
    "depth_uncomp": ("uncompensated", "depth"),
    "force_comp": ("compensated", "force"),
    "force_uncomp": ("uncompensated", "force"),
}
HEADERS = {"normal": "Normal", "rgb_comp": "Image Comp.", "rgb_uncomp": "Image Not Comp.",
           "depth_comp": "Depth Comp.", "depth_uncomp": "Depth Not Comp.",
           "force_comp": "Force Comp.", "force_uncomp": "Force Not Comp."}
#: Lee et al. ICRA 2021, Table I (success %, 50 trials × 3 seeds per model; None: n/a).
PAPER_TABLE_I: dict[str, dict[str, float | None]] = {
    name: dict(zip(CONDITIONS, row, strict=True)) for name, row in {
        "ccm": (96.7, 80.7, 29.3, 82.0, 0.7, 78.0, 81.3),
        "mfm": (100.0, 8.7, 50.0, 0.7, 0.7, 57.3, 18.7),
        "recon_ccm": (81.3, 71.3, 69.3, 67.3, 2.0, 69.3, 72.0),
        "ss_ccm": (43.3, 40.7, 6.0, 4.7, 2.0, 38.7, 30.0),
        "ccm_no_dist": (99.3, 0.7, 28.0, 3.3, 0.0, 30.0, 22.0),
        "ccm_no_force": (96.7, 78.7, 5.3, 44.7, 14.0, None, None),
    }.items()}
PAPER_CCM = PAPER_TABLE_I["ccm"]  # the bar chart's reference


def load_policy(run_dir):
    """(actor, payload) from a ``zoo.rl.train`` run directory (or its ``last.pt``)."""
    from zoo.rl.train import CHECKPOINT, build_agent

    p = Path(str(run_dir))
    path = p if p.is_file() else p / CHECKPOINT
    if not path.is_file():
        raise ConfigError(f"policy {run_dir}: no {CHECKPOINT} (train it with python -m zoo.rl.train)")
    payload = torch.load(path, map_location="cpu", weights_only=False)
    actor, *_ = build_agent(payload["config"]["rl"])
    actor.load_state_dict(payload["actor"])
    return actor.eval(), payload


def evaluate(cfg) -> list[dict]:
    from tqdm.auto import tqdm

    from zoo.rl.env import make_zoo_env
    from zoo.rl.train import _plain, evaluate_policy
    from zoo.rl.transforms import check_thresholds, load_frozen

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
    loaded = [(str(p), *load_policy(p)) for p in policies]
    models = {}
    for _, _, payload in loaded:  # every representation once; thresholds checked before any rollout
        rep = payload["representation"]
        if rep not in models:
            models[rep] = load_frozen(rep)
            if any(CONDITIONS[x][0] == "compensated" for x in conditions):
                check_thresholds(models[rep], rep)
    rows = []
    out = Path(c["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(loaded) * len(conditions) * trials, desc="evaluation episodes", disable=not c["progress"],
               dynamic_ncols=True)
    for path, actor, payload in loaded:
        rep = payload["representation"]
        model = models[rep]
        env_kwargs = dict(payload["config"]["rl"]["env"])
        horizon = int(env_kwargs.get("horizon", 200))
        for cond in conditions:
            mode, corrupt = CONDITIONS[cond]
            bar.set_description(f"{Path(path).name} {cond}")
            env = make_zoo_env(model, env_kwargs, mode=mode, corrupt=corrupt, seed=int(rl["eval_seed"]))
            ev = evaluate_policy(env, actor, trials, int(rl["eval_seed"]), horizon, progress=bar)
            env.close()
            rows.append({"policy": path, "representation": rep, "model": model.model_name,
                         "seed": payload["config"].get("seed"), "condition": cond, "trials": ev["episodes"],
                         "successes": ev["successes"], "success_rate": ev["success_rate"],
                         "unstable": ev["unstable"], "rejected_share": round(ev["rejected_share"], 4),
                         "train_frames": payload["state"]["frames"]})
            _write(out, rows, conditions)
    bar.close()
    return rows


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
             "deterministic actions; a corruption kind drawn at every step.", "",
             "| representation | policies | " + " | ".join(HEADERS[x] for x in conditions) + " |",
             "|---|---:|" + "---:|" * len(conditions)]
    for key, per in groups.items():
        cells = []
        for x in conditions:
            v = per.get(x, [])
            cells.append("–" if not v else (f"{np.mean(v):.1f}" if len(v) == 1 else f"{np.mean(v):.1f} ± {np.std(v):.1f}"))
        lines.append(f"| {key} | {len(n_pol[key])} | " + " | ".join(cells) + " |")
    from zoo.evaluate import PAPER_NAMES

    for name in dict.fromkeys(r["model"] for r in rows):
        if name in PAPER_TABLE_I:
            cells = ["n/a" if PAPER_TABLE_I[name][x] is None else f"*{PAPER_TABLE_I[name][x]}*" for x in conditions]
            lines.append(f"| *paper {PAPER_NAMES.get(name, name)} (Lee et al. 2021)* | 3 | " + " | ".join(cells) + " |")
    unstable = sum(r["unstable"] for r in rows)
    lines += ["", f"Simulator instabilities (episodes truncated and counted as failures): {unstable}."]
    (out / "success.md").write_text("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(10, 4))
        series = list(groups.items()) + [("paper CCM", {x: [PAPER_CCM[x]] for x in conditions})]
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
    from zoo.cli import run_hydra

    run_hydra("rl_evaluate", _run)


if __name__ == "__main__":
    main()
