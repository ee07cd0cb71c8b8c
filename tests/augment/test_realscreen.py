"""The default keyer on frames of a physical screen: uneven light, shadows, other greens, camera noise.

Frames come from ``lerobot_normals/augment/realscreen.py`` (procedural, with the true mask). Figures
quoted in the comments were measured on the dev VM, 2026-12-17, with the defaults of ChromaKeyConfig.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from lerobot_normals.augment.keying import ChromaKeyConfig, ChromaKeyer, rgb_to_cbcr_np
from lerobot_normals.augment.realscreen import (
    SCREEN_GREENS,
    physical_screen_episode,
    physical_screen_frame,
)
from tests.augment.gs_helpers import iou


def _ious(keyer: ChromaKeyer, frames) -> np.ndarray:
    return np.array([iou(keyer.matte_np(f.rgb)[0] > 0.5, f.background) for f in frames])


def _norm_chroma(rgb) -> np.ndarray:
    rgb = np.asarray(rgb, np.float32)
    return rgb_to_cbcr_np(rgb) / max(float(rgb @ np.array([0.299, 0.587, 0.114], np.float32)), 24.0)


def test_default_keys_physical_screens_and_the_old_default_does_not(physical_frames):
    new = _ious(ChromaKeyer(), physical_frames)
    old = _ious(ChromaKeyer(ChromaKeyConfig.studio()), physical_frames)
    # Goals of issue 22: mean background IoU >= 0.95, no frame below 0.85. Measured on these 24 frames:
    # mean 0.973, min 0.953; over 240 frames (seeds 0-239): mean 0.9735, min 0.939, 1st percentile
    # 0.950, and every block of 24 consecutive seeds has a mean in 0.971-0.977. What is lost is a
    # pixel-wide boundary (dark objects blend into green like shadowed screen; white ones desaturate
    # it); on clean frames (no noise, blur, JPEG, even light) the same keyer scores 0.987.
    assert new.mean() >= 0.95, new
    assert new.min() >= 0.85, new
    # each paint on its own (four frames each; measured 0.970-0.979 per green over the 240 frames)
    for j, green in enumerate(SCREEN_GREENS):
        assert new[j::6].mean() >= 0.95, (green, new[j::6])
    # The frames are hard for the old default (fixed (0, 177, 64), absolute CbCr 30/48), else the
    # bounds above prove nothing: mean 0.217 over the 240 frames (24-frame blocks 0.203-0.232), 0.20
    # here; it only keys the broadcast-green frames (0.91 mean on those). Bound: half the goal.
    assert old.mean() < 0.5, old
    assert new.mean() > old.mean() + 0.5


@pytest.mark.parametrize(
    "override",
    [
        {"dim": 0.25},  # the dim corner at a quarter of the light (drawn: 0.45-0.6)
        {"shadow_strength": 0.6},  # the arm's shadow at 40 % of the light (drawn: 50-70 %)
        {"wb_drift": 0.15},  # +-15 % per-channel gain across the frame (drawn: 4 %)
        {"quality": 40},  # JPEG quality 40 (drawn: 60-90)
        {"noise": 8.0},  # read noise sigma 8 grey levels (drawn: 2-5)
        {"blur": 2.0},  # lens blur sigma 2 px (drawn: 0.5-1.3)
    ],
    ids=lambda o: "-".join(f"{k}={v}" for k, v in o.items()),
)
def test_default_keeps_the_goal_on_harder_cameras(override):
    frames = [physical_screen_frame(100 + i, screen_rgb=SCREEN_GREENS[i % 6], **override) for i in range(12)]
    ious = _ious(ChromaKeyer(), frames)
    # Same goals as above. Measured on these 12 frames: means 0.968 (blur 2, the worst) to 0.979,
    # minima 0.953-0.969; on 60 frames (seeds 100-159) means 0.963-0.974, minima 0.946-0.959. Blur
    # widens the mixed boundary, which is what costs IoU; light level and noise barely matter.
    assert ious.mean() >= 0.95, ious
    assert ious.min() >= 0.85, ious


def test_green_objects_are_a_known_limit():
    """Colour keying cannot tell a green object from the screen; this pins down what happens."""
    same, forest, lime, olive, rest = [], [], [], [], []
    keyer = ChromaKeyer()
    kernel = np.ones((5, 5), np.uint8)
    for seed in range(6):
        screen = SCREEN_GREENS[seed]
        objects = [
            (0.25, 0.3, 0.12, tuple(int(0.7 * c) for c in screen)),  # the screen's own paint, in shade
            (0.5, 0.3, 0.12, (150, 200, 40)),  # lime / yellow-green
            (0.75, 0.3, 0.12, (110, 120, 40)),  # olive
            (0.5, 0.12, 0.1, (30, 90, 50)),  # dark forest green
        ]
        f = physical_screen_frame(seed, screen_rgb=screen, extra_objects=objects)
        keyed = keyer.matte_np(f.rgb)[0] > 0.5
        inner = [cv2.erode(m.astype(np.uint8), kernel) > 0 for m in f.extra_masks]  # away from edges
        for out, m in zip((same, lime, olive, forest), inner, strict=True):
            out.append(keyed[m].mean())
        others = ~np.any(f.extra_masks, 0)
        rest.append(iou(keyed & others, f.background & others))
    # Measured over 30 seeds (five per green): the screen's paint at 70 % light is keyed entirely
    # (1.0 every time): brightness is what the default ignores, so a green object of the screen's hue
    # is background. Dark forest green (30, 90, 50) lies 0.10-0.44 of the key's saturation from the six
    # greens (in normalised chroma; grey is at 1), inside rel_outer = 0.6: mean 0.98 keyed, min 0.81.
    # Lime lies 0.65-1.2 away (0.65 from the yellowish (70, 165, 60): the closest call), olive
    # 0.78-1.24: at most 1.5 % of their pixels keyed. Bounds: keyed >= 0.9 / mean >= 0.8 for the first
    # two (a change that starts keeping them would show here and belongs in the README), <= 5 % for
    # the other two.
    assert min(same) >= 0.9, same
    assert np.mean(forest) >= 0.8, forest
    assert max(lime) <= 0.05 and max(olive) <= 0.05, (lime, olive)
    # The green objects do not throw the per-frame key off (the screen's pixels dominate the median):
    # the rest of the frame keeps the goal (measured min 0.946, mean 0.969 over the 30 seeds).
    assert min(rest) >= 0.9 and np.mean(rest) >= 0.95, rest


def test_matte_does_not_flicker_over_an_episode():
    """Consecutive frames: a static scene with independent sensor noise (and JPEG) and one moving
    object. Where nothing changes, the mattes of neighbouring frames must agree."""
    kernel = np.ones((5, 5), np.uint8)
    keyer = ChromaKeyer()
    for seed in range(3):
        frames, moving = physical_screen_episode(seed, n_frames=6)
        episode_key = keyer.estimate_key_rgb(np.stack([f.rgb for f in frames]))
        assert episode_key is not None
        for name, k in (("per frame", keyer), ("per episode", keyer.with_key(episode_key))):
            mattes = [k.matte_np(f.rgb)[0] > 0.5 for f in frames]
            for t in range(len(frames) - 1):
                static = ~(moving[t] | moving[t + 1])
                bg = frames[t].background
                edge = (cv2.dilate(bg.astype(np.uint8), kernel) > 0) & (
                    cv2.dilate((~bg).astype(np.uint8), kernel) > 0
                )
                flips = (mattes[t] != mattes[t + 1]) & static
                # Measured over 40 episodes x 5 pairs: static pixels agree >= 0.9944 (mean 0.9972);
                # the flips are pixels on a static object's edge, whose alpha sits near 0.5 and moves
                # with the noise (the 2 px band around the true boundaries is 5-18 % of the static
                # pixels). Off that band >= 0.99909 agree (at most 12 of ~13,000 pixels). Bounds:
                # 1 % and 0.2 % of flips, about twice the worst measured.
                assert 1 - flips.sum() / static.sum() >= 0.99, (seed, name, t)
                off_edge = static & ~edge
                assert 1 - (flips & off_edge).sum() / off_edge.sum() >= 0.998, (seed, name, t)
        # The per-frame key itself barely moves: the estimates of one episode's frames lie within
        # 1.6 % of their mean, in luminance-normalised chroma relative to its saturation (measured max
        # over 40 episodes); bound 5 %.
        keys = np.array([_norm_chroma(keyer.estimate_key_rgb(f.rgb)) for f in frames])
        spread = np.linalg.norm(keys - keys.mean(0), axis=1).max() / np.linalg.norm(keys.mean(0))
        assert spread <= 0.05, spread


def test_estimated_key_is_the_paint_whatever_the_light():
    # A frame whose far corner is at a quarter of the light: the estimate returns the paint's chroma
    # (normalised, relative to its saturation) within 5.4 % (mean 1.7 %) over seeds 0-39 x the six
    # greens (what is left is white-balance drift, spill and JPEG, not the light); bound 10 %.
    for green in SCREEN_GREENS:
        f = physical_screen_frame(7, screen_rgb=green, dim=0.25)
        est = _norm_chroma(ChromaKeyer().estimate_key_rgb(f.rgb))
        paint = _norm_chroma(green)
        assert np.linalg.norm(est - paint) / np.linalg.norm(paint) <= 0.1, (green, est, paint)


def test_too_little_green_falls_back_to_the_nominal_key():
    keyer = ChromaKeyer()
    frame = np.full((64, 64, 3), 110, np.uint8)
    frame[:32] = (200, 60, 50)
    frame[10:12, 10:12] = (40, 151, 86)  # 4 green pixels: 0.1 % < min_key_fraction 0.2 %
    assert keyer.estimate_key_rgb(frame) is None
    alpha, found = keyer.matte_np(frame)
    # keyed with nominal_rgb (0, 177, 64): the patch (40, 151, 86) is 0.376 of the key's saturation
    # away in normalised chroma, alpha 0.9 before the opening (3x3), which removes a 2x2 speck; so
    # nothing is background and the frame is reported without key (the compositor leaves it alone)
    assert not found and alpha.max() < 0.5
    # a frame with a real screen but a colour far from nominal_rgb: nothing found by default...
    blue = np.zeros((64, 64, 3), np.uint8)
    blue[:] = (np.linspace(0.5, 1.0, 64)[:, None, None] * np.array([20, 60, 190])).astype(np.uint8)
    blue[20:44, 20:44] = (200, 60, 50)
    assert not ChromaKeyer().matte_np(blue)[1]
    # ...and keyed once nominal_rgb says what the screen is (a blue screen, light from 50 to 100 %)
    alpha, found = ChromaKeyer(ChromaKeyConfig(nominal_rgb=(0, 71, 187))).matte_np(blue)
    truth = np.ones((64, 64), bool)
    truth[20:44, 20:44] = False
    assert found and iou(alpha > 0.5, truth) >= 0.99


def test_numpy_and_torch_agree_on_physical_frames(physical_frames):
    frames = physical_frames[:6]
    x = torch.stack([torch.from_numpy(f.rgb).permute(2, 0, 1) for f in frames]).float() / 255.0
    alpha_t, found_t = ChromaKeyer(backend="torch").matte(x)
    alpha_cpu, found_cpu = ChromaKeyer().matte(x)
    assert found_t.all() and found_cpu.all()
    for i, f in enumerate(frames):
        alpha_np, _ = ChromaKeyer().matte_np(f.rgb)
        # Both estimate the key with the same lower median (torch.median's definition) and use the
        # same BT.601 conversion; measured max difference 1.9e-6 over 48 frames (float32 rounding).
        # Bound: half a grey level of alpha, as for the sim renders (2e-3 ~ 1/510); 1e-5 for the two
        # OpenCV routes, which differ only in how uint8 becomes float (x / 255 vs x * (1 / 255)).
        np.testing.assert_allclose(alpha_t[i, 0].numpy(), alpha_np, atol=2e-3)
        np.testing.assert_allclose(alpha_cpu[i, 0].numpy(), alpha_np, atol=1e-5)
