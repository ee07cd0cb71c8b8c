"""SDK backend of ``--robot.type=xarm`` against a fake XArmAPI: call order, units, clipping, errors."""

from __future__ import annotations

import math
import sys
import time

import numpy as np
import pytest
import torch

from lerobot_normals.robots.xarm import ACTION_KEYS, XArm, XArmConfig, sdk_backend
from lerobot_normals.robots.xarm.errors import XArmError, XArmSDKError, XArmSDKNotInstalledError
from tests.robots.fake_xarm_api import FakeXArmAPI

ZERO = dict.fromkeys(ACTION_KEYS, 0.0)


@pytest.fixture
def fake_sdk(monkeypatch):
    FakeXArmAPI.instances.clear()
    monkeypatch.setattr(sdk_backend, "import_xarm_api", lambda: FakeXArmAPI)
    return FakeXArmAPI


def make_robot(tmp_path, **overrides) -> XArm:
    kwargs = dict(
        backend="sdk",
        ip="10.0.0.7",
        mode_change_wait_s=0.0,
        servo_hz=200.0,
        calibration_dir=tmp_path,
    )
    kwargs.update(overrides)
    return XArm(XArmConfig(**kwargs))


def wait_until(predicate, timeout=3.0):
    """Bounded poll (the servo thread runs asynchronously); returns the predicate's final value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def action(**kw) -> dict[str, float]:
    a = dict(ZERO)
    a.update({f"{k}.pos" if not k.endswith(".pos") else k: v for k, v in kw.items()})
    return a


def test_connect_call_order_and_safety_settings(fake_sdk, tmp_path):
    # Safety values chosen here, not the config defaults, so each expected number below follows from
    # this line by hand (and a changed default cannot make the test agree with itself).
    robot = make_robot(
        tmp_path,
        workspace_min=(0.25, -0.30, 0.10),
        workspace_max=(0.60, 0.30, 0.50),
        fence_margin=0.02,
        max_tcp_speed_mm_s=180.0,
        collision_sensitivity=2,
    )
    robot.connect()
    try:
        api = fake_sdk.instances[-1]
        assert api.port == "10.0.0.7" and api.is_radian is True and api.do_not_open is True
        names = api.names()
        expected = [
            "connect",
            "clean_error",
            "clean_warn",
            "motion_enable",
            "set_mode",
            "set_state",
            "set_collision_sensitivity",
            "set_reduced_max_tcp_speed",
            "set_reduced_tcp_boundary",
            "set_fence_mode",
            "set_reduced_mode",
            "set_gripper_mode",
            "set_gripper_enable",
            "set_gripper_speed",
            "set_mode",
            "set_state",
        ]
        assert names[: len(expected)] == expected
        assert [a for a, _ in api.calls_to("set_mode")] == [(0,), (1,)]
        assert [a for a, _ in api.calls_to("set_state")] == [(0,), (0,)]
        # Streaming starts only after servo mode 1 is set.
        assert wait_until(lambda: len(api.calls_to("set_servo_cartesian")) >= 3)
        first_servo = next(i for i, c in enumerate(api.calls) if c[0] == "set_servo_cartesian")
        last_mode = max(i for i, c in enumerate(api.calls) if c[0] == "set_mode")
        assert first_servo > last_mode
        # Fence = workspace box grown by fence_margin (2 cm), in integer mm, [x_max, x_min, y_max, ...]:
        # x 600 + 20, 250 - 20; y 300 + 20, -300 - 20; z 500 + 20, 100 - 20.
        (boundary,), _ = api.calls_to("set_reduced_tcp_boundary")[0]
        assert boundary == [620, 230, 320, -320, 520, 80]
        assert all(isinstance(v, int) for v in boundary)
        assert api.calls_to("set_reduced_max_tcp_speed")[0][0] == (180.0,)
        assert api.calls_to("set_collision_sensitivity")[0][0] == (2,)
        assert wait_until(lambda: len(api.calls_to("set_servo_cartesian")) >= 3)
        _, kw = api.calls_to("set_servo_cartesian")[0]
        assert kw["is_radian"] is True and kw["is_tool_coord"] is False
    finally:
        robot.disconnect()


def test_default_fence_is_the_default_workspace_grown_by_the_margin_rounded_to_mm(fake_sdk, tmp_path):
    """The default fence follows from the documented defaults; sub-mm margins round to the nearest mm."""
    from lerobot_normals.robots.xarm.config_xarm import SDK_DEFAULT_WORKSPACE_MAX, SDK_DEFAULT_WORKSPACE_MIN

    robot = make_robot(tmp_path)
    margin = robot.config.fence_margin
    expected = []
    for lo, hi in zip(SDK_DEFAULT_WORKSPACE_MIN, SDK_DEFAULT_WORKSPACE_MAX, strict=True):
        expected += [round(1000 * (hi + margin)), round(1000 * (lo - margin))]
    assert robot.backend.fence_boundary_mm() == expected
    # 0.2 m - 0.0304 m = 169.6 mm -> 170 (nearest, not truncated to 169); 0.65 + 0.0304 -> 680.4 -> 680
    rounded = make_robot(tmp_path, fence_margin=0.0304).backend.fence_boundary_mm()
    assert rounded[:2] == [680, 170]
    # [max, min] per axis, as the SDK expects (it silently swaps a reversed pair)
    assert all(rounded[i] > rounded[i + 1] for i in (0, 2, 4))


def test_observation_units_and_gripper_mapping(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    robot.connect()
    try:
        api = fake_sdk.instances[-1]
        api.pose = [412.0, -25.0, 180.0, math.pi, 0.1, -0.2]
        api.gripper_pulses = 212.5  # 850 open .. 0 closed -> 0.75 closed
        obs = robot.get_observation()
        assert obs["ee_x.pos"] == pytest.approx(0.412)
        assert obs["ee_y.pos"] == pytest.approx(-0.025)
        assert obs["ee_z.pos"] == pytest.approx(0.180)
        assert abs(obs["ee_roll.pos"]) == pytest.approx(math.pi)
        assert obs["ee_pitch.pos"] == pytest.approx(0.1)
        assert obs["ee_yaw.pos"] == pytest.approx(-0.2)
        assert obs["gripper.pos"] == pytest.approx(0.75)
        assert set(obs) == set(robot.observation_features)  # no camera configured -> no image keys
    finally:
        robot.disconnect()


def test_ee_frame_delta_is_streamed_in_mm_and_arrives(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    robot.connect()
    try:
        api = fake_sdk.instances[-1]
        robot.get_observation()
        # Tool points down (roll = pi): +z in the tool frame is -z in the base frame; +y tool is -y base.
        sent = robot.send_action(action(delta_y=0.01, delta_z=0.015, gripper=1.0))
        assert sent["delta_z.pos"] == pytest.approx(0.015)
        assert sent["gripper.pos"] == 1.0
        assert wait_until(lambda: abs(api.pose[2] - 285.0) < 1e-6 and abs(api.pose[1] + 10.0) < 1e-6)
        assert api.pose[0] == pytest.approx(400.0)
        # Interpolation: intermediate servo targets lie strictly between start and goal.
        zs = [a[0][2] for a, _ in api.calls_to("set_servo_cartesian")]
        assert any(285.0 + 1e-3 < z < 300.0 - 1e-3 for z in zs)
        # Gripper 1.0 (closed) -> 0 pulses, sent once, non-blocking.
        (pos,), kw = api.calls_to("set_gripper_position")[0]
        assert pos == 0.0 and kw["wait"] is False
        robot.send_action(action(gripper=1.0))
        assert len(api.calls_to("set_gripper_position")) == 1  # unchanged target is not re-sent
    finally:
        robot.disconnect()


def test_rotation_delta_is_applied_in_tool_frame(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    robot.connect()
    try:
        api = fake_sdk.instances[-1]
        robot.get_observation()
        robot.send_action(action(delta_yaw=0.05))
        # Tool z is base -z, so a +yaw about the tool axis turns the base yaw by -0.05.
        assert wait_until(lambda: abs(api.pose[5] + 0.05) < 1e-6)
        assert abs(api.pose[3]) == pytest.approx(math.pi)
        assert api.pose[:3] == pytest.approx([400.0, 0.0, 300.0])
    finally:
        robot.disconnect()


def test_clipping_step_limits_workspace_and_gripper(fake_sdk, tmp_path):
    robot = make_robot(tmp_path, max_translation=0.02, max_rotation=0.1)
    robot.connect()
    try:
        robot.get_observation()
        sent = robot.send_action(action(delta_x=0.3, delta_y=-0.4, delta_z=0.005, gripper=3.0))
        d = [sent["delta_x.pos"], sent["delta_y.pos"], sent["delta_z.pos"]]
        assert d == pytest.approx([0.02, -0.02, 0.005])  # per axis, like the simulator
        assert sent["gripper.pos"] == 1.0
        sent = robot.send_action(action(gripper=-0.5))
        assert sent["gripper.pos"] == 0.0
        # Workspace: z_min 0.05 m. Start at z=0.30; tool +z is base -z; push down repeatedly.
        api = fake_sdk.instances[-1]
        for _ in range(20):
            robot.send_action(action(delta_z=0.02))
        assert wait_until(lambda: abs(api.pose[2] - 50.0) < 1e-6)
        sent = robot.send_action(action(delta_z=0.02))
        assert sent["delta_z.pos"] == pytest.approx(0.0, abs=1e-9)
        assert min(a[0][2] for a, _ in api.calls_to("set_servo_cartesian")) >= 50.0 - 1e-9
        # Rotation: angle of the rotation increment clipped to max_rotation.
        sent = robot.send_action(action(delta_pitch=0.5))
        assert sent["delta_pitch.pos"] == pytest.approx(0.1)
    finally:
        robot.disconnect()


def test_bad_actions_name_the_key(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    robot.connect()
    try:
        robot.get_observation()
        bad = dict(ZERO)
        del bad["delta_yaw.pos"]
        with pytest.raises(ValueError, match="delta_yaw.pos"):
            robot.send_action(bad)
        with pytest.raises(ValueError, match="delta_x.pos.*not finite"):
            robot.send_action(action(delta_x=float("nan")))
        with pytest.raises(ValueError, match="gripper.pos.*not a number"):
            robot.send_action(action(gripper="open"))
    finally:
        robot.disconnect()


def test_absolute_pose_action_is_approached_with_limits(fake_sdk, tmp_path):
    """lerobot-rollout's return-to-initial-position sends observation keys: move there, rate limited."""
    robot = make_robot(tmp_path, max_translation=0.02)
    robot.connect()
    try:
        api = fake_sdk.instances[-1]
        obs = robot.get_observation()
        target = {k: obs[k] for k in obs if k.endswith(".pos")}
        target["ee_x.pos"] += 0.05
        sent = robot.send_action(target)
        # Base +x is tool +x for roll = pi; clipped to 2 cm.
        assert sent["delta_x.pos"] == pytest.approx(0.02)
        for _ in range(3):
            robot.send_action(target)
        assert wait_until(lambda: abs(api.pose[0] - 450.0) < 1e-6)
    finally:
        robot.disconnect()


def test_connect_error_is_named_and_arm_left_stopped(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    FakeXArmAPI.instances.clear()

    original_init = FakeXArmAPI.__init__

    def init_with_failure(self, *a, **k):
        original_init(self, *a, **k)
        self.script("set_mode", 0, 9)  # mode 0 ok, servo mode 1 fails: "state is not ready to move"

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FakeXArmAPI, "__init__", init_with_failure)
        with pytest.raises(XArmSDKError, match=r"set_mode returned code 9 \(state is not ready to move\)"):
            robot.connect()
    api = FakeXArmAPI.instances[-1]
    assert api.names()[-2:] == ["set_state", "disconnect"]
    assert api.calls_to("set_state")[-1][0] == (4,)
    assert not api.connected
    assert not robot.is_connected


def test_unreachable_controller(fake_sdk, tmp_path):
    original_init = FakeXArmAPI.__init__

    def init_unreachable(self, *a, **k):
        original_init(self, *a, **k)
        self.connect_ok = False

    robot = make_robot(tmp_path)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FakeXArmAPI, "__init__", init_unreachable)
        with pytest.raises(XArmError, match="could not connect to the xArm controller at 10.0.0.7"):
            robot.connect()


def test_servo_fault_surfaces_then_disconnect_stops_arm(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    robot.connect()
    api = fake_sdk.instances[-1]
    api.script("set_servo_cartesian", 1)  # the controller flags an error (the fake sets C31)
    assert wait_until(lambda: robot.backend._fault is not None)
    with pytest.raises(XArmSDKError, match=r"set_servo_cartesian returned code 1.*C31: collision"):
        robot.get_observation()
    with pytest.raises(XArmSDKError):
        robot.send_action(dict(ZERO))
    n_servo = len(api.calls_to("set_servo_cartesian"))
    robot.disconnect()
    assert api.calls_to("set_state")[-1][0] == (4,)
    assert api.names()[-1] == "disconnect"
    assert len(api.calls_to("set_servo_cartesian")) == n_servo  # streaming stopped at the fault


def test_disconnect_completes_when_stop_call_raises(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    robot.connect()
    api = fake_sdk.instances[-1]
    api.raise_on["set_state"] = ConnectionError("socket closed")
    with pytest.raises(XArmError, match="disconnect did not complete cleanly"):
        robot.disconnect()
    assert "disconnect" in api.names()  # the socket was closed anyway
    assert not robot.is_connected


def test_lost_connection_is_reported_and_disconnect_still_cleans_up(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    robot.connect()
    api = fake_sdk.instances[-1]
    api.connected = False  # the cable was pulled
    assert wait_until(lambda: robot.backend._fault is not None)
    with pytest.raises(XArmSDKError, match=r"returned code -1 \(xArm is disconnected or not connected\)"):
        robot.get_observation()
    # The stop command cannot reach the arm: disconnect says so instead of pretending, and still closes.
    with pytest.raises(XArmError, match="disconnect did not complete cleanly.*set_state returned code -1"):
        robot.disconnect()
    assert robot.backend._thread is None and robot.backend.api is None
    assert not robot.is_connected


def test_wrist_camera_crop_resize_and_depth_units(fake_sdk, tmp_path, monkeypatch):
    from lerobot.cameras.realsense import RealSenseCameraConfig

    from lerobot_normals.robots.xarm import xarm as xarm_module

    class StubCamera:
        is_connected = False

        def connect(self):
            self.is_connected = True

        def disconnect(self):
            self.is_connected = False

        def async_read(self):
            frame = np.zeros((120, 160, 3), dtype=np.uint8)
            frame[:, :128] = (255, 0, 0)
            frame[:, 128:] = (0, 0, 255)  # the right 20 % (gripper housing) must be cropped away
            return frame

        def read_depth(self):
            depth = np.full((120, 160), 400, dtype=np.uint16)  # RealSense: uint16 millimetres
            depth[:, 128:] = 50
            return depth

    # No pyrealsense2 here: the robot gets a stub camera with the RealSense read API.
    monkeypatch.setattr(
        xarm_module, "make_cameras_from_configs", lambda cfgs: {k: StubCamera() for k in cfgs}
    )
    cam_cfg = RealSenseCameraConfig(serial_number_or_name="1", fps=30, width=160, height=120, use_depth=True)
    robot = make_robot(tmp_path, cameras={"wrist": cam_cfg})
    assert robot.observation_features["wrist"] == (128, 128, 3)
    assert robot.observation_features["wrist_depth"] == (128, 128, 1)
    robot.connect()
    assert robot.cameras["wrist"].is_connected
    try:
        obs = robot.get_observation()
        assert obs["wrist"].shape == (128, 128, 3) and obs["wrist"].dtype == np.uint8
        assert (obs["wrist"][..., 0] == 255).all() and (obs["wrist"][..., 2] == 0).all()
        assert obs["wrist_depth"].shape == (128, 128, 1) and obs["wrist_depth"].dtype == np.float32
        assert np.allclose(obs["wrist_depth"], 0.4)
    finally:
        robot.disconnect()
    assert not robot.cameras["wrist"].is_connected


def test_wrist_camera_info_is_that_of_the_emitted_image(fake_sdk, tmp_path, monkeypatch):
    """A calibrated fisheye, cropped 20 % on the right and resized to 128 x 128, has non-square pixels."""
    from lerobot.cameras.opencv import OpenCVCameraConfig

    from lerobot_normals.normals.cameras import Camera

    K = [[300.0, 0.0, 319.5], [0.0, 300.0, 239.5], [0.0, 0.0, 1.0]]
    D = [0.02, -0.01, 0.001, 0.0]
    cam_cfg = OpenCVCameraConfig(index_or_path=0, fps=30, width=640, height=480)
    robot = make_robot(
        tmp_path,
        cameras={"wrist": cam_cfg},
        wrist_camera_model="opencv_fisheye",
        wrist_intrinsics=K,
        wrist_distortion=D,
    )
    cam = robot.wrist_camera_info
    assert (
        cam.model == "opencv_fisheye" and cam.distortion == tuple(D) and (cam.height, cam.width) == (128, 128)
    )
    # 640 x 480 -> crop (0, 0, 512, 480) -> 128 x 128: sx = 1/4, sy = 128/480; pixel centres keep their place
    sx, sy = 128 / 512, 128 / 480
    assert cam.intrinsics[0][0] == pytest.approx(300 * sx) and cam.intrinsics[1][1] == pytest.approx(300 * sy)
    assert cam.intrinsics[0][2] == pytest.approx(sx * 320 - 0.5) and cam.intrinsics[1][2] == pytest.approx(
        sy * 240 - 0.5
    )
    # the same ray lands on corresponding pixels of the native frame and of the emitted image
    native = Camera("opencv_fisheye", K, D, 480, 640)
    ray = torch.tensor([[0.2, -0.1, 1.0]], dtype=torch.float64)
    (u, v), (u2, v2) = native.project(ray)[0].tolist(), cam.project(ray)[0].tolist()
    assert u2 == pytest.approx(sx * (u + 0.5) - 0.5) and v2 == pytest.approx(sy * (v + 0.5) - 0.5)
    # no calibration, no camera published; a bad calibration is refused when the config is built
    assert make_robot(tmp_path, cameras={"wrist": cam_cfg}).wrist_camera_info is None
    with pytest.raises(ValueError, match="wrist_distortion.*takes 4"):
        make_robot(
            tmp_path, cameras={"wrist": cam_cfg}, wrist_camera_model="opencv_fisheye", wrist_intrinsics=K
        )
    with pytest.raises(ValueError, match="principal point .* outside the 640x480 image"):
        make_robot(
            tmp_path,
            cameras={"wrist": cam_cfg},
            wrist_intrinsics=[[300, 0, 1279.5], [0, 300, 959.5], [0, 0, 1]],
        )


def test_recover_clears_errors_and_resumes(fake_sdk, tmp_path):
    robot = make_robot(tmp_path)
    robot.connect()
    try:
        api = fake_sdk.instances[-1]
        api.script("set_servo_cartesian", 1)
        assert wait_until(lambda: robot.backend._fault is not None)
        n_before = len(api.calls)
        robot.recover()
        names = [
            c[0]
            for c in api.calls[n_before:]
            if c[0] not in ("set_servo_cartesian", "get_position", "get_gripper_position")
        ]
        assert names[:5] == ["clean_error", "clean_warn", "motion_enable", "set_mode", "set_state"]
        assert api.error_code == 0
        robot.get_observation()
        robot.send_action(action(delta_x=0.01))
        assert wait_until(lambda: abs(api.pose[0] - 410.0) < 1e-6)
    finally:
        robot.disconnect()


def test_auto_recover_continues_after_a_fault(fake_sdk, tmp_path):
    robot = make_robot(tmp_path, auto_recover=True)
    robot.connect()
    try:
        api = fake_sdk.instances[-1]
        api.script("set_servo_cartesian", 1)
        assert wait_until(lambda: robot.backend._fault is not None)
        robot.get_observation()  # recovers instead of raising
        assert api.calls_to("clean_error")
        assert robot.backend._fault is None
    finally:
        robot.disconnect()


def test_missing_sdk_gives_install_hint(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "xarm", None)  # makes `import xarm...` raise ImportError
    monkeypatch.setitem(sys.modules, "xarm.wrapper", None)
    robot = make_robot(tmp_path)
    with pytest.raises(XArmSDKNotInstalledError, match=r"pip install 'lerobot_policy_normals\[xarm\]'"):
        robot.connect()


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="robot.ip is required"):
        XArmConfig(backend="sdk")
    with pytest.raises(ValueError, match="robot.backend='ros'"):
        XArmConfig(backend="ros", ip="1.2.3.4")
    with pytest.raises(ValueError, match="workspace_min"):
        XArmConfig(backend="sdk", ip="1.2.3.4", workspace_min=(0.5, 0, 0), workspace_max=(0.4, 1, 1))
    with pytest.raises(ValueError, match="use_depth"):
        XArmConfig(backend="sdk", ip="1.2.3.4", use_depth=True)


def test_lerobot_factory_finds_the_robot_class(tmp_path):
    from lerobot.robots.utils import make_robot_from_config

    robot = make_robot_from_config(XArmConfig(backend="sdk", ip="1.2.3.4", calibration_dir=tmp_path))
    assert type(robot) is XArm
    assert list(robot.action_features) == list(ACTION_KEYS)
    assert all(k.endswith(".pos") for k in robot.action_features)  # lerobot-rollout keeps only .pos/.vel
