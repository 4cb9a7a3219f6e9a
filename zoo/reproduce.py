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
   ``rl.dropout.overrides``; beyond the paper). Each lives in ``OUT/rl/<policy>``;
7. ``rl/<label>-pure-seed<S>`` — the profile's ``rl.pure`` comparison: SAC without demos (the
   paper's algorithm) on the same representation and budget, and its normal-input success rate;
8. ``fidelity_policies`` — the compensation fidelity (``zoo.fidelity``) of every representation
   with a Table I policy, with each policy's action change Δa: the offline predictors set beside
   Table I in the report.

Every stage's config (each fit, SAC and evaluation override list) is composed when the
:class:`Reproduction` is constructed, so a typo in a profile is one ``ConfigError`` line before any
stage runs. Each stage writes ``OUT/stages/<stage>.json`` (its result and wall time) when it
finishes; a rerun skips finished stages, and an interrupted fit or SAC run resumes from its
checkpoint. A progress line names the running stage with the time spent and an estimate of the
time left (finished stages' wall times per stage kind, else the profile's ``expected_s``).
``OUT/REPORT.md`` (:mod:`zoo.report`) is written at the end of every run, from the stage records.
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from zoo.errors import ConfigError
from zoo.paper import PAPER_MODELS, PAPER_NAMES, PAPER_SETTINGS  # noqa: F401 (PAPER_SETTINGS re-exported)
from zoo.provenance import machine, versions  # noqa: F401 (re-exported; home: zoo/provenance.py)

# model names a profile may list: PAPER_MODELS (the paper's six, zoo/paper.py); ``ccm-concat`` is
# added by ``fusion_comparison``
FUSIONS = ("poe", "concat")
_EXTRA_LABEL = re.compile(r"^[a-z][a-z0-9_]*$")
#: override keys that differ between otherwise equal stages (validation composes such lists once)
_PER_STAGE_KEYS = {"run_dir", "seed", "run_name", "out_dir", "run", "policies", "model.detector_checkpoint"}


@dataclass
class Stage:
    name: str                      # e.g. "fit/ccm"; its record is OUT/stages/<name with / → __>.json
    kind: str                      # key of the profile's expected_s
    run: Callable[[], dict]


@dataclass(frozen=True)
class Label:
    """A fitted representation: ``label`` = ``base`` [+ ``.seed<N>``]; ``base`` = ``name`` [+ ``-<fusion>``]."""

    label: str
    base: str                      # the label without its seed suffix: the Table I row it belongs to
    name: str                      # paper model name or extra-model label
    model: str                     # zoo model (``model=`` of zoo.fit)
    fusion: str                    # poe | concat
    seed: int | None               # None: the profile's seed
    extra: bool                    # beyond the paper (profile.extra_models)


@dataclass(frozen=True)
class Policy:
    """A SAC run: ``OUT/rl/<name>``; ``variant`` "" (Table I), "dropout" (Table I, beyond the
    paper) or "pure" (the pure-SAC comparison)."""

    name: str
    label: str
    seed: int
    variant: str = ""
    overrides: tuple[str, ...] = field(default_factory=tuple)


def _plain(node):
    from omegaconf import OmegaConf

    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def extra_models(profile) -> dict[str, dict]:
    """The profile's ``extra_models``, checked: {label: {model, fusion, overrides, name (None: from the
    model and label)}}."""
    extras = _plain(profile.get("extra_models")) or {}
    if not isinstance(extras, Mapping):
        raise ConfigError("profile.extra_models: a mapping {label: {model: <name>, overrides: [...], name: ...}}")
    out = {}
    for lab, spec in extras.items():
        where = f"profile.extra_models.{lab}"
        if not _EXTRA_LABEL.match(str(lab)) or lab in PAPER_MODELS or lab == "ccm-concat":
            raise ConfigError(f"{where}: a label of lower-case letters, digits and _ that is not a paper model "
                              f"({', '.join(PAPER_MODELS)})")
        if not isinstance(spec, Mapping) or spec.get("model") not in PAPER_MODELS:
            raise ConfigError(f"{where}.model: one of {list(PAPER_MODELS)}")
        fusion = spec.get("fusion") or "poe"
        if fusion not in FUSIONS:
            raise ConfigError(f"{where}.fusion: one of {list(FUSIONS)}")
        ov = spec.get("overrides") or []
        if isinstance(ov, str) or not all(isinstance(o, str) for o in ov):
            raise ConfigError(f"{where}.overrides: a list of zoo.fit overrides, e.g. [model.weights.distance=10]")
        out[str(lab)] = {"model": spec["model"], "fusion": fusion, "overrides": list(ov),
                         "name": str(spec["name"]) if spec.get("name") else None}
    return out


def parse_label(label: str, extras: Mapping | None = None) -> Label:
    """``ccm``, ``ccm-concat``, ``ccm.seed1``, ``<extra>``, ``<extra>.seed2`` → :class:`Label`."""
    extras = extras or {}
    base, sep, seed = str(label).partition(".seed")
    if sep and not seed.isdigit():
        raise ConfigError(f"label {label!r}: the seed suffix is .seed<N>, N a non-negative integer")
    name, _, fusion = base.partition("-")
    if name in extras:
        model, extra = extras[name]["model"], True
        if fusion:
            raise ConfigError(f"label {label!r}: an extra model sets its fusion in profile.extra_models.{name}.fusion")
        fusion = extras[name]["fusion"]
    elif name in PAPER_MODELS:
        model, extra, fusion = name, False, fusion or "poe"
        if fusion not in FUSIONS:
            raise ConfigError(f"label {label!r}: fusion {fusion!r} is not one of {list(FUSIONS)}")
    else:
        raise ConfigError(f"label {label!r}: {name!r} is neither a paper model ({', '.join(PAPER_MODELS)}) nor "
                          f"in profile.extra_models ({', '.join(extras) or 'none'})")
    return Label(str(label), base, name, model, fusion, int(seed) if sep else None, extra)


def model_labels(profile) -> list[str]:
    """Fitted labels: the profile's models (Recon CCM moved before SS CCM), ``ccm-concat``, the extra
    models, each followed by its representation seeds (``<label>.seed<N>``)."""
    models = list(profile.models)
    bad = [m for m in models if m not in PAPER_MODELS]
    if bad:
        raise ConfigError(f"profile.models: unknown models {bad}; valid: {list(PAPER_MODELS)}")
    if "ss_ccm" in models and "recon_ccm" not in models:
        raise ConfigError("profile.models: ss_ccm detects with a Recon CCM: list recon_ccm too")
    if "ss_ccm" in models and models.index("ss_ccm") < models.index("recon_ccm"):
        models.remove("ss_ccm")
        models.insert(models.index("recon_ccm") + 1, "ss_ccm")
    if profile.get("fusion_comparison", False):
        models.append("ccm-concat")
    extras = extra_models(profile)
    if any(e["model"] == "ss_ccm" for e in extras.values()) and "recon_ccm" not in models:
        raise ConfigError("profile.extra_models: an ss_ccm model detects with a Recon CCM: list recon_ccm in "
                          "profile.models")
    bases = models + list(extras)
    seeds = _plain(profile.get("representation_seeds")) or {}
    if not isinstance(seeds, Mapping):
        raise ConfigError("profile.representation_seeds: a mapping {label: [seeds]}, e.g. {ccm: [1, 2]}")
    default = int(profile.seed)
    for lab, ss in seeds.items():
        if lab not in bases:
            raise ConfigError(f"profile.representation_seeds: {lab!r} is not fitted by this profile; fitted: {bases}")
        if isinstance(ss, (str, int)) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in ss):
            raise ConfigError(f"profile.representation_seeds.{lab}: a list of non-negative integer seeds, e.g. [1, 2]")
        if default in ss or len(set(ss)) != len(ss):
            raise ConfigError(f"profile.representation_seeds.{lab}: {list(ss)} repeats a seed (the profile's own "
                              f"seed {default} is already the fit {lab!r})")
    labels = []
    for b in bases:
        labels += [b, *(f"{b}.seed{s}" for s in seeds.get(b, []))]
    return labels


class Reproduction:
    """The stage plan of one profile and its records under ``out``; every stage's config is
    composed (and so checked) here, before anything runs."""

    def __init__(self, cfg) -> None:
        from omegaconf import OmegaConf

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
        dropout = _plain(rl.get("dropout")) or {}
        pure = _plain(rl.get("pure")) or {}
        self.dropout_models = self._fitted(list(dropout.get("models") or []), "profile.rl.dropout.models")
        self.pure_models = self._fitted(list(pure.get("models") or []), "profile.rl.pure.models")
        self.table_policies = [Policy(f"{lab}-seed{s}", lab, s) for lab in self.rl_models for s in self.seeds]
        self.table_policies += [Policy(f"{lab}+dropout-seed{s}", lab, s, "dropout", tuple(dropout.get("overrides") or []))
                                for lab in self.dropout_models for s in self.seeds]
        self.pure_policies = [Policy(f"{lab}-pure-seed{s}", lab, s, "pure", tuple(pure.get("overrides") or []))
                              for lab in self.pure_models for s in self.seeds]
        self.policies = {p.name: p for p in self.table_policies + self.pure_policies}
        self.expected = OmegaConf.to_container(self.profile.expected_s)
        self.stages = self._plan()
        self.configs = self._compose_all()
        self._datamodule = None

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
        if self.profile.get("generalisation") and self.profile.generalisation.model in self.labels:
            st.append(Stage("generalisation", "generalisation", self.stage_generalisation))
        st += [Stage(f"probe/{lab}", "probe", lambda lab=lab: self.stage_probe(lab))
               for lab in dict.fromkeys(p.label for p in self.table_policies)]
        for p in self.table_policies:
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
        from hydra import initialize_config_dir
        from hydra.core.global_hydra import GlobalHydra

        from zoo.cli import CONFIG_DIR

        todo = [(f"fit/{lab}", "fit", self.fit_overrides(lab)) for lab in self.labels]
        todo.append(("evaluate", "evaluate", self.evaluate_overrides([self.model_dir(self.labels[0])], self.out)))
        for p in self.table_policies + self.pure_policies:
            todo.append((f"rl/{p.name}", "rl_train", self.rl_overrides(p)))
            conditions = ["normal"] if p.variant == "pure" else None
            todo.append((f"rl_evaluate/{p.name}", "rl_evaluate",
                         self.rl_evaluate_overrides([self.policy_dir(p.name)], self.out, conditions)))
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
        """The composed config of a fit / evaluate / rl / rl_evaluate ``stage`` of the plan."""
        if stage in self.configs:
            return self.configs[stage]
        kind, _, rest = stage.partition("/")
        if kind == "fit":
            return _compose_checked(stage, "fit", self.fit_overrides(rest))
        if kind == "rl":
            return _compose_checked(stage, "rl_train", self.rl_overrides(self.policies[rest]))
        if kind == "rl_evaluate":
            p = self.policies[rest]
            return _compose_checked(stage, "rl_evaluate", self.rl_evaluate_overrides(
                [self.policy_dir(p.name)], self.out, ["normal"] if p.variant == "pure" else None))
        raise KeyError(stage)

    def run(self) -> Path:
        from zoo.report import write_report

        self.out.mkdir(parents=True, exist_ok=True)
        log = (self.out / "reproduce.log").open("a")
        t0 = time.perf_counter()
        self._log(log, f"start profile={self.profile.name} out_dir={self.out} ({len(self.stages)} stages)")
        try:
            for i, stage in enumerate(self.stages, 1):
                if (rec := self.record(stage.name)) is not None:
                    self._log(log, f"stage {i}/{len(self.stages)} {stage.name}: done before ({rec['wall_s']:.0f} s), "
                                   "skipped")
                    continue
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

    # --- stages -------------------------------------------------------------------------------
    def datamodule(self):
        """The profile's DataModule, prepared (collected on first use) and set up; built once."""
        if self._datamodule is None:
            from hydra.utils import instantiate

            from zoo.cli import compose

            dm = instantiate(compose("fit", [f"data.dir={self.data_dir}"]).data, _convert_="all")
            dm.prepare_data()
            dm.setup()
            self._datamodule = dm
        return self._datamodule

    def stage_data(self) -> dict:
        from zoo.collect import format_summary, summarise

        dm = self.datamodule()
        summary = summarise(self.data_dir)
        env = _dataset_env_config(self.data_dir)
        return {"summary": summary, "text": format_summary(summary), "env_config": env,
                "split_episodes": {k: len(v) for k, v in dm.splits.items()},
                "split_samples": {k: len(v) for k, v in dm.datasets.items()}}

    def fit_overrides(self, label: str) -> list[str]:
        """zoo.fit overrides of ``label``: model, fusion, data, run dir, seed (the label's
        ``.seed<N>``, else the profile's), the profile's ``fit_overrides``, then an extra model's own."""
        lab = self.label(label)
        seed = int(self.profile.seed) if lab.seed is None else lab.seed
        ov = [f"model={lab.model}", f"fusion={lab.fusion}", f"data.dir={self.data_dir}",
              f"run_dir={self.model_dir(label)}", f"seed={seed}",
              f"run_name=reproduce-{self.profile.name}-{label}-seed{seed}",
              f"tb_root={self.cfg.tb_root}", *list(self.profile.fit_overrides)]
        if lab.extra:
            ov += self.extras[lab.name]["overrides"]
        if lab.model == "ss_ccm":
            detector = f"recon_ccm.seed{lab.seed}" if f"recon_ccm.seed{lab.seed}" in self.labels else "recon_ccm"
            ov.append(f"model.detector_checkpoint={self.model_dir(detector) / 'checkpoints' / 'last.ckpt'}")
        return ov

    def stage_fit(self, label: str) -> dict:
        from zoo.cli import compose
        from zoo.fit import fit

        metrics, _ = fit(compose("fit", self.fit_overrides(label)))
        return {"metrics": metrics, "run_dir": str(self.model_dir(label))}

    def evaluate_overrides(self, runs: list[Path], out: Path, fidelity: bool = True) -> list[str]:
        ev = self.profile.evaluate
        return [f"runs=[{','.join(str(r) for r in runs)}]", f"data.dir={self.data_dir}", f"out_dir={out}",
                f"split={ev.split}", f"max_batches={'null' if ev.max_batches is None else int(ev.max_batches)}",
                f"seed={int(self.profile.seed)}", f"fidelity={str(bool(fidelity)).lower()}",
                f"stride={int(ev.get('stride', 1))}", *list(self.profile.evaluate.get("overrides") or [])]

    def _evaluate(self, runs: list[Path], out: Path, kinds=None, fidelity: bool = True) -> dict:
        from zoo.cli import compose
        from zoo.evaluate import evaluate

        cfg = compose("evaluate", self.evaluate_overrides(runs, out, fidelity))
        if kinds is not None:
            from omegaconf import OmegaConf

            cfg.kinds = OmegaConf.create(kinds)
        results, _ = evaluate(cfg)
        return {label: {k: v for k, v in r.items() if k != "roc"} for label, r in results.items()}

    def stage_evaluate(self) -> dict:
        return {"out": str(self.out / "evaluation"),
                "models": self._evaluate([self.model_dir(lab) for lab in self.labels], self.out / "evaluation")}

    def stage_generalisation(self) -> dict:
        g = self.profile.generalisation
        from omegaconf import OmegaConf

        held_in = OmegaConf.to_container(g.held_in)
        base = self.model_dir(str(g.model))
        variants = {"roc-held-in": ("roc, held-in kinds", dict(mode="roc", kinds=held_in)),
                    "quantile": ("quantile (label-free)", dict(mode="quantile", kinds=held_in,
                                                               quantile=float(g.quantile)))}
        runs, names = [base], {str(base): "default (configs/callbacks: thresholds)"}
        dm = self.datamodule()
        for slug, (name, kw) in variants.items():
            run = self.out / "generalisation" / slug
            refit_thresholds(base, run, dm, **kw)
            runs.append(run)
            names[str(run)] = name
        from zoo.corruptions import ALL_KINDS  # the paper's kinds and the held-out sensor faults

        models = self._evaluate(runs, self.out / "generalisation" / "evaluation", kinds=dict(ALL_KINDS),
                                fidelity=False)
        return {"held_in": held_in, "models": {names[r["run"]]: r for r in models.values()}}

    def stage_probe(self, label: str) -> dict:
        from zoo.rl.probe import run_probe

        return run_probe(self.model_dir(label), self.data_dir, progress=self.progress)

    def rl_overrides(self, p: Policy) -> list[str]:
        """zoo.rl.train overrides of policy ``p``: the profile's ``rl.overrides``, then its variant's
        (``rl.dropout.overrides`` / ``rl.pure.overrides``)."""
        return [f"run={self.model_dir(p.label)}", f"seed={p.seed}", f"out_dir={self.policy_dir(p.name)}",
                f"run_name=reproduce-{self.profile.name}-{p.name}", f"tb_root={self.cfg.tb_root}",
                f"progress={self.progress}", *list(self.profile.rl.overrides), *p.overrides]

    def stage_rl(self, p: Policy) -> dict:
        """SAC on ``p.label``'s representation; a pure-SAC policy is then evaluated on normal inputs
        (``rl.eval_trials`` trials)."""
        from zoo.cli import compose
        from zoo.rl.train import train

        summary = train(compose("rl_train", self.rl_overrides(p)))
        summary.update(policy=p.name, label=p.label, variant=p.variant, seed=p.seed)
        if p.variant == "pure":
            summary["normal"] = self._rl_evaluate([self.policy_dir(p.name)], self.policy_dir(p.name) / "evaluation",
                                                  ["normal"])[0]
        return summary

    def stage_rl_evaluate(self, p: Policy) -> dict:
        """Table I's conditions for one policy (``OUT/rl_evaluation/<policy>``)."""
        out = self.out / "rl_evaluation" / p.name
        return {"out": str(out), "policy": p.name, "label": p.label, "variant": p.variant, "seed": p.seed,
                "rows": self._rl_evaluate([self.policy_dir(p.name)], out)}

    def rl_evaluate_overrides(self, policies: list[Path], out: Path, conditions: list[str] | None = None) -> list[str]:
        ov = [f"policies=[{','.join(str(p) for p in policies)}]", f"out_dir={out}", f"progress={self.progress}",
              *[o for o in self.profile.rl.overrides if o.startswith("rl=")],
              f"rl.eval_trials={int(self.profile.rl.eval_trials)}", *list(self.profile.rl.get("evaluate_overrides") or [])]
        if conditions is not None:
            ov.append(f"conditions=[{','.join(conditions)}]")
        return ov

    def _rl_evaluate(self, policies: list[Path], out: Path, conditions: list[str] | None = None) -> list[dict]:
        from zoo.cli import compose
        from zoo.rl.evaluate import evaluate

        return evaluate(compose("rl_evaluate", self.rl_evaluate_overrides(policies, out, conditions)))

    def fidelity_max_batches(self):
        fid = self.profile.get("fidelity") or {}
        mb = fid.get("max_batches", self.profile.evaluate.max_batches)
        return None if mb is None else int(mb)

    def stage_fidelity_policies(self) -> dict:
        """zoo.fidelity.compensation_fidelity of every representation with a Table I policy, with the
        action change Δa of each of its policies (``profile.fidelity.max_batches`` test batches, default
        ``profile.evaluate.max_batches``)."""
        from zoo.evaluate import load_run
        from zoo.fidelity import compensation_fidelity, policies_for

        dm = self.datamodule()
        split = str(self.profile.evaluate.split)
        reps = {}
        for lab in dict.fromkeys(p.label for p in self.table_policies):
            dirs = [str(self.policy_dir(p.name)) for p in self.table_policies if p.label == lab]
            model = load_run(self.model_dir(lab))
            reps[lab] = compensation_fidelity(model, dm.splits["train"], dm.splits[split],
                                              policies=policies_for(self.model_dir(lab), dirs),
                                              seed=int(self.profile.seed), max_batches=self.fidelity_max_batches(),
                                              stride=int(self.profile.evaluate.get("stride", 1)))
        return {"split": split, "representations": reps}


def _compose_checked(stage: str, config_name: str, overrides: list[str]):
    """``compose(config_name, overrides)``, any failure one ConfigError line naming the stage."""
    from zoo.cli import compose

    try:
        return compose(config_name, overrides)
    except ConfigError as err:
        raise ConfigError(f"profile: stage {stage}: {err}") from None
    except Exception as err:  # noqa: BLE001  Hydra's composition / override-parse errors
        msg = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
        raise ConfigError(f"profile: stage {stage} ({config_name}) does not compose: {msg[:400]}") from None


def refit_thresholds(run_dir: Path, out_run: Path, dm, mode: str, kinds=None, quantile: float = 0.99) -> Path:
    """Copy ``run_dir``'s checkpoint to ``out_run/checkpoints/last.ckpt`` with its OOD thresholds
    refit (``ThresholdCallback(mode, kinds, quantile)`` on the validation split of the set-up
    DataModule ``dm``, whose normaliser is set to the model's); weights unchanged."""
    import torch

    from zoo.cli import compose
    from zoo.models.detection import ThresholdCallback
    from zoo.models.registry import load_model

    src = Path(run_dir) / "checkpoints" / "last.ckpt"
    model = load_model(src)
    thr = compose("fit", []).callbacks.thresholds
    dm.normalizer.load_state_dict(model.normalizer.state_dict())
    cb = ThresholdCallback(mode=mode, quantile=quantile, kinds=kinds, seed=int(thr.seed),
                           max_batches=thr.max_batches)
    cb.fit_thresholds(model, dm.val_dataloader(), dm.train_dataloader(), model.robot_mask)
    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    ckpt["state_dict"].update({f"thresholds.{k}": v for k, v in model.thresholds.state_dict().items()})
    dst = Path(out_run) / "checkpoints" / "last.ckpt"
    dst.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, dst)
    return dst


def _dataset_env_config(data_dir: str) -> dict:
    from zoo.datamodules.hdf5 import open_dataset
    from zoo.datamodules.peg_insertion import dataset_files

    files = dataset_files(data_dir)
    if not files:
        return {}
    with open_dataset(files[0]) as f:
        return json.loads(f.attrs.get("env_config", "{}"))


def _jsonable(x):
    import numpy as np
    import torch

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
    from zoo.cli import run_hydra

    run_hydra("reproduce", _run)


if __name__ == "__main__":
    sys.exit(main())
