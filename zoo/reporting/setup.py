"""The report's setup section: profile, machine, versions, what the profile cuts relative to the
paper, its expected cost against the time budget, and the wall time per stage."""

from __future__ import annotations

from omegaconf import OmegaConf

from zoo.paper import PAPER_SETTINGS
from zoo.provenance import machine, versions
from zoo.reporting.common import VARIANT_NAMES, display_name, representation_name

__all__ = ["setup_section"]


def _distilled_name(rep, entry: str, label: str) -> str:
    """``CCM seed 1`` for a Table I policy's entry, ``CCM + whitened-input SAC`` for ``ccm+whiten``."""
    variant = entry.partition("+")[2]
    return display_name(rep, label) + (f" + {VARIANT_NAMES.get(variant, variant)}" if variant else "")


def setup_section(rep, recs) -> list[str]:
    done = [r for r in recs.values() if r]
    total = sum(r["wall_s"] for r in done)
    p = rep.profile
    seeds = OmegaConf.to_container(p.representation_seeds) if p.get("representation_seeds") else {}
    lines = ["## Setup", "",
             f"- Profile `{p.name}` (`configs/profile/{p.name}.yaml`); output `{rep.out}`.",
             f"- Machine: {machine()}.",
             "- Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()) + ".",
             f"- Representation fits: `{' '.join(p.fit_overrides)}`, seed {p.seed}"
             + "".join(f"; {display_name(rep, lab)} also with seeds {list(ss)}" for lab, ss in seeds.items())
             + "; " + f"{len(rep.labels)} fits: " + ", ".join(display_name(rep, lab) for lab in rep.labels) + ".",
             f"- RL: `{' '.join(p.rl.overrides)}`, seeds {list(rep.seeds)}; Table I policies: "
             + (", ".join(f"`{q.name}`" for q in rep.table_policies) or "none")
             + f"; {p.rl.eval_trials} evaluation trials per policy and condition.",
             f"- Stages finished: {len(done)} of {len(recs)}; their wall time adds up to "
             f"**{total / 60:.1f} min** (per stage below; a resumed run adds the stages of each invocation)."]
    beyond = [f"{display_name(rep, lab)}: `model={e['model']}` fusion {e['fusion']} + `{' '.join(e['overrides'])}`"
              for lab, e in rep.extras.items()]
    for variant, what in (("dropout", "modality-dropout SAC (`+ dropout` rows)"),
                          ("whiten", "whitened-input SAC (`+ whitened-input SAC` rows: the SAC networks read z "
                                     "PCA-whitened with the clean demo latents' statistics)"),
                          ("whiten_dropout", "whitened-input modality-dropout SAC (both of the above)"),
                          ("ema", "SAC with a weight-averaged actor (`+ weight-averaged actor` rows: an exponential "
                                  "moving average of the actor's weights is evaluated beside it at each training-time "
                                  "evaluation, and the better of the two is kept)"),
                          ("sampled", "SAC selected and evaluated with sampled actions (`+ sampled actions` rows: the "
                                      "training-time evaluations and Table I sample the policy's actions instead of "
                                      "taking its mode; the training is the same)")):
        if rep.variant_models.get(variant):
            beyond.append(what + ": `" + " ".join(p.rl[variant].overrides) + "` on "
                          + ", ".join(representation_name(rep, e) for e in rep.variant_models[variant]))
    if rep.distill_models:
        beyond.append("distilled policies (`+ distilled policy` rows: each Table I (or SAC-variant) policy fine-tuned by `zoo.rl.distill` "
                      "to act on z′ and on compensated states as on the clean z, no further SAC) `"
                      + " ".join(p.rl.distill.get("overrides") or []) + "` on "
                      + ", ".join(_distilled_name(rep, e, lab) for e, lab in rep.distill_models))
    if rep.closed_loop_models:
        beyond.append("closed-loop distilled policies (`+ closed-loop distilled policy` rows: the same, then rounds "
                      "of roll-outs in the simulator whose visited states are labelled with the original policy's "
                      "clean-z action) `" + " ".join(p.rl.closed_loop.get("overrides") or []) + "` on "
                      + ", ".join(_distilled_name(rep, e, lab) for e, lab in rep.closed_loop_models))
    for variant, spec in rep.refits.items():
        # what zoo.refit will do, read from its composed config (overrides and their defaults alike)
        refit_cfg = rep.config(f"refit/{spec['models'][0]}+{variant}")
        fits_correction = bool(refit_cfg.correction.fit)
        corrector = refit_cfg.callbacks.get("correction") or {}
        the_map = "a ridge map" + (" plus an MLP on its residual" if corrector.get("kind") == "mlp" else "")
        beyond.append(f"`+ {spec['name']}` rows: the Table I policy itself on its representation refit by `zoo.refit "
                      + " ".join(spec["overrides"]) + "` (weights unchanged"
                      + (f"; correction.fit: z′(−m) mapped onto the clean z by {the_map} fitted on the clean training "
                         "split" if fits_correction else "")
                      + "), under the compensated conditions (its other columns are the Table I policy's own, which "
                      "never call the detector) on " + ", ".join(display_name(rep, lab) for lab in spec["models"]))
    if rep.correct_models:
        beyond.append("`+ correction refit on its closed-loop frames` rows: the Table I policy itself on that refit "
                      "checkpoint with its correction refit on the training split plus the uncorrupted frames of its own "
                      "roll-outs under the compensated conditions (`" + " ".join(["zoo.rl.correct",
                                                                      *(p.rl.correct.get("overrides") or [])])
                      + "`; task seeds disjoint from Table I's) on "
                      + ", ".join(representation_name(rep, e) for e in rep.correct_models))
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
    cfgs = getattr(rep, "configs", {}) or {}
    fit = next((cfgs[f"fit/{lab}"] for lab in rep.labels if f"fit/{lab}" in cfgs), None)
    rl = next((cfgs[f"rl/{q.name}"] for q in rep.table_policies if f"rl/{q.name}" in cfgs), None)
    rows = []
    if fit is not None:
        tr = fit.trainer
        limit = tr.get("limit_train_batches")
        epochs = f"{tr.max_epochs}" + (f" (× {limit} batches)" if limit not in (None, 1.0) else "")
        rows.append(("representation epochs", epochs, PAPER_SETTINGS["epochs"]))
        rows.append(("representation batch size", fit.data.batch_size, PAPER_SETTINGS["batch_size"]))
    fits: dict[str, int] = {}
    for lab in rep.labels:
        fits[rep.label(lab).base] = fits.get(rep.label(lab).base, 0) + 1
    rows.append(("representation fits per model", ", ".join(f"{display_name(rep, b)} {n}" for b, n in fits.items()),
                 f"{PAPER_SETTINGS['representation_fits']} (not stated otherwise)"))
    if rl is not None:
        algo = "pure SAC" if not rl.rl.demos else f"demo-seeded SAC (BC weight {rl.rl.get('bc_weight', 0)})"
        rows.append(("RL algorithm", algo, PAPER_SETTINGS["rl_algorithm"]))
        rows.append(("RL frames per policy", f"{int(rl.rl.total_frames):,}", f"{PAPER_SETTINGS['rl_frames']:,}"))
        kept = "the best of its validation evaluations (`rl.keep_best`)" if rl.rl.get("keep_best") else "the final one"
        rows.append(("policy evaluated", kept, PAPER_SETTINGS["rl_policy_kept"]))
    rows.append(("SAC seeds per representation", len(rep.seeds), PAPER_SETTINGS["rl_seeds"]))
    paper_with_policy = sorted({rep.label(q.label).model for q in rep.table_policies
                                if rep.paper_model(q.label) and not q.variant})
    rows.append(("paper models with a policy", f"{len(paper_with_policy)} of 6", "6"))
    rows.append(("trials per condition and policy", int(rep.profile.rl.eval_trials), PAPER_SETTINGS["trials"]))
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
