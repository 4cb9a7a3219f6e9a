"""``trainer.precision``: auto resolution, autocast in the training step only, fp32 everywhere else."""

from __future__ import annotations

import torch
from hydra import compose, initialize_config_dir

import zoo.precision as zp
from zoo.fit import CONFIG_DIR, fit
from zoo.models.lightning_base import ZooLightningModule


def _cpuinfo(tmp_path, flags):
    p = tmp_path / "cpuinfo"
    p.write_text(f"model name\t: Test CPU\nflags\t\t: fpu sse2 {' '.join(flags)}\n")
    return p


def test_cpu_flags(tmp_path):
    assert zp.cpu_bf16_flags(_cpuinfo(tmp_path, ["avx512f", "amx_bf16", "avx512_bf16"])) == ("amx_bf16", "avx512_bf16")
    assert zp.cpu_bf16_flags(_cpuinfo(tmp_path, ["avx2"])) == ()
    assert zp.cpu_bf16_flags(tmp_path / "missing") == ()


def test_resolve_precision(monkeypatch):
    monkeypatch.setattr(zp, "cpu_bf16_flags", lambda *a: ("amx_bf16",))
    cpu = {"accelerator": "cpu", "devices": 1, "precision": "auto"}
    for speedup, want in [(1.9, "bf16-mixed"), (1.02, "32-true")]:
        monkeypatch.setattr(zp, "probe_bf16", lambda model, b, s=speedup: {"fp32_s": 1.0, "bf16_s": 1 / s, "speedup": s})
        assert zp.resolve_precision(cpu, model=object(), log=None) == want
    monkeypatch.setattr(zp, "cpu_bf16_flags", lambda *a: ())
    assert zp.resolve_precision(cpu, model=object(), log=None) == "32-true"  # no bf16 units: never probed
    assert zp.resolve_precision({**cpu, "precision": "bf16-mixed"}) == "bf16-mixed"
    assert zp.resolve_precision({**cpu, "precision": "32"}) == "32-true"
    assert zp.resolve_precision({"accelerator": "gpu", "precision": "auto"}) in ("bf16-mixed", "16-mixed")
    assert zp.precision_plugin("32-true", cpu) is None
    assert isinstance(zp.precision_plugin("bf16-mixed", cpu), zp.TrainingOnlyMixedPrecision)


def test_probe_leaves_rng_and_model_alone(monkeypatch, tmp_path):
    from zoo.models import build_model

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    model = build_model("ccm", "poe")
    before = {k: v.clone() for k, v in model.state_dict().items() if torch.is_tensor(v)}
    rng = torch.get_rng_state()
    r = zp.probe_bf16(model, 2)
    assert r["fp32_s"] > 0 and r["bf16_s"] > 0 and r["speedup"] > 0
    assert torch.equal(torch.get_rng_state(), rng)
    assert all(torch.allclose(before[k].float(), v.float(), rtol=0, atol=0, equal_nan=True)
               for k, v in model.state_dict().items() if torch.is_tensor(v))
    assert zp.probe_bf16(model, 2) == r  # cached
    assert (tmp_path / "zoo" / "precision.json").is_file()


def test_bf16_fit_autocasts_training_only(synthetic_dataset_dir, tmp_path, monkeypatch):
    seen: dict[str, set] = {"train": set(), "val": set(), "errors": set()}
    orig_train, orig_val = ZooLightningModule.training_step, ZooLightningModule.validation_step
    orig_err = ZooLightningModule.reconstruction_errors

    def train_step(self, *a, **k):
        seen["train"].add(torch.is_autocast_enabled("cpu"))
        return orig_train(self, *a, **k)

    def val_step(self, *a, **k):
        seen["val"].add(torch.is_autocast_enabled("cpu"))
        return orig_val(self, *a, **k)

    def errors(self, *a, **k):
        seen["errors"].add(torch.is_autocast_enabled("cpu"))
        out = orig_err(self, *a, **k)
        assert all(v.dtype == torch.float32 for v in out.values())
        return out

    monkeypatch.setattr(ZooLightningModule, "training_step", train_step)
    monkeypatch.setattr(ZooLightningModule, "validation_step", val_step)
    monkeypatch.setattr(ZooLightningModule, "reconstruction_errors", errors)
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("fit", overrides=[
            f"data.dir={synthetic_dataset_dir}", "data.batch_size=4", "data.collect_if_empty=false", "debug=fast",
            f"run_dir={tmp_path / 'run'}", "logger=none", "trainer.precision=bf16-mixed",
            "callbacks.thresholds.mode=quantile", "callbacks.thresholds.kinds=[]"])
    metrics, objects = fit(cfg)
    assert seen["train"] == {True} and seen["val"] == {False}
    assert seen["errors"] <= {False}  # whatever the threshold fit calls after training runs without autocast
    assert objects["model"].hparams["config"]["trainer"]["precision"] == "bf16-mixed"
    assert all(p.dtype == torch.float32 for p in objects["model"].parameters())
    assert torch.isfinite(torch.tensor(metrics["train/loss"]))
