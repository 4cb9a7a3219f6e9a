"""``python -m zoo.reproduce profile=cpu|paper [out_dir=DIR]``: the paper's experiments end to end.

Stages, in order (``configs/reproduce.yaml``, ``configs/profile/<name>.yaml``):

1. ``data`` — the dataset in ``data_dir`` (the embedded default is collected on first use);
2. ``fit/<label>`` — every model of the paper with PoE fusion (CCM, MFM, Recon CCM, SS CCM — its
   detector is the Recon CCM fitted before it —, CCM No Dist, CCM No Force), for the fusion
   comparison CCM with ``fusion=concat`` (label ``ccm-concat``), the profile's ``extra_models``
   (beyond the paper: a model name plus overrides, under their own label), and every label again
   for each of its ``representation_seeds`` (label ``<label>.seed<N>``, fitted with ``seed=N``);
   OOD thresholds fitted after each fit (``zoo.fit``). Labels: ``<model>[-<fusion>][.seed<N>]``
   or ``<extra label>[.seed<N>]``; the fit of label L lives in ``OUT/models/L``;
3. ``evaluate`` — detection AUROC, accuracy, false rejections, latent distances and the
   compensation fidelity of every model on the test split (``zoo.evaluate``: Table II, Fig. 3(b));
   then ``evaluate_score/<score>`` for each entry of ``evaluate.extra_scores`` (beyond the paper):
   the labels' thresholds refit under that detection score (``<score>-<mode>``: and threshold
   mode; ``zoo.refit``, into
   ``OUT/detection/<score>/models/<label>``) and evaluated the same way — Table II rows marked †;
4. ``generalisation`` — the CCM's thresholds refit (a) by ROC on only the ``held_in`` corruption
   kinds and (b) label-free (a quantile of clean errors), evaluated beside the default (the fit's
   ``callbacks.thresholds``: ROC on every kind, the paper's), per kind: the held-out kinds show whether
   detection generalises;
5. ``probe/<label>`` — the linear probe from z to the peg-to-hole offset (``zoo.rl.probe``) of
   each representation that gets a Table I policy;
6. per Table I policy, ``rl/<policy>`` — SAC on its representation (``zoo.rl.train``), then at
   once ``rl_evaluate/<policy>`` — its success rates, normal and under each corrupted modality,
   compensated and not (``zoo.rl.evaluate``), so an interrupted reproduction still reports every
   policy evaluated so far. Policies: ``<label>-seed<S>`` for each of ``rl.models`` × ``rl.seeds``,
   then ``<label>+dropout-seed<S>`` for ``rl.dropout.models`` (SAC with modality-dropout replay,
   ``rl.dropout.overrides``; beyond the paper) and ``<label>+whiten-seed<S>`` for
   ``rl.whiten.models`` (SAC reading the whitened latent, ``rl.whiten.overrides``; beyond the
   paper) and ``<label>+whiten_dropout-seed<S>`` (both) and ``<label>+ema-seed<S>`` for
   ``rl.ema.models`` (the actor's weights also averaged, ``rl.actor_ema``; beyond the paper) and
   ``<label>+sampled-seed<S>`` for ``rl.sampled.models`` (selected and evaluated with sampled
   actions, ``rl.eval_stochastic``; beyond the paper) — an entry ``<label>+<refit>`` of these
   variants' ``models`` trains on the label's checkpoint refit as ``rl.refits.<refit>`` says
   (``<label>+<refit>+<variant>-seed<S>``, after that ``refit/<label>+<refit>`` stage, evaluated
   there on every condition) — then ``distill/<label>+distill-seed<S>`` for
   ``rl.distill.models`` (the Table I policy distilled, ``zoo.rl.distill``; beyond the paper), then
   ``distill/<label>+closedloop-seed<S>`` for ``rl.closed_loop.models`` (closed-loop rounds in the
   simulator, ``distill.rounds``, from that offline distillation when the plan has it; beyond the
   paper). Each lives in ``OUT/rl/<policy>``. Then, for each entry ``<v>`` of ``rl.refits`` (beyond
   the paper) and each of its ``models``, ``refit/<label>+<v>`` — the label's checkpoint refit by
   ``zoo.refit`` with the entry's ``overrides`` (other detection thresholds, the learned re-fusion
   correction; the weights unchanged), into ``OUT/refit/<v>/<label>`` — and
   ``rl_evaluate/<label>+<v>-seed<S>``: the Table I policy ``<label>-seed<S>`` itself on that
   checkpoint, under the conditions that call the detector (the others are the Table I policy's own
   rows: they never do). Last, for each entry ``<label>+<v>`` of ``rl.correct.models`` (beyond the
   paper), ``correct/<label>+<v>+correct-seed<S>`` — that refit checkpoint with its correction refit on
   the frames the Table I policy meets in closed loop (``zoo.rl.correct``, ``rl.correct.overrides``;
   into ``OUT/correct/<policy>``) — and its ``rl_evaluate``, the same way;
7. ``rl/<label>-pure-seed<S>`` — the profile's ``rl.pure`` comparison: SAC without demos (the
   paper's algorithm) on the same representation and budget, and its normal-input success rate;
8. ``fidelity_policies`` — the compensation fidelity (``zoo.fidelity``) of every representation
   with a Table I policy, with each policy's action change Δa (over every test state and the
   near-hole ones): the offline predictors set beside Table I in the report.

Every stage's config (each fit, SAC and evaluation override list) is composed when the
:class:`Reproduction` is constructed, so a typo in a profile is one ``ConfigError`` line before any
stage runs. Each stage writes ``OUT/stages/<stage>.json`` (its result and wall time) when it
finishes; a rerun skips finished stages, and an interrupted fit or SAC run resumes from its
checkpoint. A progress line names the running stage with the time spent and an estimate of the
time left (finished stages' wall times per stage kind, else the profile's ``expected_s``).
``OUT/REPORT.md`` (:mod:`zoo.report`) is written at the end of every run, from the stage records.

Where: :class:`Reproduction` here holds the plan (stages, composed configs, records, the run
loop); :mod:`zoo.reproduction.profile` parses the profile (:class:`Label`, :class:`Policy`,
:func:`parse_label`, :func:`model_labels`, :func:`extra_models`); :mod:`zoo.reproduction.stages`
implements the stages (:class:`~zoo.reproduction.stages.StageRunner`, :func:`refit_thresholds`).
Every name is importable from here as before.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from zoo.cli import CONFIG_DIR, compose, run_hydra
from zoo.errors import ConfigError
from zoo.models.detection.scores import check_score
from zoo.models.detection.thresholds import MODES
from zoo.paper import PAPER_MODELS, PAPER_NAMES, PAPER_SETTINGS  # noqa: F401 (PAPER_SETTINGS re-exported)
from zoo.provenance import machine, versions  # noqa: F401 (re-exported; home: zoo/provenance.py)
from zoo.report import write_report
from zoo.reproduction.profile import (  # noqa: F401 (re-exported; home: zoo/reproduction/profile.py)
    _EXTRA_LABEL,
    FUSIONS,
    SAC_VARIANTS,
    Label,
    Policy,
    extra_models,
    model_labels,
    parse_label,
    plain,
)
from zoo.reproduction.stages import StageRunner, refit_thresholds  # noqa: F401 (refit_thresholds re-exported)


def _distilled_variant(entry: str, how: str) -> str:
    """The variant of a policy distilled (``how``: distill | closed_loop) from ``entry``'s policy: ``how``
    for a Table I policy, ``<variant>+<how>`` for a SAC variant's (``ccm+whiten`` → ``whiten+closed_loop``)."""
    variant = entry.partition("+")[2]
    return f"{variant}+{how}" if variant else how


#: override keys that differ between otherwise equal stages (validation composes such lists once)
_PER_STAGE_KEYS = {"run_dir", "seed", "run_name", "out_dir", "run", "policies", "model.detector_checkpoint",
                   "representation", "policy"}


@dataclass
class Stage:
    name: str                      # e.g. "fit/ccm"; its record is OUT/stages/<name with / → __>.json
    kind: str                      # key of the profile's expected_s
    run: Callable[[], dict]


class Reproduction(StageRunner):
    """The stage plan of one profile and its records under ``out``; every stage's config is
    composed (and so checked) here, before anything runs."""

    def __init__(self, cfg) -> None:
        self.cfg = cfg
        self.profile = cfg.profile
        self.out = Path(cfg.out_dir)
        self.data_dir = str(cfg.data_dir)
        self.progress = bool(cfg.get("progress", True))
        self.extras = extra_models(self.profile)
        self.labels = model_labels(self.profile)
        self.parsed = {lab: parse_label(lab, self.extras) for lab in self.labels}
        rl = self.profile.rl
        self.seeds = [int(s) for s in rl.seeds]
        self.rl_models = self._fitted(list(rl.models), "profile.rl.models")
        sac_variants = {v: plain(rl.get(v)) or {} for v in SAC_VARIANTS}
        pure = plain(rl.get("pure")) or {}
        distill = plain(rl.get("distill")) or {}
        closed = plain(rl.get("closed_loop")) or {}
        self.refits = self._refits(plain(rl.get("refits")) or {})
        correct = plain(rl.get("correct")) or {}
        self.correct_models = self._correct_entries(list(correct.get("models") or []))
        # SAC with extra overrides, rows beside the Table I ones (beyond the paper): {variant: entries}, each
        # entry a label or "<label>+<refit entry>" (trained on that refit checkpoint of the label)
        self.variant_models = {v: self._sac_entries(list(sec.get("models") or []), f"profile.rl.{v}.models")
                               for v, sec in sac_variants.items()}
        self.distill_models = self._policy_models(distill, "distill")
        self.closed_loop_models = self._policy_models(closed, "closed_loop")
        self.pure_models = self._fitted(list(pure.get("models") or []), "profile.rl.pure.models")
        self.table_policies = [Policy(f"{lab}-seed{s}", lab, s) for lab in self.rl_models for s in self.seeds]
        for v, entries in self.variant_models.items():
            for e in entries:
                lab, _, on = e.partition("+")
                self.table_policies += [Policy(f"{e}+{v}-seed{s}", lab, s, f"{on}+{v}" if on else v,
                                               tuple(sac_variants[v].get("overrides") or []), on=on or None)
                                        for s in self.seeds]
        # a distilled entry is a label (its Table I policy) or "<label>+<SAC variant>" (that variant's policy);
        # the distilled policy's variant says both ("whiten+distill"), so it gets its own Table I row
        self.table_policies += [self._distilled(e, lab, s, "distill", distill) for e, lab in self.distill_models
                                for s in self.seeds]
        # closed-loop rounds start from the offline distillation of the same policy when the plan has one
        offline = [e for e, _ in self.distill_models]
        self.table_policies += [self._distilled(e, lab, s, "closed_loop", closed, offline)
                                for e, lab in self.closed_loop_models for s in self.seeds]
        # the Table I policy itself, evaluated on its representation refit (thresholds, re-fusion correction)
        self.table_policies += [Policy(f"{lab}+{v}-seed{s}", lab, s, v, tuple(spec["overrides"]), base=f"{lab}-seed{s}",
                                       refit=True)
                                for v, spec in self.refits.items() for lab in spec["models"] for s in self.seeds]
        # ... and on such a refit with its correction refit on the frames that policy meets (zoo.rl.correct)
        self.table_policies += [Policy(f"{e}+correct-seed{s}", e.partition("+")[0], s, f"{e.partition('+')[2]}+correct",
                                       tuple(correct.get("overrides") or []), base=f"{e.partition('+')[0]}-seed{s}",
                                       on=e.partition("+")[2], correct=True)
                                for e in self.correct_models for s in self.seeds]
        self.pure_policies = [Policy(f"{lab}-pure-seed{s}", lab, s, "pure", tuple(pure.get("overrides") or []))
                              for lab in self.pure_models for s in self.seeds]
        self.policies = {p.name: p for p in self.table_policies + self.pure_policies}
        self.extra_scores = self._extra_scores()
        self.expected = OmegaConf.to_container(self.profile.expected_s)
        self.stages = self._plan()
        self.configs = self._compose_all()
        self._datamodule = None

    def _extra_scores(self) -> dict[str, list[str]]:
        """``profile.evaluate.extra_scores`` ({detection score: labels without their seed, e.g. ``ccm``
        for ccm, ccm.seed1, ccm.seed2; null: every fitted label but SS CCM, which detects with its
        Recon CCM; []: none, no stage}) → {score: fitted labels}: Table II rows beyond the paper,
        each label's thresholds refit under that score (``zoo.refit``) and evaluated like the paper's rows. A key
        ``<score>-<mode>`` (e.g. ``novelty-conformal``) also refits under that threshold mode."""
        extra = plain(self.profile.evaluate.get("extra_scores")) or {}
        if not isinstance(extra, dict):
            raise ConfigError(f"profile.evaluate.extra_scores: a mapping {{score: labels or null}}, got {extra!r}")
        out, bases = {}, {self.label(lab).base for lab in self.labels}
        for score, labels in extra.items():
            base, _, mode = str(score).partition("-")
            check_score(base)
            if mode and mode not in MODES:
                raise ConfigError(f"profile.evaluate.extra_scores.{score}: unknown threshold mode {mode!r} after the "
                                  f"score; valid modes: {list(MODES)} (or the score alone: the configs' mode)")
            if score == "fused":
                raise ConfigError("profile.evaluate.extra_scores: fused is the paper's score (the evaluate stage's rows)")
            if labels is None:
                out[str(score)] = [lab for lab in self.labels if self.label(lab).model != "ss_ccm"]
                continue
            if not labels:  # [] (e.g. a profile switching off an inherited entry): no stage
                continue
            if bad := [b for b in labels if b not in bases]:
                raise ConfigError(f"profile.evaluate.extra_scores.{score}: {bad} are not fitted by this profile; "
                                  f"fitted (without seeds): {sorted(bases)}")
            out[str(score)] = [lab for lab in self.labels if self.label(lab).base in labels]
        return out

    def _policy_models(self, section: dict, key: str) -> list[tuple[str, str]]:
        """``profile.rl.<key>.models``: [(entry, label)] of the policies to distil, each entry a label with
        a Table I policy, ``<label>+<variant>`` with a policy of that SAC variant, or ``<label>+<refit
        entry>`` (the label's Table I policy distilled on that refit checkpoint, where it then acts)."""
        out, bad = [], []
        for entry in list(section.get("models") or []):
            lab, _, variant = str(entry).partition("+")
            ok = (lab in self.variant_models.get(variant, []) or lab in self.refits.get(variant, {}).get("models", [])
                  if variant else lab in self.rl_models)
            (out if ok else bad).append((str(entry), lab))
        if bad:
            raise ConfigError(f"profile.rl.{key}.models: {[e for e, _ in bad]} have no policy to distil (Table I: "
                              f"profile.rl.models {self.rl_models}; a SAC variant's: <label>+<variant> with the label "
                              f"in profile.rl.<variant>.models; on a refit: <label>+<entry> with the label in "
                              f"profile.rl.refits.<entry>.models)")
        return out

    def _distilled(self, entry: str, label: str, seed: int, how: str, section: dict, offline=()) -> Policy:
        """The ``how`` (distill | closed_loop) policy of a distilled ``entry``; a closed-loop one starts from
        the same entry's offline distillation when ``offline`` lists it. On a refit entry the base is the
        label's Table I policy and the distillation runs (and the result acts) on that refit checkpoint."""
        on = entry.partition("+")[2] if entry.partition("+")[2] in self.refits else None
        return Policy(f"{entry}+{'closedloop' if how == 'closed_loop' else how}-seed{seed}", label, seed,
                      _distilled_variant(entry, how), tuple(section.get("overrides") or []),
                      base=f"{label if on else entry}-seed{seed}", on=on,
                      init=f"{entry}+distill-seed{seed}" if entry in offline else None)

    def _refits(self, refits: dict) -> dict[str, dict]:
        """``profile.rl.refits`` ({variant: {models, overrides, name}}), checked: each model a label with a
        Table I policy, overrides a list of zoo.refit overrides, the variant a new name."""
        if not isinstance(refits, dict):
            raise ConfigError("profile.rl.refits: a mapping {variant: {models: [...], overrides: [...], name: ...}}")
        taken = {*SAC_VARIANTS, "distill", "closed_loop", "closedloop", "pure", "correct"}
        out = {}
        for v, spec in refits.items():
            where = f"profile.rl.refits.{v}"
            if not _EXTRA_LABEL.match(str(v)) or v in taken:
                raise ConfigError(f"{where}: a name of lower-case letters, digits and _ that is not one of {sorted(taken)}")
            spec = spec or {}
            ov = spec.get("overrides") or []
            if isinstance(ov, str) or not all(isinstance(o, str) for o in ov):
                raise ConfigError(f"{where}.overrides: a list of zoo.refit overrides, e.g. [correction.fit=true]")
            models = self._fitted(list(spec.get("models") or []), f"{where}.models")
            if bad := [lab for lab in models if lab not in self.rl_models]:
                raise ConfigError(f"{where}.models: {bad} have no Table I policy to evaluate (profile.rl.models "
                                  f"{self.rl_models})")
            if models:
                out[str(v)] = {"models": models, "overrides": list(ov), "name": str(spec.get("name") or v)}
        return out

    def _correct_entries(self, entries: list[str]) -> list[str]:
        """``profile.rl.correct.models``: ``<label>+<refit entry>`` with the label in
        ``profile.rl.refits.<refit entry>.models`` (its Table I policy, evaluated on that refit)."""
        entries = [str(e) for e in entries]
        bad = [e for e in entries if e.partition("+")[0] not in self.refits.get(e.partition("+")[2], {}).get("models", [])]
        if bad:
            raise ConfigError(f"profile.rl.correct.models: {bad} are not <label>+<refit entry> with the label in "
                              "profile.rl.refits.<entry>.models; refits: "
                              + (", ".join(f"{v} {spec['models']}" for v, spec in self.refits.items()) or "none"))
        return entries

    def _sac_entries(self, entries: list[str], key: str) -> list[str]:
        """``profile.rl.<SAC variant>.models``: fitted labels, or ``<label>+<refit entry>`` with the label in
        ``profile.rl.refits.<refit entry>.models`` (the SAC variant trained on that refit checkpoint)."""
        entries = [str(e) for e in entries]
        self._fitted([e.partition("+")[0] for e in entries], key)
        bad = [e for e in entries
               if "+" in e and e.partition("+")[0] not in self.refits.get(e.partition("+")[2], {}).get("models", [])]
        if bad:
            raise ConfigError(f"{key}: {bad} name no refit of that label; refits: "
                              + (", ".join(f"{v} {spec['models']}" for v, spec in self.refits.items()) or "none")
                              + " (profile.rl.refits)")
        return entries

    def _refit_of(self, representation: str) -> Policy:
        """The refit policy whose stage makes ``representation`` (``<label>+<refit entry>``)."""
        return next(q for q in self.table_policies if q.refit and q.representation == representation)

    def _fitted(self, labels: list[str], key: str) -> list[str]:
        bad = [m for m in labels if m not in self.labels]
        if bad:
            raise ConfigError(f"{key}: {bad} are not fitted by this profile; fitted: {self.labels}")
        return labels

    # --- names and paths -------------------------------------------------------------------------
    def model_dir(self, label: str) -> Path:
        return self.out / "models" / label

    def policy_dir(self, name: str, seed: int | None = None) -> Path:
        """``OUT/rl/<name>`` (a policy name), or ``OUT/rl/<name>-seed<seed>``."""
        return self.out / "rl" / (name if seed is None else f"{name}-seed{seed}")

    def record_path(self, name: str) -> Path:
        return self.out / "stages" / (name.replace("/", "__") + ".json")

    def record(self, name: str) -> dict | None:
        p = self.record_path(name)
        return json.loads(p.read_text()) if p.is_file() else None

    def label(self, label: str) -> Label:
        return self.parsed.get(label) or parse_label(label, self.extras)

    def paper_model(self, label: str) -> str | None:
        """The paper model whose published numbers a label's results sit beside (None: not a paper row)."""
        lab = self.label(label)
        return None if lab.extra or lab.fusion != "poe" else lab.model

    def display_name(self, label: str, seed: bool = True) -> str:
        """``CCM``, ``CCM (concat)``, ``CCM seed 1``, ``CCM (all-drop distance ×10) †`` (beyond the paper)."""
        lab = self.label(label)
        if lab.extra:
            name = (self.extras[lab.name]["name"] or f"{PAPER_NAMES.get(lab.model, lab.model)} ({lab.name})") + " †"
        else:
            name = PAPER_NAMES.get(lab.model, lab.model) + (f" ({lab.fusion})" if "-" in lab.base else "")
        return name + (f" seed {lab.seed}" if seed and lab.seed is not None else "")

    # --- the plan -------------------------------------------------------------------------------
    def _plan(self) -> list[Stage]:
        st = [Stage("data", "data", self.stage_data)]
        st += [Stage(f"fit/{lab}", "fit", lambda lab=lab: self.stage_fit(lab)) for lab in self.labels]
        st.append(Stage("evaluate", "evaluate", self.stage_evaluate))
        st += [Stage(f"evaluate_score/{score}", "evaluate_score", lambda score=score: self.stage_evaluate_score(score))
               for score in self.extra_scores]
        if self.profile.get("generalisation") and self.profile.generalisation.model in self.labels:
            st.append(Stage("generalisation", "generalisation", self.stage_generalisation))
        st += [Stage(f"probe/{lab}", "probe", lambda lab=lab: self.stage_probe(lab))
               for lab in dict.fromkeys(p.label for p in self.table_policies)]
        refits = set()  # one refit per representation, however many seeds evaluate on it; before any SAC on it
        for p in self.table_policies:
            if p.refit_entry and p.refit_representation not in refits:
                refits.add(p.refit_representation)
                src = p if p.refit else self._refit_of(p.refit_representation)
                st.append(Stage(f"refit/{p.refit_representation}", "refit", lambda src=src: self.stage_refit(src)))
            if p.distilled:
                st.append(Stage(f"distill/{p.name}", "distill", lambda p=p: self.stage_distill(p)))
            elif p.correct:
                st.append(Stage(f"correct/{p.name}", "correct", lambda p=p: self.stage_correct(p)))
            elif not p.refit:
                st.append(Stage(f"rl/{p.name}", "rl_train", lambda p=p: self.stage_rl(p)))
            st.append(Stage(f"rl_evaluate/{p.name}", "rl_evaluate", lambda p=p: self.stage_rl_evaluate(p)))
        st += [Stage(f"rl/{p.name}", "rl_train", lambda p=p: self.stage_rl(p)) for p in self.pure_policies]
        if self.table_policies:
            st.append(Stage("fidelity_policies", "fidelity", self.stage_fidelity_policies))
        return st

    def _compose_all(self) -> dict:
        """Every fit / SAC / evaluation config of the plan, composed now: a bad override in the profile
        is one ConfigError line naming the stage, before any stage runs. Of override lists that differ
        only in per-stage paths, seeds and names, the first stage's is composed: {stage: config}
        (:meth:`config` composes any other stage's)."""
        todo = [(f"fit/{lab}", "fit", self.fit_overrides(lab)) for lab in self.labels]
        todo.append(("evaluate", "evaluate", self.evaluate_overrides([self.model_dir(self.labels[0])], self.out)))
        for p in self.table_policies + self.pure_policies:
            if p.refit:
                todo.append((f"refit/{p.representation}", "refit", self.refit_overrides(p)))
            elif p.distilled:
                todo.append((f"distill/{p.name}", "rl_distill", self.distill_overrides(p)))
            elif p.correct:
                todo.append((f"correct/{p.name}", "rl_correct", self.correct_overrides(p)))
            else:
                todo.append((f"rl/{p.name}", "rl_train", self.rl_overrides(p)))
            policies, representation, conditions = self.evaluated(p)
            todo.append((f"rl_evaluate/{p.name}", "rl_evaluate",
                         self.rl_evaluate_overrides(policies, self.out, conditions, representation)))
        configs, seen = {}, set()

        def compose_all():
            for stage, config_name, overrides in todo:
                key = (config_name, *(o for o in overrides if o.partition("=")[0] not in _PER_STAGE_KEYS))
                if key not in seen:
                    seen.add(key)
                    configs[stage] = _compose_checked(stage, config_name, overrides)

        if GlobalHydra.instance().is_initialized():  # inside the zoo.reproduce Hydra app
            compose_all()
        else:
            with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
                compose_all()
        return configs

    def config(self, stage: str):
        """The composed config of a fit / evaluate / rl / distill / refit / correct / rl_evaluate ``stage`` of the plan."""
        if stage in self.configs:
            return self.configs[stage]
        kind, _, rest = stage.partition("/")
        if kind == "fit":
            return _compose_checked(stage, "fit", self.fit_overrides(rest))
        if kind == "rl":
            return _compose_checked(stage, "rl_train", self.rl_overrides(self.policies[rest]))
        if kind == "distill":
            return _compose_checked(stage, "rl_distill", self.distill_overrides(self.policies[rest]))
        if kind == "refit":
            return _compose_checked(stage, "refit", self.refit_overrides(self._refit_of(rest)))
        if kind == "correct":
            return _compose_checked(stage, "rl_correct", self.correct_overrides(self.policies[rest]))
        if kind == "rl_evaluate":
            policies, representation, conditions = self.evaluated(self.policies[rest])
            return _compose_checked(stage, "rl_evaluate", self.rl_evaluate_overrides(
                policies, self.out, conditions, representation))
        raise KeyError(stage)

    def run(self) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        log = (self.out / "reproduce.log").open("a")
        t0 = time.perf_counter()
        only = self.only()
        self._log(log, f"start profile={self.profile.name} out_dir={self.out} ({len(self.stages)} stages"
                       + (f"; only {', '.join(sorted(only))}" if only is not None else "") + ")")
        try:
            for i, stage in enumerate(self.stages, 1):
                if only is not None and stage.name not in only:
                    continue  # another process runs it (or a later run): its record is read when it exists
                if (rec := self.record(stage.name)) is not None:
                    if (why := self.stale(stage, rec)) is None:
                        self._log(log, f"stage {i}/{len(self.stages)} {stage.name}: done before ({rec['wall_s']:.0f} s), "
                                       "skipped")
                        continue
                    self._log(log, f"stage {i}/{len(self.stages)} {stage.name}: done before, but {why}: rerun")
                left = self._eta(i - 1)
                self._log(log, f"stage {i}/{len(self.stages)} {stage.name} — {_hms(time.perf_counter() - t0)} "
                               f"elapsed, ~{_hms(left)} left")
                started = datetime.now(timezone.utc).isoformat(timespec="seconds")
                t = time.perf_counter()
                result = stage.run()
                wall = time.perf_counter() - t
                rec = {"stage": stage.name, "kind": stage.kind, "started": started, "wall_s": round(wall, 1),
                       "result": result}
                path = self.record_path(stage.name)
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(".tmp")
                tmp.write_text(json.dumps(rec, indent=1, default=_jsonable))
                tmp.replace(path)  # atomic: a stage is done only once its record is whole
                self._log(log, f"stage {i}/{len(self.stages)} {stage.name}: finished in {_hms(wall)}")
        except BaseException as err:
            # an interrupted run still reports every finished stage (Table I: every evaluated policy)
            self._log(log, f"interrupted ({type(err).__name__}); rerun the same command to resume")
            try:
                write_report(self)
            except Exception as report_err:  # noqa: BLE001
                self._log(log, f"report not written: {report_err}")
            log.close()
            raise
        report = write_report(self)
        self._log(log, f"done in {_hms(time.perf_counter() - t0)} (this run); report: {report}")
        log.close()
        return report

    @property
    def fidelity_policies(self) -> list[Policy]:
        """The Table I policies ``fidelity_policies`` measures: those whose ``rl_evaluate`` stage has run. A
        plan run in part (``only=[…]`` over some seeds or variants) measures what it evaluated; the report
        lists the stages not run, and the stage reruns once more policies are evaluated (:meth:`stale`)."""
        return [p for p in self.table_policies if self.record(f"rl_evaluate/{p.name}") is not None]

    def stale(self, stage: Stage, rec: dict) -> str | None:
        """Why a finished stage's record no longer covers the plan (None: it does). ``fidelity_policies``
        measures every representation with an evaluated Table I policy and each of its policies' action change:
        a plan grown or evaluated further since (another fit, model or policy) reruns it instead of reporting
        the old subset. ``evaluate`` and ``evaluate_score/<score>`` (Table II) evaluate a run per label: a plan
        grown since (another model or fit) reruns them too."""
        if stage.kind in ("evaluate", "evaluate_score"):
            return self._stale_table_ii(stage, rec)
        if stage.kind != "fidelity":
            return None
        want: dict[str, set] = {}
        for p in self.fidelity_policies:
            want.setdefault(p.representation, set()).add(p.name)
        have = {key: {name for c in (r.get("conditions") or {}).values() for name in (c.get("action_change") or {})}
                for key, r in ((rec.get("result") or {}).get("representations") or {}).items()}
        if have == want:
            return None
        missing = sorted(f"{k}: {sorted(v - have.get(k, set()))}" if k in have else k
                         for k, v in want.items() if v != have.get(k))
        return f"its record lacks {', '.join(missing) or 'nothing'} (or holds more)"

    def _stale_table_ii(self, stage: Stage, rec: dict) -> str | None:
        """Why a Table II record no longer covers the plan's runs (None: it evaluated exactly them)."""
        if stage.kind == "evaluate":
            want = {str(self.model_dir(lab)) for lab in self.labels}
        else:
            score = stage.name.partition("/")[2]
            want = {str(self.score_run_dir(score, lab)) for lab in self.extra_scores[score]}
        have = {str(r.get("run")) for r in ((rec.get("result") or {}).get("models") or {}).values()}
        if have == want:
            return None
        return f"its record lacks {sorted(Path(r).name for r in want - have) or 'nothing'} (or holds more)"

    def only(self) -> set[str] | None:
        """``only=[stage, …]``: the stages this run may run (None: every stage), checked against the
        plan (a typo is one ConfigError line naming the valid stages)."""
        only = self.cfg.get("only")
        if only is None:
            return None
        names = {str(s) for s in (plain(only) or [])}
        if bad := sorted(names - {s.name for s in self.stages}):
            raise ConfigError(f"only: {bad} are not stages of this plan; stages: {[s.name for s in self.stages]}")
        return names

    def expected_cost(self) -> dict[str, dict]:
        """Per stage kind: {stages, each_s (the profile's expected_s), total_s} of the whole plan."""
        out: dict[str, dict] = {}
        for s in self.stages:
            d = out.setdefault(s.kind, {"stages": 0, "each_s": float(self.expected.get(s.kind, 60)), "total_s": 0.0})
            d["stages"] += 1
            d["total_s"] += d["each_s"]
        return out

    def _eta(self, done_index: int) -> float:
        """Seconds left: per remaining stage, the mean wall time of the finished stages of its
        kind (a fit like the fits before it), else the profile's ``expected_s``."""
        walls: dict[str, list[float]] = {}
        for s in self.stages:
            if (rec := self.record(s.name)) is not None:
                walls.setdefault(s.kind, []).append(float(rec["wall_s"]))
        remaining = [s for s in self.stages[done_index:] if self.record(s.name) is None]
        return sum(sum(walls[s.kind]) / len(walls[s.kind]) if s.kind in walls
                   else float(self.expected.get(s.kind, 60)) for s in remaining)

    def _log(self, log, msg: str) -> None:
        line = f"[reproduce {datetime.now().strftime('%H:%M:%S')}] {msg}"
        print(line, flush=True)
        log.write(line + "\n")
        log.flush()


def _compose_checked(stage: str, config_name: str, overrides: list[str]):
    """``compose(config_name, overrides)``, any failure one ConfigError line naming the stage."""
    try:
        return compose(config_name, overrides)
    except ConfigError as err:
        raise ConfigError(f"profile: stage {stage}: {err}") from None
    except Exception as err:  # noqa: BLE001  Hydra's composition / override-parse errors
        msg = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
        raise ConfigError(f"profile: stage {stage} ({config_name}) does not compose: {msg[:400]}") from None


def _jsonable(x):
    if isinstance(x, torch.Tensor):
        return x.tolist()
    if isinstance(x, np.generic | np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _run(cfg) -> None:
    report = Reproduction(cfg).run()
    print(f"[reproduce] report: {report}")


def main() -> None:
    run_hydra("reproduce", _run)


if __name__ == "__main__":
    sys.exit(main())
