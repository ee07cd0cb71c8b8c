"""``VRTeleop``: controller/tracker poses -> the xArm's EE-frame delta actions.

Clutch semantics (as in OpenTeach / LeRobot's XR examples): on the press edge the teleop latches the
device pose and the robot's current tool pose; while held, the arm's target is the engage tool pose
moved by the device's motion since engage (axis-remapped into the robot base frame, scaled):
``p = p_ee0 + s_t * A (p_vr - p_vr0)`` and ``R = exp(s_r * log(A R_vr R_vr0^T A^T)) R_ee0``.
Each step emits the tool-frame delta from the robot's reference pose to that target, clipped to the
per-step limits; it is absolute tracking relative to engage, so dropped steps do not accumulate drift.
Released clutch, tracking loss or a silent sender (watchdog) -> zero motion, gripper held.

Watchdog: every ``get_action`` more than ``timeout_s`` (default 0.15 s) after the newest accepted
packet emits zero motion and disengages, so the teleop stops commanding motion within 200 ms of the
stream's loss; a step the robot already received still runs to its end (at most one control period).
Time comes from an injectable ``clock`` (``time.monotonic`` by default; tests use a fake one).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from lerobot.utils.decorators import check_if_already_connected, check_if_not_connected

from lerobot_normals.geometry.pose import (
    compose_ee_delta,
    matrix_to_rotvec,
    matrix_to_rpy,
    quat_xyzw_to_matrix,
    relative_ee_delta,
    rotvec_to_matrix,
    rpy_to_matrix,
)

from ..common import XArmActionTeleoperator, delta_to_action, lookup_robot
from .config_vr import VRTeleopConfig, axis_map_matrix
from .protocol import UDPReceiver, ZMQReceiver

logger = logging.getLogger(__name__)


class VRTeleop(XArmActionTeleoperator):
    """Clutch-based VR teleoperation emitting ``delta_*.pos`` + ``gripper.pos``."""

    config_class = VRTeleopConfig
    name = "vr"

    def __init__(self, config: VRTeleopConfig, clock: Callable[[], float] | None = None):
        super().__init__(config)
        self.config = config
        self.clock = clock if clock is not None else time.monotonic
        self.A = axis_map_matrix(config.axis_map)
        self.receiver: UDPReceiver | ZMQReceiver | None = None
        self._engaged = False
        self._vr0: tuple[np.ndarray, np.ndarray] | None = None
        self._ee0: tuple[np.ndarray, np.ndarray] | None = None
        self._gripper = 0.0
        self._estimate: tuple[np.ndarray, np.ndarray] | None = None  # own tool pose without a robot
        self._warned: set[str] = set()
        self.status = "idle"  # idle | engaged | released | stale | invalid (for logs and tests)

    @property
    def is_connected(self) -> bool:
        return self.receiver is not None

    @property
    def port(self) -> int | None:
        """The bound UDP port (useful with port=0)."""
        return getattr(self.receiver, "port", None)

    @check_if_already_connected
    def connect(self, calibrate: bool = True) -> None:
        cfg = self.config
        restart = max(1.0, 4 * cfg.timeout_s)
        if cfg.transport == "udp":
            self.receiver = UDPReceiver(cfg.host, cfg.port, cfg.device, restart, clock=self.clock)
            logger.info(
                "VR teleop listening on udp://%s:%d for device %r", cfg.host, self.receiver.port, cfg.device
            )
        else:
            self.receiver = ZMQReceiver(cfg.zmq_address, cfg.zmq_topic, cfg.device, restart, clock=self.clock)
            logger.info("VR teleop subscribed to %s for device %r", cfg.zmq_address, cfg.device)
        self.receiver.start()

    @check_if_not_connected
    def disconnect(self) -> None:
        self.receiver.stop()
        self.receiver = None
        self._engaged = False

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        pass

    def _warn_once(self, key: str, msg: str, *args) -> None:
        if key not in self._warned:
            self._warned.add(key)
            logger.warning(msg, *args)

    def _current_tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        robot = lookup_robot(self.config.robot_id)
        if robot is not None and robot.is_connected:
            return robot.reference_pose()
        self._warn_once(
            "no-robot",
            "VR teleop: no connected xarm robot in this process; expressing motion in an estimated tool "
            "frame starting at rpy=%s",
            self.config.assumed_tool_rpy,
        )
        if self._estimate is None:
            self._estimate = (np.zeros(3), rpy_to_matrix(self.config.assumed_tool_rpy))
        return self._estimate

    def _hold(self, status: str) -> dict[str, float]:
        self._engaged = False
        self.status = status
        return delta_to_action(np.zeros(3), np.eye(3), self._gripper)

    @check_if_not_connected
    def get_action(self) -> dict[str, float]:
        cfg = self.config
        msg, recv_t = self.receiver.latest()
        if msg is None:
            return self._hold("idle")
        if self.clock() - recv_t > cfg.timeout_s:
            if self._engaged:
                logger.warning("VR teleop: no packet for %.2f s, stopping motion (watchdog)", cfg.timeout_s)
            return self._hold("stale")
        self._gripper = (
            msg.trigger if cfg.gripper_threshold is None else float(msg.trigger > cfg.gripper_threshold)
        )
        if not msg.valid:
            return self._hold("invalid")
        if not msg.clutch:
            return self._hold("released")

        p_vr, R_vr = msg.pos, quat_xyzw_to_matrix(msg.quat)
        p_cur, R_cur = self._current_tool_pose()
        if not self._engaged:
            self._engaged = True
            self._vr0 = (p_vr.copy(), R_vr.copy())
            self._ee0 = (np.asarray(p_cur).copy(), np.asarray(R_cur).copy())
        self.status = "engaged"

        A = self.A
        dp_base = cfg.translation_scale * (A @ (p_vr - self._vr0[0]))
        dR_base = A @ (R_vr @ self._vr0[1].T) @ A.T
        dR_base = rotvec_to_matrix(cfg.rotation_scale * matrix_to_rotvec(dR_base))
        p_target = self._ee0[0] + dp_base
        R_target = dR_base @ self._ee0[1]

        dp, dR = relative_ee_delta(p_cur, R_cur, p_target, R_target)
        dp = np.clip(dp, -cfg.max_translation, cfg.max_translation)
        dR = rpy_to_matrix(np.clip(matrix_to_rpy(dR), -cfg.max_rotation, cfg.max_rotation))
        if self._estimate is not None:
            self._estimate = compose_ee_delta(*self._estimate, dp, dR)
        return delta_to_action(dp, dR, self._gripper)
