"""zoo.models.detection: errors, the threshold fitter (ROC / quantile), detection rules, the Callback."""

from __future__ import annotations

import io
from types import SimpleNamespace

import lightning as L
import pytest
import torch
from lightning.pytorch.loggers import Logger

from zoo.datamodules.contract import DROPPABLE, random_batch
from zoo.models.detection import (
    Detection,
    ThresholdCallback,
    ThresholdFitter,
    detection_auroc,
    reconstruction_errors,
)

INF = float("inf")


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _separable(n: int = 200, seed: int = 0):
    g = _gen(seed)
    clean = {"rgb": torch.rand(n, generator=g), "depth": torch.rand(n, generator=g),
             "force": torch.rand(n, 3, generator=g)}
    corrupted = {"rgb": torch.rand(n, generator=g) + 2, "depth": torch.rand(n, generator=g) + 2,
                 "force": torch.rand(n, 3, generator=g) + 2}
    return clean, corrupted


def _unit_fitter() -> ThresholdFitter:
    """Thresholds 1, training mean 0 and std 1 everywhere."""
    f = ThresholdFitter()
    for m in DROPPABLE:
        getattr(f, f"threshold_{m}").fill_(1.0)
        getattr(f, f"mean_{m}").fill_(0.0)
        getattr(f, f"std_{m}").fill_(1.0)
    return f


def _errors(rgb, depth, force):
    return {"rgb": torch.tensor(rgb, dtype=torch.float32), "depth": torch.tensor(depth, dtype=torch.float32),
            "force": torch.tensor(force, dtype=torch.float32)}


# --- reconstruction errors ---------------------------------------------------------------------
def test_reconstruction_errors_shapes_and_values():
    batch = random_batch(3, _gen())
    recon = {"rgb": batch["rgb"].clone(), "depth": batch["depth"] + 0.5, "force": batch["force"][..., :3].clone()}
    recon["force"][:, :, 1] += 2.0
    err = reconstruction_errors(batch, recon)
    assert err["rgb"].shape == (3,) and err["depth"].shape == (3,) and err["force"].shape == (3, 3)
    assert torch.allclose(err["rgb"], torch.zeros(3))
    assert torch.allclose(err["depth"], torch.full((3,), 0.25))
    assert torch.allclose(err["force"], torch.tensor([0.0, 4.0, 0.0]).expand(3, 3))


def test_nonfinite_input_gives_inf_error():
    batch = random_batch(3, _gen())
    batch["rgb"][0, 1, 5, 5] = float("nan")
    batch["force"][2, 0, 5] = INF  # a torque dim: still the force modality's input
    recon = {"rgb": batch["rgb"].nan_to_num(), "depth": batch["depth"], "force": batch["force"][..., :3].nan_to_num()}
    err = reconstruction_errors(batch, recon)
    assert err["rgb"][0] == INF and torch.isfinite(err["rgb"][1:]).all()
    assert (err["force"][2] == INF).all() and torch.isfinite(err["force"][:2]).all()


# --- fitting -----------------------------------------------------------------------------------
def test_fit_roc_on_separable_errors():
    clean, corrupted = _separable()
    f = ThresholdFitter()
    assert not f.fitted and torch.isnan(f.threshold_force).all()
    f.fit_roc(clean, corrupted)
    f.fit_train_stats(clean)
    assert f.fitted
    for m in DROPPABLE:
        thr = getattr(f, f"threshold_{m}")
        assert ((thr > 1) & (thr < 2)).all(), (m, thr)
    assert f.threshold_force.shape == (3,)
    assert detection_auroc(f, clean, corrupted) == pytest.approx({m: 1.0 for m in DROPPABLE}, abs=1e-6)
    det = f.detect(corrupted)
    assert all(det.corrupted[m].all() for m in DROPPABLE)
    det = f.detect(clean)
    assert not any(det.corrupted[m].any() for m in DROPPABLE) and (det.rejected == -1).all()


def test_fit_roc_handles_inf_corrupted_errors():
    clean, corrupted = _separable()
    corrupted["rgb"] = torch.full((50,), INF)
    f = ThresholdFitter()
    f.fit_roc(clean, corrupted)
    assert torch.isfinite(f.threshold_rgb).all() and f.threshold_rgb >= clean["rgb"].max()


def test_one_class_fallback_warns_and_fits():
    clean, corrupted = _separable()
    del corrupted["force"]
    corrupted["depth"] = torch.empty(0)
    f = ThresholdFitter(quantile=0.9)
    with pytest.warns(UserWarning, match="falling back"):
        f.fit_roc(clean, corrupted)
    assert f.thresholds_fitted
    assert torch.allclose(f.threshold_depth, torch.quantile(clean["depth"], 0.9).reshape(1))
    assert torch.allclose(f.threshold_force, torch.quantile(clean["force"], 0.9, dim=0))
    assert 1 < f.threshold_rgb < 2  # the modality with both classes still uses the ROC


def test_fit_quantile_label_free():
    clean, _ = _separable()
    f = ThresholdFitter()
    f.fit_quantile(clean, q=0.99)
    assert torch.allclose(f.threshold_rgb, torch.quantile(clean["rgb"], 0.99).reshape(1))
    assert f.threshold_force.shape == (3,) and f.thresholds_fitted
    with pytest.raises(ValueError, match="quantile"):
        f.fit_quantile(clean, q=1.5)


# --- detection rules ---------------------------------------------------------------------------
def test_force_two_of_three_rule():
    f = _unit_fitter()
    det = f.detect(_errors([0.1, 0.1, 0.1], [0.1, 0.1, 0.1],
                           [[2.0, 0.5, 0.5], [2.0, 2.0, 0.5], [2.0, 2.0, 2.0]]))
    assert det.corrupted["force"].tolist() == [False, True, True]
    assert det.rejected.tolist() == [-1, 2, 2]
    assert det.scores["force"][0] < 1 < det.scores["force"][1]  # score > 1 ⇔ flagged


def test_zscore_tie_break():
    f = _unit_fitter()
    f.std_depth.fill_(0.1)
    # both rgb and depth fire; rgb has the larger error, depth the larger z-score
    det = f.detect(_errors([3.0, 30.0], [2.0, 1.05], [[0.0] * 3, [0.0] * 3]))
    assert det.corrupted["rgb"].all() and det.corrupted["depth"].all()
    assert det.zscores["depth"][0] == pytest.approx(20.0) and det.zscores["rgb"][0] == pytest.approx(3.0)
    assert det.rejected.tolist() == [1, 0]  # sample 1: rgb z = 30 > depth z = 10.5
    assert det.rejected_names() == ["depth", "rgb"]


def test_nan_input_is_rejected_and_all_nan_unusable():
    f = _unit_fitter()
    batch = random_batch(4, _gen())
    batch["rgb"][0] = float("nan")
    batch["depth"][1] = float("nan")
    batch["force"][1] = float("nan")
    for m in DROPPABLE:
        batch[m][3] = float("nan")
    recon = {"rgb": batch["rgb"].nan_to_num(), "depth": batch["depth"].nan_to_num(),
             "force": batch["force"][..., :3].nan_to_num()}
    det = f.detect(reconstruction_errors(batch, recon))
    assert isinstance(det, Detection)
    assert det.scores["rgb"][0] == INF and det.corrupted["rgb"][0] and det.zscores["rgb"][0] == INF
    assert det.rejected.tolist() == [0, 1, -1, 0]  # several non-finite: first in DROPPABLE order
    assert det.unusable.tolist() == [False, False, False, True]
    proprio_ok = torch.tensor([True, True, True, True])
    assert not f.detect(reconstruction_errors(batch, recon), proprio_finite=proprio_ok).unusable.any()
    nan_errors = _errors([float("nan")], [0.0], [[0.0] * 3])  # a NaN error counts as +inf
    assert f.detect(nan_errors).scores["rgb"][0] == INF


def test_unfitted_fitter_says_so():
    with pytest.raises(RuntimeError, match="thresholds are not fitted"):
        ThresholdFitter().detect(_errors([0.0], [0.0], [[0.0] * 3]))
    f = ThresholdFitter()
    f.fit_quantile(_separable()[0])
    with pytest.raises(RuntimeError, match="mean/std"):
        f.detect(_errors([0.0], [0.0], [[0.0] * 3]))


def test_state_dict_round_trip():
    clean, corrupted = _separable()
    f = ThresholdFitter()
    f.fit_roc(clean, corrupted)
    f.fit_train_stats(clean)
    owner = torch.nn.Module()
    owner.thresholds = f
    buf = io.BytesIO()
    torch.save(owner.state_dict(), buf)
    buf.seek(0)
    fresh = torch.nn.Module()
    fresh.thresholds = ThresholdFitter()
    assert not fresh.thresholds.fitted
    fresh.load_state_dict(torch.load(buf))
    assert fresh.thresholds.fitted
    for name, value in f.named_buffers():
        assert torch.equal(getattr(fresh.thresholds, name), value), name
    assert torch.equal(fresh.thresholds.detect(corrupted).rejected, f.detect(corrupted).rejected)


# --- the callback ------------------------------------------------------------------------------
def _datamodule(synthetic_dm):
    """8 training and 12 validation contract samples in batches of 4 (tests/models/conftest.py)."""
    return synthetic_dm(n_train=8, n_val=12, batch_size=4)


class _FakeModel(L.LightningModule):
    """Errors a model that never saw saturated pixels, a brightness shift or noisy force would make
    (separable for every corruption kind)."""

    def __init__(self) -> None:
        super().__init__()
        self.layer = torch.nn.Linear(1, 1)
        self.thresholds = ThresholdFitter()
        self.register_buffer("robot_mask", torch.zeros(1, 128, 128, dtype=torch.bool))
        self.robot_mask[0, 40:90, 40:90] = True

    def reconstruction_errors(self, batch):
        out = {}
        for m in ("rgb", "depth"):
            x = batch[m].flatten(1)
            out[m] = (((x - 0.5) ** 2).mean(1) + 10 * ((x <= 0) | (x >= 1)).float().mean(1)
                      + 10 * (x.mean(1) - 0.5) ** 2)
        out["force"] = ((batch["force"][..., :3] - 0.5) ** 2).mean(1)
        return out

    def training_step(self, batch, batch_idx):
        return self.layer(batch["proprio"][:, :1]).pow(2).mean()

    def validation_step(self, batch, batch_idx):
        pass

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.0)


class _Recorder(Logger):
    def __init__(self) -> None:
        super().__init__()
        self.logged: dict = {}

    @property
    def name(self):
        return "recorder"

    @property
    def version(self):
        return 0

    def log_hyperparams(self, params, *args, **kwargs):
        pass

    def log_metrics(self, metrics, step=None):
        self.logged.update(metrics)


def test_callback_fits_thresholds_after_fit(tmp_path, synthetic_dm):
    model, logger = _FakeModel(), _Recorder()
    callback = ThresholdCallback(mode="roc", seed=0)
    trainer = L.Trainer(max_steps=1, limit_val_batches=1, accelerator="cpu", logger=logger,
                        callbacks=[callback], enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path)
    trainer.fit(model, datamodule=_datamodule(synthetic_dm))
    f = model.thresholds
    assert f.fitted and model.training
    for m in DROPPABLE:
        assert logger.logged[f"detection/auroc/{m}"] == pytest.approx(1.0, abs=1e-6), m
    assert "detection/threshold/rgb" in logger.logged and "detection/threshold/force_2" in logger.logged
    assert callback.metrics == logger.logged
    # thresholds separate this model's clean validation errors from its corrupted ones
    clean = model.reconstruction_errors(_datamodule(synthetic_dm).val_dataloader().dataset.batch)
    assert (f.detect(clean).rejected == -1).all()


def test_callback_quantile_mode_and_options(synthetic_dm):
    model, dm = _FakeModel(), _datamodule(synthetic_dm)
    callback = ThresholdCallback(mode="quantile", quantile=1.0, kinds=(), max_batches=1)
    trainer = SimpleNamespace(datamodule=dm, logger=None, global_step=0)
    callback.on_fit_end(trainer, model)
    clean = model.reconstruction_errors(dm.val_dataloader().dataset.batch)
    assert torch.allclose(model.thresholds.threshold_rgb, clean["rgb"][:4].max().reshape(1))
    assert model.thresholds.fitted and not any(k.startswith("detection/auroc") for k in callback.metrics)
    with pytest.raises(ValueError, match="roc.*quantile"):
        ThresholdCallback(mode="youden")
    with pytest.raises(ValueError, match="valid kinds"):
        ThresholdCallback(kinds=("snow",))
    assert ThresholdCallback(kinds=("rotation",)).kinds == {"rgb": ("rotation",), "depth": ("rotation",),
                                                            "force": ()}
