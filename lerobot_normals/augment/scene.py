"""A small MuJoCo green-screen scene whose true background mask is known.

Used by the tests, the benchmark and the README figure, and as a stand-in until the sim suite's
``greenscreen`` appearance exists. A key-green backdrop and floor (lit mostly by emission, like a
well-lit screen) surround a few shaded, coloured objects. Segmentation gives the exact mask:
background = the backdrop/floor geoms or no geom at all. The ``default`` render profile is used
because its multisampling blends green into object edges; two dim green lights from the screen's side
stand in for the light a real screen bounces onto objects. Together they make spill measurable.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lerobot_normals.constants import KEY_GREEN_RGB
from lerobot_normals.envs.rendering import CameraRenderer

__all__ = ["KEY_GREEN_RGB", "GREENSCREEN_SCENE_XML", "GreenScreenView", "GreenScreenScene"]

_G = f"{KEY_GREEN_RGB[0] / 255:.4f} {KEY_GREEN_RGB[1] / 255:.4f} {KEY_GREEN_RGB[2] / 255:.4f} 1"

GREENSCREEN_SCENE_XML = f"""
<mujoco model="greenscreen">
  <visual>
    <global offwidth="512" offheight="512"/>
    <map znear="0.01" zfar="20"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>
  <asset>
    <material name="screen" rgba="{_G}" emission="0.2" specular="0" shininess="0" reflectance="0"/>
  </asset>
  <worldbody>
    <light pos="0.4 -1.0 2.2" dir="-0.2 0.4 -1" diffuse="0.5 0.5 0.5" castshadow="false"/>
    <!-- green bounce light from the screen behind and below the objects: the source of spill -->
    <light pos="0 1.1 0.4" dir="0 -1 -0.1" diffuse="0.05 0.35 0.12" specular="0 0 0" castshadow="false"/>
    <light pos="0 0.2 -0.6" dir="0 0 1" diffuse="0.04 0.25 0.09" specular="0 0 0" castshadow="false"/>
    <geom name="screen_floor" type="plane" size="3 3 0.1" material="screen"/>
    <geom name="screen_back" type="plane" size="3 1.5 0.1" pos="0 1.2 1.5" euler="90 0 0" material="screen"/>
    <body name="box" pos="-0.28 0.25 0.1">
      <freejoint/>
      <geom name="box" type="box" size="0.1 0.1 0.1" euler="0 0 30" rgba="0.85 0.15 0.12 1"/>
    </body>
    <body name="ball" pos="0.05 0.45 0.13">
      <freejoint/>
      <geom name="ball" type="sphere" size="0.13" rgba="0.15 0.3 0.9 1"/>
    </body>
    <body name="can" pos="0.32 0.18 0.12">
      <freejoint/>
      <geom name="can" type="cylinder" size="0.07 0.12" rgba="0.95 0.65 0.1 1"/>
    </body>
    <body name="peg" pos="0.05 0.0 0.05">
      <freejoint/>
      <geom name="peg" type="capsule" size="0.04 0.12" euler="0 90 20" rgba="0.75 0.72 0.78 1"/>
    </body>
    <camera name="front" pos="0 -1.05 0.75" xyaxes="1 0 0 0 0.55 0.835" fovy="50"/>
    <camera name="wrist" pos="0.05 -0.25 0.9" xyaxes="1 0 0 0 0.9 0.436" fovy="65"/>
  </worldbody>
</mujoco>
"""

_BACKGROUND_GEOMS = ("screen_floor", "screen_back")


@dataclass
class GreenScreenView:
    rgb: np.ndarray  # (H, W, 3) uint8, green-screen render
    depth: np.ndarray  # (H, W) float32 metres, 0 = no hit
    intrinsics: np.ndarray  # (3, 3)
    background: np.ndarray  # (H, W) bool, True where the screen (or nothing) is seen
    segmentation: np.ndarray  # (H, W) int32 geom id, -1 = none


class GreenScreenScene:
    """Renders the green-screen scene; ``seed`` jitters the object poses so frames differ."""

    def __init__(self, height: int = 128, width: int = 128, *, profile: str = "default") -> None:
        self.model = mujoco.MjModel.from_xml_string(GREENSCREEN_SCENE_XML)
        self.data = mujoco.MjData(self.model)
        self.height, self.width, self.profile = height, width, profile
        self._bg_ids = np.array(
            [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in _BACKGROUND_GEOMS]
        )
        self._qpos0 = self.model.qpos0.copy()
        self._renderers: dict[str, CameraRenderer] = {}

    def set_pose(self, seed: int | None) -> None:
        """Place the objects: the nominal layout for ``None``, a small random shuffle otherwise."""
        qpos = self._qpos0.copy()
        if seed is not None:
            rng = np.random.default_rng(seed)
            for j in range(self.model.njnt):
                adr = self.model.jnt_qposadr[j]
                qpos[adr : adr + 2] += rng.uniform(-0.08, 0.08, size=2)
                yaw = rng.uniform(-np.pi, np.pi)
                base = qpos[adr + 3 : adr + 7].copy()
                turn = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
                mujoco.mju_mulQuat(qpos[adr + 3 : adr + 7], turn, base)
        self.data.qpos[:] = qpos
        mujoco.mj_forward(self.model, self.data)

    def render(self, camera: str = "front", *, seed: int | None = None) -> GreenScreenView:
        self.set_pose(seed)
        if camera not in self._renderers:
            self._renderers[camera] = CameraRenderer(
                self.model, camera, self.height, self.width, profile=self.profile
            )
        frame = self._renderers[camera].render(self.data, segmentation=True)
        seg = frame.segmentation
        background = (seg < 0) | np.isin(seg, self._bg_ids)
        return GreenScreenView(frame.rgb, frame.depth, frame.intrinsics, background, seg)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __enter__(self) -> GreenScreenScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
