"""Every model × fusion: training steps, overfitting, checkpoints, NaN sensors, bad input."""

from __future__ import annotations

import lightning as L
import pytest
import torch

import zoo
from zoo.datamodules.contract import BatchContractError, random_batch
from zoo.errors import ConfigError
from zoo.models import CheckpointError, build_model, list_models
from zoo.models.components.fusion import FUSIONS

MODELS = list_models()
PAIRS = [(m, f) for m in MODELS for f in FUSIONS]


def test_list_models():
    assert set(MODELS) == {"ccm", "recon_ccm", "ss_ccm", "ccm_no_dist", "ccm_no_force", "mfm"}
    assert zoo.list_models() == MODELS


def test_parameter_counts_near_the_paper():
    ccm = sum(p.numel() for p in build_model("ccm").net.parameters()) / 1e6
    mfm = sum(p.numel() for p in build_model("mfm").net.parameters()) / 1e6
    assert abs(ccm - 5.6) / 5.6 < 0.25, ccm
    assert abs(mfm - 7.7) / 7.7 < 0.25, mfm


@pytest.mark.parametrize("name,fusion", PAIRS)
def test_every_model_and_fusion_trains_a_few_steps(name, fusion, tmp_path, synthetic_dm):
    torch.manual_seed(0)
    model = build_model(name, fusion)
    dm = synthetic_dm(n_train=4, n_val=2, batch_size=2)
    trainer = L.Trainer(accelerator="cpu", max_steps=2, limit_val_batches=1, num_sanity_val_steps=0,
                        logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path)
    before = [p.detach().clone() for p in model.parameters()]
    trainer.fit(model, datamodule=dm)
    assert trainer.global_step == 2
    assert any(not torch.equal(a, b) for a, b in zip(before, model.parameters(), strict=False))
    metrics = trainer.callback_metrics
    assert torch.isfinite(metrics["train/loss"]) and torch.isfinite(metrics["val/loss"])
    for m in ("rgb", "depth"):
        assert f"val/latent_distance/{m}" in metrics
    # setup() copied the DataModule's normalisation statistics and robot mask
    assert model.normalizer.fitted and torch.equal(model.robot_mask, dm.robot_mask)
    z = model.eval().encode(random_batch(2), drop=("rgb",))
    assert z.shape == (2, 128) and bool(torch.isfinite(z).all())


@pytest.mark.parametrize("name", ["ccm", "mfm"])
def test_overfitting_one_batch_lowers_every_loss_term(name):
    torch.manual_seed(0)
    model = build_model(name, "poe")
    net = model.net
    batch = random_batch(2, torch.Generator().manual_seed(1))
    mask = torch.zeros(1, 128, 128, dtype=torch.bool)
    mask[:, 32:96, 32:96] = True

    def evaluate():
        with torch.no_grad():
            terms, extras = net.losses(batch, mask, generator=torch.Generator().manual_seed(0), sample=False,
                                       all_distances=True)
            target_energy = None
            if name == "mfm":  # the inference networks chase the (moving, detached) full codes
                codes = net.codes(net.encode_experts(batch))
                target_energy = float(sum(torch.cat([codes["disc"], codes[f"gen_{m}"]], 1).pow(2).mean()
                                          for m in ("rgb", "depth", "force")))
        terms = {k: float(v) for k, v in terms.items()}
        terms["target_energy"] = target_energy
        if "distance" in terms:  # compare the distance over all droppable modalities
            terms["distance"] = sum(float(v) for v in extras["distances"].values())
        return terms

    start = evaluate()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(20):  # 18 suffice for every term of both models (session 19); 20 keeps a margin
        terms, _ = net.losses(batch, mask, generator=g, sample=False)
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
    end = evaluate()
    active = [k for k in net.active_terms() if k in start]
    assert len(active) >= 12
    if name == "mfm":
        # its targets move as the codes grow from ~0 at initialisation, so compare with a zero
        # predictor instead: the networks must explain most of the full codes
        assert end["inference"] < 0.5 * end["target_energy"], (end["inference"], end["target_energy"])
        active.remove("inference")
    worse = {k: (start[k], end[k]) for k in active if not end[k] < start[k]}
    assert not worse, worse


@pytest.mark.parametrize("name,fusion", [("ccm", "poe"), ("ccm", "concat"), ("mfm", "poe"), ("ss_ccm", "concat"),
                                         ("ccm", {"name": "poe", "prior_precision": 0.0})])
def test_save_load_model_gives_identical_encode(name, fusion, tmp_path, synthetic_dm):
    torch.manual_seed(0)
    model = build_model(name, fusion)
    dm = synthetic_dm(n_train=2, n_val=2, batch_size=2)
    trainer = L.Trainer(accelerator="cpu", max_steps=1, limit_val_batches=0, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        default_root_dir=tmp_path)
    trainer.fit(model, datamodule=dm)
    path = tmp_path / "model.ckpt"
    trainer.save_checkpoint(path)
    # weights only: plain torch can read the whole checkpoint with weights_only=True
    torch.load(path, weights_only=True)
    loaded = zoo.load_model(path)
    assert not loaded.training and type(loaded) is type(model)
    assert loaded.hparams["model"]["name"] == name
    assert loaded.normalizer.fitted and torch.equal(loaded.robot_mask, dm.robot_mask)
    if isinstance(fusion, dict):  # the fusion's keyword arguments come back from the checkpoint
        assert loaded.net.fusion.prior_precision == model.net.fusion.prior_precision == fusion["prior_precision"]
    model.eval()
    batch = random_batch(3, torch.Generator().manual_seed(5))
    for drop in [(), ("rgb",), ("depth", "force")]:
        torch.testing.assert_close(loaded.encode(batch, drop=drop), model.encode(batch, drop=drop), rtol=0, atol=0)


def test_load_model_rejects_truncated_foreign_and_missing_files(tmp_path):
    model = build_model("ccm")
    trainer = L.Trainer(accelerator="cpu", max_steps=0, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path)
    trainer.strategy.connect(model)
    good = tmp_path / "good.ckpt"
    trainer.save_checkpoint(good)
    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(good.read_bytes()[:5000])
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {}, "epoch": 3}, foreign)
    text = tmp_path / "notes.ckpt"
    text.write_text("hello")
    for path in (truncated, foreign, text, tmp_path / "missing.ckpt"):
        with pytest.raises(CheckpointError) as err:
            zoo.load_model(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("name,fusion", PAIRS)
def test_nan_sensor_is_treated_as_missing_and_reported(name, fusion):
    torch.manual_seed(0)
    model = build_model(name, fusion).eval()
    batch = random_batch(3, torch.Generator().manual_seed(2))
    broken = dict(batch, rgb=batch["rgb"].clone(), force=batch["force"].clone())
    broken["rgb"][0, 1, 5, 5] = float("nan")
    broken["force"][2, 0, 0] = float("inf")
    z, report = model.encode(broken, return_info=True)
    assert bool(torch.isfinite(z).all())
    assert report["rgb"].tolist() == [True, False, False]
    assert report["force"].tolist() == [False, False, name != "ccm_no_force"]
    assert model.last_nonfinite["rgb"].tolist() == [True, False, False]
    torch.testing.assert_close(z[0], model.encode(batch, drop=("rgb",))[0])
    torch.testing.assert_close(z[1], model.encode(batch)[1])
    if name != "ccm_no_force":
        torch.testing.assert_close(z[2], model.encode(batch, drop=("force",))[2])


@pytest.mark.parametrize("name", ["ccm", "mfm"])
def test_one_encoder_pass_then_refuse(name):
    model = build_model(name, "poe").eval()
    batch = random_batch(2)
    experts = model.encode_experts(batch)
    for drop in [(), ("rgb",), ("depth",), ("force",), ("rgb", "force")]:
        torch.testing.assert_close(model.fuse(experts, drop), model.encode(batch, drop=drop))
    # a dropped modality's key may be absent from the batch
    no_rgb = {k: v for k, v in batch.items() if k != "rgb"}
    torch.testing.assert_close(model.encode(no_rgb, drop=("rgb",)), model.encode(batch, drop=("rgb",)))
    errors = model.reconstruction_errors(batch)
    assert errors["rgb"].shape == (2,) and errors["depth"].shape == (2,) and errors["force"].shape == (2, 3)


def test_ccm_no_force_ignores_force():
    model = build_model("ccm_no_force").eval()
    batch = random_batch(2)
    other = dict(batch, force=torch.rand(2, 32, 6) * 5)
    torch.testing.assert_close(model.encode(batch), model.encode(other))


def test_ss_ccm_carries_its_detector_checkpoint_and_cannot_reconstruct():
    model = build_model("ss_ccm", detector_checkpoint="runs/recon/last.ckpt")
    assert model.detector_checkpoint == "runs/recon/last.ckpt"
    with pytest.raises(RuntimeError, match="detector_checkpoint"):
        model.reconstruct(random_batch(1))


def test_ss_ccm_detector_stays_out_of_its_checkpoint(tmp_path):
    """The loaded Recon CCM detector is not a submodule: its weights never enter the SS CCM's
    state dict, so the SS CCM checkpoint reloads (it was refused for unexpected _detector keys)."""
    recon = build_model("recon_ccm")
    path = tmp_path / "recon.ckpt"
    torch.save({"hyper_parameters": dict(recon.hparams), "state_dict": recon.state_dict()}, path)
    ss = build_model("ss_ccm", detector_checkpoint=str(path))
    assert ss.detector is not ss and ss.detector.model_name == "recon_ccm"
    assert not any(k.startswith("_detector") for k in ss.state_dict())
    ss_path = tmp_path / "ss.ckpt"
    torch.save({"hyper_parameters": dict(ss.hparams), "state_dict": ss.state_dict()}, ss_path)
    assert zoo.load_model(ss_path).model_name == "ss_ccm"


def test_bad_batches_name_the_key_and_shapes():
    model = build_model("ccm").eval()
    batch = random_batch(2)
    with pytest.raises(BatchContractError, match="'depth'"):
        model.encode({k: v for k, v in batch.items() if k != "depth"})
    with pytest.raises(BatchContractError, match=r"batch\['rgb'\] has shape \(2, 3, 64, 64\), expected \(B, 3, 128, 128\)"):
        model.encode(dict(batch, rgb=torch.rand(2, 3, 64, 64)))
    with pytest.raises(BatchContractError, match="float64"):
        model.encode(dict(batch, proprio=batch["proprio"].double()))
    with pytest.raises(ValueError, match="droppable modalities"):
        model.encode(batch, drop=("proprio",))


def test_unknown_model_name_lists_the_valid_ones():
    with pytest.raises(ConfigError, match="valid model names: ccm, recon_ccm"):
        build_model("vae")


def test_registry_matches_the_hydra_configs():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from zoo.fit import CONFIG_DIR
    from zoo.models.registry import FUSION_PRESETS
    from zoo.models.registry import MODELS as PRESETS

    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        for name in MODELS:
            cfg = compose("fit", overrides=[f"model={name}"])
            assert OmegaConf.to_container(cfg.model) == PRESETS[name], name
        for fusion in FUSIONS:
            cfg = compose("fit", overrides=[f"fusion={fusion}"])
            assert OmegaConf.to_container(cfg.fusion) == FUSION_PRESETS[fusion]


def test_the_torch_models_defaults_are_the_configs():
    """A plain torch CCM / MFM built without weights is the configs' (the paper's) model."""
    from zoo.models.ccm.torch_model import DEFAULT_DISTANCE
    from zoo.models.ccm.torch_model import DEFAULT_WEIGHTS as CCM_WEIGHTS
    from zoo.models.mfm.torch_model import DEFAULT_WEIGHTS as MFM_WEIGHTS
    from zoo.models.registry import MODELS as PRESETS

    assert PRESETS["ccm"]["weights"] == CCM_WEIGHTS and PRESETS["ccm"]["distance"] == DEFAULT_DISTANCE
    assert PRESETS["mfm"]["weights"] == MFM_WEIGHTS


def test_a_model_config_file_is_a_registered_preset(tmp_path, monkeypatch):
    """configs/model/<name>.yaml is the one source: a new file is a build_model name (docs/architecture.md §4a)."""
    import shutil

    from zoo.models import registry

    (tmp_path / "model").mkdir()
    for name in ("ccm", "mfm"):
        shutil.copy(registry.CONFIG_DIR / "model" / f"{name}.yaml", tmp_path / "model")
    (tmp_path / "model" / "ccm_no_pair.yaml").write_text(
        "defaults:\n  - ccm\n  - _self_\nname: ccm_no_pair\nweights: {paired: 0.0, unpaired: 0.0}\n")
    monkeypatch.setattr(registry, "CONFIG_DIR", tmp_path)
    presets = registry._model_presets()
    assert list(presets) == ["ccm", "mfm", "ccm_no_pair"]
    assert presets["ccm_no_pair"]["weights"] == {**presets["ccm"]["weights"], "paired": 0.0, "unpaired": 0.0}
    assert {k: v for k, v in presets["ccm_no_pair"].items() if k not in ("name", "weights")} == \
        {k: v for k, v in presets["ccm"].items() if k not in ("name", "weights")}
    (tmp_path / "model" / "ccm_no_pair.yaml").write_text("defaults:\n  - /fusion/poe\nname: ccm_no_pair\n")
    with pytest.raises(ConfigError, match="defaults entry '/fusion/poe'"):
        registry._model_presets()
    (tmp_path / "model" / "ccm_no_pair.yaml").write_text("defaults:\n  - ccm\nname: other\n")
    with pytest.raises(ConfigError, match="needs `name: ccm_no_pair`"):
        registry._model_presets()
