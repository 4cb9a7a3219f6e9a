"""``REPORT.md`` of a :mod:`zoo.reproduce` run: ours beside the paper's tables, from the stage records.

Written from ``OUT/stages/*.json`` only, so it can be regenerated at any time (stages not run yet
show as missing). Sections: setup (profile, machine, versions, wall time per stage), Table I
(success rates), Table II (AUROC), Fig. 3(b) (latent distances, log scale), the RL learning
curves, the fusion comparison (PoE vs concat), the generalisation of detection to corruption
kinds held out of threshold fitting and the label-free threshold mode, the linear probe, and a
list of every place where ours differ from the paper by more than a set margin.
"""

from __future__ import annotations

import math
from pathlib import Path

from zoo.datamodules.contract import DROPPABLE

#: AUROC gap (absolute) and success-rate gap (points) above which a difference is listed.
AUROC_MARGIN = 0.05
SUCCESS_MARGIN = 10.0
MOD_NAMES = {"depth": "depth", "rgb": "image", "force": "force"}


def _fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.{digits}f}"


def _name(label: str) -> str:
    from zoo.evaluate import PAPER_NAMES

    model, _, fusion = label.partition("-")
    return PAPER_NAMES.get(model, model) + (f" ({fusion})" if fusion else "")


def _figure(path: Path, alt: str, size: tuple[float, float], draw) -> list[str]:
    """Save ``draw(ax)`` as ``path`` (PNG); the markdown lines that show it, or say why it is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=size)
        try:
            draw(ax)
            fig.tight_layout()
            fig.savefig(path, dpi=120)
        finally:
            plt.close(fig)
        return ["", f"![{alt}]({path.name})"]
    except Exception as err:  # noqa: BLE001
        return ["", f"(figure not written: {err})"]


def _representation_labels(rep) -> dict[str, str]:
    """Resolved representation checkpoint path (as SAC runs record it) → reproduce label."""
    return {str((rep.model_dir(lab) / "checkpoints" / "last.ckpt").resolve()): lab for lab in rep.rl_models}


def _by_label(rep, models: dict) -> dict[str, dict]:
    """Evaluation results keyed by reproduce label (via each result's run directory)."""
    runs = {str(rep.model_dir(lab)): lab for lab in rep.labels}
    return {runs[r["run"]]: r for r in models.values() if r.get("run") in runs}


def write_report(rep) -> Path:
    """Write ``rep.out/REPORT.md`` (and its figures) for a :class:`zoo.reproduce.Reproduction`."""
    out = rep.out
    recs = {s.name: rep.record(s.name) for s in rep.stages}
    lines: list[str] = [f"# Reproduction report — profile `{rep.profile.name}`", ""]
    diffs: list[str] = []
    lines += _setup(rep, recs)
    lines += _table_i(rep, recs, diffs)
    lines += _curves(rep, recs, out)
    lines += _table_ii(rep, recs, diffs)
    lines += _latent(rep, recs, out)
    lines += _fusion(rep, recs)
    lines += _generalisation(rep, recs)
    lines += _probe(rep, recs)
    lines += ["## Where ours differ from the paper", ""]
    lines += [f"- {d}" for d in diffs] or ["- (no stage results yet)"]
    lines += ["", f"Listed: AUROC gaps > {AUROC_MARGIN}, success-rate gaps > {SUCCESS_MARGIN:.0f} points. "
              "Nothing here was tuned to match the paper.", ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path


def _setup(rep, recs) -> list[str]:
    from omegaconf import OmegaConf

    from zoo.reproduce import machine, versions

    done = [r for r in recs.values() if r]
    total = sum(r["wall_s"] for r in done)
    p = rep.profile
    lines = ["## Setup", "",
             f"- Profile `{p.name}` (`configs/profile/{p.name}.yaml`); output `{rep.out}`.",
             f"- Machine: {machine()}.",
             "- Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()) + ".",
             f"- Representation fits: `{' '.join(p.fit_overrides)}`, seed {p.seed}; models: "
             + ", ".join(_name(lab) for lab in rep.labels) + ".",
             f"- RL: `{' '.join(p.rl.overrides)}`, seeds {list(rep.seeds)}, representations: "
             + (", ".join(_name(lab) for lab in rep.rl_models) or "none")
             + f"; {p.rl.eval_trials} evaluation trials per policy and condition.",
             f"- Stages finished: {len(done)} of {len(recs)}; their wall time adds up to "
             f"**{total / 60:.1f} min** (per stage below; a resumed run adds the stages of each invocation)."]
    data = recs.get("data")
    if data:
        res = data["result"]
        env = res.get("env_config", {})
        lines.append(f"- Dataset `{rep.data_dir}`: {res['text']}. Episode splits {res['split_episodes']}, "
                     f"samples {res['split_samples']}. Hole randomisation ±{1000 * float(env.get('hole_range', 0)):.0f} mm, "
                     f"start ±{1000 * float(env.get('start_lateral_range', 0)):.0f} mm lateral.")
    lines += ["", "<details><summary>Wall time per stage</summary>", "", "| stage | started (UTC) | wall |",
              "|---|---|---:|"]
    lines += [f"| {n} | {r['started']} | {r['wall_s'] / 60:.1f} min |" if r else f"| {n} | not run | – |"
              for n, r in recs.items()]
    lines += ["", "</details>", "", "Profile:", "", "```yaml", OmegaConf.to_yaml(p).rstrip(), "```", ""]
    return lines


def _table_i(rep, recs, diffs) -> list[str]:
    import numpy as np

    from zoo.rl.evaluate import CONDITIONS, HEADERS, PAPER_TABLE_I

    lines = ["## Table I — success rate (%) under corrupted sensors", ""]
    rec = recs.get("rl_evaluate")
    if not rec:
        return lines + ["Not run yet.", ""]
    rows = rec["result"]["rows"]
    by_rep = _success_by_label(rep, rows)
    conds = list(CONDITIONS)
    lines += ["Ours: mean ± std over seeds, " + f"{rows[0]['trials']} trials per policy and condition; "
              "*paper*: 3 seeds × 50 trials. A corruption kind is drawn at every step.", "",
              "| model | " + " | ".join(HEADERS[c] for c in conds) + " |", "|---|" + "---:|" * len(conds)]
    for lab, per in by_rep.items():
        cells = []
        for c in conds:
            v = per.get(c, [])
            cells.append("–" if not v else (f"{np.mean(v):.1f}" + (f" ± {np.std(v):.1f}" if len(v) > 1 else "")))
        lines.append(f"| {_name(lab)} | " + " | ".join(cells) + " |")
        paper = PAPER_TABLE_I.get(lab.partition("-")[0]) if "-" not in lab else None
        if paper:
            lines.append(f"| *paper {_name(lab)}* | " + " | ".join("n/a" if paper[c] is None else f"*{paper[c]}*"
                                                                  for c in conds) + " |")
            for c in conds:
                if paper[c] is not None and per.get(c) and abs(np.mean(per[c]) - paper[c]) > SUCCESS_MARGIN:
                    d = np.mean(per[c]) - paper[c]
                    diffs.append(f"Table I, {_name(lab)}, {HEADERS[c]}: ours {np.mean(per[c]):.1f}% vs paper "
                                 f"{paper[c]}% ({'higher' if d > 0 else 'lower'} by {abs(d):.1f} points).")
    unstable = sum(r["unstable"] for r in rows)
    rej = {c: np.mean([r["rejected_share"] for r in rows if r["condition"] == c]) for c in conds}
    lines += ["", f"Simulator instabilities during evaluation (counted as failures): {unstable}. "
              "Share of steps on which detection rejected a modality (all policies): "
              + ", ".join(f"{HEADERS[c]} {100 * v:.0f}%" for c, v in rej.items()) + ".",
              f"Files: `{rec['result']['out']}/success.md|csv|png`.", ""]
    return lines


def _curves(rep, recs, out: Path) -> list[str]:
    lines = ["## RL learning curves", ""]
    runs = {n.removeprefix("rl/"): r["result"] for n, r in recs.items() if n.startswith("rl/") and r}
    if not runs:
        return lines + ["Not run yet.", ""]
    lines += ["Deterministic evaluation episodes during training (success rate vs environment frames). "
              "The paper shows its curves only as a figure (750k steps of pure SAC); no numbers to set beside.", "",
              "Each point is only as many episodes as `rl.eval_episodes`; the success rates of the final "
              "policies over more trials are in Table I (and, for pure SAC, the last column here).", "",
              "| policy | algorithm | demos | frames | updates | wall | curve (frames: eval success) | normal success (trials) |",
              "|---|---|---:|---:|---:|---:|---|---:|"]
    for name, s in runs.items():
        curve = s.get("curve") or []
        pts = ", ".join(f"{c['frames']}: {c['success_rate']:.2f}" for c in curve)
        algo = "pure SAC" if not s.get("demos") else "demo-seeded SAC"
        normal = s.get("normal")
        normal = f"{100 * normal['success_rate']:.0f}% ({normal['trials']})" if normal else "Table I"
        lines.append(f"| {name} | {algo} | {s.get('demos', 0)} | {s['frames']} | {s['updates']} | "
                     f"{s['wall_s'] / 60:.1f} min | {pts} | {normal} |")
    def draw(ax):
        for name, s in runs.items():
            curve = s.get("curve") or []
            ax.plot([c["frames"] for c in curve], [100 * c["success_rate"] for c in curve], marker="o", label=name)
        ax.set_xlabel("environment frames")
        ax.set_ylabel("eval success (%)")
        ax.set_ylim(-2, 102)
        ax.legend(fontsize=8)

    return lines + _figure(out / "learning_curves.png", "learning curves", (6, 3.5), draw) + [""]


def _table_ii(rep, recs, diffs) -> list[str]:
    from zoo.evaluate import PAPER_TABLE_II

    lines = ["## Table II — corrupted-sensor detection AUROC (test split)", ""]
    rec = recs.get("evaluate")
    if not rec:
        return lines + ["Not run yet.", ""]
    res = _by_label(rep, rec["result"]["models"])
    mods = ("depth", "rgb", "force")
    lines += ["| model | " + " | ".join(f"{MOD_NAMES[m]} ours | {MOD_NAMES[m]} paper" for m in mods) + " |",
              "|---|" + "---:|---:|" * len(mods)]
    for lab, r in res.items():
        paper = PAPER_TABLE_II.get(lab) or {}
        cells = []
        for m in mods:
            ours = r["auroc"].get(m)
            cells += [_fmt(ours), "n/a" if paper.get(m) is None else f"*{paper[m]:.2f}*" if paper else "–"]
            if paper.get(m) is not None and ours is not None and abs(ours - paper[m]) > AUROC_MARGIN:
                d = ours - paper[m]
                diffs.append(f"Table II, {_name(lab)}, {MOD_NAMES[m]}: AUROC {ours:.3f} vs paper {paper[m]:.2f} "
                             f"({'higher' if d > 0 else 'lower'} by {abs(d):.3f}).")
        lines.append(f"| {_name(lab)} | " + " | ".join(cells) + " |")
    n = next(iter(res.values()))["samples"] if res else 0
    lines += ["", f"{n} clean test samples per model, each also corrupted once per corruption kind; SS CCM detects "
              "with its Recon CCM (same scores). The paper has no SS CCM row.",
              "", "Per corruption kind (AUROC):", "",
              "| model | " + " | ".join(f"{m} {k}" for m in mods for k in _kinds(res, m)) + " |",
              "|---|" + "---:|" * sum(len(_kinds(res, m)) for m in mods)]
    for lab, r in res.items():
        lines.append(f"| {_name(lab)} | " + " | ".join(_fmt(r["auroc_kind"].get(m, {}).get(k)) for m in mods
                                                    for k in _kinds(res, m)) + " |")
    lines += ["", "Detection with the fitted thresholds (right modality rejected / clean samples with any rejection):",
              "", "| model | " + " | ".join(f"{MOD_NAMES[m]} accuracy" for m in mods) + " | false rejection |",
              "|---|" + "---:|" * (len(mods) + 1)]
    for lab, r in res.items():
        lines.append(f"| {_name(lab)} | " + " | ".join(_fmt(r["accuracy"].get(m)) for m in mods)
                     + f" | {_fmt(r['false_rejection'])} |")
    return lines + ["", f"Files: `{rec['result']['out']}/evaluation.md|csv`, `roc_<modality>.png`.", ""]


def _kinds(res: dict, m: str) -> list[str]:
    for r in res.values():
        if m in r.get("auroc_kind", {}):
            return list(r["auroc_kind"][m])
    return []


def _latent(rep, recs, out: Path) -> list[str]:
    lines = ["## Fig. 3(b) — latent distance ‖z − z′‖₂ (test split, log scale)", ""]
    rec = recs.get("evaluate")
    if not rec:
        return lines + ["Not run yet.", ""]
    res = _by_label(rep, rec["result"]["models"])
    lines += ["Mean per-sample L2 distance between z (every modality) and z′ (the named modality dropped). "
              "The paper gives this only as a log-scale bar chart: CCM lowest, CCM No Dist and MFM "
              "relatively high. No numbers to set beside.", "",
              "| model | " + " | ".join(f"drop {MOD_NAMES[m]}" for m in DROPPABLE) + " |",
              "|---|" + "---:|" * len(DROPPABLE)]
    for lab, r in res.items():
        lines.append(f"| {_name(lab)} | " + " | ".join(_fmt(r["latent_mean"].get(m)) for m in DROPPABLE) + " |")
    def draw(ax):
        import numpy as np

        width = 0.8 / max(len(res), 1)
        xs = np.arange(len(DROPPABLE))
        for i, (lab, r) in enumerate(res.items()):
            vals = [r["latent_mean"].get(m, float("nan")) for m in DROPPABLE]
            ax.bar(xs + i * width, vals, width, label=_name(lab))
        ax.set_yscale("log")
        ax.set_xticks(xs + width * (len(res) - 1) / 2, [f"drop {MOD_NAMES[m]}" for m in DROPPABLE])
        ax.set_ylabel("mean ‖z − z′‖₂")
        ax.legend(fontsize=7, ncol=2)

    return lines + _figure(out / "latent_distance.png", "latent distances", (7, 3.5), draw) + [""]


def _fusion(rep, recs) -> list[str]:
    lines = ["## Fusion: PoE vs concat (not in the paper)", ""]
    rec = recs.get("evaluate")
    if not rec or "ccm-concat" not in rep.labels:
        return lines + ["Not run (profile.fusion_comparison is off, or the evaluation has not run).", ""]
    res = _by_label(rep, rec["result"]["models"])
    mods = ("depth", "rgb", "force")
    lines += ["The same CCM objective, data and budget; only the fusion module differs. Concat zeroes a "
              "dropped expert and appends a presence vector; PoE multiplies the remaining Gaussians.", "",
              "| fusion | parameters | " + " | ".join(f"AUROC {MOD_NAMES[m]}" for m in mods) + " | "
              + " | ".join(f"‖z−z′‖ drop {MOD_NAMES[m]}" for m in DROPPABLE) + " |" + " Normal | Image Comp. | Depth Comp. | Force Comp. |",
              "|---|---:|" + "---:|" * (len(mods) + len(DROPPABLE) + 4)]
    table = _success_means(rep, recs)
    for lab in ("ccm", "ccm-concat"):
        if lab not in res:
            continue
        r = res[lab]
        fit = recs.get(f"fit/{lab}")
        params = f"{fit['result']['metrics'].get('parameters', float('nan')) / 1e6:.2f} M" if fit else "–"
        succ = table.get(lab, {})
        lines.append(f"| {'PoE' if lab == 'ccm' else 'concat'} | {params} | "
                     + " | ".join(_fmt(r["auroc"].get(m)) for m in mods) + " | "
                     + " | ".join(_fmt(r["latent_mean"].get(m)) for m in DROPPABLE) + " | "
                     + " | ".join(_fmt(succ.get(c), 1) for c in ("normal", "rgb_comp", "depth_comp", "force_comp"))
                     + " |")
    return lines + ["", "Success rates (%) as in Table I; – where the profile trains no policy for it.", ""]


def _success_by_label(rep, rows: list[dict]) -> dict[str, dict[str, list[float]]]:
    """Success rates (%) of the Table I rows by reproduce label and condition, one per policy (seed);
    a representation outside the profile keeps its model name."""
    labels = _representation_labels(rep)
    per: dict[str, dict[str, list[float]]] = {}
    for r in rows:
        lab = labels.get(str(Path(r["representation"]).resolve()), r["model"])
        per.setdefault(lab, {}).setdefault(r["condition"], []).append(100.0 * r["success_rate"])
    return per


def _success_means(rep, recs) -> dict[str, dict[str, float]]:
    import numpy as np

    rec = recs.get("rl_evaluate")
    if not rec:
        return {}
    per = _success_by_label(rep, rec["result"]["rows"])
    return {lab: {c: float(np.mean(v)) for c, v in d.items()} for lab, d in per.items()}


def _generalisation(rep, recs) -> list[str]:
    lines = ["## Detection on corruption kinds held out of threshold fitting (not in the paper)", ""]
    rec = recs.get("generalisation")
    if not rec:
        return lines + ["Not run yet.", ""]
    held_in = rec["result"]["held_in"]
    models = rec["result"]["models"]
    first = next(iter(models.values()))
    kinds = [(m, k) for m in ("depth", "rgb", "force") for k in first["accuracy_kind"].get(m, {})]
    g = rep.profile.generalisation
    lines += [f"{_name(str(g.model))}'s thresholds fitted three ways on the validation split, evaluated on the "
              "test split per corruption kind: ROC (Youden J) on every kind (the default), ROC on the "
              "held-in kinds only, and label-free (the "
              f"{g.quantile} quantile of clean errors; no corruption seen). Held-in kinds: "
              + "; ".join(f"{m}: {', '.join(ks)}" for m, ks in held_in.items())
              + ". Cells: fraction of corrupted samples whose corrupted modality is rejected; "
              "**bold** = held out of the held-in fit. AUROC does not depend on thresholds "
              "(see Table II per kind).", "",
              "| thresholds | " + " | ".join(("**" + f"{m} {k}" + "**") if k not in held_in.get(m, []) else f"{m} {k}"
                                          for m, k in kinds) + " | false rejection |",
              "|---|" + "---:|" * (len(kinds) + 1)]
    for name, r in models.items():
        lines.append(f"| {name} | " + " | ".join(_fmt(r["accuracy_kind"][m][k]) for m, k in kinds)
                     + f" | {_fmt(r['false_rejection'])} |")
    return lines + [""]


def _probe(rep, recs) -> list[str]:
    from zoo.rl.probe import probe_table

    lines = ["## Linear probe: does z carry the peg-to-hole offset? (test split)", ""]
    probes = {n.removeprefix("probe/"): r["result"] for n, r in recs.items() if n.startswith("probe/") and r}
    if not probes:
        return lines + ["Not run yet.", ""]
    lines += ["Ridge regression from the frozen latent to the peg-to-hole offset, fitted on the training "
              "split. Insertion needs the peg within ~1 mm of the hole axis (1 mm clearance); the "
              "success test allows 4 mm once the peg is 2.5 cm deep.", ""]
    for lab, res in probes.items():
        lines += [f"**{_name(lab)}**", "", probe_table(res), ""]
    return lines
