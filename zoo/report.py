"""``REPORT.md`` of a :mod:`zoo.reproduce` run: ours beside the paper's tables, from the stage records.

Written from ``OUT/stages/*.json`` only, so it can be regenerated at any time (stages not run yet
show as missing; an interrupted reproduction reports every policy evaluated so far). Sections:
setup (profile, machine, versions, what the profile cuts relative to the paper, its expected cost
against the time budget, wall time per stage), Table I (success rates, merged over the
``rl_evaluate/<policy>`` records: mean ± std over representation seeds × policy seeds), the RL
learning curves, Table II (AUROC with 95% episode-bootstrap intervals beside the paper's, per
modality detection accuracy and clean false rejections under the fitted thresholds, the detection
score and threshold mode, test samples / episodes and stride), Fig. 3(b) (latent distances, log
scale), the compensation fidelity (``zoo.fidelity``), the fusion comparison (PoE vs concat), the
generalisation of detection to corruption kinds held out of threshold fitting (the default
threshold mode as recorded, ROC on the held-in kinds, and the label-free quantile mode),
the linear probe, the offline predictors (fixed-probe error, mm-equivalent shift, policy action
change) beside Table I with their Spearman rank correlations, and a list of every place where ours
differ from the paper by more than a set margin. Rows beyond the paper (``extra_models``,
modality-dropout SAC) are marked †; they never replace a paper row.
"""

from __future__ import annotations

import math
from pathlib import Path

from zoo.datamodules.contract import DROPPABLE

#: AUROC gap (absolute) and success-rate gap (points) above which a difference is listed.
AUROC_MARGIN = 0.05
SUCCESS_MARGIN = 10.0
MOD_NAMES = {"depth": "depth", "rgb": "image", "force": "force"}
#: Table I's compensated condition and the fidelity condition of the same modality.
COMP = {"rgb": ("rgb_comp", "rgb Comp."), "depth": ("depth_comp", "depth Comp."), "force": ("force_comp", "force Comp.")}
#: Fewest points a rank correlation is computed from.
MIN_POINTS = 3


def _fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.{digits}f}"


def _name(rep, label: str) -> str:
    return rep.display_name(label)


def _mean_std(v: list[float], digits: int = 1) -> str:
    import numpy as np

    if not v:
        return "–"
    return f"{np.mean(v):.{digits}f}" + (f" ± {np.std(v):.{digits}f}" if len(v) > 1 else "")


def spearman(x, y) -> float | None:
    """Spearman's rank correlation of ``x`` and ``y`` (average ranks for ties); None when either is
    constant or there are fewer than :data:`MIN_POINTS` points."""
    import numpy as np

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    if len(x) < MIN_POINTS or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    try:
        from scipy.stats import spearmanr

        return float(spearmanr(x, y).statistic)
    except ImportError:
        def rank(a):
            order = a.argsort(kind="stable")
            r = np.empty(len(a))
            r[order] = np.arange(len(a), dtype=float)
            for v in np.unique(a):  # ties: the mean rank
                r[a == v] = r[a == v].mean()
            return r

        return float(np.corrcoef(rank(x), rank(y))[0, 1])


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
    return {str((rep.model_dir(lab) / "checkpoints" / "last.ckpt").resolve()): lab for lab in rep.labels}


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
    lines += _fidelity(rep, recs)
    lines += _fusion(rep, recs)
    lines += _generalisation(rep, recs)
    lines += _probe(rep, recs)
    lines += _predictors(rep, recs)
    lines += ["## Where ours differ from the paper", ""]
    lines += [f"- {d}" for d in diffs] or ["- (no stage results yet)"]
    lines += ["", f"Listed: AUROC gaps > {AUROC_MARGIN}, success-rate gaps > {SUCCESS_MARGIN:.0f} points. "
              "Nothing here was tuned to match the paper.", ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path


def _setup(rep, recs) -> list[str]:
    from omegaconf import OmegaConf

    from zoo.provenance import machine, versions

    done = [r for r in recs.values() if r]
    total = sum(r["wall_s"] for r in done)
    p = rep.profile
    seeds = OmegaConf.to_container(p.representation_seeds) if p.get("representation_seeds") else {}
    lines = ["## Setup", "",
             f"- Profile `{p.name}` (`configs/profile/{p.name}.yaml`); output `{rep.out}`.",
             f"- Machine: {machine()}.",
             "- Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()) + ".",
             f"- Representation fits: `{' '.join(p.fit_overrides)}`, seed {p.seed}"
             + "".join(f"; {_name(rep, lab)} also with seeds {list(ss)}" for lab, ss in seeds.items())
             + "; " + f"{len(rep.labels)} fits: " + ", ".join(_name(rep, lab) for lab in rep.labels) + ".",
             f"- RL: `{' '.join(p.rl.overrides)}`, seeds {list(rep.seeds)}; Table I policies: "
             + (", ".join(f"`{q.name}`" for q in rep.table_policies) or "none")
             + f"; {p.rl.eval_trials} evaluation trials per policy and condition.",
             f"- Stages finished: {len(done)} of {len(recs)}; their wall time adds up to "
             f"**{total / 60:.1f} min** (per stage below; a resumed run adds the stages of each invocation)."]
    beyond = [f"{_name(rep, lab)}: `model={e['model']}` fusion {e['fusion']} + `{' '.join(e['overrides'])}`"
              for lab, e in rep.extras.items()]
    if rep.dropout_models:
        beyond.append("modality-dropout SAC (`+ dropout` rows): `" + " ".join(p.rl.dropout.overrides) + "` on "
                      + ", ".join(_name(rep, lab) for lab in rep.dropout_models))
    if beyond:
        lines.append("- † Beyond the paper (extra rows, never replacing a paper row): " + "; ".join(beyond) + ".")
    data = recs.get("data")
    if data:
        res = data["result"]
        env = res.get("env_config", {})
        lines.append(f"- Dataset `{rep.data_dir}`: {res['text']}. Episode splits {res['split_episodes']}, "
                     f"samples {res['split_samples']}. Hole randomisation ±{1000 * float(env.get('hole_range', 0)):.0f} mm, "
                     f"start ±{1000 * float(env.get('start_lateral_range', 0)):.0f} mm lateral.")
    lines += [""] + _cuts(rep) + [""] + _cost(rep, recs)
    lines += ["", "<details><summary>Wall time per stage</summary>", "", "| stage | started (UTC) | wall |",
              "|---|---|---:|"]
    lines += [f"| {n} | {r['started']} | {r['wall_s'] / 60:.1f} min |" if r else f"| {n} | not run | – |"
              for n, r in recs.items()]
    lines += ["", "</details>", "", "Profile:", "", "```yaml", OmegaConf.to_yaml(p).rstrip(), "```", ""]
    return lines


def _cuts(rep) -> list[str]:
    """What the profile cuts relative to the paper, from the composed stage configs."""
    from zoo.paper import PAPER_SETTINGS as P

    cfgs = getattr(rep, "configs", {}) or {}
    fit = next((cfgs[f"fit/{lab}"] for lab in rep.labels if f"fit/{lab}" in cfgs), None)
    rl = next((cfgs[f"rl/{q.name}"] for q in rep.table_policies if f"rl/{q.name}" in cfgs), None)
    rows = []
    if fit is not None:
        tr = fit.trainer
        limit = tr.get("limit_train_batches")
        epochs = f"{tr.max_epochs}" + (f" (× {limit} batches)" if limit not in (None, 1.0) else "")
        rows.append(("representation epochs", epochs, P["epochs"]))
        rows.append(("representation batch size", fit.data.batch_size, P["batch_size"]))
    fits: dict[str, int] = {}
    for lab in rep.labels:
        fits[rep.label(lab).base] = fits.get(rep.label(lab).base, 0) + 1
    rows.append(("representation fits per model", ", ".join(f"{_name(rep, b)} {n}" for b, n in fits.items()),
                 f"{P['representation_fits']} (not stated otherwise)"))
    if rl is not None:
        algo = "pure SAC" if not rl.rl.demos else f"demo-seeded SAC (BC weight {rl.rl.get('bc_weight', 0)})"
        rows.append(("RL algorithm", algo, P["rl_algorithm"]))
        rows.append(("RL frames per policy", f"{int(rl.rl.total_frames):,}", f"{P['rl_frames']:,}"))
    rows.append(("SAC seeds per representation", len(rep.seeds), P["rl_seeds"]))
    paper_with_policy = sorted({rep.label(q.label).model for q in rep.table_policies
                                if rep.paper_model(q.label) and not q.variant})
    rows.append(("paper models with a policy", f"{len(paper_with_policy)} of 6", "6"))
    rows.append(("trials per condition and policy", int(rep.profile.rl.eval_trials), P["trials"]))
    out = ["What this profile cuts relative to the paper:", "", "| setting | this profile | paper |", "|---|---|---|"]
    out += [f"| {k} | {v} | {pv} |" for k, v, pv in rows]
    return out


def _cost(rep, recs) -> list[str]:
    """The plan's expected cost per stage kind (the profile's ``expected_s``) against its budget."""
    cost = rep.expected_cost()
    total = sum(c["total_s"] for c in cost.values())
    budget = rep.profile.get("budget_s")
    measured: dict[str, list[float]] = {}
    for s in rep.stages:
        if recs.get(s.name):
            measured.setdefault(s.kind, []).append(float(recs[s.name]["wall_s"]))
    if budget:
        verdict = (f"The whole plan is expected to take **{total / 3600:.1f} h** (the profile's `expected_s`), "
                   + (f"within the {float(budget) / 3600:.1f} h budget." if total <= float(budget) else
                      f"**over the {float(budget) / 3600:.1f} h budget** by {(total - float(budget)) / 3600:.1f} h; "
                      "what each stage kind costs:"))
    else:
        verdict = f"The whole plan is expected to take **{total / 3600:.1f} h** (the profile's `expected_s`; no budget set)."
    lines = [verdict, "", "| stage kind | stages | expected each | expected total | measured mean (stages done) |",
             "|---|---:|---:|---:|---:|"]
    for kind, c in cost.items():
        m = measured.get(kind)
        lines.append(f"| {kind} | {c['stages']} | {c['each_s'] / 60:.1f} min | {c['total_s'] / 60:.0f} min | "
                     + (f"{sum(m) / len(m) / 60:.1f} min ({len(m)})" if m else "–") + " |")
    return lines


def _policy_results(rep, recs) -> list[dict]:
    """One entry per evaluated policy, from the ``rl_evaluate/<policy>`` records (or an old single
    ``rl_evaluate`` record): {policy, label, variant, row: (base label, variant), rows: [Table I rows]}."""
    out = []
    for q in rep.table_policies:
        rec = recs.get(f"rl_evaluate/{q.name}")
        if rec:
            out.append({"policy": q.name, "label": q.label, "variant": q.variant,
                        "row": (rep.label(q.label).base, q.variant), "rows": rec["result"]["rows"],
                        "out": rec["result"].get("out")})
    legacy = rep.record("rl_evaluate") if not out else None
    if legacy:  # a reproduction from before per-policy evaluation stages
        labels = _representation_labels(rep)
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
    name = _name(rep, base) if base in rep.labels else base
    return name + (" + modality-dropout SAC †" if variant == "dropout" else "")


def _table_i_rows(rep, recs) -> dict[tuple[str, str], dict]:
    """Table I rows: (base label, variant) → {conds: {condition: [success % per policy]}, policies, trials}."""
    rows: dict[tuple[str, str], dict] = {}
    for p in _policy_results(rep, recs):
        row = rows.setdefault(p["row"], {"conds": {}, "policies": [], "trials": set()})
        row["policies"].append(p["policy"])
        for r in p["rows"]:
            row["conds"].setdefault(r["condition"], []).append(100.0 * r["success_rate"])
            row["trials"].add(int(r["trials"]))
    return rows


def _table_i(rep, recs, diffs) -> list[str]:
    import numpy as np

    from zoo.paper import PAPER_TABLE_I, TABLE_I_CONDITIONS
    from zoo.rl.evaluate import DIAGNOSTIC_CONDITIONS, HEADERS

    lines = ["## Table I — success rate (%) under corrupted sensors", ""]
    results = _policy_results(rep, recs)
    if not results:
        return lines + ["Not run yet.", ""]
    table = _table_i_rows(rep, recs)
    measured = {r["condition"] for p in results for r in p["rows"]}
    conds = list(TABLE_I_CONDITIONS) + [c for c in DIAGNOSTIC_CONDITIONS if c in measured]
    trials = sorted({t for row in table.values() for t in row["trials"]})
    pending = [q.name for q in rep.table_policies if not recs.get(f"rl_evaluate/{q.name}")]
    lines += ["Ours: mean ± std over the row's *n* policies (representation seeds × SAC seeds), "
              f"{' / '.join(map(str, trials))} trials per policy and condition; *paper*: 3 seeds × 50 trials. "
              "A corruption kind is drawn at every step. Comp.: detect → reject → correct at every step; Not Comp.: "
              "the corrupted input straight through, no detection. † beyond the paper.", "",
              "| model | n | " + " | ".join(HEADERS[c] for c in conds) + " |", "|---|---:|" + "---:|" * len(conds)]
    for key, row in table.items():
        per = row["conds"]
        lines.append(f"| {_row_name(rep, key)} | {len(row['policies'])} | "
                     + " | ".join(_mean_std(per.get(c, [])) for c in conds) + " |")
        base, variant = key
        paper_model = rep.paper_model(base) if base in rep.labels and not variant else None
        paper = PAPER_TABLE_I.get(paper_model) if paper_model else None
        if paper:
            lines.append(f"| *paper {_name(rep, base)}* | *3* | " + " | ".join(
                "n/a" if paper.get(c) is None else f"*{paper[c]}*" for c in conds) + " |")
            for c in conds:
                if paper.get(c) is not None and per.get(c) and abs(np.mean(per[c]) - paper[c]) > SUCCESS_MARGIN:
                    d = np.mean(per[c]) - paper[c]
                    diffs.append(f"Table I, {_name(rep, base)}, {HEADERS[c]}: ours {np.mean(per[c]):.1f}% vs paper "
                                 f"{paper[c]}% ({'higher' if d > 0 else 'lower'} by {abs(d):.1f} points).")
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
        lines.append(f"| {p['policy']} | {_name(rep, p['label']) if p['label'] in rep.labels else p['label']} | "
                     + " | ".join(_fmt(rate.get(c), 1) for c in conds) + " |")
    lines += ["", "</details>", ""]
    if results[0].get("out"):
        lines += [f"Files: `{Path(results[0]['out']).parent}/<policy>/success.md|csv|png`.", ""]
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


def _ci(ci) -> tuple[float, float] | None:
    """A recorded (low, high) interval, or None when absent or NaN (no bootstrap replicates)."""
    if not ci or len(ci) != 2 or any(v is None or not math.isfinite(float(v)) for v in ci):
        return None
    return float(ci[0]), float(ci[1])


def _fmt_ci(v, ci, digits: int = 3) -> str:
    """``v [low, high]``; just ``v`` without an interval."""
    ci = _ci(ci)
    return _fmt(v, digits) + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci and _fmt(v) != "–" else "")


def _thresholds(r: dict) -> str:
    """The threshold mode an evaluation record was fitted under: ``conformal α=0.01``, ``roc``, …"""
    mode = r.get("threshold_mode")
    if not mode:
        return "–"
    return f"{mode} α={float(r['alpha']):g}" if r.get("alpha") is not None else str(mode)


def _table_ii(rep, recs, diffs) -> list[str]:
    from zoo.paper import PAPER_TABLE_II

    lines = ["## Table II — corrupted-sensor detection AUROC (test split)", ""]
    rec = recs.get("evaluate")
    if not rec:
        return lines + ["Not run yet.", ""]
    res = _by_label(rep, rec["result"]["models"])
    mods = ("depth", "rgb", "force")
    lines += ["| model | " + " | ".join(f"{MOD_NAMES[m]} ours [95% CI] | {MOD_NAMES[m]} paper" for m in mods) + " | "
              + " | ".join(f"{MOD_NAMES[m]} accuracy" for m in mods)
              + " | false rejection | score | thresholds | samples / episodes | stride |",
              "|---|" + "---:|---:|" * len(mods) + "---:|" * (len(mods) + 1) + "---|---|---:|---:|"]
    for lab, r in res.items():
        paper = PAPER_TABLE_II.get(rep.paper_model(lab) or "") or {}
        cells = []
        for m in mods:
            ours, ci = r["auroc"].get(m), _ci((r.get("auroc_ci") or {}).get(m))
            cells += [_fmt_ci(ours, ci), "–" if not paper else "n/a" if paper.get(m) is None else f"*{paper[m]:.2f}*"]
            if paper.get(m) is not None and ours is not None and abs(ours - paper[m]) > AUROC_MARGIN:
                d = ours - paper[m]
                inside = "" if ci is None else (f"; the paper's value is {'inside' if ci[0] <= paper[m] <= ci[1] else 'outside'} "
                                                f"our 95% interval [{ci[0]:.3f}, {ci[1]:.3f}]")
                diffs.append(f"Table II, {_name(rep, lab)}, {MOD_NAMES[m]}: AUROC {ours:.3f} vs paper {paper[m]:.2f} "
                             f"({'higher' if d > 0 else 'lower'} by {abs(d):.3f}{inside}).")
        cells += [_fmt((r.get("accuracy") or {}).get(m)) for m in mods] + [_fmt(r.get("false_rejection"))]
        eps = r.get("episodes")
        cells += [f"`{r['score']}`" if r.get("score") else "–", _thresholds(r),
                  f"{r.get('samples', '–')} / {eps if eps is not None else '–'}", str(r.get("stride", "–"))]
        lines.append(f"| {_name(rep, lab)} | " + " | ".join(cells) + " |")
    lines += ["", "AUROC in brackets: the 95% percentile interval of a bootstrap over the test episodes (each drawn "
              "episode brings its clean and corrupted samples; consecutive frames are not independent). "
              "Accuracy: the share of samples with that modality corrupted whose rejected modality is the corrupted "
              "one; false rejection: the share of clean samples with any modality rejected — both under the "
              "thresholds fitted with the model (score and threshold mode as recorded with each evaluation; "
              "AUROC does not depend on them). Samples: clean test samples evaluated (every *stride*-th test frame, "
              "every episode kept), each also corrupted once per corruption kind; episodes: the test episodes they "
              "come from. SS CCM detects with its Recon CCM (same scores). The paper has no SS CCM row.",
              "", "Per corruption kind (AUROC [95% CI]):", "",
              "| model | " + " | ".join(f"{m} {k}" for m in mods for k in _kinds(res, m)) + " |",
              "|---|" + "---:|" * sum(len(_kinds(res, m)) for m in mods)]
    for lab, r in res.items():
        kci = r.get("auroc_kind_ci") or {}
        lines.append(f"| {_name(rep, lab)} | " + " | ".join(
            _fmt_ci(r["auroc_kind"].get(m, {}).get(k), (kci.get(m) or {}).get(k)) for m in mods
            for k in _kinds(res, m)) + " |")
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
        lines.append(f"| {_name(rep, lab)} | " + " | ".join(_fmt(r["latent_mean"].get(m)) for m in DROPPABLE) + " |")
    def draw(ax):
        import numpy as np

        width = 0.8 / max(len(res), 1)
        xs = np.arange(len(DROPPABLE))
        for i, (lab, r) in enumerate(res.items()):
            vals = [r["latent_mean"].get(m, float("nan")) for m in DROPPABLE]
            ax.bar(xs + i * width, vals, width, label=_name(rep, lab))
        ax.set_yscale("log")
        ax.set_xticks(xs + width * (len(res) - 1) / 2, [f"drop {MOD_NAMES[m]}" for m in DROPPABLE])
        ax.set_ylabel("mean ‖z − z′‖₂")
        ax.legend(fontsize=7, ncol=2)

    return lines + _figure(out / "latent_distance.png", "latent distances", (7, 3.5), draw) + [""]


def _fidelity(rep, recs) -> list[str]:
    lines = ["## Compensation fidelity (test split; not in the paper)", ""]
    rec = recs.get("evaluate")
    if not rec:
        return lines + ["Not run yet.", ""]
    res = _by_label(rep, rec["result"]["models"])
    fid = {lab: r["fidelity"] for lab, r in res.items() if r.get("fidelity")}
    if not fid:
        return lines + ["The evaluate record holds no fidelity results (`zoo.evaluate fidelity=false`, or a record "
                        "from before `zoo.fidelity`).", ""]
    conds = list(dict.fromkeys(c for f in fid.values() for c in f["conditions"]))
    lines += ["Does the latent a policy sees under a dropped or corrupted modality read like the clean latent "
              "of the same state? A ridge probe z → peg-to-hole offset is fitted once on clean training-split "
              "z and read, never refitted, on each condition (`zoo/fidelity.py`): `z-<m>` drops m, "
              "`<m> Not Comp.` encodes m corrupted as it is, `<m> Comp.` detects → rejects → corrects. "
              "The shift ‖z − z_clean‖ is given in mm-equivalents: divided by the latent's own ‖Δz‖ per mm of "
              "lateral offset (scale). The peg has 1 mm of clearance. Targets (issue 10): every `z-<m>` within "
              "+1 mm of the clean error, and Comp. below Not Comp. for every modality.", "",
              "Lateral error (mm) of the fixed clean probe:", "",
              "| model | scale (‖Δz‖ per mm) | " + " | ".join(conds) + " | z′ ≤ clean + 1 mm | Comp. < Not Comp. |",
              "|---|---:|" + "---:|" * len(conds) + "---|---|"]
    for lab, f in fid.items():
        c = f["conditions"]
        clean = c.get("clean", {}).get("lateral_mm")
        drops = [k.removeprefix("z-") for k in c if k.startswith("z-")]
        far = [m for m in drops if clean is not None and c[f"z-{m}"]["lateral_mm"] > clean + 1.0]
        mods = [k.removesuffix(" Comp.") for k in c if k.endswith(" Comp.") and not k.endswith("Not Comp.")]
        worse = [m for m in mods if f"{m} Not Comp." in c
                 and c[f"{m} Comp."]["lateral_mm"] >= c[f"{m} Not Comp."]["lateral_mm"]]
        lines.append(f"| {_name(rep, lab)} | {_fmt(f.get('scale_per_mm'), 4)} | "
                     + " | ".join(_fmt(c.get(k, {}).get("lateral_mm"), 2) for k in conds) + " | "
                     + ("yes" if not far else "no: " + ", ".join(far)) + " | "
                     + ("yes" if not worse else "no: " + ", ".join(worse)) + " |")
    shifted = [k for k in conds if k != "clean"]
    lines += ["", "Shift ‖z − z_clean‖ in mm-equivalents:", "",
              "| model | " + " | ".join(shifted) + " |", "|---|" + "---:|" * len(shifted)]
    for lab, f in fid.items():
        lines.append(f"| {_name(rep, lab)} | "
                     + " | ".join(_fmt(f["conditions"].get(k, {}).get("shift_mm"), 2) for k in shifted) + " |")
    first = next(iter(fid.values()))
    lines += ["", f"{first.get('train_samples', '?')} training / {first.get('test_samples', '?')} test samples "
              "per model; each policy's action change under the same conditions is in "
              "\"Offline predictors vs Table I\". Files: "
              f"`{rec['result']['out']}/fidelity.md`.", ""]
    return lines


def _predictor_points(rep, recs) -> tuple[list[dict], str]:
    """Per evaluated Table I policy and modality: the offline predictors of its compensated
    condition (fixed-probe lateral error, mm-equivalent shift, the policy's action change Δa) and
    its Comp. / Not Comp. success (%)."""
    results = _policy_results(rep, recs)
    fid_rec = recs.get("fidelity_policies")
    if fid_rec:
        reps, source = fid_rec["result"]["representations"], "the `fidelity_policies` stage"
    else:
        ev = recs.get("evaluate")
        reps = {lab: r["fidelity"] for lab, r in _by_label(rep, ev["result"]["models"]).items()
                if r.get("fidelity")} if ev else {}
        source = "the `evaluate` stage (Δa comes with `fidelity_policies`, not run yet)"
    points = []
    for p in results:
        conds = (reps.get(p["label"]) or {}).get("conditions", {})
        rate = {r["condition"]: 100.0 * r["success_rate"] for r in p["rows"]}
        for m, (table_cond, fid_cond) in COMP.items():
            if table_cond not in rate:
                continue
            c = conds.get(fid_cond) or {}
            points.append({"policy": p["policy"], "label": p["label"], "row": p["row"], "modality": m,
                           "probe": c.get("lateral_mm"), "shift": c.get("shift_mm"),
                           "da": (c.get("action_change") or {}).get(p["policy"]),
                           "success": rate[table_cond], "not_comp": rate.get(f"{m}_uncomp")})
    return points, source


PREDICTORS = {"probe": "fixed-probe lateral error (mm)", "shift": "shift (mm-equiv.)", "da": "action change Δa"}


def _rho_cell(xs: list, ys: list) -> str:
    pairs = [(x, y) for x, y in zip(xs, ys, strict=True) if x is not None and y is not None
             and math.isfinite(x) and math.isfinite(y)]
    if len(pairs) < MIN_POINTS:
        return f"n too small (n={len(pairs)})"
    rho = spearman([x for x, _ in pairs], [y for _, y in pairs])
    return f"constant (n={len(pairs)})" if rho is None else f"{rho:+.2f} (n={len(pairs)})"


def _predictors(rep, recs) -> list[str]:
    import numpy as np

    lines = ["## Offline predictors vs Table I (not in the paper)", ""]
    points, source = _predictor_points(rep, recs)
    if not points:
        return lines + ["Not run yet (no policy evaluated).", ""]
    lines += [f"For each evaluated policy and modality: the offline predictors of its compensated condition "
              f"(`<m> Comp.`, from {source}) beside its Table I success. Probe: lateral error of the fixed "
              "clean probe; shift: ‖z − z_clean‖ in mm-equivalents (both per representation); Δa: the "
              "policy's mean ‖π(z′) − π(z)‖ on test states (1 unit = a 5 cm goal step).", "",
              "| policy | modality | probe (mm) | shift (mm-equiv.) | Δa | Comp. success (%) | Not Comp. success (%) |",
              "|---|---|---:|---:|---:|---:|---:|"]
    for q in points:
        lines.append(f"| {q['policy']} | {MOD_NAMES[q['modality']]} | {_fmt(q['probe'], 2)} | {_fmt(q['shift'], 2)} | "
                     f"{_fmt(q['da'], 3)} | {_fmt(q['success'], 1)} | {_fmt(q['not_comp'], 1)} |")

    def mean(vals):
        vals = [v for v in vals if v is not None]
        return float(np.mean(vals)) if vals else None

    # across models: one point per Table I row (mean over its policies) and modality; dropout rows left out
    rows: dict[tuple, list[dict]] = {}
    for q in points:
        if not q["row"][1]:
            rows.setdefault((q["row"], q["modality"]), []).append(q)
    models = [{"modality": m, **{k: mean([q[k] for q in qs]) for k in (*PREDICTORS, "success")}}
              for (_, m), qs in rows.items()]
    seeds = [q for q in points if q["row"] == ("ccm", "")]
    groups = [("across models", models), ("across CCM's seeds", seeds)]
    mods = list(COMP)
    lines += ["", "Spearman rank correlation of each predictor with Comp. success. Across models: one point per "
              "Table I row without modality dropout (its policies' means); across CCM's seeds: one point per CCM "
              "policy (representation seeds × SAC seeds). Pooled: every modality's points together. A predictor "
              "that ranks as Table I does has ρ near −1 (a larger error, shift or action change, a lower "
              f"success); fewer than {MIN_POINTS} points: n too small.", "",
              "| predictor | " + " | ".join(f"{g} {MOD_NAMES[m]} | {g} pooled" if m == mods[-1] else f"{g} {MOD_NAMES[m]}"
                                        for g, _ in groups for m in mods) + " |",
              "|---|" + "---:|" * (len(groups) * (len(mods) + 1))]
    for key, name in PREDICTORS.items():
        cells = []
        for _, pts in groups:
            for m in mods:
                sel = [q for q in pts if q["modality"] == m]
                cells.append(_rho_cell([q[key] for q in sel], [q["success"] for q in sel]))
            cells.append(_rho_cell([q[key] for q in pts], [q["success"] for q in pts]))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines + [""]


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


def _success_means(rep, recs) -> dict[str, dict[str, float]]:
    """Mean success (%) per condition of each Table I row without a variant, by base label."""
    import numpy as np

    return {key[0]: {c: float(np.mean(v)) for c, v in row["conds"].items()}
            for key, row in _table_i_rows(rep, recs).items() if not key[1]}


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
    default = next((k for k in models if k.startswith("default")), next(iter(models)))
    lines += [f"{_name(rep, str(g.model))}'s thresholds fitted three ways on the validation split, evaluated on the "
              f"test split per corruption kind: the default ({_mode_text(models[default])}; the fit's "
              f"`callbacks.thresholds`, score `{models[default].get('score', '?')}`), ROC (Youden J) on the held-in kinds only, and label-free (the "
              f"{g.quantile} quantile of clean errors; no corruption seen). Held-in kinds: "
              + "; ".join(f"{m}: {', '.join(ks)}" for m, ks in held_in.items())
              + ". Cells: fraction of corrupted samples whose corrupted modality is rejected; "
              "**bold** = held out of the held-in fit. AUROC does not depend on thresholds "
              "(see Table II per kind).", "",
              "| thresholds | mode | " + " | ".join(("**" + f"{m} {k}" + "**") if k not in held_in.get(m, [])
                                                   else f"{m} {k}" for m, k in kinds) + " | false rejection |",
              "|---|---|" + "---:|" * (len(kinds) + 1)]
    for name, r in models.items():
        lines.append(f"| {name} | {_thresholds(r)} | " + " | ".join(_fmt(r["accuracy_kind"][m][k]) for m, k in kinds)
                     + f" | {_fmt(r['false_rejection'])} |")
    return lines + [""]


def _mode_text(r: dict) -> str:
    """How an evaluation record's thresholds were fitted, in words (from its ``threshold_mode``)."""
    mode, alpha = r.get("threshold_mode"), r.get("alpha")
    if mode == "conformal":
        return ("conformal: a clean sample has any modality rejected with probability ≤ α"
                + (f" = {float(alpha):g}" if alpha is not None else "") + ", from clean validation frames; "
                "no corruption seen")
    if mode == "roc":
        return "ROC (Youden J) on every corruption kind"
    if mode == "quantile":
        return "a quantile of clean validation scores; no corruption seen"
    return f"mode {mode}" if mode else "mode not recorded"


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
        lines += [f"**{_name(rep, lab)}**", "", probe_table(res), ""]
    return lines
