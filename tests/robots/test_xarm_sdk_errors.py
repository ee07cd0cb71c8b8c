"""SDK backend failure paths: every failure ends in a named error with the arm left stopped.

The contract (lerobot_normals/robots/xarm/sdk_backend.py): a failed pose or gripper reading, a failed
gripper command or a failed ``recover()`` raises an error naming the SDK call and its code, halts the
arm (streaming stops, ``set_state(4)``), and keeps raising until ``recover()`` succeeds; a blocked arm
never has its commanded targets run away from it. Run on the fake SDK (fake_xarm_api.py), whose
return conventions test_xarm_sdk_real_api.py checks against the real one.
"""

from __future__ import annotations

import contextlib
import math
import time

import pytest

from lerobot_normals.robots.xarm import ACTION_KEYS, XArm, XArmConfig, sdk_backend
from lerobot_normals.robots.xarm.errors import XArmError, XArmSDKError
from tests.robots.fake_xarm_api import FakeXArmAPI


@pytest.fixture
def fake_sdk(monkeypatch):
    FakeXArmAPI.instances.clear()
    monkeypatch.setattr(sdk_backend, "import_xarm_api", lambda: FakeXArmAPI)
    return FakeXArmAPI


def make_robot(tmp_path, **overrides) -> XArm:
    kwargs = dict(
        backend="sdk", ip="10.0.0.7", mode_change_wait_s=0.0, servo_hz=200.0, calibration_dir=tmp_path
    )
    kwargs.update(overrides)
    return XArm(XArmConfig(**kwargs))


def wait_until(predicate, timeout=3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def action(**kw) -> dict[str, float]:
    a = dict.fromkeys(ACTION_KEYS, 0.0)
    a.update({f"{k}.pos": v for k, v in kw.items()})
    return a


def servo_count(api: FakeXArmAPI) -> int:
    return len(api.calls_to("set_servo_cartesian"))


def last_target(api: FakeXArmAPI) -> list[float]:
    """The newest streamed servo target (mm, rad); NaNs before the first one."""
    calls = api.calls_to("set_servo_cartesian")
    return calls[-1][0][0] if calls else [math.nan] * 6


def assert_halted(robot: XArm, api: FakeXArmAPI) -> None:
    """Streaming has stopped, the controller got the stop state, and nothing is streamed afterwards."""
    assert robot.backend._thread is None
    assert api.calls_to("set_state")[-1][0] == (4,) and api.state == 4
    n = servo_count(api)
    time.sleep(0.05)  # 10 servo periods at 200 Hz
    assert servo_count(api) == n


@pytest.fixture
def connected(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    robot.connect()
    api = fake_sdk.instances[-1]
    assert wait_until(lambda: servo_count(api) >= 3)
    robot.get_observation()
    yield robot, api
    if robot.is_connected:
        with contextlib.suppress(XArmError):
            robot.disconnect()


def test_failed_pose_reading_is_named_halts_and_sticks(connected):
    robot, api = connected
    api.script("get_position", 3)
    with pytest.raises(
        XArmSDKError, match=r"get_position returned code 3 \(request timeout or out of range\)"
    ):
        robot.get_observation()
    assert_halted(robot, api)
    # No step runs on a pose the backend could not read, and the fault does not clear by itself.
    with pytest.raises(XArmSDKError, match="get_position returned code 3"):
        robot.send_action(action(delta_x=0.01))
    with pytest.raises(XArmSDKError, match="get_position returned code 3"):
        robot.get_observation()
    assert api.pose[0] == pytest.approx(400.0)
    robot.recover()
    robot.send_action(action(delta_x=0.01))
    assert wait_until(lambda: abs(api.pose[0] - 410.0) < 1e-6)


@pytest.mark.parametrize(
    "pose",
    [[400.0, 0.0, 300.0], None, [400.0, float("nan"), 300.0, math.pi, 0.0, 0.0]],
    ids=["short", "none", "nan"],
)
def test_malformed_pose_is_named_with_the_value_and_halts(connected, pose):
    robot, api = connected
    api.reply("get_position", (0, pose))
    with pytest.raises(XArmError, match=r"get_position returned code 0 with .*expected 6 finite numbers"):
        robot.get_observation()
    assert_halted(robot, api)


def test_missing_gripper_reading_is_an_error_not_an_open_gripper(connected):
    """``(0, None)`` used to become gripper 0.0 (open): a closed gripper would be recorded as open."""
    robot, api = connected
    api.gripper_pulses = 0  # closed
    assert robot.get_observation()["gripper.pos"] == 1.0
    api.reply("get_gripper_position", (0, None))
    with pytest.raises(XArmError, match=r"get_gripper_position returned code 0 with no position \(None\)"):
        robot.get_observation()
    assert_halted(robot, api)


def test_gripper_fault_as_a_bare_code_is_named(connected):
    """The real SDK returns a bare int 102 from get_gripper_position on a gripper error."""
    robot, api = connected
    api.reply("get_gripper_position", 102)
    with pytest.raises(
        XArmSDKError, match=r"get_gripper_position returned code 102 \(end effector has error\)"
    ):
        robot.get_observation()
    assert_halted(robot, api)


def test_failed_gripper_command_does_not_move_the_arm_and_halts(connected):
    robot, api = connected
    n_gripper = len(api.calls_to("set_gripper_position"))
    api.script("set_gripper_position", 102)
    with pytest.raises(
        XArmSDKError, match=r"set_gripper_position returned code 102 \(end effector has error\)"
    ):
        robot.send_action(action(delta_x=0.02, gripper=1.0))
    assert_halted(robot, api)
    assert api.pose[:3] == pytest.approx([400.0, 0.0, 300.0])  # the arm step of that action never ran
    assert len(api.calls_to("set_gripper_position")) == n_gripper + 1
    # After recover the same gripper target is sent again (it was never acknowledged).
    robot.recover()
    robot.send_action(action(gripper=1.0))
    assert api.calls_to("set_gripper_position")[-1][0] == (0.0,) and api.gripper_pulses == 0


def test_recover_that_fails_names_the_call_and_leaves_the_arm_stopped(connected):
    robot, api = connected
    api.script("set_servo_cartesian", 1)  # collision: the controller flags C31
    assert wait_until(lambda: robot.backend._fault is not None)
    api.sticky_error = True  # the cause is still there
    with pytest.raises(
        XArmError, match=r"recover\(\) failed: xArm SDK call clean_error returned code 1 .*C31.*left stopped"
    ) as info:
        robot.recover()
    assert isinstance(info.value.__cause__, XArmSDKError) and info.value.__cause__.controller_error == 31
    assert_halted(robot, api)
    with pytest.raises(XArmError, match=r"recover\(\) failed"):
        robot.send_action(action(delta_x=0.01))  # still faulted: nothing moves
    assert api.pose[0] == pytest.approx(400.0)
    # The cause is removed: a second recover succeeds and the arm follows steps again.
    api.sticky_error = False
    robot.recover()
    assert robot.backend._fault is None and api.state == 0
    robot.get_observation()
    robot.send_action(action(delta_x=0.01))
    assert wait_until(lambda: abs(api.pose[0] - 410.0) < 1e-6)


def test_recover_failing_on_the_pose_read_also_halts(connected):
    robot, api = connected
    api.script("set_servo_cartesian", 1)
    assert wait_until(lambda: robot.backend._fault is not None)
    api.script("get_position", -1)
    with pytest.raises(XArmError, match=r"recover\(\) failed: xArm SDK call get_position returned code -1"):
        robot.recover()
    assert_halted(robot, api)


def test_auto_recover_that_fails_raises_instead_of_looping(fake_sdk, tmp_path):
    robot = make_robot(tmp_path, auto_recover=True)
    robot.connect()
    api = fake_sdk.instances[-1]
    try:
        api.script("set_servo_cartesian", 1)
        assert wait_until(lambda: robot.backend._fault is not None)
        api.sticky_error = True
        with pytest.raises(XArmError, match=r"recover\(\) failed.*clean_error returned code 1"):
            robot.get_observation()
        assert_halted(robot, api)
    finally:
        api.sticky_error = False
        robot.disconnect()


def test_recover_without_a_connection_says_so(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    with pytest.raises(XArmError, match=r"recover\(\) needs a connected arm: call connect\(\) first"):
        robot.recover()


def test_stale_controller_error_is_cleared_on_connect(fake_sdk, tmp_path):
    """A stale error flags every raw reply with 1; connect used to fail on clean_warn's reply."""
    original_init = FakeXArmAPI.__init__

    def init_with_stale_error(self, *a, **k):
        original_init(self, *a, **k)
        self.error_code, self.warn_code = 31, 11

    robot = make_robot(tmp_path)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FakeXArmAPI, "__init__", init_with_stale_error)
        robot.connect()
    api = fake_sdk.instances[-1]
    try:
        assert api.error_code == 0 and api.warn_code == 0
        assert wait_until(lambda: servo_count(api) >= 3)
    finally:
        robot.disconnect()


def test_error_that_does_not_clear_fails_connect_by_name(fake_sdk, tmp_path):
    original_init = FakeXArmAPI.__init__

    def init_with_estop(self, *a, **k):
        original_init(self, *a, **k)
        self.error_code, self.sticky_error = 1, True

    robot = make_robot(tmp_path)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FakeXArmAPI, "__init__", init_with_estop)
        with pytest.raises(
            XArmSDKError, match=r"clean_error returned code 1 .*C1: emergency stop button pushed"
        ):
            robot.connect()
    api = fake_sdk.instances[-1]
    assert api.calls_to("set_state")[-1][0] == (4,) and servo_count(api) == 0
    assert not robot.is_connected


def lerobot_like_loop(robot: XArm, steps: int, fps: int, obs_at: float, **delta) -> None:
    """LeRobot's record/rollout loop: observe, decide, send part-way into the period, wait out the rest.

    The observation of step k+1 is read ``obs_at`` (a fraction) into the segment sent at step k, so
    before that segment has arrived, as in LeRobot's loops.
    """
    period = 1.0 / fps
    for _ in range(steps):
        robot.send_action(action(**delta))
        time.sleep(obs_at * period)
        robot.get_observation()
        time.sleep((1.0 - obs_at) * period)


def test_blocked_arm_does_not_wind_up_targets_and_does_not_jump_when_freed(fake_sdk, tmp_path):
    # 2 cm steps (max_translation) at 20 Hz against an obstacle at x = 400 mm; max_tracking_error 1 cm.
    robot = make_robot(tmp_path, fps=20)
    robot.connect()
    api = fake_sdk.instances[-1]
    try:
        robot.get_observation()
        api.blocked = True
        lerobot_like_loop(robot, steps=10, fps=20, obs_at=0.6, delta_x=0.02)
        targets_x = [a[0][0] for a, _ in api.calls_to("set_servo_cartesian")]
        # Each step restarts from the measured 400 mm: one step ahead of the arm at most. Composed onto
        # the goal instead, the targets would have run to 400 + 10 * 20 = 600 mm.
        assert max(targets_x) <= 420.0 + 1e-6, max(targets_x)
        ref_p, _ = robot.reference_pose()
        assert ref_p[0] == pytest.approx(0.400)  # the next step is composed onto the arm, not the goal
        # The obstacle goes: the arm follows the streamed target, which is within one step of it.
        api.blocked = False
        assert wait_until(lambda: abs(api.pose[0] - 400.0) > 1e-6)
        assert api.pose[0] <= 420.0 + 1e-6
    finally:
        robot.disconnect()


def test_pushed_arm_is_rebased_on_the_measured_pose(fake_sdk, tmp_path):
    robot = make_robot(tmp_path, fps=20)
    robot.connect()
    api = fake_sdk.instances[-1]
    try:
        robot.get_observation()
        api.blocked = True
        api.pose[1] = 30.0  # someone pushed the arm 3 cm along y
        robot.get_observation()
        ref_p, _ = robot.reference_pose()
        assert ref_p * 1000.0 == pytest.approx([400.0, 30.0, 300.0])
        robot.send_action(action(delta_x=0.01))
        # The stream restarts at the arm and goes 1 cm on from there, not back to y = 0.
        assert wait_until(lambda: abs(last_target(api)[0] - 410.0) < 1e-6)
        assert last_target(api)[1] == pytest.approx(30.0)
    finally:
        robot.disconnect()


def test_normal_tracking_is_never_rebased(fake_sdk, tmp_path):
    """The re-base must not fire when the arm follows: every step of the loop arrives, none is lost.

    Observed 30 % into each 2 cm segment, the arm is 14 mm short of the goal (> max_tracking_error)
    but on its streamed target, so a goal-distance test would wrongly re-base and lose motion.
    """
    robot = make_robot(tmp_path, fps=10)
    robot.connect()
    api = fake_sdk.instances[-1]
    try:
        robot.get_observation()
        lerobot_like_loop(robot, steps=8, fps=10, obs_at=0.3, delta_x=0.02)
        assert wait_until(lambda: abs(api.pose[0] - 560.0) < 1e-6), api.pose
    finally:
        robot.disconnect()
