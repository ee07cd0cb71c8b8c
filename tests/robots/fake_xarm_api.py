"""A stand-in for ``xarm.wrapper.XArmAPI``: records calls, returns scripted codes, can fail.

Only the calls the SDK backend uses exist, with the real signatures' relevant parameters, so a typo or
an unexpected call in the backend fails loudly (AttributeError) instead of passing silently.
Units follow the real SDK created with ``is_radian=True``: mm and radians.
"""

from __future__ import annotations

import math
import threading


class FakeXArmAPI:
    instances: list[FakeXArmAPI] = []

    def __init__(self, port=None, is_radian=False, do_not_open=False, **kwargs):
        self.port = port
        self.is_radian = is_radian
        self.do_not_open = do_not_open
        self.calls: list[tuple[str, tuple, dict]] = []
        self.scripted: dict[str, list[int]] = {}  # name -> codes returned by the next calls
        self.raise_on: dict[str, BaseException] = {}
        self.connected = False
        self.connect_ok = True
        self.pose = [400.0, 0.0, 300.0, math.pi, 0.0, 0.0]  # mm, rad (tool pointing down)
        self.gripper_pulses = 850.0
        self.error_code = 0
        self.warn_code = 0
        self.mode = 0
        self.state = 0
        self._lock = threading.Lock()
        FakeXArmAPI.instances.append(self)

    # -------------------------------------------------------------- helpers for tests
    def script(self, name: str, *codes: int) -> None:
        self.scripted.setdefault(name, []).extend(codes)

    def names(self, exclude: tuple[str, ...] = ("set_servo_cartesian", "get_position", "get_gripper_position")):
        with self._lock:
            return [c[0] for c in self.calls if c[0] not in exclude]

    def calls_to(self, name: str) -> list[tuple[tuple, dict]]:
        with self._lock:
            return [(a, k) for n, a, k in self.calls if n == name]

    def _record(self, name: str, *args, **kwargs) -> int:
        with self._lock:
            self.calls.append((name, args, kwargs))
            if name in self.raise_on:
                raise self.raise_on[name]
            codes = self.scripted.get(name)
            if codes:
                return codes.pop(0)
            # Like the real SDK: every call on a closed connection returns -1.
            return 0 if self.connected or name in ("connect", "disconnect") else -1

    # -------------------------------------------------------------- XArmAPI surface
    def connect(self, port=None, baudrate=None, timeout=None, axis=None, **kwargs):
        self._record("connect")
        self.connected = self.connect_ok

    def disconnect(self):
        self._record("disconnect")
        self.connected = False

    def clean_warn(self):
        code = self._record("clean_warn")
        if code == 0:
            self.warn_code = 0
        return code

    def clean_error(self):
        code = self._record("clean_error")
        if code == 0:
            self.error_code = 0
        return code

    def motion_enable(self, enable=True, servo_id=None):
        return self._record("motion_enable", enable=enable)

    def set_mode(self, mode=0, detection_param=0):
        code = self._record("set_mode", mode)
        if code == 0:
            self.mode = mode
        return code

    def set_state(self, state=0):
        code = self._record("set_state", state)
        if code == 0:
            self.state = state
        return code

    def get_err_warn_code(self, show=False, lang="en"):
        if not self.connected:
            return -1, [0, 0]
        return 0, [self.error_code, self.warn_code]

    def set_collision_sensitivity(self, value, wait=True):
        return self._record("set_collision_sensitivity", value)

    def set_reduced_max_tcp_speed(self, speed):
        return self._record("set_reduced_max_tcp_speed", speed)

    def set_reduced_tcp_boundary(self, boundary):
        return self._record("set_reduced_tcp_boundary", list(boundary))

    def set_fence_mode(self, on):
        # The real SDK returns the raw response list here, not an int.
        return [self._record("set_fence_mode", on), 0]

    def set_reduced_mode(self, on):
        return self._record("set_reduced_mode", on)

    def set_gripper_mode(self, mode, **kwargs):
        return self._record("set_gripper_mode", mode)

    def set_gripper_enable(self, enable, **kwargs):
        return self._record("set_gripper_enable", enable)

    def set_gripper_speed(self, speed, **kwargs):
        return self._record("set_gripper_speed", speed)

    def set_gripper_position(self, pos, wait=False, speed=None, auto_enable=False, timeout=None, **kwargs):
        code = self._record("set_gripper_position", pos, wait=wait, speed=speed)
        if code == 0:
            self.gripper_pulses = float(pos)
        return code

    def get_gripper_position(self, **kwargs):
        code = self._record("get_gripper_position")
        return code, (self.gripper_pulses if code == 0 else None)

    def get_position(self, is_radian=None):
        code = self._record("get_position", is_radian=is_radian)
        return code, (list(self.pose) if code == 0 else None)

    def set_servo_cartesian(self, mvpose, speed=None, mvacc=None, mvtime=0, is_radian=None, is_tool_coord=False, **kw):
        code = self._record("set_servo_cartesian", list(mvpose), is_radian=is_radian, is_tool_coord=is_tool_coord)
        if code == 0:
            if self.mode != 1:
                return 9  # "state is not ready to move": servo commands need mode 1
            self.pose = [float(v) for v in mvpose]
        elif code == 1:
            self.error_code = self.error_code or 31
        return code
