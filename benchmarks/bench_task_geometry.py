"""What the wrist camera sees of each task: is the fixture in view, and how many pixels is its clearance?

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_task_geometry.py [--seeds 20] [--clearance_mm 3]
        [--shift_xy_mm 30] [--shift_range 1 1.5] [--start_frame nominal]

For the vision regime (issue 18) the image must locate the fixture, so it has to be in view from the
start pose, and the policy has to resolve the clearance. Per task, over ``--seeds`` resets with the
fixture's pose varied (``geometry_shift``, the study's ``--placement=varied``): the fraction of
resets whose fixture entrance projects inside the image (through the sim's equidistant camera,
:class:`lerobot_normals.normals.cameras.Camera`), how far off-axis it is, the share of pixels that see
the fixture (segmentation), and the lateral clearance's footprint in pixels at the start pose and at
the expert's hover height (12 mm above the opening), at 64 and 128 px: footprint = f * clearance / d,
with f the fisheye's pixels per radian on its axis and d the camera-to-entrance distance; and the
spread (standard deviation, mean of u and v) of the entrance's pixel at the start, i.e. how much the
image says about where the fixture is. The start box is defined in the fixture's frame, so the start
pose follows a varied fixture and the image sees only the start offset's share of it.
``--clearance_mm`` builds every task with that opening instead (the study's ``--clearance_mm``), so the
footprint of a widened opening is read the same way; ``--shift_xy_mm``, ``--shift_range`` and
``--start_frame`` set the placement as the sim's options of those names (the study's ``wide``:
``--shift_xy_mm 30 --start_frame nominal``, its geometry shift adding ``--shift_range 1 1.5``).
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np

from lerobot_normals.envs.xarm_insertion import TASK_NAMES
from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim

HOVER = 0.012


def camera_pose(sim: XArmInsertionSim) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV-axis camera rotation (world <- camera) and position."""
    rot = sim.data.cam_xmat[sim._cam_id].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    return rot, sim.data.cam_xpos[sim._cam_id].copy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument(
        "--clearance_mm", type=float, default=None, help="opening per side (default: each task's)"
    )
    parser.add_argument(
        "--shift_xy_mm", type=float, default=None, help="fixture offset half range (default 15)"
    )
    parser.add_argument("--shift_range", type=float, nargs=2, default=(0.0, 1.0), help="lo hi fractions")
    parser.add_argument("--start_frame", default="fixture", help="fixture | nominal")
    args = parser.parse_args()
    gap = None if args.clearance_mm is None else args.clearance_mm / 1000.0
    sim_kwargs = {
        "geometry_shift": True,
        "clearance": gap,
        "shift_xy": None if args.shift_xy_mm is None else args.shift_xy_mm / 1000.0,
        "shift_range": tuple(args.shift_range),
        "start_frame": args.start_frame,
    }
    opening = "the tasks' own openings" if gap is None else f"{args.clearance_mm:g} mm per side"
    print(
        f"{args.seeds} resets per task, fixture pose varied (offset {args.shift_xy_mm or 'the task'} mm, range "
        f"{list(args.shift_range)}, start frame {args.start_frame}), {opening}; clearance = the lateral tolerance"
    )
    header = f"{'task':<16}{'px':>4}{'in view':>9}{'off-axis deg':>14}{'fixture px %':>14}"
    print(header + f"{'d start mm':>12}{'clear px start':>16}{'clear px hover':>16}{'entrance px sd':>16}")
    for task in TASK_NAMES:
        for size in (64, 128):
            with XArmInsertionSim(task, image_size=size, **sim_kwargs) as sim:
                cam = sim.camera
                f = cam.intrinsics[0][0]  # pixels per radian on the axis (r = f theta)
                clearance = sim.task.lateral_tolerance
                inside, angles, shares, dists, pixels = [], [], [], [], []
                fixture_geoms = [
                    g for g in range(sim.model.ngeom) if sim.model.geom_bodyid[g] == sim._fix_body
                ]
                for seed in range(args.seeds):
                    sim.reset(seed=seed)
                    rot, pos = camera_pose(sim)
                    entrance = sim.fixture_pose[:3, 3]
                    p_cam = rot.T @ (entrance - pos)
                    u, v = cam.project(p_cam[None])[0].tolist()
                    pixels.append((u, v))
                    inside.append(0 <= u <= size - 1 and 0 <= v <= size - 1 and p_cam[2] > 0)
                    angles.append(np.degrees(np.arctan2(np.hypot(p_cam[0], p_cam[1]), p_cam[2])))
                    dists.append(float(np.linalg.norm(p_cam)))
                    seg = sim.fisheye.remap_nearest(sim._render(segmentation=True).segmentation)
                    shares.append(float(np.isin(seg, fixture_geoms).mean()))
                d = float(np.mean(dists))
                # at hover the camera is (d - start height + hover) from the entrance, to first order
                start_h = float(np.mean([sim.task.start_low[2], sim.task.start_high[2]]))
                d_hover = max(d - start_h + HOVER, 1e-3)
                print(
                    f"{task:<16}{size:>4}{np.mean(inside) * 100:>8.0f}%{np.mean(angles):>9.1f} (max {np.max(angles):.0f})"
                    f"{np.mean(shares) * 100:>10.1f}%{d * 1000:>12.0f}{f * clearance / d:>16.2f}"
                    f"{f * clearance / d_hover:>16.2f}{float(np.std(np.asarray(pixels), axis=0).mean()):>16.1f}"
                )
    mujoco.set_mjcb_control(None)


if __name__ == "__main__":
    main()
