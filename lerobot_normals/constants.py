"""Values more than one layer needs, in a module that imports nothing, so any layer may import it.

``KEY_GREEN_RGB``, broadcast chroma green in 8-bit RGB: the simulator's ``greenscreen`` appearance
paints every background surface with it (``envs/xarm_insertion/appearance.py``), the green-screen test
scene too (``augment/scene.py``), and the chroma keyer, the green-screen processor step and
``lerobot-normals augment`` key it by default. One definition, so the colour that is painted and the
colour that is looked for cannot drift apart. ``tests/test_layering.py`` checks this module imports
nothing.
"""

__all__ = ["KEY_GREEN_RGB"]

KEY_GREEN_RGB: tuple[int, int, int] = (0, 177, 64)
