"""The stages of a reproduction: what each one runs and with which overrides.

:class:`StageRunner` is the half of :class:`zoo.reproduce.Reproduction` that does the work: the
set-up DataModule, the override lists of ``zoo.fit`` / ``zoo.evaluate`` / ``zoo.rl.train`` /
``zoo.rl.evaluate`` per label and policy (the plan composes them all up front), and one
``stage_<kind>`` method per stage kind, each returning the plain dict its stage record holds.
It reads the plan's attributes (``cfg``, ``profile``, ``out``, ``data_dir``, ``progress``,
``labels``, ``extras``, ``extra_scores``, ``table_policies``) and path helpers (``model_dir``, ``policy_dir``,
``label``). :func:`refit_thresholds` is the generalisation stage's threshold refit.
"""

from __future__ import annotations

import json
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import OmegaConf

from zoo.cli import compose
from zoo.collect import format_summary, summarise
from zoo.corruptions import ALL_KINDS  # the paper's kinds and the held-out sensor faults
from zoo.datamodules.hdf5 import open_dataset
from zoo.datamodules.peg_insertion import dataset_files
from zoo.errors import ZooError
from zoo.evaluate import evaluate as evaluate_runs
from zoo.evaluation.metrics import load_run
from zoo.fidelity import compensation_fidelity, policies_for
from zoo.fit import fit
from zoo.models.detection import ThresholdCallback
from zoo.models.registry import load_model
from zoo.paper import TABLE_I_CONDITIONS
from zoo.refit import refit, save_with_thresholds
from zoo.reproduction.profile import Policy
from zoo.rl.correct import correct as correct_in_closed_loop
from zoo.rl.distill import distill as distill_policy
from zoo.rl.evaluate import CONDITIONS
from zoo.rl.evaluate import evaluate as evaluate_policies
from zoo.rl.probe import run_probe
from zoo.rl.train import train

__all__ = ["StageRunner", "refit_thresholds"]


class StageRunner:
    """Stage implementations and their override lists (a mixin of :class:`zoo.reproduce.Reproduction`)."""

    def datamodule(self):
        """The profile's DataModule, prepared (collected on first use) and set up; built once."""
        if self._datamodule is None:
            dm = instantiate(compose("fit", [f"data.dir={self.data_dir}"]).data, _convert_="all")
            dm.prepare_data()
            dm.setup()
            self._datamodule = dm
        return self._datamodule

    def stage_data(self) -> dict:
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
        metrics, _ = fit(compose("fit", self.fit_overrides(label)))
        return {"metrics": metrics, "run_dir": str(self.model_dir(label))}

    def evaluate_overrides(self, runs: list[Path], out: Path, fidelity: bool = True) -> list[str]:
        ev = self.profile.evaluate
        return [f"runs=[{','.join(str(r) for r in runs)}]", f"data.dir={self.data_dir}", f"out_dir={out}",
                f"split={ev.split}", f"max_batches={'null' if ev.max_batches is None else int(ev.max_batches)}",
                f"seed={int(self.profile.seed)}", f"fidelity={str(bool(fidelity)).lower()}",
                f"stride={int(ev.get('stride', 1))}", *list(self.profile.evaluate.get("overrides") or [])]

    def _evaluate(self, runs: list[Path], out: Path, kinds=None, fidelity: bool = True) -> dict:
        cfg = compose("evaluate", self.evaluate_overrides(runs, out, fidelity))
        if kinds is not None:
            cfg.kinds = OmegaConf.create(kinds)
        results, _ = evaluate_runs(cfg)
        return {label: {k: v for k, v in r.items() if k != "roc"} for label, r in results.items()}

    def stage_evaluate(self) -> dict:
        return {"out": str(self.out / "evaluation"),
                "models": self._evaluate([self.model_dir(lab) for lab in self.labels], self.out / "evaluation")}

    def score_run_dir(self, score: str, label: str) -> Path:
        """``OUT/detection/<score>/models/<label>``: the label's checkpoint with thresholds refit under ``score``."""
        return self.out / "detection" / score / "models" / label

    def stage_evaluate_score(self, score: str) -> dict:
        """Table II rows beyond the paper: every label of ``profile.evaluate.extra_scores[score]`` refit
        under detection score ``score`` (``zoo.refit``: the configs' threshold mode, or ``<mode>`` of a
        ``<score>-<mode>`` key; the run's data and
        normalisation, weights unchanged), then evaluated as the ``evaluate`` stage does (no fidelity:
        the weights and so the latents are the paper rows')."""
        runs = []
        base, _, mode = score.partition("-")  # "<score>-<mode>": that threshold mode, else the configs'
        for lab in self.extra_scores[score]:
            run = self.score_run_dir(score, lab)
            refit(compose("refit", [f"run={self.model_dir(lab)}", f"detection.score={base}", f"out_dir={run}",
                                    f"data.dir={self.data_dir}"] + ([f"callbacks.thresholds.mode={mode}"] if mode else [])))
            runs.append(run)
        out = self.out / f"evaluation_{score}"
        return {"out": str(out), "score": score, "models": self._evaluate(runs, out, fidelity=False)}

    def stage_generalisation(self) -> dict:
        g = self.profile.generalisation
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
        models = self._evaluate(runs, self.out / "generalisation" / "evaluation", kinds=dict(ALL_KINDS),
                                fidelity=False)
        return {"held_in": held_in, "models": {names[r["run"]]: r for r in models.values()}}

    def stage_probe(self, label: str) -> dict:
        return run_probe(self.model_dir(label), self.data_dir, progress=self.progress)

    def rl_overrides(self, p: Policy) -> list[str]:
        """zoo.rl.train overrides of policy ``p``: the profile's ``rl.overrides``, then its variant's
        (``rl.<variant>.overrides``, e.g. ``rl.dropout`` / ``rl.whiten`` / ``rl.pure``)."""
        return [f"run={self.representation_dir(p)}", f"seed={p.seed}", f"out_dir={self.policy_dir(p.name)}",
                f"run_name=reproduce-{self.profile.name}-{p.name}", f"tb_root={self.cfg.tb_root}",
                f"progress={self.progress}", *list(self.profile.rl.overrides), *p.overrides]

    def stage_rl(self, p: Policy) -> dict:
        """SAC on ``p.label``'s representation; a pure-SAC policy is then evaluated on normal inputs
        (``rl.eval_trials`` trials)."""
        summary = train(compose("rl_train", self.rl_overrides(p)))
        summary.update(policy=p.name, label=p.label, variant=p.variant, seed=p.seed)
        if p.variant == "pure":
            summary["normal"] = self._rl_evaluate([self.policy_dir(p.name)], self.policy_dir(p.name) / "evaluation",
                                                  ["normal"])[0]
        return summary

    def distill_overrides(self, p: Policy) -> list[str]:
        """zoo.rl.distill overrides of the distilled policy ``p``: its base policy; for a closed-loop
        one with an ``init``, that distillation's overrides (the same inputs, stride and seed), its
        actor and encoded states (its offline steps done); then the variant's ``overrides``. Distilled on
        a refit (``p.on``): that checkpoint as its ``representation``."""
        init = [] if not p.init else [*self.policies[p.init].overrides, f"distill.init={self.policy_dir(p.init)}",
                                      f"distill.states={self.policy_dir(p.init)}", "distill.steps=0"]
        on_refit = [f"representation={self.refit_dir(p)}"] if p.on else []
        return [f"policy={self.policy_dir(p.base)}", f"out_dir={self.policy_dir(p.name)}", *on_refit, *init,
                *p.overrides]

    def stage_distill(self, p: Policy) -> dict:
        """Policy ``p.base`` distilled on its representation's training states (zoo.rl.distill)."""
        summary = distill_policy(compose("rl_distill", self.distill_overrides(p)))
        summary.pop("curve", None)
        summary.update(policy=p.name, label=p.label, variant=p.variant, seed=p.seed, base=p.base)
        return summary

    #: Table I's conditions that call the detector (and so the refit thresholds and correction)
    DETECTOR_CONDITIONS = tuple(c for c in TABLE_I_CONDITIONS if CONDITIONS[c][0] == "compensated")

    def refit_dir(self, p: Policy) -> Path:
        """``OUT/refit/<entry>/<label>``: policy ``p``'s representation refit as ``rl.refits.<entry>`` says
        (``p.refit_entry``)."""
        return self.out / "refit" / p.refit_entry / p.label

    def correct_dir(self, p: Policy) -> Path:
        """``OUT/correct/<policy>``: the refit checkpoint with its correction refit on ``p.base``'s closed-loop frames."""
        return self.out / "correct" / p.name

    def representation_dir(self, p: Policy) -> Path:
        """The run policy ``p`` is trained (or, refit or corrected, evaluated) on: its label's fit, the refit of it,
        or that refit corrected on the policy's own frames."""
        if p.correct:
            return self.correct_dir(p)
        return self.refit_dir(p) if p.refit_entry else self.model_dir(p.label)

    def refit_overrides(self, p: Policy) -> list[str]:
        """zoo.refit overrides of ``refit/<label>+<variant>``: the label's run, then the entry's ``overrides``."""
        return [f"run={self.model_dir(p.label)}", f"out_dir={self.refit_dir(p)}", f"data.dir={self.data_dir}",
                *p.overrides]

    def stage_refit(self, p: Policy) -> dict:
        """``p.label``'s checkpoint refit (zoo.refit): thresholds and / or the re-fusion correction."""
        dst = refit(compose("refit", self.refit_overrides(p)))
        record = json.loads((dst.parent.parent / "refit.json").read_text())
        return {"label": p.label, "variant": p.variant, "out": str(dst.parent.parent), "score": record.get("score"),
                "correction": record.get("correction")}

    def correct_overrides(self, p: Policy) -> list[str]:
        """zoo.rl.correct overrides of ``correct/<p>``: the Table I policy on its refit, then ``rl.correct.overrides``."""
        return [f"policy={self.policy_dir(p.base)}", f"representation={self.refit_dir(p)}",
                f"out_dir={self.correct_dir(p)}", f"data_dir={self.data_dir}", *p.overrides]

    def stage_correct(self, p: Policy) -> dict:
        """``p.base``'s refit checkpoint with the correction refit on that policy's closed-loop frames."""
        record = correct_in_closed_loop(compose("rl_correct", self.correct_overrides(p)))
        return {"policy": p.name, "label": p.label, "variant": p.variant, "seed": p.seed, "base": p.base,
                "out": str(self.correct_dir(p)), **{k: record[k] for k in ("rollouts", "samples", "lam", "settings")}}

    def evaluated(self, p: Policy) -> tuple[list[Path], Path | None, list[str] | None]:
        """(policy run dirs, representation (None: the policies' own), conditions (None: Table I's)) of
        ``rl_evaluate/<p>``. A refit (or closed-loop corrected) policy is its Table I policy on that
        checkpoint, under the conditions that call the detector; pure SAC runs on normal inputs only."""
        if p.evaluates_base:
            return [self.policy_dir(p.base)], self.representation_dir(p), list(self.DETECTOR_CONDITIONS)
        return [self.policy_dir(p.name)], None, ["normal"] if p.variant == "pure" else None

    def stage_rl_evaluate(self, p: Policy) -> dict:
        """Table I's conditions for one policy (``OUT/rl_evaluation/<policy>``). A refit policy's other
        conditions (normal, not compensated: no detector, the same trials) are its Table I policy's rows; so are
        a closed-loop corrected policy's."""
        out = self.out / "rl_evaluation" / p.name
        policies, representation, conditions = self.evaluated(p)
        # checked before the trials, so that a missing base stage costs no simulation time
        base = self.record(f"rl_evaluate/{p.base}") if p.evaluates_base else None
        if p.evaluates_base and base is None:
            raise ZooError(f"rl_evaluate/{p.name} takes its normal and not-compensated rows from "
                           f"rl_evaluate/{p.base}: run that stage first")
        rows = self._rl_evaluate(policies, out, conditions, representation)
        if p.evaluates_base:
            done = {r["condition"] for r in rows}
            rows += [{**r, "from": f"rl_evaluate/{p.base}"} for r in base["result"]["rows"] if r["condition"] not in done]
        return {"out": str(out), "policy": p.name, "label": p.label, "variant": p.variant, "seed": p.seed,
                "rows": rows}

    def rl_evaluate_overrides(self, policies: list[Path], out: Path, conditions: list[str] | None = None,
                              representation: Path | None = None) -> list[str]:
        ov = [f"policies=[{','.join(str(p) for p in policies)}]", f"out_dir={out}", f"progress={self.progress}",
              *[o for o in self.profile.rl.overrides if o.startswith("rl=")],
              f"rl.eval_trials={int(self.profile.rl.eval_trials)}", *list(self.profile.rl.get("evaluate_overrides") or [])]
        if conditions is not None:
            ov.append(f"conditions=[{','.join(conditions)}]")
        if representation is not None:
            ov.append(f"representation={representation}")
        return ov

    def _rl_evaluate(self, policies: list[Path], out: Path, conditions: list[str] | None = None,
                     representation: Path | None = None) -> list[dict]:
        return evaluate_policies(compose("rl_evaluate", self.rl_evaluate_overrides(policies, out, conditions,
                                                                                   representation)))

    def fidelity_max_batches(self):
        fid = self.profile.get("fidelity") or {}
        mb = fid.get("max_batches", self.profile.evaluate.max_batches)
        return None if mb is None else int(mb)

    def stage_fidelity_policies(self) -> dict:
        """zoo.fidelity.compensation_fidelity of every representation with an evaluated Table I policy
        (``fidelity_policies``), with the action change Δa of each of those policies
        (``profile.fidelity.max_batches`` test batches, default ``profile.evaluate.max_batches``)."""
        measured = self.fidelity_policies
        if not measured:
            raise ZooError("fidelity_policies: no Table I policy has been evaluated yet (run its rl_evaluate "
                           "stages first)")
        dm = self.datamodule()
        split = str(self.profile.evaluate.split)
        reps = {}
        # one entry per representation: each label with an evaluated Table I policy, and "<label>+<variant>" for
        # its checkpoint refit as rl.refits.<variant> says (its Table I policies, evaluated on it)
        for p in measured:
            key = p.representation
            if key in reps:
                continue
            run = self.representation_dir(p)
            dirs = {q.name: str(self.evaluated(q)[0][0]) for q in measured if q.representation == key}
            reps[key] = compensation_fidelity(load_run(run), dm.splits["train"], dm.splits[split],
                                              policies=policies_for(run, dirs),
                                              seed=int(self.profile.seed), max_batches=self.fidelity_max_batches(),
                                              stride=int(self.profile.evaluate.get("stride", 1)))
        return {"split": split, "representations": reps}


def refit_thresholds(run_dir: Path, out_run: Path, dm, mode: str, kinds=None, quantile: float = 0.99) -> Path:
    """Copy ``run_dir``'s checkpoint to ``out_run/checkpoints/last.ckpt`` with its OOD thresholds
    refit (``ThresholdCallback(mode, kinds, quantile)`` on the validation split of the set-up
    DataModule ``dm``, whose normaliser is set to the model's); weights unchanged."""
    src = Path(run_dir) / "checkpoints" / "last.ckpt"
    model = load_model(src)
    thr = compose("fit", []).callbacks.thresholds
    dm.normalizer.load_state_dict(model.normalizer.state_dict())
    cb = ThresholdCallback(mode=mode, quantile=quantile, kinds=kinds, seed=int(thr.seed),
                           max_frames=thr.max_frames)
    cb.fit_thresholds(model, dm.val_dataloader(), dm.train_dataloader(), model.robot_mask)
    return save_with_thresholds(src, model, Path(out_run))


def _dataset_env_config(data_dir: str) -> dict:
    files = dataset_files(data_dir)
    if not files:
        return {}
    with open_dataset(files[0]) as f:
        return json.loads(f.attrs.get("env_config", "{}"))
