"""``zoo.rl.train.make_update``: one SAC step, the same numbers as the inline update loop it replaced."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from zoo.rl.sac import make_optimizers
from zoo.rl.train import behaviour_cloning_loss, build_agent, make_update

RL = {"hidden": 32, "layers": 2, "critic_layer_norm": True, "gamma": 0.99, "tau": 0.005, "alpha_init": 0.2}


def _batch(n, seed):
    g = torch.Generator().manual_seed(seed)
    flag = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict({"state": torch.randn(n, 128, generator=g), "action": torch.rand(n, 3, generator=g) * 2 - 1,
                       "next": {"state": torch.randn(n, 128, generator=g), "reward": torch.rand(n, 1, generator=g),
                                "done": flag.clone(), "terminated": flag.clone(), "truncated": flag.clone()}},
                      batch_size=[n])


def _agent(fused=False):
    torch.manual_seed(0)
    actor, qvalue, loss, updater = build_agent(RL)
    return actor, loss, updater, make_optimizers(loss, fused=fused)


def _params(loss):
    return torch.cat([p.detach().flatten() for p in loss.parameters()])


def _inline(actor, loss, updater, optims, batch, demos, bc_weight):
    td_loss = loss(batch)
    total = td_loss["loss_actor"] + td_loss["loss_qvalue"] + td_loss["loss_alpha"]
    td_loss["loss_bc"] = behaviour_cloning_loss(actor, demos)
    total = total + bc_weight * td_loss["loss_bc"]
    for o in optims.values():
        o.zero_grad(set_to_none=True)
    total.backward()
    for o in optims.values():
        o.step()
    updater.step()
    return td_loss


def test_update_matches_inline_loop():
    ref, new = _agent(), _agent()
    update = make_update(new[1], new[2], new[3], new[0], bc_weight=10.0)
    for i in range(3):
        demos = _batch(8, 100 + i)
        batch = torch.cat([_batch(8, i), demos])
        torch.manual_seed(i)  # SACLoss samples actions
        a = _inline(*ref, batch, demos, 10.0)
        torch.manual_seed(i)
        b = update(batch, demos)
        for k in ("loss_actor", "loss_qvalue", "loss_alpha", "loss_bc"):
            assert torch.equal(a[k].detach(), b[k]), k
        assert not b["loss_qvalue"].requires_grad
    assert torch.equal(_params(ref[1]), _params(new[1]))


def test_fused_adam_equal_to_rounding():
    ref, new = _agent(), _agent(fused=True)
    upd_ref = make_update(ref[1], ref[2], ref[3])
    upd_new = make_update(new[1], new[2], new[3])
    for i in range(3):
        torch.manual_seed(i)
        upd_ref(_batch(16, i))
        torch.manual_seed(i)
        upd_new(_batch(16, i))
    assert all(o.defaults.get("fused") for o in new[3].values())
    torch.testing.assert_close(_params(new[1]), _params(ref[1]), rtol=1e-5, atol=1e-6)


def test_bf16_update_keeps_float32_state_moves_like_fp32_and_is_off_by_default():
    import pytest

    from zoo.cli import compose
    from zoo.errors import ConfigError

    assert compose("rl_train", ["run=x"]).rl.precision == "32-true"  # the default stays float32
    ref, new = _agent(), _agent()
    start = _params(ref[1])
    upd_ref = make_update(ref[1], ref[2], ref[3])
    upd_new = make_update(new[1], new[2], new[3], precision="bf16-mixed")
    for i in range(3):
        torch.manual_seed(i)
        a = upd_ref(_batch(16, i))
        torch.manual_seed(i)
        b = upd_new(_batch(16, i))
        for k in ("loss_actor", "loss_qvalue", "loss_alpha"):
            assert b[k].dtype == torch.float32, k
            torch.testing.assert_close(b[k], a[k], rtol=0.05, atol=0.05)
    # weights, Adam moments and the target critics stay float32; both precisions take the same step
    # up to bf16 rounding: the bf16 step's difference from fp32 is small against the step itself
    assert all(p.dtype == torch.float32 for p in new[1].parameters())
    assert all(v.dtype == torch.float32 for o in new[3].values() for st in o.state.values() for v in st.values()
               if torch.is_tensor(v) and v.is_floating_point())
    step = (_params(ref[1]) - start).norm()
    assert 0 < (_params(new[1]) - _params(ref[1])).norm() < 0.2 * step  # > 0: autocast did run in bf16
    with pytest.raises(ConfigError, match="rl.precision='fp8'"):
        make_update(new[1], new[2], new[3], precision="fp8")


def test_bf16_update_on_a_cpu_without_bf16_units_is_warned_about():
    from zoo.rl import update_precision_warning

    assert "without bf16 units" in update_precision_warning("bf16-mixed", ())
    assert update_precision_warning("bf16-mixed", ("avx512_bf16",)) is None
    assert update_precision_warning("32-true", ()) is None
