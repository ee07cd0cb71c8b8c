"""Live normal estimation in the visuo_normal policy, for every registered estimator and dataset layout.

The contract under test: the live ``normal_estimation`` step reads the key its estimator *class* needs
(``requires_depth``: the camera's depth; otherwise its RGB), the derived ``observation.normal`` feature
takes its size from that key, and a dataset without it is refused at policy construction with a
ValueError naming the key and the fix (never a KeyError). Learned estimators run for real on tiny
random-weight models behind their own interfaces (tests/conftest.py), so nothing is downloaded.

Datasets: RGB-only (one camera ``high``), RGB-D (``high`` + ``high_depth``) and multi-camera (``high``
32 px with depth, ``wrist`` 48 px without), so a feature sized from the wrong key shows.
"""

from __future__ import annotations

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_normals.normals import intrinsics_from_assumed_fov, make_estimator
from lerobot_normals.normals.estimators.base import ESTIMATOR_REGISTRY, NormalEstimator, register_estimator
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from tests.policies.synthetic_data import ACTION_DIM, make_dataset
from tests.policies.visuo_normal_helpers import build, first_frames, train

# ---- estimators registered by a user after the built-ins ---------------------------------------------


def colour_normals(rgb: torch.Tensor) -> torch.Tensor:
    v = torch.stack([rgb[:, 0] - 0.5, rgb[:, 1] - 0.5, -(rgb[:, 2] + 0.5)], 1)
    return v / v.norm(dim=1, keepdim=True)


def depth_slope_normals(depth: torch.Tensor) -> torch.Tensor:
    v = torch.cat([depth - depth.mean(), torch.zeros_like(depth), -torch.ones_like(depth)], 1)
    return v / v.norm(dim=1, keepdim=True)


class LaterRGBEstimator(NormalEstimator):
    """An RGB estimator registered after the built-ins (normals from colour)."""

    def _estimate(self, rgb, depth, intrinsics):
        n = colour_normals(rgb)
        return n, torch.ones_like(n[:, :1], dtype=torch.bool)


class LaterDepthEstimator(NormalEstimator):
    """A depth-needing estimator registered after the built-ins."""

    requires_depth = True

    def _estimate(self, rgb, depth, intrinsics):
        n = depth_slope_normals(depth)
        return n, torch.ones_like(n[:, :1], dtype=torch.bool)


LATER = {"test_later_rgb": LaterRGBEstimator, "test_later_depth": LaterDepthEstimator}
BUILT_IN = ("depth", "dsine", "marigold")


@pytest.fixture(scope="module", autouse=True)
def _later_estimators():
    for name, cls in LATER.items():
        register_estimator(name)(cls)
    yield
    for name in LATER:
        ESTIMATOR_REGISTRY.pop(name, None)


def estimator_settings(name: str, request: pytest.FixtureRequest) -> dict:
    """visuo_normal flags of estimator ``name``: tiny offline models for the learned ones."""
    options = {
        "dsine": lambda: request.getfixturevalue("tiny_dsine_options"),
        "marigold": lambda: request.getfixturevalue("tiny_marigold_options"),
    }.get(name, dict)()
    return {
        "normal_estimator": name,
        "normal_estimator_options": dict(options),
        "normal_estimator_depth_unit": "mm",  # LeRobot datasets read depth back in millimetres
    }


def test_every_built_in_estimator_is_covered_here() -> None:
    """A newly registered built-in estimator must get its tiny settings in ``estimator_settings``."""
    assert sorted(n for n in ESTIMATOR_REGISTRY if n not in LATER) == sorted(BUILT_IN)


# ---- datasets -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("live_est")
    small = {"n_episodes": 1, "n_frames": 12, "with_normals": False}
    return {
        "rgb_only": make_dataset(root / "rgb_only", camera="high", size=32, **small),
        "rgbd": make_dataset(root / "rgbd", camera="high", size=32, with_depth=True, **small),
        "multi": make_dataset(
            root / "multi", camera="high", size=32, with_depth=True, extra_cameras={"wrist": 48}, **small
        ),
    }


# (dataset, --policy.camera (None: the default), camera used, its size, whether that camera has depth)
LAYOUTS = [
    ("rgb_only", None, "high", 32, False),  # default camera 'wrist' is absent: the only camera is used
    ("rgbd", None, "high", 32, True),
    ("multi", "high", "high", 32, True),
    ("multi", "wrist", "wrist", 48, False),
]


@pytest.mark.parametrize("layout", LAYOUTS, ids=lambda lay: f"{lay[0]}-{lay[2]}")
@pytest.mark.parametrize("name", [*BUILT_IN, *LATER])
def test_live_normals_come_from_the_key_the_estimator_reads(datasets, request, name, layout) -> None:
    data, camera, cam, size, has_depth = layout
    dataset = datasets[data]
    overrides = {"fusion": "late", **estimator_settings(name, request)}
    if camera is not None:
        overrides["camera"] = camera
    requires_depth = ESTIMATOR_REGISTRY[name].requires_depth
    depth_key, rgb_key = f"observation.images.{cam}_depth", f"observation.images.{cam}"
    if requires_depth and not has_depth:
        with pytest.raises(ValueError) as info:
            build(dataset, **overrides)
        msg = str(info.value)
        assert f"normal_estimator={name!r} reads the depth camera '{depth_key}'" in msg
        assert "'dsine'" in msg and "'marigold'" in msg  # the fix: an estimator that needs no depth
        return

    policy, pre, post = build(dataset, **overrides)
    cfg = policy.config
    source = depth_key if requires_depth else rgb_key
    assert cfg.normal_source_key == source
    assert cfg.input_features["observation.normal"] == PolicyFeature(FeatureType.VISUAL, (3, size, size))

    batch = first_frames(dataset, n=2)
    out = pre(batch)
    normals = out["observation.normal"]
    assert normals.shape == (2, 3, size, size)
    # exactly the estimator run on the key it reads (assumed 60 degree FOV: no intrinsics configured)
    est = make_estimator(name, **cfg.normal_estimator_options)
    K = intrinsics_from_assumed_fov(size, size)
    if requires_depth:
        expected, _ = est(None, batch[depth_key].float() / 1000.0, K)
    else:
        expected, _ = est(batch[rgb_key].float(), None, K)
    torch.testing.assert_close(normals, expected, atol=1e-5, rtol=0)

    policy.eval()
    action = post(policy.select_action(out))
    assert action.shape == (2, ACTION_DIM) and torch.isfinite(action).all()
    losses = train(policy, pre, dataset, steps=1, batch_size=4)
    assert len(losses) == 1 and torch.isfinite(torch.tensor(losses)).all()


def _config(features: dict[str, tuple[int, ...]], **kwargs) -> VisuoNormalConfig:
    return VisuoNormalConfig(
        device="cpu",
        input_features={k: PolicyFeature(FeatureType.VISUAL, s) for k, s in features.items()},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        **kwargs,
    )


def test_the_estimator_class_decides_which_key_is_read() -> None:
    features = {"observation.images.high": (3, 32, 32), "observation.images.high_depth": (1, 32, 32)}
    assert _config(features, normal_estimator="test_later_rgb").normal_source_key == "observation.images.high"
    depth_cfg = _config(features, normal_estimator="test_later_depth")
    assert depth_cfg.normal_source_key == "observation.images.high_depth"
    assert _config(features).normal_source_key is None  # live estimation off
    depth_cfg.validate_features()


def test_unknown_estimator_names_the_registered_ones() -> None:
    cfg = _config({"observation.images.high": (3, 32, 32)}, normal_estimator="dsine2")
    with pytest.raises(
        ValueError,
        match=r"normal_estimator='dsine2' is not a registered normal estimator; "
        r"registered: \[.*'depth', 'dsine', 'marigold'",
    ):
        cfg.validate_features()


def test_depth_at_another_resolution_than_the_rgb_is_refused_for_paired_fusions() -> None:
    features = {"observation.images.high": (3, 32, 32), "observation.images.high_depth": (1, 24, 24)}
    with pytest.raises(
        ValueError,
        match=r"observation.images.high is \(32, 32\) \(H, W\) and "
        r"observation.images.high_depth.*is \(24, 24\)",
    ):
        _config(features, fusion="early", normal_estimator="depth").validate_features()
    # an RGB estimator reads the RGB itself, so the depth's size does not matter
    _config(features, fusion="early", normal_estimator="marigold").validate_features()
    # a normal-only policy never pairs them
    _config(features, fusion="normal", normal_estimator="depth").validate_features()


def test_a_source_of_the_wrong_kind_is_named() -> None:
    features = {"observation.images.high": (3, 32, 32), "observation.images.high_depth": (3, 32, 32)}
    with pytest.raises(
        ValueError,
        match=r"observation.images.high_depth: normal_estimator='depth' expected a "
        r"\(1, H, W\) depth feature, got shape \(3, 32, 32\)",
    ):
        _config(features, normal_estimator="depth").validate_features()


def test_the_legacy_single_image_key_needs_a_camera_name() -> None:
    cfg = _config({"observation.image": (3, 32, 32)}, normal_estimator="marigold")
    with pytest.raises(ValueError, match=r"camera named 'observation.images.<camera>'.*--rename_map="):
        cfg.validate_features()


def test_no_normals_and_no_estimator_names_the_estimators() -> None:
    cfg = _config({"observation.images.high": (3, 32, 32)}, fusion="late")
    with pytest.raises(ValueError, match=r"normal_estimator=<name> \(registered: \[.*'marigold'"):
        cfg.validate_features()
