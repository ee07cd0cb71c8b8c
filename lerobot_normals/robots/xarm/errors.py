"""Errors of the xArm robot, with the meaning of the SDK's return codes spelled out.

The SDK returns an int ``code`` from setters and ``(code, value)`` from getters; only ``code == 0``
means success. Silently ignoring a code is how an arm ends up in an unknown state, so every call
goes through :func:`check_code`, which raises :class:`XArmSDKError` naming the call, the code and
its meaning (``doc/api/xarm_api_code.md`` of xArm-Python-SDK).
"""

from __future__ import annotations

from typing import Any

# API return codes (what a call returned).
API_CODES: dict[int, str] = {
    -12: "run blockly app exception",
    -11: "convert blockly app to python exception",
    -9: "emergency stop",
    -8: "out of range",
    -7: "joint angle limit",
    -6: "cartesian position limit",
    -5: "revesed, not used",
    -4: "command is not exist",
    -3: "revesed, not used",
    -2: "xArm is not ready (motion not enabled or state not set to 0)",
    -1: "xArm is disconnected or not connected",
    0: "success",
    1: "there are errors that have not been cleared (see controller error code)",
    2: "there are warnings that have not been cleared (see controller warn code)",
    3: "request timeout or out of range",
    4: "TCP reply length error",
    5: "TCP reply number error",
    6: "TCP protocol flag error",
    7: "TCP reply command and send command do not match",
    8: "send command error, network exception",
    9: "state is not ready to move",
    10: "the result is invalid",
    11: "other error",
    12: "parameter error",
    20: "host communication error",
    21: "TGPIO host communication error",
    22: "TGPIO register read/write error",
    23: "TGPIO register read/write error",
    100: "wait finish timeout",
    101: "too many consecutive failed tgpio requests",
    102: "end effector has error",
    103: "end effector is not enabled",
}

# Controller error codes (what ``get_err_warn_code`` reports after code 1).
CONTROLLER_ERRORS: dict[int, str] = {
    1: "emergency stop button pushed",
    2: "emergency IO of the control box triggered",
    3: "emergency stop of the three-state switch pressed",
    10: "servo motor error",
    11: "servo motor 1 error",
    12: "servo motor 2 error",
    13: "servo motor 3 error",
    14: "servo motor 4 error",
    15: "servo motor 5 error",
    16: "servo motor 6 error",
    17: "servo motor 7 error",
    19: "end module communication error",
    21: "kinematic error",
    22: "self-collision error",
    23: "joint angle exceeds limit",
    24: "speed exceeds limit",
    25: "planning error",
    26: "linux RT error",
    27: "command reply error",
    28: "end module communication error",
    29: "other errors",
    30: "feedback speed exceeds limit",
    31: "collision caused abnormal current",
    32: "three-point drawing circle calculation error",
    33: "abnormal arm current",
    35: "safety boundary limit",
    36: "number of delay commands exceeds limit",
    37: "abnormal motion in manual mode",
    38: "abnormal joint angle",
    39: "abnormal communication between master and slave IC of power board",
    50: "six-axis force torque sensor read error",
    60: "linear speed exceeds limit (servo mode)",
}

CONTROLLER_WARNINGS: dict[int, str] = {
    11: "buffer overflow (uxbus queue full)",
    12: "command parameter abnormal",
    13: "unknown command",
    14: "command has no solution",
}


def describe_api_code(code: int) -> str:
    return API_CODES.get(int(code), "unknown code")


class XArmError(RuntimeError):
    """Base class of every error raised by the xArm robot."""


class XArmSDKNotInstalledError(ImportError, XArmError):
    """``--robot.backend=sdk`` needs xarm-python-sdk; raised at connect, never at import time."""


class XArmSDKError(XArmError):
    """A call to the xArm SDK returned a non-zero code."""

    def __init__(self, call: str, code: int, controller_error: int = 0, controller_warn: int = 0):
        self.call = call
        self.code = int(code)
        self.controller_error = int(controller_error)
        self.controller_warn = int(controller_warn)
        msg = f"xArm SDK call {call} returned code {self.code} ({describe_api_code(self.code)})"
        if self.controller_error:
            meaning = CONTROLLER_ERRORS.get(self.controller_error, "unknown controller error")
            msg += f"; controller error C{self.controller_error}: {meaning}"
        if self.controller_warn:
            meaning = CONTROLLER_WARNINGS.get(self.controller_warn, "unknown controller warning")
            msg += f"; controller warning W{self.controller_warn}: {meaning}"
        if self.code in (1, 2) or self.controller_error:
            msg += ". Clear it on the arm (XArm.recover() or UFACTORY Studio) once the cause is fixed."
        super().__init__(msg)


def split_return(ret: Any) -> tuple[int, Any]:
    """Normalise an SDK return value to ``(code, value)``.

    Setters return an int; getters ``(code, value)``; ``set_fence_mode`` returns the raw response list
    ``[code, ...]``.
    """
    if isinstance(ret, bool):  # bool is an int subclass; no SDK call returns one as its code
        raise TypeError(f"unexpected boolean SDK return value {ret!r}")
    if isinstance(ret, int):
        return ret, None
    if isinstance(ret, tuple | list) and ret and isinstance(ret[0], int):
        value = ret[1] if len(ret) == 2 else list(ret[1:])
        return int(ret[0]), value
    raise TypeError(f"unexpected SDK return value {ret!r}")
