"""``python -m zoo.reproduce profile=cpu|paper [out_dir=DIR]``: the paper's experiments end to end.

Stages, in order (``configs/reproduce.yaml``, ``configs/profile/<name>.yaml``):

1. ``data`` — the dataset in ``data_dir`` (the embedded default is collected on first use);
2. ``fit/<label>`` — every model of the paper with PoE fusion (CCM, MFM, Recon CCM, SS CCM — its
   detector is the Recon CCM fitted before it —, CCM No Dist, CCM No Force) and, for the fusion
   comparison, CCM with ``fusion=concat`` (label ``ccm-concat``); OOD thresholds fitted after
   each fit (``zoo.fit``);
3. ``evaluate`` — detection AUROC, accuracy, false rejections and latent distances of every model
   on the test split (``zoo.evaluate``: Table II, Fig. 3(b));
4. ``generalisation`` — the CCM's thresholds refit (a) by ROC on only the ``held_in`` corruption
   kinds and (b) label-free (a quantile of clean errors), evaluated beside the default (ROC on
   every kind), per kind: the held-out kinds show whether detection generalises;
5. ``probe/<label>`` — the linear probe from z to the peg-to-hole offset (``zoo.rl.probe``) of
   each representation that gets a policy;
6. ``rl/<label>-seed<N>`` — SAC on each of those representations (``zoo.rl.train``);
7. ``rl_evaluate`` — success rates, normal and under each corrupted modality, compensated and
   not (``zoo.rl.evaluate``: Table I);
8. ``rl/<label>-pure-seed<N>`` — the profile's ``rl.pure`` comparison: SAC without demos (the
   paper's algorithm) on the same representation and budget, and its normal-input success rate.

Each stage writes ``OUT/stages/<stage>.json`` (its result and wall time) when it finishes; a
rerun skips finished stages, and an interrupted fit or SAC run resumes from its checkpoint. A
progress line names the running stage with the time spent and an estimate of the time left
(finished stages' wall times per stage kind, else the profile's ``expected_s``). ``OUT/REPORT.md``
(:mod:`zoo.report`) is written at the end of every run, from the stage records.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from zoo.errors import ConfigError

#: model names a profile may list (the paper's six); ``ccm-concat`` is added by ``fusion_comparison``.
PAPER_MODELS = ("ccm", "mfm", "recon_ccm", "ss_ccm", "ccm_no_dist", "ccm_no_force")


@dataclass
class Stage:
    name: str                      # e.g. "fit/ccm"; its record is OUT/stages/<name with / → __>.json
    kind: str                      # key of the profile's expected_s
    run: Callable[[], dict]


def model_labels(profile) -> list[str]:
    """Fitted labels: the profile's models (Recon CCM moved before SS CCM) and ``ccm-concat``."""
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
    return models


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("zoo", "torch", "lightning", "torchrl", "tensordict", "robosuite", "mujoco", "numpy", "hydra-core"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def machine() -> str:
    import os

    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{platform.machine()} {platform.system()}, {os.cpu_count()} CPU cores, {gpu}"


class Reproduction:
    """The stage plan of one profile and its records under ``out``."""

    def __init__(self, cfg) -> None:
        from omegaconf import OmegaConf

        self.cfg = cfg
        self.profile = cfg.profile
        self.out = Path(cfg.out_dir)
        self.data_dir = str(cfg.data_dir)
        self.progress = bool(cfg.get("progress", True))
        self.labels = model_labels(self.profile)
        rl_models = list(self.profile.rl.models)
        bad = [m for m in rl_models if m not in self.labels]
        if bad:
            raise ConfigError(f"profile.rl.models: {bad} are not fitted by this profile; fitted: {self.labels}")
        self.rl_models = rl_models
        bad = [m for m in (self.profile.rl.get("pure") or {}).get("models", []) if m not in self.labels]
        if bad:
            raise ConfigError(f"profile.rl.pure.models: {bad} are not fitted by this profile; fitted: {self.labels}")
        self.seeds = [int(s) for s in self.profile.rl.seeds]
        self.expected = OmegaConf.to_container(self.profile.expected_s)
        self.stages = self._plan()
        self._datamodule = None

    # --- paths --------------------------------------------------------------------------------
    def model_dir(self, label: str) -> Path:
        return self.out / "models" / label

    def policy_dir(self, label: str, seed: int) -> Path:
        return self.out / "rl" / f"{label}-seed{seed}"

    def record_path(self, name: str) -> Path:
        return self.out / "stages" / (name.replace("/", "__") + ".json")

    def record(self, name: str) -> dict | None:
        p = self.record_path(name)
        return json.loads(p.read_text()) if p.is_file() else None

    # --- the plan -------------------------------------------------------------------------------
    def _plan(self) -> list[Stage]:
        st = [Stage("data", "data", self.stage_data)]
        st += [Stage(f"fit/{lab}", "fit", lambda lab=lab: self.stage_fit(lab)) for lab in self.labels]
        st.append(Stage("evaluate", "evaluate", self.stage_evaluate))
        if self.profile.get("generalisation") and self.profile.generalisation.model in self.labels:
            st.append(Stage("generalisation", "generalisation", self.stage_generalisation))
        st += [Stage(f"probe/{lab}", "probe", lambda lab=lab: self.stage_probe(lab)) for lab in self.rl_models]
        st += [Stage(f"rl/{lab}-seed{s}", "rl_train", lambda lab=lab, s=s: self.stage_rl(lab, s))
               for lab in self.rl_models for s in self.seeds]
        if self.rl_models:
            st.append(Stage("rl_evaluate", "rl_evaluate", self.stage_rl_evaluate))
        pure = self.profile.rl.get("pure") or {}
        st += [Stage(f"rl/{lab}-pure-seed{s}", "rl_train", lambda lab=lab, s=s: self.stage_rl(lab, s, pure=True))
               for lab in pure.get("models", []) for s in self.seeds]
        return st

    def run(self) -> Path:
        from zoo.report import write_report

        self.out.mkdir(parents=True, exist_ok=True)
        log = (self.out / "reproduce.log").open("a")
        t0 = time.perf_counter()
        self._log(log, f"start profile={self.profile.name} out_dir={self.out} ({len(self.stages)} stages)")
        for i, stage in enumerate(self.stages, 1):
            if (rec := self.record(stage.name)) is not None:
                self._log(log, f"stage {i}/{len(self.stages)} {stage.name}: done before ({rec['wall_s']:.0f} s), skipped")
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
        report = write_report(self)
        self._log(log, f"done in {_hms(time.perf_counter() - t0)} (this run); report: {report}")
        log.close()
        return report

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
        model, _, fusion = label.partition("-")
        ov = [f"model={model}", f"fusion={fusion or 'poe'}", f"data.dir={self.data_dir}",
              f"run_dir={self.model_dir(label)}", f"seed={int(self.profile.seed)}",
              f"run_name=reproduce-{self.profile.name}-{label}-seed{int(self.profile.seed)}",
              f"tb_root={self.cfg.tb_root}", *list(self.profile.fit_overrides)]
        if model == "ss_ccm":
            ov.append(f"model.detector_checkpoint={self.model_dir('recon_ccm') / 'checkpoints' / 'last.ckpt'}")
        return ov

    def stage_fit(self, label: str) -> dict:
        from zoo.cli import compose
        from zoo.fit import fit

        metrics, _ = fit(compose("fit", self.fit_overrides(label)))
        return {"metrics": metrics, "run_dir": str(self.model_dir(label))}

    def _evaluate(self, runs: list[Path], out: Path, kinds=None) -> dict:
        from zoo.cli import compose
        from zoo.evaluate import evaluate

        ev = self.profile.evaluate
        ov = [f"runs=[{','.join(str(r) for r in runs)}]", f"data.dir={self.data_dir}", f"out_dir={out}",
              f"split={ev.split}", f"max_batches={'null' if ev.max_batches is None else int(ev.max_batches)}",
              f"seed={int(self.profile.seed)}"]
        cfg = compose("evaluate", ov)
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

        models = self._evaluate(runs, self.out / "generalisation" / "evaluation", kinds=dict(ALL_KINDS))
        return {"held_in": held_in, "models": {names[r["run"]]: r for r in models.values()}}

    def stage_probe(self, label: str) -> dict:
        from zoo.rl.probe import run_probe

        return run_probe(self.model_dir(label), self.data_dir, progress=self.progress)

    def stage_rl(self, label: str, seed: int, pure: bool = False) -> dict:
        """SAC on ``label``'s representation; ``pure``: the profile's ``rl.pure`` overrides (no
        demos), then its success rate on normal inputs (``rl.eval_trials`` trials)."""
        from zoo.cli import compose
        from zoo.rl.train import train

        name = f"{label}-pure" if pure else label
        extra = list(self.profile.rl.pure.overrides) if pure else []
        ov = [f"run={self.model_dir(label)}", f"seed={seed}", f"out_dir={self.policy_dir(name, seed)}",
              f"run_name=reproduce-{self.profile.name}-{name}-seed{seed}", f"tb_root={self.cfg.tb_root}",
              f"progress={self.progress}", *list(self.profile.rl.overrides), *extra]
        summary = train(compose("rl_train", ov))
        if pure:
            summary["normal"] = self._rl_evaluate([self.policy_dir(name, seed)], self.policy_dir(name, seed) / "evaluation",
                                                  ["normal"])[0]
        return summary

    def stage_rl_evaluate(self) -> dict:

        policies = [self.policy_dir(lab, s) for lab in self.rl_models for s in self.seeds]
        out = self.out / "rl_evaluation"
        return {"out": str(out), "rows": self._rl_evaluate(policies, out)}

    def _rl_evaluate(self, policies: list[Path], out: Path, conditions: list[str] | None = None) -> list[dict]:
        from zoo.cli import compose
        from zoo.rl.evaluate import evaluate

        ov = [f"policies=[{','.join(str(p) for p in policies)}]", f"out_dir={out}", f"progress={self.progress}",
              *[o for o in self.profile.rl.overrides if o.startswith("rl=")],
              f"rl.eval_trials={int(self.profile.rl.eval_trials)}"]
        if conditions is not None:
            ov.append(f"conditions=[{','.join(conditions)}]")
        return evaluate(compose("rl_evaluate", ov))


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
