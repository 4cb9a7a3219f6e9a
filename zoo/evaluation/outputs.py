"""What ``zoo.evaluate`` writes from the :func:`~zoo.evaluation.metrics.evaluate_model` results:
``evaluation.md`` (models side by side; Table II beside the paper's numbers, :func:`write_markdown`),
``evaluation.csv`` (long format: :data:`CSV_COLUMNS`, rows from :func:`result_rows`,
:func:`write_csv`) and the figures (:func:`figures`: one ROC plot per modality, the latent
distances as grouped bars on a log scale).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from zoo.corruptions import KINDS
from zoo.paper import PAPER_TABLE_II

__all__ = ["CSV_COLUMNS", "TABLE_ORDER", "figures", "result_rows", "write_csv", "write_markdown"]

#: Table column order (the paper's: depth, image, force).
TABLE_ORDER = ("depth", "rgb", "force")
CSV_COLUMNS = ("model", "run", "metric", "modality", "kind", "value")


def result_rows(label: str, run: str, res: Mapping) -> list[dict]:
    """The long-format CSV rows (:data:`CSV_COLUMNS`) of one model's :func:`~zoo.evaluation.metrics.evaluate_model` result."""
    rows = []

    def add(metric, modality, kind, value):
        rows.append({"model": label, "run": run, "metric": metric, "modality": modality, "kind": kind,
                     "value": value})

    for m, v in res["auroc"].items():
        add("auroc", m, "all", v)
        for k, kv in res["auroc_kind"][m].items():
            add("auroc", m, k, kv)
    for m, (lo, hi) in res.get("auroc_ci", {}).items():
        add("auroc_ci_low", m, "all", lo)
        add("auroc_ci_high", m, "all", hi)
        for k, (klo, khi) in res["auroc_kind_ci"][m].items():
            add("auroc_ci_low", m, k, klo)
            add("auroc_ci_high", m, k, khi)
    for m, kinds in res.get("unchanged_kind", {}).items():
        for k, v in kinds.items():
            add("unchanged_share", m, k, v)
            add("auroc_changed", m, k, res["auroc_kind_changed"][m][k])
    for m, v in res["accuracy"].items():
        add("detection_accuracy", m, "all", v)
        for k, kv in res["accuracy_kind"][m].items():
            add("detection_accuracy", m, k, kv)
    add("false_rejection", "any", "clean", res["false_rejection"])
    for m, v in res["false_rejection_modality"].items():
        add("false_rejection", m, "clean", v)
    for m in res["latent_mean"]:
        add("latent_l2_mean", m, "drop", res["latent_mean"][m])
        add("latent_l2_median", m, "drop", res["latent_median"][m])
    add("samples", "all", "clean", res["samples"])
    return rows


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float) and math.isnan(v):
        return "–"
    return f"{v:.3f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"


def _fmt_ci(ci) -> str:
    if not ci or any(isinstance(v, float) and math.isnan(v) for v in ci):
        return ""
    return f" [{ci[0]:.3f}, {ci[1]:.3f}]"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def write_markdown(path: Path, results: Mapping[str, Mapping], names: Mapping[str, str], runs: Mapping[str, str],
                   split: str) -> None:
    labels = list(results)
    md = [f"# Detection and compensation on the {split} split", ""]
    md += [f"- **{lab}**: `{runs[lab]}` ({results[lab]['samples']} clean samples"
           + (f" from {results[lab]['episodes']} episodes" if results[lab].get("episodes") else "")
           + (f"; detection.score={results[lab]['score']}, thresholds {results[lab]['threshold_mode']}"
              + (f" α={results[lab]['alpha']:g}" if results[lab].get("alpha") is not None else "")
              if results[lab].get("score") else "") + ")" for lab in labels]
    md += ["", "## AUROC per modality (Table II), all corruption kinds pooled", "",
           "Measured beside the paper's Table II (`paper`). Depth, image (RGB), force. In brackets: the 95% "
           "interval of a bootstrap over the split's episodes.", ""]
    header = ["model"] + [f"{m} ({s})" for m in TABLE_ORDER for s in ("ours", "paper")]
    rows = []
    for lab in labels:
        paper = PAPER_TABLE_II.get(names[lab], {})
        row = [lab]
        for m in TABLE_ORDER:
            row += [_fmt(results[lab]["auroc"].get(m)) + _fmt_ci(results[lab].get("auroc_ci", {}).get(m)),
                    _fmt(paper.get(m)) if names[lab] in PAPER_TABLE_II else "–"]
        rows.append(row)
    md += _table(header, rows)

    kinds = [(m, k) for m in TABLE_ORDER for k in KINDS[m]]
    kinds += [(m, k) for m in TABLE_ORDER for k in dict.fromkeys(k for r in results.values()
                                                                for k in r["auroc_kind"].get(m, {}))
              if (m, k) not in kinds]  # held-out kinds, when evaluated
    kinds = [(m, k) for m, k in kinds if any(k in r["auroc_kind"].get(m, {}) for r in results.values())] or kinds
    md += ["", "## AUROC per corruption kind (95% episode-bootstrap interval)", ""]
    md += _table(["model"] + [f"{m}/{k}" for m, k in kinds],
                 [[lab] + [_fmt(results[lab]["auroc_kind"].get(m, {}).get(k))
                           + _fmt_ci(results[lab].get("auroc_kind_ci", {}).get(m, {}).get(k)) for m, k in kinds]
                  for lab in labels])
    md += ["", "## Detection accuracy (fraction of corrupted samples whose rejected modality is the corrupted one)", ""]
    md += _table(["model"] + [f"{m} (all)" for m in TABLE_ORDER] + [f"{m}/{k}" for m, k in kinds],
                 [[lab] + [_fmt(results[lab]["accuracy"].get(m)) for m in TABLE_ORDER]
                  + [_fmt(results[lab]["accuracy_kind"].get(m, {}).get(k)) for m, k in kinds] for lab in labels])
    md += ["", "## False-rejection rate on clean data (fraction of clean samples with a modality rejected)", ""]
    md += _table(["model", "any"] + [f"rejects {m}" for m in TABLE_ORDER],
                 [[lab, _fmt(results[lab]["false_rejection"])]
                  + [_fmt(results[lab]["false_rejection_modality"].get(m)) for m in TABLE_ORDER] for lab in labels])
    md += ["", "## Latent distance ‖z − z'_m‖₂ with modality m dropped (Fig. 3(b)), mean / median", ""]
    md += _table(["model"] + [f"drop {m}" for m in TABLE_ORDER],
                 [[lab] + [f"{_fmt(results[lab]['latent_mean'].get(m))} / {_fmt(results[lab]['latent_median'].get(m))}"
                           for m in TABLE_ORDER] for lab in labels])
    md += ["", "`–`: not measured (modality not detectable/encoded by the model, or an empty class); "
           "`n/a`: not applicable in the paper.", ""]
    path.write_text("\n".join(md))


def figures(results: Mapping[str, Mapping]) -> dict:
    """``{name: matplotlib figure}``: ``roc_<m>`` per modality any model has a curve for, and ``latent_distance``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = {}
    for m in TABLE_ORDER:
        curves = {lab: r["roc"][m] for lab, r in results.items() if m in r["roc"] and len(r["roc"][m][0])}
        if not curves:
            continue
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        for lab, (fpr, tpr) in curves.items():
            ax.plot(fpr.numpy(), tpr.numpy(), label=f"{lab} (AUROC {results[lab]['auroc'][m]:.3f})")
        ax.plot([0, 1], [0, 1], "k:", lw=0.8)
        ax.set(xlabel="false-positive rate", ylabel="true-positive rate", title=f"ROC: corrupted {m}",
               xlim=(0, 1), ylim=(0, 1.01))
        ax.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        figs[f"roc_{m}"] = fig
    fig, ax = plt.subplots(figsize=(6, 4))
    labels = list(results)
    width = 0.8 / max(len(labels), 1)
    for j, lab in enumerate(labels):
        vals = [results[lab]["latent_mean"].get(m, float("nan")) for m in TABLE_ORDER]
        ax.bar([i + j * width for i in range(len(TABLE_ORDER))], vals, width, label=lab)
    ax.set_xticks([i + width * (len(labels) - 1) / 2 for i in range(len(TABLE_ORDER))],
                  [f"drop {m}" for m in TABLE_ORDER])
    ax.set_yscale("log")
    ax.set(ylabel="mean ‖z − z'‖₂ (log scale)", title="Latent distance, one modality dropped")
    ax.legend(fontsize=7)
    fig.tight_layout()
    figs["latent_distance"] = fig
    return figs


def write_csv(path: Path, rows: Sequence[Mapping]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)

