"""The learned re-fusion correction (zoo.models.correction): what it fits, where it applies, checkpoints."""

from __future__ import annotations

import pytest
import torch

from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ZooError
from zoo.models.components.base import Experts
from zoo.models.components.encoders import Gaussian
from zoo.models.correction import CorrectionCallback, RefusionCorrection

MODALITIES = ("rgb", "depth", "force", "proprio")
D = 4


def _linear_world(n: int, seed: int, spread: float = 1.0):
    """Every expert a noisy linear view of one task state s (n, 3); the full latent z linear in s
    and z′(−m) a shrunk, misaligned copy of it: what remains after m is dropped still determines z,
    through a linear map the correction can recover and re-fusion alone does not apply."""
    g = torch.Generator().manual_seed(seed)
    fixed = torch.Generator().manual_seed(99)  # the same world for every seed
    views = {m: torch.randn(3, 2 * D, generator=fixed) for m in MODALITIES}
    to_z, skew = torch.randn(3, D, generator=fixed), {m: torch.randn(3, D, generator=fixed) for m in DROPPABLE}
    s = spread * torch.randn(n, 3, generator=g)
    raw = {m: s @ v + 0.01 * torch.randn(n, 2 * D, generator=g) for m, v in views.items()}
    z = s @ to_z
    z_drops = {m: 0.5 * z + 0.3 * s @ skew[m] for m in DROPPABLE}
    experts = Experts({m: Gaussian(r[:, :D], r[:, D:].exp()) for m, r in raw.items()},
                      {m: torch.ones(n, dtype=torch.bool) for m in MODALITIES},
                      {m: torch.zeros(n, dtype=torch.bool) for m in MODALITIES}, raw)
    return experts, z, z_drops


def test_fitted_correction_recovers_the_full_latent_on_new_samples_where_refusion_does_not():
    correction = RefusionCorrection(MODALITIES)
    assert not correction.any_fitted
    experts, z, z_drops = _linear_world(400, seed=0)
    counts = correction.fit([(experts, z, z_drops)], lam=1e-3)
    assert counts == {m: 400 for m in DROPPABLE} and correction.any_fitted and correction.lam == 1e-3
    experts, z, z_drops = _linear_world(100, seed=1, spread=0.5)  # held-out, within the training range
    for m in DROPPABLE:
        before = (z_drops[m] - z).norm(dim=1).mean()
        after = (correction.apply(experts, z_drops[m], m) - z).norm(dim=1).mean()
        assert after < 0.05 * before, (m, float(before), float(after))


def test_unfitted_is_identity_and_a_missing_remaining_expert_keeps_the_refusion():
    experts, z, z_drops = _linear_world(50, seed=2)
    correction = RefusionCorrection(MODALITIES)
    assert torch.equal(correction.apply(experts, z_drops["rgb"], "rgb"), z_drops["rgb"])
    correction.fit([(experts, z, z_drops)], lam=1e-3)
    experts.present["depth"][:5] = False  # depth's input was non-finite on these samples
    out = correction.apply(experts, z_drops["rgb"], "rgb")
    assert torch.equal(out[:5], z_drops["rgb"][:5]) and not torch.allclose(out[5:], z_drops["rgb"][5:])
    # dropping depth itself: depth's features are not inputs, so the missing expert does not matter
    assert not torch.allclose(correction.apply(experts, z_drops["depth"], "depth")[:5], z_drops["depth"][:5])


def test_an_input_outside_the_clean_training_range_keeps_the_refusion():
    """A corrupted expert left among the inputs (detection rejected another modality) must not be
    amplified by the map: outside the clean range the correction does not apply."""
    experts, z, z_drops = _linear_world(400, seed=4)
    correction = RefusionCorrection(MODALITIES)
    correction.fit([(experts, z, z_drops)], lam=1e-3)
    experts, z, z_drops = _linear_world(20, seed=5, spread=0.5)
    inside = correction.apply(experts, z_drops["depth"], "depth")
    experts.raw["rgb"][:3] *= 50.0  # a corrupted image expert, far outside anything clean
    out = correction.apply(experts, z_drops["depth"], "depth")
    assert torch.equal(out[:3], z_drops["depth"][:3])  # the plain re-fusion
    assert torch.equal(out[3:], inside[3:])  # the others corrected as before
    assert torch.allclose(correction.apply(experts, z_drops["rgb"], "rgb"), z, atol=0.1 * float(z.abs().max()))


def test_fit_refuses_too_few_samples_and_a_bad_penalty():
    experts, z, z_drops = _linear_world(20, seed=3)
    with pytest.raises(ZooError, match=r"too few clean samples .* \(need ≥ 32 each\)"):
        RefusionCorrection(MODALITIES).fit([(experts, z, z_drops)])
    with pytest.raises(ZooError, match="lam must be > 0"):
        RefusionCorrection(MODALITIES).fit([(experts, z, z_drops)], lam=0.0)


def test_model_checkpoints_carry_the_fitted_correction_and_old_ones_load_unfitted(tmp_path):
    from tests.rl.rl_helpers import fresh_model, save_checkpoint
    from zoo.models.registry import load_model

    model = fresh_model("tight")  # every modality fires: a sample's corrupted modality is rejected
    g = torch.Generator().manual_seed(0)
    batches = [{"rgb": torch.rand(40, 3, 128, 128, generator=g), "depth": torch.rand(40, 1, 128, 128, generator=g),
                "force": torch.randn(40, 32, 6, generator=g), "proprio": torch.randn(40, 6, generator=g)}]
    batch = {k: v[:8] for k, v in batches[0].items()}
    z_before, det = model.compensate(batch)
    assert model.fit_correction(batches) == {m: 40 for m in DROPPABLE}
    z_after, det_after = model.compensate(batch)
    assert torch.equal(det.rejected, det_after.rejected)
    experts = model.encode_experts(batch)
    for i, m in enumerate(DROPPABLE):  # rejected rows: the corrected re-fusion, and nothing else changed
        rows = det.rejected == i
        assert torch.allclose(z_after[rows], model.correct(experts, m)[rows])
    assert bool((det.rejected >= 0).any()) and not torch.allclose(z_after, z_before)
    loaded = load_model(save_checkpoint(model, tmp_path / "fitted.ckpt"))
    assert loaded.correction.lam == 1.0 and torch.allclose(loaded.compensate(batch)[0], z_after)
    old = {k: v for k, v in model.state_dict().items() if not k.startswith("correction.")}
    save_checkpoint(model, tmp_path / "old.ckpt")
    torch.save({"hyper_parameters": dict(model.hparams), "state_dict": old}, tmp_path / "old.ckpt")
    legacy = load_model(tmp_path / "old.ckpt")  # a checkpoint from before the correction: the paper's re-fusion
    assert not legacy.correction.any_fitted and torch.allclose(legacy.compensate(batch)[0], z_before)


def _bent_world(n: int, seed: int, spread: float = 1.0):
    """:func:`_linear_world` with z bent by a hinge of the task state that z′(−m) lacks: what is left of
    z − z′ after the best affine map of the features (the pose-dependent contact of force, in the task)."""
    experts, z, z_drops = _linear_world(n, seed, spread)
    s = experts.raw["proprio"][:, :3]
    return experts, z + torch.relu(s[:, :1]).square(), z_drops


def test_mlp_kind_recovers_the_nonlinear_residual_that_the_ridge_leaves():
    experts, z, z_drops = _bent_world(1500, seed=0)
    ridge, mlp = RefusionCorrection(MODALITIES), RefusionCorrection(MODALITIES)
    ridge.fit([(experts, z, z_drops)], lam=1e-3)
    mlp.fit([(experts, z, z_drops)], lam=1e-3, kind="mlp", mlp={"hidden": 64, "steps": 600})
    assert (ridge.kind, mlp.kind) == ("ridge", "mlp") and "kind=mlp" in repr(mlp)
    experts, z, z_drops = _bent_world(200, seed=1, spread=0.5)
    for m in DROPPABLE:
        with_ridge = (ridge.apply(experts, z_drops[m], m) - z).norm(dim=1).mean()
        with_mlp = (mlp.apply(experts, z_drops[m], m) - z).norm(dim=1).mean()
        assert with_mlp < 0.5 * with_ridge, (m, float(with_ridge), float(with_mlp))


def test_mlp_kind_round_trips_through_the_state_dict_and_bad_settings_are_refused():
    experts, z, z_drops = _bent_world(200, seed=2)
    fitted = RefusionCorrection(MODALITIES)
    fitted.fit([(experts, z, z_drops)], lam=1e-3, kind="mlp", mlp={"hidden": 16, "steps": 20})
    loaded = RefusionCorrection(MODALITIES)
    loaded.load_state_dict(fitted.state_dict())
    assert loaded.kind == "mlp" and loaded.mlp_w1_force.shape == (16, fitted.mean_force.numel())
    assert torch.equal(loaded.apply(experts, z_drops["force"], "force"), fitted.apply(experts, z_drops["force"], "force"))
    # a ridge fitted over an MLP clears the MLP; a checkpoint from before the kinds reads as a ridge
    fitted.fit([(experts, z, z_drops)], lam=1e-3)
    assert fitted.kind == "ridge" and fitted.mlp_w1_force.numel() == 0
    old = {k: v for k, v in fitted.state_dict().items() if "mlp_" not in k}
    old["_extra_state"] = {"lam": 1e-3}
    legacy = RefusionCorrection(MODALITIES)
    legacy.load_state_dict(old)
    assert legacy.kind == "ridge" and torch.equal(legacy.apply(experts, z_drops["rgb"], "rgb"),
                                                  fitted.apply(experts, z_drops["rgb"], "rgb"))
    with pytest.raises(ZooError, match="refusion correction kind 'cubic' unknown; valid: ridge, mlp"):
        fitted.fit([(experts, z, z_drops)], kind="cubic")
    with pytest.raises(ZooError, match=r"refusion correction mlp: unknown keys \['depth'\]"):
        CorrectionCallback(kind="mlp", mlp={"depth": 3})
    with pytest.raises(ZooError, match=r"mlp.steps must be an integer ≥ 1, got 0"):
        CorrectionCallback(kind="mlp", mlp={"steps": 0})
    with pytest.raises(ZooError, match=r"mlp.hidden must be an integer ≥ 1, got 2.5"):  # never truncated to 2
        CorrectionCallback(kind="mlp", mlp={"hidden": 2.5})
    with pytest.raises(ZooError, match=r"mlp.lr must be a number > 0, got 'fast'"):
        CorrectionCallback(kind="mlp", mlp={"lr": "fast"})
    with pytest.raises(ZooError, match=r"mlp.epochs must be a number ≥ 1, got 0.5"):
        CorrectionCallback(kind="mlp", mlp={"epochs": 0.5})
    with pytest.raises(ZooError, match=r"mlp.weight_decay must be a number ≥ 0, got inf"):
        CorrectionCallback(kind="mlp", mlp={"weight_decay": float("inf")})
    with pytest.raises(ZooError, match=r"mlp.lr must be a number > 0, got True"):
        CorrectionCallback(kind="mlp", mlp={"lr": True})
    with pytest.raises(ZooError, match=r"mlp.lr must be a number > 0, got 0"):
        CorrectionCallback(kind="mlp", mlp={"lr": 0})
