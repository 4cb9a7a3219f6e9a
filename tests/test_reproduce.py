"""zoo.reproduce: the stage plan, and the whole pipeline on the tiny profile (real data, fits, SAC)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from zoo.cli import compose
from zoo.errors import ConfigError
from zoo.reproduce import Reproduction

REPO = Path(__file__).resolve().parent.parent


def test_cpu_plan_fits_every_paper_model_and_orders_ss_ccm_after_its_detector(tmp_path):
    rep = Reproduction(compose("reproduce", ["profile=cpu", f"out_dir={tmp_path}"]))
    names = [s.name for s in rep.stages]
    fits = [n.removeprefix("fit/") for n in names if n.startswith("fit/")]
    assert set(fits) == {"ccm", "mfm", "recon_ccm", "ss_ccm", "ccm_no_dist", "ccm_no_force", "ccm-concat"}
    assert fits.index("ss_ccm") > fits.index("recon_ccm")
    assert names[0] == "data" and names[-1] == "rl/ccm-pure-seed0"  # pure SAC: the comparison, last
    assert names.index("evaluate") > max(names.index(f"fit/{f}") for f in fits)
    demo_sac = [f"rl/{m}-seed0" for m in rep.profile.rl.models]
    assert [n for n in names if n.startswith("rl/") and "pure" not in n] == demo_sac
    assert names.index("rl_evaluate") == names.index(demo_sac[-1]) + 1
    assert any("model.detector_checkpoint=" in o and "recon_ccm" in o for o in rep.fit_overrides("ss_ccm"))
    assert "fusion=concat" in rep.fit_overrides("ccm-concat")
    paper = Reproduction(compose("reproduce", ["profile=paper", f"out_dir={tmp_path}"]))
    assert "experiment=paper" in paper.profile.fit_overrides and len(paper.seeds) == 3


@pytest.mark.parametrize("override, message", [
    ("profile.models=[ccm,nope]", "unknown models"),
    ("profile.models=[ccm,ss_ccm]", "ss_ccm detects with a Recon CCM"),
    ("profile.rl.models=[mfm]", "not fitted by this profile"),
])
def test_bad_profiles_are_refused_before_any_stage(tmp_path, override, message):
    overrides = ["profile=cpu", f"out_dir={tmp_path}", override]
    if override.startswith("profile.rl"):
        overrides.append("profile.models=[ccm]")
    with pytest.raises(ConfigError, match=message):
        Reproduction(compose("reproduce", overrides))


def _reproduce(*args, timeout=280):
    return subprocess.run([sys.executable, "-m", "zoo.reproduce", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def test_tiny_profile_runs_every_stage_writes_the_report_and_resumes(tiny_dataset_dir, tmp_path):
    out = tmp_path / "out"
    args = ["profile=tiny", f"data_dir={tiny_dataset_dir}", f"out_dir={out}", f"tb_root={tmp_path / 'tb'}",
            "progress=false"]
    r = _reproduce(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    records = sorted((out / "stages").glob("*.json"))
    assert len(records) == 14  # data, 7 fits, evaluate, generalisation, probe, SAC, SAC evaluation, pure SAC
    report = (out / "REPORT.md").read_text()
    for section in ("## Table I", "## Table II", "## Fig. 3(b)", "## RL learning curves", "## Fusion: PoE vs concat",
                    "## Detection on corruption kinds held out", "## Linear probe", "## Where ours differ"):
        assert section in report, section
    assert "Not run yet" not in report
    assert "CCM (concat)" in report and "quantile (label-free)" in report and "*paper CCM*" in report
    assert "ccm-pure-seed0" in report
    assert (out / "learning_curves.png").is_file() and (out / "latent_distance.png").is_file()
    rl = json.loads((out / "stages" / "rl__ccm-seed0.json").read_text())["result"]
    assert rl["frames"] == 200 and rl["demos"] > 0
    pure = json.loads((out / "stages" / "rl__ccm-pure-seed0.json").read_text())["result"]
    assert pure["demos"] == 0 and pure["normal"]["condition"] == "normal" and pure["normal"]["trials"] == 1
    rows = json.loads((out / "stages" / "rl_evaluate.json").read_text())["result"]["rows"]
    assert {row["condition"] for row in rows} == {"normal", "rgb_comp", "rgb_uncomp", "depth_comp", "depth_uncomp",
                                                  "force_comp", "force_uncomp"}
    assert "stage 1/14 data" in r.stdout and "left" in r.stdout

    # a rerun after an interruption: finished stages are skipped, the missing one runs again
    (out / "stages" / "rl_evaluate.json").unlink()
    (out / "REPORT.md").unlink()
    r = _reproduce(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert r.stdout.count("skipped") == 13 and "stage 13/14 rl_evaluate —" in r.stdout
    assert (out / "REPORT.md").is_file()
