"""Accuracy of the rotation conversions in lerobot_normals.geometry.pose beside LeRobot's Rotation.

    .venv/bin/python benchmarks/bench_pose_accuracy.py [--samples 2000]

For random axes in five angle ranges from 1e-12 rad to pi, prints the largest error against a 50-digit
reference (mpmath, exact rotation from the axis and angle) of: matrix -> rotation vector (absolute, and
relative to the angle), rotation vector -> matrix and matrix -> quaternion, for
``lerobot.utils.rotation.Rotation``, for this project's module ("here"), and (matrix -> rotation vector
and -> quaternion) for the arccos-of-the-trace formula that ``robots/xarm/transforms.py`` used before
the module moved ("before", reproduced below as the baseline). Errors are in radians for rotation
vectors (an angle of pi is compared up to the sign of the axis), per entry for matrices and quaternions
(up to the quaternion's sign). The numbers pick the formulas the module uses; its docstring holds the
table.
"""

from __future__ import annotations

import argparse

import mpmath as mp
import numpy as np
from lerobot.utils.rotation import Rotation

from lerobot_normals.geometry import pose

mp.mp.dps = 50


def exact(axis: np.ndarray, angle: mp.mpf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matrix, (x, y, z, w) quaternion and rotation vector of ``angle`` about ``axis``, rounded once."""
    k = [mp.mpf(float(a)) for a in axis]
    n = mp.sqrt(sum(a * a for a in k))
    x, y, z = (a / n for a in k)
    c, s = mp.cos(angle), mp.sin(angle)
    C = 1 - c
    R = [
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ]
    h = mp.sin(angle / 2)
    q = [x * h, y * h, z * h, mp.cos(angle / 2)]
    rv = [x * angle, y * angle, z * angle]
    to_float = np.vectorize(float)
    return to_float(np.array(R, dtype=object)), to_float(np.array(q, dtype=object)), to_float(np.array(rv))


def arccos_rotvec(R: np.ndarray) -> np.ndarray:
    """The replaced formula: angle from arccos of the trace everywhere, symmetric part near pi."""
    cos = float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    theta = float(np.arccos(cos))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-7:
        return 0.5 * w
    if np.pi - theta < 1e-4:
        kk = ((R + R.T) / 2.0 - cos * np.eye(3)) / (1.0 - cos)
        i = int(np.argmax(np.diag(kk)))
        axis = kk[:, i] / np.sqrt(max(kk[i, i], 1e-12))
        if w @ axis < 0:
            axis = -axis
        return theta * axis / np.linalg.norm(axis)
    return w / (2.0 * np.sin(theta)) * theta


def arccos_quat(R: np.ndarray) -> np.ndarray:
    """The replaced matrix -> quaternion: through :func:`arccos_rotvec`."""
    rv = arccos_rotvec(R)
    theta = np.linalg.norm(rv)
    if theta < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.array([*(rv / theta * np.sin(theta / 2)), np.cos(theta / 2)])


RANGES = [  # (label, low, high) of the angle; "pi-" ranges are drawn as pi minus 10**uniform(...)
    ("1e-12 .. 1e-8", -12, -8),
    ("1e-8 .. 1e-4", -8, -4),
    ("1e-4 .. 0.1", -4, -1),
    ("0.1 .. pi - 1e-4", None, None),
    ("pi - 1e-4 .. pi", -16, -4),
]


def draw(rng: np.random.Generator, label: str, lo, hi) -> mp.mpf:
    if label.startswith("pi"):
        return mp.pi - mp.mpf(10.0 ** rng.uniform(lo, hi))
    if lo is None:
        return mp.mpf(rng.uniform(0.1, np.pi - 1e-4))
    return mp.mpf(10.0 ** rng.uniform(lo, hi))


def rotvec_error(got: np.ndarray, want: np.ndarray) -> float:
    d = float(np.linalg.norm(got - want))
    if np.linalg.norm(want) > np.pi - 1e-6:  # at pi, k and -k are the same rotation
        d = min(d, float(np.linalg.norm(got + want)))
    return d


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=2000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    cols = ["m2rv before", "m2rv Rotation", "m2rv here", "rv2m Rotation", "rv2m here"]
    cols += ["m2q before", "m2q Rotation", "m2q here", "m2rv rel Rot", "m2rv rel here"]
    print("largest error against a 50-digit reference,", args.samples, "random axes per range")
    print(f"{'angle (rad)':18s}" + "".join(f"{c:>15s}" for c in cols))
    for label, lo, hi in RANGES:
        err = dict.fromkeys(cols, 0.0)
        for _ in range(args.samples):
            angle = draw(rng, label, lo, hi)
            R, q, rv = exact(rng.normal(size=3), angle)
            rot_q = Rotation.from_matrix(R).as_quat()
            for col, got in [
                ("m2rv before", arccos_rotvec(R)),
                ("m2rv Rotation", Rotation.from_matrix(R).as_rotvec()),
                ("m2rv here", pose.matrix_to_rotvec(R)),
            ]:
                err[col] = max(err[col], rotvec_error(got, rv))
                if col != "m2rv before":
                    rel = col.replace("m2rv", "m2rv rel").replace("Rotation", "Rot")
                    err[rel] = max(err[rel], rotvec_error(got, rv) / float(angle))
            for col, got in [
                ("rv2m Rotation", Rotation.from_rotvec(rv).as_matrix()),
                ("rv2m here", pose.rotvec_to_matrix(rv)),
            ]:
                err[col] = max(err[col], float(np.abs(got - R).max()))
            for col, got in [
                ("m2q before", arccos_quat(R)),
                ("m2q Rotation", rot_q),
                ("m2q here", pose.matrix_to_quat_xyzw(R)),
            ]:
                err[col] = max(err[col], float(min(np.abs(got - q).max(), np.abs(got + q).max())))
        print(f"{label:18s}" + "".join(f"{err[c]:15.1e}" for c in cols))


if __name__ == "__main__":
    main()
