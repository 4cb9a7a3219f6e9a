"""``python -m zoo.evaluate runs=[DIR,…] data.dir=… hydra.run.dir=OUT``: detection and compensation
metrics of fitted zoo models (the paper's Table II and Fig. 3(b); Hydra, configs/evaluate.yaml).

``evaluate(cfg) -> (results, paths)`` does the work, :func:`main` is the thin CLI (a
:class:`~zoo.errors.ZooError` prints one line and exits 2). :func:`evaluate_model` evaluates one
loaded model on one DataModule split and returns a plain dict (what ``zoo.reproduce`` calls).

Protocol, per batch of the split (``model.eval()``, ``torch.no_grad()``):

* clean: ``model.detect(batch)``; latent ``z = encode(batch)`` and ``z'_m = encode(batch,
  drop=(m,))`` for every droppable modality m the model encodes;
* corrupted: for every modality m the detector scores (``detector.net.detectable``) and every
  kind of ``KINDS[m]``: ``corrupt(batch, m, kind, generator, robot_mask=model.robot_mask)`` (one
  ``torch.Generator`` seeded with ``cfg.seed``, shared by the whole run in a fixed order) →
  ``model.detect``.

Metrics (``results[label]``):

* ``auroc[m]``: AUROC of ``det.scores[m]``, clean samples (label 0) vs samples with m corrupted by
  any of its kinds, pooled (label 1) — Table II. ``auroc_kind[m][kind]``: the same, one kind.
  ``auroc_ci[m]`` / ``auroc_kind_ci[m][kind]``: (low, high) 95% percentile interval of a bootstrap
  over the split's episodes (``cfg.bootstrap`` replicates; each drawn episode brings its clean and
  corrupted samples), since consecutive frames are not independent.
* ``score`` / ``threshold_mode`` / ``alpha``: what the checkpoint's thresholds were fitted under
  (``cfg.detection.score`` set: a checkpoint fitted under another score is refused, naming both).
  Scores are rank-transformed before ``torchmetrics`` (``zoo.models.detection.rank_auroc``):
  +inf scores (non-finite input) and errors > 1 would otherwise be squashed by its sigmoid.
* ``accuracy[m]`` / ``accuracy_kind[m][kind]``: fraction of corrupted samples whose
  ``det.rejected`` names m (the right modality rejected).
* ``false_rejection``: fraction of clean samples with any modality rejected;
  ``false_rejection_modality[m]``: clean samples rejecting m.
* ``latent_mean[m]`` / ``latent_median[m]``: per-sample ‖z − z'_m‖₂ (L2, not squared; Fig. 3(b)).

Outputs in ``OUT``: ``evaluation.md`` (models side by side; Table II beside the paper's numbers),
``evaluation.csv`` (long format: model, run, metric, modality, kind, value), ``roc_<m>.png``
(one ROC curve per model), ``latent_distance.png`` (grouped bars, log scale), and the same
figures and every scalar in TensorBoard at ``OUT/tb`` (tags ``eval/<label>/<metric>/…``).

Each model is evaluated with its checkpoint's own normalisation statistics
(``use_checkpoint_normalizer``: the DataModule's normaliser is overwritten with the model's),
so a model trained on another split/dataset sees inputs scaled as in training.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch

from zoo.errors import ConfigError, ZooError
from zoo.fidelity import compensation_fidelity, fidelity_markdown, fidelity_rows, policies_for
from zoo.paper import PAPER_NAMES, PAPER_TABLE_II  # re-exported; home: zoo/paper.py

__all__ = ["PAPER_TABLE_II", "evaluate", "evaluate_model", "load_run", "main", "model_label"]

#: Table column order (the paper's: depth, image, force).
TABLE_ORDER = ("depth", "rgb", "force")
CSV_COLUMNS = ("model", "run", "metric", "modality", "kind", "value")


# --- loading ------------------------------------------------------------------------------------
def load_run(run_dir) -> torch.nn.Module:
    """The model of ``<run_dir>/checkpoints/last.ckpt``, checked to be able to detect (ZooError)."""
    from zoo.models.registry import load_model

    run_dir = Path(run_dir)
    ckpt = run_dir / "checkpoints" / "last.ckpt"
    if not ckpt.is_file():
        where = "does not exist" if not run_dir.exists() else "has no checkpoints/last.ckpt"
        raise ZooError(f"run directory {run_dir} {where}: nothing to evaluate")
    model = load_model(ckpt)
    detector = model.detector  # SS CCM: its Recon CCM (ZooError when not configured)
    if not detector.thresholds.fitted:
        what = "its detector checkpoint" if detector is not model else "it"
        raise ZooError(f"{ckpt}: detection thresholds are not fitted (NaN) in {what}; refit with the "
                       "ThresholdCallback (configs/callbacks/default.yaml: thresholds) before evaluating")
    return model


def model_label(model) -> str:
    """``"CCM (poe)"`` from the checkpoint's hyperparameters."""
    name = model.model_name
    fusion = model.hparams["fusion"]["name"]
    return f"{PAPER_NAMES.get(name, name)} ({fusion})"


# --- one model ----------------------------------------------------------------------------------
def _loader(datamodule, split: str, stride: int = 1):
    """The split's loader in table order; ``stride`` > 1: every stride-th sample (every episode
    still represented), batched like the DataModule's own loader."""
    if int(stride) < 1:
        raise ConfigError(f"stride must be an integer ≥ 1, got {stride!r}")
    if int(stride) > 1:
        if split not in getattr(datamodule, "datasets", {}):
            raise ConfigError(f"split: unknown split {split!r}; valid splits: test, val, train")
        return datamodule.strided_dataloader(split, int(stride))
    try:
        return getattr(datamodule, f"{split}_dataloader")()
    except AttributeError:
        raise ConfigError(f"split: unknown split {split!r}; valid splits: test, val, train") from None


def _auroc_and_roc(clean: torch.Tensor, corrupted: torch.Tensor) -> tuple[float, torch.Tensor, torch.Tensor]:
    from torchmetrics.functional.classification import binary_roc

    from zoo.models.detection import rank_auroc, rank_transform

    if not len(clean) or not len(corrupted):
        return float("nan"), torch.zeros(0), torch.zeros(0)
    auc = rank_auroc(clean, corrupted)
    values = torch.nan_to_num(torch.cat([clean, corrupted]).double(), nan=math.inf)
    target = torch.cat([torch.zeros(len(clean)), torch.ones(len(corrupted))]).long()
    _, preds, _ = rank_transform(values)
    fpr, tpr, _ = binary_roc(preds, target)
    return auc, fpr, tpr


def _frac(x: torch.Tensor) -> float:
    return float(x.float().mean()) if len(x) else float("nan")


def _episodes(datamodule, split: str, n: int, stride: int = 1) -> torch.Tensor:
    """(n,) episode index of each evaluated sample (the split's loader is in table order, every
    ``stride``-th sample); each sample its own "episode" when the DataModule does not say."""
    try:
        ep = torch.as_tensor(datamodule.datasets[split].table.episode[::int(stride)][:n]).long()
    except (AttributeError, KeyError, TypeError):
        return torch.arange(n)
    return ep if len(ep) == n else torch.arange(n)


def _ci(clean, corrupted, clean_episode, corrupted_episode, n_boot: int, seed: int) -> tuple[float, float]:
    """95% percentile interval of the AUROC, bootstrapping episodes (NaN, NaN without replicates)."""
    from zoo.models.detection import bootstrap_auroc

    if not n_boot or not len(clean) or not len(corrupted):
        return float("nan"), float("nan")
    _, lo, hi = bootstrap_auroc(clean, corrupted, clean_episode, corrupted_episode, n_boot=int(n_boot), seed=seed)
    return lo, hi


@torch.no_grad()
def evaluate_model(model, datamodule, split: str = "test", seed: int = 0, max_batches: int | None = None,
                   kinds=None, score: str | None = None, bootstrap: int = 1000, stride: int = 1) -> dict:
    """Detection and latent-distance metrics of one model on ``datamodule``'s ``split``.

    ``datamodule`` must be set up. Returns plain floats (see the module docstring) plus ``roc``:
    ``{m: (fpr, tpr)}`` tensors for plotting, and ``samples``: the number of clean samples.
    ``score``: the ``detection.score`` expected of the checkpoint (None: its own). ``bootstrap``:
    replicates of the episode bootstrap behind ``auroc_ci`` / ``auroc_kind_ci`` (0: none).
    ``stride``: evaluate every stride-th sample of the split (every episode kept).
    """
    from zoo.corruptions import corrupt
    from zoo.datamodules.contract import DROPPABLE
    from zoo.models.detection import resolve_kinds

    model.eval()
    device = model.device
    detector = model.detector
    detectable = tuple(m for m in DROPPABLE if m in detector.net.detectable)
    plan = resolve_kinds(kinds, detectable)
    encoded = tuple(m for m in DROPPABLE if m in model.net.modalities)
    robot_mask = model.robot_mask.cpu()
    generator = torch.Generator().manual_seed(int(seed))

    clean_scores = {m: [] for m in plan}
    clean_rejected: list[torch.Tensor] = []
    bad_scores = {m: {k: [] for k in ks} for m, ks in plan.items()}
    bad_right = {m: {k: [] for k in ks} for m, ks in plan.items()}
    dist = {m: [] for m in encoded}
    for i, batch in enumerate(_loader(datamodule, split, stride)):
        if max_batches is not None and i >= int(max_batches):
            break
        batch = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
        det = model.detect(batch, score=score)
        clean_rejected.append(det.rejected.cpu())
        for m in plan:
            clean_scores[m].append(det.scores[m].float().cpu())
        z = model.encode(batch)
        for m in encoded:
            dist[m].append((z - model.encode(batch, drop=(m,))).norm(dim=1).cpu())
        cpu_batch = {k: (v.cpu() if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
        for m, ks in plan.items():
            for kind in ks:
                bad = corrupt(cpu_batch, m, kind, generator, robot_mask)
                bad = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in bad.items()}
                det_bad = model.detect(bad, score=score)
                bad_scores[m][kind].append(det_bad.scores[m].float().cpu())
                bad_right[m][kind].append((det_bad.rejected == DROPPABLE.index(m)).cpu())
    if not clean_rejected:
        raise ZooError(f"the {split} split holds no samples to evaluate")

    cat = lambda xs: torch.cat(xs) if xs else torch.zeros(0)  # noqa: E731
    rejected = cat(clean_rejected)
    episode = _episodes(datamodule, split, len(rejected), stride)
    out: dict = {"samples": int(len(rejected)), "episodes": int(len(set(episode.tolist()))), "stride": int(stride),
                 "score": detector.thresholds.score_name, "threshold_mode": detector.thresholds.mode,
                 "alpha": detector.thresholds.alpha, "auroc": {}, "auroc_ci": {}, "auroc_kind": {},
                 "auroc_kind_ci": {}, "accuracy": {}, "accuracy_kind": {},
                 "false_rejection": _frac(rejected >= 0), "false_rejection_modality": {},
                 "latent_mean": {}, "latent_median": {}, "roc": {}}
    for m, ks in plan.items():
        clean = cat(clean_scores[m])
        pooled = cat([cat(bad_scores[m][k]) for k in ks])
        out["auroc"][m], fpr, tpr = _auroc_and_roc(clean, pooled)
        out["roc"][m] = (fpr, tpr)
        out["auroc_kind"][m] = {k: _auroc_and_roc(clean, cat(bad_scores[m][k]))[0] for k in ks}
        out["auroc_ci"][m] = _ci(clean, pooled, episode, episode.repeat(len(ks)), bootstrap, seed)
        out["auroc_kind_ci"][m] = {k: _ci(clean, cat(bad_scores[m][k]), episode, episode, bootstrap, seed)
                                   for k in ks}
        out["accuracy"][m] = _frac(cat([cat(bad_right[m][k]) for k in ks]))
        out["accuracy_kind"][m] = {k: _frac(cat(bad_right[m][k])) for k in ks}
        out["false_rejection_modality"][m] = _frac(rejected == DROPPABLE.index(m))
    for m in encoded:
        d = cat(dist[m])
        finite = d[torch.isfinite(d)]
        out["latent_mean"][m] = float(finite.mean()) if len(finite) else float("nan")
        out["latent_median"][m] = float(finite.median()) if len(finite) else float("nan")
    return out


# --- reporting ----------------------------------------------------------------------------------
def _rows(label: str, run: str, res: Mapping) -> list[dict]:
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
    from zoo.corruptions import KINDS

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


def _figures(results: Mapping[str, Mapping]) -> dict:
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


# --- the run ------------------------------------------------------------------------------------
def evaluate(cfg) -> tuple[dict, dict]:
    """Evaluate every ``cfg.runs`` directory. Returns ``(results, paths)``: ``results[label]`` as
    from :func:`evaluate_model` (plus ``run`` and ``model``), ``paths`` the files written."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf
    from omegaconf.errors import MissingMandatoryValue

    try:
        runs = cfg.runs
    except MissingMandatoryValue:
        raise ConfigError("runs: give the run directories to evaluate, e.g. runs=[runs/fit/ccm-poe-seed0/DATE]") from None
    runs = OmegaConf.to_container(runs) if OmegaConf.is_config(runs) else runs
    runs = [runs] if isinstance(runs, (str, Path)) else list(runs or [])
    if not runs:
        raise ConfigError("runs: give at least one run directory, e.g. runs=[runs/fit/ccm-poe-seed0/DATE]")
    stride = cfg.get("stride", 1)
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ConfigError(f"stride must be an integer ≥ 1, got {stride!r}")
    kinds = cfg.get("kinds")
    kinds = OmegaConf.to_container(kinds) if OmegaConf.is_config(kinds) else kinds
    models = {}
    for run in runs:  # load (and check) everything before the long part
        model = load_run(run)
        label = model_label(model)
        if label in models:
            label = f"{label} [{Path(run).name}]"
        models[label] = (str(run), model)

    datamodule = instantiate(cfg.data, _convert_="all")
    datamodule.prepare_data()
    datamodule.setup("test")
    results, rows, names, fidelity = {}, [], {}, {}
    for label, (run, model) in models.items():
        if cfg.get("use_checkpoint_normalizer", True) and model.normalizer.fitted:
            datamodule.normalizer.load_state_dict(model.normalizer.state_dict())
        res = evaluate_model(model, datamodule, split=str(cfg.split), seed=int(cfg.seed),
                             max_batches=cfg.get("max_batches"), kinds=kinds,
                             score=(cfg.get("detection") or {}).get("score"), bootstrap=int(cfg.get("bootstrap", 1000)),
                             stride=stride)
        res.update(run=run, model=model.model_name)
        results[label], names[label] = res, model.model_name
        rows += _rows(label, run, res)
        print(f"[zoo.evaluate] {label}: AUROC " + ", ".join(f"{m} {v:.3f}" for m, v in res["auroc"].items()))
        if cfg.get("fidelity", True):
            fidelity[label] = compensation_fidelity(
                model, datamodule.splits["train"], datamodule.splits[str(cfg.split)],
                policies=policies_for(run, _policy_dirs(cfg)), seed=int(cfg.seed), max_batches=cfg.get("max_batches"),
                stride=stride)
            rows += fidelity_rows(label, run, fidelity[label])

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"markdown": out / "evaluation.md", "csv": out / "evaluation.csv"}
    write_markdown(paths["markdown"], results, names, {lab: r["run"] for lab, r in results.items()}, str(cfg.split))
    write_csv(paths["csv"], rows)
    if fidelity:
        paths["fidelity"] = out / "fidelity.md"
        paths["fidelity"].write_text(fidelity_markdown(fidelity))
        for label, res in fidelity.items():
            results[label]["fidelity"] = res
    figs = _figures(results)
    import matplotlib.pyplot as plt

    writer = None
    if cfg.get("tb", True):
        from torch.utils.tensorboard import SummaryWriter

        paths["tb"] = out / "tb"
        writer = SummaryWriter(str(paths["tb"]))
        for row in rows:
            if isinstance(row["value"], float) and math.isnan(row["value"]):
                continue
            tag = "/".join(str(row[k]) for k in ("model", "metric", "modality", "kind"))
            writer.add_scalar(f"eval/{tag}".replace(" ", "_"), float(row["value"]), 0)
    for name, fig in figs.items():
        paths[name] = out / f"{name}.png"
        fig.savefig(paths[name], dpi=120)
        if writer is not None:
            writer.add_figure(f"eval/{name}", fig, 0, close=False)
        plt.close(fig)
    if writer is not None:
        writer.close()
    return results, paths


def _policy_dirs(cfg) -> list[str]:
    from omegaconf import OmegaConf

    pol = cfg.get("policies") or []
    pol = OmegaConf.to_container(pol) if OmegaConf.is_config(pol) else pol
    return [pol] if isinstance(pol, str) else list(pol)


def _run(cfg) -> None:
    _, paths = evaluate(cfg)
    print(f"[zoo.evaluate] wrote {paths['markdown']} and {paths['csv']}")


def main() -> None:
    from zoo.cli import run_hydra

    run_hydra("evaluate", _run)


if __name__ == "__main__":
    main()
