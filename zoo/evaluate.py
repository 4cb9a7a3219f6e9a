"""``python -m zoo.evaluate runs=[DIR,…] data.dir=… hydra.run.dir=OUT``: detection and compensation
metrics of fitted zoo models (the paper's Table II and Fig. 3(b); Hydra, configs/evaluate.yaml).

``evaluate(cfg) -> (results, paths)`` does the work, :func:`main` is the thin CLI (a
:class:`~zoo.errors.ZooError` prints one line and exits 2). :func:`evaluate_model` evaluates one
loaded model on one DataModule split and returns a plain dict (what ``zoo.reproduce`` calls).

Where: :mod:`zoo.evaluation.metrics` (the protocol and the metrics of one model:
:func:`evaluate_model`, :func:`load_run`), :mod:`zoo.evaluation.outputs` (the tables, CSV and
figures); every name is importable from here as before.

Outputs in ``OUT``: ``evaluation.md`` (models side by side; Table II beside the paper's numbers),
``evaluation.csv`` (long format: model, run, metric, modality, kind, value), ``roc_<m>.png``
(one ROC curve per model), ``latent_distance.png`` (grouped bars, log scale), and the same
figures and every scalar in TensorBoard at ``OUT/tb`` (tags ``eval/<label>/<metric>/…``).

Each model is evaluated with its checkpoint's own normalisation statistics
(``use_checkpoint_normalizer``: the DataModule's normaliser is overwritten with the model's),
so a model trained on another split/dataset sees inputs scaled as in training.
"""

from __future__ import annotations

import math
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import OmegaConf
from omegaconf.errors import MissingMandatoryValue
from torch.utils.tensorboard import SummaryWriter

from zoo.cli import run_hydra
from zoo.errors import ConfigError
from zoo.evaluation.metrics import evaluate_model, load_run, model_label  # re-exported
from zoo.evaluation.outputs import (  # re-exported
    CSV_COLUMNS,  # noqa: F401
    TABLE_ORDER,  # noqa: F401
    figures,
    result_rows,
    write_csv,
    write_markdown,
)
from zoo.fidelity import compensation_fidelity, fidelity_markdown, fidelity_rows, policies_for
from zoo.paper import PAPER_NAMES, PAPER_TABLE_II  # noqa: F401 (re-exported; home: zoo/paper.py)

__all__ = ["PAPER_TABLE_II", "evaluate", "evaluate_model", "load_run", "main", "model_label"]


# --- the run ------------------------------------------------------------------------------------
def evaluate(cfg) -> tuple[dict, dict]:
    """Evaluate every ``cfg.runs`` directory. Returns ``(results, paths)``: ``results[label]`` as
    from :func:`evaluate_model` (plus ``run`` and ``model``), ``paths`` the files written."""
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
        rows += result_rows(label, run, res)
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
    figs = figures(results)
    import matplotlib.pyplot as plt

    writer = None
    if cfg.get("tb", True):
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
    pol = cfg.get("policies") or []
    pol = OmegaConf.to_container(pol) if OmegaConf.is_config(pol) else pol
    return [pol] if isinstance(pol, str) else list(pol)


def _run(cfg) -> None:
    _, paths = evaluate(cfg)
    print(f"[zoo.evaluate] wrote {paths['markdown']} and {paths['csv']}")


def main() -> None:
    run_hydra("evaluate", _run)


if __name__ == "__main__":
    main()
