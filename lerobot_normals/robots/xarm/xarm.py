"""``XArm``: the LeRobot robot for the xArm 7, backend-agnostic.

The robot validates and clips actions (per-step translation/rotation limits, workspace box, gripper
range) once, here, and hands the clipped EE-frame delta to its backend. ``send_action`` accepts
- the action keys ``delta_{x,y,z,roll,pitch,yaw}.pos`` + ``gripper.pos`` (EE/tool-frame delta, m and
  rad as roll/pitch/yaw of the rotation increment; gripper absolute 0 open .. 1 closed), or
- the observation keys ``ee_{x,y,z,roll,pitch,yaw}.pos`` + ``gripper.pos`` (an absolute base-frame
  target), which is what lerobot-rollout sends when it returns the robot to its initial position;
  the target is approached with the same per-step limits.
It returns the action actually executed, in the action keys.
"""

from __future__ import annotations

import logging
import math
from functools import cached_property
from typing import Any

import cv2
import numpy as np
from lerobot.cameras.utils import make_cameras_from_configs
from lerobot.robots.robot import Robot
from lerobot.utils.decorators import check_if_already_connected, check_if_not_connected

from lerobot_normals.geometry.pose import matrix_to_rpy, relative_ee_delta, rpy_to_matrix, state_rpy

from . import live_robots
from .backend import EEState, XArmBackend
from .config_xarm import (
    ACTION_KEYS,
    DELTA_KEYS,
    EE_POSE_KEYS,
    GRIPPER_KEY,
    WRIST_DEPTH_KEY,
    WRIST_KEY,
    XArmConfig,
)

logger = logging.getLogger(__name__)


def make_backend(config: XArmConfig) -> XArmBackend:
    if config.backend == "sdk":
        from .sdk_backend import SDKBackend

        return SDKBackend(config)
    if config.backend == "sim":
        from .sim_backend import SimBackend

        return SimBackend(config)
    raise ValueError(f"robot.backend={config.backend!r} is not supported; expected 'sdk' or 'sim'")


def crop_box(height: int, width: int, crop: tuple[float, float, float, float]) -> tuple[int, int, int, int]:
    """(left, top, width, height) in pixels of the fractions (left, top, right, bottom) cut off a frame."""
    x0, y0 = int(round(crop[0] * width)), int(round(crop[1] * height))
    x1, y1 = width - int(round(crop[2] * width)), height - int(round(crop[3] * height))
    return x0, y0, x1 - x0, y1 - y0


def crop_and_resize(
    image: np.ndarray, crop: tuple[float, float, float, float], size: int, focal_px: float | None = None
) -> np.ndarray:
    """Cut fractions (left, top, right, bottom) off a frame and resize it to size x size.

    Colour frames are resized with ``cv2.resize``; depth (float or one channel) with
    :func:`lerobot_normals.normals.resample.resample_depth`, so each output pixel's depth lies on that
    pixel's own ray and no depth is blended across an edge (``focal_px``: the source focal length for its
    continuity test; None assumes a 60-degree field of view across the width).
    """
    h, w = image.shape[:2]
    left, top, cw, ch = crop_box(h, w, crop)
    out = image[top : top + ch, left : left + cw]
    if out.ndim == 2 or out.shape[2] == 1:  # depth
        from lerobot_normals.normals.resample import resample_depth, resize_maps

        focal = focal_px if focal_px is not None else (w / 2) / math.tan(math.radians(30))
        maps = resize_maps((left, top, cw, ch), (size, size))
        depth = resample_depth(image.astype(np.float32), *maps, focal_px=focal)
        return depth[..., None] if image.ndim == 3 else depth
    interp = cv2.INTER_AREA if out.shape[0] >= size else cv2.INTER_LINEAR
    if out.dtype != np.uint8:
        interp = cv2.INTER_NEAREST  # float or integer channels: never blended
    return cv2.resize(out, (size, size), interpolation=interp)


class XArm(Robot):
    """UFACTORY xArm 7 with xArm Gripper and a wrist camera; EE-frame delta actions."""

    config_class = XArmConfig
    name = "xarm"

    def __init__(self, config: XArmConfig, backend: XArmBackend | None = None):
        super().__init__(config)
        self.config = config
        self.backend = backend if backend is not None else make_backend(config)
        self.cameras = make_cameras_from_configs(config.cameras)
        self._connected = False
        self.last_state: EEState | None = None
        self._wrist_native_size: tuple[int, int] | None = None

    # ------------------------------------------------------------------ features
    @cached_property
    def observation_features(self) -> dict[str, type | tuple]:
        cfg = self.config
        feats: dict[str, type | tuple] = dict.fromkeys(EE_POSE_KEYS, float)
        feats[GRIPPER_KEY] = float
        s = cfg.image_size
        if cfg.backend == "sim" or cfg.wrist_camera in cfg.cameras:
            feats[WRIST_KEY] = (s, s, 3)
            if cfg.depth_enabled:
                feats[WRIST_DEPTH_KEY] = (s, s, 1)
        for name, cam in cfg.cameras.items():
            if name != cfg.wrist_camera:
                feats[name] = (cam.height, cam.width, 3)
        return feats

    @cached_property
    def action_features(self) -> dict[str, type]:
        return dict.fromkeys(ACTION_KEYS, float)

    @property
    def is_connected(self) -> bool:
        # Our own state, not the socket's: if the link drops mid-run, calls fail loudly and
        # disconnect() must still run its cleanup (stop the servo thread, close cameras).
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True  # the controller is factory calibrated

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass  # everything the arm needs is written in backend.connect()

    # ------------------------------------------------------------------ lifecycle
    @check_if_already_connected
    def connect(self, calibrate: bool = True) -> None:
        try:
            self.backend.connect()
            for cam in self.cameras.values():
                cam.connect()
        except BaseException:
            self._disconnect_all()
            raise
        self._connected = True
        live_robots.register(self)
        logger.info("%s connected (backend=%s)", self, self.config.backend)
        camera = self.wrist_camera_info
        if camera is not None:
            logger.info(
                "%s wrist camera of the emitted %dx%d image: %s",
                self,
                camera.width,
                camera.height,
                camera.to_info(),
            )

    @property
    def wrist_camera_info(self):
        """The :class:`~lerobot_normals.normals.cameras.Camera` of the wrist image this robot emits, or None.

        sim: the simulator's equidistant fisheye. sdk: ``wrist_camera_model`` / ``wrist_intrinsics`` /
        ``wrist_distortion`` at the native resolution, carried through ``wrist_crop`` and the resize to
        ``image_size`` (pixels become non-square when the crop is not square); None when no intrinsics
        were configured or the native size is not yet known (set the camera's width and height, or read
        a frame first).
        """
        from lerobot_normals.normals.cameras import Camera

        cfg = self.config
        if cfg.backend == "sim":
            sim = getattr(self.backend, "sim", None)
            return None if sim is None else sim.camera
        if cfg.wrist_intrinsics is None:
            return None
        cam_cfg = cfg.cameras.get(cfg.wrist_camera)
        size = (getattr(cam_cfg, "height", None), getattr(cam_cfg, "width", None))
        if None in size:
            size = self._wrist_native_size
        if size is None or None in size:
            return None
        native = Camera(
            cfg.wrist_camera_model, cfg.wrist_intrinsics, tuple(cfg.wrist_distortion or ()), *size
        )
        return native.cropped_resized(
            crop_box(size[0], size[1], cfg.wrist_crop), (cfg.image_size, cfg.image_size)
        )

    def _disconnect_all(self) -> None:
        """Stop the arm first, then the cameras; every part is attempted whatever fails."""
        errors: list[BaseException] = []
        try:
            self.backend.disconnect()
        except BaseException as err:
            errors.append(err)
        for cam in self.cameras.values():
            try:
                if cam.is_connected:
                    cam.disconnect()
            except BaseException as err:
                errors.append(err)
        if errors:
            raise errors[0]

    @check_if_not_connected
    def disconnect(self) -> None:
        self._connected = False
        live_robots.unregister(self)
        self._disconnect_all()
        logger.info("%s disconnected", self)

    @check_if_not_connected
    def reference_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Base-frame pose (position, rotation) that the next action's EE-frame delta is applied to."""
        return self.backend.reference_pose()

    def recover(self) -> None:
        """Clear arm errors and continue (e.g. after a collision stop that a person has checked)."""
        self.backend.recover()

    # ------------------------------------------------------------------ observation
    @check_if_not_connected
    def get_observation(self) -> dict[str, Any]:
        state = self.backend.read_state()
        self.last_state = state
        obs: dict[str, Any] = {}
        rpy = state_rpy(state.rotation, self.config.state_rpy_center)
        for key, value in zip(EE_POSE_KEYS, [*state.position, *rpy], strict=True):
            obs[key] = float(value)
        obs[GRIPPER_KEY] = float(state.gripper)
        obs.update(self.backend.read_images())
        cfg = self.config
        for name, cam in self.cameras.items():
            if name == cfg.wrist_camera:
                frame = cam.async_read()
                self._wrist_native_size = tuple(frame.shape[:2])
                obs[WRIST_KEY] = crop_and_resize(frame, cfg.wrist_crop, cfg.image_size)
                if cfg.depth_enabled:
                    raw = np.asarray(cam.read_depth())
                    # LeRobot's RealSense camera returns uint16 millimetres; floats are taken as metres.
                    scale = 0.001 if np.issubdtype(raw.dtype, np.integer) else 1.0
                    depth = raw.astype(np.float32) * scale
                    if depth.ndim == 2:
                        depth = depth[..., None]
                    focal = None if cfg.wrist_intrinsics is None else float(cfg.wrist_intrinsics[0][0])
                    obs[WRIST_DEPTH_KEY] = crop_and_resize(depth, cfg.wrist_crop, cfg.image_size, focal)
            else:
                obs[name] = cam.async_read()
        return obs

    # ------------------------------------------------------------------ action
    @staticmethod
    def _read_values(action: dict[str, Any], keys: tuple[str, ...]) -> np.ndarray:
        values = []
        for key in keys:
            try:
                v = float(action[key])
            except (TypeError, ValueError) as err:
                raise ValueError(f"action[{key!r}]={action[key]!r} is not a number") from err
            if not math.isfinite(v):
                raise ValueError(f"action[{key!r}]={v} is not finite")
            values.append(v)
        return np.asarray(values)

    def _parse_action(self, action: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, float]:
        """Return (dp, dR, gripper) from either key set (see the module docstring)."""
        keys = set(action)
        if GRIPPER_KEY not in keys:
            raise ValueError(f"action is missing {GRIPPER_KEY!r}; expected keys {list(ACTION_KEYS)}")
        gripper = float(self._read_values(action, (GRIPPER_KEY,))[0])
        if keys >= set(DELTA_KEYS):
            v = self._read_values(action, DELTA_KEYS)
            return v[:3], rpy_to_matrix(v[3:]), gripper
        if keys >= set(EE_POSE_KEYS):
            v = self._read_values(action, EE_POSE_KEYS)
            p, R = self.backend.reference_pose()
            dp, dR = relative_ee_delta(p, R, v[:3], rpy_to_matrix(v[3:]))
            return dp, dR, gripper
        missing = sorted(set(DELTA_KEYS) - keys)
        raise ValueError(
            f"action is missing {missing}; expected the EE-frame delta keys {list(ACTION_KEYS)} "
            f"(or an absolute pose {list(EE_POSE_KEYS)} + {GRIPPER_KEY!r}); got {sorted(keys)}"
        )

    def clip_delta(
        self, dp: np.ndarray, dR: np.ndarray, gripper: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Apply the per-step limits (per axis), the workspace box and the gripper range."""
        b = self.backend
        # Per axis, like the simulator (so sim and real data share one action semantics).
        dp = np.clip(np.asarray(dp, dtype=float), -b.max_translation, b.max_translation)
        rpy = np.clip(matrix_to_rpy(dR), -b.max_rotation, b.max_rotation)
        if b.workspace is not None:
            p, R = b.reference_pose()
            target = np.clip(p + R @ dp, b.workspace[0], b.workspace[1])
            dp = R.T @ (target - p)
        return dp, rpy_to_matrix(rpy), float(np.clip(gripper, 0.0, 1.0))

    @check_if_not_connected
    def send_action(self, action: dict[str, Any]) -> dict[str, float]:
        dp, dR, gripper = self.clip_delta(*self._parse_action(action))
        dp, dR, gripper = self.backend.send_ee_delta(dp, dR, gripper)
        values = [*np.asarray(dp, dtype=float), *matrix_to_rpy(dR), float(gripper)]
        return {k: float(v) for k, v in zip(ACTION_KEYS, values, strict=True)}
