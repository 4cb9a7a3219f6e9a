"""What every ``REPORT.md`` section uses: the margins a difference is listed above, modality
names, cell formatting, Spearman's ρ, figures, and record lookups by reproduce label."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["AUROC_MARGIN", "COMP", "MIN_POINTS", "MOD_NAMES", "SUCCESS_MARGIN", "VARIANT_NAMES", "display_name",
           "figure_lines", "fmt", "mean_std", "representation_labels", "representation_name", "results_by_label",
           "spearman", "variant_name", "variant_suffix"]

#: AUROC gap (absolute) and success-rate gap (points) above which a difference is listed.
AUROC_MARGIN = 0.05
SUCCESS_MARGIN = 10.0
MOD_NAMES = {"depth": "depth", "rgb": "image", "force": "force"}
#: Table I's compensated condition and the fidelity condition of the same modality.
COMP = {"rgb": ("rgb_comp", "rgb Comp."), "depth": ("depth_comp", "depth Comp."), "force": ("force_comp", "force Comp.")}
#: Fewest points a rank correlation is computed from.
MIN_POINTS = 3


def fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.{digits}f}"


def display_name(rep, label: str) -> str:
    return rep.display_name(label)


def variant_name(rep, variant: str) -> str:
    """A policy variant's Table I name part: an ``rl.refits`` entry's ``name``, else :data:`VARIANT_NAMES`."""
    refits = getattr(rep, "refits", None) or {}
    return refits[variant]["name"] if variant in refits else VARIANT_NAMES.get(variant, variant)


def variant_suffix(rep, variant: str) -> str:
    """`` + <part> + <part> †`` for a ``+``-joined variant (``""``: none). A part ``<v>-seed<S>`` (a
    representation of one policy's, ``correct-seed0``) is named ``<v's name> (policy seed S)``."""
    parts = []
    for v in (v for v in variant.split("+") if v):
        v, _, seed = v.partition("-seed")
        parts.append(variant_name(rep, v) + (f" (policy seed {seed})" if seed else ""))
    return "".join(f" + {part}" for part in parts) + (" †" if parts else "")


def representation_name(rep, key: str) -> str:
    """A fidelity entry's name: a label's display name, or ``<label>+<refit variant>`` (the label's
    checkpoint refit, ``rl.refits``) as ``CCM + learned re-fusion correction †``, or
    ``<label>+<refit variant>+correct-seed<S>`` (that refit corrected on one policy's frames)."""
    label, _, variant = key.partition("+")
    return display_name(rep, label) + variant_suffix(rep, variant)


def mean_std(v: list[float], digits: int = 1) -> str:
    if not v:
        return "–"
    return f"{np.mean(v):.{digits}f}" + (f" ± {np.std(v):.{digits}f}" if len(v) > 1 else "")


def spearman(x, y) -> float | None:
    """Spearman's rank correlation of ``x`` and ``y`` (average ranks for ties); None when either is
    constant or there are fewer than :data:`MIN_POINTS` points."""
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


def figure_lines(path: Path, alt: str, size: tuple[float, float], draw) -> list[str]:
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


def representation_labels(rep) -> dict[str, str]:
    """Resolved representation checkpoint path (as SAC runs record it) → reproduce label."""
    return {str((rep.model_dir(lab) / "checkpoints" / "last.ckpt").resolve()): lab for lab in rep.labels}


def results_by_label(rep, models: dict) -> dict[str, dict]:
    """Evaluation results keyed by reproduce label (via each result's run directory ``…/models/<label>``,
    matched by that tail: a plan resumed from another folder, or with ``out_dir`` spelled absolute
    instead of relative, names the same runs differently)."""
    out = {}
    for r in models.values():
        run = Path(str(r.get("run", "")))
        if run.parent.name == "models" and run.name in rep.labels:
            out[run.name] = r
    return out


#: Table I row-name parts of a policy variant (``whiten+closed_loop``: both, in that order)
VARIANT_NAMES = {"dropout": "modality-dropout SAC", "whiten": "whitened-input SAC",
                 "whiten_dropout": "whitened-input modality-dropout SAC", "ema": "weight-averaged actor",
                 "sampled": "sampled actions",
                 "distill": "distilled policy",
                 "closed_loop": "closed-loop distilled policy",
                 "correct": "correction refit on its closed-loop frames"}
