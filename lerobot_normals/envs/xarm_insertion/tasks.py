"""The three insertion tasks: geometry of the held object and its fixture, start distribution, success.

Every task is written in the *fixture frame*: origin at the centre of the opening on the fixture's top
face, z pointing out of the opening (up), x along the fixture's long axis. The held object has its own
frame at its insertion tip with z pointing back towards the gripper, so "object frame == fixture frame
shifted by ``seat_depth`` along -z" is the seated pose. Collision geometry is boxes only (fast and stable
contacts in MuJoCo); holes are tiled out of boxes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Box", "TaskSpec", "TASKS", "TASK_NAMES", "get_task", "box_with_holes"]


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in its parent frame (centre, half sizes), optionally rotated about z."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    role: str = "part"  # colour group used by the appearance module


@dataclass(frozen=True)
class TaskSpec:
    name: str
    description: str  # the LeRobot task string
    object_boxes: tuple[Box, ...]
    fixture_boxes: tuple[Box, ...]
    object_mass: float
    #: distance from the TCP to the object's tip along the tool z axis when grasped [m]
    grasp_tip_offset: float
    #: half width of the object between the fingers [m] (where the fingers stop when closed)
    grasp_half_width: float
    #: nominal fixture position (entrance centre) in the robot base frame [m]
    fixture_pos: tuple[float, float, float]
    #: start box for the object tip in the fixture frame: (low, high) xyz [m]
    start_low: tuple[float, float, float]
    start_high: tuple[float, float, float]
    #: half range of the start yaw about the fixture z axis [rad]
    start_yaw: float
    #: depth of the tip below the entrance when fully seated [m]
    seat_depth: float
    #: success: tip at least this deep [m] ...
    success_depth: float
    #: ... with the tip within this lateral distance of the opening's axis [m]
    lateral_tolerance: float
    kind: str = "insert"  # "insert" or "swipe"
    #: gap between the held object and its opening, per side [m] (the task's own unless overridden)
    clearance: float = 0.0
    #: geometry shift ranges: xy offset [m], yaw [rad], tilt about x/y [rad]
    shift_xy: float = 0.015
    shift_yaw: float = math.radians(15)
    shift_tilt: float = math.radians(8)
    #: panel under the fixture (appearance-randomised background board): half sizes
    panel_half: tuple[float, float, float] = (0.11, 0.11, 0.004)
    fixture_height: float = 0.03
    extra: dict = field(default_factory=dict)


def box_with_holes(
    half_x: float,
    half_y: float,
    height: float,
    holes: list[tuple[float, float, float, float]],
    hole_depth: float,
    role: str = "fixture",
) -> list[Box]:
    """Tile a block (top face at z=0, bottom at z=-height) with rectangular holes (cx, cy, hx, hy).

    Holes must not overlap in x. Columns between holes are full-height boxes; hole columns get a box
    in front and behind the hole and a floor under it.
    """
    edges = sorted(
        {-half_x, half_x, *[cx - hx for cx, _, hx, _ in holes], *[cx + hx for cx, _, hx, _ in holes]}
    )
    out: list[Box] = []
    zc, zh = -height / 2, height / 2
    for x0, x1 in zip(edges[:-1], edges[1:], strict=True):
        if x1 - x0 < 1e-9:
            continue
        xc, xh = (x0 + x1) / 2, (x1 - x0) / 2
        hole = next((h for h in holes if abs(h[0] - xc) < h[2] - 1e-9 or abs(h[0] - xc) < 1e-9), None)
        if hole is None:
            out.append(Box((xc, 0.0, zc), (xh, half_y, zh), role))
            continue
        _, cy, _, hy = hole
        for y0, y1 in ((-half_y, cy - hy), (cy + hy, half_y)):
            if y1 - y0 > 1e-9:
                out.append(Box((xc, (y0 + y1) / 2, zc), (xh, (y1 - y0) / 2, zh), role))
        floor_h = (height - hole_depth) / 2
        if floor_h > 1e-9:
            out.append(Box((xc, cy, -hole_depth - floor_h), (xh, hy, floor_h), role))
    return out


def _plug_in_socket(clearance: float | None = None) -> TaskSpec:
    pin_half, pin_len, pin_dx = 0.002, 0.016, 0.0095
    c = 0.0009 if clearance is None else clearance  # ~0.9 mm clearance per side (1.8 mm total)
    hole_half = pin_half + c
    body = Box((0.0, 0.0, pin_len + 0.012), (0.018, 0.008, 0.012), "object")
    pins = tuple(
        Box((sx * pin_dx, 0.0, pin_len / 2), (pin_half, pin_half, pin_len / 2), "metal") for sx in (-1, 1)
    )
    socket = box_with_holes(
        0.026, 0.02, 0.03, [(-pin_dx, 0.0, hole_half, hole_half), (pin_dx, 0.0, hole_half, hole_half)], 0.022
    )
    return TaskSpec(
        name="plug_in_socket",
        description="Insert the plug into the socket.",
        object_boxes=(body, *pins),
        fixture_boxes=tuple(socket),
        object_mass=0.04,
        grasp_tip_offset=pin_len + 0.012,
        grasp_half_width=0.008,
        fixture_pos=(0.45, 0.0, 0.038),
        start_low=(-0.03, -0.03, 0.10),
        start_high=(0.03, 0.03, 0.10),
        start_yaw=math.radians(10),
        seat_depth=pin_len,
        success_depth=pin_len - 0.003,
        # the pin's centre may sit 0.6 mm beyond the clearance (its tip leans in the hole)
        lateral_tolerance=0.0015 if clearance is None else c + 0.0006,
        fixture_height=0.03,
        clearance=c,
    )


def _usb_insertion(clearance: float | None = None) -> TaskSpec:
    shell_hx, shell_hy, shell_len = 0.006, 0.00225, 0.012  # USB-A shell 12 x 4.5 mm
    c = 0.0005 if clearance is None else clearance  # per side: 13 x 5.5 mm opening, ~1 mm total
    body = Box((0.0, 0.0, shell_len + 0.014), (0.008, 0.004, 0.014), "object")
    shell = Box((0.0, 0.0, shell_len / 2), (shell_hx, shell_hy, shell_len / 2), "metal")
    port = box_with_holes(0.02, 0.014, 0.03, [(0.0, 0.0, shell_hx + c, shell_hy + c)], 0.016)
    return TaskSpec(
        name="usb_insertion",
        description="Insert the USB plug into the port.",
        object_boxes=(body, shell),
        fixture_boxes=tuple(port),
        object_mass=0.02,
        grasp_tip_offset=shell_len + 0.014,
        grasp_half_width=0.004,
        fixture_pos=(0.45, 0.0, 0.038),
        start_low=(-0.03, -0.03, 0.10),
        start_high=(0.03, 0.03, 0.10),
        start_yaw=math.radians(10),
        seat_depth=shell_len,
        success_depth=shell_len - 0.003,
        lateral_tolerance=0.001 if clearance is None else c + 0.0005,
        fixture_height=0.03,
        clearance=c,
    )


def _card_swipe(clearance: float | None = None) -> TaskSpec:
    card_hx, card_hy, card_hz = 0.0428, 0.00038, 0.027  # ISO 7810 ID-1: 85.6 x 54 x 0.76 mm
    # a 3 mm slot: 1.12 mm per side around the 0.76 mm card
    slot_half = 0.0015 if clearance is None else card_hy + clearance
    slot_depth, reader_hx, reader_hy, reader_h = 0.025, 0.06, 0.02, 0.05
    card = Box((0.0, 0.0, card_hz), (card_hx, card_hy, card_hz), "object")
    wall_hy = (reader_hy - slot_half) / 2
    reader = [
        Box(
            (0.0, sy * (slot_half + wall_hy), -slot_depth / 2),
            (reader_hx, wall_hy, slot_depth / 2),
            "fixture",
        )
        for sy in (-1, 1)
    ]
    base_h = (reader_h - slot_depth) / 2
    reader.append(Box((0.0, 0.0, -slot_depth - base_h), (reader_hx, reader_hy, base_h), "fixture"))
    return TaskSpec(
        name="card_swipe",
        description="Swipe the card through the card reader's slot.",
        object_boxes=(card,),
        fixture_boxes=tuple(reader),
        object_mass=0.006,
        grasp_tip_offset=2 * card_hz - 0.008,  # fingers hold the top 8 mm of the card
        grasp_half_width=card_hy,
        fixture_pos=(0.45, 0.0, 0.058),
        # tip = bottom edge centre of the card; start in front of the reader (towards -x)
        start_low=(-0.16, -0.02, 0.005),
        start_high=(-0.12, 0.02, 0.025),
        start_yaw=math.radians(8),
        seat_depth=0.015,
        success_depth=0.008,
        lateral_tolerance=slot_half,
        kind="swipe",
        clearance=slot_half - card_hy,
        shift_tilt=math.radians(5),
        fixture_height=reader_h,
        extra={
            "reader_half_x": reader_hx,
            "card_half_x": card_hx,
            "swipe_arm_x": -0.04,
            "swipe_done_x": 0.04,
        },
    )


_FACTORIES = {"plug_in_socket": _plug_in_socket, "usb_insertion": _usb_insertion, "card_swipe": _card_swipe}
TASKS: dict[str, TaskSpec] = {name: make() for name, make in _FACTORIES.items()}
TASK_NAMES: tuple[str, ...] = tuple(TASKS)
#: the widest clearance a task may be built with [m]: the plug's two holes then keep a 5 mm wall between them
MAX_CLEARANCE = 0.005


def get_task(name: str, clearance: float | None = None) -> TaskSpec:
    """The task ``name``; ``clearance`` (per side, metres) widens or narrows its opening.

    With a clearance, the opening is the object's cross-section plus ``clearance`` on every side, and
    the success test's lateral tolerance keeps the task's own margin beyond the clearance (plug 0.6 mm,
    USB 0.5 mm, card: the slot's half width); the expert aligns to a quarter of that tolerance before it
    descends, so it follows. None is the task as designed (0.9 / 0.5 / 1.12 mm per side).
    """
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks are {list(TASK_NAMES)}")
    if clearance is None:
        return TASKS[name]
    if not 0.0 < float(clearance) <= MAX_CLEARANCE:
        raise ValueError(
            f"clearance: expected a gap per side in (0, {MAX_CLEARANCE}] metres, got {clearance!r} "
            f"({name}'s own is {TASKS[name].clearance * 1000:.2f} mm)"
        )
    return _FACTORIES[name](float(clearance))


def tip_in_fixture(t_fix: np.ndarray, t_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Object tip position and rotation expressed in the fixture frame (4x4 world poses in)."""
    rel = np.linalg.inv(t_fix) @ t_obj
    return rel[:3, 3].copy(), rel[:3, :3].copy()
