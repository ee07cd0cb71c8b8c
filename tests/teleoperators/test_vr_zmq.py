"""``--teleop.type=vr --teleop.transport=zmq`` over loopback (127.0.0.1 only, bounded loops).

The ZMQ receiver is what a VR PC publishing with pyzmq talks to: a SUB socket connected to the PUB,
newest message kept (``CONFLATE`` when there is no topic), an optional topic either as its own frame or
as a prefix of a single frame. Checked here as UDP is in test_vr_teleop.py: clutch motion, topic
filtering, malformed packets, the watchdog (fake clock), pyzmq missing, and examples/vr_sender.py's
``--transport zmq`` path. ZMQ's slow-joiner rule (a SUB misses what is published before its
subscription arrives) is handled by resending until the first message is seen, within a bound.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

zmq = pytest.importorskip("zmq", reason="pyzmq is part of the dev extra: pip install -e '.[dev]'")

from lerobot_normals.teleoperators import VRTeleop, VRTeleopConfig  # noqa: E402
from lerobot_normals.teleoperators.vr.protocol import encode_message  # noqa: E402
from tests.teleoperators.vr_helpers import IDENTITY_Q, FakeClock, handled, vec  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


class Publisher:
    """The VR PC's side: a PUB bound to a free loopback port."""

    def __init__(self, topic: bytes = b"", multipart: bool = True):
        self.sock = zmq.Context.instance().socket(zmq.PUB)
        self.port = self.sock.bind_to_random_port("tcp://127.0.0.1")
        self.topic, self.multipart = topic, multipart
        self.seq = 0

    @property
    def address(self) -> str:
        return f"tcp://127.0.0.1:{self.port}"

    def send_raw(self, payload: bytes, topic: bytes | None = None) -> None:
        topic = self.topic if topic is None else topic
        if not topic:
            self.sock.send(payload)
        elif self.multipart:
            self.sock.send_multipart([topic, payload])
        else:
            self.sock.send(topic + b" " + payload)

    def send(self, pos, clutch=True, trigger=0.0, **kw) -> None:
        self.seq += 1
        self.send_raw(encode_message(self.seq, pos, IDENTITY_Q, clutch, trigger, **kw))

    def close(self) -> None:
        self.sock.close(linger=0)


def join(teleop: VRTeleop, pub: Publisher, timeout: float = 5.0) -> None:
    """Resend a released-clutch packet until the SUB has it (slow joiner), bounded in time."""
    deadline = time.monotonic() + timeout
    while teleop.receiver.n_received == 0 and time.monotonic() < deadline:
        pub.send([0.0, 1.0, 0.0], clutch=False)
        time.sleep(0.01)
    assert teleop.receiver.n_received > 0, f"no ZMQ message from {pub.address} within {timeout} s"


def wait_handled(teleop: VRTeleop, n: int, timeout: float = 2.0) -> None:
    deadline = time.monotonic() + timeout
    while handled(teleop) < n and time.monotonic() < deadline:
        time.sleep(0.002)
    assert handled(teleop) >= n, "ZMQ message not received"


def make_teleop(tmp_path, pub: Publisher, clock=None, **overrides) -> VRTeleop:
    cfg = VRTeleopConfig(transport="zmq", zmq_address=pub.address, calibration_dir=tmp_path, **overrides)
    teleop = VRTeleop(cfg, clock=clock if clock is not None else FakeClock())
    teleop.connect()
    return teleop


@pytest.fixture
def pub():
    publisher = Publisher()
    yield publisher
    publisher.close()


def test_zmq_clutch_motion_and_gripper(tmp_path, pub):
    teleop = make_teleop(tmp_path, pub)
    try:
        join(teleop, pub)
        n = handled(teleop)
        pub.send([0.0, 1.0, 0.0], trigger=0.25)  # engage
        wait_handled(teleop, n + 1)
        a = teleop.get_action()
        assert (
            teleop.status == "engaged"
            and np.allclose(vec(a), 0.0)
            and a["gripper.pos"] == pytest.approx(0.25)
        )
        pub.send([0.0, 1.0, -0.01], trigger=0.25)  # 1 cm forward (SteamVR -z) -> tool +x
        wait_handled(teleop, n + 2)
        assert vec(teleop.get_action()) == pytest.approx([0.01, 0.0, 0.0], abs=1e-9)
    finally:
        teleop.disconnect()


def test_zmq_keeps_only_the_newest_message(tmp_path, pub):
    """Topic-less subscribers use CONFLATE: a burst leaves only its last message, nothing queues up."""
    teleop = make_teleop(tmp_path, pub)
    try:
        join(teleop, pub)
        for k in range(50):
            pub.send([0.0, 1.0, 0.0], clutch=False, trigger=k / 49)
        deadline = time.monotonic() + 2.0
        while teleop.receiver.latest()[0].trigger != 1.0 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert teleop.receiver.latest()[0].trigger == 1.0
        assert teleop.receiver.sock.getsockopt(zmq.CONFLATE) == 1
    finally:
        teleop.disconnect()


@pytest.mark.parametrize("multipart", [True, False], ids=["topic_frame", "topic_prefix"])
def test_zmq_topic_filters_and_is_stripped(tmp_path, multipart):
    pub = Publisher(topic=b"vr", multipart=multipart)
    teleop = make_teleop(tmp_path, pub, zmq_topic="vr")
    try:
        join(teleop, pub)
        n_before = teleop.receiver.n_received
        pub.send_raw(encode_message(900, [0, 1, 0], IDENTITY_Q, False, 0.9), topic=b"other")  # not subscribed
        pub.send([0.0, 1.0, 0.0], clutch=False, trigger=0.5)  # our topic, after the other one
        deadline = time.monotonic() + 2.0
        while teleop.receiver.n_received == n_before and time.monotonic() < deadline:
            time.sleep(0.005)
        msg = teleop.receiver.latest()[0]
        assert msg.trigger == 0.5 and msg.seq == pub.seq  # the other topic never arrived
        assert teleop.receiver.n_rejected == 0  # the topic was stripped before parsing, in both framings
    finally:
        teleop.disconnect()
        pub.close()


def test_zmq_malformed_messages_are_counted_and_ignored(tmp_path, pub):
    teleop = make_teleop(tmp_path, pub)
    try:
        join(teleop, pub)
        n = handled(teleop)
        pub.send_raw(b"not json")
        wait_handled(teleop, n + 1)
        pub.send_raw(b'{"pos": [1, 2], "quat": [0, 0, 0, 1]}')
        wait_handled(teleop, n + 2)
        assert teleop.receiver.n_rejected == 2
        assert teleop.status != "engaged" and np.allclose(vec(teleop.get_action()), 0.0)
    finally:
        teleop.disconnect()


def test_zmq_watchdog_on_a_fake_clock(tmp_path, pub):
    clock = FakeClock()
    teleop = make_teleop(tmp_path, pub, clock=clock)
    try:
        join(teleop, pub)
        n = handled(teleop)
        pub.send([0.0, 1.0, 0.0])
        wait_handled(teleop, n + 1)
        teleop.get_action()
        pub.send([0.0, 1.0, -0.10])
        wait_handled(teleop, n + 2)
        clock.advance(teleop.config.timeout_s - 1e-3)
        assert teleop.get_action()["delta_x.pos"] == pytest.approx(0.02)
        clock.advance(2e-3)
        assert np.allclose(vec(teleop.get_action()), 0.0) and teleop.status == "stale"
    finally:
        teleop.disconnect()


def test_missing_pyzmq_names_the_extra_and_the_udp_alternative(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "zmq", None)  # makes `import zmq` raise ImportError
    teleop = VRTeleop(
        VRTeleopConfig(transport="zmq", zmq_address="tcp://127.0.0.1:1", calibration_dir=tmp_path)
    )
    with pytest.raises(ImportError, match=r"pyzmq.*lerobot_policy_normals\[vr\].*transport=udp"):
        teleop.connect()
    assert not teleop.is_connected


def _free_loopback_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_example_sender_over_zmq_drives_the_teleop(tmp_path):
    """examples/vr_sender.py --transport zmq (PUB bound on loopback) -> the teleop engages and moves."""
    port = _free_loopback_port()
    cfg = VRTeleopConfig(
        transport="zmq", zmq_address=f"tcp://127.0.0.1:{port}", timeout_s=0.3, calibration_dir=tmp_path
    )
    teleop = VRTeleop(cfg)  # real clock: the sender is a real-time subprocess
    teleop.connect()
    args = [
        "--duration",
        "1.0",
        "--clutch-after",
        "0.2",
        "--rate",
        "60",
        "--radius",
        "0.1",
        "--period",
        "0.8",
    ]
    proc = subprocess.Popen(
        [
            sys.executable,
            str(REPO / "examples" / "vr_sender.py"),
            "--transport",
            "zmq",
            "--bind",
            f"tcp://127.0.0.1:{port}",
            *args,
        ],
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
    assert teleop.receiver is None and "sent" in err
    assert seen_engaged and moved > 1e-3
