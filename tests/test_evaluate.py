"""``python -m zoo.evaluate`` on a tiny fitted CCM, its bad-input errors, and ``compensate``."""

from __future__ import annotations

import copy
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

import zoo
from zoo.corruptions import corrupt
from zoo.datamodules.contract import DROPPABLE
from zoo.errors import ZooError
from zoo.evaluate import CSV_COLUMNS, evaluate
from zoo.fit import CONFIG_DIR, fit

REPO = Path(__file__).resolve().parent.parent
DATA = ["data.batch_size=4", "data.collect_if_empty=false", "data.unpaired_min_distance=0.0"]


def _compose(name, overrides):
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose(name, overrides=overrides)


@pytest.fixture(scope="module")
def fitted(tiny_dataset_dir, tmp_path_factory):
    """A tiny CCM fitted for 2 steps (thresholds fitted by the default ThresholdCallback)."""
    root = tmp_path_factory.mktemp("eval")
    run_dir = root / "run"
    _, objects = fit(_compose("fit", [f"data.dir={tiny_dataset_dir}", *DATA, "debug=fast", "logger=none",
                                      "callbacks.thresholds.max_frames=8",
                                      f"run_dir={run_dir}", f"tb_root={root / 'tb'}"]))
    return run_dir, objects["datamodule"]


def _eval_cfg(data_dir, runs, out, extra=()):
    runs = "[" + ",".join(str(r) for r in runs) + "]"
    return _compose("evaluate", [f"runs={runs}", f"data.dir={data_dir}", *DATA, f"out_dir={out}",
                                 "max_batches=2", *extra])


def test_evaluate_writes_tables_figures_and_csv(fitted, tiny_dataset_dir, tmp_path):
    run_dir, _ = fitted
    results, paths = evaluate(_eval_cfg(tiny_dataset_dir, [run_dir], tmp_path / "out"))
    (label, res), = results.items()
    assert label == "CCM (poe)"
    assert set(res["auroc"]) == set(DROPPABLE)
    # on real collected data even this 2-step model beats chance on the gross corruptions
    # (measured 0.86-1.00 here; chance is 0.5): a broken score or label order fails this
    for m, kind in (("rgb", "rotation"), ("depth", "rotation"), ("force", "noise_0.5")):
        assert res["auroc_kind"][m][kind] >= 0.75, (m, kind, res["auroc_kind"][m][kind])
    for m in DROPPABLE:
        assert 0.0 <= res["auroc"][m] <= 1.0
        assert all(0.0 <= v <= 1.0 for v in res["auroc_kind"][m].values())
        assert 0.0 <= res["accuracy"][m] <= 1.0
        assert res["latent_mean"][m] >= 0.0 and res["latent_median"][m] >= 0.0
    assert 0.0 <= res["false_rejection"] <= 1.0
    for key in ("markdown", "csv", "roc_rgb", "roc_depth", "roc_force", "latent_distance"):
        assert paths[key].is_file() and paths[key].stat().st_size > 0, key
    assert list((tmp_path / "out" / "tb").glob("events.out.tfevents.*"))
    md = paths["markdown"].read_text()
    assert "CCM (poe)" in md and "Table II" in md and "0.97" in md  # the paper's CCM force AUROC beside ours
    with open(paths["csv"]) as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == CSV_COLUMNS
    aurocs = [r for r in rows if r["metric"] == "auroc" and r["kind"] == "all"]
    assert {r["modality"] for r in aurocs} == set(DROPPABLE)
    assert all(r["model"] == "CCM (poe)" and 0.0 <= float(r["value"]) <= 1.0 for r in aurocs)
    assert {"detection_accuracy", "false_rejection", "latent_l2_mean", "latent_l2_median", "unchanged_share",
            "auroc_changed"} <= {r["metric"] for r in rows}


def test_run_dir_without_checkpoint_exits_2_in_one_line(tmp_path):
    empty = tmp_path / "empty_run"
    empty.mkdir()
    proc = subprocess.run([sys.executable, "-m", "zoo.evaluate", f"runs=[{empty}]", f"hydra.run.dir={tmp_path / 'o'}"],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2, proc.stderr[-1000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(empty) in lines[0], proc.stderr


def test_checkpoint_with_nan_thresholds_fails_clearly(fitted, tiny_dataset_dir, tmp_path):
    run_dir, _ = fitted
    ckpt = torch.load(run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    keys = [k for k in ckpt["state_dict"] if k.startswith("thresholds.threshold_")]
    assert keys
    for k in keys:
        ckpt["state_dict"][k] = torch.full_like(ckpt["state_dict"][k], float("nan"))
    bad_run = tmp_path / "unfitted"
    (bad_run / "checkpoints").mkdir(parents=True)
    torch.save(ckpt, bad_run / "checkpoints" / "last.ckpt")
    with pytest.raises(ZooError, match="thresholds are not fitted") as info:
        evaluate(_eval_cfg(tiny_dataset_dir, [bad_run], tmp_path / "out"))
    assert "\n" not in str(info.value)


def _model_and_batch(fitted):
    run_dir, dm = fitted
    model = zoo.load_model(run_dir / "checkpoints" / "last.ckpt")
    batch = next(iter(dm.val_dataloader()))
    assert batch["rgb"].shape[0] == 4
    return model, batch


@torch.no_grad()
def test_compensate_equals_encode_without_the_rejected_modality(fitted):
    model, batch = _model_and_batch(fitted)
    g = torch.Generator().manual_seed(0)
    mixed = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
    mixed["rgb"][0] = float("nan")  # sample 0: rgb unusable → must be rejected
    mixed["depth"][1] = corrupt(batch, "depth", "occlusion", g, model.robot_mask)["depth"][1]
    mixed["depth"][1, :, :64] = 25.0  # and far outside [0, 1]: flagged by any fitted threshold
    mixed["force"][2] = corrupt(batch, "force", "blackout", g)["force"][2] + 50.0  # sample 3 stays clean
    z, det = model.compensate(mixed)
    names = det.rejected_names()
    # the rejected modality is the corrupted one, and the clean sample keeps every modality. On this
    # 2-step model the corrupted force of sample 2 also spoils depth's leave-one-out prediction
    # (decoded from z' that still holds the force expert) and depth has the larger margin: only
    # "something is rejected" is asserted there (a known weakness of the crossmodal score)
    assert [names[0], names[1], names[3]] == ["rgb", "depth", None] and names[2] is not None
    assert not bool(det.unusable.any())
    assert bool(torch.isfinite(z).all())
    for i, name in enumerate(names):
        expected = model.encode(mixed, drop=(name,) if name else ())[i]
        torch.testing.assert_close(z[i], expected, rtol=1e-5, atol=1e-5)


@torch.no_grad()
def test_compensate_on_clean_batch_with_nothing_rejected_is_encode(fitted):
    model, batch = _model_and_batch(fitted)
    model = copy.deepcopy(model)
    for m in DROPPABLE:  # thresholds no clean sample reaches: nothing is rejected
        model.thresholds.threshold(m).fill_(1e30)
    z, det = model.compensate(batch)
    assert bool((det.rejected == -1).all())
    torch.testing.assert_close(z, model.encode(batch), rtol=0, atol=0)


def test_stride_evaluates_every_kth_sample_from_every_episode(fitted, tiny_dataset_dir, tmp_path):
    run_dir, _ = fitted
    runs = f"[{run_dir}]"
    common = [f"runs={runs}", f"data.dir={tiny_dataset_dir}", *DATA, "fidelity=false", "bootstrap=0", "tb=false",
              "kinds={rgb: [rotation]}"]
    full, _ = evaluate(_compose("evaluate", [*common, f"out_dir={tmp_path / 'a'}"]))
    half, _ = evaluate(_compose("evaluate", [*common, f"out_dir={tmp_path / 'b'}", "stride=2"]))
    (f,), (h,) = full.values(), half.values()
    assert h["samples"] == (f["samples"] + 1) // 2 and h["stride"] == 2
    assert h["episodes"] == f["episodes"]


@pytest.mark.parametrize("value", ["0", "-2", "abc", "1.5"])
def test_bad_stride_is_a_one_line_config_error(fitted, tiny_dataset_dir, tmp_path, value):
    from zoo.errors import ConfigError

    run_dir, _ = fitted
    cfg = _compose("evaluate", [f"runs=[{run_dir}]", f"data.dir={tiny_dataset_dir}", *DATA, f"stride={value}",
                                f"out_dir={tmp_path}"])
    with pytest.raises(ConfigError, match="stride must be an integer ≥ 1"):
        evaluate(cfg)


def test_a_kind_that_leaves_the_input_as_it_was_is_reported_unchanged(fitted, monkeypatch):
    """A corruption that changes nothing is counted unchanged (its AUROC over changed samples: NaN);
    one that changes every sample has none unchanged and the same AUROC both ways."""
    import zoo.evaluation.metrics as metrics

    run_dir, dm = fitted
    model = metrics.load_run(run_dir)

    def fake_corrupt(batch, m, kind, generator, robot_mask):
        out = dict(batch)
        if kind == "noise_0.5":
            out[m] = batch[m] + 1.0
        return out

    monkeypatch.setattr(metrics, "corrupt", fake_corrupt)
    res = metrics.evaluate_model(model, dm, split="val", max_batches=2, bootstrap=0,
                                 kinds={"force": ["stuck", "noise_0.5"]})
    assert res["unchanged_kind"]["force"] == {"stuck": 1.0, "noise_0.5": 0.0}
    assert np.isnan(res["auroc_kind_changed"]["force"]["stuck"])
    assert res["auroc_kind_changed"]["force"]["noise_0.5"] == pytest.approx(res["auroc_kind"]["force"]["noise_0.5"])
