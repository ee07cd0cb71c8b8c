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

The encoders' input statistics (``IMAGENET_RGB_MEAN`` / ``_STD``, ``PAPER_NORMAL_MEAN`` / ``_STD``):
DSINE normalises its RGB input with ImageNet's; the ``visuo_normal`` encoders and the SSL methods do,
with the paper's normal statistics, under ``input_normalization="paper"``
(``policies/visuo_normal/encoders.py``, ``InputNormalization``).
"""

__all__ = [
    "IMAGENET_RGB_MEAN",
    "IMAGENET_RGB_STD",
    "INPUT_NORMALIZATIONS",
    "KEY_GREEN_RGB",
    "PAPER_NORMAL_MEAN",
    "PAPER_NORMAL_STD",
    "XARM_ACTION_NAMES",
    "XARM_EE_POSE_NAMES",
    "XARM_STATE_NAMES",
]

#: torchvision's ImageNet statistics of RGB in [0, 1]
IMAGENET_RGB_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_RGB_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)
#: the paper's statistics of its DSINE normals in the (n + 1) / 2 encoding (``Zij1n/EVL_final_projecct``,
#: ``models/encoder/resnet_more_channel.py`` and the BYOL config): n_x, n_y, n_z
PAPER_NORMAL_MEAN: tuple[float, float, float] = (0.4583, 0.5643, 0.8529)
PAPER_NORMAL_STD: tuple[float, float, float] = (0.1479, 0.3041, 0.07)
#: the encoders' input normalisations: "none" (inputs as they come) | "paper" (the statistics above)
INPUT_NORMALIZATIONS: tuple[str, ...] = ("none", "paper")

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
