"""Conversions between the normal-map conventions of known estimators and the canonical frame."""

from __future__ import annotations

import pytest
import torch

from lerobot_normals.normals import CONVENTION_SIGNS, convert_normals, from_canonical, to_canonical

WALL = torch.tensor([0.0, 0.0, -1.0]).view(1, 3, 1, 1)  # canonical: a wall facing the camera
FLOOR = torch.tensor([0.0, -1.0, 0.0]).view(1, 3, 1, 1)  # canonical: the floor faces up (-y)
RIGHT_SIDE_FACING_LEFT = torch.tensor([-1.0, 0.0, 0.0]).view(1, 3, 1, 1)


@pytest.mark.parametrize(
    "convention, wall, floor, right",
    [
        # DSINE README: fronto-parallel wall (0,0,1); measured on its sample output: floor (0,1,0),
        # a right-hand surface facing left is (+1, 0, 0) (x points left)
        ("dsine", (0, 0, 1), (0, 1, 0), (1, 0, 0)),
        # Marigold: x right, y up, z towards the viewer
        ("marigold", (0, 0, 1), (0, 1, 0), (-1, 0, 0)),
        ("opencv", (0, 0, -1), (0, -1, 0), (-1, 0, 0)),
    ],
)
def test_known_surfaces_in_each_convention(convention, wall, floor, right):
    for canonical, expected in ((WALL, wall), (FLOOR, floor), (RIGHT_SIDE_FACING_LEFT, right)):
        got = from_canonical(canonical, convention).flatten().tolist()
        assert got == [float(x) for x in expected]
        assert torch.equal(
            to_canonical(torch.tensor(expected, dtype=torch.float32).view(1, 3, 1, 1), convention), canonical
        )


def test_round_trips_between_every_pair():
    n = torch.randn(2, 3, 4, 5)
    for a in CONVENTION_SIGNS:
        for b in CONVENTION_SIGNS:
            assert torch.equal(convert_normals(convert_normals(n, a, b), b, a), n)


def test_channel_last_and_zero_pixels():
    n = torch.zeros(4, 4, 3)
    n[0, 0] = torch.tensor([0.1, 0.2, -0.9])
    out = to_canonical(n, "opengl", channel_dim=-1)
    assert out[0, 0].tolist() == pytest.approx([0.1, -0.2, 0.9])
    assert (out[1:] == 0).all()


def test_unknown_convention_and_bad_shape():
    with pytest.raises(ValueError, match="unknown normal convention 'omnidata-v9'"):
        to_canonical(torch.zeros(1, 3, 2, 2), "omnidata-v9")
    with pytest.raises(ValueError, match="expected 3 components"):
        to_canonical(torch.zeros(1, 4, 2, 2), "dsine")
