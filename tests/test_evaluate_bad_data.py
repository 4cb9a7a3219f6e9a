"""Issue 13 row 3: NaN in a test-split episode makes ``zoo.evaluate`` refuse in one line (or, with
``data.bad_data=drop``, drop the bad frames, say so, and report only finite numbers)."""

from __future__ import annotations

import csv
import math

import h5py
import numpy as np
import pytest
import torch

from tests.conftest import write_synthetic_dataset
from zoo.cli import compose
from zoo.datamodules.contract import DROPPABLE
from zoo.errors import DatasetError

STATS = {
    "rgb_min": [0.0] * 3, "rgb_max": [255.0] * 3, "depth_min": [0.5], "depth_max": [1.5],
    "force_lo": [-2.0] * 6, "force_hi": [2.0] * 6, "proprio_mean": [0.2, 0.0, 1.0, 0.0, 0.0, 0.0],
    "proprio_std": [0.2, 0.1, 0.1, 1.0, 1.0, 1.0],
}


def _run_with_thresholds(run_dir):
    from zoo.models.registry import build_model

    torch.manual_seed(0)
    model = build_model("ccm")
    model.normalizer.set_stats(STATS)
    g = torch.Generator().manual_seed(0)
    errs = {"rgb": torch.rand(64, generator=g), "depth": torch.rand(64, generator=g),
            "force": torch.rand(64, 3, generator=g)}
    model.thresholds.fit_quantile({m: errs[m] for m in DROPPABLE}, q=0.9)
    model.thresholds.fit_train_stats(errs)
    ckpt = run_dir / "checkpoints" / "last.ckpt"
    ckpt.parent.mkdir(parents=True)
    torch.save({"hyper_parameters": dict(model.hparams), "state_dict": model.state_dict()}, ckpt)
    return run_dir


def test_nan_in_a_test_episode_is_refused_or_dropped_and_reported(tmp_path, capsys):
    from zoo.datamodules.peg_insertion import index_episodes, split_episodes
    from zoo.evaluate import evaluate

    path = write_synthetic_dataset(tmp_path / "data")
    test_ep = split_episodes(index_episodes(path.parent), (0.6, 0.2, 0.2), 0)["test"][0].group
    with h5py.File(path, "a") as f:
        depth = f["episodes"][test_ep]["depth"][()]
        depth[0:3, 0, :10, :10] = np.nan
        f["episodes"][test_ep]["depth"][...] = depth
    run = _run_with_thresholds(tmp_path / "run")
    base = [f"runs=[{run}]", f"data.dir={path.parent}", "data.batch_size=4", "data.collect_if_empty=false",
            "data.split_fractions=[0.6,0.2,0.2]", "tb=false", "fidelity=false", "kinds=[gaussian_noise]"]
    with pytest.raises(DatasetError) as err:
        evaluate(compose("evaluate", [*base, f"out_dir={tmp_path / 'e1'}"]))
    assert f"episode {test_ep}: depth has 300 non-finite value(s) in 3 frame(s)" in str(err.value)
    assert not (tmp_path / "e1" / "evaluation.csv").exists()
    evaluate(compose("evaluate", [*base, "data.bad_data=drop", f"out_dir={tmp_path / 'e2'}"]))
    assert "data.bad_data=drop: dropped 3 frame(s)" in capsys.readouterr().err
    with (tmp_path / "e2" / "evaluation.csv").open() as fh:
        rows = {(r["metric"], r["modality"], r["kind"]): float(r["value"]) for r in csv.DictReader(fh)}
    # the numbers defined on this data (rgb has a corruption kind; clean false rejections) are finite
    defined = [v for (metric, modality, kind), v in rows.items()
               if (metric, modality) == ("auroc", "rgb") or metric == "false_rejection"]
    assert len(defined) >= 3 and all(math.isfinite(v) for v in defined), rows
