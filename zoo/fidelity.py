"""Compensation fidelity: does the compensated latent z′ still say where the peg is?

A policy trained on clean z reads z′ through whatever it learned on clean z, so the question is
not whether z′ *contains* the task state (a probe refitted on z′ answers that) but whether z′
reads like the clean z of the same state. Protocol (:func:`compensation_fidelity`):

1. **Fixed probe.** Ridge regression (λ = ``lam``, bias unpenalised) from the clean full-modality
   z — each dimension standardised with the clean training latents' mean and std, so λ means the
   same for every model whatever the scale of its latent — to the peg-to-hole offset, fitted once
   on the TRAINING split and never refitted (nor re-standardised). Only states in the task region
   — lateral offset ≤ ``region_mm`` (30 mm: the start range of every episode) — are fitted and
   scored: a few exploration episodes wander 10–30 cm away, and their errors would otherwise
   dominate a linear read-out of the ±30 mm the policy works in. It is read
   on the test split's clean z and on every condition below; the lateral error ‖Δxy‖ (mm) of each
   is what a linear read-out trained on clean z makes of that latent.
2. **Per-mm scale of the latent.** A ridge fit of z on the lateral offset (mm) on the same clean
   training latents, z ≈ W·p_xy + b; ``scale = ‖W‖_F / √2`` is the mean ‖Δz‖ for a 1 mm lateral
   displacement in a random direction. A shift ‖z_cond − z_clean‖ divided by it is the shift in
   **mm-equivalents**: how many mm of task state the same latent displacement would encode. The
   task's clearance is 1 mm.
3. **Conditions** (test split, each sample its own): ``z-<m>`` — m dropped (re-fusion of the
   same encoder pass); ``<m> Not Comp.`` — m corrupted (a kind of :data:`zoo.corruptions.KINDS`
   drawn per sample, seeded) and encoded as is; ``<m> Comp.`` — the same corrupted sample
   through ``model.compensate`` (detect → reject → correct).
4. **Policy action change** (optional): for each trained policy (a ``zoo.rl.train`` run on this
   representation), the mean ‖π(z_cond) − π(z_clean)‖ of its deterministic action (one unit =
   a 5 cm goal step) — the offline predictor of Table I's compensated columns — over every test
   state and over the **near-hole** states alone (tip within ``SUCCESS_LATERAL`` = 4 mm of the
   hole axis and at most ``REACH_HEIGHT`` = 2 cm above the entrance: the final alignment and the
   insertion, where contact is made). Most test states are the approach in free space, where a
   policy needs little of what force reports; a policy that slides the peg in by feel changes its
   action where the peg meets the rim, and the mean over all states dilutes that.

The result is a plain dict (see :func:`compensation_fidelity`); :func:`fidelity_markdown` renders
it. ``zoo.evaluate`` writes it to ``fidelity.md`` and ``evaluation.csv``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from zoo.corruptions import corrupt_random
from zoo.datamodules.checks import read_checked_episodes
from zoo.datamodules.contract import DROPPABLE
from zoo.envs.reward import REACH_HEIGHT, SUCCESS_LATERAL
from zoo.errors import ZooError
from zoo.models.correction import ridge_fit, ridge_predict
from zoo.models.registry import load_model
from zoo.rl.evaluate import load_policy
from zoo.rl.policy import check_representation, representation_id
from zoo.rl.sac import resolve_checkpoint

__all__ = ["compensation_fidelity", "fidelity_markdown", "fidelity_rows", "iter_split_batches", "policies_for",
           "ridge_fit", "ridge_predict", "lateral_mm", "near_hole", "CONDITION_ORDER", "NEAR_HOLE"]

SENSOR_KEYS = ("rgb", "depth", "force", "proprio")


def lateral_mm(pred: torch.Tensor, y: torch.Tensor) -> float:
    """Mean lateral (x, y) error in mm of predicted vs true offsets (N, 3) in metres."""
    return float(((pred[:, :2] - y[:, :2].double()) * 1000.0).norm(dim=1).mean())


def iter_split_batches(model, refs, batch: int = 64, stride: int = 1,
                       bad_data: str = "refuse") -> Iterator[tuple[dict, torch.Tensor]]:
    """(normalised contract batch of rgb/depth/force/proprio, peg_to_hole (B,3) m) over the
    episodes ``refs`` (:class:`zoo.datamodules.peg_insertion.EpisodeRef`), with ``model``'s own
    normalisation statistics; ``stride``: every stride-th frame of each episode. Every episode is
    checked for non-finite / out-of-range values first (``bad_data``: refuse | drop, as the
    DataModule does: :func:`zoo.datamodules.checks.read_checked_episodes`)."""
    for ep in read_checked_episodes(refs, (*SENSOR_KEYS, "peg_to_hole"), bad_data, label="fidelity episodes"):
        ep = {k: v[::int(stride)] for k, v in ep.items()}
        for i in range(0, len(ep["proprio"]), batch):
            raw = {k: torch.as_tensor(np.asarray(ep[k][i:i + batch])) for k in SENSOR_KEYS}
            yield model.normalize(raw), torch.as_tensor(np.asarray(ep["peg_to_hole"][i:i + batch]))


#: Condition names in table order.
CONDITION_ORDER = ("clean", *(f"z-{m}" for m in DROPPABLE),
                   *(f"{m} {c}" for m in DROPPABLE for c in ("Not Comp.", "Comp.")))


@torch.no_grad()
def _latents(model, refs, corrupted: bool, seed: int, max_batches: int | None, stride: int = 1):
    """{condition: (N,128) z}, y (N,3) and the share of corrupted samples whose rejected modality
    is the corrupted one, per modality."""
    generator = torch.Generator().manual_seed(int(seed))
    mask = model.robot_mask.cpu()
    droppable = [m for m in DROPPABLE if m in model.net.modalities]
    corruptible = [m for m in droppable if m in model.detector.net.detectable] if corrupted else []
    out: dict[str, list] = {}
    right: dict[str, list] = {m: [] for m in corruptible}
    ys = []
    for i, (b, y) in enumerate(iter_split_batches(model, refs, stride=stride)):
        if max_batches is not None and i >= int(max_batches):
            break
        experts = model.encode_experts(b)
        out.setdefault("clean", []).append(model.fuse(experts))
        ys.append(y)
        for m in droppable:
            out.setdefault(f"z-{m}", []).append(model.correct(experts, m))
        for m in corruptible:
            bad = corrupt_random(b, m, generator=generator, robot_mask=mask)
            bad_experts = model.encode_experts(bad)  # one encoder pass for Not Comp. and Comp.
            z, det = model.compensate(bad, experts=bad_experts)
            as_is = model.fuse(bad_experts)  # = model.encode(bad): NaN where no expert is usable
            out.setdefault(f"{m} Not Comp.", []).append(torch.where(det.unusable[:, None], float("nan"), as_is))
            out.setdefault(f"{m} Comp.", []).append(z)
            right[m].append(det.rejected == DROPPABLE.index(m))
    cat = {k: torch.nan_to_num(torch.cat(v).float()) for k, v in out.items()}
    return cat, torch.cat(ys), {m: float(torch.cat(v).float().mean()) for m, v in right.items() if v}


@torch.no_grad()
def _deterministic_actions(actor, z: torch.Tensor) -> torch.Tensor:
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(TensorDict({"state": z}, batch_size=[len(z)]))["action"]


def _in_region(y: torch.Tensor, region_mm: float) -> torch.Tensor:
    return (y[:, :2].double() * 1000.0).norm(dim=1) <= float(region_mm)


#: :func:`near_hole` in words, for the reports
NEAR_HOLE = (f"the tip within {SUCCESS_LATERAL * 1e3:g} mm of the hole axis and ≤ {REACH_HEIGHT * 1e2:g} cm above "
             "the entrance")


def near_hole(y: torch.Tensor) -> torch.Tensor:
    """(N,) bool: the peg tip within ``SUCCESS_LATERAL`` of the hole axis and at most ``REACH_HEIGHT``
    above the entrance (inside the hole included), for offsets ``y`` (N, 3) in metres."""
    y = y.double()
    return (y[:, :2].norm(dim=1) <= SUCCESS_LATERAL) & (y[:, 2] <= REACH_HEIGHT)


def _mean_change(a: torch.Tensor, b: torch.Tensor, rows: torch.Tensor | None = None) -> float:
    """Mean ‖a − b‖ over the rows (all, or the bool mask ``rows``); NaN over no row."""
    d = (a - b).norm(dim=1)
    d = d if rows is None else d[rows]
    return float(d.mean()) if len(d) else float("nan")


def compensation_fidelity(model, train_refs: Sequence, test_refs: Sequence, policies: Mapping | None = None,
                          lam: float = 1.0, seed: int = 0, max_batches: int | None = None,
                          region_mm: float = 30.0, stride: int = 1) -> dict:
    """The fidelity table of ``model`` (module docstring).

    ``train_refs`` / ``test_refs``: the episodes of the representation's training and test split;
    ``policies``: {name: actor} of policies trained on this representation (optional).
    ``stride``: every stride-th test frame (the training split is always read whole).
    Returns ``{"conditions": {cond: {"lateral_mm", "shift", "shift_mm", "action_change": {policy: Δa},
    "action_change_near_hole": {policy: Δa over the near-hole states (NaN: none)}}},
    "scale_per_mm", "lam", "train_samples", "test_samples", "near_hole_samples", "right_modality": {m: share},
    "refit_lateral_mm": {cond: error of a probe refitted on that condition's own training latents
    (clean and the drop conditions): what z′ contains, as opposed to what the clean probe reads}}``.
    """
    model.eval()
    train, y_train, _ = _latents(model, train_refs, corrupted=False, seed=seed, max_batches=None)
    keep = _in_region(y_train, region_mm)
    train, y_train = {k: v[keep] for k, v in train.items()}, y_train[keep]
    z_train = train["clean"]
    if len(z_train) < 10:  # ridge (λ > 0) is well posed for any N, but a probe of a handful of states says nothing
        raise ZooError(f"compensation fidelity: {len(z_train)} training samples within {region_mm} mm of the hole "
                       "axis: too few to fit the probe (need ≥ 10)")
    mu, sd = z_train.mean(dim=0), z_train.std(dim=0).clamp_min(1e-6)
    standard = lambda z: (z - mu) / sd  # noqa: E731  the clean training latents' standardisation, fixed
    probe = ridge_fit(standard(z_train), y_train, lam)
    lateral = y_train[:, :2].double() * 1000.0  # mm
    w_scale = ridge_fit(lateral, z_train.double(), 1e-6)[:2]  # (2, D): dz per mm
    scale = float(w_scale.norm() / math.sqrt(2.0))
    test, y_test, right = _latents(model, test_refs, corrupted=True, seed=seed + 1, max_batches=max_batches,
                                   stride=stride)
    keep = _in_region(y_test, region_mm)
    test, y_test = {k: v[keep] for k, v in test.items()}, y_test[keep]
    if not len(y_test):
        raise ZooError(f"compensation fidelity: no test sample within {region_mm} mm of the hole axis")
    clean = test["clean"]
    near = near_hole(y_test)
    actions = {name: _deterministic_actions(actor, clean) for name, actor in (policies or {}).items()}
    mean_pred = y_train.double().mean(dim=0, keepdim=True).expand(len(y_test), -1)
    res: dict = {"lam": lam, "region_mm": float(region_mm), "stride": int(stride), "scale_per_mm": scale,
                 "mean_predictor_mm": lateral_mm(mean_pred, y_test),
                 "target_std_mm": float((y_test[:, :2].double() * 1000).std(dim=0).norm() / math.sqrt(2)),
                 "train_samples": len(z_train), "test_samples": len(clean), "near_hole_samples": int(near.sum()),
                 "right_modality": right, "conditions": {},
                 "refit_lateral_mm": {c: _refit_error(train[c], y_train, test[c], y_test, lam) for c in train}}
    for cond in CONDITION_ORDER:
        if cond not in test:
            continue
        z = test[cond]
        shift = float((z - clean).norm(dim=1).mean())
        row = {"lateral_mm": lateral_mm(ridge_predict(probe, standard(z)), y_test), "shift": shift,
               "shift_mm": shift / scale if scale > 0 else float("nan"), "action_change": {},
               "action_change_near_hole": {}}
        for name, actor in (policies or {}).items():
            a = _deterministic_actions(actor, z)
            row["action_change"][name] = _mean_change(a, actions[name])
            row["action_change_near_hole"][name] = _mean_change(a, actions[name], near)
        res["conditions"][cond] = row
    return res


def _refit_error(z_train, y_train, z_test, y_test, lam: float) -> float:
    """Lateral error (mm) of a probe standardised and fitted on these training latents themselves."""
    mu, sd = z_train.mean(dim=0), z_train.std(dim=0).clamp_min(1e-6)
    return lateral_mm(ridge_predict(ridge_fit((z_train - mu) / sd, y_train, lam), (z_test - mu) / sd), y_test)


def fidelity_markdown(results: Mapping[str, Mapping]) -> str:
    """One table per model: condition | lateral error (mm, fixed clean probe) | ‖Δz‖ | mm-equiv. |
    Δa per policy."""
    lines = ["# Compensation fidelity (test split)", "",
             "Fixed probe: ridge z → peg-to-hole offset fitted once on clean training-split z, never refitted. "
             "mm-equiv. = ‖z_cond − z_clean‖ / (the latent's ‖Δz‖ per mm of lateral offset, from a fit of z on the "
             "offset). Δa = ‖π(z_cond) − π(z_clean)‖ of each policy's deterministic action (1 unit = 5 cm goal step), "
             f"over every test state and over the near-hole states ({NEAR_HOLE}). Corrupted conditions draw one "
             "kind per sample.", ""]
    for label, res in results.items():
        pols = sorted({p for row in res["conditions"].values() for p in row["action_change"]})
        lines += [f"## {label}", "",
                  f"{res['train_samples']} training / {res['test_samples']} test samples within "
                  f"{res['region_mm']:.0f} mm of the hole axis ({res.get('near_hole_samples', '?')} test samples "
                  f"near the hole); ridge λ = {res['lam']}; "
                  f"latent scale {res['scale_per_mm']:.4f} per mm. Right modality rejected: "
                  + (", ".join(f"{m} {v:.2f}" for m, v in res["right_modality"].items()) or "–") + ".", "",
                  "| condition | lateral error (mm), clean probe | refitted probe | ‖Δz‖ | shift (mm-equiv.) |"
                  + "".join(f" Δa {p} | Δa near hole {p} |" for p in pols),
                  "|---|---:|---:|---:|---:|" + "---:|---:|" * len(pols)]
        for cond, row in res["conditions"].items():
            refit = res["refit_lateral_mm"].get(cond)
            cells = [f"{row['lateral_mm']:.2f}", "–" if refit is None else f"{refit:.2f}", f"{row['shift']:.3f}",
                     f"{row['shift_mm']:.2f}",
                     *(f"{row.get(k, {}).get(p, float('nan')):.3f}" for p in pols
                       for k in ("action_change", "action_change_near_hole"))]
            lines.append(f"| {cond} | " + " | ".join(cells) + " |")
        lines.append(f"\nTest-split offset spread (std of lateral mm): {res['target_std_mm']:.1f}; "
                     f"predicting the training mean: {res['mean_predictor_mm']:.2f} mm.")
        lines.append("")
    return "\n".join(lines)


def fidelity_rows(label: str, run: str, res: Mapping) -> list[dict]:
    """Long-format CSV rows (model, run, metric, modality, kind, value) of one fidelity result."""
    rows = [{"model": label, "run": run, "metric": "fidelity/scale_per_mm", "modality": "", "kind": "",
             "value": res["scale_per_mm"]}]
    for cond, row in res["conditions"].items():
        for metric in ("lateral_mm", "shift", "shift_mm"):
            rows.append({"model": label, "run": run, "metric": f"fidelity/{metric}", "modality": "", "kind": cond,
                         "value": row[metric]})
        for metric in ("action_change", "action_change_near_hole"):
            for policy, value in row.get(metric, {}).items():
                rows.append({"model": label, "run": run, "metric": f"fidelity/{metric}", "modality": policy,
                             "kind": cond, "value": value})
    return rows


def policies_for(run, policy_dirs: Sequence[str] | Mapping[str, str]) -> dict:
    """{name: actor} of the ``zoo.rl.train`` runs in ``policy_dirs`` (names: the dir names, or the
    keys of a mapping {name: dir}) trained on the representation of ``run`` (a fit run dir or its
    checkpoint), or on a copy of its weights (``zoo.refit``: other thresholds, a re-fusion
    correction); the others are skipped."""
    if not policy_dirs:
        return {}
    named = dict(policy_dirs) if isinstance(policy_dirs, Mapping) else {Path(p).name: p for p in policy_dirs}
    ckpt = Path(resolve_checkpoint(run)).resolve()
    model = load_model(ckpt)
    rid = representation_id(model)
    out = {}
    for name, path in named.items():
        actor, payload = load_policy(path)
        if Path(payload["representation"]).resolve() == ckpt:
            check_representation(payload, model, str(path), str(ckpt))  # retrained in place since: refused
        elif payload.get("representation_id") != rid:
            continue  # another representation
        out[name] = actor
    return out
