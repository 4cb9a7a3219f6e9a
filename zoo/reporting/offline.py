"""The report's offline analyses (not in the paper): the compensation fidelity (:mod:`zoo.fidelity`),
the linear probe (:mod:`zoo.rl.probe`), and the offline predictors (fixed-probe error,
mm-equivalent shift, policy action change) beside Table I with their Spearman rank correlations."""

from __future__ import annotations

import math

import numpy as np

from zoo.fidelity import NEAR_HOLE
from zoo.reporting.common import (
    COMP,
    MIN_POINTS,
    MOD_NAMES,
    display_name,
    fmt,
    representation_name,
    results_by_label,
    spearman,
)
from zoo.reporting.rl import policy_results
from zoo.rl.probe import probe_table

__all__ = ["PREDICTORS", "fidelity_section", "predictors_section", "probe_section"]


def fidelity_section(rep, recs) -> list[str]:
    lines = ["## Compensation fidelity (test split; not in the paper)", ""]
    rec = recs.get("evaluate")
    res = results_by_label(rep, rec["result"]["models"]) if rec else {}
    fid = {lab: r["fidelity"] for lab, r in res.items() if r.get("fidelity")}
    policies = recs.get("fidelity_policies")
    # beyond the paper: the rl.refits checkpoints (and every label when the evaluate stage has not run)
    fid.update({k: v for k, v in ((policies or {}).get("result") or {}).get("representations", {}).items()
                if k not in fid})
    if not rec and not policies:
        return lines + ["Not run yet.", ""]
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
        lines.append(f"| {representation_name(rep, lab)} | {fmt(f.get('scale_per_mm'), 4)} | "
                     + " | ".join(fmt(c.get(k, {}).get("lateral_mm"), 2) for k in conds) + " | "
                     + ("yes" if not far else "no: " + ", ".join(far)) + " | "
                     + ("yes" if not worse else "no: " + ", ".join(worse)) + " |")
    shifted = [k for k in conds if k != "clean"]
    lines += ["", "Shift ‖z − z_clean‖ in mm-equivalents:", "",
              "| model | " + " | ".join(shifted) + " |", "|---|" + "---:|" * len(shifted)]
    for lab, f in fid.items():
        lines.append(f"| {representation_name(rep, lab)} | "
                     + " | ".join(fmt(f["conditions"].get(k, {}).get("shift_mm"), 2) for k in shifted) + " |")
    first = next(iter(fid.values()))
    where = (f"`{rec['result']['out']}/fidelity.md`" if rec else "") + \
        (" and " if rec and policies else "") + ("the `fidelity_policies` stage record" if policies else "")
    lines += ["", f"{first.get('train_samples', '?')} training / {first.get('test_samples', '?')} test samples "
              "per model; each policy's action change under the same conditions is in "
              f"\"Offline predictors vs Table I\". Files: {where}.", ""]
    return lines


def _predictor_points(rep, recs) -> tuple[list[dict], str]:
    """Per evaluated Table I policy and modality: the offline predictors of its compensated
    condition (fixed-probe lateral error, mm-equivalent shift, the policy's action change Δa) and
    its Comp. / Not Comp. success (%)."""
    results = policy_results(rep, recs)
    fid_rec = recs.get("fidelity_policies")
    if fid_rec:
        reps, source = fid_rec["result"]["representations"], "the `fidelity_policies` stage"
    else:
        ev = recs.get("evaluate")
        reps = {lab: r["fidelity"] for lab, r in results_by_label(rep, ev["result"]["models"]).items()
                if r.get("fidelity")} if ev else {}
        source = "the `evaluate` stage (Δa comes with `fidelity_policies`, not run yet)"
    points = []
    for p in results:
        conds = (reps.get(p.get("representation", p["label"])) or {}).get("conditions", {})
        rate = {r["condition"]: 100.0 * r["success_rate"] for r in p["rows"]}
        for m, (table_cond, fid_cond) in COMP.items():
            if table_cond not in rate:
                continue
            c = conds.get(fid_cond) or {}
            points.append({"policy": p["policy"], "label": p["label"], "row": p["row"], "modality": m,
                           "probe": c.get("lateral_mm"), "shift": c.get("shift_mm"),
                           "da": (c.get("action_change") or {}).get(p["policy"]),
                           "da_near": (c.get("action_change_near_hole") or {}).get(p["policy"]),
                           "success": rate[table_cond], "not_comp": rate.get(f"{m}_uncomp")})
    return points, source


PREDICTORS = {"probe": "fixed-probe lateral error (mm)", "shift": "shift (mm-equiv.)", "da": "action change Δa",
              "da_near": "action change Δa near the hole"}


def _rho_cell(xs: list, ys: list) -> str:
    pairs = [(x, y) for x, y in zip(xs, ys, strict=True) if x is not None and y is not None
             and math.isfinite(x) and math.isfinite(y)]
    if len(pairs) < MIN_POINTS:
        return f"n too small (n={len(pairs)})"
    rho = spearman([x for x, _ in pairs], [y for _, y in pairs])
    return f"constant (n={len(pairs)})" if rho is None else f"{rho:+.2f} (n={len(pairs)})"


def predictors_section(rep, recs) -> list[str]:
    lines = ["## Offline predictors vs Table I (not in the paper)", ""]
    points, source = _predictor_points(rep, recs)
    if not points:
        return lines + ["Not run yet (no policy evaluated).", ""]
    lines += [f"For each evaluated policy and modality: the offline predictors of its compensated condition "
              f"(`<m> Comp.`, from {source}) beside its Table I success. Probe: lateral error of the fixed "
              "clean probe; shift: ‖z − z_clean‖ in mm-equivalents (both per representation); Δa: the "
              "policy's mean ‖π(z′) − π(z)‖ on test states (1 unit = a 5 cm goal step); Δa near: the same over "
              f"the test states with {NEAR_HOLE}.", "",
              "| policy | modality | probe (mm) | shift (mm-equiv.) | Δa | Δa near | Comp. success (%) | "
              "Not Comp. success (%) |",
              "|---|---|---:|---:|---:|---:|---:|---:|"]
    for q in points:
        lines.append(f"| {q['policy']} | {MOD_NAMES[q['modality']]} | {fmt(q['probe'], 2)} | {fmt(q['shift'], 2)} | "
                     f"{fmt(q['da'], 3)} | {fmt(q['da_near'], 3)} | {fmt(q['success'], 1)} | {fmt(q['not_comp'], 1)} |")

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


def probe_section(rep, recs) -> list[str]:
    lines = ["## Linear probe: does z carry the peg-to-hole offset? (test split)", ""]
    probes = {n.removeprefix("probe/"): r["result"] for n, r in recs.items() if n.startswith("probe/") and r}
    if not probes:
        return lines + ["Not run yet.", ""]
    lines += ["Ridge regression from the frozen latent to the peg-to-hole offset, fitted on the training "
              "split. Insertion needs the peg within ~1 mm of the hole axis (1 mm clearance); the "
              "success test allows 4 mm once the peg is 2.5 cm deep.", ""]
    for lab, res in probes.items():
        lines += [f"**{display_name(rep, lab)}**", "", probe_table(res), ""]
    return lines
