"""Fixtures for the green-screen tests: renders of the MuJoCo green-screen scene, physical-screen frames."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def sim_views():
    """Six 128x128 renders (two cameras, three object layouts) with their true background masks."""
    from lerobot_normals.augment.scene import GreenScreenScene

    with GreenScreenScene(128, 128) as scene:
        views = [scene.render(cam, seed=seed) for cam in ("front", "wrist") for seed in (None, 1, 2)]
    return views


@pytest.fixture(scope="session")
def physical_frames():
    """24 procedural frames of a physical screen (augment/realscreen.py), four of each screen green."""
    from lerobot_normals.augment.realscreen import physical_screen_set

    return physical_screen_set(24)
