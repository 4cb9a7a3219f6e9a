"""The report's detection sections: Table II (AUROC with 95% episode-bootstrap intervals beside
the paper's, accuracy and false rejections under the fitted thresholds, score and threshold mode),
Fig. 3(b) (latent distances), the fusion comparison (PoE vs concat) and the generalisation of
detection to corruption kinds held out of threshold fitting."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from zoo.datamodules.contract import DROPPABLE
from zoo.evaluation.metrics import UNCHANGED_TOL
from zoo.paper import PAPER_TABLE_II
from zoo.reporting.common import (
    AUROC_MARGIN,
    MOD_NAMES,
    display_name,
    figure_lines,
    fmt,
    results_by_label,
)
from zoo.reporting.rl import success_means

__all__ = ["fusion_section", "generalisation_section", "latent_section", "table_ii_section"]


def _ci(ci) -> tuple[float, float] | None:
    """A recorded (low, high) interval, or None when absent or NaN (no bootstrap replicates)."""
    if not ci or len(ci) != 2 or any(v is None or not math.isfinite(float(v)) for v in ci):
        return None
    return float(ci[0]), float(ci[1])


def _fmt_ci(v, ci, digits: int = 3) -> str:
    """``v [low, high]``; just ``v`` without an interval."""
    ci = _ci(ci)
    return fmt(v, digits) + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci and fmt(v) != "–" else "")


def _thresholds(r: dict) -> str:
    """The threshold mode an evaluation record was fitted under: ``conformal α=0.01``, ``roc``, …"""
    mode = r.get("threshold_mode")
    if not mode:
        return "–"
    return f"{mode} α={float(r['alpha']):g}" if r.get("alpha") is not None else str(mode)


def table_ii_section(rep, recs, diffs) -> list[str]:
    lines = ["## Table II — corrupted-sensor detection AUROC (test split)", ""]
    rec = recs.get("evaluate")
    if not rec:
        return lines + ["Not run yet.", ""]
    res = results_by_label(rep, rec["result"]["models"])
    mods = ("depth", "rgb", "force")
    lines += ["| model | " + " | ".join(f"{MOD_NAMES[m]} ours [95% CI] | {MOD_NAMES[m]} paper" for m in mods) + " | "
              + " | ".join(f"{MOD_NAMES[m]} accuracy" for m in mods)
              + " | false rejection | score | thresholds | samples / episodes | stride |",
              "|---|" + "---:|---:|" * len(mods) + "---:|" * (len(mods) + 1) + "---|---|---:|---:|"]
    extra = {rec_name.partition("/")[2]: results_by_label(rep, x["result"]["models"])
             for rec_name, x in recs.items() if rec_name.startswith("evaluate_score/") and x}
    for lab, r in res.items():
        paper = PAPER_TABLE_II.get(rep.paper_model(lab) or "") or {}
        lines.append(_table_ii_row(rep, display_name(rep, lab), r, paper, diffs, lab))
        for score, rows in extra.items():  # the same fit under a score beyond the paper, right below it
            if lab in rows:
                lines.append(_table_ii_row(rep, f"{display_name(rep, lab)}, {_score_label(score)} †", rows[lab], paper,
                                           None, lab))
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
        rows = [(display_name(rep, lab), r)] + [(f"{display_name(rep, lab)}, {_score_label(score)} †", x[lab])
                                                for score, x in extra.items() if lab in x]
        for name, row in rows:
            kci = row.get("auroc_kind_ci") or {}
            lines.append(f"| {name} | " + " | ".join(
                _fmt_ci(row["auroc_kind"].get(m, {}).get(k), (kci.get(m) or {}).get(k)) for m in mods
                for k in _kinds(res, m)) + " |")
    lines += _unchanged_lines(rep, res)
    files = [f"`{rec['result']['out']}/evaluation.md|csv`, `roc_<modality>.png`"]
    files += [f"`{recs[f'evaluate_score/{score}']['result']['out']}/evaluation.md|csv` ({_score_label(score)} †)"
              for score in extra]
    if extra:
        lines += ["", "Rows marked † are beyond the paper: the same fit's thresholds refit under another detection score "
                  "(`zoo.refit`, `profile.evaluate.extra_scores`; weights and latents unchanged), never compared with "
                  "the paper's numbers."]
    return lines + ["", "Files: " + "; ".join(files) + ".", ""]


def _table_ii_row(rep, name: str, r: dict, paper: dict, diffs: list | None, lab: str) -> str:
    """One Table II row: AUROC [CI] beside the paper's (``paper``: {} where the paper has no such
    model), accuracy, false rejection, score, thresholds, samples. Gaps to the paper go to ``diffs``
    (None: a row beyond the paper, shown beside the paper's numbers but never listed as a gap)."""
    cells = []
    for m in ("depth", "rgb", "force"):
        ours, ci = r["auroc"].get(m), _ci((r.get("auroc_ci") or {}).get(m))
        cells += [_fmt_ci(ours, ci), "–" if not paper else "n/a" if paper.get(m) is None else f"*{paper[m]:.2f}*"]
        if diffs is not None and paper.get(m) is not None and ours is not None and abs(ours - paper[m]) > AUROC_MARGIN:
            d = ours - paper[m]
            inside = "" if ci is None else (f"; the paper's value is {'inside' if ci[0] <= paper[m] <= ci[1] else 'outside'} "
                                            f"our 95% interval [{ci[0]:.3f}, {ci[1]:.3f}]")
            diffs.append(f"Table II, {display_name(rep, lab)}, {MOD_NAMES[m]}: AUROC {ours:.3f} vs paper {paper[m]:.2f} "
                         f"({'higher' if d > 0 else 'lower'} by {abs(d):.3f}{inside}).")
    cells += [fmt((r.get("accuracy") or {}).get(m)) for m in ("depth", "rgb", "force")] + [fmt(r.get("false_rejection"))]
    eps = r.get("episodes")
    cells += [f"`{r['score']}`" if r.get("score") else "–", _thresholds(r),
              f"{r.get('samples', '–')} / {eps if eps is not None else '–'}", str(r.get("stride", "–"))]
    return f"| {name} | " + " | ".join(cells) + " |"


def _unchanged_lines(rep, res: dict) -> list[str]:
    """The kinds that left some test samples as they were (``unchanged_kind`` ≥ 1%), with the AUROC over
    the changed ones beside the AUROC of the table ([] when none, or records from before the measure)."""
    cells = []
    for lab, r in res.items():
        for m, kinds in (r.get("unchanged_kind") or {}).items():
            for k, share in kinds.items():
                if share >= 0.01:
                    cells.append(f"{display_name(rep, lab)} {MOD_NAMES[m]} {k}: {100 * share:.1f}% unchanged, AUROC "
                                 f"{fmt(r['auroc_kind'][m][k])} of all, {fmt(r['auroc_kind_changed'][m][k])} of the changed")
    if not cells:
        return []
    return ["", f"Kinds that leave some samples as they were (every element within {UNCHANGED_TOL:g} of the clean input: a stale "
            "frame of an arm that did not move, a frozen F/T window in free space), which no score can tell from "
            "clean: " + "; ".join(cells) + "."]


def _score_label(key: str) -> str:
    """An ``evaluate.extra_scores`` key as a row label: ``local`` → "`local` score",
    ``novelty-conformal`` → "`novelty` score, conformal thresholds"."""
    score, _, mode = key.partition("-")
    return f"`{score}` score" + (f", {mode} thresholds" if mode else "")


def _kinds(res: dict, m: str) -> list[str]:
    for r in res.values():
        if m in r.get("auroc_kind", {}):
            return list(r["auroc_kind"][m])
    return []


def latent_section(rep, recs, out: Path) -> list[str]:
    lines = ["## Fig. 3(b) — latent distance ‖z − z′‖₂ (test split, log scale)", ""]
    rec = recs.get("evaluate")
    if not rec:
        return lines + ["Not run yet.", ""]
    res = results_by_label(rep, rec["result"]["models"])
    lines += ["Mean per-sample L2 distance between z (every modality) and z′ (the named modality dropped). "
              "The paper gives this only as a log-scale bar chart: CCM lowest, CCM No Dist and MFM "
              "relatively high. No numbers to set beside.", "",
              "| model | " + " | ".join(f"drop {MOD_NAMES[m]}" for m in DROPPABLE) + " |",
              "|---|" + "---:|" * len(DROPPABLE)]
    for lab, r in res.items():
        lines.append(f"| {display_name(rep, lab)} | " + " | ".join(fmt(r["latent_mean"].get(m)) for m in DROPPABLE) + " |")
    def draw(ax):
        width = 0.8 / max(len(res), 1)
        xs = np.arange(len(DROPPABLE))
        for i, (lab, r) in enumerate(res.items()):
            vals = [r["latent_mean"].get(m, float("nan")) for m in DROPPABLE]
            ax.bar(xs + i * width, vals, width, label=display_name(rep, lab))
        ax.set_yscale("log")
        ax.set_xticks(xs + width * (len(res) - 1) / 2, [f"drop {MOD_NAMES[m]}" for m in DROPPABLE])
        ax.set_ylabel("mean ‖z − z′‖₂")
        ax.legend(fontsize=7, ncol=2)

    return lines + figure_lines(out / "latent_distance.png", "latent distances", (7, 3.5), draw) + [""]


def fusion_section(rep, recs) -> list[str]:
    lines = ["## Fusion: PoE vs concat (not in the paper)", ""]
    rec = recs.get("evaluate")
    if not rec or "ccm-concat" not in rep.labels:
        return lines + ["Not run (profile.fusion_comparison is off, or the evaluation has not run).", ""]
    res = results_by_label(rep, rec["result"]["models"])
    mods = ("depth", "rgb", "force")
    lines += ["The same CCM objective, data and budget; only the fusion module differs. Concat zeroes a "
              "dropped expert and appends a presence vector; PoE multiplies the remaining Gaussians.", "",
              "| fusion | parameters | " + " | ".join(f"AUROC {MOD_NAMES[m]}" for m in mods) + " | "
              + " | ".join(f"‖z−z′‖ drop {MOD_NAMES[m]}" for m in DROPPABLE) + " |" + " Normal | Image Comp. | Depth Comp. | Force Comp. |",
              "|---|---:|" + "---:|" * (len(mods) + len(DROPPABLE) + 4)]
    table = success_means(rep, recs)
    for lab in ("ccm", "ccm-concat"):
        if lab not in res:
            continue
        r = res[lab]
        fit = recs.get(f"fit/{lab}")
        params = f"{fit['result']['metrics'].get('parameters', float('nan')) / 1e6:.2f} M" if fit else "–"
        succ = table.get(lab, {})
        lines.append(f"| {'PoE' if lab == 'ccm' else 'concat'} | {params} | "
                     + " | ".join(fmt(r["auroc"].get(m)) for m in mods) + " | "
                     + " | ".join(fmt(r["latent_mean"].get(m)) for m in DROPPABLE) + " | "
                     + " | ".join(fmt(succ.get(c), 1) for c in ("normal", "rgb_comp", "depth_comp", "force_comp"))
                     + " |")
    return lines + ["", "Success rates (%) as in Table I; – where the profile trains no policy for it.", ""]


def generalisation_section(rep, recs) -> list[str]:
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
    lines += [f"{display_name(rep, str(g.model))}'s thresholds fitted three ways on the validation split, evaluated on the "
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
        lines.append(f"| {name} | {_thresholds(r)} | " + " | ".join(fmt(r["accuracy_kind"][m][k]) for m, k in kinds)
                     + f" | {fmt(r['false_rejection'])} |")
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
