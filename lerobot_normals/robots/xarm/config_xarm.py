"""``--robot.type=xarm``: UFACTORY xArm 7 + xArm Gripper + wrist camera, EE-frame delta actions.

One config for both backends: ``backend=sdk`` drives the real arm through xarm-python-sdk,
``backend=sim`` drives the MuJoCo insertion suite. Fields left at ``None`` take a per-backend default
(resolved by the backend), so ``--robot.type=xarm --robot.backend=sim`` alone is a working robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot.cameras import CameraConfig
from lerobot.robots.config import RobotConfig

from lerobot_normals.constants import XARM_ACTION_NAMES, XARM_EE_POSE_NAMES, XARM_STATE_NAMES
from lerobot_normals.geometry.pose import STATE_RPY_CENTER

# Feature names shared with the sim suite's datasets (one definition, lerobot_normals/constants.py).
EE_POSE_KEYS: tuple[str, ...] = XARM_EE_POSE_NAMES
GRIPPER_KEY = XARM_STATE_NAMES[-1]
STATE_KEYS: tuple[str, ...] = XARM_STATE_NAMES
DELTA_KEYS: tuple[str, ...] = XARM_ACTION_NAMES[:-1]
ACTION_KEYS: tuple[str, ...] = XARM_ACTION_NAMES
WRIST_KEY = "wrist"
WRIST_DEPTH_KEY = "wrist_depth"

BACKENDS = ("sdk", "sim")

# Defaults for the real arm (robot base frame, metres): a conservative table-top box in front of the
# arm, 2 cm and ~5.7 deg per 6 Hz step (12 cm/s, 34 deg/s).
SDK_DEFAULT_WORKSPACE_MIN = (0.20, -0.35, 0.05)
SDK_DEFAULT_WORKSPACE_MAX = (0.65, 0.35, 0.55)
SDK_DEFAULT_MAX_TRANSLATION = 0.02
SDK_DEFAULT_MAX_ROTATION = 0.1


@RobotConfig.register_subclass("xarm")
@dataclass
class XArmConfig(RobotConfig):
    # "sdk": real arm through xarm-python-sdk (optional extra `xarm`); "sim": MuJoCo insertion suite.
    backend: str = "sdk"
    # Controller IP, required for backend=sdk.
    ip: str | None = None

    # LeRobot camera configs (backend=sdk only; the simulator renders its own wrist camera).
    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    # Which camera is the wrist fisheye: it is cropped by `wrist_crop` then resized to image_size.
    wrist_camera: str = "wrist"
    # Fractions cut from (left, top, right, bottom) of the wrist frame before resizing (the paper's
    # fisheye setup drops the right 20 %, where the gripper housing fills the view).
    wrist_crop: tuple[float, float, float, float] = (0.0, 0.0, 0.2, 0.0)
    image_size: int = 128
    # The wrist camera's lens and calibration at its native resolution, before the crop (backend=sdk):
    # model "pinhole" | "equidistant" | "opencv_fisheye" (cv2.fisheye.calibrate's K, and D = k1..k4 as
    # wrist_distortion). None: unknown. The robot publishes the camera of the image it actually emits,
    # after wrist_crop and the resize (`XArm.wrist_camera_info`, logged on connect); in sim it is the
    # simulator's equidistant fisheye and these are ignored.
    wrist_camera_model: str = "pinhole"
    wrist_intrinsics: list[list[float]] | None = None
    wrist_distortion: list[float] | None = None
    # Publish `wrist_depth` (H, W, 1) metres. None: always in sim; in sdk when the wrist camera has
    # use_depth=True (e.g. an intelrealsense camera).
    use_depth: bool | None = None

    # Policy / record rate. The servo loop interpolates between these steps.
    fps: int = 6
    # Observed roll/pitch/yaw are reported within pi of this orientation (rad), so the state is continuous
    # around the working pose. Default: the tool pointing down (roll pi), where the controller's own
    # angles flip between +pi and -pi. Set it to your task's nominal tool orientation.
    state_rpy_center: tuple[float, float, float] = STATE_RPY_CENTER
    # Host-side servo streaming rate (set_servo_cartesian in servo mode 1), backend=sdk.
    servo_hz: float = 100.0

    # Safety. Workspace box on the TCP position in the robot base frame (metres). None: sdk uses a
    # conservative default box, sim leaves bounds to the simulator.
    workspace_min: tuple[float, float, float] | None = None
    workspace_max: tuple[float, float, float] | None = None
    # Largest translation (m) and rotation (rad) per control step, per axis / per roll-pitch-yaw
    # component, as the simulator clips. None: the simulator's limits (0.02 m, 0.15 rad) in sim,
    # 0.02 m / 0.1 rad on the real arm.
    max_translation: float | None = None
    max_rotation: float | None = None

    # Gripper: action/observation 0 = open .. 1 = closed, mapped linearly to xArm Gripper pulses.
    gripper_open_pulse: float = 850.0
    gripper_closed_pulse: float = 0.0
    gripper_speed: float = 5000.0  # r/min
    gripper_deadband: float = 0.01  # only re-send the gripper target when it changes by more

    # Real-arm safety settings written on connect.
    max_tcp_speed_mm_s: float = 250.0  # reduced-mode TCP speed limit
    fence: bool = True  # controller-side safety boundary = workspace box grown by fence_margin
    fence_margin: float = 0.03
    collision_sensitivity: int = 3  # 0 (off) .. 5
    # Re-base a new step on the measured pose when the commanded goal is further away than this (m),
    # so a blocked arm does not wind up targets.
    max_tracking_error: float = 0.01
    # Settle time after mode/state changes, as in UFACTORY's examples.
    mode_change_wait_s: float = 0.2
    # On an SDK error during a step: recover (clean error, re-enable, servo mode) once and go on.
    # Off by default: a collision or fence stop should be looked at by a person.
    auto_recover: bool = False

    # Simulator (backend=sim).
    sim_task: str | None = None  # None: the simulator's default task
    sim_appearance: str = "train"
    sim_render_profile: str = "fast"
    sim_geometry_shift: bool = False
    sim_seed: int | None = None
    # Reset the scene after the task has been solved for this long (s, sim time), so that
    # lerobot-record's consecutive episodes start fresh. <= 0 disables.
    sim_reset_after_success_s: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        if self.backend not in BACKENDS:
            raise ValueError(f"robot.backend={self.backend!r} is not supported; expected one of {BACKENDS}")
        if self.backend == "sdk" and not self.ip:
            raise ValueError("robot.ip is required for robot.backend=sdk (the xArm controller's IP address)")
        if self.backend == "sim" and self.cameras:
            raise ValueError(
                f"robot.cameras={list(self.cameras)} is not supported with robot.backend=sim: the simulator "
                "renders the wrist camera itself; leave robot.cameras empty"
            )
        if self.fps <= 0:
            raise ValueError(f"robot.fps={self.fps} must be > 0")
        if len(self.state_rpy_center) != 3 or not all(math.isfinite(float(a)) for a in self.state_rpy_center):
            raise ValueError(
                f"robot.state_rpy_center={self.state_rpy_center} must be 3 finite angles in radians"
            )
        if self.servo_hz < self.fps:
            raise ValueError(f"robot.servo_hz={self.servo_hz} must be >= robot.fps={self.fps}")
        if self.image_size <= 0:
            raise ValueError(f"robot.image_size={self.image_size} must be > 0")
        if len(self.wrist_crop) != 4 or not all(0.0 <= c < 1.0 for c in self.wrist_crop):
            raise ValueError(f"robot.wrist_crop={self.wrist_crop} must be 4 fractions in [0, 1)")
        if self.wrist_crop[0] + self.wrist_crop[2] >= 1.0 or self.wrist_crop[1] + self.wrist_crop[3] >= 1.0:
            raise ValueError(f"robot.wrist_crop={self.wrist_crop} crops the whole image away")
        self._check_wrist_camera()
        if (self.workspace_min is None) != (self.workspace_max is None):
            raise ValueError("robot.workspace_min and robot.workspace_max must be given together")
        if self.workspace_min is not None:
            if len(self.workspace_min) != 3 or len(self.workspace_max) != 3:
                raise ValueError("robot.workspace_min/max must have 3 values (x, y, z) in metres")
            if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max, strict=True)):
                raise ValueError(
                    f"robot.workspace_min={self.workspace_min} must be below workspace_max={self.workspace_max}"
                )
        for name in ("max_translation", "max_rotation"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f"robot.{name}={value} must be > 0")
        if self.gripper_open_pulse == self.gripper_closed_pulse:
            raise ValueError("robot.gripper_open_pulse and gripper_closed_pulse must differ")
        if not 0 <= self.collision_sensitivity <= 5:
            raise ValueError(f"robot.collision_sensitivity={self.collision_sensitivity} must be in 0..5")
        if self.use_depth and self.backend == "sdk":
            cam = self.cameras.get(self.wrist_camera)
            if cam is None or not getattr(cam, "use_depth", False):
                raise ValueError(
                    f"robot.use_depth=true needs a depth-capable wrist camera robot.cameras.{self.wrist_camera} "
                    "with use_depth=true (e.g. type: intelrealsense)"
                )

    def _check_wrist_camera(self) -> None:
        from lerobot_normals.normals.cameras import Camera, check_camera_model

        try:
            check_camera_model(self.wrist_camera_model).check_coefficients(self.wrist_distortion)
            if self.wrist_intrinsics is not None:
                cam = self.cameras.get(self.wrist_camera)
                size = (getattr(cam, "height", None), getattr(cam, "width", None))
                Camera(
                    self.wrist_camera_model,
                    self.wrist_intrinsics,
                    tuple(self.wrist_distortion or ()),
                    *(size if None not in size else (None, None)),
                )
        except ValueError as err:
            raise ValueError(
                f"robot.wrist_camera_model / wrist_intrinsics / wrist_distortion: {err}"
            ) from err

    @property
    def depth_enabled(self) -> bool:
        if self.use_depth is not None:
            return self.use_depth
        if self.backend == "sim":
            return True
        cam = self.cameras.get(self.wrist_camera)
        return bool(cam is not None and getattr(cam, "use_depth", False))
