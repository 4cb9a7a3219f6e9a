"""``rl.state_norm=whiten`` (beyond the paper): the SAC networks read a PCA-whitened state whose
statistics are fitted on clean latents and travel with the policy checkpoint."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from test_update import _batch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from zoo.errors import ConfigError
from zoo.rl.sac import StateWhitening, fit_state_whitening, make_optimizers
from zoo.rl.train import build_agent, make_update, state_norm_kind
from zoo.validation import check_rl_train_config

RL = {"hidden": 32, "layers": 2, "critic_layer_norm": True, "gamma": 0.99, "tau": 0.005, "alpha_init": 0.2,
      "state_norm": "whiten", "state_norm_floor": 1e-6, "state_clip": 10.0}


def _anisotropic(n=4000, d=16, seed=0):
    """(n, d) latents like CCM's: one direction 500x the variance of the next, offset from 0."""
    g = torch.Generator().manual_seed(seed)
    scales = torch.logspace(-1, -3, d)  # std 0.1 … 0.001, as CCM's components 2–30
    scales[0] = 2.2  # variance 500x the next
    basis, _ = torch.linalg.qr(torch.randn(d, d, generator=g))
    return (torch.randn(n, d, generator=g) * scales) @ basis.T + 3.0


def test_whitening_gives_clean_latents_zero_mean_and_unit_covariance():
    z = _anisotropic()
    y = fit_state_whitening(z, floor=1e-9)(z)
    assert y.mean(0).abs().max() < 1e-3
    cov = torch.cov(y.T.double())
    assert torch.allclose(cov, torch.eye(z.shape[1], dtype=cov.dtype), atol=1e-3)


def test_floor_keeps_rounding_directions_below_unit_variance_and_clip_bounds_outliers():
    z = _anisotropic()
    norm = fit_state_whitening(z, floor=1e-4, clip=4.0)
    var = fit_state_whitening(z, floor=1e-9)(z).var(0)  # unfloored: every direction at 1
    floored = norm(z).var(0)
    assert floored.max() <= 1.0 + 1e-3 and floored.min() < 0.1 and var.min() > 0.99
    far = z[:2] + 1e3
    assert norm(far).abs().max() <= 4.0


def test_fit_refuses_non_finite_or_too_few_states():
    with pytest.raises(ConfigError, match="non-finite"):
        fit_state_whitening(torch.tensor([[0.0, 1.0], [float("nan"), 2.0], [1.0, 1.0]]))
    with pytest.raises(ConfigError, match="≥ 2"):
        fit_state_whitening(torch.zeros(1, 4))


def test_whitened_policy_round_trips_its_statistics_through_the_checkpoint():
    z = _anisotropic(d=128)
    torch.manual_seed(0)
    actor, *_ = build_agent(RL, 128, states=z)
    torch.manual_seed(1)
    loaded, *_ = build_agent(RL, 128)  # identity placeholder, as zoo.rl.evaluate builds it
    probe = z[:5].clone()
    def act(a):
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return a(TensorDict({"state": probe}, batch_size=[5]))["action"]

    before = act(loaded)
    loaded.load_state_dict(actor.state_dict())
    assert torch.equal(act(loaded), act(actor))
    assert not torch.allclose(before, act(actor))
    whitening = [m for m in loaded.modules() if isinstance(m, StateWhitening)]
    assert len(whitening) == 1 and torch.allclose(whitening[0].mean, z.mean(0), atol=1e-4)


def test_sac_update_trains_the_networks_but_not_the_whitening():
    torch.manual_seed(0)
    actor, qvalue, loss, updater = build_agent(RL, 128, states=_anisotropic(d=128))
    norms = [m for m in (*actor.modules(), *qvalue.modules()) if isinstance(m, StateWhitening)]
    assert len(norms) == 2 and norms[0] is not norms[1]
    saved = [n.transform.clone() for n in norms]
    weights = torch.cat([p.detach().flatten().clone() for p in actor.parameters()])
    update = make_update(loss, updater, make_optimizers(loss), actor, bc_weight=1.0)
    demos = _batch(8, 1)
    update(torch.cat([_batch(8, 0), demos]), demos)
    assert all(torch.equal(n.transform, s) for n, s in zip(norms, saved, strict=True))
    assert not torch.equal(weights, torch.cat([p.detach().flatten() for p in actor.parameters()]))


def test_unknown_state_norm_is_refused_in_one_line():
    with pytest.raises(ConfigError, match="rl.state_norm='pca'.*none, whiten"):
        state_norm_kind({"state_norm": "pca"})
    with pytest.raises(ConfigError, match="rl.state_norm='pca'"):
        check_rl_train_config({"seed": 0, "rl": {"state_norm": "pca"}})
    assert state_norm_kind({}) == "none"  # policies trained before the option read z as it is
