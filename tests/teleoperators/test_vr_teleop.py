"""``--teleop.type=vr`` over loopback UDP (127.0.0.1, ephemeral port, bounded loops)."""

from __future__ import annotations

import math
import socket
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

REPO = Path(__file__).resolve().parents[2]
IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)


class Sender:
    """Loopback VR sender: one datagram per call, increasing seq."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)
        self.seq = 0

    def send(self, pos, quat=IDENTITY_Q, clutch=True, trigger=0.0, seq=None, **kw):
        self.seq = self.seq + 1 if seq is None else seq
        self.sock.sendto(encode_message(self.seq, pos, quat, clutch, trigger, **kw), self.addr)

    def close(self):
        self.sock.close()


def wait_for(teleop: VRTeleop, n: int, timeout: float = 2.0) -> None:
    deadline = time.monotonic() + timeout
    r = teleop.receiver
    while r.n_received + r.n_rejected + r.n_dropped < n and time.monotonic() < deadline:
        time.sleep(0.005)
    assert r.n_received + r.n_rejected + r.n_dropped >= n, "loopback packet not received"


@pytest.fixture
def vr(tmp_path):
    teleop = VRTeleop(VRTeleopConfig(host="127.0.0.1", port=0, timeout_s=0.3, robot_id="vr-test", calibration_dir=tmp_path))
    teleop.connect()
    sender = Sender(teleop.port)
    yield teleop, sender
    sender.close()
    teleop.disconnect()


def vec(action, prefix="delta_"):
    return np.array([action[f"{prefix}{k}.pos"] for k in ("x", "y", "z")])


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
    assert [a["delta_roll.pos"], a["delta_pitch.pos"], a["delta_yaw.pos"]] == pytest.approx([0, 0, -yaw], abs=1e-9)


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


def test_watchdog_stops_motion_and_reengages_without_jump(vr):
    teleop, sender = vr
    sender.send([0.0, 1.0, 0.0])
    wait_for(teleop, 1)
    teleop.get_action()
    sender.send([0.0, 1.0, -0.01])
    wait_for(teleop, 2)
    assert teleop.get_action()["delta_x.pos"] == pytest.approx(0.01)
    time.sleep(0.4)  # > timeout_s = 0.3: the sender went silent
    a = teleop.get_action()
    assert teleop.status == "stale" and np.allclose(vec(a), 0.0)
    # The sender comes back with the device moved far away: it is a new engage, not a jump.
    sender.send([0.0, 1.0, -0.5])
    wait_for(teleop, 3)
    assert np.allclose(vec(teleop.get_action()), 0.0) and teleop.status == "engaged"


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
    teleop = VRTeleop(VRTeleopConfig(host="127.0.0.1", port=0, gripper_threshold=0.5, calibration_dir=tmp_path))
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


def test_example_sender_drives_the_teleop(vr):
    """examples/vr_sender.py (synthetic motion) -> the teleop engages and emits bounded motion."""
    teleop, _ = vr
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "examples" / "vr_sender.py"), "--port", str(teleop.port), "--duration", "2.0",
         "--rate", "60", "--radius", "0.1", "--period", "2"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        seen_engaged, moved = False, 0.0
        deadline = time.monotonic() + 5.0
        while proc.poll() is None and time.monotonic() < deadline:
            a = teleop.get_action()
            seen_engaged |= teleop.status == "engaged"
            moved = max(moved, float(np.abs(vec(a)).max()))
            assert np.abs(vec(a)).max() <= 0.02 + 1e-9
            time.sleep(1 / 6)
        _, err = proc.communicate(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "sent" in err
    assert seen_engaged and moved > 1e-3


def test_rpy_delta_roundtrip_sanity():
    R = rpy_to_matrix([0.01, -0.02, 0.03])
    assert matrix_to_rpy(R) == pytest.approx([0.01, -0.02, 0.03])


def test_zmq_transport_loopback_or_clear_error(tmp_path):
    cfg = VRTeleopConfig(transport="zmq", zmq_address="tcp://127.0.0.1:0", calibration_dir=tmp_path)
    try:
        import zmq
    except ImportError:
        teleop = VRTeleop(cfg)
        with pytest.raises(ImportError, match=r"pyzmq.*lerobot_policy_normals\[vr\].*transport=udp"):
            teleop.connect()
        return
    pub = zmq.Context.instance().socket(zmq.PUB)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    teleop = VRTeleop(VRTeleopConfig(transport="zmq", zmq_address=f"tcp://127.0.0.1:{port}", calibration_dir=tmp_path))
    teleop.connect()
    try:
        deadline = time.monotonic() + 3.0
        while teleop.receiver.n_received == 0 and time.monotonic() < deadline:  # slow-joiner: resend
            pub.send(encode_message(1, [0, 1, 0], IDENTITY_Q, False, 0.25))
            time.sleep(0.02)
        assert teleop.get_action()["gripper.pos"] == pytest.approx(0.25)
    finally:
        teleop.disconnect()
        pub.close(linger=0)
