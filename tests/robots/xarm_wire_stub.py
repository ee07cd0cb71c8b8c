"""The real ``xarm.wrapper.XArmAPI`` with only its wire layer replaced: no socket, no controller.

xarm-python-sdk is layered: ``XArmAPI`` -> ``xarm.x3.XArm`` (argument checks, unit conversion, code
mapping, return shapes) -> ``arm_cmd`` (``UxbusCmd``: one method per controller command, returning the
decoded reply ``[code, *values]``). :class:`WireStub` stands in for ``arm_cmd`` and for the socket
(``_stream``), so everything above it is the SDK's own code. Why: the fake in fake_xarm_api.py says
what we *believe* the SDK does; driving the backend through the real SDK over this stub checks that
belief where it matters (signatures, keywords, units, return conventions) without an arm.

The stub models the controller only as far as those layers read it: the TCP pose (mm, rad), the
gripper (pulses, error code), the error/warning codes and their flags in every reply (1 = error,
2 = warning, as ``UxbusCmdTcp`` decodes the reply's state byte), mode and state (``set_state(0)``
with nothing to do reports state 2, as a real idle arm does, so the SDK's ``wait_move`` returns).
"""

from __future__ import annotations

import math
import threading
import types
from typing import Any

VERSION = "7,7,XI1303000000,AC1300000000,v2.5.0"  # what get_version decodes into an xArm 7, firmware 2.5.0
GRIPPER_BAUD = 2000000  # the xArm Gripper's RS-485 baud rate (the SDK's _default_gripper_baud)


class WireStub:
    """Stands in for ``XArm.arm_cmd``: records each controller command and answers it."""

    state_is_ready = True  # read by the SDK's _check_code for motion commands

    def __init__(self):
        from xarm.core.wrapper.uxbus_cmd import UxbusCmd

        self.BAUDRATES = UxbusCmd.BAUDRATES
        self.commands: list[tuple[str, tuple, dict]] = []
        self.pose = [400.0, 0.0, 300.0, math.pi, 0.0, 0.0]  # mm, rad: what the controller measures
        self.gripper_pulses = 850
        self.gripper_error = 0
        self.error_code = 0
        self.warn_code = 0
        self.state = 2
        self.mode = 0
        self.blocked = False
        self.sticky_error = False  # an error clean_err cannot clear (emergency stop still pressed)
        self.flags_before_clear = False  # clean_err / clean_war replies carry the flags from before the clear
        self.on_mode = None  # the real controller reports its mode; the factory mirrors it into the SDK
        self._lock = threading.Lock()

    def sent(self, name: str) -> list[tuple]:
        with self._lock:
            return [a for n, a, _ in self.commands if n == name]

    def _flag(self) -> int:
        return 1 if self.error_code else 2 if self.warn_code else 0

    def _answer(self, name: str, args: tuple) -> list[Any]:
        code = self._flag()
        if name == "get_version":
            return [0, *map(ord, VERSION + "\0")]
        if name == "get_err_code":
            return [code, self.error_code, self.warn_code]
        if name == "clean_err":
            if not self.sticky_error:
                self.error_code = 0
            return [code if self.flags_before_clear else self._flag()]
        if name == "clean_war":
            self.warn_code = 0
            return [code if self.flags_before_clear else self._flag()]
        if name == "get_state":
            return [code, self.state]
        if name == "set_state":
            self.state = 4 if args[0] == 4 else 2
            return [code]
        if name == "set_mode":
            self.mode = args[0]
            if self.on_mode is not None:
                self.on_mode(self.mode)
            return [code]
        if name == "get_tcp_pose":
            return [code, *self.pose]
        if name == "move_servo_cartesian":
            if self.mode != 1 or self.state == 4:
                return [9]  # state is not ready to move
            if not self.blocked:
                self.pose = [float(v) for v in args[0]]
            return [code]
        if name == "gripper_modbus_get_pos":
            return [code, self.gripper_pulses]
        if name == "gripper_modbus_get_errcode":
            return [code, self.gripper_error]
        if name == "gripper_modbus_set_pos":
            self.gripper_pulses = int(args[0])
            return [code]
        if name == "tgpio_addr_r16":  # the gripper baud-rate register: already at the gripper's rate
            return [code, self.BAUDRATES.index(GRIPPER_BAUD)]
        return [code]

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)

        def command(*args, **kwargs):
            with self._lock:
                self.commands.append((name, args, kwargs))
                return self._answer(name, args)

        return command


def real_api_factory(stub: WireStub):
    """An ``api_factory`` for ``SDKBackend``: the real ``XArmAPI`` on ``stub`` instead of a socket."""
    from xarm.wrapper import XArmAPI

    def factory(port=None, is_radian=False, do_not_open=False, **kwargs):
        api = XArmAPI(port, is_radian=is_radian, do_not_open=True, **kwargs)
        arm = api._arm

        def connect(port=None, baudrate=None, timeout=None, axis=None, **kw):  # the socket, not the protocol
            arm._stream = types.SimpleNamespace(connected=True, close=lambda: None)
            arm.arm_cmd = stub

        def disconnect():
            arm._stream = None

        arm.connect = connect
        stub.on_mode = lambda mode: setattr(arm, "_mode", mode)
        arm.disconnect = disconnect
        factory.instances.append(api)
        return api

    factory.instances = []
    return factory
