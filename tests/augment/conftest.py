"""Fixtures for the green-screen tests: a few renders of the MuJoCo green-screen scene."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def sim_views():
    """Six 128x128 renders (two cameras, three object layouts) with their true background masks."""
    from lerobot_normals.augment.scene import GreenScreenScene

    with GreenScreenScene(128, 128) as scene:
        views = [scene.render(cam, seed=seed) for cam in ("front", "wrist") for seed in (None, 1, 2)]
    return views
