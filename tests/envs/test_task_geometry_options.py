"""Task-geometry options of the sim: a widened opening (``clearance``) and the geometry shift's range."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lerobot_normals.envs.configs import XArmInsertionEnvConfig
from lerobot_normals.envs.xarm_insertion.kinematics import rot_z
from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim, check_shift_range
from lerobot_normals.envs.xarm_insertion.tasks import TASKS, get_task
from lerobot_normals.geometry.pose import matrix_to_rpy


def _opening_half_widths(task) -> tuple[float, float]:
    """(x, y) half widths of the first opening, from the fixture's boxes: the gap between the walls
    either side of the opening's centre (every task's first opening is centred on y = 0)."""
    if task.kind == "swipe":
        inner = min(abs(b.center[1]) - b.half[1] for b in task.fixture_boxes if abs(b.center[1]) > 0)
        return math.inf, inner
    # the plug's holes are at x = -9.5 mm and +9.5 mm; the USB port's at x = 0
    cx = -0.0095 if task.name == "plug_in_socket" else 0.0
    walls_y = [b for b in task.fixture_boxes if abs(b.center[0] - cx) < b.half[0] and abs(b.center[1]) > 0]
    half_y = min(abs(b.center[1]) - b.half[1] for b in walls_y)
    cols = [b for b in task.fixture_boxes if abs(b.center[1]) < 1e-12 and b.center[2] == -b.half[2]]
    half_x = min(abs(b.center[0] - cx) - b.half[0] for b in cols)
    return half_x, half_y


@pytest.mark.parametrize("name", list(TASKS))
def test_default_clearance_is_the_task_as_designed(name: str) -> None:
    # the per-side gaps the task factories write (0.9 mm plug, 0.5 mm USB, 1.5 - 0.38 mm card)
    expected = {"plug_in_socket": 0.0009, "usb_insertion": 0.0005, "card_swipe": 0.0015 - 0.00038}[name]
    task = get_task(name)
    assert task is TASKS[name]
    assert task.clearance == pytest.approx(expected, abs=1e-12)
    rebuilt = get_task(name, task.clearance)
    assert rebuilt.fixture_boxes == task.fixture_boxes  # the same boxes, so the same physics
    assert rebuilt.lateral_tolerance == pytest.approx(task.lateral_tolerance, abs=1e-12)


@pytest.mark.parametrize("name", list(TASKS))
def test_a_wider_clearance_widens_the_opening_and_the_tolerance_alike(name: str) -> None:
    base, wide = get_task(name), get_task(name, 0.003)
    extra = 0.003 - base.clearance
    (bx, by), (wx, wy) = _opening_half_widths(base), _opening_half_widths(wide)
    # exact up to float rounding of sums of millimetre constants (~1e-18 m)
    assert wy - by == pytest.approx(extra, abs=1e-12)
    if math.isfinite(bx):
        assert wx - bx == pytest.approx(extra, abs=1e-12)
    assert wide.lateral_tolerance - base.lateral_tolerance == pytest.approx(extra, abs=1e-12)
    assert wide.clearance == pytest.approx(0.003, abs=1e-12)
    assert wide.object_boxes == base.object_boxes  # only the opening changes


def test_clearance_out_of_range_is_refused_with_the_task_own() -> None:
    with pytest.raises(ValueError, match=r"clearance: expected a gap per side in \(0, 0.005\].*0.90 mm"):
        get_task("plug_in_socket", 0.02)
    with pytest.raises(ValueError, match="clearance"):
        get_task("usb_insertion", 0.0)
    with pytest.raises(ValueError, match="clearance"):
        XArmInsertionEnvConfig(task="usb_insertion", clearance_mm=-1.0)


def test_expert_inserts_through_a_wide_opening() -> None:
    with XArmInsertionSim("plug_in_socket", image_size=32, clearance=0.003, geometry_shift=True) as sim:
        assert sim.task.clearance == pytest.approx(0.003)
        for seed in (0, 1):
            sim.reset(seed=seed)
            for _ in range(60):
                sim.apply_action(sim.expert_action())
                if sim.is_success():
                    break
            assert sim.is_success(), f"seed {seed}"


def _fixture_shift(sim: XArmInsertionSim) -> np.ndarray:
    """(dx, dy, tilt_x, tilt_y, yaw) of the fixture, as fractions of the task's shift ranges."""
    t = sim.task
    pose = sim.fixture_pose
    roll, pitch, yaw = matrix_to_rpy(pose[:3, :3])  # R = Rz(yaw) Ry(pitch) Rx(roll), the sim's order
    dxy = (pose[:2, 3] - np.array(t.fixture_pos[:2])) / t.shift_xy
    return np.array([*dxy, roll / t.shift_tilt, pitch / t.shift_tilt, yaw / t.shift_yaw])


def test_shift_range_beyond_draws_every_component_beyond_the_range() -> None:
    with (
        XArmInsertionSim("plug_in_socket", image_size=32, geometry_shift=True) as inside,
        XArmInsertionSim("plug_in_socket", image_size=32, geometry_shift=True, shift_range=(1.0, 1.5)) as out,
    ):
        ins, outs = [], []
        for seed in range(12):
            inside.reset(seed=seed)
            out.reset(seed=seed)
            ins.append(_fixture_shift(inside))
            outs.append(_fixture_shift(out))
        ins, outs = np.abs(ins), np.abs(outs)
        # rpy of Rz Ry Rx is recovered to ~1e-15 rad and positions to ~1e-16 m: fractions to ~1e-12
        assert ins.max() <= 1.0 + 1e-9
        assert outs.min() >= 1.0 - 1e-9 and outs.max() <= 1.5 + 1e-9


def test_shift_range_both_signs_and_validation() -> None:
    signs = []
    with XArmInsertionSim("usb_insertion", image_size=32, geometry_shift=True, shift_range=(1.0, 1.5)) as s:
        for seed in range(12):
            s.reset(seed=seed)
            signs.append(np.sign(_fixture_shift(s)))
    signs = np.array(signs)
    # both signs in every component over 12 draws (one sign only by chance: 2 * 2^-12 per component)
    assert (signs > 0).any(axis=0).all() and (signs < 0).any(axis=0).all()
    assert check_shift_range([0, 1]) == (0.0, 1.0)
    for bad in ((1.5, 1.0), (0.0, 0.0), (0.0, 3.0), "far", (1.0,)):
        with pytest.raises(ValueError, match="shift_range"):
            check_shift_range(bad)
    with pytest.raises(ValueError, match="shift_range"):
        XArmInsertionEnvConfig(shift_range=[2.0, 1.0])


def test_the_default_range_draws_what_earlier_studies_drew() -> None:
    """shift_range (0, 1) keeps the old random stream: the same fixture pose for a seed as before the option."""
    with (
        XArmInsertionSim("plug_in_socket", image_size=32, geometry_shift=True) as a,
        XArmInsertionSim("plug_in_socket", image_size=32, geometry_shift=True, shift_range=(0.0, 1.0)) as b,
    ):
        a.reset(seed=3)
        b.reset(seed=3)
        assert np.array_equal(a.fixture_pose, b.fixture_pose)
        # and what the old code computed: uniform(-r, r) draws from the geometry stream, in that order
        geo = np.random.default_rng(np.random.SeedSequence(3).spawn(3)[0])
        t = a.task
        dxy = geo.uniform(-t.shift_xy, t.shift_xy, size=2)
        geo.uniform(-t.shift_tilt, t.shift_tilt, size=2)
        yaw = geo.uniform(-t.shift_yaw, t.shift_yaw)
        assert np.allclose(a.fixture_pose[:2, 3], np.array(t.fixture_pos[:2]) + dxy, atol=1e-12)
        # the sim builds Rz(yaw) Ry Rx, whose yaw matrix_to_rpy recovers to ~1e-15 rad
        assert abs(matrix_to_rpy(rot_z(yaw))[2] - matrix_to_rpy(a.fixture_pose[:3, :3])[2]) < 1e-9


def test_a_nominal_start_frame_says_nothing_of_the_shift() -> None:
    """start_frame='nominal': the start tip lies in the task's start box around the *nominal* fixture pose."""
    t = get_task("plug_in_socket")
    nominal = np.eye(4)
    nominal[:3, 3] = t.fixture_pos
    follows, fixed = [], []
    with (
        XArmInsertionSim("plug_in_socket", image_size=32, geometry_shift=True) as a,
        XArmInsertionSim("plug_in_socket", image_size=32, geometry_shift=True, start_frame="nominal") as b,
    ):
        for seed in range(6):
            a.reset(seed=seed)
            b.reset(seed=seed)
            assert np.array_equal(a.fixture_pose, b.fixture_pose)  # the same fixture draw
            follows.append(np.linalg.inv(a.fixture_pose) @ a.object_pose)
            fixed.append(np.linalg.inv(nominal) @ b.object_pose)
    lo, hi = np.array(t.start_low), np.array(t.start_high)
    # the object settles by at most ~0.1 mm in mj_forward's weld; 1 mm covers it
    for rel in fixed:
        assert (rel[:3, 3] >= lo - 1e-3).all() and (rel[:3, 3] <= hi + 1e-3).all()
    # the start tip relative to the nominal pose is the same draw as relative to the fixture before
    for f, n in zip(follows, fixed, strict=True):
        assert np.allclose(f[:3, 3], n[:3, 3], atol=1e-3)
    with pytest.raises(ValueError, match=r"start_frame: expected one of \['fixture', 'nominal'\]"):
        XArmInsertionSim("plug_in_socket", image_size=32, start_frame="world")
