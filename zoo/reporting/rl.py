"""The report's RL sections: Table I (success rates under corrupted sensors, merged over the
``rl_evaluate/<policy>`` records: mean ± std over representation seeds × policy seeds, beside the
paper's) and the SAC learning curves; the per-policy records the other sections read
(:func:`policy_results`, :func:`table_i_rows`, :func:`success_means`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from zoo.paper import PAPER_TABLE_I, TABLE_I_CONDITIONS
from zoo.reporting.common import (
    SUCCESS_MARGIN,
    display_name,
    figure_lines,
    fmt,
    mean_std,
    representation_labels,
    variant_suffix,
)
from zoo.rl.evaluate import DIAGNOSTIC_CONDITIONS, HEADERS

__all__ = ["curves_section", "policy_results", "success_means", "table_i_rows", "table_i_section"]


def policy_results(rep, recs) -> list[dict]:
    """One entry per evaluated policy, from the ``rl_evaluate/<policy>`` records (or an old single
    ``rl_evaluate`` record): {policy, label, variant, row: (base label, variant), rows: [Table I rows]}."""
    out = []
    for q in rep.table_policies:
        rec = recs.get(f"rl_evaluate/{q.name}")
        if rec:
            out.append({"policy": q.name, "label": q.label, "variant": q.variant, "representation": q.representation,
                        "row": (rep.label(q.label).base, q.variant), "rows": rec["result"]["rows"],
                        "out": rec["result"].get("out")})
    legacy = rep.record("rl_evaluate") if not out else None
    if legacy:  # a reproduction from before per-policy evaluation stages
        labels = representation_labels(rep)
        by_policy: dict[str, list] = {}
        for r in legacy["result"]["rows"]:
            by_policy.setdefault(r["policy"], []).append(r)
        for policy, rows in by_policy.items():
            lab = labels.get(str(Path(rows[0]["representation"]).resolve()), rows[0]["model"])
            base = rep.label(lab).base if lab in rep.labels else lab
            out.append({"policy": Path(policy).name, "label": lab, "variant": "", "row": (base, ""), "rows": rows,
                        "out": str(Path(legacy["result"]["out"]) / Path(policy).name)})
    return out


def _row_name(rep, row: tuple[str, str]) -> str:
    base, variant = row
    return (display_name(rep, base) if base in rep.labels else base) + variant_suffix(rep, variant)


def table_i_rows(rep, recs) -> dict[tuple[str, str], dict]:
    """Table I rows: (base label, variant) → {conds: {condition: [success % per policy]}, policies, trials}."""
    rows: dict[tuple[str, str], dict] = {}
    for p in policy_results(rep, recs):
        row = rows.setdefault(p["row"], {"conds": {}, "policies": [], "trials": set()})
        row["policies"].append(p["policy"])
        for r in p["rows"]:
            row["conds"].setdefault(r["condition"], []).append(100.0 * r["success_rate"])
            row["trials"].add(int(r["trials"]))
    return rows


def table_i_section(rep, recs, diffs) -> list[str]:
    lines = ["## Table I — success rate (%) under corrupted sensors", ""]
    results = policy_results(rep, recs)
    if not results:
        return lines + ["Not run yet.", ""]
    table = table_i_rows(rep, recs)
    measured = {r["condition"] for p in results for r in p["rows"]}
    conds = list(TABLE_I_CONDITIONS) + [c for c in DIAGNOSTIC_CONDITIONS if c in measured]
    trials = sorted({t for row in table.values() for t in row["trials"]})
    pending = [q.name for q in rep.table_policies if not recs.get(f"rl_evaluate/{q.name}")]
    lines += ["Ours: mean ± std over the row's *n* policies (representation seeds × SAC seeds), "
              f"{' / '.join(map(str, trials))} trials per policy and condition; *paper*: 3 seeds × 50 trials. "
              "A corruption kind is drawn at every step. Comp.: detect → reject → correct at every step; Not Comp.: "
              "the corrupted input straight through, no detection. † beyond the paper.", "",
              "| model | n | " + " | ".join(HEADERS[c] for c in conds) + " |", "|---|---:|" + "---:|" * len(conds)]
    bracketed = False
    for key, row in table.items():
        per = row["conds"]
        base, variant = key
        model_row = PAPER_TABLE_I.get(rep.paper_model(base) if base in rep.labels else None) or {}
        # a condition the paper marks n/a for this model (CCM No Force never senses force): measured
        # (the corruption cannot reach its z), shown in brackets so it is not read as the paper's column
        na = {c for c in conds if c in model_row and model_row[c] is None}
        bracketed |= any(per.get(c) for c in na)
        lines.append(f"| {_row_name(rep, key)} | {len(row['policies'])} | " + " | ".join(
            f"({mean_std(per[c])})" if c in na and per.get(c) else mean_std(per.get(c, [])) for c in conds) + " |")
        paper = model_row if not variant else None
        if paper:
            lines.append(f"| *paper {display_name(rep, base)}* | *3* | " + " | ".join(
                "n/a" if paper.get(c) is None else f"*{paper[c]}*" for c in conds) + " |")
            for c in conds:
                if paper.get(c) is not None and per.get(c) and abs(np.mean(per[c]) - paper[c]) > SUCCESS_MARGIN:
                    d = np.mean(per[c]) - paper[c]
                    diffs.append(f"Table I, {display_name(rep, base)}, {HEADERS[c]}: ours {np.mean(per[c]):.1f}% vs paper "
                                 f"{paper[c]}% ({'higher' if d > 0 else 'lower'} by {abs(d):.1f} points).")
    if bracketed:
        lines += ["", "(In brackets: a condition the paper marks n/a for that model, because the model never senses "
                  "that modality; the corruption cannot reach its latent.)"]
    rows = [r for p in results for r in p["rows"]]
    unstable = sum(r["unstable"] for r in rows)
    rej = {c: np.mean(v) for c in conds if (v := [r["rejected_share"] for r in rows if r["condition"] == c])}
    lines += ["", f"Policies evaluated: {len(results)} of {len(rep.table_policies)}"
              + (f" (not yet: {', '.join(pending)})" if pending else "") + ". "
              f"Simulator instabilities during evaluation (counted as failures): {unstable}. "
              "Share of steps on which detection rejected a modality (all policies): "
              + ", ".join(f"{HEADERS[c]} {100 * v:.0f}%" for c, v in rej.items()) + ".",
              "", "<details><summary>Per policy</summary>", "",
              "| policy | representation | " + " | ".join(HEADERS[c] for c in conds) + " |",
              "|---|---|" + "---:|" * len(conds)]
    for p in results:
        rate = {r["condition"]: 100.0 * r["success_rate"] for r in p["rows"]}
        lines.append(f"| {p['policy']} | {display_name(rep, p['label']) if p['label'] in rep.labels else p['label']} | "
                     + " | ".join(fmt(rate.get(c), 1) for c in conds) + " |")
    lines += ["", "</details>", ""]
    if results[0].get("out"):
        lines += [f"Files: `{Path(results[0]['out']).parent}/<policy>/success.md|csv|png`.", ""]
    return lines


def curves_section(rep, recs, out: Path) -> list[str]:
    lines = ["## RL learning curves", ""]
    runs = {n.removeprefix("rl/"): r["result"] for n, r in recs.items() if n.startswith("rl/") and r}
    if not runs:
        return lines + ["Not run yet.", ""]
    lines += ["Deterministic evaluation episodes during training (success rate vs environment frames). "
              "The paper shows its curves only as a figure (750k steps of pure SAC); no numbers to set beside.", "",
              "Each point is only as many episodes as `rl.eval_episodes`; the success rates of the final "
              "policies over more trials are in Table I (and, for pure SAC, the last column here). "
              "Evaluation episodes are validation seeds (`rl.val_seed`), never Table I's. With `rl.keep_best` "
              "the policy evaluated is the one of the *kept* point (beyond the paper: selection on these "
              "validation episodes); without, the last.", "",
              "| policy | algorithm | demos | frames | updates | wall | curve (frames: eval success) | kept | normal success (trials) |",
              "|---|---|---:|---:|---:|---:|---|---|---:|"]
    for name, s in runs.items():
        curve = s.get("curve") or []
        pts = ", ".join(f"{c['frames']}: {c['success_rate']:.2f}" for c in curve)
        algo = "pure SAC" if not s.get("demos") else "demo-seeded SAC"
        normal = s.get("normal")
        normal = f"{100 * normal['success_rate']:.0f}% ({normal['trials']})" if normal else "Table I"
        best = s.get("best")
        kept = f"best: {best['frames']} ({best['success_rate']:.2f})" if best else "last"
        lines.append(f"| {name} | {algo} | {s.get('demos', 0)} | {s['frames']} | {s['updates']} | "
                     f"{s['wall_s'] / 60:.1f} min | {pts} | {kept} | {normal} |")
    def draw(ax):
        for name, s in runs.items():
            curve = s.get("curve") or []
            ax.plot([c["frames"] for c in curve], [100 * c["success_rate"] for c in curve], marker="o", label=name)
        ax.set_xlabel("environment frames")
        ax.set_ylabel("eval success (%)")
        ax.set_ylim(-2, 102)
        ax.legend(fontsize=8)

    return lines + figure_lines(out / "learning_curves.png", "learning curves", (6, 3.5), draw) + [""]


def success_means(rep, recs) -> dict[str, dict[str, float]]:
    """Mean success (%) per condition of each Table I row without a variant, by base label."""
    return {key[0]: {c: float(np.mean(v)) for c, v in row["conds"].items()}
            for key, row in table_i_rows(rep, recs).items() if not key[1]}
