"""DynaMo's fixed kitchen viewpoint as a MuJoCo free camera, and its pose in the OpenCV convention.

The model defines no such camera, so it is a ``mjCAMERA_FREE`` ``MjvCamera``: distance 2.5, lookat
(-0.2, 0.5, 2.0), azimuth 70, elevation -35 (DynaMo's ``envs/sim_kitchen.py``; gymnasium-robotics'
own default camera is the same but 2.2 away). A free camera's vertical field of view is the model's
``<visual><global fovy>`` (45 degrees in the kitchen model), which
:class:`lerobot_normals.envs.rendering.CameraRenderer` turns into the exact pinhole intrinsics.
"""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["DYNAMO_CAMERA", "free_camera", "free_camera_to_world_opencv"]

DYNAMO_CAMERA: dict[str, float | tuple[float, float, float]] = {
    "distance": 2.5,
    "lookat": (-0.2, 0.5, 2.0),
    "azimuth": 70.0,
    "elevation": -35.0,
}


def free_camera(**overrides: float | tuple[float, float, float]) -> mujoco.MjvCamera:
    """A free camera at :data:`DYNAMO_CAMERA`, with any of its entries overridden (metres, degrees)."""
    unknown = sorted(set(overrides) - set(DYNAMO_CAMERA))
    if unknown:
        raise ValueError(
            f"free_camera: unknown argument(s) {unknown}; valid ones are {sorted(DYNAMO_CAMERA)}"
        )
    params = {**DYNAMO_CAMERA, **overrides}
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance = float(params["distance"])
    cam.lookat[:] = np.asarray(params["lookat"], dtype=np.float64)
    cam.azimuth = float(params["azimuth"])
    cam.elevation = float(params["elevation"])
    return cam


def free_camera_to_world_opencv(scene: mujoco.MjvScene) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3x3, columns = the OpenCV x right, y down, z forward axes in world) and position of the
    camera the scene was last updated with (``mjv_updateScene``; its mono view, ``scene.camera[0]``)."""
    gl = scene.camera[0]
    forward = np.asarray(gl.forward, dtype=np.float64)
    up = np.asarray(gl.up, dtype=np.float64)
    right = np.cross(forward, up)
    rot = np.stack(
        [right / np.linalg.norm(right), -up / np.linalg.norm(up), forward / np.linalg.norm(forward)], 1
    )
    return rot, np.asarray(gl.pos, dtype=np.float64).copy()
