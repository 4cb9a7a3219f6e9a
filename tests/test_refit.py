"""``python -m zoo.refit``: thresholds refit under another score, weights untouched."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from tests.conftest import write_synthetic_dataset
from tests.rl.rl_helpers import fresh_model, save_checkpoint
from zoo.cli import compose
from zoo.errors import ConfigError


def _run(tmp_path) -> tuple[Path, Path]:
    data = write_synthetic_dataset(tmp_path / "data", episodes=10).parent
    model = fresh_model("loose")
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    save_checkpoint(model, tmp_path / "run" / "checkpoints" / "last.ckpt")
    return tmp_path / "run", data


def _same(a, b) -> bool:
    """State-dict entries equal: tensors elementwise, extra states (dicts) by value."""
    return torch.equal(a, b) if torch.is_tensor(a) else a == b


def test_refit_under_another_score_keeps_the_weights(tmp_path):
    from zoo.evaluation.metrics import load_run
    from zoo.refit import refit
    from zoo.rl.policy import representation_id

    run, data = _run(tmp_path)
    out = tmp_path / "refit"
    cfg = compose("refit", [f"run={run}", f"data.dir={data}", f"out_dir={out}", "detection.score=sensor",
                            "callbacks.thresholds.mode=quantile", "callbacks.thresholds.max_frames=8"])
    dst = refit(cfg)
    old, new = load_run(run), load_run(out)
    assert dst == out / "checkpoints" / "last.ckpt" and (out / "refit.json").is_file()
    assert new.thresholds.score_name == "sensor" and new.thresholds.mode == "quantile" and new.thresholds.fitted
    assert old.thresholds.score_name == "fused"
    assert representation_id(new) == representation_id(old)  # policies trained on the run still act on it
    old_sd, new_sd = old.state_dict(), new.state_dict()
    assert all(_same(old_sd[k], new_sd[k]) for k in old_sd if not k.startswith("thresholds."))


@pytest.mark.parametrize("override, message", [
    ("detection.score=bogus", "detection.score: unknown score 'bogus'"),
    ("callbacks.thresholds.mode=bogus", "unknown threshold mode 'bogus'"),
])
def test_refit_bad_settings_are_one_line_errors_before_any_data(tmp_path, override, message):
    from zoo.refit import refit

    run, _ = _run(tmp_path)
    cfg = compose("refit", [f"run={run}", f"data.dir={tmp_path / 'nowhere'}", f"out_dir={tmp_path / 'o'}", override])
    with pytest.raises(ConfigError, match=message):
        refit(cfg)
    with pytest.raises(ConfigError, match="no checkpoints/last.ckpt"):
        refit(compose("refit", [f"run={tmp_path / 'none'}", f"out_dir={tmp_path / 'o'}"]))
    assert not (tmp_path / "o").exists()


def test_refit_with_only_the_correction_keeps_thresholds_and_weights(tmp_path):
    from zoo.evaluation.metrics import load_run
    from zoo.refit import refit
    from zoo.rl.policy import representation_id

    run, data = _run(tmp_path)
    out = tmp_path / "corrected"
    refit(compose("refit", [f"run={run}", f"data.dir={data}", f"out_dir={out}", "refit_thresholds=false",
                            "correction.fit=true"]))
    old, new = load_run(run), load_run(out)
    assert new.correction.any_fitted and not old.correction.any_fitted and new.correction.lam == 1.0
    assert representation_id(new) == representation_id(old)
    old_sd, new_sd = old.state_dict(), new.state_dict()
    assert all(_same(old_sd[k], new_sd[k]) for k in old_sd if not k.startswith("correction."))
    # the default kind: the ridge plus its residual MLP, recorded as such; kind=ridge: the ridge alone
    assert new.correction.kind == "mlp" and json.loads((out / "refit.json").read_text())["correction"]["kind"] == "mlp"
    ridge = tmp_path / "ridge"
    refit(compose("refit", [f"run={run}", f"data.dir={data}", f"out_dir={ridge}", "refit_thresholds=false",
                            "correction.fit=true", "callbacks.correction.kind=ridge"]))
    assert load_run(ridge).correction.kind == "ridge" and load_run(ridge).correction.mlp_w1_force.numel() == 0
    small = tmp_path / "small"  # the MLP's settings reach the fit
    refit(compose("refit", [f"run={run}", f"data.dir={data}", f"out_dir={small}", "refit_thresholds=false",
                            "correction.fit=true", "callbacks.correction.mlp={hidden: 8, steps: 5}"]))
    assert load_run(small).correction.mlp_w1_force.shape[0] == 8
    with pytest.raises(ConfigError, match="correction.fit=true needs callbacks.correction"):
        refit(compose("refit", [f"run={run}", f"data.dir={data}", f"out_dir={tmp_path / 'o'}", "correction.fit=true",
                                "callbacks.correction=null"]))
    with pytest.raises(ConfigError, match="nothing to refit"):
        refit(compose("refit", [f"run={run}", f"data.dir={data}", f"out_dir={tmp_path / 'o'}", "refit_thresholds=false"]))
