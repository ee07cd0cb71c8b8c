"""Rigid-body maths below every consumer (numpy only at import): :mod:`.pose` holds poses and rotations.

Why a package of its own: the simulator (``envs/``) and the xArm robot (``robots/``, whose sim backend
imports the simulator) both need the same pose maths; living in either made the other depend on it.
``tests/test_layering.py`` keeps this package free of imports from any consumer.
"""
