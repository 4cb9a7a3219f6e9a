"""Fusion: PoE against the closed-form product of Gaussians; dropping = fusing without the expert."""

from __future__ import annotations

import pytest
import torch

from zoo.errors import ConfigError
from zoo.models.components.encoders import Gaussian
from zoo.models.components.fusion import ConcatFusion, PoEFusion, make_fusion

MODS = ("rgb", "depth", "force", "proprio")


def _experts(b=5, d=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {m: Gaussian(torch.randn(b, d, generator=g), torch.rand(b, d, generator=g) * 2 + 0.05) for m in MODS}


def _all_present(experts):
    return {m: torch.ones(e.mean.shape[0], dtype=torch.bool) for m, e in experts.items()}


def closed_form(gaussians):
    """Product of Gaussians N(mu_i, var_i) times the N(0, 1) prior, dimension by dimension."""
    mean = torch.zeros_like(gaussians[0].mean, dtype=torch.float64)
    var = torch.zeros_like(mean)
    for j in range(mean.shape[1]):
        for b in range(mean.shape[0]):
            mus = [0.0] + [float(g.mean[b, j]) for g in gaussians]
            vs = [1.0] + [float(g.var[b, j]) for g in gaussians]
            precision = sum(1 / v for v in vs)
            var[b, j] = 1 / precision
            mean[b, j] = sum(mu / v for mu, v in zip(mus, vs, strict=False)) / precision
    return mean, var


def test_poe_matches_closed_form_with_prior():
    experts = _experts(b=3, d=8)
    out = PoEFusion(latent_dim=8)(experts, _all_present(experts))
    mean, var = closed_form(list(experts.values()))
    torch.testing.assert_close(out.mean.double(), mean, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out.var.double(), var, rtol=1e-5, atol=1e-6)


def test_poe_with_no_experts_is_the_prior():
    experts = _experts(b=2, d=4)
    none = {m: torch.zeros(2, dtype=torch.bool) for m in experts}
    out = PoEFusion(latent_dim=4)(experts, none)
    torch.testing.assert_close(out.mean, torch.zeros(2, 4))
    torch.testing.assert_close(out.var, torch.ones(2, 4))


@pytest.mark.parametrize("fusion", ["poe", "concat"])
def test_dropping_equals_fusing_without_the_expert(fusion):
    torch.manual_seed(0)
    f = make_fusion(fusion, latent_dim=128)
    experts = _experts()
    present = _all_present(experts)
    present["rgb"] = torch.zeros(5, dtype=torch.bool)
    dropped = f(experts, present)
    without = {m: e for m, e in experts.items() if m != "rgb"}
    fused_without = f(without, {m: p for m, p in present.items() if m != "rgb"})
    torch.testing.assert_close(dropped.mean, fused_without.mean)
    torch.testing.assert_close(dropped.var, fused_without.var)
    # the dropped expert's values do not matter at all, not even NaN
    poisoned = dict(experts, rgb=Gaussian(torch.full((5, 128), float("nan")), torch.full((5, 128), float("nan"))))
    out = f(poisoned, present)
    torch.testing.assert_close(out.mean, dropped.mean)
    if fusion == "poe":
        mean, var = closed_form(list(without.values()))
        torch.testing.assert_close(dropped.mean.double(), mean, rtol=1e-5, atol=1e-6)


def test_per_sample_mask():
    experts = _experts(b=4, d=16)
    f = PoEFusion(latent_dim=16)
    present = _all_present(experts)
    present["depth"] = torch.tensor([True, False, True, False])
    out = f(experts, present)
    full = f(experts, _all_present(experts))
    without = f({m: e for m, e in experts.items() if m != "depth"}, present)
    torch.testing.assert_close(out.mean[[0, 2]], full.mean[[0, 2]])
    torch.testing.assert_close(out.mean[[1, 3]], without.mean[[1, 3]])


def test_concat_output_shapes_and_positive_variance():
    f = ConcatFusion(latent_dim=128)
    out = f(_experts(), _all_present(_experts()))
    assert out.mean.shape == out.var.shape == (5, 128)
    assert bool((out.var > 0).all())


def test_unknown_fusion_lists_valid_names():
    with pytest.raises(ConfigError, match="valid fusion names: poe, concat"):
        make_fusion("sum")


def _agreeing_experts(b=4, d=16, seed=1):
    """Experts that all report the same mean, each with its own precision."""
    g = torch.Generator().manual_seed(seed)
    mean = torch.randn(b, d, generator=g)
    return {m: Gaussian(mean.clone(), torch.rand(b, d, generator=g) * 20 + 0.5) for m in MODS}


def test_poe_without_prior_is_the_precision_weighted_average():
    experts = _experts(b=3, d=8)
    out = PoEFusion(latent_dim=8, prior_precision=0.0)(experts, _all_present(experts))
    precision = sum(1 / e.var.double() for e in experts.values())
    mean = sum(e.mean.double() / e.var.double() for e in experts.values()) / precision
    torch.testing.assert_close(out.mean.double(), mean, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out.var.double(), 1 / precision, rtol=1e-5, atol=1e-6)


def test_dropping_an_agreeing_expert_moves_z_only_when_the_prior_is_in_the_product():
    """The reason for prior_precision=0: with the N(0, I) expert, z′(−m) ≠ z even when every expert
    says the same; without it, dropping an agreeing expert leaves the fused mean where it was."""
    experts = _agreeing_experts()
    present = _all_present(experts)
    without_rgb = dict(present, rgb=torch.zeros(4, dtype=torch.bool))
    shift = {}
    for p in (1.0, 0.0):
        f = PoEFusion(latent_dim=16, prior_precision=p)
        shift[p] = float((f(experts, present).mean - f(experts, without_rgb).mean).abs().max())
    assert shift[1.0] > 1e-3
    assert shift[0.0] < 1e-5


def test_poe_without_prior_and_no_expert_is_the_prior():
    experts = _experts(b=2, d=4)
    none = {m: torch.zeros(2, dtype=torch.bool) for m in experts}
    out = PoEFusion(latent_dim=4, prior_precision=0.0)(experts, none)
    torch.testing.assert_close(out.mean, torch.zeros(2, 4))
    torch.testing.assert_close(out.var, torch.ones(2, 4))


@pytest.mark.parametrize("bad", [-0.5, float("inf"), float("nan"), "1", True, None])
def test_poe_refuses_a_bad_prior_precision(bad):
    with pytest.raises(ConfigError, match="fusion.prior_precision"):
        make_fusion("poe", latent_dim=8, prior_precision=bad)
