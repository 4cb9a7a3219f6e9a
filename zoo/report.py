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

Where: :func:`write_report` here puts the sections together; they live in :mod:`zoo.reporting`
(``setup``, ``rl``: Table I and the learning curves, ``detection``: Table II, Fig. 3(b), fusion and
generalisation, ``offline``: fidelity, probe and predictors; ``common``: margins, formatting,
Spearman's ρ). The margins and :func:`spearman` are importable from here as before.
"""

from __future__ import annotations

from pathlib import Path

from zoo.reporting.common import (  # re-exported; home: zoo/reporting/common.py
    AUROC_MARGIN,
    COMP,  # noqa: F401
    MIN_POINTS,  # noqa: F401
    MOD_NAMES,  # noqa: F401
    SUCCESS_MARGIN,
    spearman,  # noqa: F401
)
from zoo.reporting.detection import (
    fusion_section,
    generalisation_section,
    latent_section,
    table_ii_section,
)
from zoo.reporting.offline import (
    PREDICTORS,  # noqa: F401 (re-exported; home: zoo/reporting/offline.py)
    fidelity_section,
    predictors_section,
    probe_section,
)
from zoo.reporting.rl import curves_section, table_i_section
from zoo.reporting.setup import setup_section


def write_report(rep) -> Path:
    """Write ``rep.out/REPORT.md`` (and its figures) for a :class:`zoo.reproduce.Reproduction`."""
    out = rep.out
    recs = {s.name: rep.record(s.name) for s in rep.stages}
    lines: list[str] = [f"# Reproduction report — profile `{rep.profile.name}`", ""]
    diffs: list[str] = []
    lines += setup_section(rep, recs)
    lines += table_i_section(rep, recs, diffs)
    lines += curves_section(rep, recs, out)
    lines += table_ii_section(rep, recs, diffs)
    lines += latent_section(rep, recs, out)
    lines += fidelity_section(rep, recs)
    lines += fusion_section(rep, recs)
    lines += generalisation_section(rep, recs)
    lines += probe_section(rep, recs)
    lines += predictors_section(rep, recs)
    lines += ["## Where ours differ from the paper", ""]
    lines += [f"- {d}" for d in diffs] or ["- (no stage results yet)"]
    lines += ["", f"Listed: AUROC gaps > {AUROC_MARGIN}, success-rate gaps > {SUCCESS_MARGIN:.0f} points. "
              "Nothing here was tuned to match the paper.", ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path
