"""zoo.corruptions: each kind changes its modality only, reproducibly, without mutating the input."""

from __future__ import annotations

import pytest
import torch

from zoo.corruptions import KINDS, corrupt, corrupt_random
from zoo.datamodules.contract import DROPPABLE, random_batch

ALL = [(m, k) for m, ks in KINDS.items() for k in ks]


def _batch(n: int = 4, seed: int = 0) -> dict:
    return random_batch(n, torch.Generator().manual_seed(seed))


def _gen(seed: int = 1) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_kinds_cover_droppable_modalities():
    assert set(KINDS) == set(DROPPABLE)
    assert KINDS["force"] == ("blackout", "noise_0.5", "noise_0.25", "noise_0.1")


@pytest.mark.parametrize("modality,kind", ALL)
def test_kind_changes_its_modality_only(modality, kind):
    batch = _batch()
    before = {k: v.clone() for k, v in batch.items()}
    out = corrupt(batch, modality, kind, _gen())
    assert out is not batch and set(out) == set(batch)
    for key, value in batch.items():  # input not mutated
        assert torch.equal(value, before[key]), key
    for key in batch:
        if key == modality:
            continue
        assert torch.equal(out[key], batch[key]), key
    new = out[modality]
    assert new.shape == batch[modality].shape and new.dtype == batch[modality].dtype
    assert new.data_ptr() != batch[modality].data_ptr()
    for i in range(new.shape[0]):  # every sample is corrupted
        assert not torch.equal(new[i], batch[modality][i]), (modality, kind, i)
    again = corrupt(batch, modality, kind, _gen())
    assert torch.equal(again[modality], new)  # same seed, same corruption
    other = corrupt(batch, modality, kind, _gen(2))
    if kind != "blackout":
        assert not torch.equal(other[modality], new)


def test_unknown_names_list_the_valid_ones():
    batch = _batch(2)
    with pytest.raises(ValueError, match="occlusion.*lighting.*rotation"):
        corrupt(batch, "rgb", "snow", _gen())
    with pytest.raises(ValueError, match="rgb.*depth.*force"):
        corrupt(batch, "audio", "noise_0.5", _gen())
    with pytest.raises(ValueError, match="proprio"):
        corrupt(batch, "proprio", "blackout", _gen())
    with pytest.raises(ValueError, match="blackout"):
        corrupt(batch, "force", "lighting", _gen())


def test_occlusion_boxes_fall_around_robot_mask():
    batch = _batch(6)
    batch["rgb"] = batch["rgb"].clamp_min(0.05)  # no pre-existing black pixels
    mask = torch.zeros(1, 128, 128, dtype=torch.bool)
    mask[0, 90:100, 20:30] = True
    for modality in ("rgb", "depth"):
        out = corrupt(batch, modality, "occlusion", _gen(), robot_mask=mask)
        changed = (out[modality] != batch[modality]).any(dim=1)  # (B,H,W)
        assert changed.flatten(1).any(dim=1).all()
        rows, cols = changed.any(dim=(0, 2)).nonzero().flatten(), changed.any(dim=(0, 1)).nonzero().flatten()
        # box centres lie on mask pixels and half a box side is at most 20 px
        assert rows.min() >= 90 - 20 and rows.max() <= 99 + 20
        assert cols.min() >= 20 - 20 and cols.max() <= 29 + 20
    rgb = corrupt(batch, "rgb", "occlusion", _gen(), robot_mask=mask)["rgb"]
    assert set(rgb[rgb != batch["rgb"]].unique().tolist()) == {0.0}
    depth = corrupt(batch, "depth", "occlusion", _gen(), robot_mask=mask)["depth"]
    assert set(depth[depth != batch["depth"]].unique().tolist()) <= {0.0, 1.0}


def test_image_kinds_stay_in_range():
    batch = _batch()
    for modality, kind in ALL:
        if modality == "force":
            continue
        x = corrupt(batch, modality, kind, _gen())[modality]
        assert x.min() >= 0 and x.max() <= 1, (modality, kind)


def test_rotation_rotates():
    batch = _batch(1)
    img = torch.zeros(1, 1, 128, 128)
    img[..., 60:68, 100:120] = 1.0  # a bar right of the centre
    batch["depth"] = img
    out = corrupt(batch, "depth", "rotation", _gen())["depth"]
    assert out[..., 60:68, 100:120].mean() < 0.9  # moved off its place
    assert 0.5 * img.sum() < out.sum() < 1.5 * img.sum()  # mass kept (bar stays inside the frame)
    assert out[..., 64, 64] == 0


def test_force_blackout_and_noise_variance():
    batch = _batch(64)
    assert torch.equal(corrupt(batch, "force", "blackout", _gen())["force"], torch.zeros(64, 32, 6))
    for kind, var in (("noise_0.5", 0.5), ("noise_0.25", 0.25), ("noise_0.1", 0.1)):
        diff = corrupt(batch, "force", kind, _gen())["force"] - batch["force"]
        assert abs(diff.var().item() - var) < 0.05 * var, kind
        assert abs(diff.mean().item()) < 0.02
    noisy = corrupt(batch, "force", "noise_0.5", _gen())["force"]
    assert noisy.min() < 0 and noisy.max() > 1  # not clipped (documented)


def test_corrupt_random_draws_a_kind_per_sample():
    batch = _batch(12)
    out, kinds = corrupt_random(batch, "force", _gen(), return_kinds=True)
    assert len(kinds) == 12 and set(kinds) <= set(KINDS["force"]) and len(set(kinds)) > 1
    for i, kind in enumerate(kinds):
        assert (out["force"][i] == 0).all() == (kind == "blackout")
    again = corrupt_random(batch, "force", _gen())
    assert torch.equal(again["force"], out["force"])
    for key in batch:
        if key != "force":
            assert out[key] is batch[key]
    rgb = corrupt_random(batch, "rgb", _gen())
    assert not torch.equal(rgb["rgb"], batch["rgb"])
    with pytest.raises(ValueError, match="proprio"):
        corrupt_random(batch, "proprio", _gen())
