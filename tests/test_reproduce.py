"""zoo.reproduce: the stage plan, up-front validation, the report's merging of per-policy records, an
interrupted fit / SAC stage resuming, and the whole pipeline on the tiny profile (real data, fits, SAC)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from zoo.cli import compose
from zoo.errors import ConfigError
from zoo.reproduce import Reproduction, parse_label

REPO = Path(__file__).resolve().parent.parent


def _rep(tmp_path, *overrides, profile="cpu"):
    return Reproduction(compose("reproduce", [f"profile={profile}", f"out_dir={tmp_path}", *overrides]))


def test_cpu_plan_fits_every_paper_model_seeds_and_extras_and_evaluates_each_policy_after_training(tmp_path):
    rep = _rep(tmp_path)
    names = [s.name for s in rep.stages]
    fits = [n.removeprefix("fit/") for n in names if n.startswith("fit/")]
    assert set(fits) == {"ccm", "ccm.seed1", "ccm.seed2", "mfm", "recon_ccm", "ss_ccm", "ccm_no_dist", "ccm_no_force",
                         "ccm-concat", "ccm_all10", "ccm_kl0005", "ccm_e10", "ccm_noprior", "ccm_noprior.seed1",
                         "ccm_noprior_all10", "ccm_noprior_all10.seed1", "ccm_noprior_all10.seed2"}
    assert fits.index("ss_ccm") > fits.index("recon_ccm")
    assert names[0] == "data" and names[-1] == "fidelity_policies"
    assert names.index("evaluate") > max(names.index(f"fit/{f}") for f in fits)
    # beyond the paper: Table II rows of CCM's fits under the local score, right after the paper's
    assert names.index("evaluate_score/local") == names.index("evaluate") + 1
    ccms = ["ccm", "ccm.seed1", "ccm.seed2"]
    assert rep.extra_scores == {"local": ccms, "local_novelty": [f for f in fits if f != "ss_ccm"],
                                "local_novelty-conformal": ccms, "consistency": ccms, "consistency-conformal": ccms,
                                "consistency_texture": ccms + ["mfm", "recon_ccm", "ccm_no_dist", "ccm_no_force"],
                                "consistency_texture-conformal": ccms}
    assert names.index("generalisation") == names.index("evaluate") + 8
    # each Table I policy: its SAC stage, then at once its evaluation; then pure SAC; then fidelity
    # each distilled policy (beyond the paper): after its base policy, then its own evaluation
    distilled = [f"{m}+distill-seed0" for m in ("ccm", "ccm.seed1", "ccm.seed2", "ccm+whiten", "ccm.seed1+whiten",
                                                  "ccm.seed2+whiten", "mfm", "recon_ccm", "ss_ccm", "ccm_no_dist")]
    closed = [f"{m}+closedloop-seed0" for m in ("ccm", "ccm.seed1", "ccm.seed2", "ccm+whiten", "ccm.seed1+whiten",
                                                   "ccm.seed2+whiten")]
    whitened = [f"{m}+whiten-seed0" for m in ("ccm", "ccm.seed1", "ccm.seed2")]
    noprior_all10 = ["ccm_noprior_all10", "ccm_noprior_all10.seed1", "ccm_noprior_all10.seed2"]
    corrected = [f"{m}+{v}-seed0" for v in ("corrected", "corrected_mlp", "texture", "texture_corrected", "texture_mlp")
                 for m in ("ccm", "ccm.seed1", "ccm.seed2") + (tuple(noprior_all10) if v == "texture_mlp" else ())]
    recorrected = [f"{m}+texture_corrected+correct-seed0" for m in ("ccm", "ccm.seed1", "ccm.seed2")]
    table = [f"{m}-seed0" for m in rep.profile.rl.models] + ["ccm+dropout-seed0"] + whitened + \
        ["ccm+whiten_dropout-seed0"] + distilled + closed + corrected + recorrected
    assert [p.name for p in rep.table_policies] == table
    bases = ["ccm-seed0", "ccm.seed1-seed0", "ccm.seed2-seed0"]
    whitened_bases = ["ccm+whiten-seed0", "ccm.seed1+whiten-seed0", "ccm.seed2+whiten-seed0"]
    ablations = ["mfm-seed0", "recon_ccm-seed0", "ss_ccm-seed0", "ccm_no_dist-seed0"]
    assert [p.base for p in rep.table_policies if p.distilled] == bases + whitened_bases + ablations + \
        bases + whitened_bases
    # closed-loop rounds: taught by the Table I policy, starting from its offline distillation
    ov = rep.distill_overrides(rep.policies["ccm.seed2+closedloop-seed0"])
    assert ov[0] == f"policy={tmp_path}/rl/ccm.seed2-seed0" and f"distill.init={tmp_path}/rl/ccm.seed2+distill-seed0" in ov
    assert "distill.steps=0" in ov and rep.config("distill/ccm.seed2+closedloop-seed0").distill.rounds == 3
    first = names.index(f"rl/{table[0]}")
    assert all(n.startswith("probe/") for n in names[names.index("generalisation") + 1:first])
    assert names[first:first + 2 * len(table)] == [s for p in table for s in (
        f"refit/{p.rpartition('-seed')[0]}" if p in corrected else f"correct/{p}" if p in recorrected else
        f"distill/{p}" if "+distill" in p or "+closedloop" in p else f"rl/{p}", f"rl_evaluate/{p}")]
    # the refit rows: the Table I policy itself, evaluated on its label's refit checkpoint, compensated conditions
    assert [p.base for p in rep.table_policies if p.refit] == bases * 5 + [f"{m}-seed0" for m in noprior_all10]
    ev = rep.config("rl_evaluate/ccm.seed1+corrected-seed0")
    assert list(ev.policies) == [str(tmp_path / "rl" / "ccm.seed1-seed0")]
    assert ev.representation == str(tmp_path / "refit" / "corrected" / "ccm.seed1")
    assert list(ev.conditions) == ["rgb_comp", "depth_comp", "force_comp"]
    assert rep.config("rl_evaluate/ccm.seed1-seed0").representation is None
    fit = rep.config("refit/ccm.seed2+corrected")
    assert fit.correction.fit is True and fit.refit_thresholds is False and fit.run == str(tmp_path / "models" / "ccm.seed2")
    both = rep.config("refit/ccm+texture_corrected")
    assert both.correction.fit is True and both.refit_thresholds is True and both.detection.score == "consistency_texture"
    assert rep.config("refit/ccm+texture").correction.fit is False
    bent = rep.config("refit/ccm+texture_mlp")  # the same with the correction's residual MLP
    assert bent.callbacks.correction.kind == "mlp" and both.callbacks.correction.kind == "ridge" and bent.correction.fit
    paper_mlp = rep.config("refit/ccm.seed1+corrected_mlp")  # the paper's detector, the MLP correction
    assert paper_mlp.callbacks.correction.kind == "mlp" and paper_mlp.refit_thresholds is False
    assert fit.callbacks.correction.kind == "ridge"
    assert rep.distill_overrides(rep.policies["ccm.seed1+distill-seed0"])[0] == f"policy={tmp_path}/rl/ccm.seed1-seed0"
    assert names[first + 2 * len(table):] == ["rl/ccm-pure-seed0", "fidelity_policies"]
    # every paper model has a Table I policy; CCM three representation fits; 30 trials
    assert {rep.label(p.label).model for p in rep.table_policies} >= {"ccm", "mfm", "recon_ccm", "ss_ccm",
                                                                      "ccm_no_dist", "ccm_no_force"}
    assert [p.label for p in rep.table_policies if rep.label(p.label).base == "ccm" and not p.variant] == \
        ["ccm", "ccm.seed1", "ccm.seed2"]
    assert int(rep.profile.rl.eval_trials) >= 30
    # overrides reach zoo.fit / zoo.rl.train: seed, run dir, extra model's own, detector, dropout flag
    ov = rep.fit_overrides("ccm.seed1")
    assert "seed=1" in ov and "model=ccm" in ov and f"run_dir={tmp_path / 'models' / 'ccm.seed1'}" in ov
    assert "seed=0" in rep.fit_overrides("ccm")
    extra = rep.fit_overrides("ccm_all10")
    assert extra[:2] == ["model=ccm", "fusion=poe"] and extra[-2:] == ["model.distance.drops=all",
                                                                        "model.weights.distance=10"]
    assert rep.config("fit/ccm_all10").model.distance.drops == "all"
    assert rep.config("fit/ccm_all10").model.weights.distance == 10
    assert rep.config("fit/ccm").model.distance.drops == "random"
    assert rep.config("fit/ccm_kl0005").model.weights.kl == 0.0005 and rep.config("fit/ccm").model.weights.kl == 0.05
    assert rep.config("fit/ccm_e10").trainer.max_epochs == 10 and rep.config("fit/ccm").trainer.max_epochs == 2
    assert rep.config("fit/ccm_noprior").fusion.prior_precision == 0 and rep.config("fit/ccm").fusion.prior_precision == 1
    assert "rl/ccm_noprior-seed0" in names
    both = rep.config("fit/ccm_noprior_all10.seed1")
    assert both.fusion.prior_precision == 0 and both.model.distance.drops == "all" and both.model.weights.distance == 10
    assert both.seed == 1 and "rl/ccm_noprior_all10.seed1-seed0" in names
    assert any("model.detector_checkpoint=" in o and "recon_ccm" in o for o in rep.fit_overrides("ss_ccm"))
    assert "fusion=concat" in rep.fit_overrides("ccm-concat")
    assert rep.config("rl/ccm+dropout-seed0").rl.modality_dropout == 1.0
    assert rep.config("rl/ccm-seed0").rl.modality_dropout == 0.0
    assert rep.config("rl/ccm.seed2+whiten-seed0").rl.state_norm == "whiten"
    assert rep.config("rl/ccm.seed2+whiten-seed0").run == str(tmp_path / "models" / "ccm.seed2")
    assert rep.config("rl/ccm-seed0").rl.state_norm == "none"  # the paper's rows read z as it is
    both = rep.config("rl/ccm+whiten_dropout-seed0").rl
    assert both.state_norm == "whiten" and both.modality_dropout == 1.0



def test_a_sac_variant_policy_is_distilled_into_its_own_row(tmp_path):
    rep = _rep(tmp_path, "profile.rl.distill.models=[ccm+whiten]", "profile.rl.closed_loop.models=[ccm,ccm+whiten]")
    names = [s.name for s in rep.stages]
    p = rep.policies["ccm+whiten+closedloop-seed0"]
    assert (p.label, p.variant, p.base, p.init) == ("ccm", "whiten+closed_loop", "ccm+whiten-seed0",
                                                    "ccm+whiten+distill-seed0")
    assert p.distilled and rep.policies["ccm+closedloop-seed0"].init is None  # ccm itself is not offline-distilled
    assert names.index("distill/ccm+whiten+closedloop-seed0") > names.index("distill/ccm+whiten+distill-seed0") > \
        names.index("rl_evaluate/ccm+whiten-seed0")
    assert rep.distill_overrides(p)[0] == f"policy={tmp_path}/rl/ccm+whiten-seed0"
    from zoo.reporting.rl import _row_name
    assert _row_name(rep, ("ccm", p.variant)) == "CCM + whitened-input SAC + closed-loop distilled policy †"
    assert _row_name(rep, ("ccm", "closed_loop")) == "CCM + closed-loop distilled policy †"
    assert _row_name(rep, ("ccm", "")) == "CCM"
    assert rep.config("rl/ccm-seed0").out_dir == str(tmp_path / "rl" / "ccm-seed0")
    assert rep.config("rl/ccm.seed1-seed0").run == str(tmp_path / "models" / "ccm.seed1")
    assert rep.config("rl_evaluate/ccm-seed0").rl.eval_trials == 30
    assert rep.config("rl_evaluate/ccm-seed0").rl.eval_workers == 2  # both cores, the same rows
    # names: paper rows, beyond-the-paper rows marked
    assert rep.display_name("ccm.seed2") == "CCM seed 2" and rep.display_name("ccm.seed2", seed=False) == "CCM"
    assert rep.display_name("ccm_all10").endswith("†") and rep.paper_model("ccm_all10") is None
    assert rep.paper_model("ccm.seed1") == "ccm" and rep.paper_model("ccm-concat") is None
    seeded = _rep(tmp_path, "+profile.representation_seeds.ccm_all10=[3]", "profile.rl.models=[ccm_all10.seed3]",
                  "profile.rl.distill.models=[]", "profile.rl.closed_loop.models=[]",
                  "profile.rl.refits=null", "profile.rl.correct.models=[]")
    i = seeded.labels.index("ccm_all10")  # an extra model's seeds, fitted right after it
    assert seeded.labels[i:i + 3] == ["ccm_all10", "ccm_all10.seed3", "ccm_kl0005"]
    ov = seeded.fit_overrides("ccm_all10.seed3")
    assert "seed=3" in ov and ov[-1] == "model.weights.distance=10"
    assert [p.name for p in seeded.table_policies][0] == "ccm_all10.seed3-seed0"
    paper = _rep(tmp_path, profile="paper")
    assert "experiment=paper" in paper.profile.fit_overrides and len(paper.seeds) == 3
    assert not paper.extras and not any(paper.variant_models.values()) and "ccm.seed1" not in paper.labels


def test_a_sac_variant_trains_on_a_refit_checkpoint_after_its_refit(tmp_path):
    """``profile.rl.dropout.models=[ccm+texture_corrected]``: modality-dropout SAC on CCM's checkpoint refit with
    zoo.fit's defaults (its replay holds corrected z′), evaluated on every condition there, its own Table I row."""
    rep = _rep(tmp_path, "profile.rl.dropout.models=[ccm,ccm+texture_corrected]")
    names = [s.name for s in rep.stages]
    p = rep.policies["ccm+texture_corrected+dropout-seed0"]
    assert (p.label, p.variant, p.on, p.refit, p.distilled) == ("ccm", "texture_corrected+dropout", "texture_corrected",
                                                                  False, False)
    assert p.representation == "ccm+texture_corrected" == rep.policies["ccm+texture_corrected-seed0"].representation
    assert names.count("refit/ccm+texture_corrected") == 1
    assert names.index("refit/ccm+texture_corrected") < names.index("rl/ccm+texture_corrected+dropout-seed0") < \
        names.index("rl_evaluate/ccm+texture_corrected+dropout-seed0") < names.index("rl_evaluate/ccm+texture_corrected-seed0")
    cfg = rep.config("rl/ccm+texture_corrected+dropout-seed0")
    assert cfg.run == str(tmp_path / "refit" / "texture_corrected" / "ccm") and cfg.rl.modality_dropout == 1.0
    assert rep.config("rl/ccm+dropout-seed0").run == str(tmp_path / "models" / "ccm")
    policies, representation, conditions = rep.evaluated(p)
    assert policies == [tmp_path / "rl" / "ccm+texture_corrected+dropout-seed0"] and representation is None
    assert conditions is None  # every Table I condition, on the checkpoint it was trained on
    from zoo.reporting.rl import _row_name
    assert _row_name(rep, ("ccm", p.variant)) == ("CCM + `consistency_texture` detection + learned re-fusion "
                                                  "correction + modality-dropout SAC †")
    with pytest.raises(ConfigError, match=re.escape("profile.rl.dropout.models: ['ccm+texture_corected'] name no refit")):
        _rep(tmp_path / "bad", "profile.rl.dropout.models=[ccm+texture_corected]")
    with pytest.raises(ConfigError, match=re.escape("['mfm+texture_corrected'] name no refit")):
        _rep(tmp_path / "bad", "profile.rl.dropout.models=[mfm+texture_corrected]")


def test_a_policy_is_distilled_on_a_refit_checkpoint_where_it_then_acts(tmp_path):
    """``profile.rl.closed_loop.models=[ccm.seed1+texture_corrected]``: the label's Table I policy distilled
    (closed-loop rounds) on its checkpoint refit with zoo.fit's defaults, after that refit, its own row."""
    rep = _rep(tmp_path, "profile.rl.closed_loop.models=[ccm,ccm.seed1+texture_corrected]",
               "profile.rl.distill.models=[ccm.seed1+texture_corrected]")
    names = [s.name for s in rep.stages]
    p = rep.policies["ccm.seed1+texture_corrected+closedloop-seed0"]
    assert (p.label, p.variant, p.base, p.on, p.init) == ("ccm.seed1", "texture_corrected+closed_loop",
                                                          "ccm.seed1-seed0", "texture_corrected",
                                                          "ccm.seed1+texture_corrected+distill-seed0")
    assert p.distilled and not p.refit and p.representation == "ccm.seed1+texture_corrected"
    assert names.index("rl_evaluate/ccm.seed1-seed0") < names.index("refit/ccm.seed1+texture_corrected") < \
        names.index("distill/ccm.seed1+texture_corrected+distill-seed0") < \
        names.index("distill/ccm.seed1+texture_corrected+closedloop-seed0")
    ov = rep.distill_overrides(p)
    assert ov[:3] == [f"policy={tmp_path}/rl/ccm.seed1-seed0",
                      f"out_dir={tmp_path}/rl/ccm.seed1+texture_corrected+closedloop-seed0",
                      f"representation={tmp_path}/refit/texture_corrected/ccm.seed1"]
    assert not any(o.startswith("representation=") for o in rep.distill_overrides(rep.policies["ccm+closedloop-seed0"]))
    assert rep.config("distill/ccm.seed1+texture_corrected+closedloop-seed0").distill.rounds == 3
    # it acts on the refit it was distilled on: evaluated there on every Table I condition (its own checkpoint)
    assert rep.evaluated(p) == ([tmp_path / "rl" / "ccm.seed1+texture_corrected+closedloop-seed0"], None, None)
    from zoo.reporting.rl import _row_name
    assert _row_name(rep, ("ccm", p.variant)) == ("CCM + `consistency_texture` detection + learned re-fusion "
                                                  "correction + closed-loop distilled policy †")
    with pytest.raises(ConfigError, match=re.escape("['mfm+texture_corrected'] have no policy to distil")):
        _rep(tmp_path / "bad", "profile.rl.closed_loop.models=[mfm+texture_corrected]")


def test_a_policy_is_evaluated_on_its_refit_with_the_correction_refit_on_its_own_closed_loop_frames(tmp_path):
    """``profile.rl.correct.models=[ccm.seed1+texture_corrected]``: after the Table I policy and the refit, zoo.rl.correct
    refits that checkpoint's correction on the policy's own roll-outs; the policy is evaluated there under the
    conditions that call the detector, its own representation in the fidelity stage."""
    rep = _rep(tmp_path, "profile.rl.correct.models=[ccm.seed1+texture_corrected]", "profile.rl.distill.models=[]",
               "profile.rl.closed_loop.models=[]", "profile.rl.correct.overrides=['correct.trials=5']")
    names = [s.name for s in rep.stages]
    p = rep.policies["ccm.seed1+texture_corrected+correct-seed0"]
    assert (p.label, p.variant, p.base, p.on, p.correct, p.refit, p.distilled) == (
        "ccm.seed1", "texture_corrected+correct", "ccm.seed1-seed0", "texture_corrected", True, False, False)
    assert p.evaluates_base and p.representation == "ccm.seed1+texture_corrected+correct-seed0"
    assert names.count("refit/ccm.seed1+texture_corrected") == 1
    assert names.index("rl_evaluate/ccm.seed1-seed0") < names.index("refit/ccm.seed1+texture_corrected") < \
        names.index("correct/ccm.seed1+texture_corrected+correct-seed0") < \
        names.index("rl_evaluate/ccm.seed1+texture_corrected+correct-seed0") < names.index("fidelity_policies")
    assert not any(n.startswith("rl/ccm.seed1+texture_corrected+correct") for n in names)  # no training
    cfg = rep.config("correct/ccm.seed1+texture_corrected+correct-seed0")
    assert (cfg.policy, cfg.representation, cfg.out_dir, cfg.correct.trials) == (
        str(tmp_path / "rl" / "ccm.seed1-seed0"), str(tmp_path / "refit" / "texture_corrected" / "ccm.seed1"),
        str(tmp_path / "correct" / "ccm.seed1+texture_corrected+correct-seed0"), 5)
    policies, representation, conditions = rep.evaluated(p)
    assert policies == [tmp_path / "rl" / "ccm.seed1-seed0"]
    assert representation == tmp_path / "correct" / "ccm.seed1+texture_corrected+correct-seed0" == rep.representation_dir(p)
    assert conditions == ["rgb_comp", "depth_comp", "force_comp"]
    from zoo.reporting.common import representation_name
    from zoo.reporting.rl import _row_name
    assert _row_name(rep, ("ccm", p.variant)) == ("CCM + `consistency_texture` detection + learned re-fusion "
                                                  "correction + correction refit on its closed-loop frames †")
    assert representation_name(rep, p.representation).endswith("closed-loop frames (policy seed 0) †")
    with pytest.raises(ConfigError, match=re.escape("profile.rl.correct.models: ['mfm+texture_corrected'] are not")):
        _rep(tmp_path / "bad", "profile.rl.correct.models=[mfm+texture_corrected]")
    with pytest.raises(ConfigError, match=re.escape("profile.rl.correct.models: ['ccm'] are not")):
        _rep(tmp_path / "bad", "profile.rl.correct.models=[ccm]")
    with pytest.raises(ConfigError, match=re.escape("stage correct/ccm+texture_corrected+correct-seed0 (rl_correct) does not compose")):
        _rep(tmp_path / "bad", "profile.rl.correct.models=[ccm+texture_corrected]",
             "profile.rl.correct.overrides=['correct.trails=5']")


def test_a_fidelity_record_of_a_smaller_plan_is_rerun_not_reported(tmp_path):
    """fidelity_policies measured before the plan grew or more of it was evaluated (another policy) is stale; the
    same evaluated policies' is not. A policy whose Table I evaluation has not run is not measured."""
    rep = _rep(tmp_path, "profile.rl.models=[ccm,ccm.seed1]", "profile.rl.refits=null", "profile.rl.dropout.models=[]",
               "profile.rl.whiten.models=[]", "profile.rl.whiten_dropout.models=[]", "profile.rl.distill.models=[]",
               "profile.rl.closed_loop.models=[]", "profile.rl.correct.models=[]")
    stage = next(s for s in rep.stages if s.name == "fidelity_policies")
    def record(policies):
        return {"result": {"representations": {
            lab: {"conditions": {"clean": {"lateral_mm": 1.0}, "z-rgb": {"action_change": {f"{lab}-seed0": 0.1}}}}
            for lab in policies}}}
    _write(rep, "rl_evaluate/ccm-seed0", {})
    assert rep.stale(stage, record(["ccm"])) is None  # ccm.seed1's policy is not evaluated yet: not measured
    assert [p.name for p in rep.fidelity_policies] == ["ccm-seed0"]
    _write(rep, "rl_evaluate/ccm.seed1-seed0", {})
    assert rep.stale(stage, record(["ccm", "ccm.seed1"])) is None
    assert "lacks ccm.seed1" in rep.stale(stage, record(["ccm"]))
    assert rep.stale(next(s for s in rep.stages if s.name == "data"), {"result": {}}) is None


def test_a_table_ii_record_of_fewer_models_is_rerun(tmp_path):
    """evaluate / evaluate_score records name the runs they evaluated: a plan grown since (a model or a fit
    added) reruns them, the same runs' record is kept."""
    rep = _rep(tmp_path)
    def record(runs):
        return {"result": {"models": {f"model {i}": {"run": str(r)} for i, r in enumerate(runs)}}}
    for name, runs in (("evaluate", [rep.model_dir(lab) for lab in rep.labels]),
                       ("evaluate_score/consistency_texture", [rep.score_run_dir("consistency_texture", lab)
                                                               for lab in rep.extra_scores["consistency_texture"]])):
        stage = next(s for s in rep.stages if s.name == name)
        assert len(runs) > 1 and rep.stale(stage, record(runs)) is None
        assert f"lacks ['{runs[-1].name}']" in rep.stale(stage, record(runs[:-1]))


def test_a_refit_evaluation_without_its_table_i_record_is_refused_before_any_trial(tmp_path, monkeypatch):
    """rl_evaluate/<label>+<refit> takes Normal / Not Comp. from its Table I policy's record: without that
    record the stage stops at once (one line naming it), not after its trials have run."""
    from zoo.errors import ZooError
    rep = _rep(tmp_path)
    ran = []
    monkeypatch.setattr(rep, "_rl_evaluate", lambda *a, **k: ran.append(a) or [])
    with pytest.raises(ZooError, match=re.escape("takes its normal and not-compensated rows from "
                                                 "rl_evaluate/ccm-seed0: run that stage first")):
        rep.stage_rl_evaluate(rep.policies["ccm+texture_corrected-seed0"])
    assert ran == []


def test_labels_parse_model_fusion_and_seed():
    extras = {"ccm_all10": {"model": "ccm", "fusion": "poe", "overrides": [], "name": None}}
    lab = parse_label("ccm-concat.seed3")
    assert (lab.base, lab.model, lab.fusion, lab.seed, lab.extra) == ("ccm-concat", "ccm", "concat", 3, False)
    lab = parse_label("ccm_all10.seed1", extras)
    assert (lab.base, lab.model, lab.seed, lab.extra) == ("ccm_all10", "ccm", 1, True)
    for bad in ("nope", "ccm-sum", "ccm.seedx", "ccm_all10"):
        with pytest.raises(ConfigError):
            parse_label(bad)


@pytest.mark.parametrize("override, message", [
    ("profile.models=[ccm,nope]", "unknown models"),
    ("profile.models=[ccm,ss_ccm]", "ss_ccm detects with a Recon CCM"),
    ("profile.rl.models=[mfm]", "not fitted by this profile"),
    ("profile.rl.models=[ccm.seed7]", "not fitted by this profile"),
    ("profile.rl.dropout.models=[nope]", "not fitted by this profile"),
    ("profile.rl.closed_loop.models=[mfm.seed1]", "profile.rl.closed_loop.models: ['mfm.seed1'] have no policy"),
    ("profile.rl.closed_loop.models=[mfm+whiten]", "profile.rl.closed_loop.models: ['mfm+whiten'] have no policy"),
    ("profile.rl.distill.models=[ccm+whitten]", "profile.rl.distill.models: ['ccm+whitten'] have no policy"),
    ("+profile.representation_seeds.nope=[1]", "representation_seeds: 'nope' is not fitted"),
    ("profile.representation_seeds={ccm:[0]}", "repeats a seed"),
    ("profile.extra_models.ccm_all10.model=nope", "extra_models.ccm_all10.model"),
    ("+profile.extra_models.ccm={model:ccm}", "not a paper model"),
    # typos anywhere in a stage's override list: one line naming the stage, before any stage runs
    ("profile.extra_models.ccm_all10.overrides=['model.distance.dropz=all']", "stage fit/ccm_all10"),
    ("profile.fit_overrides=['experiment=cpux']", "stage fit/ccm"),
    ("profile.rl.overrides=['rl=cpu','rl.total_frame=10']", "stage rl/ccm-seed0"),
    ("profile.rl.dropout.overrides=['rl.modality_dropuot=1.0']", "stage rl/ccm+dropout-seed0"),
    ("profile.rl.pure.overrides=['rl.demos=false','rl.bc_wieght=0']", "stage rl/ccm-pure-seed0"),
    ("+profile.evaluate.overrides=['splitt=val']", "stage evaluate"),
    ("+profile.evaluate.extra_scores.bogus=null", "detection.score: unknown score 'bogus'"),
    ("profile.evaluate.extra_scores.local=[ccm.seed1]", "profile.evaluate.extra_scores.local: ['ccm.seed1'] are not fitted"),
    ("+profile.evaluate.extra_scores.fused=null", "fused is the paper's score"),
    ("+profile.evaluate.extra_scores.local-nope=null", "unknown threshold mode 'nope' after the score"),
])
def test_bad_profiles_are_refused_in_one_line_before_any_stage(tmp_path, override, message):
    overrides = [override]
    if override.startswith("profile.rl.models"):
        overrides.append("profile.models=[ccm]")
    t = time.perf_counter()
    with pytest.raises(ConfigError, match=re.escape(message)) as err:
        _rep(tmp_path / "out", *overrides)
    assert "\n" not in str(err.value)
    assert time.perf_counter() - t < 30  # composition only: no data, no model (seconds even on a loaded CPU)
    assert not (tmp_path / "out").exists()


def test_an_extra_score_with_a_threshold_mode_refits_under_both(tmp_path, monkeypatch):
    """``<score>-<mode>``: its own stage and Table II rows; the refit composes that score and mode."""
    import zoo.reproduction.stages as stages

    rep = _rep(tmp_path, "+profile.evaluate.extra_scores.novelty-conformal=[ccm]")
    assert rep.extra_scores["novelty-conformal"] == ["ccm", "ccm.seed1", "ccm.seed2"]
    assert "evaluate_score/novelty-conformal" in [s.name for s in rep.stages]
    seen = []
    monkeypatch.setattr(stages, "refit", lambda cfg: seen.append(
        (cfg.detection.score, cfg.callbacks.thresholds.mode, Path(str(cfg.out_dir)).name)))
    monkeypatch.setattr(type(rep), "_evaluate", lambda self, runs, out, **kw: {"runs": [str(r) for r in runs]})
    out = rep.stage_evaluate_score("novelty-conformal")
    assert seen == [("novelty", "conformal", lab) for lab in ("ccm", "ccm.seed1", "ccm.seed2")]
    assert out["out"].endswith("evaluation_novelty-conformal") and out["score"] == "novelty-conformal"
    seen.clear()
    rep.stage_evaluate_score("local")  # the score alone: the configs' threshold mode
    assert {mode for _, mode, _ in seen} == {"roc"}  # configs/callbacks/default.yaml


def _row(policy, cond, rate, trials=10):
    return {"policy": policy, "representation": "x", "model": "ccm", "seed": 0, "condition": cond, "trials": trials,
            "successes": int(rate * trials), "success_rate": rate, "unstable": 0, "rejected_share": 0.5,
            "train_frames": 200}


def _write(rep, name, result):
    path = rep.record_path(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"stage": name, "kind": "x", "started": "2026-01-01T00:00:00+00:00", "wall_s": 60.0,
                                "result": result}))


def _fidelity(comp_mm, da: dict):
    conds = {"clean": (3.0, 0.0), "z-rgb": (5.0, 1.0), "z-depth": (3.5, 0.5), "z-force": (3.2, 0.4)}
    for m in ("rgb", "depth", "force"):
        conds[f"{m} Not Comp."] = (6.0, 2.0)
        conds[f"{m} Comp."] = (comp_mm, comp_mm / 2)
    return {"scale_per_mm": 0.1, "train_samples": 100, "test_samples": 50,
            "conditions": {c: {"lateral_mm": mm, "shift": s / 10, "shift_mm": s,
                               "action_change": {p: v for p, v in da.items()} if "Comp." in c else {},
                               "action_change_near_hole": {p: 2 * v for p, v in da.items()} if "Comp." in c else {}}
                           for c, (mm, s) in conds.items()}}


def test_report_merges_per_policy_records_and_ranks_the_offline_predictors(tmp_path, monkeypatch):
    """Fabricated stage records (no training): Table I mean ± std over representation × SAC seeds with n,
    the paper's row under paper models only, the beyond-the-paper rows marked, an interrupted plan
    reporting the policies evaluated so far, the fidelity tables and the Spearman correlations."""
    from zoo.report import spearman, write_report

    rep = _rep(tmp_path, "profile.rl.seeds=[0,1,2]", "profile.budget_s=60", profile="tiny")
    rates = {}  # policy → Comp. success; Δa strictly decreasing in success for CCM's policies
    for i, p in enumerate(q for q in rep.table_policies if q.name != "ccm.seed1-seed2"):  # one left unevaluated
        rates[p.name] = 0.08 * (i + 1)
        rows = [_row(p.name, c, rates[p.name]) for c in ("normal", "rgb_comp", "rgb_uncomp", "depth_comp",
                                                         "depth_uncomp", "force_comp", "force_uncomp")]
        _write(rep, f"rl_evaluate/{p.name}", {"out": str(tmp_path / "rl_evaluation" / p.name), "policy": p.name,
                                               "label": p.label, "variant": p.variant, "seed": p.seed, "rows": rows})
    models = {}
    for lab in rep.labels:
        models[lab] = {"run": str(rep.model_dir(lab)), "model": rep.label(lab).model, "samples": 50, "episodes": 4,
                       "stride": 4, "score": "fused", "threshold_mode": "conformal", "alpha": 0.01,
                       "auroc": {"rgb": 0.9, "depth": 0.99, "force": 0.8},
                       "auroc_ci": {"rgb": [0.85, 0.95], "depth": [0.98, 1.0], "force": [float("nan")] * 2},
                       "auroc_kind": {"rgb": {"occlusion": 0.7}}, "auroc_kind_ci": {"rgb": {"occlusion": [0.6, 0.8]}},
                       "accuracy": {"rgb": 0.75, "depth": 0.5, "force": 0.25}, "false_rejection": 0.1,
                       "latent_mean": {"rgb": 0.1, "depth": 0.1, "force": 0.1}, "fidelity": _fidelity(4.0, {})}
    _write(rep, "evaluate", {"out": str(tmp_path / "evaluation"), "models": models})
    gen = {"default (configs/callbacks: thresholds)": {"threshold_mode": "conformal", "alpha": 0.01, "score": "fused"},
           "roc, held-in kinds": {"threshold_mode": "roc", "alpha": None, "score": "fused"},
           "quantile (label-free)": {"threshold_mode": "quantile", "alpha": None, "score": "fused"}}
    for r in gen.values():
        r.update(accuracy_kind={"rgb": {"occlusion": 0.5, "noise": 0.25}}, false_rejection=0.01)
    _write(rep, "generalisation", {"held_in": {"rgb": ["occlusion"]}, "models": gen})
    reps = {}  # the fidelity_policies stage's keys: each label, and <label>+<variant> for a refit checkpoint
    for key in dict.fromkeys(p.representation for p in rep.table_policies):
        da = {p.name: 1.0 - rates[p.name] for p in rep.table_policies if p.name in rates and p.representation == key}
        reps[key] = _fidelity(4.0 + len(reps), da)
    _write(rep, "fidelity_policies", {"split": "test", "representations": reps})
    report = write_report(rep).read_text()

    table_i = report.split("## Table I")[1].split("\n## ")[0]
    ccm = [rates[f"{lab}-seed{s}"] * 100 for lab in ("ccm", "ccm.seed1") for s in (0, 1, 2)
           if f"{lab}-seed{s}" in rates]
    import numpy as np

    assert f"| CCM | 5 | {np.mean(ccm):.1f} ± {np.std(ccm):.1f} |" in table_i  # 2 fits × 3 seeds, one pending
    assert "| *paper CCM* | *3* | *96.7* |" in table_i
    assert "| CCM (all-drop distance ×10) † | 3 |" in table_i
    assert "| CCM + modality-dropout SAC † | 3 |" in table_i
    assert "| CCM + distilled policy † | 3 |" in table_i
    assert table_i.count("| *paper") == 1  # none under the extra, the dropout or the distilled row
    assert "| CCM + closed-loop distilled policy † | 3 |" in table_i
    assert "| CCM + learned re-fusion correction † | 3 |" in table_i  # the Table I policies on the corrected z′
    assert "Policies evaluated: 23 of 24 (not yet: ccm.seed1-seed2)" in table_i
    assert "10 trials per policy and condition" in table_i
    table_ii = report.split("## Table II")[1].split("\n## ")[0]
    # AUROC [episode-bootstrap CI] beside the paper's (none without replicates), accuracy per modality, false
    # rejection, score, threshold mode, samples / episodes, stride
    assert ("| CCM | 0.990 [0.980, 1.000] | *1.00* | 0.900 [0.850, 0.950] | *0.98* | 0.800 | *0.97* | "
            "0.500 | 0.750 | 0.250 | 0.100 | `fused` | conformal α=0.01 | 50 / 4 | 4 |") in table_ii
    assert "| CCM (all-drop distance ×10) † | 0.990 [0.980, 1.000] | – |" in table_ii  # no paper numbers
    assert "| CCM | 0.700 [0.600, 0.800] |" in table_ii  # per kind, with its interval
    assert "Detection with the fitted thresholds" not in table_ii  # folded into the main table
    assert "outside our 95% interval [0.850, 0.950]" in report  # image 0.90 vs the paper's 0.98
    gen_section = report.split("## Detection on corruption kinds held out")[1].split("\n## ")[0]
    assert "the default (conformal: a clean sample has any modality rejected with probability ≤ α = 0.01" in gen_section
    assert "ROC (Youden J) on every kind" not in gen_section
    assert "| thresholds | mode | rgb occlusion | **rgb noise** | false rejection |" in gen_section  # noise held out
    assert "| default (configs/callbacks: thresholds) | conformal α=0.01 | 0.500 | 0.250 | 0.010 |" in gen_section
    assert "| roc, held-in kinds | roc |" in gen_section and "| quantile (label-free) | quantile |" in gen_section
    fid = report.split("## Compensation fidelity")[1].split("\n## ")[0]
    assert "| CCM seed 1 | 0.1000 | 3.00 | 5.00 |" in fid and "no: rgb" in fid  # z-rgb 2 mm above clean
    assert "| CCM + learned re-fusion correction † | 0.1000 |" in fid  # from the fidelity_policies stage
    pred = report.split("## Offline predictors vs Table I")[1].split("\n## ")[0]
    assert "| ccm-seed0 | image | 4.00 | 2.00 | 0.920 | 1.840 | 8.0 | 8.0 |" in pred  # Δa, then Δa near the hole
    corrected = next(line for line in pred.splitlines() if line.startswith("| ccm+corrected-seed0 | image"))
    assert corrected.split(" | ")[2] != "4.00" and "–" not in corrected  # its own (corrected) fidelity entry
    da_row = next(line for line in pred.splitlines() if line.startswith("| action change"))
    assert "-1.00 (n=5)" in da_row  # across CCM's seeds, per modality: Δa ranks exactly as success does
    near_row = next(line for line in pred.splitlines() if line.startswith("| action change Δa near the hole"))
    assert "-1.00 (n=5)" in near_row
    assert "n too small (n=2)" in next(line for line in pred.splitlines() if line.startswith("| fixed-probe"))
    setup = report.split("## Setup")[1].split("\n## ")[0]
    assert "| RL frames per policy | 200 | 750,000 |" in setup and "| trials per condition and policy | 1 | 50 |" in setup
    assert "| policy evaluated | the best of its validation evaluations (`rl.keep_best`) | the final one |" in setup
    assert "**over the 0.0 h budget**" in setup and "| rl_train | 15 |" in setup
    for without_scipy in (False, True):  # the small fallback agrees with scipy (ties: mean ranks)
        if without_scipy:
            monkeypatch.setitem(sys.modules, "scipy.stats", None)
        assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
        assert spearman([1, 2, 2, 3], [1, 3, 2, 4]) == pytest.approx(3 / 10 ** 0.5)
        assert spearman([1, 2], [2, 1]) is None and spearman([1, 1, 1], [1, 2, 3]) is None


def test_table_i_brackets_the_columns_the_paper_marks_not_applicable(tmp_path):
    """CCM No Force never senses force: its force columns are measured but shown in brackets, with a
    note, and its paper row keeps n/a; CCM's force columns stay plain."""
    from zoo.report import write_report

    rep = _rep(tmp_path, "profile.models=[ccm,ccm_no_force]", "profile.rl.models=[ccm,ccm_no_force]",
               "profile.rl.dropout.models=[]", "profile.rl.distill.models=[]", "profile.rl.closed_loop.models=[]",
               "profile.rl.pure.models=[]", profile="tiny")
    for q in rep.table_policies:
        rows = [_row(q.name, c, 0.5) for c in ("normal", "rgb_comp", "rgb_uncomp", "depth_comp", "depth_uncomp",
                                               "force_comp", "force_uncomp")]
        _write(rep, f"rl_evaluate/{q.name}", {"out": str(tmp_path / "rl_evaluation" / q.name), "policy": q.name,
                                               "label": q.label, "variant": q.variant, "seed": q.seed, "rows": rows})
    table_i = write_report(rep).read_text().split("## Table I")[1].split("\n## ")[0]
    assert "| CCM No Force | 1 | 50.0 | 50.0 | 50.0 | 50.0 | 50.0 | (50.0) | (50.0) |" in table_i
    assert "| *paper CCM No Force* | *3* | *96.7* | *78.7* | *5.3* | *44.7* | *14.0* | n/a | n/a |" in table_i
    assert "| CCM | 1 | 50.0 | 50.0 | 50.0 | 50.0 | 50.0 | 50.0 | 50.0 |" in table_i
    assert "In brackets: a condition the paper marks n/a" in table_i


def test_interrupted_fit_and_sac_stages_resume_from_their_checkpoints(tiny_dataset_dir, tmp_path, monkeypatch, capsys):
    """A fit killed after its first epoch's checkpoint, then a SAC run killed after its 100-frame
    checkpoint: each rerun records nothing for the interrupted stage and continues from the checkpoint."""
    import lightning.pytorch as pl
    import torch

    import zoo.rl.train as rl_train

    args = [f"data_dir={tiny_dataset_dir}", f"tb_root={tmp_path / 'tb'}", "progress=false", "profile.models=[ccm]",
            "profile.representation_seeds=null", "profile.extra_models=null", "profile.rl.models=[ccm]",
            "profile.rl.dropout.models=[]", "profile.rl.pure.models=[]", "profile.generalisation=null",
            "profile.fit_overrides=['experiment=cpu','debug=fast','data.batch_size=4','logger=none',"
            "'callbacks.thresholds.max_frames=8','trainer.max_epochs=2',"
            "'callbacks.model_checkpoint.every_n_train_steps=2']"]  # a checkpoint at the end of epoch 1

    def only(rep, names):
        rep.stages = [s for s in rep.stages if s.name in names]
        return rep

    class Killed(Exception):
        pass

    # 1. the fit dies right after its first checkpoint (step 2 = epoch 1 of 2)
    save = pl.Trainer.save_checkpoint

    def save_then_die(self, *a, **kw):
        save(self, *a, **kw)
        raise Killed
    monkeypatch.setattr(pl.Trainer, "save_checkpoint", save_then_die)
    rep = only(_rep(tmp_path / "out", *args, profile="tiny"), {"data", "fit/ccm", "rl/ccm-seed0"})
    with pytest.raises(Killed):
        rep.run()
    ckpt = rep.model_dir("ccm") / "checkpoints" / "last.ckpt"
    assert torch.load(ckpt, map_location="cpu", weights_only=False)["global_step"] == 2
    assert rep.record("data") is not None and rep.record("fit/ccm") is None
    assert "Not run yet" in (tmp_path / "out" / "REPORT.md").read_text()  # the interrupted run still reports
    monkeypatch.setattr(pl.Trainer, "save_checkpoint", save)

    # 2. rerun: the fit resumes at step 2 (not from scratch); the SAC run dies after 100 of 200 frames
    fit_from = []
    trainer_fit = pl.Trainer.fit
    monkeypatch.setattr(pl.Trainer, "fit", lambda self, *a, **kw: (fit_from.append(kw.get("ckpt_path")),
                                                                    trainer_fit(self, *a, **kw))[1])
    sac_save = rl_train._save

    def sac_save_then_die(path, payload):
        sac_save(path, payload)
        raise Killed
    monkeypatch.setattr(rl_train, "_save", sac_save_then_die)
    rep = only(_rep(tmp_path / "out", *args, profile="tiny"), {"data", "fit/ccm", "rl/ccm-seed0"})
    with pytest.raises(Killed):
        rep.run()
    assert fit_from == [str(ckpt)]
    assert torch.load(ckpt, map_location="cpu", weights_only=False)["global_step"] == 4
    assert rep.record("fit/ccm") is not None and rep.record("rl/ccm-seed0") is None
    policy = torch.load(rep.policy_dir("ccm-seed0") / "checkpoints" / "last.pt", map_location="cpu",
                        weights_only=False)
    assert policy["state"]["frames"] == 100
    monkeypatch.setattr(rl_train, "_save", sac_save)

    # 3. rerun: data and fit skipped, SAC continues from 100 frames to 200
    capsys.readouterr()
    rep = only(_rep(tmp_path / "out", *args, profile="tiny"), {"data", "fit/ccm", "rl/ccm-seed0"})
    rep.run()
    out = capsys.readouterr().out
    assert "resuming from" in out and "at 100 frames" in out
    assert out.count("skipped") == 2 and len(fit_from) == 1
    summary = rep.record("rl/ccm-seed0")["result"]
    assert summary["frames"] == 200 and summary["updates"] > policy["state"]["updates"]


def _reproduce(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "zoo.reproduce", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def test_the_core_plan_trains_evaluates_reports_table_i_and_resumes(tiny_dataset_dir, tmp_path):
    """The paper's path through the tiny plan in one process chain: collect, fit CCM, Table II, Fig. 3(b), probe,
    one SAC policy and its Table I evaluation, then REPORT.md; a rerun after a lost record runs only that stage.
    (Every stage of the plan, the extras included, is the slow test below.)"""
    out = tmp_path / "out"
    args = ["profile=tiny", f"data_dir={tiny_dataset_dir}", f"out_dir={out}", f"tb_root={tmp_path / 'tb'}",
            "progress=false", "profile.representation_seeds=null", "profile.extra_models=null",
            "profile.rl.models=[ccm]",
            "only=[data,fit/ccm,evaluate,generalisation,probe/ccm,rl/ccm-seed0,rl_evaluate/ccm-seed0]"]
    r = _reproduce(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    records = sorted(p.name for p in (out / "stages").glob("*.json"))
    assert records == ["data.json", "evaluate.json", "fit__ccm.json", "generalisation.json", "probe__ccm.json",
                       "rl__ccm-seed0.json", "rl_evaluate__ccm-seed0.json"], records
    report = (out / "REPORT.md").read_text()
    for section in ("## Table I", "## Table II", "## Fig. 3(b)", "## Linear probe", "## Where ours differ"):
        assert section in report, section
    table_i = report.split("## Table I")[1].split("\n## ")[0]
    assert "| CCM | 1 |" in table_i and "*paper CCM*" in table_i
    rows = json.loads((out / "stages" / "rl_evaluate__ccm-seed0.json").read_text())["result"]["rows"]
    assert {row["condition"] for row in rows} == {"normal", "rgb_comp", "rgb_uncomp", "depth_comp", "depth_uncomp",
                                                  "force_comp", "force_uncomp"}
    assert all(row["trials"] == 1 and 0 <= row["success_rate"] <= 1 for row in rows)
    rl = json.loads((out / "stages" / "rl__ccm-seed0.json").read_text())["result"]
    assert rl["frames"] == 200 and rl["demos"] > 0

    (out / "stages" / "rl_evaluate__ccm-seed0.json").unlink()
    r = _reproduce(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert r.stdout.count("skipped") == 6 and "rl_evaluate/ccm-seed0 —" in r.stdout
    assert (out / "stages" / "rl_evaluate__ccm-seed0.json").is_file()


@pytest.mark.slow
def test_tiny_profile_runs_every_stage_writes_the_report_and_resumes(tiny_dataset_dir, tmp_path):
    out = tmp_path / "out"
    args = ["profile=tiny", f"data_dir={tiny_dataset_dir}", f"out_dir={out}", f"tb_root={tmp_path / 'tb'}",
            "progress=false"]
    r = _reproduce(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    records = sorted(p.name for p in (out / "stages").glob("*.json"))
    # data, 7 fits (ccm, ccm.seed1 and the cpu profile's five extra models), evaluate, evaluate_score/local,
    # generalisation, 3 probes, 4 × (SAC, its evaluation), a distillation and its evaluation, a closed-loop
    # distillation and its evaluation, the CCM's correction and its Table I policy evaluated on it, that correction
    # refit on the policy's closed-loop frames and the policy evaluated there, pure SAC, fidelity_policies
    assert len(records) == 32, records
    report = (out / "REPORT.md").read_text()
    for section in ("## Table I", "## Table II", "## Fig. 3(b)", "## RL learning curves", "## Compensation fidelity",
                    "## Detection on corruption kinds held out", "## Linear probe", "## Offline predictors vs Table I",
                    "## Where ours differ"):
        assert section in report, section
    assert "Not run yet" not in report
    table_i = report.split("## Table I")[1].split("\n## ")[0]
    assert "| CCM | 2 |" in table_i and "*paper CCM*" in table_i  # ccm and ccm.seed1 merged
    assert "| CCM (all-drop distance ×10) † | 1 |" in table_i and "| CCM + modality-dropout SAC † | 1 |" in table_i
    assert "| CCM + distilled policy † | 1 |" in table_i
    assert "| CCM + closed-loop distilled policy † | 1 |" in table_i
    assert "| CCM + learned re-fusion correction † | 1 |" in table_i
    assert "| CCM + learned re-fusion correction + correction refit on its closed-loop frames † | 1 |" in table_i
    assert "Policies evaluated: 8 of 8" in table_i
    assert "| CCM seed 1 |" in report.split("## Compensation fidelity")[1]
    assert "quantile (label-free)" in report and "ccm-pure-seed0" in report and "n too small" in report
    assert (out / "learning_curves.png").is_file() and (out / "latent_distance.png").is_file()
    rl = json.loads((out / "stages" / "rl__ccm-seed0.json").read_text())["result"]
    assert rl["frames"] == 200 and rl["demos"] > 0
    dropout = torch_load(out / "rl" / "ccm+dropout-seed0" / "checkpoints" / "last.pt")
    assert dropout["config"]["rl"]["modality_dropout"] == 1.0
    distilled = torch_load(out / "rl" / "ccm+distill-seed0" / "checkpoints" / "last.pt")
    assert distilled["distilled_from"] == str((out / "rl" / "ccm-seed0").resolve()) and distilled["distill"]["steps"] == 20
    assert distilled["representation_id"] == torch_load(out / "rl" / "ccm-seed0" / "checkpoints" / "last.pt")[
        "representation_id"]
    fit = torch_load(out / "models" / "ccm.seed1" / "checkpoints" / "last.ckpt")
    assert fit["hyper_parameters"]["config"]["seed"] == 1
    pure = json.loads((out / "stages" / "rl__ccm-pure-seed0.json").read_text())["result"]
    assert pure["demos"] == 0 and pure["normal"]["condition"] == "normal" and pure["normal"]["trials"] == 1
    rows = json.loads((out / "stages" / "rl_evaluate__ccm-seed0.json").read_text())["result"]["rows"]
    assert {row["condition"] for row in rows} == {"normal", "rgb_comp", "rgb_uncomp", "depth_comp", "depth_uncomp",
                                                  "force_comp", "force_uncomp"}
    fid = json.loads((out / "stages" / "fidelity_policies.json").read_text())["result"]["representations"]
    assert set(fid["ccm+corrected"]["conditions"]["rgb Comp."]["action_change"]) == {"ccm+corrected-seed0"}
    corrected = json.loads((out / "stages" / "refit__ccm+corrected.json").read_text())["result"]["correction"]
    assert corrected["lam"] == 1.0 and min(corrected["samples"].values()) >= 32
    assert set(fid["ccm"]["conditions"]["rgb Comp."]["action_change"]) == {"ccm-seed0", "ccm+dropout-seed0", "ccm+distill-seed0",
                                                                      "ccm+closedloop-seed0"}
    evaluate = json.loads((out / "stages" / "evaluate.json").read_text())["result"]["models"]
    local = json.loads((out / "stages" / "evaluate_score__local.json").read_text())["result"]
    assert [r["score"] for r in local["models"].values()] == ["local", "local"]  # both CCM fits, thresholds refit
    table_ii = report.split("## Table II")[1].split("\n## ")[0]
    assert "| CCM, `local` score † |" in table_ii and "| CCM seed 1, `local` score † |" in table_ii
    assert all("fidelity" in r and "roc" not in r for r in evaluate.values())
    closed = json.loads((out / "stages" / "distill__ccm+closedloop-seed0.json").read_text())["result"]
    assert [r["round"] for r in closed["rounds"][:2]] == [0, 1] and closed["rounds"][2]["kept"] in (0, 1)
    recorrected = json.loads((out / "stages" / "correct__ccm+corrected+correct-seed0.json").read_text())["result"]
    assert recorrected["rollouts"]["force_comp"]["trials"] == 1 and recorrected["samples"]["force"] > \
        corrected["samples"]["force"]  # the training split plus the roll-out's frames
    assert set(fid["ccm+corrected+correct-seed0"]["conditions"]["rgb Comp."]["action_change"]) == {
        "ccm+corrected+correct-seed0"}
    assert "stage 1/32 data" in r.stdout and "left" in r.stdout

    # a rerun after an interruption: finished stages are skipped, the missing one runs again
    (out / "stages" / "rl_evaluate__ccm.seed1-seed0.json").unlink()
    (out / "REPORT.md").unlink()
    r = _reproduce(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert r.stdout.count("skipped") == 31 and "stage 18/32 rl_evaluate/ccm.seed1-seed0 —" in r.stdout
    assert (out / "REPORT.md").is_file()


def torch_load(path):
    import torch

    return torch.load(path, map_location="cpu", weights_only=False)


def test_only_runs_the_named_stages_and_refuses_unknown_ones(tmp_path):
    """``only=[…]``: several processes can share one plan; ``only=[]`` just rewrites REPORT.md."""
    with pytest.raises(ConfigError, match=r"only: \['rl/nope'\] are not stages of this plan"):
        _rep(tmp_path, "only=[rl/nope]").run()
    rep = _rep(tmp_path, "only=[]", profile="tiny")
    assert rep.run() == tmp_path / "REPORT.md" and (tmp_path / "REPORT.md").is_file()
    assert not list((tmp_path / "stages").glob("*.json"))  # nothing ran
    ran = []
    rep = _rep(tmp_path, "only=[probe/ccm]", profile="tiny")
    for stage in rep.stages:  # a fabricated stage body: no work, the record is what is checked
        object.__setattr__(stage, "run", lambda name=stage.name: ran.append(name) or {"probes": {}})
    rep.run()
    assert ran == ["probe/ccm"] and [p.name for p in (tmp_path / "stages").glob("*.json")] == ["probe__ccm.json"]


def test_evaluation_results_match_their_label_however_the_out_dir_was_spelled(tmp_path):
    """A plan resumed with out_dir absolute instead of relative (or from another folder) still finds
    the evaluate stage's results by their ``…/models/<label>`` run directory."""
    from zoo.reporting.common import results_by_label

    rep = _rep(tmp_path, profile="tiny")
    models = {"CCM (poe)": {"run": "runs/reproduce/tiny/models/ccm", "auroc": 1},
              "CCM (poe) [ccm.seed1]": {"run": str(rep.model_dir("ccm.seed1")), "auroc": 2},
              "other": {"run": "runs/fit/ccm", "auroc": 3}}
    assert {lab: r["auroc"] for lab, r in results_by_label(rep, models).items()} == {"ccm": 1, "ccm.seed1": 2}


def test_setup_describes_a_refit_correction_only_where_the_refit_fits_one(tmp_path):
    """The setup line of a `+ <refit>` row names the ridge correction only for refits with
    correction.fit=true (`texture` refits the detector alone), with balanced brackets."""
    from zoo.reporting.setup import setup_section

    rep = _rep(tmp_path, "profile.rl.refits.texture.models=[ccm]", "profile.rl.refits.corrected.models=[ccm]")
    beyond = next(line for line in setup_section(rep, {}) if line.startswith("- † Beyond the paper"))
    rows = {part.split("` rows:")[0].removeprefix("`+ "): part for part in beyond.split("; `+ ")[1:]}
    assert "ridge map" not in rows["`consistency_texture` detection"]
    assert "ridge map" in rows["learned re-fusion correction"]
    assert "residual" not in rows["learned re-fusion correction"]
    assert "a ridge map plus an MLP on its residual" in rows["learned re-fusion correction with its residual MLP"]
    assert "a ridge map plus an MLP on its residual" in \
        rows["`consistency_texture` detection + learned re-fusion correction with its residual MLP"]
    assert all(part.count("(") == part.count(")") for part in rows.values())
