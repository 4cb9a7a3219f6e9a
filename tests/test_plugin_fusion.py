"""A fusion defined outside zoo is one module file plus one config file (docs/architecture.md,
"Adding a fusion"): it registers itself, ``fusion=<name>`` trains it with ``debug=fast``, and
``zoo.load_model`` rebuilds it from the checkpoint (importing the config's ``module``)."""

from __future__ import annotations

import sys
import textwrap

import pytest
import torch
from hydra import compose, initialize_config_dir

import zoo
from zoo.errors import ConfigError
from zoo.fit import CONFIG_DIR, fit
from zoo.models.components.fusion import FUSIONS, Fusion, PoEFusion, make_fusion
from zoo.models.registry import build_model

MODULE = "zoo_test_toy_fusion"

#: The worked example of docs/architecture.md: the mean of the present experts' means.
TOY_FUSION = '''
import torch

from zoo.models.components.encoders import Gaussian
from zoo.models.components.fusion import Fusion


class MeanFusion(Fusion):
    """z = scale · mean of the present experts' means; unit variance."""

    name = "toy_mean"

    def __init__(self, modalities=("rgb", "depth", "force", "proprio"), latent_dim=128, scale=1.0):
        super().__init__(modalities, latent_dim)
        self.scale = torch.nn.Parameter(torch.tensor(float(scale)))

    def forward(self, experts, present):
        some = next(iter(experts.values())).mean
        total, count = torch.zeros_like(some), some.new_zeros(some.shape[0], 1)
        for m in self.modalities:
            if m in experts:
                keep = present[m].view(-1, 1)
                total = total + torch.where(keep, experts[m].mean, torch.zeros_like(some))
                count = count + keep.to(some.dtype)
        mean = self.scale * total / count.clamp_min(1)
        return Gaussian(mean, torch.ones_like(mean))
'''

TOY_CONFIG = f"""\
# configs/fusion/toy_mean.yaml: `module` is imported before the fusion is looked up
name: toy_mean
module: {MODULE}
scale: 0.5
"""


@pytest.fixture
def toy_fusion(tmp_path, monkeypatch):
    """The toy fusion's module file on sys.path and its config in a second config directory;
    unregistered and unimported afterwards (other tests see only poe and concat)."""
    code = tmp_path / "code"
    code.mkdir()
    (code / f"{MODULE}.py").write_text(textwrap.dedent(TOY_FUSION))
    conf = tmp_path / "conf" / "fusion"
    conf.mkdir(parents=True)
    (conf / "toy_mean.yaml").write_text(TOY_CONFIG)
    monkeypatch.syspath_prepend(str(code))
    yield tmp_path / "conf"
    FUSIONS.pop("toy_mean", None)
    sys.modules.pop(MODULE, None)


def test_toy_fusion_fits_with_debug_fast_and_reloads(toy_fusion, synthetic_dataset_dir, tmp_path):
    assert "toy_mean" not in FUSIONS  # nothing in zoo names it: the config's `module` brings it in
    run_dir = tmp_path / "run"
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("fit", overrides=[
            f"hydra.searchpath=[file://{toy_fusion}]", "fusion=toy_mean",
            f"data.dir={synthetic_dataset_dir}", "data.batch_size=4", "data.collect_if_empty=false",
            "debug=fast", "logger=none", f"run_dir={run_dir}"])
    assert cfg.fusion.module == MODULE
    metrics, objects = fit(cfg)
    assert objects["trainer"].global_step == 2 and torch.isfinite(torch.tensor(metrics["train/loss"]))
    cls = FUSIONS["toy_mean"]
    assert cls.__module__ == MODULE and isinstance(objects["model"].net.fusion, cls)

    # a fresh process knows nothing of the toy fusion: load_model must import it from the checkpoint
    FUSIONS.pop("toy_mean")
    sys.modules.pop(MODULE)
    loaded = zoo.load_model(run_dir / "checkpoints" / "last.ckpt")
    fusion = loaded.net.fusion
    assert type(fusion).__name__ == "MeanFusion" and type(fusion).__module__ == MODULE
    assert loaded.hparams["fusion"] == {"name": "toy_mean", "module": MODULE, "scale": 0.5}
    trained = objects["model"].net.fusion.scale.detach()
    torch.testing.assert_close(fusion.scale.detach(), trained, rtol=0, atol=0)
    assert float(trained) != 0.5  # the fusion's own parameter was trained (and saved)

    batch = next(iter(objects["datamodule"].train_dataloader()))
    with torch.no_grad():
        experts = loaded.encode_experts(batch)
        for drop, kept in [((), ("rgb", "depth", "force", "proprio")), (("rgb",), ("depth", "force", "proprio"))]:
            want = fusion.scale * torch.stack([experts.gaussians[m].mean for m in kept]).mean(0)
            torch.testing.assert_close(loaded.encode(batch, drop=drop), want)
            torch.testing.assert_close(loaded.fuse(experts, drop=drop), want)
        # detect → reject → correct runs on it too (thresholds were fitted after training)
        assert loaded.thresholds.fitted
        z, det = loaded.compensate(batch)
        assert z.shape == (4, 128) and set(det.scores) == {"rgb", "depth", "force"}


def test_build_model_takes_a_fusion_config(toy_fusion):
    model = build_model("ccm", fusion={"name": "toy_mean", "module": MODULE, "scale": 2.0})
    assert type(model.net.fusion).__name__ == "MeanFusion" and float(model.net.fusion.scale.detach()) == 2.0
    assert model.hparams["fusion"]["module"] == MODULE


def test_registration_by_subclass():
    assert list(FUSIONS)[:2] == ["poe", "concat"]

    class Unnamed(PoEFusion):  # inherits "poe": not registered, does not shadow PoEFusion
        pass

    assert FUSIONS["poe"] is PoEFusion
    with pytest.raises(ValueError, match="'poe' is already registered"):
        type("OtherPoE", (Fusion,), {"name": "poe", "__module__": __name__})
    assert FUSIONS["poe"] is PoEFusion


def test_bad_fusion_module_or_name_is_one_config_error():
    with pytest.raises(ConfigError, match="cannot import its module 'no_such_module_xyz'"):
        make_fusion("toy_mean", module="no_such_module_xyz")
    with pytest.raises(ConfigError, match=r"module 'math' registers none by that name\); valid fusion names: poe"):
        make_fusion("toy_mean", module="math")
