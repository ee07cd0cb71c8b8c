#!/usr/bin/env python
"""Send VR controller poses to ``--teleop.type=vr`` (run this on the VR / SteamVR machine).

Packet format: one UTF-8 JSON object per UDP datagram (or per ZMQ message with --transport zmq):

    {"seq": 42, "t": 1718000000.25, "device": "right",
     "pos": [x, y, z],            # metres, VR tracking frame (SteamVR standing: x right, y up, -z forward)
     "quat": [qx, qy, qz, qw],    # device orientation, same frame
     "clutch": true,              # engage button held -> the arm follows motion relative to the engage pose
     "trigger": 0.7,              # 0..1 -> gripper (0 open .. 1 closed)
     "valid": true}               # false when tracking is lost

Sources:
  --source synthetic   a slow circle in the horizontal plane with the clutch held after 1 s
                       (--clutch-after) and the trigger ramping, for testing the whole chain without a
                       headset (default);
  --source openvr      poses and buttons of a SteamVR controller/tracker via pyopenvr (`pip install
                       openvr`): grip button = clutch, trigger axis = gripper.

Examples:
  python examples/vr_sender.py --host 192.168.1.20 --port 5555                # synthetic, 90 Hz
  python examples/vr_sender.py --source openvr --host 192.168.1.20 --device right
  python examples/vr_sender.py --transport zmq --bind tcp://*:5556              # teleop.transport=zmq

Self-contained on purpose (standard library + numpy only): the VR machine need not have LeRobot.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time


def encode(seq: int, pos, quat, clutch: bool, trigger: float, device: str, valid: bool = True) -> bytes:
    return json.dumps(
        {
            "seq": seq,
            "t": time.time(),
            "device": device,
            "pos": [float(v) for v in pos],
            "quat": [float(v) for v in quat],
            "clutch": bool(clutch),
            "trigger": float(trigger),
            "valid": bool(valid),
        }
    ).encode()


def synthetic_pose(t: float, radius: float, period: float, clutch_after: float = 1.0):
    """Circle of `radius` m in the VR horizontal plane (x, -z) at chest height, slow yaw wobble."""
    w = 2 * math.pi / period
    pos = (radius * math.sin(w * t), 1.2, -0.4 - radius * (1 - math.cos(w * t)))
    yaw = 0.2 * math.sin(w * t)  # about VR y (up)
    quat = (0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2))
    clutch = t >= clutch_after
    trigger = min(1.0, max(0.0, (t - clutch_after) / period))
    return pos, quat, clutch, trigger


class OpenVRSource:
    """Reads one SteamVR device (the first controller, or tracker with --tracker-index)."""

    def __init__(self, device_index: int | None):
        try:
            import openvr
        except ImportError:
            sys.exit("--source openvr needs pyopenvr: pip install openvr (and a running SteamVR)")
        self.openvr = openvr
        self.vr = openvr.init(openvr.VRApplication_Other)
        if device_index is None:
            for i in range(openvr.k_unMaxTrackedDeviceCount):
                if self.vr.getTrackedDeviceClass(i) == openvr.TrackedDeviceClass_Controller:
                    device_index = i
                    break
        if device_index is None:
            sys.exit("no SteamVR controller found; pass --device-index")
        self.index = device_index

    def read(self):
        ov = self.openvr
        poses = self.vr.getDeviceToAbsoluteTrackingPose(
            ov.TrackingUniverseStanding, 0, ov.k_unMaxTrackedDeviceCount
        )
        p = poses[self.index]
        m = p.mDeviceToAbsoluteTracking
        R = [[m[i][j] for j in range(3)] for i in range(3)]
        pos = (m[0][3], m[1][3], m[2][3])
        quat = _matrix_to_quat(R)
        ok, state = self.vr.getControllerState(self.index)
        grip_mask = 1 << ov.k_EButton_Grip
        clutch = bool(ok and state.ulButtonPressed & grip_mask)
        trigger = float(state.rAxis[1].x) if ok else 0.0
        return pos, quat, clutch, trigger, bool(p.bPoseIsValid)

    def close(self):
        self.openvr.shutdown()


def _matrix_to_quat(R):
    tr = R[0][0] + R[1][1] + R[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return ((R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s, 0.25 * s)
    i = max(range(3), key=lambda k: R[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + R[i][i] - R[j][j] - R[k][k]) * 2
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (R[j][i] + R[i][j]) / s
    q[k] = (R[k][i] + R[i][k]) / s
    q[3] = (R[k][j] - R[j][k]) / s
    return tuple(q)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", choices=("synthetic", "openvr"), default="synthetic")
    ap.add_argument("--transport", choices=("udp", "zmq"), default="udp")
    ap.add_argument("--host", default="127.0.0.1", help="UDP: address of the machine running the teleop")
    ap.add_argument("--port", type=int, default=5555, help="UDP: teleop.port")
    ap.add_argument(
        "--bind", default="tcp://*:5556", help="ZMQ: PUB bind address (teleop.zmq_address connects)"
    )
    ap.add_argument("--device", default="right", help="value of the packet's device field (teleop.device)")
    ap.add_argument("--device-index", type=int, default=None, help="openvr: tracked device index")
    ap.add_argument("--rate", type=float, default=90.0, help="packets per second")
    ap.add_argument("--duration", type=float, default=0.0, help="seconds to run (0 = until Ctrl-C)")
    ap.add_argument("--radius", type=float, default=0.05, help="synthetic: circle radius (m)")
    ap.add_argument("--period", type=float, default=8.0, help="synthetic: seconds per circle")
    ap.add_argument(
        "--clutch-after", type=float, default=1.0, help="synthetic: seconds before the clutch is held"
    )
    args = ap.parse_args(argv)
    if args.rate <= 0:
        ap.error(f"--rate={args.rate} must be > 0")

    if args.transport == "udp":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target = (args.host, args.port)

        def send(data: bytes) -> None:
            sock.sendto(data, target)
    else:
        try:
            import zmq
        except ImportError:
            sys.exit("--transport zmq needs pyzmq: pip install pyzmq")
        sock = zmq.Context.instance().socket(zmq.PUB)
        sock.bind(args.bind)

        def send(data: bytes) -> None:
            sock.send(data)

    source = OpenVRSource(args.device_index) if args.source == "openvr" else None
    t0 = time.monotonic()
    seq = 0
    try:
        while args.duration <= 0 or time.monotonic() - t0 < args.duration:
            t = time.monotonic() - t0
            if source is None:
                pos, quat, clutch, trigger = synthetic_pose(t, args.radius, args.period, args.clutch_after)
                valid = True
            else:
                pos, quat, clutch, trigger, valid = source.read()
            send(encode(seq, pos, quat, clutch, trigger, args.device, valid))
            seq += 1
            time.sleep(max(0.0, t0 + seq / args.rate - time.monotonic()))
    except KeyboardInterrupt:
        pass
    finally:
        if source is not None:
            source.close()
        sock.close()
    print(f"sent {seq} packets", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
