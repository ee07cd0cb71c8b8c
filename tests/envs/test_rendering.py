"""CameraRenderer: the default render equals mujoco.Renderer's two passes bit for bit, in each profile.

In ``fast`` the default is one pass (both buffers of one draw); in ``default`` (multisampling and
reflections change the colour pass's depth buffer) it is two.
"""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim


@pytest.mark.parametrize("profile", ["fast", "default"])
def test_one_pass_equals_two_passes(profile: str) -> None:
    with XArmInsertionSim("usb_insertion", image_size=64, render_profile=profile) as sim:
        for seed in (0, 3):
            sim.reset(seed=seed)
            for _ in range(seed):
                sim.apply_action(sim.expert_action())
            one = sim.renderer.render(sim.data, segmentation=True)  # one pass in fast, two in default
            two = sim.renderer.render(sim.data, segmentation=True, one_pass=False)
            assert np.array_equal(one.rgb, two.rgb) and one.rgb.flags.c_contiguous
            assert np.array_equal(one.depth, two.depth)
            assert np.array_equal(one.segmentation, two.segmentation)
            assert (one.depth > 0).mean() > 0.5  # the comparison covers real surfaces
        if profile == "default":  # one pass is not exact there: the check above must not be vacuous
            forced = sim.renderer.render(sim.data, one_pass=True)
            assert not np.array_equal(forced.depth, two.depth)
