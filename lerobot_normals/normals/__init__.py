"""Surface-normal geometry core: depth -> normals, conventions, storage codec, metrics.

Canonical frame: OpenCV camera axes (x right, y down, z forward), unit normals facing the camera
(n . ray < 0); invalid pixels are (0, 0, 0) and come with a boolean mask.
"""

from lerobot_normals.normals.codec import decode_normals, encode_normals
from lerobot_normals.normals.conventions import (
    CANONICAL_CONVENTION,
    CONVENTION_SIGNS,
    convert_normals,
    from_canonical,
    to_canonical,
)
from lerobot_normals.normals.estimators import make_estimator  # noqa: E402  (estimator registry)
from lerobot_normals.normals.geometry import (
    DEFAULT_ASSUMED_FOV_DEG,
    depth_to_normals,
    intrinsics_from_assumed_fov,
    intrinsics_from_fovy,
)
from lerobot_normals.normals.metrics import THRESHOLDS_DEG, angular_error_deg, normal_error_stats

__all__ = [
    "CANONICAL_CONVENTION",
    "CONVENTION_SIGNS",
    "DEFAULT_ASSUMED_FOV_DEG",
    "THRESHOLDS_DEG",
    "angular_error_deg",
    "convert_normals",
    "decode_normals",
    "depth_to_normals",
    "encode_normals",
    "from_canonical",
    "intrinsics_from_assumed_fov",
    "intrinsics_from_fovy",
    "make_estimator",
    "normal_error_stats",
    "to_canonical",
]
