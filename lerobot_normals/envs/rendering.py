"""Headless MuJoCo camera rendering: RGB, metric depth, segmentation and intrinsics in one place.

Two render profiles. ``fast`` turns off shadows, reflections and multisampling, which on a CPU
(Mesa llvmpipe through EGL) is 15-20x faster than MuJoCo's defaults and changes no geometry, so
depth and normals are identical between the two. Train and evaluate with the same profile.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import mujoco  # headless (EGL) default is set in lerobot_normals/__init__.py
import numpy as np
import torch

from lerobot_normals.normals.geometry import intrinsics_from_fovy

__all__ = [
    "RENDER_PROFILES",
    "check_render_profile",
    "RenderProfile",
    "CameraRenderer",
    "RenderedFrame",
    "camera_to_world_opencv",
    "one_torch_thread",
    "sim_dataset_features",
]


def sim_dataset_features(
    camera_name: str,
    image_size: int,
    video: bool,
    camera=None,
    state_names: tuple[str, ...] | list[str] = (),
    action_names: tuple[str, ...] | list[str] = (),
) -> dict:
    """LeRobot features of a dataset recorded from a sim camera, as both sims' generators write them.

    ``observation.images.<camera_name>`` (RGB, video or PNG), ``..._depth`` (LeRobot's native depth
    feature, metres), ``observation.normal`` (PNG), the state and the action; ``camera`` (a
    ``lerobot_normals.normals.cameras.Camera``) goes into each image feature's ``info``.
    """
    from lerobot_normals.normals.cameras import CAMERA_INFO_KEY

    n = int(image_size)
    cam = {} if camera is None else {CAMERA_INFO_KEY: camera.to_info()}
    image = {"shape": (n, n, 3), "names": ["height", "width", "channels"]}
    return {
        f"observation.images.{camera_name}": {
            "dtype": "video" if video else "image",
            **image,
            **({"info": dict(cam)} if cam else {}),
        },
        f"observation.images.{camera_name}_depth": {
            "dtype": "image",
            "shape": (n, n, 1),
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True, **cam},
        },
        "observation.normal": {"dtype": "image", **image, **({"info": dict(cam)} if cam else {})},
        "observation.state": {"dtype": "float32", "shape": (len(state_names),), "names": list(state_names)},
        "action": {"dtype": "float32", "shape": (len(action_names),), "names": list(action_names)},
    }


@dataclass(frozen=True)
class RenderProfile:
    shadows: bool
    reflections: bool
    multisamples: int


RENDER_PROFILES: dict[str, RenderProfile] = {
    "fast": RenderProfile(shadows=False, reflections=False, multisamples=0),
    "default": RenderProfile(shadows=True, reflections=True, multisamples=4),
}


def check_render_profile(profile: str) -> str:
    """``profile`` if it names one of :data:`RENDER_PROFILES`; else the error the env configs and
    ``generate`` give for their ``render_profile`` flag."""
    if profile not in RENDER_PROFILES:
        raise ValueError(f"unknown render_profile {profile!r}; valid profiles are {list(RENDER_PROFILES)}")
    return profile


@dataclass
class RenderedFrame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres along the optical axis; 0 where nothing was hit
    segmentation: np.ndarray | None  # (H, W) int32 geom id, -1 for background
    intrinsics: np.ndarray  # (3, 3) float64 pixel intrinsics


class CameraRenderer:
    """Renders one MuJoCo camera. Depth beyond the far plane (the background) is reported as 0.

    ``camera`` is a model camera (name or id) or a ``mujoco.MjvCamera`` of type ``mjCAMERA_FREE``
    (a viewpoint the model does not define, e.g. Franka Kitchen's); a free camera's vertical field of
    view is the model's ``<visual><global fovy>``, so its intrinsics stay exact. ``skybox=False``
    leaves the skybox out of the colour image (its pixels are background either way: depth 0).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str | int | mujoco.MjvCamera,
        height: int,
        width: int,
        *,
        profile: str = "fast",
        skybox: bool = True,
    ) -> None:
        if profile not in RENDER_PROFILES:
            raise ValueError(f"unknown render profile {profile!r}; expected one of {sorted(RENDER_PROFILES)}")
        self._free_camera: mujoco.MjvCamera | None = None
        if isinstance(camera, mujoco.MjvCamera):
            if camera.type != mujoco.mjtCamera.mjCAMERA_FREE:
                raise ValueError(
                    f"camera: an MjvCamera must be of type mjCAMERA_FREE, got {camera.type!r}; "
                    "pass a model camera by name or id instead"
                )
            self._free_camera = camera
            cam_id = -1
        else:
            cam_id = (
                camera
                if isinstance(camera, int)
                else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            )
        if self._free_camera is None and (cam_id < 0 or cam_id >= model.ncam):
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
            raise ValueError(f"camera {camera!r} not found in the model; cameras are {names}")
        if height > model.vis.global_.offheight or width > model.vis.global_.offwidth:
            raise ValueError(
                f"render size ({height}, {width}) exceeds the model's offscreen buffer "
                f"({model.vis.global_.offheight}, {model.vis.global_.offwidth}); raise <visual><global offheight/offwidth>"
            )
        self.model = model
        self.camera_id = int(cam_id)
        self.height, self.width = int(height), int(width)
        self.profile = RENDER_PROFILES[profile]
        model.vis.quality.offsamples = self.profile.multisamples
        if not self.profile.shadows:
            model.vis.quality.shadowsize = 0
        self._renderer = mujoco.Renderer(model, self.height, self.width)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(self.profile.shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(self.profile.reflections)
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(skybox)
        extent = model.stat.extent
        self._far = float(model.vis.map.zfar * extent)

    @property
    def intrinsics(self) -> np.ndarray:
        if self._free_camera is not None:
            fovy = float(self.model.vis.global_.fovy)
        else:
            fovy = float(self.model.cam_fovy[self.camera_id])
        return intrinsics_from_fovy(self.height, self.width, fovy, dtype=torch.float64).numpy()

    def render(
        self, data: mujoco.MjData, *, segmentation: bool = False, one_pass: bool | None = None
    ) -> RenderedFrame:
        """RGB and metric depth (plus geom ids with ``segmentation``) of the current state.

        ``one_pass``: draw the scene once and read its colour and depth buffers together (one
        ``mjr_render`` + one ``mjr_readPixels``), instead of ``mujoco.Renderer``'s separate RGB and depth
        renders. In the ``fast`` profile this is bit-identical (tests/envs/test_rendering.py) and 1.36x
        the frames/s at the sim's 256 px render on the 2-core VM (185 against 136, 2026-12-17). With
        multisampling or reflections (``default``) the colour pass's depth buffer differs (resolved
        samples, mirrored geometry), so None (the default) uses one pass only where it is exact.
        One difference stays in every profile: the colour pass writes no depth for transparent geoms
        (alpha < 1), so one pass sees through them, where the depth render draws them opaque
        (Franka Kitchen's microwave glass; the xArm scenes have none). Falls
        back to two passes if this MuJoCo's Renderer lacks the attributes it needs.
        """
        r = self._renderer
        r.update_scene(data, camera=self.camera_id if self._free_camera is None else self._free_camera)
        if one_pass is None:
            one_pass = self.profile.multisamples == 0 and not self.profile.reflections
        both = self._render_rgb_depth() if one_pass else None
        if both is not None:
            rgb, depth = both
        else:
            rgb = r.render().copy()
            r.enable_depth_rendering()
            depth = r.render().astype(np.float32, copy=True)
            r.disable_depth_rendering()
        depth[depth >= 0.999 * self._far] = 0.0
        seg = None
        if segmentation:
            r.enable_segmentation_rendering()
            ids = r.render()
            r.disable_segmentation_rendering()
            seg = np.where(ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), ids[..., 0], -1).astype(np.int32)
        return RenderedFrame(rgb=rgb, depth=depth, segmentation=seg, intrinsics=self.intrinsics)

    def _render_rgb_depth(self) -> tuple[np.ndarray, np.ndarray] | None:
        """One draw, both buffers; depth linearised exactly as ``mujoco.Renderer`` does (reverse-Z, float64)."""
        r = self._renderer
        rect, scene, context = (getattr(r, name, None) for name in ("_rect", "_scene", "_mjr_context"))
        if rect is None or scene is None or context is None:
            return None
        gl = getattr(r, "_gl_context", None)
        if gl is not None:
            gl.make_current()
        mujoco.mjr_render(rect, scene, context)
        rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        z = np.empty((self.height, self.width), dtype=np.float32)
        mujoco.mjr_readPixels(rgb, z, rect, context)
        extent = self.model.stat.extent
        far, near = (
            np.float32(self.model.vis.map.zfar * extent),
            np.float32(self.model.vis.map.znear * extent),
        )
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        depth = (d / (z.astype(np.float64) + c)).astype(np.float32)
        return np.flipud(rgb).copy(), np.flipud(depth).copy()

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> CameraRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def camera_to_world_opencv(
    model: mujoco.MjModel, data: mujoco.MjData, camera_id: int
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3x3) and position of an OpenCV-convention camera frame in world coordinates.

    MuJoCo cameras look down their -z axis with +y up; OpenCV looks down +z with +y down, so the
    axes differ by diag(1, -1, -1).
    """
    del model
    rot = data.cam_xmat[camera_id].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    return rot, data.cam_xpos[camera_id].copy()


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """torch on one thread for an env's per-frame normals (both sims use it): elementwise ops and
    3-channel sums per pixel, so the same bytes on any thread count (tests/envs/test_fast_step.py), and
    0.11-0.15 of the time: 2.9 against 19.6 ms at 64 px, 12.2 against 106 at 128 (xArm sim, 2-core VM at
    load 4.3, same process), where two OpenMP threads spin-wait for each other on the shared CPU."""
    previous = torch.get_num_threads()
    if previous == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
