"""The compensation-fidelity table (zoo.fidelity), the CCM distance options, modality-dropout replay
and the policy/representation identity check."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from zoo.datamodules.contract import DROPPABLE, random_batch
from zoo.fidelity import lateral_mm, ridge_fit, ridge_predict

sys.path.insert(0, str(Path(__file__).resolve().parent / "rl"))
from rl_helpers import fresh_model  # noqa: E402


def test_fixed_probe_reads_a_shifted_latent_as_the_clean_probe_would_not_as_a_refit():
    """A latent whose content is intact but rotated: a refitted probe recovers the state, the fixed
    clean probe does not — the fixed probe is what a policy trained on clean z experiences."""
    g = torch.Generator().manual_seed(0)
    y = torch.rand(400, 3, generator=g) * 0.02
    mix = torch.randn(3, 16, generator=g)
    z = y @ mix * 50 + 0.01 * torch.randn(400, 16, generator=g)
    rot, _ = torch.linalg.qr(torch.randn(16, 16, generator=g))
    z_shifted = z @ rot
    probe = ridge_fit(z[:300], y[:300], 1e-6)
    clean_err = lateral_mm(ridge_predict(probe, z[300:]), y[300:])
    fixed_err = lateral_mm(ridge_predict(probe, z_shifted[300:]), y[300:])
    refit_err = lateral_mm(ridge_predict(ridge_fit(z_shifted[:300], y[:300], 1e-6), z_shifted[300:]), y[300:])
    assert clean_err < 0.5 and refit_err < 0.5
    assert fixed_err > 10 * refit_err


def test_compensation_fidelity_on_real_data_fits_on_clean_train_only(tiny_dataset_dir):
    from zoo.datamodules.peg_insertion import index_episodes
    from zoo.fidelity import CONDITION_ORDER, compensation_fidelity, fidelity_markdown
    from zoo.rl.sac import make_agent

    model = fresh_model("loose")
    refs = index_episodes(tiny_dataset_dir)
    actor, _ = make_agent(128)
    res = compensation_fidelity(model, refs[:3], refs[3:], policies={"pi": actor}, lam=1.0, max_batches=2,
                                region_mm=1e9)  # the tiny set spans ±5 cm
    assert list(res["conditions"]) == list(CONDITION_ORDER)
    clean = res["conditions"]["clean"]
    assert clean["shift"] == 0.0 and clean["action_change"]["pi"] == 0.0
    for m in DROPPABLE:
        row = res["conditions"][f"z-{m}"]
        assert row["shift"] > 0 and np.isfinite(row["lateral_mm"]) and row["shift_mm"] > 0
    # loose thresholds: nothing rejected, so Comp. is the same latent as Not Comp.
    for m in DROPPABLE:
        assert res["conditions"][f"{m} Comp."]["shift"] == pytest.approx(res["conditions"][f"{m} Not Comp."]["shift"])
        assert res["right_modality"][m] == 0.0
    # the refitted probe on the training split's own z' is a different (non-fixed) read-out
    assert set(res["refit_lateral_mm"]) == {"clean", *(f"z-{m}" for m in DROPPABLE)}
    assert res["refit_lateral_mm"]["clean"] == pytest.approx(clean["lateral_mm"])
    assert "| z-rgb |" in fidelity_markdown({"ccm": res})
    # the near-hole Δa is the same action change over the near-hole test states only
    assert 0 <= res["near_hole_samples"] <= res["test_samples"]
    for row in res["conditions"].values():
        near = row["action_change_near_hole"]["pi"]
        assert np.isnan(near) if res["near_hole_samples"] == 0 else near >= 0


def test_near_hole_states_are_the_alignment_and_insertion_only():
    from zoo.fidelity import _mean_change, near_hole

    y = torch.tensor([[0.0, 0.0, 0.0],        # at the entrance
                      [0.003, 0.0, 0.019],    # aligned, below the hover height
                      [0.0, 0.0, -0.02],      # inside the hole
                      [0.005, 0.0, 0.0],      # on the table beside it
                      [0.0, 0.0, 0.05]])      # approaching from above
    assert near_hole(y).tolist() == [True, True, True, False, False]
    a, b = torch.zeros(5, 3), torch.tensor([[1.0, 0, 0]] * 3 + [[0, 3.0, 0]] * 2)
    assert _mean_change(a, b, near_hole(y)) == pytest.approx(1.0)
    assert _mean_change(a, b) == pytest.approx(1.8)
    assert np.isnan(_mean_change(a, b, torch.zeros(5, dtype=torch.bool)))


@pytest.mark.parametrize("distance", [{"drops": "all"}, {"target": "detached"}, {"scale": "latent"}])
def test_distance_options_change_the_distance_term_and_keep_the_rest(distance):
    from zoo.models.registry import build_model

    batch = random_batch(6, torch.Generator().manual_seed(1))
    terms = {}
    for name, d in (("paper", None), ("variant", distance)):
        torch.manual_seed(0)
        m = build_model("ccm", distance=d)
        t, _ = m.net.losses(batch, m.robot_mask, generator=torch.Generator().manual_seed(0), sample=False)
        terms[name] = {k: float(v.detach()) for k, v in t.items()}
    assert terms["paper"]["rgb"] == pytest.approx(terms["variant"]["rgb"])
    if "target" in distance:  # same value, different gradient
        assert terms["paper"]["distance"] == pytest.approx(terms["variant"]["distance"])
    else:
        assert terms["paper"]["distance"] != pytest.approx(terms["variant"]["distance"])


def test_detached_target_sends_no_distance_gradient_through_the_full_latent():
    from zoo.models.registry import build_model

    batch = random_batch(4, torch.Generator().manual_seed(2))
    grads = {}
    for target in ("joint", "detached"):
        torch.manual_seed(0)
        m = build_model("ccm", distance={"target": target, "drops": "all"})
        experts = m.net.encode_experts(batch)
        q = m.net.posterior(experts)
        # only rgb's expert present in z but dropped in z'(-rgb): its gradient comes only through z
        d = m.net.latent_distances(experts, q, ("rgb",))["rgb"]
        d.backward()
        grads[target] = m.net.encoders["rgb"].parameters().__next__().grad
    assert grads["joint"] is not None and grads["joint"].abs().sum() > 0
    assert grads["detached"] is None or grads["detached"].abs().sum() == 0


def test_crossmodal_term_is_reconstruction_from_the_reduced_latent():
    from zoo.models.registry import build_model

    batch = random_batch(4, torch.Generator().manual_seed(3))
    torch.manual_seed(0)
    m = build_model("ccm", weights={"crossmodal": 1.0})
    terms, _ = m.net.losses(batch, m.robot_mask, generator=torch.Generator().manual_seed(0), sample=False)
    assert "crossmodal" in terms and float(terms["crossmodal"]) > 0
    torch.manual_seed(0)
    off = build_model("ccm")
    terms_off, _ = off.net.losses(batch, off.robot_mask, generator=torch.Generator().manual_seed(0), sample=False)
    assert "crossmodal" not in terms_off


def test_bad_distance_option_is_a_one_line_config_error():
    from zoo.errors import ConfigError
    from zoo.models.registry import build_model

    with pytest.raises(ConfigError, match="model.distance.drops='some'; valid: random, all"):
        build_model("ccm", distance={"drops": "some"})


def test_dropout_augmented_transitions_hold_z_prime_rows():
    from zoo.rl.sac import TRANSITION_KEYS, transitions

    n, d = 50, 128
    g = torch.Generator().manual_seed(0)
    z, z_next = torch.randn(n, d, generator=g), torch.randn(n, d, generator=g)
    drops, drops_next = torch.randn(n, 3, d, generator=g), torch.randn(n, 3, d, generator=g)
    flags = torch.zeros(n, 1, dtype=torch.bool)
    td = TensorDict({"state": z, "state_drop": drops, "action": torch.rand(n, 3), "extra": torch.zeros(n),
                     "next": {"state": z_next, "state_drop": drops_next, "reward": torch.arange(n).float()[:, None],
                              "done": flags, "terminated": flags, "truncated": flags}}, batch_size=[n])
    out = transitions(td, 1.0, ("rgb", "force"), torch.Generator().manual_seed(1))
    assert set(out.keys(True, True)) == set(TRANSITION_KEYS) and len(out) == 2 * n
    assert torch.equal(out[:n]["state"], z)
    aug = out[n:]
    idx = aug["next", "reward"].squeeze(-1).long()  # which transition each copy came from
    for k in range(n):
        i = int(idx[k])
        matches = [j for j in range(3) if torch.equal(aug["state"][k], drops[i, j])]
        assert matches and DROPPABLE[matches[0]] in ("rgb", "force")
        assert torch.equal(aug["next", "state"][k], drops_next[i, matches[0]])  # same modality at t+1
        assert torch.equal(aug["action"][k], td["action"][i])
    assert len(transitions(td, 0.0)) == n
    half = transitions(td, 0.5, ("rgb",), torch.Generator().manual_seed(2))
    assert n < len(half) < 2 * n


def test_demos_with_dropout_hold_z_prime_rows(synthetic_dataset_dir):
    from zoo.rl.sac import load_demos

    model = fresh_model()
    plain = load_demos(model, synthetic_dataset_dir, splits=("train",), only_expert=False, progress=False)
    aug = load_demos(model, synthetic_dataset_dir, splits=("train",), only_expert=False, progress=False,
                     dropout=1.0, dropout_modalities=("depth",), generator=torch.Generator().manual_seed(0))
    assert len(aug) == 2 * len(plain)
    experts_z = model.encode_experts  # the z' of a depth drop differs from z
    assert experts_z is not None
    assert not torch.allclose(aug["state"][len(plain):], plain["state"])
    # the clean-row mask (what rl.state_norm=whiten is fitted on) picks exactly the dropout-free states
    again, clean = load_demos(model, synthetic_dataset_dir, splits=("train",), only_expert=False, progress=False,
                              dropout=1.0, dropout_modalities=("depth",), generator=torch.Generator().manual_seed(0),
                              return_clean=True)
    assert torch.equal(again["state"], aug["state"]) and int(clean.sum()) == len(plain)
    assert torch.equal(again["state"][clean], plain["state"])


def test_policy_on_another_representation_is_refused_naming_both():
    from zoo.rl.policy import RepresentationMismatchError, check_representation, representation_id

    a, b = fresh_model(), fresh_model()
    payload = {"representation": "runs/a/checkpoints/last.ckpt", "representation_id": representation_id(a)}
    check_representation(payload, b, "runs/rl/p", "runs/a/checkpoints/last.ckpt")  # same weights: accepted
    with torch.no_grad():
        next(b.net.parameters()).add_(1.0)
    with pytest.raises(RepresentationMismatchError, match=r"runs/rl/p was trained on runs/a.*not on runs/b.*weights_sha256"):
        check_representation(payload, b, "runs/rl/p", "runs/b/checkpoints/last.ckpt")
    a.thresholds.fit_quantile({m: torch.rand(8) if m != "force" else torch.rand(8, 3) for m in DROPPABLE})
    assert representation_id(a) == payload["representation_id"]  # thresholds are not the representation
    with pytest.raises(RepresentationMismatchError, match="records no representation identity"):
        check_representation({"representation": "x"}, a, "runs/rl/old", "y")


def test_too_few_states_in_the_task_region_is_a_one_line_error(tiny_dataset_dir):
    from zoo.datamodules.peg_insertion import index_episodes
    from zoo.errors import ZooError
    from zoo.fidelity import compensation_fidelity

    refs = index_episodes(tiny_dataset_dir)
    with pytest.raises(ZooError, match="too few to fit the probe"):
        compensation_fidelity(fresh_model("loose"), refs[:3], refs[3:], region_mm=1e-3, max_batches=1)


def test_fidelity_reads_are_checked_like_the_datamodule(synthetic_dataset_dir):
    """A NaN in a test episode is a one-line error naming it, never a zeroed latent in the table."""
    import h5py

    from zoo.datamodules.hdf5 import dataset_path
    from zoo.datamodules.peg_insertion import index_episodes
    from zoo.errors import DatasetError
    from zoo.fidelity import iter_split_batches

    refs = index_episodes(synthetic_dataset_dir)
    with h5py.File(dataset_path(synthetic_dataset_dir, 0), "a") as f:
        f["episodes"][refs[1].group]["depth"][3, 0, :2, :2] = np.nan
    model = fresh_model()
    with pytest.raises(DatasetError, match=f"{refs[1].group}: depth has 4 non-finite"):
        list(iter_split_batches(model, refs))
    kept = list(iter_split_batches(model, refs, bad_data="drop", stride=2))
    assert sum(len(y) for _, y in kept) == sum(len(range(0, 12, 2)) for _ in refs[:-1])


def test_one_encoder_pass_gives_the_same_latents_as_encode_and_compensate():
    """compensate(experts=…) and the fidelity table's Not Comp. (fuse, NaN where nothing is
    usable) reuse one encoder pass and equal compensate(batch) / encode(batch) exactly."""
    model = fresh_model("loose")
    b = random_batch(5, torch.Generator().manual_seed(0))
    b = {k: b[k] for k in ("rgb", "depth", "force", "proprio")}
    b["rgb"][1] = float("nan")
    for k in b:
        b[k][2] = float("nan")  # nothing usable
    with torch.no_grad():
        experts = model.encode_experts(b)
        z, det = model.compensate(b, experts=experts)
        z_ref, det_ref = model.compensate(b)
        as_is = torch.where(det.unusable[:, None], float("nan"), model.fuse(experts))
        torch.testing.assert_close(z, z_ref, equal_nan=True)
        assert torch.equal(det.rejected, det_ref.rejected) and det.unusable.tolist() == [False, False, True, False, False]
        torch.testing.assert_close(as_is, model.encode(b), equal_nan=True)
