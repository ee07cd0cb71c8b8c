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
    with pytest.raises(
        ValueError,
        match=r"shape 'square' is already registered \(Square\); register Other under another name",
    ):
        shapes.register("square")(type("Other", (), {}))


def test_registering_the_same_class_again():
    """Refused by default (a second registration is usually a mistake); a no-op when idempotent."""
    for idempotent in (False, True):
        shapes: Registry[object] = Registry("shape", idempotent=idempotent)

        @shapes.register("square")
        class Square:
            pass

        if idempotent:
            assert shapes.register("square")(Square) is Square
        else:
            with pytest.raises(ValueError, match=r"shape 'square' is already registered \(Square\)"):
                shapes.register("square")(Square)
        assert dict(shapes) == {"square": Square} and Square.name == "square"
        with pytest.raises(ValueError, match="already registered"):
            shapes.register("square")(type("Other", (), {}))
