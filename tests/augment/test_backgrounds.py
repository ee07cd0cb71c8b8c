"""Background sources: registry, determinism by seed, ranges, the image-folder source."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from lerobot_normals.augment.backgrounds import (
    BACKGROUND_SOURCES,
    PROCEDURAL_FAMILIES,
    BackgroundSource,
    make_background_source,
    register_background,
)

PROCEDURAL = [*PROCEDURAL_FAMILIES, "procedural"]


@pytest.mark.parametrize("name", PROCEDURAL)
def test_procedural_sources_are_deterministic_by_seed(name):
    src = make_background_source(name)
    a = src.sample(4, 48, 64, torch.Generator().manual_seed(7))
    b = src.sample(4, 48, 64, torch.Generator().manual_seed(7))
    c = src.sample(4, 48, 64, torch.Generator().manual_seed(8))
    assert a.shape == (4, 3, 48, 64) and a.dtype == torch.float32
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert float(a.min()) >= 0.0 and float(a.max()) <= 1.0
    assert not torch.equal(a[0], a[1])  # samples in one call differ too


@pytest.mark.parametrize("name", ["noise", "stripes", "checkers", "gradient", "color_field"])
def test_textured_sources_are_not_flat(name):
    bg = make_background_source(name).sample(8, 64, 64, torch.Generator().manual_seed(0))
    spatial_std = bg.flatten(2).std(-1).mean(1)  # per image
    assert float(spatial_std.median()) > 0.02


def test_procedural_mixes_families():
    src = make_background_source("procedural")
    assert [type(s).name for s in src.sources] == list(PROCEDURAL_FAMILIES)
    bg = src.sample(24, 32, 32, torch.Generator().manual_seed(0))
    flat = bg.flatten(2).std(-1).mean(1) < 1e-6  # solid colours are exactly flat
    assert 0 < int(flat.sum()) < 24  # some solid, some textured
    with pytest.raises(ValueError, match="families"):
        make_background_source("procedural", families=["plaid"])


def test_registry_rejects_unknown_and_duplicate_names():
    with pytest.raises(ValueError, match="unknown background source"):
        make_background_source("plaid")
    with pytest.raises(ValueError, match="already registered"):

        @register_background("noise")
        class _Dup(BackgroundSource):
            def sample(self, n, height, width, generator):
                return torch.zeros(n, 3, height, width)

    assert "folder" in BACKGROUND_SOURCES


def test_image_folder_random_crops(tmp_path):
    # A horizontal ramp image: a crop's mean colour tells where it came from.
    ramp = np.tile(np.linspace(0, 255, 400, dtype=np.float32), (200, 1)).round().astype(np.uint8)
    img = np.stack([ramp, np.full_like(ramp, 30), 255 - ramp], -1)
    cv2.imwrite(str(tmp_path / "ramp.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    (tmp_path / "notes.txt").write_text("not an image")
    src = make_background_source("folder", path=tmp_path, min_scale=0.1, max_scale=0.3)
    assert len(src.files) == 1
    bg = src.sample(16, 32, 32, torch.Generator().manual_seed(0))
    assert bg.shape == (16, 3, 32, 32)
    np.testing.assert_allclose(bg[:, 1].numpy(), 30 / 255, atol=1 / 255)  # colours survive (RGB order)
    means = bg[:, 0].mean((1, 2))
    assert float(means.max() - means.min()) > 0.2  # different positions
    assert torch.equal(bg, src.sample(16, 32, 32, torch.Generator().manual_seed(0)))
    full = make_background_source("folder", path=tmp_path, min_scale=1.0, max_scale=1.0)
    one = full.sample(1, 20, 40, torch.Generator().manual_seed(0))
    assert float(one[0, 0, :, -1].mean() - one[0, 0, :, 0].mean()) > 0.8  # a full-scale crop spans the ramp


def test_image_folder_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        make_background_source("folder", path=tmp_path / "missing")
    with pytest.raises(ValueError, match="no images"):
        make_background_source("folder", path=tmp_path)
