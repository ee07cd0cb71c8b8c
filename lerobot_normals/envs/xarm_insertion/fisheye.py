"""Emulated equidistant fisheye: render a wide pinhole view, then resample it with ``cv2.remap``.

MuJoCo only renders pinhole cameras. The wrist camera of the real xArm setup is a fisheye, so we
render one wide pinhole image (about twice the output resolution) and remap it to the equidistant
model r = f * theta (OpenCV's ``cv2.fisheye`` model with k1..k4 = 0; ``camera_model="equidistant"``
in :mod:`lerobot_normals.normals.cameras`). RGB is resampled bilinearly; normals and masks with nearest
neighbour, so no value is ever blended across a depth edge.

Depth is z-depth (distance along the optical axis) of the surface point on *each fisheye pixel's own
ray*: :meth:`EquidistantFisheye.remap_depth` interpolates inverse depth bilinearly, which is exact on
planes (1/z is affine in pinhole pixel coordinates), and falls back to the nearest sample where the four
taps straddle a depth edge (:mod:`lerobot_normals.normals.resample`). Nearest-neighbour depth would put each pixel's depth on a ray up to half a
render pixel away; ``depth_to_normals`` with the exact fisheye model then errs by about 6.4 degrees on
average on the sim's views, against 0.1-0.2 degrees with this remap (tests/envs/test_xarm_sim.py).
Normals are computed on the pinhole render with its intrinsics and remapped with the same map (an
independent reference for the fisheye normals); the pinhole and fisheye share the optical centre and
axes, so normal vectors need no rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "EquidistantFisheye",
    "MIN_IMAGE_SIZE",
    "MAX_IMAGE_SIZE",
    "DEPTH_CONVENTION",
    "LEGACY_DEPTH_CONVENTION",
]

#: How the fisheye's depth is made; recorded with generated data, so data of another kind is never mixed in.
DEPTH_CONVENTION = "z-depth on each fisheye pixel's own ray (inverse depth resampled within surfaces)"
#: What data generated before the convention was recorded holds.
LEGACY_DEPTH_CONVENTION = "nearest-neighbour remap of the pinhole render's z-depth"

MIN_IMAGE_SIZE = 32
MAX_IMAGE_SIZE = 512  # the pinhole render (2x) must fit the model's 1024 px offscreen buffer


@dataclass
class EquidistantFisheye:
    """Square equidistant fisheye of ``size`` pixels with ``fov_deg`` across the image (edge to edge)."""

    size: int
    fov_deg: float = 100.0
    render_scale: float = 2.0
    pinhole_size: int = field(init=False)
    pinhole_fovy_deg: float = field(init=False)
    _depth_resampler: object = field(init=False, default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if (
            not isinstance(self.size, int | np.integer)
            or not MIN_IMAGE_SIZE <= int(self.size) <= MAX_IMAGE_SIZE
        ):
            raise ValueError(
                f"image_size must be an integer in [{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}] for the emulated fisheye "
                f"(it renders a {self.render_scale:g}x pinhole view into a 1024 px buffer); got {self.size!r}"
            )
        corner_theta = math.radians(self.fov_deg / 2) * math.sqrt(2.0)
        if not 0 < self.fov_deg < 180 or corner_theta >= math.radians(80):
            raise ValueError(
                f"fov_deg={self.fov_deg!r}: the image corners would be {math.degrees(corner_theta):.1f} deg off-axis; "
                "a single pinhole render covers at most 80 deg, so fov_deg must be in (0, 113)"
            )
        self.size = int(self.size)
        n = self.size
        self.focal = (n / 2) / math.radians(self.fov_deg / 2)  # pixels per radian at the image edge
        self.center = (n - 1) / 2
        u, v = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64))
        du, dv = u - self.center, v - self.center
        r = np.hypot(du, dv)
        theta = r / self.focal
        scale = np.where(r > 1e-9, np.tan(theta) / np.maximum(r, 1e-9), 1.0 / self.focal)
        x, y = du * scale, dv * scale  # normalised pinhole coordinates
        self._theta = theta.astype(np.float32)
        half_extent = float(np.abs(np.concatenate([x.ravel(), y.ravel()])).max())
        self.pinhole_size = int(round(n * self.render_scale))
        # one extra pixel of margin so bilinear taps stay inside the render
        m = self.pinhole_size
        f_p = (m / 2 - 1.0) / half_extent
        self.pinhole_fovy_deg = math.degrees(2 * math.atan((m / 2) / f_p))
        c_p = (m - 1) / 2
        self.map_x = (x * f_p + c_p).astype(np.float32)
        self.map_y = (y * f_p + c_p).astype(np.float32)
        self.pinhole_focal = f_p

    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 fisheye intrinsics (fx = fy = pixels per radian); use with ``distortion`` in ``cv2.fisheye``."""
        return np.array([[self.focal, 0.0, self.center], [0.0, self.focal, self.center], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """OpenCV fisheye k1..k4: all zero for the exact equidistant model."""
        return np.zeros(4)

    @property
    def pinhole_intrinsics(self) -> np.ndarray:
        m = self.pinhole_size
        c = (m - 1) / 2
        return np.array([[self.pinhole_focal, 0.0, c], [0.0, self.pinhole_focal, c], [0.0, 0.0, 1.0]])

    @property
    def theta(self) -> np.ndarray:
        """Off-axis angle [rad] of every fisheye pixel."""
        return self._theta

    def remap_rgb(self, image: np.ndarray) -> np.ndarray:
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def remap_depth(self, depth: np.ndarray) -> np.ndarray:
        """(m, m) z-depth of the pinhole render (0 = nothing hit) -> the fisheye's (n, n) z-depth.

        Inverse depth bilinear within a surface, nearest across edges: see
        :func:`lerobot_normals.normals.resample.resample_depth` (run here through a
        :class:`~lerobot_normals.normals.resample.DepthResampler` built once: bit-identical, faster).
        """
        m = self.pinhole_size
        if np.shape(depth)[:2] != (m, m):
            raise ValueError(f"depth: expected the ({m}, {m}) pinhole render, got shape {np.shape(depth)}")
        if self._depth_resampler is None:  # the map is fixed: its taps and weights are computed once
            from lerobot_normals.normals.resample import DepthResampler

            self._depth_resampler = DepthResampler(self.map_x, self.map_y, (m, m), self.pinhole_focal)
        return self._depth_resampler(depth)

    def remap_nearest(self, image: np.ndarray) -> np.ndarray:
        """Depth, normals (H, W, 3 float), masks and ids: nearest neighbour, never blended."""
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
