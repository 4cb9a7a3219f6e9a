"""Issue 13: training stops at the first non-finite loss or gradient (no NaN checkpoint), load_model
refuses non-finite weights, and zoo.fit's bad config values fail in one line before any training."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import zoo
from tests.conftest import write_synthetic_dataset
from zoo.errors import ConfigError, ZooError
from zoo.fit import CONFIG_DIR, _check_resumable, fit
from zoo.models.ccm.torch_model import CCM
from zoo.models.finite_guard import NonFiniteTrainingError
from zoo.models.lightning_base import ZooLightningModule
from zoo.models.registry import CheckpointError, build_model

REPO = Path(__file__).resolve().parent.parent


def _cfg(data_dir, run_dir, extra=()):
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose("fit", overrides=[
            f"data.dir={data_dir}", "data.batch_size=4", "data.collect_if_empty=false", "debug=fast",
            "logger=none", "callbacks.thresholds=null", f"run_dir={run_dir}", "trainer.max_epochs=3",
            "callbacks.model_checkpoint.every_n_train_steps=1",
            *extra])


def _break_losses(monkeypatch, at_step: int, how):
    """From training step ``at_step`` on, ``how(terms)`` edits CCM's loss terms."""
    original_losses, original_step = CCM.losses, ZooLightningModule.training_step
    clock = {"step": -1}

    def training_step(self, batch, batch_idx):
        clock["step"] = self.global_step
        try:
            return original_step(self, batch, batch_idx)
        finally:
            clock["step"] = -1

    def losses(self, batch, robot_mask, generator=None, sample=True, all_distances=False):
        terms, extras = original_losses(self, batch, robot_mask, generator=generator, sample=sample,
                                        all_distances=all_distances)
        if clock["step"] >= at_step:
            how(terms)
        return terms, extras

    monkeypatch.setattr(ZooLightningModule, "training_step", training_step)

    monkeypatch.setattr(CCM, "losses", losses)


def _finite_checkpoints(run_dir):
    for ckpt in (run_dir / "checkpoints").glob("*.ckpt"):
        state = torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]
        bad = [k for k, v in state.items() if torch.is_tensor(v) and v.is_floating_point() and "thresholds" not in k
               and not torch.isfinite(v).all()]
        assert not bad, (ckpt, bad[:3])
        zoo.load_model(ckpt)  # loads: nothing non-finite in it


def test_a_nan_loss_term_stops_training_naming_step_and_term(synthetic_dataset_dir, tmp_path, monkeypatch):
    def nan_depth(terms):
        terms["depth"] = terms["depth"] * float("nan")
        terms["loss"] = terms["loss"] + terms["depth"]

    _break_losses(monkeypatch, at_step=3, how=nan_depth)
    run_dir = tmp_path / "run"
    with pytest.raises(NonFiniteTrainingError) as err:
        fit(_cfg(synthetic_dataset_dir, run_dir))
    msg = str(err.value)
    assert "\n" not in msg and "step 3 " in msg and "depth=nan" in msg and "rgb=" not in msg
    assert isinstance(err.value, ZooError)  # the CLI prints it as `error: …` and exits 2
    assert (run_dir / "checkpoints" / "last.ckpt").is_file()  # the steps before it were saved …
    _finite_checkpoints(run_dir)  # … and no checkpoint holds a non-finite weight
    assert not (run_dir / "metrics.json").exists()


class _InfGrad(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        return x.clone()

    @staticmethod
    def backward(ctx, g):
        return g * float("inf")


def test_a_non_finite_gradient_stops_before_the_optimizer_step(synthetic_dataset_dir, tmp_path, monkeypatch):
    def inf_grad(terms):
        terms["loss"] = _InfGrad.apply(terms["loss"])

    _break_losses(monkeypatch, at_step=2, how=inf_grad)
    run_dir = tmp_path / "run"
    with pytest.raises(NonFiniteTrainingError, match=r"step 2 .*non-finite gradient of net\.") as err:
        fit(_cfg(synthetic_dataset_dir, run_dir))
    assert "loss=" in str(err.value)
    _finite_checkpoints(run_dir)


def test_load_model_refuses_non_finite_weights(tmp_path):
    model = build_model("ccm")
    state = model.state_dict()
    name = next(k for k, v in state.items() if k.startswith("net.") and v.is_floating_point())
    state[name] = state[name].detach().clone().contiguous()
    state[name].view(-1)[:5] = float("nan")
    path = tmp_path / "nan.ckpt"
    torch.save({"hyper_parameters": dict(model.hparams), "state_dict": state}, path)
    with pytest.raises(CheckpointError) as err:
        zoo.load_model(path)
    msg = str(err.value)
    assert "\n" not in msg and "5 non-finite weight(s)" in msg and name in msg
    state[name].view(-1)[:5] = 0.0
    torch.save({"hyper_parameters": dict(model.hparams), "state_dict": state}, path)
    assert zoo.load_model(path).checkpoint_path == str(path.resolve())


@pytest.mark.parametrize("extra, message", [
    (["seed=abc"], "seed must be an integer in [0, 4294967295], got 'abc'"),
    (["data.num_workers=-1"], "data.num_workers must be an integer ≥ 0, got -1"),
    (["data.batch_size=-4"], "data.batch_size must be an integer ≥ 1, got -4"),
    (["data.bad_data=ignore"], "data.bad_data must be one of refuse, drop"),
    (["model=ss_ccm", "callbacks.thresholds={_target_: zoo.models.detection.ThresholdCallback}"],
     "model=ss_ccm has no reconstruction decoders: set model.detector_checkpoint"),
    (["model=ss_ccm", "callbacks.thresholds={_target_: zoo.models.detection.ThresholdCallback}",
      "model.detector_checkpoint=/nonexistent/last.ckpt"], "no such checkpoint file"),
])
def test_bad_fit_config_fails_before_any_work(synthetic_dataset_dir, tmp_path, extra, message):
    run_dir = tmp_path / "run"
    with pytest.raises(ZooError) as err:
        fit(_cfg(synthetic_dataset_dir, run_dir, extra))
    assert message in str(err.value) and "\n" not in str(err.value)
    assert not run_dir.exists()  # nothing trained, nothing written


def test_data_dir_that_is_a_file_is_a_config_error(tmp_path):
    regular = tmp_path / "file.h5"
    regular.write_text("not a folder")
    with pytest.raises(ConfigError, match="is a file, not a directory"):
        fit(_cfg(regular, tmp_path / "run"))
    assert regular.read_text() == "not a folder"


def test_resume_refuses_a_foreign_file_or_another_models_checkpoint(synthetic_dataset_dir, tmp_path):
    run_dir = tmp_path / "run"
    last = run_dir / "checkpoints" / "last.ckpt"
    last.parent.mkdir(parents=True)
    torch.save({"something": torch.zeros(2)}, last)
    with pytest.raises(ConfigError, match="is not a zoo.fit checkpoint"):
        fit(_cfg(synthetic_dataset_dir, run_dir))
    ccm = build_model("ccm")
    torch.save({"pytorch-lightning_version": "2.6", "hyper_parameters": dict(ccm.hparams),
                "state_dict": ccm.state_dict()}, last)
    with pytest.raises(ConfigError, match="holds a model=ccm fusion=poe run; model=mfm fusion=poe cannot resume"):
        fit(_cfg(synthetic_dataset_dir, run_dir, ["model=mfm"]))
    with pytest.raises(ConfigError, match=r"does not match this model config \(net\..*shape"):
        fit(_cfg(synthetic_dataset_dir, run_dir, ["model.latent_dim=64"]))
    assert last.is_file()  # refused, never moved or overwritten


def test_cli_bad_values_are_one_line_exit_2(tmp_path):
    write_synthetic_dataset(tmp_path / "d")
    for args, message in [(["seed=abc"], "error: seed must be an integer"),
                          (["model=ss_ccm"], "error: model=ss_ccm has no reconstruction decoders")]:
        proc = subprocess.run([sys.executable, "-m", "zoo.fit", *args, f"data.dir={tmp_path / 'd'}", "logger=none",
                               f"hydra.run.dir={tmp_path / 'run'}"], capture_output=True, text=True, cwd=REPO,
                              timeout=300)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2, proc.stderr[-1500:]
        assert lines and lines[-1].startswith(message) and "Traceback" not in proc.stderr
        assert not (tmp_path / "run" / "checkpoints").exists()


def test_a_checkpoint_from_before_the_local_statistics_still_resumes(tmp_path):
    """A CCM checkpoint saved before the detection thresholds gained their local statistics (no
    ``thresholds.local._extra_state``) passes the resume check and loads strictly, the statistics empty."""
    ccm = build_model("ccm")
    old = {k: v for k, v in ccm.state_dict().items() if not k.endswith("local._extra_state")}
    assert len(old) == len(ccm.state_dict()) - 1
    ckpt = {"pytorch-lightning_version": "2.6", "hyper_parameters": dict(ccm.hparams), "state_dict": old}
    cfg = OmegaConf.create({"model": {"name": "ccm"}, "fusion": {"name": "poe"}})
    _check_resumable(tmp_path / "last.ckpt", ckpt, cfg, build_model("ccm"))
    fresh = build_model("ccm")
    fresh.load_state_dict(old, strict=True)
    assert fresh.thresholds.local.stats == {}
