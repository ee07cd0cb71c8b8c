"""Chroma keyer: mask quality on sim green-screen renders, spill, numpy/torch agreement, bad input.

Physical-screen frames (gradients, shadows, other greens, camera noise) are in test_realscreen.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_normals.augment.backgrounds import BackgroundSource
from lerobot_normals.augment.compose import GreenScreenAugmenter
from lerobot_normals.augment.keying import ChromaKeyConfig, ChromaKeyer
from lerobot_normals.constants import KEY_GREEN_RGB
from tests.augment.gs_helpers import boundary_band, green_excess, iou, to_batch


class _Grey(BackgroundSource):
    """Neutral backdrop: any green left in the fringe band then comes from spill, not the background."""

    def sample(self, n, height, width, generator):
        return torch.full((n, 3, height, width), 0.5)


# every (key, chroma) combination: the default (estimated key, normalised chroma), the studio keyer
# (the old default: fixed broadcast green, absolute CbCr) and the two mixed ones
CONFIGS = {
    "default": {},
    "studio": {"key_rgb": KEY_GREEN_RGB, "chroma": "absolute"},
    "auto_absolute": {"chroma": "absolute"},
    "fixed_normalized": {"key_rgb": KEY_GREEN_RGB},
}


def test_studio_preset_is_the_old_default():
    assert ChromaKeyConfig.studio() == ChromaKeyConfig(**CONFIGS["studio"])
    old = ChromaKeyConfig.studio()
    assert (old.key_rgb, old.chroma, old.tol_inner, old.tol_outer) == ((0, 177, 64), "absolute", 30.0, 48.0)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_keyer_iou_on_sim_renders(sim_views, name):
    keyer = ChromaKeyer(ChromaKeyConfig(**CONFIGS[name]))
    for view in sim_views:
        alpha, found = keyer.matte_np(view.rgb)
        assert found
        assert 0.5 < view.background.mean() < 0.97  # the scene really has both fore- and background
        assert iou(alpha > 0.5, view.background) >= 0.95


@pytest.mark.parametrize("name", list(CONFIGS))
def test_opencv_and_torch_paths_agree(sim_views, name):
    cfg = ChromaKeyConfig(**CONFIGS[name])
    cv_keyer, torch_keyer = ChromaKeyer(cfg), ChromaKeyer(cfg, backend="torch")
    batch = torch.cat([to_batch(v.rgb) for v in sim_views[:3]])
    alpha_t, found_t = torch_keyer.matte(batch)
    alpha_cpu, found_cpu = cv_keyer.matte(batch)
    assert found_t.all() and found_cpu.all()
    for i, view in enumerate(sim_views[:3]):
        alpha_np, _ = cv_keyer.matte_np(view.rgb)
        # the torch and OpenCV implementations agree within half a grey level (2e-3 ~ 1/510)
        np.testing.assert_allclose(alpha_t[i, 0].numpy(), alpha_np, atol=2e-3)
        np.testing.assert_allclose(alpha_cpu[i, 0].numpy(), alpha_np, atol=1e-6)
    d_t, d_cv = torch_keyer.despill(batch, alpha_t), cv_keyer.despill(batch, alpha_cpu)
    assert torch.allclose(d_t, d_cv, atol=2e-3)
    assert not torch.equal(d_cv, batch)  # spill was there to clamp


def test_spill_suppression_removes_green_fringe(sim_views):
    before, after, source = [], [], []
    for view in sim_views:
        band = boundary_band(view.background)
        source.append(green_excess(view.rgb)[band].mean())
        for spill, out in ((False, before), (True, after)):
            aug = GreenScreenAugmenter(1.0, backgrounds=_Grey(), key_config=ChromaKeyConfig(spill=spill))
            comp = aug.apply_np(view.rgb, generator=torch.Generator().manual_seed(0))
            out.append(green_excess(comp)[band].mean())
    # Green excess, in grey levels (0-255), in the fringe band; the test averages these six views (values
    # on them: source 4.93, before 2.88, after 0.044). Bounds from 26 renders (both cameras, seeds
    # None, 1-12) and from the means of 2000 random draws of 3 views per camera among them:
    # - the renders do carry spill (MSAA edges + green bounce light), else the check below is vacuous:
    #   6-view means of source 4.30-5.45 (single views >= 3.44) and of before 2.57-3.22 (>= 2.17); the
    #   bounds are half the lowest mean;
    # - the clamp removes it: after / before <= 0.032 over the 6-view means (<= 0.069 single views);
    #   0.1 leaves 3x, and a half-strength clamp (0.5) or none (1.0) fails;
    # - what is left is no visible fringe: where the dilated matte is 1 the clamp leaves G = max(R, B)
    #   exactly, and compositing onto grey scales the excess by (1 - alpha), so only pixels the matte
    #   marks below 1 keep any; measured 6-view means <= 0.09 (single views <= 0.21), bound a quarter
    #   of a grey level.
    assert np.mean(source) > 2.0
    assert np.mean(before) > 1.25
    assert np.mean(after) < 0.1 * np.mean(before)
    assert np.mean(after) < 0.25


@pytest.mark.parametrize("name", list(CONFIGS))
def test_pure_key_colour_and_no_key_colour(name):
    keyer = ChromaKeyer(ChromaKeyConfig(**CONFIGS[name]))
    green = np.zeros((16, 16, 3), np.uint8)
    green[:] = KEY_GREEN_RGB
    alpha, found = keyer.matte_np(green)
    assert found and np.allclose(alpha, 1.0)
    # nothing green -> not found, rather than keying an arbitrary colour (an estimated key falls back
    # to nominal_rgb, which no grey pixel is near)
    grey = np.full((16, 16, 3), 120, np.uint8)
    alpha, found = keyer.matte_np(grey)
    assert not found and np.allclose(alpha, 0.0)


@pytest.mark.parametrize("chroma", ["normalized", "absolute"])
def test_soft_alpha_is_monotone_between_tolerances(chroma):
    # a fixed key: the walk below starts at it (an estimated key would be the walk's median colour)
    cfg = ChromaKeyConfig(key_rgb=KEY_GREEN_RGB, chroma=chroma, morph_radius=0, feather_sigma=0.0)
    keyer = ChromaKeyer(cfg)
    # Walk from the key colour towards grey: the CbCr distance grows, alpha must fall from 1 to 0.
    t = np.linspace(0, 1, 64)[:, None]
    row = (np.array(KEY_GREEN_RGB) * (1 - t) + np.array([128, 128, 128]) * t).round().astype(np.uint8)
    alpha, _ = keyer.matte_np(row[None].repeat(4, 0))
    a = alpha[0]
    assert a[0] == 1.0 and a[-1] == 0.0
    assert np.all(np.diff(a) <= 1e-6)
    assert ((a > 0.05) & (a < 0.95)).sum() >= 3  # a real soft ramp, not a step


def test_morphology_removes_speckle():
    frame = np.zeros((32, 32, 3), np.uint8)
    frame[:] = KEY_GREEN_RGB
    frame[10, 10] = (200, 40, 40)  # one-pixel noise in the screen
    frame[20:26, 20:26] = (200, 40, 40)  # a real object
    alpha, _ = ChromaKeyer(ChromaKeyConfig(feather_sigma=0.0)).matte_np(frame)
    assert alpha[10, 10] == 1.0
    assert alpha[22, 22] == 0.0
    alpha_raw, _ = ChromaKeyer(ChromaKeyConfig(feather_sigma=0.0, morph_radius=0)).matte_np(frame)
    assert alpha_raw[10, 10] == 0.0


def test_bad_input_raises_clear_errors():
    keyer = ChromaKeyer()
    with pytest.raises(TypeError, match="uint8"):
        keyer.matte_np(np.zeros((8, 8, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        keyer.matte_np(np.zeros((8, 8), np.uint8))
    with pytest.raises(TypeError, match="float"):
        keyer.matte(torch.zeros(1, 3, 8, 8, dtype=torch.uint8))
    with pytest.raises(ValueError, match="0-255"):
        keyer.matte(torch.full((1, 3, 8, 8), 200.0))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        keyer.matte(torch.zeros(3, 8, 8))

    # bad settings: the message names the field, the value and what was expected
    bad = [
        (
            {"tol_inner": 50, "tol_outer": 40},
            r"tol_inner/tol_outer: need 0 <= tol_inner < tol_outer.*50 and 40",
        ),
        (
            {"rel_inner": 0.6, "rel_outer": 0.4},
            r"rel_inner/rel_outer: need 0 <= rel_inner < rel_outer < 1.*0.6",
        ),
        ({"rel_outer": 1.2}, r"rel_outer.*grey is at 1.*1.2"),
        ({"key_rgb": (0, 300, 0)}, r"ChromaKeyConfig.key_rgb: expected three values in \[0, 255\].*300"),
        ({"key_rgb": (0, 1)}, r"key_rgb: expected three values"),
        ({"key_rgb": (120, 120, 120)}, r"key_rgb: \(120, 120, 120\) is grey or too dark.*expected >= 0.05"),
        ({"nominal_rgb": (128, 128, 130)}, r"nominal_rgb: \(128, 128, 130\) is nearly grey.*min_saturation"),
        ({"chroma": "hsv"}, r"chroma: expected one of \('normalized', 'absolute'\), got 'hsv'"),
        ({"morph_radius": -1}, r"morph_radius: expected an integer >= 0.*-1"),
        ({"spill_band": 1.5}, r"spill_band: expected an integer >= 0.*1.5"),
        ({"feather_sigma": -0.5}, r"feather_sigma: expected >= 0.*-0.5"),
        ({"y_floor": 0}, r"y_floor: expected > 0.*got 0"),
        ({"hue_window": 120}, r"hue_window: expected degrees in \(0, 90\], got 120"),
        ({"min_saturation": 1.5}, r"min_saturation: expected a value in \(0, 1\).*1.5"),
        ({"min_key_fraction": 2}, r"min_key_fraction: expected a fraction in \[0, 1\], got 2"),
    ]
    for kwargs, message in bad:
        with pytest.raises(ValueError, match=message):
            ChromaKeyConfig(**kwargs)
    with pytest.raises(ValueError, match="backend: expected 'auto' or 'torch', got 'cuda'"):
        ChromaKeyer(backend="cuda")
