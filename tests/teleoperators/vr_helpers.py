"""Helpers shared by the VR teleop tests: a fake clock, a loopback UDP sender, bounded waits."""

from __future__ import annotations

import socket
import time

import numpy as np

from lerobot_normals.teleoperators import VRTeleop
from lerobot_normals.teleoperators.vr.protocol import encode_message

IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)


class FakeClock:
    """A monotonic clock that moves only when told: the teleop's watchdog reads it, never sleeps."""

    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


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


def handled(teleop: VRTeleop) -> int:
    """Packets the receiver has dealt with so far (accepted, rejected as malformed, or dropped)."""
    r = teleop.receiver
    return r.n_received + r.n_rejected + r.n_dropped


def wait_for(teleop: VRTeleop, n: int, timeout: float = 2.0) -> None:
    """Bounded wait until the receiver thread has handled ``n`` packets (accepted, rejected or dropped)."""
    deadline = time.monotonic() + timeout
    while handled(teleop) < n and time.monotonic() < deadline:
        time.sleep(0.002)
    assert handled(teleop) >= n, "loopback packet not received"


def vec(action, prefix="delta_"):
    return np.array([action[f"{prefix}{k}.pos"] for k in ("x", "y", "z")])
