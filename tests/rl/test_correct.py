"""The re-fusion correction refit on a policy's closed-loop frames (``zoo.rl.correct``, beyond the paper)."""

from __future__ import annotations

import json

import pytest
import torch
from rl_helpers import saved_policy

from zoo.cli import compose
from zoo.errors import ConfigError


def test_the_correction_is_refit_on_the_training_split_plus_every_frame_the_policy_acted_on(tmp_path):
    from zoo import load_model
    from zoo.rl.correct import FRAMES, correct
    from zoo.rl.evaluate import load_policy
    from zoo.rl.policy import check_representation

    policy = saved_policy(tmp_path)
    original = load_model(str(tmp_path / "rep" / "checkpoints" / "last.ckpt"))
    assert not original.correction.any_fitted
    out = tmp_path / "corrected"
    rec = correct(compose("rl_correct", [f"policy={policy}", f"out_dir={out}", "correct.conditions=[normal,force_comp]",
                                         "correct.trials=2", "correct.batch=2"]))
    horizon = 5  # SMALL_RL: an untrained policy never inserts in 5 steps, so each trial acts on 5 frames
    assert rec["rollouts"]["normal"] == {"seeds": [400000, 400001], "successes": 0, "trials": 2, "frames": 2 * horizon}
    assert rec["rollouts"]["force_comp"]["seeds"] == [401000, 401001]  # the condition's own seed block
    frames = torch.load(out / FRAMES, weights_only=False)
    assert len(frames) == 4 * horizon and set(frames[0]) == {"rgb", "depth", "force", "proprio"}
    # the uncorrupted frames: force_comp's corrupted force never reaches the refit set
    assert all(torch.isfinite(f["force"]).all() for f in frames)
    train = rec["samples"]["rgb"] - 4 * horizon
    assert train > 0 and set(rec["samples"].values()) == {train + 4 * horizon}
    refit = load_model(str(out / "checkpoints" / "last.ckpt"))
    assert refit.correction.any_fitted and rec["lam"] == 1.0
    for name, w in original.state_dict().items():  # weights and thresholds unchanged: only the correction moved
        if not name.startswith("correction.") and torch.is_tensor(w):
            assert torch.equal(w, refit.state_dict()[name]), name
    _, payload = load_policy(policy)
    check_representation(payload, refit, str(policy), str(out))  # zoo.rl.evaluate accepts it for this policy
    assert json.loads((out / "correct.json").read_text())["rollouts"] == rec["rollouts"]
    # a second round aggregates the first round's frames
    again = correct(compose("rl_correct", [f"policy={policy}", f"out_dir={tmp_path / 'r2'}", f"representation={out}",
                                           "correct.conditions=[normal]", "correct.trials=1", "correct.batch=1",
                                           f"correct.frames_from=[{out}]", "correct.seed=410000", "correct.kind=mlp",
                                           "correct.mlp={hidden: 8, steps: 5}"]))
    assert again["earlier_frames"] == 4 * horizon and again["samples"]["rgb"] == train + 5 * horizon
    assert again["kind"] == "mlp" and load_model(str(tmp_path / "r2" / "checkpoints" / "last.ckpt")).correction.kind == "mlp"


@pytest.mark.parametrize("override, message", [
    ("correct.conditions=[bogus]", "correct.conditions: zoo.rl.evaluate conditions"),
    ("correct.trials=0", "correct.trials must be an integer ≥ 1, got 0"),
    ("correct.lam=-1", "correct.lam must be null"),
    ("correct.frames_from=[/nowhere]", "correct.frames_from: no frames.pt in"),
    ("correct.kind=cubic", "refusion correction kind 'cubic' unknown; valid: ridge, mlp"),
])
def test_bad_settings_fail_before_any_policy_is_loaded(tmp_path, override, message):
    from zoo.rl.correct import correct

    with pytest.raises(ConfigError, match=message):
        correct(compose("rl_correct", [f"policy={tmp_path / 'nowhere'}", f"out_dir={tmp_path / 'o'}", override]))
    assert not (tmp_path / "o").exists()
