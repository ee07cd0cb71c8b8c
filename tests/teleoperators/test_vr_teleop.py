"""``--teleop.type=vr`` over loopback UDP (127.0.0.1, ephemeral port, bounded loops).

The teleop runs on a fake clock (vr_helpers.FakeClock): the watchdog, tracking loss and sender restarts
are checked to the millisecond without sleeping, and no test can flake on a slow machine because a
real timeout fired. Contract checked here: zero motion within 200 ms of the stream's loss at the default
``timeout_s``, never before ``timeout_s``; ``valid: false`` gives zero motion; a restarted sender is
accepted after ``restart_after_s``; packets of other devices are ignored and keep no watchdog alive.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lerobot_normals.geometry.pose import matrix_to_rpy, rpy_to_matrix
from lerobot_normals.robots.xarm import ACTION_KEYS
from lerobot_normals.robots.xarm import live_robots as registry
from lerobot_normals.teleoperators import VRTeleop, VRTeleopConfig
from lerobot_normals.teleoperators.vr.config_vr import axis_map_matrix
from lerobot_normals.teleoperators.vr.protocol import encode_message, parse_message
from tests.teleoperators.vr_helpers import FakeClock, Sender, vec, wait_for

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture
def vr(tmp_path, clock):
    """A teleop on a fake clock: time moves only when a test says so, so no watchdog fires by accident."""
    teleop = VRTeleop(
        VRTeleopConfig(host="127.0.0.1", port=0, robot_id="vr-test", calibration_dir=tmp_path), clock=clock
    )
    teleop.connect()
    sender = Sender(teleop.port)
    yield teleop, sender
    sender.close()
    teleop.disconnect()


def test_idle_and_released_clutch_give_zero_motion(vr):
    teleop, sender = vr
    a = teleop.get_action()
    assert list(a) == list(ACTION_KEYS) and all(v == 0.0 for v in a.values()) and teleop.status == "idle"
    sender.send([0.0, 1.0, 0.0], clutch=False, trigger=0.8)
    wait_for(teleop, 1)
    a = teleop.get_action()
    assert teleop.status == "released"
    assert np.allclose(vec(a), 0.0)
    assert a["gripper.pos"] == pytest.approx(0.8)  # trigger -> gripper even with the clutch released


def test_clutch_motion_is_relative_to_engage_and_remapped(vr):
    teleop, sender = vr
    sender.send([0.3, 1.0, -0.2])  # engage here: the absolute position does not matter
    wait_for(teleop, 1)
    assert np.allclose(vec(teleop.get_action()), 0.0) and teleop.status == "engaged"
    # SteamVR -z (forward) -> robot +x; with the assumed tool-down orientation tool x = base x.
    sender.send([0.3, 1.0, -0.21])
    wait_for(teleop, 2)
    a = teleop.get_action()
    assert vec(a) == pytest.approx([0.01, 0.0, 0.0], abs=1e-9)
    # Reached: the same packet again gives no further motion (absolute tracking, no drift).
    assert vec(teleop.get_action()) == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    # VR +y (up) -> base +z -> tool -z (the tool points down); VR +x (right) -> base -y -> tool +y.
    sender.send([0.31, 1.01, -0.21])
    wait_for(teleop, 3)
    assert vec(teleop.get_action()) == pytest.approx([0.0, 0.01, -0.01], abs=1e-9)


def test_step_clipping_then_catch_up(vr):
    teleop, sender = vr
    sender.send([0.0, 1.0, 0.0])
    wait_for(teleop, 1)
    teleop.get_action()
    sender.send([0.0, 1.0, -0.05])  # 5 cm forward in one packet
    wait_for(teleop, 2)
    steps = [teleop.get_action()["delta_x.pos"] for _ in range(4)]
    assert steps == pytest.approx([0.02, 0.02, 0.01, 0.0], abs=1e-9)


def test_rotation_maps_into_tool_frame(vr):
    teleop, sender = vr
    sender.send([0.0, 1.0, 0.0])
    wait_for(teleop, 1)
    teleop.get_action()
    yaw = 0.05  # about VR +y (up) -> about base +z -> about tool -z (tool points down)
    sender.send([0.0, 1.0, 0.0], quat=(0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)))
    wait_for(teleop, 2)
    a = teleop.get_action()
    assert [a["delta_roll.pos"], a["delta_pitch.pos"], a["delta_yaw.pos"]] == pytest.approx(
        [0, 0, -yaw], abs=1e-9
    )


def test_uses_the_robot_tool_orientation(vr):
    """With a connected robot the delta is expressed in that robot's actual tool frame."""
    teleop, sender = vr

    class StubRobot:
        id = "vr-test"
        is_connected = True
        pose = (np.array([0.4, 0.0, 0.3]), rpy_to_matrix([math.pi, 0.0, math.pi / 2]))  # tool yawed 90 deg

        def reference_pose(self):
            return self.pose

    stub = StubRobot()
    registry.register(stub)
    try:
        sender.send([0.0, 1.0, 0.0])
        wait_for(teleop, 1)
        teleop.get_action()
        sender.send([0.0, 1.0, -0.01])  # base +x
        wait_for(teleop, 2)
        a = teleop.get_action()
        R = stub.pose[1]
        assert R @ vec(a) == pytest.approx([0.01, 0.0, 0.0], abs=1e-9)  # base +x, seen in the tool frame
        assert vec(a) == pytest.approx(R.T @ np.array([0.01, 0.0, 0.0]), abs=1e-9)
    finally:
        registry.unregister(stub)


def test_watchdog_fires_just_after_timeout_and_not_before(vr, clock):
    teleop, sender = vr
    timeout = teleop.config.timeout_s
    sender.send([0.0, 1.0, 0.0])
    wait_for(teleop, 1)
    teleop.get_action()
    sender.send([0.0, 1.0, -0.10])  # 10 cm forward: five clipped 2 cm steps to go
    wait_for(teleop, 2)
    clock.advance(timeout - 1e-3)  # not early: 1 ms before the timeout the arm still follows
    assert teleop.get_action()["delta_x.pos"] == pytest.approx(0.02) and teleop.status == "engaged"
    clock.advance(2e-3)  # 1 ms after it: zero motion, disengaged
    a = teleop.get_action()
    assert teleop.status == "stale" and np.allclose(vec(a), 0.0)
    clock.advance(10.0)
    assert np.allclose(vec(teleop.get_action()), 0.0) and teleop.status == "stale"
    # The sender comes back with the device moved far away: it is a new engage, not a jump.
    sender.send([0.0, 1.0, -0.5])
    wait_for(teleop, 3)
    assert np.allclose(vec(teleop.get_action()), 0.0) and teleop.status == "engaged"
    sender.send([0.0, 1.0, -0.51])
    wait_for(teleop, 4)
    assert teleop.get_action()["delta_x.pos"] == pytest.approx(0.01)


def test_zero_motion_within_200_ms_of_stream_loss_at_the_default_timeout(vr, clock):
    """A 90 Hz stream, the device 1 m ahead of the arm at the end, then silence; polled every 5 ms."""
    teleop, sender = vr
    assert teleop.config.timeout_s == VRTeleopConfig().timeout_s  # the fixture keeps the default
    for k in range(10):
        sender.send([0.0, 1.0, -0.02 * k if k < 9 else -1.0])  # 1 m to go: 50 clipped steps
        wait_for(teleop, k + 1)
        teleop.get_action()
        clock.advance(1 / 90)
    clock.advance(-1 / 90)  # now = arrival of the last packet: the stream is lost from here on
    status = {}
    for ms in range(0, 301, 5):
        a = teleop.get_action()
        status[ms] = (teleop.status, float(np.abs(vec(a)).max()))
        clock.advance(0.005)
    moving = [ms for ms, (st, d) in status.items() if st == "engaged" and d > 0]
    stopped = [ms for ms, (st, d) in status.items() if st == "stale"]
    assert moving == list(range(0, max(moving) + 1, 5))  # following the device until the watchdog fires
    assert min(stopped) >= 1000 * teleop.config.timeout_s - 5  # not before timeout_s
    assert min(stopped) <= 200, status  # the goal: zero motion within 200 ms of the loss
    assert stopped == list(range(min(stopped), 301, 5))  # and it stays stopped
    assert all(d == 0.0 for st, d in status.values() if st == "stale")


def test_tracking_lost_gives_zero_motion_and_reengages_without_jump(vr):
    teleop, sender = vr
    sender.send([0.0, 1.0, 0.0])
    wait_for(teleop, 1)
    teleop.get_action()
    sender.send([0.0, 1.0, -0.01])
    wait_for(teleop, 2)
    assert teleop.get_action()["delta_x.pos"] == pytest.approx(0.01)
    # Tracking lost: the pose in the packet is garbage (far away) and must not move the arm.
    sender.send([0.5, 0.2, -0.9], valid=False, trigger=0.7)
    wait_for(teleop, 3)
    a = teleop.get_action()
    assert teleop.status == "invalid" and np.allclose(vec(a), 0.0)
    assert a["delta_yaw.pos"] == 0.0 and a["gripper.pos"] == pytest.approx(0.7)  # the trigger still counts
    # Tracking back, elsewhere: a new engage there, no jump to the old reference.
    sender.send([0.2, 1.1, -0.3])
    wait_for(teleop, 4)
    assert np.allclose(vec(teleop.get_action()), 0.0) and teleop.status == "engaged"
    sender.send([0.2, 1.1, -0.31])
    wait_for(teleop, 5)
    assert teleop.get_action()["delta_x.pos"] == pytest.approx(0.01)


def test_restarted_sender_is_accepted_after_restart_after_s(vr, clock):
    teleop, sender = vr
    restart = teleop.receiver.restart_after_s
    assert restart == pytest.approx(max(1.0, 4 * teleop.config.timeout_s))
    sender.send([0.0, 1.0, 0.0], seq=500)
    wait_for(teleop, 1)
    teleop.get_action()
    # The sender restarts: seq begins again. Within restart_after_s it looks reordered and is dropped...
    clock.advance(restart - 1e-3)
    sender.send([0.0, 1.0, -0.3], seq=1)
    wait_for(teleop, 2)
    assert teleop.receiver.n_dropped == 1 and teleop.receiver.latest()[0].seq == 500
    assert np.allclose(vec(teleop.get_action()), 0.0) and teleop.status == "stale"  # meanwhile: no motion
    # ...from restart_after_s on, it is taken as a restart and followed, engaging afresh.
    clock.advance(2e-3)
    sender.send([0.0, 1.0, -0.3], seq=2)
    wait_for(teleop, 3)
    assert teleop.receiver.latest()[0].seq == 2 and teleop.receiver.n_dropped == 1
    assert np.allclose(vec(teleop.get_action()), 0.0) and teleop.status == "engaged"
    sender.send([0.0, 1.0, -0.31], seq=3)
    wait_for(teleop, 4)
    assert teleop.get_action()["delta_x.pos"] == pytest.approx(0.01)


def test_only_the_configured_device_is_followed(vr, clock):
    teleop, sender = vr
    assert teleop.config.device == "right"
    sender.send([0.0, 1.0, 0.0], device="left")
    sender.send([0.0, 1.0, -0.05], device="left")
    sender.sock.sendto(b"sync", sender.addr)  # rejected, so counted: the left packets were read before it
    wait_for(teleop, 1)
    assert teleop.receiver.n_received == 0 and teleop.receiver.n_rejected == 1
    assert np.allclose(vec(teleop.get_action()), 0.0) and teleop.status == "idle"
    sender.send([0.0, 1.0, 0.0])  # right engages
    wait_for(teleop, 2)
    teleop.get_action()
    sender.send([0.0, 1.0, -0.10])
    wait_for(teleop, 3)
    # right goes silent while left keeps streaming: left must not keep right's watchdog alive
    for k in range(20):  # 20 left packets spread over timeout_s + 50 ms
        clock.advance((teleop.config.timeout_s + 0.05) / 20)
        sender.send([0.0, 1.0, -0.01 * k], device="left")
    sender.sock.sendto(b"sync", sender.addr)
    wait_for(teleop, 4)
    assert teleop.receiver.n_received == 2
    a = teleop.get_action()
    assert teleop.status == "stale" and np.allclose(vec(a), 0.0)


def test_newest_packet_wins_and_bad_packets_are_ignored(vr):
    teleop, sender = vr
    sender.send([0.0, 1.0, 0.0], seq=10)
    wait_for(teleop, 1)
    teleop.get_action()
    sender.send([0.0, 1.0, -0.01], seq=12)
    sender.send([0.0, 1.0, -0.015], seq=11)  # reordered, older: dropped
    sender.sock.sendto(b"not json", sender.addr)
    sender.sock.sendto(b'{"pos": [1, 2], "quat": [0, 0, 0, 1]}', sender.addr)
    wait_for(teleop, 5)
    assert teleop.receiver.n_rejected == 2 and teleop.receiver.n_dropped == 1
    assert teleop.get_action()["delta_x.pos"] == pytest.approx(0.01)
    msg, _ = teleop.receiver.latest()
    assert msg.seq == 12


def test_binary_gripper_threshold(tmp_path):
    teleop = VRTeleop(
        VRTeleopConfig(host="127.0.0.1", port=0, gripper_threshold=0.5, calibration_dir=tmp_path),
        clock=FakeClock(),
    )
    teleop.connect()
    sender = Sender(teleop.port)
    try:
        sender.send([0, 1, 0], clutch=False, trigger=0.6)
        wait_for(teleop, 1)
        assert teleop.get_action()["gripper.pos"] == 1.0
        sender.send([0, 1, 0], clutch=False, trigger=0.4)
        wait_for(teleop, 2)
        assert teleop.get_action()["gripper.pos"] == 0.0
    finally:
        sender.close()
        teleop.disconnect()


def test_packet_validation_names_the_field():
    with pytest.raises(ValueError, match="'quat'"):
        parse_message(b'{"pos": [0, 0, 0], "quat": [0, 0, 1]}')
    with pytest.raises(ValueError, match="'trigger'"):
        parse_message(b'{"pos": [0, 0, 0], "quat": [0, 0, 0, 1], "trigger": "full"}')
    with pytest.raises(ValueError, match="'pos'.*non-finite"):
        parse_message(b'{"pos": [0, NaN, 0], "quat": [0, 0, 0, 1]}')
    msg = parse_message(encode_message(3, [1, 2, 3], [0, 0, 0, 2], True, 1.5))
    assert msg.seq == 3 and msg.trigger == 1.0 and np.allclose(msg.quat, [0, 0, 0, 1])


def test_axis_map_validation():
    assert np.allclose(axis_map_matrix(("-z", "-x", "y")) @ [0, 0, -1], [1, 0, 0])
    with pytest.raises(ValueError, match="exactly once"):
        VRTeleopConfig(axis_map=("x", "x", "z"))
    with pytest.raises(ValueError, match="mirror"):
        VRTeleopConfig(axis_map=("x", "y", "-z"))
    with pytest.raises(ValueError, match="teleop.transport"):
        VRTeleopConfig(transport="bluetooth")


def test_example_sender_drives_the_teleop(tmp_path):
    """examples/vr_sender.py (synthetic motion) -> the teleop engages and emits bounded motion.

    Real time (a subprocess): the clutch is held from 0.1 s, so 0.8 s of sending is enough; the teleop
    keeps the real clock and is polled at 30 Hz.
    """
    teleop = VRTeleop(VRTeleopConfig(host="127.0.0.1", port=0, timeout_s=0.3, calibration_dir=tmp_path))
    teleop.connect()
    args = [
        "--duration",
        "0.8",
        "--clutch-after",
        "0.1",
        "--rate",
        "60",
        "--radius",
        "0.1",
        "--period",
        "0.8",
    ]
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "examples" / "vr_sender.py"), "--port", str(teleop.port), *args],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        seen_engaged, moved = False, 0.0
        deadline = time.monotonic() + 10.0
        while proc.poll() is None and time.monotonic() < deadline:
            a = teleop.get_action()
            seen_engaged |= teleop.status == "engaged"
            moved = max(moved, float(np.abs(vec(a)).max()))
            assert np.abs(vec(a)).max() <= 0.02 + 1e-9
            time.sleep(1 / 30)
        _, err = proc.communicate(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
        teleop.disconnect()
    assert proc.returncode == 0, err
    assert "sent" in err
    assert seen_engaged and moved > 1e-3


def test_rpy_delta_roundtrip_sanity():
    R = rpy_to_matrix([0.01, -0.02, 0.03])
    assert matrix_to_rpy(R) == pytest.approx([0.01, -0.02, 0.03])
