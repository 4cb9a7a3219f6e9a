"""Encoders, heads and decoders: the output-shape contracts."""

from __future__ import annotations

import torch

from zoo.datamodules.contract import BATCH_SHAPES, random_batch
from zoo.models.components.decoders import ForceDecoder, ImageDecoder
from zoo.models.components.encoders import make_encoders
from zoo.models.components.heads import SelfSupervisedHeads


def test_encoders_follow_their_output_shape_contract():
    batch = random_batch(2)
    for name, enc in make_encoders(128).items():
        assert enc.input_shape == BATCH_SHAPES[name]
        out = enc(batch[name])
        assert tuple(out.mean.shape[1:]) == enc.output_shapes["mean"] == (128,)
        assert tuple(out.var.shape[1:]) == enc.output_shapes["var"] == (128,)
        assert bool((out.var > 0).all())
        assert tuple(enc.raw(batch[name]).shape[1:]) == enc.output_shapes["raw"] == (256,)


def test_rgb_skips_heads_and_decoders():
    batch = random_batch(2)
    enc = make_encoders(128)["rgb"]
    raw, skips = enc.forward_with_skips(batch["rgb"])
    assert [s.shape[1] for s in skips] == list(enc.skip_channels) == [16, 32, 64, 64, 128, 128]
    assert [s.shape[-1] for s in skips] == [64, 32, 16, 8, 4, 2]
    heads = SelfSupervisedHeads(128, enc.skip_channels)
    out = heads(torch.randn(2, 128), batch["action"], skips)
    assert out["flow"].shape == (2, 2, 128, 128)
    assert out["flow_mask_logits"].shape == (2, 1, 128, 128)
    assert out["contact_logits"].shape == (2,) and out["pair_logits"].shape == (2,)
    assert out["ee_next"].shape == (2, 3)
    img = ImageDecoder(128, 3)(torch.randn(2, 128))
    assert img["full"].shape == img["masked"].shape == (2, 3, 128, 128)
    assert ForceDecoder(128)(torch.randn(2, 128)).shape == (2, 32, 3)
