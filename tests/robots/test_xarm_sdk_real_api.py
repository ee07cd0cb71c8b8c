"""The SDK backend against the *real* xarm-python-sdk: signatures, keywords, units, return conventions.

The other SDK tests run the backend on fake_xarm_api.FakeXArmAPI, which is only worth what its
resemblance to ``xarm.wrapper.XArmAPI`` is worth. Here, with no network and no arm:

* every call the backend makes (found in its source, and recorded from a session on the fake) must
  bind to the real method's signature, with each keyword an explicit parameter (the real methods take
  ``**kwargs`` and would swallow a misspelt keyword silently);
* the backend is driven through the real ``XArmAPI`` whose wire layer only is stubbed
  (xarm_wire_stub.py): the SDK's own argument checks, unit conversions, code mapping and return shapes
  run, and the controller commands that come out are checked;
* the fake's return conventions are compared with the real SDK's, call by call, connected and not;
* the real SDK's failure shapes (an unreachable controller raising, a gripper fault returning a bare
  int, an unreadable gripper returning ``(0, None)``, error flags in clear replies) end in clear errors
  with the arm left stopped.
"""

from __future__ import annotations

import ast
import inspect
import math
import socket
import time
from pathlib import Path

import pytest

pytest.importorskip(
    "xarm.wrapper", reason="xarm-python-sdk is part of the dev extra: pip install -e '.[dev]'"
)

from xarm.wrapper import XArmAPI  # noqa: E402

from lerobot_normals.robots.xarm import ACTION_KEYS, XArm, XArmConfig, sdk_backend  # noqa: E402
from lerobot_normals.robots.xarm.errors import XArmError, XArmSDKError  # noqa: E402
from lerobot_normals.robots.xarm.sdk_backend import SDKBackend  # noqa: E402
from tests.robots.fake_xarm_api import FakeXArmAPI, calls_not_matching_the_real_sdk  # noqa: E402
from tests.robots.xarm_wire_stub import WireStub, real_api_factory  # noqa: E402

BACKEND_SOURCE = Path(sdk_backend.__file__)


def make_robot(tmp_path, factory, **overrides) -> XArm:
    kwargs = dict(
        backend="sdk", ip="10.0.0.7", mode_change_wait_s=0.0, servo_hz=200.0, calibration_dir=tmp_path
    )
    kwargs.update(overrides)
    config = XArmConfig(**kwargs)
    return XArm(config, backend=SDKBackend(config, api_factory=factory))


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


def calls_in_backend_source() -> set[str]:
    """Every XArmAPI method sdk_backend.py calls: ``self._call("name", ...)`` and ``self.api.name(...)``."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(BACKEND_SOURCE.read_text())):
        if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
            continue
        func = node.func
        if func.attr == "_call" and node.args and isinstance(node.args[0], ast.Constant):
            names.add(node.args[0].value)
        elif isinstance(func.value, ast.Attribute) and func.value.attr == "api":
            names.add(func.attr)
    return names


def fake_session(tmp_path, monkeypatch) -> FakeXArmAPI:
    """connect (fence on), observe, step with a gripper change, a servo fault, recover, disconnect."""
    FakeXArmAPI.instances.clear()
    monkeypatch.setattr(sdk_backend, "import_xarm_api", lambda: FakeXArmAPI)
    robot = XArm(
        XArmConfig(
            backend="sdk", ip="10.0.0.7", mode_change_wait_s=0.0, servo_hz=200.0, calibration_dir=tmp_path
        )
    )
    robot.connect()
    api = FakeXArmAPI.instances[-1]
    try:
        robot.get_observation()
        robot.send_action(action(delta_x=0.01, gripper=1.0))
        api.script("set_servo_cartesian", 1)  # fault -> the backend halts the arm (set_state(4) directly)
        assert wait_until(lambda: robot.backend._fault is not None)
        robot.recover()
        robot.get_observation()
    finally:
        robot.disconnect()
    return api


def test_every_call_the_backend_makes_binds_to_the_real_signature(tmp_path, monkeypatch):
    api = fake_session(tmp_path, monkeypatch)
    received = {name for name, _, _ in api.received}
    in_source = calls_in_backend_source()
    # The session reaches every call site of the backend, so the binding check below covers them all.
    assert in_source == received, (sorted(in_source - received), sorted(received - in_source))
    assert calls_not_matching_the_real_sdk(api.received) == []
    # The backend reads `connected`, a property of the real class (not a method to call).
    assert isinstance(inspect.getattr_static(XArmAPI, "connected"), property)


def test_binding_check_catches_a_misspelt_keyword_and_an_unknown_method():
    """The check above is only worth something if it rejects what the real SDK would not accept."""
    problems = calls_not_matching_the_real_sdk(
        [
            ("set_servo_cartesian", ([0.0] * 6,), {"is_radians": True}),  # swallowed by **kwargs for real
            ("set_gripper_position", (0.0,), {"wait": False, "speed": 1.0}),
            ("set_state", (), {"state": 0, "mode": 1}),
            ("get_tcp_pose", (), {}),
        ]
    )
    assert len(problems) == 3, problems
    assert "is_radians" in problems[0] and "swallow" in problems[0]
    assert "set_state" in problems[1] and "mode" in problems[1]
    assert "no method get_tcp_pose" in problems[2]


def test_fake_signatures_are_those_of_the_real_sdk():
    for name in FakeXArmAPI.sdk_surface() + ["__init__"]:
        real = getattr(XArmAPI, name, None)
        assert real is not None, f"FakeXArmAPI.{name} does not exist on the real XArmAPI"
        real_params = set(inspect.signature(real).parameters)
        fake_params = set(inspect.signature(getattr(FakeXArmAPI, name)).parameters) - {"kw", "kwargs"}
        assert fake_params <= real_params, (name, fake_params - real_params)


def test_backend_drives_the_real_sdk_to_the_expected_controller_commands(tmp_path):
    stub = WireStub()
    robot = make_robot(tmp_path, real_api_factory(stub))
    robot.connect()
    try:
        # Safety limits, as the controller receives them from the SDK.
        (limits,) = stub.sent("set_xyz_limits")[0]
        assert limits == robot.backend.fence_boundary_mm() and all(isinstance(v, int) for v in limits)
        assert stub.sent("set_collis_sens") == [(3,)]
        assert stub.sent("set_reduced_linespeed") == [(250.0,)]
        assert stub.sent("set_fense_on") == [(1,)] and stub.sent("set_reduced_mode") == [(1,)]
        assert stub.sent("motion_en") == [(8, 1)]  # all joints (8), enabled
        assert stub.sent("gripper_modbus_set_mode") == [(0,)] and stub.sent("gripper_modbus_set_en") == [(1,)]
        assert stub.sent("gripper_modbus_set_posspd") == [(5000.0,)]
        assert stub.sent("set_mode") == [(0,), (1,)]
        assert wait_until(lambda: len(stub.sent("move_servo_cartesian")) >= 1)
        names = [n for n, _, _ in stub.commands]  # streaming starts only in servo mode 1
        assert names.index("move_servo_cartesian") > len(names) - 1 - names[::-1].index("set_mode")
        # Observation: the SDK's mm and radians become metres and radians.
        stub.blocked = True  # hold the measured pose still while the stream keeps its target
        stub.pose = [412.0, -25.0, 180.0, math.pi, 0.1, -0.2]
        stub.gripper_pulses = 425
        obs = robot.get_observation()
        assert [obs[k] for k in ("ee_x.pos", "ee_y.pos", "ee_z.pos")] == pytest.approx([0.412, -0.025, 0.180])
        assert [obs["ee_pitch.pos"], obs["ee_yaw.pos"]] == pytest.approx([0.1, -0.2])
        assert obs["gripper.pos"] == pytest.approx(0.5)
    finally:
        robot.disconnect()
    assert stub.sent("set_state")[-1] == (4,)


def test_a_step_through_the_real_sdk_moves_in_mm_and_radians(tmp_path):
    stub = WireStub()
    robot = make_robot(tmp_path, real_api_factory(stub))
    robot.connect()
    try:
        robot.get_observation()
        robot.send_action(action(delta_y=0.01, delta_yaw=0.05, gripper=1.0))
        # Tool points down (roll pi): tool +y is base -y, tool +yaw is base -yaw. If the backend passed
        # degrees, or is_radian=False, the SDK would convert and these would be off by 57x.
        assert wait_until(lambda: abs(stub.pose[1] + 10.0) < 1e-3 and abs(stub.pose[5] + 0.05) < 1e-6)
        assert stub.pose[0] == pytest.approx(400.0) and stub.pose[2] == pytest.approx(300.0)
        tcp, _, _, tool_coord = stub.sent("move_servo_cartesian")[-1]
        assert len(tcp) == 6 and tool_coord == 0  # base-frame targets
        assert stub.sent("gripper_modbus_set_pos")[-1][0] == 0  # closed = 0 pulses
    finally:
        robot.disconnect()


def _first_calls(api: FakeXArmAPI) -> dict[str, tuple[tuple, dict]]:
    out: dict[str, tuple[tuple, dict]] = {}
    for name, args, kwargs in api.received:
        out.setdefault(name, (args, kwargs))
    return out


def _shape(ret):
    """The return convention of one call: int, (int, <value type>) or [int, ...]."""
    if isinstance(ret, int):
        return "int"
    if isinstance(ret, tuple):
        return ("tuple", len(ret), type(ret[0]).__name__, type(ret[1]).__name__)
    if isinstance(ret, list):
        return ("list", type(ret[0]).__name__)
    return type(ret).__name__


def test_fake_return_conventions_are_those_of_the_real_sdk(tmp_path, monkeypatch):
    calls = _first_calls(fake_session(tmp_path, monkeypatch))
    del calls["connect"], calls["disconnect"]  # the transport, replaced by the stub on the real side
    for connected in (True, False):
        stub = WireStub()
        real = real_api_factory(stub)("10.0.0.7", is_radian=True, do_not_open=True)
        fake = FakeXArmAPI("10.0.0.7", is_radian=True, do_not_open=True)
        if connected:
            real.connect()
            fake.connect()
            real.set_mode(1)  # so that a servo target is accepted by both
            fake.set_mode(1)
        for name, (args, kwargs) in calls.items():
            got_real, got_fake = getattr(real, name)(*args, **kwargs), getattr(fake, name)(*args, **kwargs)
            assert _shape(got_fake) == _shape(got_real), (name, connected, got_fake, got_real)
            if not connected:  # the SDK's own "not connected" answers
                assert got_real in (-1, (-1, "xArm is not connect")), (name, got_real)
                assert got_fake == got_real, (name, got_fake, got_real)


@pytest.mark.parametrize("flags_before_clear", [False, True], ids=["reply_after_clear", "reply_before_clear"])
def test_stale_error_and_warning_are_cleared_on_connect(tmp_path, flags_before_clear):
    """An error left from the last session flags every raw reply with 1; connect must still clear it."""
    stub = WireStub()
    stub.error_code, stub.warn_code = 31, 11  # a collision stop and a full command buffer
    stub.flags_before_clear = flags_before_clear
    robot = make_robot(tmp_path, real_api_factory(stub))
    robot.connect()
    try:
        assert stub.error_code == 0 and stub.warn_code == 0
        assert wait_until(lambda: len(stub.sent("move_servo_cartesian")) >= 3)
    finally:
        robot.disconnect()


def test_an_error_that_does_not_clear_is_named_and_the_arm_is_left_stopped(tmp_path):
    stub = WireStub()
    stub.error_code, stub.sticky_error = 1, True  # the emergency stop button is still pressed
    robot = make_robot(tmp_path, real_api_factory(stub))
    with pytest.raises(XArmSDKError, match=r"clean_error returned code 1 .*C1: emergency stop button pushed"):
        robot.connect()
    assert stub.sent("set_state")[-1] == (4,)
    assert stub.sent("move_servo_cartesian") == [] and not robot.is_connected


def test_gripper_fault_from_the_real_sdk_is_named_and_halts_the_arm(tmp_path):
    """The real get_gripper_position returns a bare int 102 (not a tuple) when the gripper has an error."""
    stub = WireStub()
    robot = make_robot(tmp_path, real_api_factory(stub))
    robot.connect()
    try:
        assert wait_until(lambda: len(stub.sent("move_servo_cartesian")) >= 3)
        stub.gripper_error = 5
        with pytest.raises(
            XArmSDKError, match=r"get_gripper_position returned code 102 \(end effector has error\)"
        ):
            robot.get_observation()
        n_servo = len(stub.sent("move_servo_cartesian"))
        assert stub.sent("set_state")[-1] == (4,) and stub.state == 4
        time.sleep(0.05)  # 10 servo periods: nothing is streamed any more
        assert len(stub.sent("move_servo_cartesian")) == n_servo
        with pytest.raises(XArmSDKError, match="code 102"):
            robot.send_action(action(delta_x=0.01))  # the fault sticks until recover()
    finally:
        robot.disconnect()


def test_unreadable_gripper_from_the_real_sdk_is_not_reported_as_open(tmp_path):
    """``(0, None)`` from the real SDK (gripper error register unreadable) must not become gripper 0.0."""
    stub = WireStub()
    robot = make_robot(tmp_path, real_api_factory(stub))
    robot.connect()
    try:
        original = stub._answer

        def errcode_times_out(name, args):
            return [3] if name == "gripper_modbus_get_errcode" else original(name, args)

        stub._answer = errcode_times_out
        assert robot.backend.api.get_gripper_position() == (0, None)  # what the SDK really returns
        with pytest.raises(
            XArmError, match=r"get_gripper_position returned code 0 with no position \(None\)"
        ):
            robot.get_observation()
        assert stub.sent("set_state")[-1] == (4,)
    finally:
        robot.disconnect()


def test_unreachable_controller_with_the_real_sdk_names_the_address(tmp_path):
    """The real ``connect`` raises ``Exception('connect socket failed')``; we say which controller."""
    probe = socket.socket()
    probe.settimeout(0.5)
    try:
        if probe.connect_ex(("127.0.0.1", 502)) == 0:
            pytest.skip("something listens on 127.0.0.1:502 (the xArm control port) on this machine")
    finally:
        probe.close()
    robot = make_robot(tmp_path, XArmAPI, ip="127.0.0.1")
    with pytest.raises(
        XArmError, match=r"could not connect to the xArm controller at 127\.0\.0\.1: connect socket failed"
    ):
        robot.connect()
    assert not robot.is_connected and robot.backend.api is None
