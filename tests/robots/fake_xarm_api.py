"""A stand-in for ``xarm.wrapper.XArmAPI``: records calls, returns scripted codes, can fail.

Only the calls the SDK backend uses exist, with the real signatures' relevant parameters, so a typo or
an unexpected call in the backend fails loudly (AttributeError) instead of passing silently.
Units follow the real SDK created with ``is_radian=True``: mm and radians.

Return conventions are those of xarm-python-sdk 1.18 (read in its source, checked against it by
tests/robots/test_xarm_sdk_real_api.py):

* setters return an int code, getters ``(code, value)``; ``set_fence_mode`` returns the raw reply
  list ``[code, ...]`` (xarm/x3/xarm.py);
* on a closed connection every call returns -1, getters ``(-1, 'xArm is not connect')``
  (xarm/x3/decorator.py ``xarm_is_connected``);
* ``connect`` raises ``Exception('connect socket failed')`` when the controller cannot be reached
  (xarm/x3/base.py), it does not return a code;
* calls that pass the controller's reply code through unchecked (``clean_error``, ``clean_warn``,
  ``set_collision_sensitivity``, ``set_reduced_*``, ``set_fence_mode``) return 1 while an error is
  flagged and 2 while a warning is, even when the command itself was accepted; the others map those
  flags to 0 (``_check_code`` in xarm/x3/base.py);
* ``get_gripper_position`` returns ``(0, None)`` when the gripper's error register cannot be read,
  and a bare int 102 when the gripper has an error (xarm/x3/gripper.py); script those with
  :meth:`FakeXArmAPI.reply`.
"""

from __future__ import annotations

import inspect
import math
import threading
from typing import Any

NOT_CONNECTED = (-1, "xArm is not connect")  # what the real getters return on a closed connection

# The calls whose reply code carries the controller's error / warning flags (see the module docstring).
RAW_REPLY_CALLS = frozenset(
    {
        "clean_error",
        "clean_warn",
        "set_collision_sensitivity",
        "set_reduced_max_tcp_speed",
        "set_reduced_tcp_boundary",
        "set_fence_mode",
        "set_reduced_mode",
    }
)


class FakeXArmAPI:
    instances: list[FakeXArmAPI] = []
    # test helpers and state, not part of the XArmAPI surface (the conformance test skips these)
    HELPERS = frozenset({"script", "reply", "names", "calls_to", "sdk_surface"})

    def __init__(self, port=None, is_radian=False, do_not_open=False, **kwargs):
        self.port = port
        self.is_radian = is_radian
        self.do_not_open = do_not_open
        self.calls: list[tuple[str, tuple, dict]] = []
        # every call of the XArmAPI surface exactly as the backend made it (positional and keyword)
        self.received: list[tuple[str, tuple, dict]] = []
        self.scripted: dict[str, list[int]] = {}  # name -> codes returned by the next calls
        self.replies: dict[str, list[Any]] = {}  # name -> raw return values of the next calls
        self.raise_on: dict[str, BaseException] = {}
        self.connected = False
        self.connect_ok = True
        self.pose = [400.0, 0.0, 300.0, math.pi, 0.0, 0.0]  # mm, rad (tool pointing down)
        self.gripper_pulses = 850  # the real SDK reports whole pulses (an int)
        self.error_code = 0
        self.warn_code = 0
        self.sticky_error = False  # an error clean_error cannot clear (emergency stop still pressed)
        self.blocked = False  # servo targets are accepted but the arm does not move (an obstacle)
        self.mode = 0
        self.state = 0
        self._lock = threading.Lock()
        FakeXArmAPI.instances.append(self)

    @classmethod
    def sdk_surface(cls) -> list[str]:
        """The XArmAPI methods this fake implements (everything public that is not a test helper)."""
        return sorted(
            n for n, v in vars(cls).items() if callable(v) and not n.startswith("_") and n not in cls.HELPERS
        )

    def __getattribute__(self, name: str):
        attr = object.__getattribute__(self, name)
        if name.startswith("_") or name in FakeXArmAPI.HELPERS or not callable(attr):
            return attr
        received = object.__getattribute__(self, "received")

        def recorded(*args, **kwargs):
            received.append((name, args, kwargs))
            return attr(*args, **kwargs)

        return recorded

    # -------------------------------------------------------------- helpers for tests
    def script(self, name: str, *codes: int) -> None:
        self.scripted.setdefault(name, []).extend(codes)

    def reply(self, name: str, *values: Any) -> None:
        """The next calls of ``name`` return these values verbatim (after being recorded)."""
        self.replies.setdefault(name, []).extend(values)

    def names(
        self, exclude: tuple[str, ...] = ("set_servo_cartesian", "get_position", "get_gripper_position")
    ):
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

    def _raw_reply(self, code: int) -> int:
        """A raw-reply call's code: the command's own, else the controller's error (1) / warning (2) flag."""
        if code != 0:
            return code
        return 1 if self.error_code else 2 if self.warn_code else 0

    def _scripted_reply(self, name: str) -> tuple[bool, Any]:
        values = self.replies.get(name)
        if values:
            return True, values.pop(0)
        return False, None

    # -------------------------------------------------------------- XArmAPI surface
    def connect(self, port=None, baudrate=None, timeout=None, axis=None, **kwargs):
        self._record("connect")
        if not self.connect_ok:
            raise Exception("connect socket failed")  # what xarm/x3/base.py raises
        self.connected = True

    def disconnect(self):
        self._record("disconnect")
        self.connected = False

    def clean_warn(self):
        code = self._record("clean_warn")
        if code == 0:
            self.warn_code = 0
        return self._raw_reply(code)

    def clean_error(self):
        code = self._record("clean_error")
        if code == 0 and not self.sticky_error:
            self.error_code = 0
        return self._raw_reply(code)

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
            return NOT_CONNECTED
        return 0, [self.error_code, self.warn_code]

    def set_collision_sensitivity(self, value, wait=True):
        return self._raw_reply(self._record("set_collision_sensitivity", value))

    def set_reduced_max_tcp_speed(self, speed):
        return self._raw_reply(self._record("set_reduced_max_tcp_speed", speed))

    def set_reduced_tcp_boundary(self, boundary):
        return self._raw_reply(self._record("set_reduced_tcp_boundary", list(boundary)))

    def set_fence_mode(self, on):
        code = self._raw_reply(self._record("set_fence_mode", on))
        if not self.connected:
            return code  # the SDK's not-connected decorator answers first, with an int
        return [code, 0]  # connected, the real SDK returns the raw response list here, not an int

    def set_reduced_mode(self, on):
        return self._raw_reply(self._record("set_reduced_mode", on))

    def set_gripper_mode(self, mode, **kwargs):
        return self._record("set_gripper_mode", mode)

    def set_gripper_enable(self, enable, **kwargs):
        return self._record("set_gripper_enable", enable)

    def set_gripper_speed(self, speed, **kwargs):
        return self._record("set_gripper_speed", speed)

    def set_gripper_position(self, pos, wait=False, speed=None, auto_enable=False, timeout=None, **kwargs):
        code = self._record("set_gripper_position", pos, wait=wait, speed=speed)
        if code == 0:
            self.gripper_pulses = int(round(pos))
        return code

    def get_gripper_position(self, **kwargs):
        code = self._record("get_gripper_position")
        scripted, value = self._scripted_reply("get_gripper_position")
        if scripted:
            return value
        if code == -1:
            return NOT_CONNECTED
        return code, (self.gripper_pulses if code == 0 else None)

    def get_position(self, is_radian=None):
        code = self._record("get_position", is_radian=is_radian)
        scripted, value = self._scripted_reply("get_position")
        if scripted:
            return value
        if code == -1:
            return NOT_CONNECTED
        return code, list(self.pose)  # the real SDK returns its cached pose with a failure code too

    def set_servo_cartesian(
        self, mvpose, speed=None, mvacc=None, mvtime=0, is_radian=None, is_tool_coord=False, **kw
    ):
        code = self._record(
            "set_servo_cartesian", list(mvpose), is_radian=is_radian, is_tool_coord=is_tool_coord
        )
        if code == 0:
            if self.mode != 1 or self.state != 0:
                return 9  # "state is not ready to move": servo commands need mode 1, state 0
            if not self.blocked:
                self.pose = [float(v) for v in mvpose]
        elif code == 1:
            self.error_code = self.error_code or 31
        return code


def calls_not_matching_the_real_sdk(received: list[tuple[str, tuple, dict]]) -> list[str]:
    """Problems of recorded ``(name, args, kwargs)`` calls against the real ``XArmAPI`` (empty: all good).

    A call must bind to the real method's signature, and each keyword must be an explicit parameter:
    the real methods take ``**kwargs``, which would swallow a misspelt keyword without a word.
    """
    from xarm.wrapper import XArmAPI

    explicit = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    problems: list[str] = []
    seen: set[tuple] = set()
    for name, args, kwargs in received:
        key = (name, len(args), tuple(sorted(kwargs)))
        if key in seen:
            continue
        seen.add(key)
        real = getattr(XArmAPI, name, None)
        if real is None or not callable(real):
            problems.append(f"the real XArmAPI has no method {name}")
            continue
        signature = inspect.signature(real)
        try:
            signature.bind(None, *args, **kwargs)
        except TypeError as err:
            problems.append(
                f"{name}(*{args!r}, **{kwargs!r}) does not bind to XArmAPI.{name}{signature}: {err}"
            )
            continue
        named = {p.name for p in signature.parameters.values() if p.kind in explicit}
        swallowed = sorted(set(kwargs) - named)
        if swallowed:
            problems.append(
                f"{name}: keyword(s) {swallowed} are not parameters of XArmAPI.{name}{signature}; its **kwargs "
                "would swallow them"
            )
    return problems
