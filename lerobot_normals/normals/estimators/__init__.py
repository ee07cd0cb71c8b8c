"""Normal estimators behind one interface and a name registry.

``make_estimator(name, **options)`` returns a callable ``(rgb, depth=None, intrinsics=None) ->
(normals, valid)``: rgb (B, 3, H, W) float in [0, 1], depth (B, 1, H, W) metres, intrinsics
(B, 3, 3) or (3, 3) (None -> 60 degree assumed FOV); normals (B, 3, H, W) canonical frame (OpenCV,
camera-facing, invalid = 0), valid (B, 1, H, W) bool.

Backends: ``depth`` (from depth, exact), ``dsine`` (torch.hub, non-commercial weights fetched at run
time), ``marigold`` (diffusers, optional extra). Importing this package imports no heavy library.
"""

from lerobot_normals.normals.estimators import depth as _depth  # noqa: F401  (registers "depth")
from lerobot_normals.normals.estimators import dsine as _dsine  # noqa: F401  (registers "dsine")
from lerobot_normals.normals.estimators import marigold as _marigold  # noqa: F401  (registers "marigold")
from lerobot_normals.normals.estimators._loading import WeightsDownloadError
from lerobot_normals.normals.estimators.base import (
    ESTIMATOR_REGISTRY,
    NormalEstimator,
    available_estimators,
    make_estimator,
    register_estimator,
)
from lerobot_normals.normals.estimators.depth import DepthNormalEstimator
from lerobot_normals.normals.estimators.dsine import DSINEEstimator
from lerobot_normals.normals.estimators.marigold import MarigoldEstimator
from lerobot_normals.normals.estimators.settings import ESTIMATION_FIELDS, NormalEstimationSettings

__all__ = [
    "ESTIMATION_FIELDS",
    "ESTIMATOR_REGISTRY",
    "DSINEEstimator",
    "DepthNormalEstimator",
    "MarigoldEstimator",
    "NormalEstimationSettings",
    "NormalEstimator",
    "WeightsDownloadError",
    "available_estimators",
    "make_estimator",
    "register_estimator",
]
