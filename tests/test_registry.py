"""The shared registry behind the pluggable parts: register, build, and the errors naming what exists."""

from __future__ import annotations

import pytest

from lerobot_normals.registry import Registry


def test_register_build_and_errors():
    shapes: Registry[object] = Registry("shape")

    @shapes.register("square")
    class Square:
        def __init__(self, side: float = 1.0) -> None:
            self.side = side

    assert Square.name == "square" and shapes["square"] is Square
    assert shapes.build("square", side=2.0).side == 2.0
    with pytest.raises(ValueError, match=r"unknown shape 'circle'; available: \['square'\]"):
        shapes.build("circle")
    with pytest.raises(ValueError, match=r"shape 'square' is already registered \(Square\)"):
        shapes.register("square")(type("Other", (), {}))
