"""zoo.models.detection: errors, the threshold fitter (ROC / quantile), detection rules, the Callback."""

from __future__ import annotations

import io
import math
from types import SimpleNamespace

import lightning as L
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from lightning.pytorch.loggers import Logger

from zoo.datamodules.contract import DROPPABLE, random_batch
from zoo.models.detection import (
    Detection,
    ThresholdCallback,
    ThresholdFitter,
    detection_auroc,
    reconstruction_errors,
    resolve_kinds,
)
from zoo.models.detection.local import LocalStatistics
from zoo.models.detection.memory import POSE_NEIGHBOURS, CleanMemory
from zoo.models.detection.scores import image_maps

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

    def detection_features(self, batch, features, local=None, memory=None):
        """Every feature the fused error (what the errors above are), leave-one-out ones too."""
        errors = self.reconstruction_errors(batch)
        return {m: {f: errors[m] for f in fs} for m, fs in features.items()}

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
    callback = ThresholdCallback(mode="roc", seed=0, score="fused")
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
    callback = ThresholdCallback(mode="quantile", quantile=1.0, kinds=(), max_frames=1, score="fused")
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


def test_callback_budget_counts_frames_whatever_the_batch_size(synthetic_dm):
    """The clean training, clean validation and corrupted validation passes read ``max_frames``
    frames each (whole batches): a fit at batch 4 and a refit at batch 8 of the same model read the
    same frames (as a count of batches, the refit read twice as many and fitted other thresholds)."""
    class Counting(_FakeModel):
        frames = 0

        def reconstruction_errors(self, batch):
            self.frames += len(batch["rgb"])
            return super().reconstruction_errors(batch)

    def frames_read(batch_size: int, max_frames: int | None) -> int:
        model = Counting()
        dm = synthetic_dm(n_train=16, n_val=24, batch_size=batch_size)
        ThresholdCallback(mode="roc", max_frames=max_frames, score="fused").on_fit_end(
            SimpleNamespace(datamodule=dm, logger=None, global_step=0), model)
        return model.frames

    passes = 2 + sum(len(k) for k in resolve_kinds(None).values())  # clean train, clean val, each kind
    assert frames_read(4, 8) == frames_read(8, 8) == 8 * passes
    assert frames_read(8, 6) == 8 * passes  # whole batches: the first batch reaching 6
    assert frames_read(4, None) == 16 + 24 * (passes - 1)
    with pytest.raises(ConfigError, match="callbacks.thresholds.max_frames"):
        ThresholdCallback(max_frames=0)
    with pytest.raises(ConfigError, match="callbacks.thresholds.calibration_frames"):
        ThresholdCallback(calibration_frames=2.5)


# --- score choices, conformal thresholds, held-out faults (issue 11) --------------------------
from zoo.errors import ConfigError  # noqa: E402
from zoo.models.detection import (  # noqa: E402
    SCORES,
    ScoreMismatch,
    bootstrap_auroc,
    conformal_threshold,
    detection_features,
)


def _standardised_fitter(score: str = "loo", modalities=DROPPABLE) -> ThresholdFitter:
    """A fitter of a standardised score with identity feature statistics (score = log feature)."""
    f = ThresholdFitter(modalities=modalities, score=score)
    f.feature_stats = {m: {feat: [0.0, 1.0] for feat in f.recipe.features(m)} for m in f.modalities}
    for m in DROPPABLE:
        getattr(f, f"mean_{m}").fill_(0.0)
        getattr(f, f"std_{m}").fill_(1.0)
    return f


@pytest.mark.parametrize("split,alpha", [("max", 0.05), ("bonferroni", 0.05), ("max", 0.2)])
def test_conformal_false_alarm_rate_within_its_bound(split, alpha):
    """Exchangeable clean scores (3 correlated modalities): the whole-sample false-alarm rate,
    averaged over calibration draws, lies in [α − 1/(n+1), α] (split conformal's guarantee; the
    union bound makes Bonferroni conservative)."""
    g = _gen(3)
    n, n_test, trials = 299, 400, 150
    rates = []
    for _ in range(trials):
        shared = torch.randn(n + n_test, generator=g)
        clean = {m: shared + torch.randn(n + n_test, generator=g) * s for m, s in zip(DROPPABLE, (0.5, 1.0, 2.0), strict=True)}
        f = _standardised_fitter("fused_z")
        f.fit_conformal({m: v[:n] for m, v in clean.items()}, alpha=alpha, split=split)
        det = f.detect({m: v[n:] for m, v in clean.items()})
        rates.append(float((det.rejected >= 0).float().mean()))
    rate = sum(rates) / trials
    se = (alpha * (1 - alpha) / (trials * n_test)) ** 0.5 + (alpha / n) ** 0.5 / trials ** 0.5
    assert rate <= alpha + 3 * se, (rate, alpha)
    if split == "max":
        assert rate >= alpha - 1 / (n + 1) - 3 * se, (rate, alpha)


def test_conformal_threshold_is_the_order_statistic():
    scores = torch.arange(1, 100, dtype=torch.float32)  # n = 99
    assert conformal_threshold(scores, 0.01) == 99.0  # ⌈100 · 0.99⌉ = 99th smallest
    assert conformal_threshold(scores, 0.1) == 90.0  # ⌈100 · 0.9⌉ = 90
    with_inf = torch.cat([scores, torch.tensor([float("inf")])])  # a non-finite clean input counts
    assert conformal_threshold(with_inf, 0.01) == INF  # n = 100: ⌈101 · 0.99⌉ = 100th, the inf
    assert conformal_threshold(with_inf, 0.02) == 99.0


def test_conformal_with_too_few_clean_samples_says_how_many():
    f = _standardised_fitter("fused_z")
    few = {m: torch.rand(50) for m in DROPPABLE}
    with pytest.raises(ConfigError, match=r"at least 99 clean calibration samples, got 50") as info:
        f.fit_conformal(few, alpha=0.01)
    assert "\n" not in str(info.value)
    three_hundred = {m: torch.rand(250) for m in DROPPABLE}
    with pytest.raises(ConfigError, match=r"at least 299 clean calibration samples .*got 250"):
        f.fit_conformal(three_hundred, alpha=0.01, split="bonferroni")
    f.fit_conformal({m: torch.rand(99) for m in DROPPABLE}, alpha=0.01)  # exactly enough
    assert f.thresholds_fitted and f.mode == "conformal"


class _LinearExperts:
    """A synthetic 'model' for :func:`detection_features`: each modality's expert is the mean of its
    input, fused by precision-weighted averaging (rgb's precision dominates, as an over-confident
    expert would), and each decoder paints the fused value everywhere."""

    precision = {"rgb": 18.0, "depth": 1.0, "force": 1.0}

    def __init__(self) -> None:
        self.robot_mask = torch.ones(1, 128, 128, dtype=torch.bool)
        self.net = self

    def encode_experts(self, batch):
        return {m: batch[m].flatten(1).mean(dim=1) for m in DROPPABLE}

    def fuse(self, experts, drop=()):
        keep = [m for m in DROPPABLE if m not in drop]
        w = torch.tensor([self.precision[m] for m in keep])
        return (torch.stack([experts[m] for m in keep], dim=1) * w).sum(dim=1) / w.sum()

    def reconstruct_from_experts(self, experts, robot_mask, drop=()):
        z = self.fuse(experts, drop)
        b = z.shape[0]
        return {"rgb": z.reshape(b, 1, 1, 1).expand(b, 3, 128, 128),
                "depth": z.reshape(b, 1, 1, 1).expand(b, 1, 128, 128),
                "force": z.reshape(b, 1, 1).expand(b, 32, 3)}


def _shared_latent_batch(n: int, g: torch.Generator) -> dict:
    v = torch.rand(n, generator=g) * 0.5 + 0.25
    noise = lambda *s: 0.02 * torch.randn(n, *s, generator=g)  # noqa: E731
    return {"rgb": (v.reshape(n, 1, 1, 1) + noise(3, 128, 128)), "depth": (v.reshape(n, 1, 1, 1) + noise(1, 128, 128)),
            "force": (v.reshape(n, 1, 1) + noise(32, 6)), "proprio": torch.zeros(n, 6)}


def test_leave_one_out_points_at_the_corrupted_modality_where_the_fused_score_does_not():
    """rgb shifted off the shared latent: the fused z follows rgb's dominant expert, so the fused
    errors of depth and force grow more than rgb's own and the paper's rule rejects a clean
    sensor; decoded from z′(−rgb), rgb is far from what depth and force predict."""
    g = _gen(5)
    model = _LinearExperts()
    train, clean = _shared_latent_batch(300, g), _shared_latent_batch(300, g)
    bad = dict(_shared_latent_batch(100, g))
    bad["rgb"] = bad["rgb"] + 0.3
    want = {"loo": {m: ("err_loo",) for m in DROPPABLE}, "fused": {m: ("err",) for m in DROPPABLE}}
    rejected = {}
    for score in ("fused", "loo"):
        feats = {name: detection_features(model, b, model.encode_experts(b), want[score])
                 for name, b in (("train", train), ("clean", clean), ("bad", bad))}
        f = ThresholdFitter(score=score)
        if score == "fused":
            errs = {k: {m: d[m]["err"] for m in d} for k, d in feats.items()}
            f.fit_train_stats(errs["train"])
            f.fit_quantile(errs["clean"], 0.99)
            det = f.detect(errs["bad"])
        else:
            f.fit_feature_stats(feats["train"])
            for m in DROPPABLE:
                getattr(f, f"mean_{m}").fill_(0.0)
                getattr(f, f"std_{m}").fill_(1.0)
            f.fit_conformal(f.scores_from_features(feats["clean"]), alpha=0.01)
            det = f.detect(f.scores_from_features(feats["bad"]))
        rejected[score] = det.rejected
    assert float((rejected["loo"] == 0).float().mean()) >= 0.95
    assert float((rejected["fused"] == 0).float().mean()) <= 0.05


def test_two_sided_score_flags_an_input_that_is_too_easy():
    f = _standardised_fitter("loo_fused_2s")
    clean = {m: {"err_loo": torch.full((200,), 1.0) * torch.linspace(0.5, 2, 200),
                 "err": torch.linspace(0.5, 2, 200)} for m in DROPPABLE}
    f.fit_feature_stats(clean)
    f.fit_conformal(f.scores_from_features(clean), alpha=0.05)
    easy = {m: {"err_loo": torch.full((4,), 1.0), "err": torch.full((4,), 1.0)} for m in DROPPABLE}
    easy["force"]["err"] = torch.full((4,), 1e-6)  # a constant window the decoder nails
    det = f.detect(f.scores_from_features(easy))
    assert det.rejected_names() == ["force"] * 4
    # the score is the max of the recipe's standardised terms (err_loo, err), the two-sided err term the larger here
    terms = f.term_scores(easy)["force"]
    assert terms.shape == (4, 2) and torch.equal(terms.max(dim=1).values, f.scores_from_features(easy)["force"])
    assert bool((terms[:, 1] > terms[:, 0]).all())
    with pytest.raises(ValueError, match="has no standardised terms"):
        ThresholdFitter(score="fused").term_scores(easy)


def test_scores_fitted_under_one_choice_are_refused_under_another(tmp_path):
    f = _standardised_fitter("loo")
    f.fit_conformal({m: torch.rand(200) for m in DROPPABLE}, alpha=0.01)
    f.check_score("loo")
    f.check_score(None)
    with pytest.raises(ScoreMismatch, match=r"detection.score=loo, not fused") as info:
        f.check_score("fused")
    assert "\n" not in str(info.value) and isinstance(info.value, ConfigError)
    with pytest.raises(ConfigError, match="valid scores"):
        f.check_score("snow")
    # the choice, the mode and the feature statistics travel in the checkpoint (weights_only)
    owner = torch.nn.Module()
    owner.thresholds = f
    torch.save(owner.state_dict(), tmp_path / "t.pt")
    fresh = torch.nn.Module()
    fresh.thresholds = ThresholdFitter()
    fresh.load_state_dict(torch.load(tmp_path / "t.pt", weights_only=True))
    t = fresh.thresholds
    assert (t.score_name, t.mode, t.alpha, t.split) == ("loo", "conformal", 0.01, "max")
    assert t.feature_stats == f.feature_stats and t.fitted


def test_checkpoint_from_before_the_score_choice_loads_as_the_papers_score():
    f = _unit_fitter()
    old = {k: v for k, v in f.state_dict().items() if k != "_extra_state"}
    fresh = ThresholdFitter(score="loo")
    fresh.load_state_dict(old)
    assert fresh.score_name == "fused" and fresh.legacy and fresh.fitted


def test_rejection_picks_the_largest_normalised_margin():
    f = _standardised_fitter("fused_z")
    f.fit_conformal({m: torch.linspace(0, 1, 199) for m in DROPPABLE}, alpha=0.01)  # T ≈ 1
    det = f.detect({"rgb": torch.tensor([3.0, 1.5]), "depth": torch.tensor([2.0, 4.0]), "force": torch.tensor([0.0, 0.0])})
    assert det.rejected_names() == ["rgb", "depth"]
    assert det.zscores["rgb"][0] == pytest.approx(3.0 - float(f.threshold_rgb))


def test_every_score_choice_is_computable_from_one_encoder_pass():
    model = _LinearExperts()
    batch = _shared_latent_batch(4, _gen())
    batch["rgb"][1] = float("nan")
    local = LocalStatistics()
    local.accumulate(image_maps(model, _shared_latent_batch(4, _gen(1)), ("rgb", "depth")))
    local.finish()
    memory = CleanMemory()
    train = _shared_latent_batch(4, _gen(1))
    for m in DROPPABLE:
        memory.add(m, train[m])
    memory.add_pose(train["proprio"], {m: train[m] for m in ("rgb", "depth")})
    memory.finish()
    for name, recipe in SCORES.items():
        feats = detection_features(model, batch, model.encode_experts(batch), {m: recipe.features(m) for m in DROPPABLE},
                                   local=local, memory=memory)
        for m in DROPPABLE:
            for feat, v in feats[m].items():
                assert v.shape[0] == 4, (name, m, feat)
                if m == "rgb":
                    assert bool(torch.isinf(v[1]).all()), (name, feat)


def test_bootstrap_interval_over_episodes():
    g = _gen(2)
    clean, bad = torch.randn(400, generator=g), torch.randn(400, generator=g) + 1.0
    ep = torch.arange(400) // 40
    auc, lo, hi = bootstrap_auroc(clean, bad, ep, ep, n_boot=200)
    assert lo < auc < hi and 0.7 < auc < 0.8 and hi - lo < 0.15
    assert math.isnan(bootstrap_auroc(clean, bad, torch.zeros(400), torch.zeros(400))[1])  # one episode: none


def test_held_out_faults_are_separate_and_reproducible():
    from zoo.corruptions import (
        ALL_KINDS,
        HELD_OUT_KINDS,
        KINDS,
        UNSEEN_KINDS,
        corrupt,
        corrupt_random,
    )

    assert KINDS == {"rgb": ("occlusion", "lighting", "rotation"), "depth": ("occlusion", "rotation"),
                     "force": ("blackout", "noise_0.5", "noise_0.25", "noise_0.1")}
    assert not any(set(HELD_OUT_KINDS[m]) & set(KINDS[m]) for m in KINDS)
    assert not any(set(UNSEEN_KINDS[m]) & set(ALL_KINDS[m]) for m in KINDS)  # nothing selected on them
    batch = random_batch(4, _gen())
    for m, ks in {m: HELD_OUT_KINDS[m] + UNSEEN_KINDS[m] for m in KINDS}.items():
        for k in ks:
            a = corrupt(batch, m, k, _gen(1), torch.ones(1, 128, 128, dtype=torch.bool))
            b = corrupt(batch, m, k, _gen(1), torch.ones(1, 128, 128, dtype=torch.bool))
            assert a[m].shape == batch[m].shape and torch.equal(a[m], b[m]), (m, k)
            assert not torch.equal(a[m], batch[m]), (m, k)
            assert bool(torch.isfinite(a[m]).all())
    assert resolve_kinds(None) == KINDS  # fitting and evaluation default to the paper's kinds
    assert resolve_kinds(HELD_OUT_KINDS) == HELD_OUT_KINDS and resolve_kinds(UNSEEN_KINDS) == UNSEEN_KINDS
    _, drawn = corrupt_random(batch, "force", _gen(), return_kinds=True)  # RL rollouts: the paper's only
    assert set(drawn) <= set(KINDS["force"])


def test_proprio_reported_and_encode_agrees_with_compensate_on_all_nan():
    from zoo.models.registry import build_model

    model = build_model("ccm").eval()
    for m in DROPPABLE:
        model.thresholds.threshold(m).fill_(1e30)
        getattr(model.thresholds, f"mean_{m}").fill_(0.0)
        getattr(model.thresholds, f"std_{m}").fill_(1.0)
    batch = random_batch(3, _gen())
    batch["proprio"][1, 0] = float("nan")
    for k in ("rgb", "depth", "force", "proprio"):
        batch[k][2] = float("nan")
    with torch.no_grad():
        z, det = model.compensate(batch)
        enc = model.encode(batch)
    assert det.proprio_nonfinite.tolist() == [False, True, True]
    assert det.unusable.tolist() == [False, False, True]
    assert bool(torch.isnan(z[2]).all()) and bool(torch.isnan(enc[2]).all())
    torch.testing.assert_close(z[:2], enc[:2])


def test_callback_conformal_mode_with_a_standardised_score(synthetic_dm):
    model, dm = _FakeModel(), synthetic_dm(n_train=8, n_val=40, batch_size=4)
    callback = ThresholdCallback(mode="conformal", alpha=0.1, score="loo_fused", calibration_frames=20,
                                 max_frames=8)
    callback.on_fit_end(SimpleNamespace(datamodule=dm, logger=None, global_step=0), model)
    f = model.thresholds
    assert f.fitted and (f.score_name, f.mode, f.alpha) == ("loo_fused", "conformal", 0.1)
    assert set(f.feature_stats["rgb"]) == {"err_loo", "err"}
    t = float(f.threshold_rgb)
    assert float(f.threshold_depth) == t and torch.allclose(f.threshold_force, torch.full((3,), t))  # one T
    for m in DROPPABLE:
        assert callback.metrics[f"detection/auroc/{m}"] > 0.9, m
    assert callback.metrics["detection/calibration_false_rejection"] <= 0.1


def test_callback_refuses_too_small_a_calibration_split_before_training(synthetic_dm):
    model, dm = _FakeModel(), synthetic_dm(n_train=8, n_val=12, batch_size=4)
    trainer = SimpleNamespace(datamodule=dm, logger=None, global_step=0)
    with pytest.raises(ConfigError, match=r"need at least 99 clean calibration frames, the validation split gives 12"):
        ThresholdCallback(mode="conformal", alpha=0.01).on_fit_start(trainer, model)
    with pytest.raises(ConfigError, match=r"at least 299 .*gives 12"):
        ThresholdCallback(mode="conformal", alpha=0.01, split="bonferroni").on_fit_start(trainer, model)
    ThresholdCallback(mode="conformal", alpha=0.1).on_fit_start(trainer, model)  # 9 needed: fine
    ThresholdCallback(mode="roc").on_fit_start(trainer, model)


def test_youden_threshold_recovers_the_known_optimum_on_overlapping_scores():
    """Overlapping classes with a unique optimum: clean ~ N(0, 1), corrupted ~ N(μ, 1). Youden's
    J(t) = Φ(t) − Φ(t − μ) peaks where the densities cross, t = μ/2. With 40k samples per class the
    fitted threshold lands within ±0.15 of it (separable classes would accept any threshold in the
    gap, which is what the older test could not tell apart)."""
    from zoo.models.detection.metrics import youden_threshold

    g = torch.Generator().manual_seed(0)
    clean, corrupted = torch.randn(40_000, generator=g), torch.randn(40_000, generator=g) + 2.0
    t = youden_threshold(clean, corrupted)
    assert 0.85 < t < 1.15
    shifted = youden_threshold(clean, torch.randn(40_000, generator=g) + 3.0)  # optimum at 1.5
    assert 1.35 < shifted < 1.65


def test_sensor_features_see_local_boxes_dead_sensors_and_exposure():
    """The ``sensor`` recipe's own features on hand-made inputs: a 16×16 box the whole-image error
    dilutes 64× stands out in the worst-window error; a blacked-out force window has no range at
    all; a darkened image moves the input mean (a two-sided term) with no decoding."""
    model = _LinearExperts()
    g = _gen(3)
    batch = _shared_latent_batch(6, g)
    recipe = SCORES["sensor"]
    need = {m: recipe.features(m) for m in DROPPABLE}
    clean = detection_features(model, batch, model.encode_experts(batch), need)
    bad = {k: v.clone() for k, v in batch.items()}
    bad["depth"][:, :, 40:56, 40:56] = 1.0     # one 16×16 box, 1/64 of the image
    bad["force"][:] = 0.0                     # blackout
    bad["rgb"] = bad["rgb"] * 0.4             # dark
    f = detection_features(model, bad, model.encode_experts(bad), need)
    assert bool((f["depth"]["patch"] > 20 * clean["depth"]["patch"]).all())
    assert bool((f["depth"]["patch"] / clean["depth"]["patch"] > 2 * f["depth"]["err"] / clean["depth"]["err"]).all())
    assert bool((f["force"]["range"] == 0).all()) and bool((clean["force"]["range"] > 0).all())
    assert torch.allclose(f["rgb"]["intensity"], 0.4 * clean["rgb"]["intensity"], rtol=1e-5)
    fitter = _standardised_fitter("sensor")
    fitter.fit_feature_stats(clean)
    fitter.fit_conformal(fitter.scores_from_features(clean), alpha=0.2)
    for m in DROPPABLE:  # each corrupted modality scores above every clean sample of it
        assert bool(fitter.scores_from_features(f)[m].min() > fitter.scores_from_features(clean)[m].max())


def _scene_batch(n: int, g: torch.Generator) -> dict:
    """Images of a fixed camera: a static textured background, plus a busy band (rows 0–31) whose
    pixels change from frame to frame as a moving arm's would."""
    background = torch.rand(1, 1, 128, 128, generator=torch.Generator().manual_seed(7)) * 0.5 + 0.25
    batch = _shared_latent_batch(n, g)
    for m, c in (("rgb", 3), ("depth", 1)):
        x = background.expand(n, c, 128, 128).clone() + 0.01 * torch.randn(n, c, 128, 128, generator=g)
        x[:, :, :32] = torch.rand(n, c, 32, 128, generator=g)
        batch[m] = x
    return batch


def test_local_features_judge_a_box_by_what_its_location_usually_shows():
    """A faint 16×16 box (+0.15) on the static background is far outside what those pixels ever do,
    while the busy band's clean frames change by more everywhere: standardised per location, every
    boxed frame scores above every clean one; the unstandardised worst window (``patch``) ranks
    clean busy-band noise above the box."""
    model, g = _LinearExperts(), _gen(11)
    local = LocalStatistics()
    for _ in range(4):
        local.accumulate(image_maps(model, _scene_batch(16, g), ("rgb", "depth")))
    local.finish()
    clean = _scene_batch(32, g)
    boxed = {k: v.clone() for k, v in clean.items()}
    for m in ("rgb", "depth"):
        boxed[m][:, :, 80:96, 40:56] += 0.15
    want = {m: ("local_residual", "local_error", "local_input", "patch") for m in ("rgb", "depth")}
    fc = detection_features(model, clean, model.encode_experts(clean), want, local=local)
    fb = detection_features(model, boxed, model.encode_experts(boxed), want, local=local)
    for m in ("rgb", "depth"):
        for f in ("local_residual", "local_input"):
            assert bool(fb[m][f].min() > fc[m][f].max()), (m, f)
        assert bool(fb[m]["patch"].min() < fc[m]["patch"].max()), m  # what the per-location statistics add


def test_local_statistics_round_trip_and_refuse_other_image_sizes():
    model, g = _LinearExperts(), _gen(12)
    fitter = ThresholdFitter(score="local")
    assert not fitter.local.fitted("rgb") and not fitter.stats_fitted
    fitter.local.accumulate(image_maps(model, _scene_batch(8, g), ("rgb", "depth")))
    fitter.local.finish()
    state = fitter.state_dict()
    other = ThresholdFitter(score="local")
    other.load_state_dict(state)
    for m in ("rgb", "depth"):
        for name, (mean, std) in fitter.local.stats[m].items():
            assert torch.equal(other.local.stats[m][name][0], mean) and torch.equal(other.local.stats[m][name][1], std)
    old = {k: v for k, v in state.items() if not k.startswith("local.")}  # a checkpoint from before: none fitted
    ThresholdFitter(score="local").load_state_dict(old)
    small = {m: {k: v[:, :, :16, :16] for k, v in mm.items()} for m, mm in image_maps(model, _scene_batch(2, g), ("rgb",)).items()}
    with pytest.raises(ValueError, match="another size than the training data"):
        fitter.local.features("rgb", small["rgb"], ["local_input"])
    with pytest.raises(RuntimeError, match="local statistics of depth are not fitted"):
        LocalStatistics().features("depth", small["rgb"], ["local_input"])


def _two_mode_scene(n: int, g: torch.Generator) -> dict:
    """A fixed camera over a bright table (0.8) that a dark arm (0.2) covers in rows 32–95 of
    about half the frames: those pixels are table or arm, never anything else (bimodal)."""
    batch = _shared_latent_batch(n, g)
    arm = torch.rand(n, generator=g) < 0.5
    for m, c in (("rgb", 3), ("depth", 1)):
        x = torch.full((n, c, 128, 128), 0.8) + 0.005 * torch.randn(n, c, 128, 128, generator=g)
        x[arm, :, 32:96] = 0.2 + 0.005 * torch.randn(int(arm.sum()), c, 64, 128, generator=g)
        batch[m] = x.clamp(0, 1)
    return batch


def test_novelty_flags_a_box_of_a_value_its_location_never_shows():
    """A black 16×16 box where the arm-or-table band is: 0 never appears there, so every boxed frame
    is farther from its nearest clean cell than any clean frame; the per-location mean/std
    (``local_input``) sees under 2 σ (the band's clean std is large) and ranks some clean frames
    above boxed ones."""
    model, g = _LinearExperts(), _gen(21)
    memory, local = CleanMemory(), LocalStatistics()
    for _ in range(4):
        train = _two_mode_scene(32, g)
        for m in ("rgb", "depth"):
            memory.add(m, train[m])
        local.accumulate(image_maps(model, train, ("rgb", "depth")))
    memory.finish()
    local.finish()
    assert memory.memory["rgb"].shape[1:] == (3, 32, 32) and memory.memory["rgb"].dtype == torch.uint8
    clean = _two_mode_scene(64, g)
    boxed = {k: v.clone() for k, v in clean.items()}
    for m in ("rgb", "depth"):
        boxed[m][:, :, 56:72, 40:56] = 0.0
    want = {m: ("novelty", "local_input") for m in ("rgb", "depth")}
    fc = detection_features(model, clean, model.encode_experts(clean), want, local=local, memory=memory)
    fb = detection_features(model, boxed, model.encode_experts(boxed), want, local=local, memory=memory)
    for m in ("rgb", "depth"):
        assert bool(fb[m]["novelty"].min() > 5 * fc[m]["novelty"].max()), m
        assert bool(fb[m]["local_input"].min() < fc[m]["local_input"].max()), m  # what the memory adds


def test_cell_memory_round_trip_refusals_and_the_fit_fills_it():
    g = _gen(22)
    fitter = ThresholdFitter(score="novelty")
    assert fitter.memory_modalities() == ("rgb", "depth") and not fitter.stats_fitted
    for m in ("rgb", "depth"):
        fitter.memory.add(m, _two_mode_scene(8, g)[m])
    fitter.memory.finish()
    state = fitter.state_dict()
    other = ThresholdFitter(score="novelty")
    other.load_state_dict(state)
    assert all(torch.equal(other.memory.memory[m], fitter.memory.memory[m]) for m in ("rgb", "depth"))
    old = {k: v for k, v in state.items() if not k.startswith("memory.")}  # a checkpoint from before: none stored
    assert not ThresholdFitter(score="novelty").memory.fitted("rgb") and ThresholdFitter().memory_modalities() == ()
    ThresholdFitter(score="novelty").load_state_dict(old)
    with pytest.raises(ValueError, match="another size than the training data"):
        fitter.memory.novelty("rgb", torch.zeros(2, 3, 64, 64))
    with pytest.raises(RuntimeError, match="clean memory of depth \(novelty\) is not fitted"):
        CleanMemory().novelty("depth", torch.zeros(2, 1, 128, 128))
    with pytest.raises(ValueError, match="need at least 2"):
        one = CleanMemory()
        one.add("rgb", torch.zeros(1, 3, 128, 128))
        one.finish()
    for bad in (1, 1.5, "abc"):
        with pytest.raises(ConfigError, match="memory_frames must be an integer ≥ 2"):
            ThresholdCallback(memory_frames=bad)
    # only each cell's distinct values are kept: the nearest distances are those of every frame
    frames = torch.rand(12, 3, 128, 128, generator=g).round(decimals=1)  # few distinct values per cell
    frames[6:] = frames[:6]
    exact = CleanMemory()
    exact.add("rgb", frames)
    exact.finish()
    assert exact.memory["rgb"].shape[0] <= 6
    query = torch.rand(5, 3, 128, 128, generator=g)
    cq = torch.nn.functional.avg_pool2d(query, 4)
    cm = (torch.nn.functional.avg_pool2d(frames, 4) * 255).round() / 255  # the stored (uint8) cells
    brute = (cq[:, None] - cm[None]).norm(dim=2).amin(dim=1, keepdim=True)  # (5, 1, 32, 32)
    assert torch.allclose(exact.novelty_map("rgb", query), brute, atol=1e-5)
    # the first checkpoints of the memory stored every frame: loaded, they are deduplicated the same way
    legacy = CleanMemory()
    legacy.set_extra_state({"rgb": (cm * 255).round().to(torch.uint8)})
    assert torch.equal(legacy.memory["rgb"], exact.memory["rgb"])
    reloaded = CleanMemory()
    reloaded.set_extra_state(exact.get_extra_state())
    assert torch.equal(reloaded.memory["rgb"], exact.memory["rgb"])
    # the callback stores at most memory_frames frames, strided across the training set
    dataset = [{"rgb": torch.full((3, 128, 128), i / 40), "depth": torch.zeros(1, 128, 128)} for i in range(40)]
    fresh = ThresholdFitter(score="novelty")
    ThresholdCallback(score="novelty", memory_frames=10).fit_memory(
        [torch.utils.data.DataLoader(dataset, batch_size=8)], fresh)
    assert fresh.memory.memory["rgb"].shape[0] == 10
    assert fresh.memory.memory["depth"].shape[0] == 1  # every frame's depth is the same: one value kept
    stored = fresh.memory.memory["rgb"][:, 0, 0, 0].float()
    assert torch.allclose(stored, torch.arange(0, 40, 4) / 40 * 255, atol=0.5)  # frames 0, 4, …, 36
    every = ThresholdFitter(score="novelty")  # memory_frames=None: every frame
    ThresholdCallback(score="novelty", memory_frames=None).fit_memory(
        [torch.utils.data.DataLoader(dataset, batch_size=8)], every)
    assert every.memory.memory["rgb"].shape[0] == 40


def _arm_at(position: torch.Tensor, c: int) -> torch.Tensor:
    """(B, c, 128, 128): a table (0.8) with a dark 24 px arm (0.2) whose column follows proprio x."""
    x = torch.full((len(position), c, 128, 128), 0.8)
    for i, p in enumerate(position):
        col = int((float(p.clamp(-1.9, 1.9)) + 2) * 26)  # x in [-2, 2] -> column 0 … 104
        x[i, :, 40:88, col:col + 24] = 0.2
    return x


def _arm_memory_and_clean_frames(g, novelty: bool = False):
    """A pose memory of 4·POSE_NEIGHBOURS synthetic arm frames along x ∈ [−2, 2] (the neighbours span
    a quarter of the arm's path; ``novelty``: their cells too) and 8 clean frames along [−1.8, 1.8]."""
    memory = CleanMemory()
    train = _shared_latent_batch(4 * POSE_NEIGHBOURS, g)
    train["proprio"][:, 0] = torch.linspace(-2, 2, 4 * POSE_NEIGHBOURS)
    for m, c in (("rgb", 3), ("depth", 1)):
        train[m] = _arm_at(train["proprio"][:, 0], c)
        if novelty:
            memory.add(m, train[m])
    memory.add_pose(train["proprio"], {m: train[m] for m in ("rgb", "depth")})
    memory.finish()
    clean = _shared_latent_batch(8, g)
    clean["proprio"][:, 0] = torch.linspace(-1.8, 1.8, 8)
    for m, c in (("rgb", 3), ("depth", 1)):
        clean[m] = _arm_at(clean["proprio"][:, 0], c)
    return memory, clean


def test_pose_flags_a_stale_frame_that_every_single_frame_score_passes():
    """A stuck camera: the frame of another sample, arm elsewhere. Every value at every location was
    seen (novelty passes it), but not with the end effector where proprioception puts it now."""
    model, g = _LinearExperts(), _gen(24)
    memory, clean = _arm_memory_and_clean_frames(g, novelty=True)
    stale = {**clean, **{m: clean[m].roll(4, dims=0) for m in ("rgb", "depth")}}  # arm moved ≥ 1 unit
    want = {m: ("novelty", "pose") for m in ("rgb", "depth")}
    fc = detection_features(model, clean, model.encode_experts(clean), want, memory=memory)
    fs = detection_features(model, stale, model.encode_experts(stale), want, memory=memory)
    for m in ("rgb", "depth"):
        assert bool(fs[m]["pose"].min() > 5 * fc[m]["pose"].max()), m
        assert bool(fs[m]["novelty"].max() <= fc[m]["novelty"].max() + 1e-6), m  # what pose adds
    # without a finite end-effector position pose has no evidence (0), not a comparison with the origin's frames
    lost = {**stale, "proprio": stale["proprio"].clone()}
    lost["proprio"][0, 0] = float("nan")
    pose = memory.pose("rgb", lost["rgb"], lost["proprio"])
    assert float(pose[0]) == 0.0 and torch.equal(pose[1:], fs["rgb"]["pose"][1:])


def test_texture_flags_noise_dead_pixels_and_blur_that_the_cell_means_average_away():
    """Read noise and dead pixels leave every 8 px cell mean where a clean frame of that pose has it
    (pose passes them) but add fine detail there; a blur removes the detail the arm's edges have."""
    model, g = _LinearExperts(), _gen(26)
    memory, clean = _arm_memory_and_clean_frames(g)
    noisy = {**clean, **{m: (clean[m] + 0.05 * torch.randn(clean[m].shape, generator=g)).clamp(0, 1)
                         for m in ("rgb", "depth")}}
    dead = {**clean, **{m: torch.where(torch.rand(8, 1, 128, 128, generator=g) < 0.01, 1.0, clean[m])
                        for m in ("rgb", "depth")}}
    blurred = {**clean, **{m: F.avg_pool2d(F.pad(clean[m], (2, 2, 2, 2), mode="replicate"), 5, stride=1)
                           for m in ("rgb", "depth")}}
    want = {m: ("pose", "texture") for m in ("rgb", "depth")}
    f = {name: detection_features(model, b, model.encode_experts(b), want, memory=memory)
         for name, b in (("clean", clean), ("noisy", noisy), ("dead", dead), ("blurred", blurred))}
    for m in ("rgb", "depth"):
        assert float(f["clean"][m]["texture"].max()) < 0.5, m  # clean: within a quantisation level or so
        for fault in ("noisy", "dead", "blurred"):
            assert bool(f[fault][m]["texture"].min() > 4 * f["clean"][m]["texture"].max() + 1.0), (m, fault)
        assert bool(f["noisy"][m]["pose"].max() < 0.05), m  # the cell means barely move: what texture adds
    # the texture cells travel in the checkpoint (uint8), and a memory without them says what is missing
    reloaded = CleanMemory()
    reloaded.set_extra_state(memory.get_extra_state())
    assert reloaded.pose_frames["rgb_texture"].dtype == torch.uint8
    assert torch.equal(reloaded.texture("rgb", noisy["rgb"], noisy["proprio"]), f["noisy"]["rgb"]["texture"])
    with pytest.raises(RuntimeError, match=r"clean memory of rgb \(texture\) is not fitted"):
        CleanMemory().texture("rgb", noisy["rgb"], noisy["proprio"])


def test_force_reading_novelty_and_roughness_see_an_offset_and_a_frozen_sensor():
    """Clean F/T readings on a line (every channel moves with one contact force): an offset leaves
    it though each channel stays in its clean range; a frozen window is too smooth (roughness)."""
    model, g = _LinearExperts(), _gen(25)
    memory = CleanMemory()

    def windows(n):
        f = 0.2 + 0.6 * torch.rand(n, 1, 1, generator=g) + 0.02 * torch.randn(n, 32, 1, generator=g)
        return {**_shared_latent_batch(n, g), "force": f.expand(n, 32, 6).clone()}

    memory.add("force", windows(64)["force"])
    memory.finish()
    assert memory.memory["force"].shape[1] == 6 and memory.memory["force"].dtype == torch.float32
    clean = windows(16)
    offset = {**clean, "force": clean["force"] + torch.tensor([0.15, -0.15, 0.15, -0.15, 0.15, -0.15])}
    frozen = {**clean, "force": clean["force"][:, :1].expand(16, 32, 6).clone()}
    want = {"force": ("novelty", "roughness", "range")}
    f = {name: detection_features(model, b, model.encode_experts(b), want, memory=memory)["force"]
         for name, b in (("clean", clean), ("offset", offset), ("frozen", frozen))}
    assert bool(f["offset"]["novelty"].min() > 3 * f["clean"]["novelty"].max())
    assert bool(f["frozen"]["roughness"].max() < 1e-6 < f["clean"]["roughness"].min())
    # the memory's readings and pose frames survive a checkpoint (and keep their dtypes)
    memory.add_pose(clean["proprio"], {"rgb": torch.rand(16, 3, 128, 128, generator=g)})
    memory.add("force", clean["force"])
    memory.finish()
    reloaded = CleanMemory()
    reloaded.set_extra_state(memory.get_extra_state())
    assert torch.equal(reloaded.memory["force"], memory.memory["force"])
    assert reloaded.pose_frames["rgb"].dtype == torch.uint8 and reloaded.fitted("rgb", "pose")
    assert not reloaded.fitted("depth", "pose")
    with pytest.raises(RuntimeError, match=r"clean memory of depth \(pose\) is not fitted"):
        reloaded.pose("depth", torch.zeros(2, 1, 128, 128), clean["proprio"][:2])


def test_reading_novelty_is_the_exact_nearest_distance_and_follows_a_refilled_memory():
    """Force novelty's k-d tree gives each reading's exact (float64 brute-force) distance to the
    nearest stored reading, also a few 1e-3 from it, where |q|² − 2q·k + |k|² in float32 is off by
    up to 22% here (readings of norm ~1); a memory filled again (or reloaded) searches its new readings."""
    g = _gen(26)
    memory = CleanMemory()
    stored = torch.randn(5000, 6, generator=g) * 0.5
    memory.add("force", stored.reshape(-1, 50, 6))
    memory.finish()
    near = stored[torch.randint(0, 5000, (64,), generator=g)] + 1e-3 * torch.randn(64, 6, generator=g)
    far = 3.0 + torch.randn(64, 6, generator=g)
    x = torch.cat([near, far]).reshape(4, 32, 6)
    exact = torch.cdist(x.reshape(-1, 6).double(), stored.double(),
                        compute_mode="donot_use_mm_for_euclid_dist").amin(dim=1).float().reshape(4, 32)
    got = memory.reading_novelty("force", x)
    assert got.shape == (4, 32) and got.dtype == torch.float32
    torch.testing.assert_close(got, exact, rtol=1e-6, atol=0.0)
    memory.add("force", stored.reshape(-1, 50, 6))
    memory.add("force", x)  # stored now: their distance is 0
    memory.finish()
    assert bool(memory.reading_novelty("force", x).eq(0).all())
    reloaded = CleanMemory()
    reloaded.set_extra_state(memory.get_extra_state())
    assert bool(reloaded.reading_novelty("force", x).eq(0).all())
    with pytest.raises(ValueError, match="force readings have 5 dims, the clean memory's 6"):
        reloaded.reading_novelty("force", x[..., :5])
    with pytest.raises(ValueError, match="force readings must be finite"):
        reloaded.reading_novelty("force", x.index_fill(1, torch.tensor([3]), float("nan")))


def test_distinct_cells_are_each_cells_sorted_distinct_values_padded_with_its_first():
    """_distinct_per_cell (one sort over every cell) equals a row-wise torch.unique per cell, for
    3- and 1-channel cells, a cell with one value and cells with different counts."""
    from zoo.models.detection.memory import _distinct_per_cell

    g = _gen(27)
    for c in (3, 1):
        stored = torch.randint(0, 6, (50, c, 4, 5), generator=g).to(torch.uint8) * 40
        stored[:, :, 0, 0] = 255  # one value only
        stored[:10, :, 1, 1] = 0
        got = _distinct_per_cell(stored)
        per_cell = stored.permute(2, 3, 0, 1).reshape(20, 50, c)
        distinct = [torch.unique(v, dim=0) for v in per_cell]
        k = max(len(d) for d in distinct)
        assert got.shape == (k, c, 4, 5) and got.dtype == torch.uint8
        for cell, d in enumerate(distinct):
            column = got.permute(2, 3, 0, 1).reshape(20, k, c)[cell]
            assert torch.equal(column[:len(d)], d) and bool((column[len(d):] == d[0]).all()), (c, cell)


def test_memory_statistics_come_from_training_episodes_the_memory_does_not_hold():
    """A frame the memory stores is at distance 0 from it: statistics fitted on such frames would
    make every test frame look novel. memory_split keeps every MEMORY_HOLDOUT-th episode out of the
    memory and fits the statistics on those episodes' frames, in order."""
    from types import SimpleNamespace

    from zoo.models.detection.callback import MEMORY_HOLDOUT, memory_split

    class Episodes(torch.utils.data.Dataset):
        def __init__(self, n_episodes, length):
            self.table = SimpleNamespace(episode=np.repeat(np.arange(n_episodes), length))

        def __len__(self):
            return len(self.table.episode)

        def __getitem__(self, i):
            return {"episode": torch.tensor(int(self.table.episode[i])), "index": torch.tensor(i)}

    loader = torch.utils.data.DataLoader(Episodes(16, 10), batch_size=8, shuffle=True)
    memory, stats = memory_split(loader, memory_frames=70, stats_frames=12)
    mem = torch.cat([b["episode"] for b in memory])
    st = torch.cat([b["episode"] for b in stats])
    held = {MEMORY_HOLDOUT - 1, 2 * MEMORY_HOLDOUT - 1}
    assert set(st.tolist()) == held and not set(mem.tolist()) & held
    assert len(mem) == 70 and len(set(mem.tolist())) == 14  # strided over every other episode
    assert len(torch.cat([b["episode"] for b in memory_split(loader, None, 12)[0]])) == 140  # None: every frame
    assert len(st) == 10 and torch.equal(torch.cat([b["index"] for b in stats]).sort().values,
                                         torch.cat([b["index"] for b in stats]))  # in order, not the sampler's
    few, _ = memory_split(torch.utils.data.DataLoader(Episodes(3, 10), batch_size=8), 100, None)
    assert set(torch.cat([b["episode"] for b in few]).tolist()) == {0, 1}  # fewer episodes: the last held out
    plain = torch.utils.data.DataLoader([{"index": torch.tensor(i)} for i in range(40)], batch_size=8)
    memory, stats = memory_split(plain, 100, None)  # no episodes: the last 1/8 of the samples
    assert torch.cat([b["index"] for b in stats]).tolist() == list(range(35, 40))
    assert torch.cat([b["index"] for b in memory]).tolist() == list(range(35))
    with pytest.warns(UserWarning, match="no sized dataset to hold episodes out of"):
        unsized = [{"index": torch.tensor(0)}]
        assert memory_split(unsized, 100, None) == (unsized, unsized)


@pytest.mark.parametrize("name", ["ccm", "mfm"])
def test_features_decode_only_the_modalities_that_need_the_fused_reconstruction(name):
    """Force's fused error alone (``novelty``'s force term) decodes force only on CCM (a decoder per
    modality) and gives the same errors as the full decode every other path uses; MFM decodes once."""
    from zoo.models import build_model

    model = build_model(name).eval()
    batch = random_batch(3, _gen(23))
    calls = []
    if name == "ccm":
        model.net.decoders["rgb"].register_forward_hook(lambda *a: calls.append("rgb"))
    with torch.no_grad():
        experts = model.encode_experts(batch)
        alone = detection_features(model, batch, experts, {"force": ("err",)})
        assert calls == []
        every = detection_features(model, batch, experts, {m: ("err",) for m in DROPPABLE})
        errors = model.reconstruction_errors(batch)
    assert torch.equal(alone["force"]["err"], every["force"]["err"])
    for m in DROPPABLE:
        assert torch.allclose(every[m]["err"], errors[m]), m
