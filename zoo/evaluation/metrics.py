"""One zoo model on one DataModule split: detection and latent-distance metrics (:func:`evaluate_model`),
and loading a fit run to evaluate (:func:`load_run`, :func:`model_label`). The CLI around them:
:mod:`zoo.evaluate`; the files they become: :mod:`zoo.evaluation.outputs`.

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
* ``unchanged_kind[m][kind]``: the share of samples that the corruption left as they were (every
  element within :data:`UNCHANGED_TOL` of the clean input: a stale frame of a still arm, a frozen
  F/T window in free space), which no score can tell from clean; ``auroc_kind_changed[m][kind]``:
  the AUROC over the other samples only (NaN where none changed). Reported beside ``auroc_kind``,
  never instead of it.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from hydra.utils import instantiate
from torchmetrics.functional.classification import binary_roc

from zoo.corruptions import corrupt
from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ConfigError, ZooError
from zoo.models.detection import bootstrap_auroc, rank_auroc, rank_transform, resolve_kinds
from zoo.models.registry import load_model
from zoo.paper import PAPER_NAMES

__all__ = ["UNCHANGED_TOL", "evaluate_model", "load_run", "model_datamodule", "model_label"]

#: A corrupted input whose every element is within this of the clean one (normalised units: about a
#: quarter of an 8-bit grey level) is unchanged
UNCHANGED_TOL = 1e-3


# --- loading ------------------------------------------------------------------------------------
def load_run(run_dir) -> torch.nn.Module:
    """The model of ``<run_dir>/checkpoints/last.ckpt``, checked to be able to detect (ZooError)."""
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


def model_datamodule(data_cfg, model, stage: str = "fit"):
    """The DataModule of ``data_cfg`` (a ``configs/data`` node) prepared, set up for ``stage`` and
    normalising as ``model`` was trained (its checkpointed normaliser, not one refitted on the data)."""
    dm = instantiate(data_cfg, _convert_="all")
    dm.prepare_data()
    dm.setup(stage)
    dm.normalizer.load_state_dict(model.normalizer.state_dict())
    return dm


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
    bad_changed = {m: {k: [] for k in ks} for m, ks in plan.items()}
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
                # NaN compares False: a non-finite corrupted element counts as changed
                bad_changed[m][kind].append(~((bad[m] - cpu_batch[m]).abs().flatten(1) < UNCHANGED_TOL).all(dim=1))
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
                 "auroc_kind_ci": {}, "unchanged_kind": {}, "auroc_kind_changed": {}, "accuracy": {}, "accuracy_kind": {},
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
        changed = {k: cat(bad_changed[m][k]).bool() for k in ks}
        out["unchanged_kind"][m] = {k: 1.0 - _frac(changed[k]) for k in ks}
        out["auroc_kind_changed"][m] = {k: _auroc_and_roc(clean, cat(bad_scores[m][k])[changed[k]])[0] for k in ks}
        out["accuracy"][m] = _frac(cat([cat(bad_right[m][k]) for k in ks]))
        out["accuracy_kind"][m] = {k: _frac(cat(bad_right[m][k])) for k in ks}
        out["false_rejection_modality"][m] = _frac(rejected == DROPPABLE.index(m))
    for m in encoded:
        d = cat(dist[m])
        finite = d[torch.isfinite(d)]
        out["latent_mean"][m] = float(finite.mean()) if len(finite) else float("nan")
        out["latent_median"][m] = float(finite.median()) if len(finite) else float("nan")
    return out

