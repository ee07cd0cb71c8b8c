"""Behaviour of XArmInsertionSim: experts, success detection, appearance sets, camera, config errors."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from lerobot_normals.constants import KEY_GREEN_RGB
from lerobot_normals.envs.xarm_insertion import APPEARANCE_NAMES
from lerobot_normals.envs.xarm_insertion.appearance import (
    APPEARANCES,
    FIXED_SCENE_SEED,
    AppearanceRandomizer,
)
from lerobot_normals.envs.xarm_insertion.kinematics import pose_matrix, rot_z
from lerobot_normals.envs.xarm_insertion.scene import build_scene_xml
from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim
from lerobot_normals.geometry.pose import matrix_to_rotvec, matrix_to_rpy

TASKS = ("plug_in_socket", "usb_insertion", "card_swipe")


@pytest.fixture(scope="module", params=TASKS)
def sim(request) -> XArmInsertionSim:
    s = XArmInsertionSim(request.param)
    yield s
    s.close()


def _run_expert(sim: XArmInsertionSim, seed: int, steps: int = 60) -> int | None:
    sim.reset(seed=seed)
    for k in range(steps):
        sim.apply_action(sim.expert_action())
        if sim.is_success():
            return k + 1
    return None


def _drive_tip(sim: XArmInsertionSim, target: np.ndarray, steps: int, speed: float = 0.004) -> None:
    """Move the object tip towards ``target`` (fixture frame, yaw 0) with tool-frame deltas."""
    for _ in range(steps):
        tool, obj = sim.tcp_pose, sim.object_pose
        goal = sim.fixture_pose @ pose_matrix(rot_z(0.0), target) @ np.linalg.inv(np.linalg.inv(tool) @ obj)
        delta = np.linalg.inv(tool) @ goal
        d = delta[:3, 3]
        if np.linalg.norm(d) > speed:
            d = d * speed / np.linalg.norm(d)
        sim.apply_action(np.concatenate([d, matrix_to_rpy(delta[:3, :3]), [1.0]]))


# Expert demo length (6 Hz steps to success), measured over seeds 0-39: plug_in_socket 23-28,
# usb_insertion 22-27, card_swipe 22-29 (seeds 11, 12 here: 24, 24 / 23, 22 / 24, 23). The bounds leave
# 4 steps below the fastest (an expert much faster than that skips a phase, or success fires early) and
# stop at 60 % of the 60-step episode (DEFAULT_EPISODE_STEPS), the headroom a slower learned policy needs.
EXPERT_STEPS = (18, 36)


def test_expert_succeeds_on_seeded_resets(sim: XArmInsertionSim) -> None:
    for seed in (11, 12):
        steps = _run_expert(sim, seed)
        assert steps is not None, f"{sim.task.name}: expert failed on seed {seed}"
        assert EXPERT_STEPS[0] <= steps <= EXPERT_STEPS[1], (sim.task.name, seed, steps)


def test_no_success_when_stalled_or_misaligned(sim: XArmInsertionSim) -> None:
    sim.reset(seed=3)
    for _ in range(4):  # zero action: the arm holds still, nothing is inserted
        sim.apply_action(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    assert not sim.is_success()
    if sim.task.kind == "swipe":
        # card lowered to slot depth but beside the reader, then pushed along: never inside the slot
        x_front = -0.12
        _drive_tip(sim, np.array([x_front, 0.03, 0.01]), 20, speed=0.008)
        _drive_tip(sim, np.array([x_front, 0.03, -0.015]), 12)
        _drive_tip(sim, np.array([0.1, 0.03, -0.015]), 25, speed=0.012)
        p, _ = sim.tip_in_fixture()
        assert p[0] > 0.05  # it did travel past the reader
        assert not sim.is_success()
        return
    # aligned but hovering 5 mm above the opening: not seated
    _drive_tip(sim, np.array([0.0, 0.0, 0.005]), 30)
    assert np.linalg.norm(sim.tip_in_fixture()[0] - [0, 0, 0.005]) < 0.002
    assert not sim.is_success()
    # pressed down 4 mm beside the opening (across its narrow side): it jams on the rim and must not count
    _drive_tip(sim, np.array([0.0, 0.004, 0.005]), 10)
    _drive_tip(sim, np.array([0.0, 0.004, -sim.task.seat_depth]), 12)
    p, _ = sim.tip_in_fixture()
    assert p[2] > -0.003, f"the misaligned object went in ({p})"
    assert not sim.is_success()


def test_heldout_changes_pixels_not_geometry() -> None:
    train = XArmInsertionSim("plug_in_socket", appearance="train", distractors=True)
    held = XArmInsertionSim("plug_in_socket", appearance="heldout", distractors=True)
    green = XArmInsertionSim("plug_in_socket", appearance="greenscreen", distractors=True)
    try:
        for seed in (0, 5):
            obs = [s.reset(seed=seed) for s in (train, held, green)]
            for s in (train, held, green):  # same state after the same actions
                for _ in range(3):
                    s.apply_action(np.array([0.004, -0.003, -0.01, 0.0, 0.02, 0.05, 1.0]))
            obs = [s.observation() for s in (train, held, green)]
            assert np.abs(obs[0]["wrist"].astype(int) - obs[1]["wrist"].astype(int)).mean() > 10
            for o in obs[1:]:
                np.testing.assert_array_equal(o["wrist_depth"], obs[0]["wrist_depth"])
                np.testing.assert_array_equal(o["state"], obs[0]["state"])
            n0, v0 = train.normals()
            for s in (held, green):
                n, v = s.normals()
                np.testing.assert_array_equal(n, n0)
                np.testing.assert_array_equal(v, v0)
        # greenscreen: background pixels are exactly key green, foreground is not
        mask = obs[2]["wrist_background_mask"]
        assert 0.2 < mask.mean() < 0.95
        assert np.all(obs[2]["wrist"][mask] == KEY_GREEN_RGB)
        assert not np.all(obs[2]["wrist"][~mask] == KEY_GREEN_RGB, axis=-1).any()
        np.testing.assert_array_equal(train.background_mask(), mask)
    finally:
        for s in (train, held, green):
            s.close()


def _appearance_params(m: mujoco.MjModel) -> list[np.ndarray]:
    return [a.copy() for a in (m.mat_rgba, m.mat_texid, m.mat_texrepeat, m.light_diffuse, m.light_pos)]


def test_fixed_appearance_is_one_train_draw_in_every_episode() -> None:
    """``fixed`` is a single lab scene: the same textures and lights whatever the episode seed."""
    assert APPEARANCE_NAMES == APPEARANCES  # the import-light copy the configs validate against

    fixed = XArmInsertionSim("plug_in_socket", appearance="fixed", image_size=32)
    train = XArmInsertionSim("plug_in_socket", appearance="train", image_size=32)
    try:
        per_seed = []
        for seed in (0, 1, 7):
            fixed.reset(seed=seed)
            train.reset(seed=seed)
            # appearance only: the same seed gives the same geometry under both sets
            np.testing.assert_array_equal(
                fixed.observation()["wrist_depth"], train.observation()["wrist_depth"]
            )
            per_seed.append((_appearance_params(fixed.model), _appearance_params(train.model)))
        for f, t in per_seed[1:]:
            for a, b in zip(f, per_seed[0][0], strict=True):
                np.testing.assert_array_equal(a, b)
            assert any(not np.array_equal(a, b) for a, b in zip(t, per_seed[0][1], strict=True))
        # it is the train set's draw of FIXED_SCENE_SEED on the scene as compiled, not a look of its own
        model = mujoco.MjModel.from_xml_string(build_scene_xml(fixed.task))
        AppearanceRandomizer(model, "train").apply(np.random.default_rng(FIXED_SCENE_SEED))
        for a, b in zip(_appearance_params(model), per_seed[0][0], strict=True):
            np.testing.assert_array_equal(a, b)
    finally:
        fixed.close()
        train.close()


def test_observation_layout_and_normals_are_consistent(sim: XArmInsertionSim) -> None:
    obs = sim.reset(seed=1)
    n = sim.image_size
    assert obs["wrist"].shape == (n, n, 3) and obs["wrist"].dtype == np.uint8
    assert obs["wrist_depth"].shape == (n, n, 1) and obs["wrist_depth"].dtype == np.float32
    assert obs["state"].shape == (7,) and obs["state"].dtype == np.float32
    np.testing.assert_allclose(obs["state"][:3], sim.tcp_pose[:3, 3], atol=1e-6)
    assert abs(abs(obs["state"][3]) - math.pi) < 0.2  # tool pointing down: roll ~ 180 deg
    k = sim.intrinsics
    assert k.shape == (3, 3) and k[0, 2] == pytest.approx((n - 1) / 2)
    normals, valid = sim.normals()
    assert valid.mean() > 0.8
    assert np.allclose(np.linalg.norm(normals[valid], axis=-1), 1.0, atol=1e-4)
    # table/panel pixels: the normal is the world +z axis expressed in the camera frame
    depth = obs["wrist_depth"][..., 0]
    cam = sim.data.cam_xmat[sim._cam_id].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # OpenCV axes
    up_cam = cam.T @ np.array([0.0, 0.0, 1.0])
    flat = valid & (np.einsum("hwc,c->hw", normals, up_cam) > 0.999)
    assert flat.mean() > 0.2
    # fisheye geometry: back-project flat pixels with the equidistant model; they lie on horizontal planes
    theta = sim.fisheye.theta
    v, u = np.nonzero(flat)
    du, dv = u - k[0, 2], v - k[1, 2]
    r = np.hypot(du, dv) + 1e-12
    ray = np.stack([np.sin(theta[v, u]) * du / r, np.sin(theta[v, u]) * dv / r, np.cos(theta[v, u])], -1)
    pts = ray * (depth[v, u] / np.cos(theta[v, u]))[:, None]
    world_z = (pts @ cam.T)[:, 2] + sim.data.cam_xpos[sim._cam_id][2]
    heights = np.round(world_z, 3)
    top = np.unique(heights, return_counts=True)
    assert top[1].max() / len(heights) > 0.3  # one dominant plane (panel or table), not a smear


def _interior(sim: XArmInsertionSim, valid: np.ndarray) -> np.ndarray:
    """Fisheye pixels whose 3x3 neighbourhood sees one geom and has valid reference normals."""
    import cv2

    seg = sim.fisheye.remap_nearest(sim._render(segmentation=True).segmentation).astype(np.float32)
    box = np.ones((3, 3), np.uint8)
    same = (cv2.dilate(seg, box) == seg) & (cv2.erode(seg, box) == seg)
    return same & cv2.erode(valid.astype(np.uint8), box).astype(bool)


def test_fisheye_depth_gives_exact_normals_with_the_equidistant_model(sim: XArmInsertionSim) -> None:
    """The fisheye depth lies on each fisheye pixel's own ray, so the exact camera model recovers the normals.

    Reference: normals of the pinhole render (exact on its planes), remapped to the fisheye. Measured on
    these views: 0.1-0.2 degrees mean interior error with ``camera_model="equidistant"`` (the rare
    outliers are curved rims, where the nearest-remapped reference is itself up to half a render pixel
    off); the same depth read as a pinhole errs by about 15 degrees, and nearest-neighbour depth with
    the exact model by about 6.
    """
    import torch

    from lerobot_normals.normals import depth_to_normals

    errors, pinhole_errors = [], []
    for seed in (1, 2):
        obs = sim.reset(seed=seed)
        ref, ref_valid = sim.normals()
        depth = torch.from_numpy(obs["wrist_depth"][..., 0])[None, None]
        K = torch.from_numpy(sim.intrinsics).float()
        inside = _interior(sim, ref_valid)
        for model, out in (("equidistant", errors), ("pinhole", pinhole_errors)):
            normals, valid = depth_to_normals(depth, K, camera_model=model)
            keep = inside & valid[0, 0].numpy()
            assert keep.sum() > 0.3 * keep.size
            dot = np.einsum("hwc,hwc->hw", normals[0].permute(1, 2, 0).numpy(), ref)[keep]
            out.append(np.degrees(np.arccos(np.clip(dot, -1.0, 1.0))))
    assert sim.camera_model == "equidistant"
    assert np.concatenate(errors).mean() < 0.5  # the bar; measured 0.1-0.2
    assert np.concatenate(pinhole_errors).mean() > 5.0


def test_action_clipping_and_tool_frame(sim: XArmInsertionSim) -> None:
    sim.reset(seed=2)
    before = sim.tcp_pose
    applied = sim.apply_action(np.array([0.0, 0.0, 0.5, 0.0, 0.0, 1.0, 3.0]))
    np.testing.assert_allclose(applied, [0, 0, sim.max_translation, 0, 0, sim.max_rotation, 1.0], atol=1e-7)
    after = sim.tcp_pose
    moved = np.linalg.inv(before) @ after  # tool frame: +z is along the tool (downwards here)
    np.testing.assert_allclose(moved[:3, 3], [0, 0, sim.max_translation], atol=1.5e-3)
    assert after[2, 3] < before[2, 3] - 0.015
    assert abs(np.linalg.norm(matrix_to_rotvec(moved[:3, :3])) - sim.max_rotation) < 0.01
    with pytest.raises(ValueError, match="shape"):
        sim.apply_action(np.zeros(6))


def test_reset_is_deterministic(sim: XArmInsertionSim) -> None:
    a = sim.reset(seed=9)
    b = sim.reset(seed=9)
    np.testing.assert_array_equal(a["wrist"], b["wrist"])
    np.testing.assert_array_equal(a["state"], b["state"])
    c = sim.reset(seed=10)
    assert not np.array_equal(a["state"], c["state"])


def test_bad_configuration_lists_choices() -> None:
    with pytest.raises(ValueError, match="plug_in_socket"):
        XArmInsertionSim("peg_in_hole")
    with pytest.raises(ValueError, match="heldout"):
        XArmInsertionSim("plug_in_socket", appearance="night")
    with pytest.raises(ValueError, match=r"\[32, 512\]"):
        XArmInsertionSim("plug_in_socket", image_size=8)
    with pytest.raises(ValueError, match="fast"):
        XArmInsertionSim("plug_in_socket", render_profile="ultra")


def test_geometry_shift_moves_fixture_and_expert_copes() -> None:
    s = XArmInsertionSim("plug_in_socket", geometry_shift=True)
    try:
        s.reset(seed=4)
        fix = s.fixture_pose
        assert np.linalg.norm(fix[:2, 3] - [0.45, 0.0]) > 1e-3 or fix[2, 2] < 0.9999
        assert _run_expert(s, 4) is not None
    finally:
        s.close()


def test_state_roll_does_not_flip_sign_while_the_tool_points_down(sim: XArmInsertionSim) -> None:
    """The working pose has roll near pi, where raw roll/pitch/yaw flip between +-pi at every tilt."""
    rolls = []
    for seed in (5, 6):
        sim.reset(seed=seed)
        for _ in range(30):
            sim.apply_action(sim.expert_action())
            rolls.append(float(sim.state()[3]))
    rolls = np.array(rolls)
    assert np.all(np.abs(rolls - math.pi) < 0.6), (
        f"roll left the band around pi: {rolls.min():.3f}..{rolls.max():.3f}"
    )
    assert np.max(np.abs(np.diff(rolls))) < 0.3  # no 2 pi jumps between steps
