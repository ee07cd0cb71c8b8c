"""Values more than one layer needs, in a module that imports nothing, so any layer may import it.

``KEY_GREEN_RGB``, broadcast chroma green in 8-bit RGB: the simulator's ``greenscreen`` appearance
paints every background surface with it (``envs/xarm_insertion/appearance.py``), the green-screen test
scene too (``augment/scene.py``); the chroma keyer looks for the screen near its hue (its default
``nominal_rgb``, and the fixed key of ``ChromaKeyConfig.studio()``). One definition, so the colour that
is painted and the colour that is looked for cannot drift apart. ``tests/test_layering.py`` checks this module imports
nothing.

The xArm's feature names (``XARM_STATE_NAMES``, ``XARM_ACTION_NAMES``): the simulator's datasets and the
``xarm`` robot (sim and real) speak the same keys, so a policy trained on one runs on the other; the
sim may not import the robot package, so both take them from here.
"""

__all__ = ["KEY_GREEN_RGB", "XARM_ACTION_NAMES", "XARM_EE_POSE_NAMES", "XARM_STATE_NAMES"]

KEY_GREEN_RGB: tuple[int, int, int] = (0, 177, 64)

#: tool pose in the base frame (m, rad), then the gripper (0 open .. 1 closed)
XARM_EE_POSE_NAMES: tuple[str, ...] = (
    "ee_x.pos",
    "ee_y.pos",
    "ee_z.pos",
    "ee_roll.pos",
    "ee_pitch.pos",
    "ee_yaw.pos",
)
XARM_STATE_NAMES: tuple[str, ...] = (*XARM_EE_POSE_NAMES, "gripper.pos")
#: tool-frame deltas (m, rad), then the absolute gripper command
XARM_ACTION_NAMES: tuple[str, ...] = (
    "delta_x.pos",
    "delta_y.pos",
    "delta_z.pos",
    "delta_roll.pos",
    "delta_pitch.pos",
    "delta_yaw.pos",
    "gripper.pos",
)
