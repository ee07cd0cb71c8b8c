"""A small MuJoCo scene with exact, analytic surface normals, for tests, benchmarks and the demo.

The scene holds a floor, a back wall, a side wall, a tilted panel, a sphere and a rotated box.
Ground-truth normals come from geometry, not from depth: each pixel's geom id (segmentation pass)
and its back-projected world point give the true normal of the primitive it hit (plane: its z axis;
sphere: radial; box: the face the point lies on), rotated into the OpenCV camera frame.

It lives in ``envs/`` beside the renderer it uses (``envs/rendering.py``), not in ``normals/``: it is a
rendered fixture for the demo, the tests and the benchmarks, and the geometry core imports no
consumer of itself (``envs/rendering.py`` imports ``normals.geometry``; ``tests/test_layering.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import mujoco
import numpy as np

from lerobot_normals.envs.rendering import CameraRenderer, camera_to_world_opencv

__all__ = ["REFERENCE_SCENE_XML", "ReferenceView", "ReferenceScene"]

REFERENCE_SCENE_XML = """
<mujoco model="normals_reference">
  <visual>
    <global offwidth="640" offheight="640" fovy="60"/>
    <map znear="0.01" zfar="50"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".3 .35 .4" rgb2=".6 .6 .55" width="64" height="64"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light pos="0 -1 3" dir="0 0.3 -1" diffuse=".8 .8 .8"/>
    <geom name="floor" type="plane" size="3 3 0.1" material="grid"/>
    <geom name="back_wall" type="plane" size="3 1.5 0.1" pos="0 1.6 1.5" euler="90 0 0" rgba=".7 .6 .5 1"/>
    <geom name="side_wall" type="plane" size="3 1.5 0.1" pos="1.2 0 1.5" euler="0 -90 0" rgba=".5 .6 .7 1"/>
    <geom name="panel" type="plane" size=".35 .35 0.1" pos="-0.55 0.6 0.55" euler="60 30 0" rgba=".8 .4 .3 1"/>
    <geom name="ball" type="sphere" size="0.22" pos="0.1 0.5 0.22" rgba=".2 .7 .3 1"/>
    <geom name="crate" type="box" size="0.15 0.2 0.12" pos="0.6 0.2 0.12" euler="0 0 35" rgba=".3 .3 .8 1"/>
    <camera name="front" pos="0 -1.2 0.9" xyaxes="1 0 0 0 0.45 0.893" fovy="60"/>
    <camera name="top" pos="0.1 0.3 2.4" xyaxes="1 0 0 0 1 0" fovy="55"/>
    <camera name="oblique" pos="-1.0 -0.9 1.1" xyaxes="0.7 -0.714 0 0.3 0.294 0.907" fovy="70"/>
  </worldbody>
</mujoco>
"""


@dataclass
class ReferenceView:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 = no hit
    intrinsics: np.ndarray  # (3, 3)
    normals: np.ndarray  # (3, H, W) float32 exact normals, canonical frame, 0 where invalid
    valid: np.ndarray  # (H, W) bool
    geom_ids: np.ndarray  # (H, W) int32, -1 = background

    def edge_mask(self, radius: int = 2, crease_deg: float = 20.0) -> np.ndarray:
        """Pixels within ``radius`` of a silhouette (geom change) or a crease (true normals differ).

        Normals are ill-defined exactly there, so accuracy is reported separately for these pixels.
        """
        seg, n = self.geom_ids, self.normals
        cos_crease = np.cos(np.radians(crease_deg))
        edge = np.zeros(seg.shape, bool)
        for axis in (0, 1):
            a = [slice(None)] * 2
            b = [slice(None)] * 2
            a[axis], b[axis] = slice(1, None), slice(None, -1)
            differs = (seg[tuple(a)] != seg[tuple(b)]) | (
                (n[(slice(None), *a)] * n[(slice(None), *b)]).sum(0) < cos_crease
            )
            edge[tuple(a)] |= differs
            edge[tuple(b)] |= differs
        size = 2 * radius + 1
        return cv2.dilate(edge.astype(np.uint8), np.ones((size, size), np.uint8)) > 0


class ReferenceScene:
    """Renders any camera of :data:`REFERENCE_SCENE_XML` with exact normals."""

    def __init__(
        self, height: int = 128, width: int = 128, *, profile: str = "fast", xml: str = REFERENCE_SCENE_XML
    ):
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.height, self.width, self.profile = height, width, profile
        self._renderers: dict[str, CameraRenderer] = {}

    @property
    def cameras(self) -> list[str]:
        return [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(self.model.ncam)]

    def render(self, camera: str = "front") -> ReferenceView:
        if camera not in self._renderers:
            self._renderers[camera] = CameraRenderer(
                self.model, camera, self.height, self.width, profile=self.profile
            )
        renderer = self._renderers[camera]
        frame = renderer.render(self.data, segmentation=True)
        normals, valid = self.exact_normals(
            renderer.camera_id, frame.depth, frame.intrinsics, frame.segmentation
        )
        return ReferenceView(frame.rgb, frame.depth, frame.intrinsics, normals, valid, frame.segmentation)

    def exact_normals(
        self, camera_id: int, depth: np.ndarray, intrinsics: np.ndarray, geom_ids: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Analytic camera-frame normals of the primitive under each pixel."""
        m, d = self.model, self.data
        h, w = depth.shape
        rot, pos = camera_to_world_opencv(m, d, camera_id)
        fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
        pts_cam = np.stack([(uu - cx) / fx * depth, (vv - cy) / fy * depth, depth.astype(np.float64)], -1)
        pts_world = pts_cam @ rot.T + pos
        n_world = np.zeros((h, w, 3))
        hit = (geom_ids >= 0) & (depth > 0)
        for gid in np.unique(geom_ids[hit]):
            sel = hit & (geom_ids == gid)
            g_rot = d.geom_xmat[gid].reshape(3, 3)
            g_pos = d.geom_xpos[gid]
            gtype = m.geom_type[gid]
            if gtype == mujoco.mjtGeom.mjGEOM_PLANE:
                n_world[sel] = g_rot[:, 2]
            elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
                radial = pts_world[sel] - g_pos
                n_world[sel] = radial / np.linalg.norm(radial, axis=-1, keepdims=True)
            elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
                local = (pts_world[sel] - g_pos) @ g_rot
                scaled = np.abs(local) / m.geom_size[gid]
                face = scaled.argmax(-1)
                n_local = np.zeros_like(local)
                n_local[np.arange(len(face)), face] = np.sign(local[np.arange(len(face)), face])
                n_world[sel] = n_local @ g_rot.T
            else:  # no analytic normal for this primitive: leave invalid
                hit &= ~sel
        n_cam = n_world @ rot  # world -> camera: R^T n, written for row vectors
        facing = np.einsum("hwc,hwc->hw", n_cam, pts_cam)
        n_cam[facing > 0] *= -1.0  # planes are two-sided for rendering purposes
        n_cam[~hit] = 0.0
        return np.ascontiguousarray(n_cam.transpose(2, 0, 1), dtype=np.float32), hit

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
