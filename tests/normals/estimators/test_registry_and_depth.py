"""Registry behaviour and the depth backend against the reference scene's analytic normals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_normals.envs.reference_scene import ReferenceScene
from lerobot_normals.normals import make_estimator
from lerobot_normals.normals.estimators import (
    ESTIMATOR_REGISTRY,
    DepthNormalEstimator,
    NormalEstimator,
    available_estimators,
    register_estimator,
)
from lerobot_normals.normals.metrics import angular_error_deg
from lerobot_normals.registry import Registry


def test_registry_lists_backends_and_rejects_unknown_names() -> None:
    assert {"depth", "dsine", "marigold"} <= set(available_estimators())
    with pytest.raises(ValueError, match=r"unknown normal estimator 'foo'; available: \[.*'depth'"):
        make_estimator("foo")
    with pytest.raises(ValueError, match=r"estimator 'depth': bad options \['fov'\]"):
        make_estimator("depth", fov=3)


def test_duplicate_registration_is_refused() -> None:
    with pytest.raises(ValueError, match="normal estimator 'depth' is already registered"):

        @register_estimator("depth")
        class Other(NormalEstimator):
            pass


def test_the_estimator_registry_is_the_shared_registry() -> None:
    """One registry type for the project; re-registering the same class stays harmless, as before."""
    assert isinstance(ESTIMATOR_REGISTRY, Registry) and ESTIMATOR_REGISTRY.kind == "normal estimator"
    assert register_estimator("depth")(DepthNormalEstimator) is DepthNormalEstimator
    assert ESTIMATOR_REGISTRY["depth"] is DepthNormalEstimator and DepthNormalEstimator.name == "depth"
    assert available_estimators() == sorted(ESTIMATOR_REGISTRY)


@pytest.fixture(scope="module")
def view():
    scene = ReferenceScene(60, 80)
    v = scene.render("oblique")
    scene.close()
    return v


def test_depth_estimator_matches_analytic_normals(view) -> None:
    est = make_estimator("depth")
    depth = torch.from_numpy(view.depth)[None, None].repeat(2, 1, 1, 1)
    K = torch.from_numpy(view.intrinsics).float()
    normals, valid = est(None, depth, K)
    assert normals.shape == (2, 3, 60, 80) and normals.dtype == torch.float32 and valid.dtype == torch.bool
    gt = torch.from_numpy(view.normals)
    err = angular_error_deg(normals[0], gt)
    both = valid[0, 0] & torch.from_numpy(view.valid)
    assert both.float().mean() > 0.8
    assert err[both].median() < 0.01  # exact on planes, away from edges
    assert (normals[0][:, ~valid[0, 0]] == 0).all()  # invalid pixels are exactly zero
    assert not valid[0, 0][torch.from_numpy(view.depth == 0)].any()  # no depth -> invalid
    # RGB is optional for the depth backend but must agree in size when given
    with pytest.raises(ValueError, match="must share batch size and"):
        est(torch.rand(2, 3, 30, 40), depth, K)


def test_depth_estimator_requires_depth() -> None:
    with pytest.raises(ValueError, match=r"estimator 'depth' needs a depth image \(B, 1, H, W\)"):
        make_estimator("depth")(torch.rand(1, 3, 8, 8))
    with pytest.raises(ValueError, match=r"depth must be a \(B, 1, H, W\) tensor"):
        make_estimator("depth")(None, torch.rand(8, 8), torch.eye(3))


def test_depth_estimator_options_reach_the_geometry(view) -> None:
    depth = torch.from_numpy(view.depth)[None, None]
    K = torch.from_numpy(view.intrinsics).float()
    _, valid_all = make_estimator("depth")(None, depth, K)
    far = float(np.median(view.depth[view.depth > 0]))
    _, valid_near = make_estimator("depth", max_depth=far)(None, depth, K)
    assert valid_near.sum() < valid_all.sum()
    assert not valid_near[0, 0][torch.from_numpy(view.depth >= far)].any()
