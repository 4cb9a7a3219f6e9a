"""``python -m zoo.fit``: a short fit on the tiny real dataset, reload, resume, CLI errors, DDP."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

import zoo
from zoo.fit import CONFIG_DIR, fit

REPO = Path(__file__).resolve().parent.parent


def _cfg(overrides):
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose("fit", overrides=overrides)


def _overrides(data_dir, run_dir, tb_root, extra=()):
    return [
        f"data.dir={data_dir}", "data.batch_size=4", "data.collect_if_empty=false", "debug=fast",
        f"run_dir={run_dir}", f"tb_root={tb_root}", *extra,
    ]


def test_fit_reload_and_resume(tiny_dataset_dir, tmp_path, monkeypatch):
    run_dir, tb = tmp_path / "run", tmp_path / "tb"
    metrics, objects = fit(_cfg(_overrides(tiny_dataset_dir, run_dir, tb)))
    ckpt = run_dir / "checkpoints" / "last.ckpt"
    assert ckpt.is_file() and objects["checkpoint"] == str(ckpt)
    assert objects["trainer"].global_step == 2
    assert 4.2e6 < metrics["parameters"] < 7.0e6
    assert "train/loss" in metrics
    # one TensorBoard root, run named by model, fusion and seed
    assert list((tb / "ccm-poe-seed0").rglob("events.out.tfevents.*"))
    # the checkpoint reloads (weights only) into the same encoder, with the data's statistics
    model, dm = objects["model"].eval(), objects["datamodule"]
    loaded = zoo.load_model(ckpt)
    assert loaded.normalizer.fitted
    # OOD thresholds were fitted after training and re-saved into the checkpoint
    assert loaded.thresholds.fitted and metrics["detection/threshold/rgb"] > 0
    torch.testing.assert_close(loaded.thresholds.threshold_force, model.thresholds.threshold_force)
    torch.testing.assert_close(loaded.normalizer.force_lo, dm.normalizer.force_lo)
    assert torch.equal(loaded.robot_mask, dm.robot_mask.reshape(1, 128, 128).bool())
    batch = next(iter(dm.train_dataloader()))
    torch.testing.assert_close(loaded.encode(batch, drop=("depth",)), model.encode(batch, drop=("depth",)),
                               rtol=0, atol=0)
    # rerun with the same run directory: resumes from last.ckpt (2 more steps, not 4 from scratch).
    # What training starts from must be the checkpoint's step, weights and optimiser state — a run
    # from scratch would also end at step 4 / epoch 2 with these settings.
    saved = torch.load(ckpt, map_location="cpu", weights_only=True)
    seen = {}

    def on_train_start(self):
        seen["step"], seen["epoch"] = self.global_step, self.current_epoch
        seen["weights"] = {k: v.detach().clone() if torch.is_tensor(v) else v for k, v in self.state_dict().items()}
        seen["optimizer"] = copy.deepcopy(self.trainer.optimizers[0].state_dict())  # Adam updates it in place

    monkeypatch.setattr(type(model), "on_train_start", on_train_start)
    _, objects2 = fit(_cfg(_overrides(tiny_dataset_dir, run_dir, tb, ["trainer.max_epochs=2"])))
    assert objects2["trainer"].global_step == 4
    assert objects2["trainer"].current_epoch == 2
    assert seen["step"] == saved["global_step"] == 2 and seen["epoch"] == 1
    assert set(seen["weights"]) == set(saved["state_dict"])
    for key, value in saved["state_dict"].items():
        if torch.is_tensor(value):
            assert torch.equal(seen["weights"][key].cpu(), value), key
    state, want = seen["optimizer"]["state"], saved["optimizer_states"][0]["state"]
    assert len(want) > 0 and set(state) == set(want)
    for index, entry in want.items():
        for name, value in entry.items():  # Adam's step count and both moments
            torch.testing.assert_close(torch.as_tensor(state[index][name]).cpu(), torch.as_tensor(value),
                                       rtol=0, atol=0, msg=f"optimizer state {index}.{name}")
    # and the weights moved on from there (2 more steps were trained)
    moved = objects2["model"].state_dict()
    assert any(not torch.equal(moved[k].cpu(), v) for k, v in saved["state_dict"].items()
               if k.startswith("net.") and torch.is_tensor(v))


def test_cli_unknown_names_fail_in_one_line():
    for arg, word in [("model=vae", "model"), ("fusion=sum", "fusion")]:
        proc = subprocess.run([sys.executable, "-m", "zoo.fit", arg], capture_output=True, text=True, cwd=REPO,
                              timeout=120)
        assert proc.returncode == 2
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: unknown {word}")
        assert "valid" in lines[0] and ("ccm" in lines[0] or "poe" in lines[0])


def test_ddp_two_cpu_processes(tiny_dataset_dir, tmp_path):
    """trainer=ddp on CPU (gloo), two processes, a few steps, through the real CLI."""
    run_dir = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "zoo.fit", "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2",
           *_overrides(tiny_dataset_dir, run_dir, tmp_path / "tb"), "logger=none", "hydra.run.dir=" + str(run_dir)]
    cmd.remove(f"run_dir={run_dir}")
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stderr[-1500:]
    assert "Starting with 2 processes" in proc.stdout + proc.stderr
    assert (run_dir / "checkpoints" / "last.ckpt").is_file()
    model = zoo.load_model(run_dir / "checkpoints" / "last.ckpt")
    assert model.hparams["config"]["trainer"]["strategy"] == "ddp"


def test_fit_fits_the_refusion_correction_after_training_unless_switched_off(tiny_dataset_dir, tmp_path):
    """The default callbacks fit the learned re-fusion correction into the checkpoint (resumable);
    ``callbacks.correction=null`` leaves the paper's re-fusion; too small a training split is refused
    before any step."""
    from zoo.errors import ZooError
    from zoo.models.correction import CorrectionCallback

    run_dir, tb = tmp_path / "run", tmp_path / "tb"
    metrics, _ = fit(_cfg(_overrides(tiny_dataset_dir, run_dir, tb, ["logger=none"])))
    loaded = zoo.load_model(run_dir / "checkpoints" / "last.ckpt")
    assert loaded.correction.any_fitted and metrics["correction/samples_rgb"] >= 32
    assert loaded.correction.kind == "mlp" and loaded.correction.mlp_w1_force.numel() > 0  # the default kind
    _, objects = fit(_cfg(_overrides(tiny_dataset_dir, run_dir, tb, ["logger=none", "trainer.max_epochs=2"])))
    assert objects["trainer"].global_step == 4  # resumed from the checkpoint holding the fitted correction
    plain_dir = tmp_path / "plain"
    fit(_cfg(_overrides(tiny_dataset_dir, plain_dir, tb, ["logger=none", "callbacks.correction=null"])))
    assert not zoo.load_model(plain_dir / "checkpoints" / "last.ckpt").correction.any_fitted
    small = CorrectionCallback()
    small.min_samples = 10 ** 6
    trainer = type("T", (), {"datamodule": objects["datamodule"]})()
    with pytest.raises(ZooError, match=r"callbacks.correction: the training split holds \d+ samples, fewer than"):
        small.on_fit_start(trainer, objects["model"])
