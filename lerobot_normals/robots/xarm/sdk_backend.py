"""Real-arm backend: xarm-python-sdk, servo mode 1, host-side streaming servo thread.

Why a thread: the policy runs at 6 Hz, but ``set_servo_cartesian`` executes only the latest target
and must be streamed densely (UFACTORY: user-side interpolation). Each policy step sets a segment
from the pose currently commanded to the new goal (reference pose composed with the EE-frame delta);
the thread streams poses interpolated along that segment at ``servo_hz`` (linear position, slerp
rotation), so the arm moves smoothly and arrives at the goal at the end of the control period.

Units: the SDK is created with ``is_radian=True``, so positions are mm and angles radians; this module
converts to metres at its boundary and nowhere else.

Failures (the contract a robot user relies on): every SDK call goes through :meth:`SDKBackend._call`,
which raises :class:`~.errors.XArmSDKError` naming the call, its code and the controller's error. A
failure while the arm is streaming (a servo tick, reading the pose or the gripper, commanding the
gripper, or ``recover()`` itself) halts the arm: streaming stops, the controller is put in the stop
state (``set_state(4)``), and every later step raises the same error until :meth:`SDKBackend.recover`
succeeds (or, with ``auto_recover``, is tried once per step). A step therefore never runs on a pose or
gripper reading the backend could not get, and never silently does nothing.

Blocked arm: a step is composed onto the commanded goal, unless the last measurement was further than
``max_tracking_error`` from the servo target streamed *at the time of that measurement* (the arm is
blocked or was pushed); then it is composed onto the measured pose and the stream restarts there, so
commanded targets never run away from a blocked arm (see :meth:`SDKBackend.reference_pose`).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from lerobot_normals.geometry.pose import compose_ee_delta, interpolate_pose, matrix_to_rpy, rpy_to_matrix

from .backend import EEState
from .config_xarm import (
    SDK_DEFAULT_MAX_ROTATION,
    SDK_DEFAULT_MAX_TRANSLATION,
    SDK_DEFAULT_WORKSPACE_MAX,
    SDK_DEFAULT_WORKSPACE_MIN,
    XArmConfig,
)
from .errors import XArmError, XArmSDKError, XArmSDKNotInstalledError, split_return

logger = logging.getLogger(__name__)

MODE_POSITION = 0
MODE_SERVO = 1
STATE_MOTION = 0
STATE_STOP = 4
# clean_error / clean_warn return the controller's raw reply code, which carries the error (1) and
# warning (2) flags of the state the reply was sent in (xarm/x3/base.py: no _check_code there, unlike
# set_state or get_position). The flags are judged afterwards with get_err_warn_code instead.
_CLEAR_REPLY_CODES = (0, 1, 2)


def import_xarm_api() -> type:
    """Import ``XArmAPI`` lazily, so the plugin (and the sim backend) works without the SDK."""
    try:
        from xarm.wrapper import XArmAPI
    except ImportError as err:
        raise XArmSDKNotInstalledError(
            "robot.backend=sdk needs xarm-python-sdk, which is not installed: "
            "pip install 'lerobot_policy_normals[xarm]' (or pip install xarm-python-sdk). "
            "For the simulator use --robot.backend=sim."
        ) from err
    return XArmAPI


class SDKBackend:
    """xArm 7 + xArm Gripper through ``XArmAPI``; see the module docstring for the control scheme."""

    def __init__(self, config: XArmConfig, api_factory: Any = None):
        self.config = config
        self._api_factory = api_factory
        self.api: Any = None
        self.max_translation = config.max_translation or SDK_DEFAULT_MAX_TRANSLATION
        self.max_rotation = config.max_rotation or SDK_DEFAULT_MAX_ROTATION
        lo = config.workspace_min if config.workspace_min is not None else SDK_DEFAULT_WORKSPACE_MIN
        hi = config.workspace_max if config.workspace_max is not None else SDK_DEFAULT_WORKSPACE_MAX
        self.workspace = (np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))

        self._api_lock = threading.RLock()  # the SDK socket is shared by the servo thread and the caller
        self._seg_lock = threading.Lock()
        self._segment: tuple | None = None  # (p0, R0, p1, R1, t0, duration)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._fault: BaseException | None = None
        self._measured: EEState | None = None
        self._measured_target: np.ndarray | None = None  # servo target position when _measured was read
        self._gripper_cmd: float | None = None
        self.servo_ticks = 0  # number of servo targets streamed (diagnostics, tests)

    # ------------------------------------------------------------------ SDK call helpers
    def _call(self, name: str, *args, ok_codes: tuple[int, ...] = (0,), **kwargs) -> Any:
        """Call ``XArmAPI.<name>`` and raise :class:`XArmSDKError` on a code outside ``ok_codes``."""
        with self._api_lock:
            ret = getattr(self.api, name)(*args, **kwargs)
        code, value = split_return(ret)
        if code not in ok_codes:
            err, warn = self._controller_err_warn()
            raise XArmSDKError(name, code, err, warn)
        return value

    def _controller_err_warn(self) -> tuple[int, int]:
        try:
            with self._api_lock:
                code, value = split_return(self.api.get_err_warn_code())
            if code == 0 and value:
                return int(value[0]), int(value[1])
        except Exception:  # diagnostics only: never hide the original error
            logger.debug("get_err_warn_code failed", exc_info=True)
        return 0, 0

    def _settle(self) -> None:
        if self.config.mode_change_wait_s > 0:
            time.sleep(self.config.mode_change_wait_s)

    # ------------------------------------------------------------------ lifecycle
    @property
    def is_connected(self) -> bool:
        return self.api is not None and bool(getattr(self.api, "connected", True))

    def connect(self) -> None:
        factory = self._api_factory or import_xarm_api()
        self.api = factory(self.config.ip, is_radian=True, do_not_open=True)
        try:
            try:
                with self._api_lock:
                    self.api.connect()
            except Exception as err:  # the SDK raises a bare Exception('connect socket failed')
                raise XArmError(
                    f"could not connect to the xArm controller at {self.config.ip}: {err}. Check robot.ip, "
                    "the network cable and that the controller is powered on"
                ) from err
            if not getattr(self.api, "connected", False):
                raise XArmError(f"could not connect to the xArm controller at {self.config.ip}")
            self._prepare_arm()
            self._enter_servo_mode()
            self._start_servo_thread()
        except BaseException:
            try:  # leave the arm stopped; the original error is the one to report
                self.disconnect()
            except BaseException:
                logger.exception("xArm cleanup after a failed connect also failed")
            raise

    def _clear_errors(self) -> None:
        """Clear controller errors and warnings; raise if an error is still there afterwards.

        The clear calls' own reply codes may still carry the flags being cleared (see
        ``_CLEAR_REPLY_CODES``); ``get_err_warn_code`` is the judge. An error that does not clear (an
        emergency stop still pressed, a collision not yet released) raises naming it.
        """
        self._call("clean_error", ok_codes=_CLEAR_REPLY_CODES)
        self._call("clean_warn", ok_codes=_CLEAR_REPLY_CODES)
        value = self._call("get_err_warn_code")
        err, warn = (int(value[0]), int(value[1])) if value else (0, 0)
        if err:
            raise XArmSDKError("clean_error", 1, err, warn)
        if warn:
            logger.warning("xArm controller warning W%d is still set after clean_warn", warn)

    def _prepare_arm(self) -> None:
        """Clear stale errors, enable motors, write safety limits and set up the gripper (mode 0)."""
        cfg = self.config
        self._clear_errors()
        self._call("motion_enable", enable=True)
        self._call("set_mode", MODE_POSITION)
        self._call("set_state", STATE_MOTION)
        self._settle()
        self._call("set_collision_sensitivity", int(cfg.collision_sensitivity))
        self._call("set_reduced_max_tcp_speed", float(cfg.max_tcp_speed_mm_s))
        if cfg.fence:
            self._call("set_reduced_tcp_boundary", self.fence_boundary_mm())
            self._call("set_fence_mode", True)
        self._call("set_reduced_mode", True)
        self._call("set_gripper_mode", 0)
        self._call("set_gripper_enable", True)
        self._call("set_gripper_speed", float(cfg.gripper_speed))

    def fence_boundary_mm(self) -> list[int]:
        """Controller fence ``[x_max, x_min, y_max, y_min, z_max, z_min]`` in integer mm."""
        m = self.config.fence_margin
        lo, hi = self.workspace[0] - m, self.workspace[1] + m
        out: list[int] = []
        for axis in range(3):
            out += [int(round(hi[axis] * 1000.0)), int(round(lo[axis] * 1000.0))]
        return out

    def _enter_servo_mode(self) -> None:
        self._call("set_mode", MODE_SERVO)
        self._call("set_state", STATE_MOTION)
        self._settle()
        state = self._read_measured()
        with self._seg_lock:
            self._segment = (
                state.position,
                state.rotation,
                state.position,
                state.rotation,
                time.monotonic(),
                0.0,
            )
        self._measured_target = state.position.copy()  # the stream starts at the arm: no tracking error
        lo, hi = self.workspace
        if np.any(state.position < lo) or np.any(state.position > hi):
            logger.warning(
                "xArm TCP %s m is outside the workspace box %s..%s: steps will move it back inside",
                np.round(state.position, 3).tolist(),
                lo.tolist(),
                hi.tolist(),
            )

    def _start_servo_thread(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._servo_loop, name="xarm-servo", daemon=True)
        self._thread.start()

    def _stop_servo_thread(self) -> None:
        """Stop streaming and wait for the thread; from the servo thread itself (a fault), only signal it.

        The thread is forgotten only once joined, so a ``recover()`` racing a fault waits for the old
        thread's halt (its ``set_state(4)``) instead of starting a second stream beside it.
        """
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
            self._thread = None

    def disconnect(self) -> None:
        """Stop streaming, put the arm in the stop state, close the socket; runs to the end on errors."""
        self._stop_servo_thread()
        if self.api is None:
            return
        errors: list[BaseException] = []
        try:
            self._call("set_state", STATE_STOP)
        except BaseException as err:  # keep going: the socket must be closed regardless
            errors.append(err)
        try:
            with self._api_lock:
                self.api.disconnect()
        except BaseException as err:
            errors.append(err)
        self.api = None
        self._segment = None
        self._gripper_cmd = None
        if errors:
            raise XArmError(f"xArm disconnect did not complete cleanly: {errors[0]}") from errors[0]

    def recover(self) -> None:
        """Clear controller errors and warnings, re-enable motion and re-enter servo mode in place.

        If any step fails the arm is halted (stop state) and an :class:`XArmError` naming the failed
        call and its code is raised; steps keep raising it until a later ``recover()`` succeeds.
        """
        if self.api is None:
            raise XArmError("xArm recover() needs a connected arm: call connect() first")
        self._stop_servo_thread()
        try:
            self._clear_errors()
            self._call("motion_enable", enable=True)
            self._enter_servo_mode()
        except Exception as err:
            failure = XArmError(
                f"xArm recover() failed: {err}. The arm was left stopped (state 4); fix the cause, then call "
                "recover() again"
            )
            self._halt(failure)
            raise failure from err
        self._fault = None
        self._gripper_cmd = None
        self._start_servo_thread()
        logger.info("xArm recovered: errors cleared, servo mode re-entered at the measured pose")

    def _halt(self, err: BaseException) -> None:
        """Stop streaming, put the arm in the stop state and keep ``err`` as the fault later steps raise.

        Best effort on the stop command (the link may be what failed): its own failure is logged, never
        raised over ``err``. Safe to call from the servo thread.
        """
        self._stop_servo_thread()
        try:
            with self._api_lock:
                code, _ = split_return(self.api.set_state(STATE_STOP))
            if code != 0:
                logger.error(
                    "xArm set_state(4) after %s returned code %d: the arm may not be stopped", err, code
                )
        except Exception:
            logger.exception("xArm set_state(4) after %s failed: the arm may not be stopped", err)
        self._fault = err

    def _check_fault(self) -> None:
        if self._fault is None:
            return
        if self.config.auto_recover:
            logger.warning("xArm servo loop failed (%s); auto_recover is on, recovering", self._fault)
            self.recover()
            return
        raise self._fault

    # ------------------------------------------------------------------ servo loop
    def _servo_target(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        with self._seg_lock:
            p0, R0, p1, R1, t0, duration = self._segment
        alpha = 1.0 if duration <= 0 else (now - t0) / duration
        return interpolate_pose(p0, R0, p1, R1, alpha)

    def _servo_loop(self) -> None:
        period = 1.0 / self.config.servo_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            p, R = self._servo_target(time.monotonic())
            pose = [*(p * 1000.0).tolist(), *matrix_to_rpy(R).tolist()]
            try:
                self._call("set_servo_cartesian", pose, is_radian=True)
            except Exception as err:
                logger.error("xArm servo loop stopped: %s", err)
                self._halt(err)
                return
            self.servo_ticks += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()

    # ------------------------------------------------------------------ backend interface
    def _read_measured(self) -> EEState:
        target_before = self._servo_target(time.monotonic())[0] if self._segment is not None else None
        pose = self._call("get_position", is_radian=True)
        try:
            pose_mm_rad = np.asarray(pose, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            pose_mm_rad = np.zeros(0)
        if pose_mm_rad.size < 6 or not np.all(np.isfinite(pose_mm_rad[:6])):
            raise XArmError(
                f"xArm SDK call get_position returned code 0 with {pose!r}; expected 6 finite numbers "
                "[x, y, z (mm), roll, pitch, yaw (rad)]. Check the controller firmware and the SDK version"
            )
        pulses = self._call("get_gripper_position")
        if pulses is None:
            # xarm/x3/gripper.py returns (0, None) when the gripper's error register could not be read.
            raise XArmError(
                "xArm SDK call get_gripper_position returned code 0 with no position (None): the SDK does this "
                "when the gripper's error register cannot be read over RS-485. Check the gripper cable and its "
                "error (get_gripper_err_code in UFACTORY Studio), then call XArm.recover()"
            )
        cfg = self.config
        gripper = (float(pulses) - cfg.gripper_open_pulse) / (
            cfg.gripper_closed_pulse - cfg.gripper_open_pulse
        )
        state = EEState(
            position=pose_mm_rad[:3] / 1000.0,
            rotation=rpy_to_matrix(pose_mm_rad[3:6]),
            gripper=float(np.clip(gripper, 0.0, 1.0)),
        )
        self._measured = state
        self._measured_target = target_before
        return state

    def read_state(self) -> EEState:
        self._check_fault()
        try:
            return self._read_measured()
        except Exception as err:
            self._halt(err)
            raise

    def read_images(self) -> dict[str, np.ndarray]:
        return {}

    def _tracking_lost(self) -> bool:
        """Whether the last measurement was further than ``max_tracking_error`` from the target streamed then.

        Compared with the target *at measurement time*, not with the segment's goal: in LeRobot's loops
        the observation is read before the running segment has arrived (the step is sent part-way into
        the control period), so a goal comparison would flag every step, and a comparison gated on
        arrival would flag none.
        """
        m, target = self._measured, self._measured_target
        return (
            m is not None
            and target is not None
            and float(np.linalg.norm(m.position - target)) > self.config.max_tracking_error
        )

    def reference_pose(self) -> tuple[np.ndarray, np.ndarray]:
        if self._segment is None:
            raise XArmError("xArm reference_pose() needs a connected arm: call connect() first")
        if self._tracking_lost():  # blocked or pushed: composing onto the goal would wind targets up
            return self._measured.position, self._measured.rotation
        with self._seg_lock:
            _, _, p_goal, R_goal, _, _ = self._segment
        return p_goal, R_goal

    def send_ee_delta(
        self, dp: np.ndarray, dR: np.ndarray, gripper: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        self._check_fault()
        cfg = self.config
        if self._gripper_cmd is None or abs(gripper - self._gripper_cmd) > cfg.gripper_deadband:
            pulses = cfg.gripper_open_pulse + gripper * (cfg.gripper_closed_pulse - cfg.gripper_open_pulse)
            try:  # before the arm segment: a failed gripper command must not leave the arm moving
                self._call("set_gripper_position", float(pulses), wait=False, speed=float(cfg.gripper_speed))
            except Exception as err:
                self._halt(err)
                raise
            self._gripper_cmd = gripper
        rebase = self._tracking_lost()
        base_p, base_R = self.reference_pose()
        goal_p, goal_R = compose_ee_delta(base_p, base_R, dp, dR)
        now = time.monotonic()
        # Re-based: restart the stream at the arm, so the target stops pushing into whatever blocks it.
        start_p, start_R = (base_p, base_R) if rebase else self._servo_target(now)
        with self._seg_lock:
            self._segment = (start_p, start_R, goal_p, goal_R, now, 1.0 / cfg.fps)
        if rebase:
            logger.warning(
                "xArm TCP is %.1f mm from its streamed target (> max_tracking_error=%.1f mm): blocked or "
                "pushed; this step starts from the measured pose",
                1000.0 * float(np.linalg.norm(self._measured.position - self._measured_target)),
                1000.0 * cfg.max_tracking_error,
            )
            self._measured_target = None  # one re-base per measurement
        return dp, dR, gripper
