"""Wire format of the VR teleoperator and the background receivers (UDP, optional ZMQ).

One message = one UTF-8 JSON object (one UDP datagram, or one ZMQ frame after an optional topic frame):

    {"seq": 42,                     # int, increasing per sender (newest wins; a restart is accepted)
     "t": 1718000000.25,            # float, sender clock in seconds (informational)
     "device": "right",             # which controller/tracker this pose belongs to
     "pos": [x, y, z],              # metres, in the VR tracking frame (SteamVR: y up, -z forward)
     "quat": [qx, qy, qz, qw],      # orientation of the device in the same frame
     "clutch": true,                # engage button held: the arm follows motion relative to the engage pose
     "trigger": 0.7,                # 0..1 analog trigger -> gripper (0 open .. 1 closed)
     "valid": true}                 # optional, false when tracking is lost

Plain JSON, not pickle: a network peer must never be able to run code in the robot process.

Arrival times are read from an injectable ``clock`` (``time.monotonic`` by default), the one the
teleop's watchdog compares them with; tests pass a fake clock to check the watchdog to the
millisecond without sleeping.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)

MAX_PACKET_BYTES = 4096


@dataclass
class VRMessage:
    seq: int
    t: float
    device: str
    pos: np.ndarray
    quat: np.ndarray
    clutch: bool
    trigger: float
    valid: bool


def _number_list(obj: dict, key: str, n: int) -> np.ndarray:
    value = obj.get(key)
    if not isinstance(value, list) or len(value) != n:
        raise ValueError(f"VR packet field {key!r} must be a list of {n} numbers, got {value!r}")
    try:
        arr = np.asarray([float(v) for v in value])
    except (TypeError, ValueError) as err:
        raise ValueError(f"VR packet field {key!r} must be a list of {n} numbers, got {value!r}") from err
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"VR packet field {key!r} has non-finite values: {value!r}")
    return arr


def parse_message(data: bytes | str) -> VRMessage:
    """Decode and validate one packet; raises ValueError naming the bad field."""
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"VR packet is not JSON: {err}") from err
    if not isinstance(obj, dict):
        raise ValueError(f"VR packet must be a JSON object, got {type(obj).__name__}")
    pos = _number_list(obj, "pos", 3)
    quat = _number_list(obj, "quat", 4)
    if np.linalg.norm(quat) < 1e-6:
        raise ValueError(f"VR packet field 'quat' has zero norm: {quat.tolist()}")
    trigger = obj.get("trigger", 0.0)
    if isinstance(trigger, bool) or not isinstance(trigger, int | float) or not math.isfinite(trigger):
        raise ValueError(f"VR packet field 'trigger' must be a number in [0, 1], got {trigger!r}")
    seq = obj.get("seq", 0)
    if isinstance(seq, bool) or not isinstance(seq, int):
        raise ValueError(f"VR packet field 'seq' must be an integer, got {seq!r}")
    return VRMessage(
        seq=seq,
        t=float(obj.get("t", 0.0)),
        device=str(obj.get("device", "right")),
        pos=pos,
        quat=quat / np.linalg.norm(quat),
        clutch=bool(obj.get("clutch", False)),
        trigger=float(np.clip(trigger, 0.0, 1.0)),
        valid=bool(obj.get("valid", True)),
    )


def encode_message(
    seq: int,
    pos,
    quat,
    clutch: bool,
    trigger: float,
    device: str = "right",
    t: float | None = None,
    valid: bool = True,
) -> bytes:
    """The sender side of :func:`parse_message`, for the tests and Python senders.

    examples/vr_sender.py writes the same packet itself (the VR machine need not have LeRobot); a
    test drives the teleop with that script, so the two cannot drift apart unnoticed.
    """
    return json.dumps(
        {
            "seq": int(seq),
            "t": time.time() if t is None else float(t),
            "device": device,
            "pos": [float(v) for v in pos],
            "quat": [float(v) for v in quat],
            "clutch": bool(clutch),
            "trigger": float(trigger),
            "valid": bool(valid),
        }
    ).encode()


class _Receiver:
    """Background thread keeping the newest valid message for one device.

    A message older than the newest (``seq`` not above it) is dropped as reordered, unless the newest
    arrived ``restart_after_s`` or more ago: then the sender is taken to have restarted (its ``seq``
    begins again) and the message is accepted.
    """

    def __init__(self, device: str, restart_after_s: float, clock: Callable[[], float] = time.monotonic):
        self.device = device
        self.restart_after_s = restart_after_s
        self.clock = clock
        self._lock = threading.Lock()
        self._latest: VRMessage | None = None
        self._latest_recv_t = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.n_received = 0  # accepted (newest) messages
        self.n_rejected = 0  # malformed packets
        self.n_dropped = 0  # valid but older than the newest (reordered datagrams)

    def _accept(self, data: bytes) -> None:
        try:
            msg = parse_message(data)
        except ValueError as err:
            self.n_rejected += 1
            if self.n_rejected in (1, 10, 100) or self.n_rejected % 1000 == 0:
                logger.warning("ignoring bad VR packet (%d so far): %s", self.n_rejected, err)
            return
        if msg.device != self.device:
            return
        now = self.clock()
        with self._lock:
            old = self._latest
            # Newest wins: drop reordered datagrams, but accept a restarted sender (seq back to 0).
            if old is not None and msg.seq <= old.seq and now - self._latest_recv_t < self.restart_after_s:
                self.n_dropped += 1
                return
            self._latest = msg
            self._latest_recv_t = now
            self.n_received += 1

    def latest(self) -> tuple[VRMessage | None, float]:
        """(newest message, its arrival time on :attr:`clock`)."""
        with self._lock:
            return self._latest, self._latest_recv_t

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"vr-{type(self).__name__}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._thread = None
        self._close()

    def _run(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _close(self) -> None:  # pragma: no cover - overridden
        pass


class UDPReceiver(_Receiver):
    """Binds ``host:port`` (port 0 = any free port, see :attr:`port`) and drains datagrams."""

    def __init__(
        self,
        host: str,
        port: int,
        device: str,
        restart_after_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        super().__init__(device, restart_after_s, clock)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as err:
            self.sock.close()
            raise OSError(f"VR teleop cannot bind UDP {host}:{port}: {err}") from err
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(MAX_PACKET_BYTES)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                raise
            self._accept(data)

    def _close(self) -> None:
        self.sock.close()


class ZMQReceiver(_Receiver):
    """SUB socket connected to the VR PC's PUB (``zmq.CONFLATE``: only the newest message is kept)."""

    def __init__(
        self,
        address: str,
        topic: str,
        device: str,
        restart_after_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        super().__init__(device, restart_after_s, clock)
        try:
            import zmq
        except ImportError as err:
            raise ImportError(
                "teleop.transport=zmq needs pyzmq: pip install 'lerobot_policy_normals[vr]' "
                "(or use teleop.transport=udp, which needs nothing)"
            ) from err
        self._zmq = zmq
        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.SUB)
        if not topic:
            # CONFLATE does not support multi-part messages, so only topic-less publishers get it.
            self.sock.setsockopt(zmq.CONFLATE, 1)
        self.sock.setsockopt(zmq.SUBSCRIBE, topic.encode())
        self.sock.setsockopt(zmq.RCVTIMEO, 50)
        self.sock.connect(address)
        self.topic = topic.encode()

    def _run(self) -> None:
        zmq = self._zmq
        while not self._stop.is_set():
            try:
                frames = self.sock.recv_multipart()
            except zmq.Again:
                continue
            except zmq.ZMQError:
                if self._stop.is_set():
                    return
                raise
            payload = frames[-1]
            if len(frames) == 1 and self.topic and payload.startswith(self.topic):
                payload = payload[len(self.topic) :].lstrip()
            self._accept(payload)

    def _close(self) -> None:
        self.sock.close(linger=0)
