"""Compositor: probability p, masks, determinism, no-key frames, time-stacked batches, errors."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from lerobot_normals.augment.compose import GreenScreenAugmenter, as_background_mask
from lerobot_normals.augment.keying import ChromaKeyConfig
from lerobot_normals.constants import KEY_GREEN_RGB
from tests.augment.gs_helpers import iou, to_batch


def _green_frames(n: int, size: int = 32) -> torch.Tensor:
    """Key-green frames with a red square in the middle."""
    x = torch.zeros(n, 3, size, size)
    x[:] = torch.tensor(KEY_GREEN_RGB).view(3, 1, 1) / 255
    x[:, :, size // 4 : 3 * size // 4, size // 4 : 3 * size // 4] = torch.tensor([0.8, 0.1, 0.1]).view(
        3, 1, 1
    )
    return x


def test_probability_p_is_respected():
    n = 2000
    aug = GreenScreenAugmenter(0.3, backgrounds="solid")
    res = aug(_green_frames(n, 8), generator=torch.Generator().manual_seed(0))
    rate = float(res.applied.float().mean())
    assert abs(rate - 0.3) < 4 * np.sqrt(0.3 * 0.7 / n)  # 4 sigma
    changed = (res.images != _green_frames(n, 8)).flatten(1).any(1)
    assert torch.equal(changed, res.applied)
    assert aug.stats() == {
        "frames_seen": n,
        "frames_augmented": int(res.applied.sum()),
        "frames_without_key": 0,
    }


def test_p_zero_and_one():
    x = _green_frames(6)
    res0 = GreenScreenAugmenter(0.0)(x, generator=torch.Generator().manual_seed(0))
    assert res0.images is x and not res0.applied.any()
    res1 = GreenScreenAugmenter(1.0)(x, generator=torch.Generator().manual_seed(0))
    assert res1.applied.all()
    # the red square (foreground) is kept, the screen is replaced
    centre = res1.images[:, :, 12:20, 12:20]
    assert torch.allclose(centre, x[:, :, 12:20, 12:20])
    assert not torch.allclose(res1.images[:, :, :4, :4], x[:, :, :4, :4])
    with pytest.raises(ValueError, match="p must be"):
        GreenScreenAugmenter(1.5)


def test_deterministic_given_seed(sim_views):
    x = torch.cat([to_batch(v.rgb) for v in sim_views])
    runs = [
        GreenScreenAugmenter(0.7)(x, generator=torch.Generator().manual_seed(s)).images for s in (3, 3, 4)
    ]
    assert torch.equal(runs[0], runs[1])
    assert not torch.equal(runs[0], runs[2])


def test_given_mask_composite_is_exact(sim_views):
    view = sim_views[0]
    aug = GreenScreenAugmenter(1.0, mask_source="given", backgrounds="checkers", spill=False)
    x = to_batch(view.rgb)
    g = torch.Generator().manual_seed(0)
    res = aug(x, torch.from_numpy(view.background)[None], generator=g)
    out, fg = res.images[0], torch.from_numpy(~view.background)
    assert torch.equal(out[:, fg], x[0][:, fg])  # every foreground pixel untouched
    assert not torch.equal(out[:, ~fg], x[0][:, ~fg])
    # the keyer and the true mask agree on what was replaced
    keyed = GreenScreenAugmenter(1.0).mask_source(x)[0][0, 0].numpy() > 0.5
    assert iou(keyed, view.background) >= 0.95


def test_mask_formats_and_size_mismatch():
    x = torch.zeros(2, 3, 8, 8)
    for m in (
        torch.ones(2, 8, 8, dtype=torch.bool),
        torch.full((2, 1, 8, 8), 255, dtype=torch.uint8),
        torch.ones(2, 3, 8, 8),
    ):
        assert torch.equal(as_background_mask(m, x), torch.ones(2, 1, 8, 8))
    assert torch.equal(as_background_mask(torch.ones(2, 8, 8), x, foreground=True), torch.zeros(2, 1, 8, 8))
    with pytest.raises(ValueError, match="does not match"):
        as_background_mask(torch.ones(2, 8, 9), x)
    with pytest.raises(ValueError, match="does not match"):
        as_background_mask(torch.ones(3, 8, 8), x)
    aug = GreenScreenAugmenter(1.0, mask_source="given")
    with pytest.raises(ValueError, match="needs a mask"):
        aug(x, generator=torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="does not match"):
        aug(x, torch.ones(2, 4, 4), generator=torch.Generator().manual_seed(0))


def test_frames_without_key_pass_through_with_one_warning(caplog):
    x = torch.cat([_green_frames(2), torch.full((2, 3, 32, 32), 0.45)])  # two frames without any green
    aug = GreenScreenAugmenter(1.0)
    with caplog.at_level(logging.WARNING):
        res = aug(x, generator=torch.Generator().manual_seed(0))
        res2 = aug(x, generator=torch.Generator().manual_seed(1))
    assert torch.equal(res.images[2:], x[2:]) and torch.equal(res2.images[2:], x[2:])
    assert res.applied.tolist() == [True, True, False, False]
    assert aug.frames_without_key == 4
    assert sum("no key colour" in r.getMessage() for r in caplog.records) == 1


def test_bad_dtype_raises():
    aug = GreenScreenAugmenter(1.0)
    with pytest.raises(TypeError, match="float"):
        aug(torch.zeros(1, 3, 8, 8, dtype=torch.uint8))
    with pytest.raises(TypeError, match="torch.Tensor"):
        aug(np.zeros((1, 3, 8, 8), np.float32))
    with pytest.raises(TypeError, match="uint8"):
        aug.apply_np(np.zeros((8, 8, 3), np.float32))


def test_time_stacked_batch_shares_decision_and_background():
    x = _green_frames(6).view(3, 2, 3, 32, 32)
    res = GreenScreenAugmenter(0.5, backgrounds="noise")(x, generator=torch.Generator().manual_seed(2))
    assert res.images.shape == x.shape and res.applied.shape == (3,)
    assert 0 < int(res.applied.sum()) < 3  # this seed mixes applied and not applied
    for b in range(3):
        assert torch.equal(res.images[b, 0], res.images[b, 1])  # same frame in -> same frame out
        assert bool(res.applied[b]) == (not torch.equal(res.images[b], x[b]))


def test_apply_np_round_trip(sim_views):
    view = sim_views[0]
    out = GreenScreenAugmenter(1.0, key_config=ChromaKeyConfig()).apply_np(
        view.rgb, generator=torch.Generator().manual_seed(0)
    )
    assert out.dtype == np.uint8 and out.shape == view.rgb.shape
    fg = ~view.background
    inner = fg & np.roll(fg, 3, 0) & np.roll(fg, -3, 0) & np.roll(fg, 3, 1) & np.roll(fg, -3, 1)
    assert np.array_equal(out[inner], view.rgb[inner])  # object interiors are bit-identical
