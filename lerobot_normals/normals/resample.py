"""Resample a depth image so that every output pixel's depth lies on that pixel's own ray.

Any change of pixel grid (a fisheye emulated from a pinhole render, a crop and resize of a real depth
camera) must resample depth. Nearest neighbour keeps each value on *some* source pixel's ray, up to
half a source pixel away from the output pixel's ray; ``depth_to_normals`` then sees a surface that
wobbles by that much between neighbours (about 6 degrees of mean normal error on the sim's fisheye).
Bilinear interpolation of depth is wrong on planes too (z is not affine in the pixel coordinates).
Inverse depth is: on a plane 1/z is affine in pinhole pixel coordinates, so its bilinear interpolation
is exact there. :func:`resample_depth` interpolates inverse depth where the four taps lie on one
continuous surface and keeps the nearest sample where they straddle an edge, so no depth is ever
blended across one (the continuity test is ``depth_to_normals``' own grazing-angle test).

The source must be a pinhole image (or one whose rays are close to affine over one pixel, which any
lens is at the scale of a pixel; the exactness claim is for pinhole sources). numpy + OpenCV.

:class:`DepthResampler` is the same resampling for a fixed map, with the taps' indices and weights
computed once: the sim's fisheye remaps every frame through one map. Its output is bit-identical to
:func:`resample_depth` (the same float64 operations in the same order on the same values; pinned by
tests/normals/test_resample.py on synthetic edges, holes and NaN, tests/envs/test_fast_step.py on the
sim's frames) and takes 0.44-0.56 of its time: 1.4-1.5 ms against 2.6-3.1 ms at the sim's 256 px
render to 128 px, 0.45-0.5 against 0.9-1.0 at 64 px (2-core VM at load 3.5, same run, 2026-12-17).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["DepthResampler", "resample_depth", "resize_maps"]


def resize_maps(crop: tuple[int, int, int, int], size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Source coordinates (map_x, map_y), float32 (H', W'), of a crop (left, top, w, h) resized to (H', W').

    Pixel-centre convention (as ``cv2.resize`` and torchvision): u = left + (u' + 0.5) w / W' - 0.5.
    """
    left, top, cw, ch = crop
    out_h, out_w = size
    xs = left + (np.arange(out_w, dtype=np.float64) + 0.5) * cw / out_w - 0.5
    ys = top + (np.arange(out_h, dtype=np.float64) + 0.5) * ch / out_h - 0.5
    map_x, map_y = np.meshgrid(xs, ys)
    return map_x.astype(np.float32), map_y.astype(np.float32)


def resample_depth(
    depth: np.ndarray,
    map_x: np.ndarray,
    map_y: np.ndarray,
    focal_px: float,
    max_grazing_angle_deg: float = 87.0,
) -> np.ndarray:
    """Depth (H, W) or (H, W, 1) at source coordinates (map_x, map_y) -> (H', W') float32; 0 = invalid.

    ``focal_px``: the source camera's focal length in pixels, for the continuity test: the four taps
    are blended only if no two differ in inverse depth by more than a surface seen at
    ``max_grazing_angle_deg`` would across one source pixel, |dw| <= w tan(angle) / f.
    """
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim == 3 and z.shape[-1] == 1:
        z = z[..., 0]
    if z.ndim != 2:
        raise ValueError(f"depth: expected (H, W) or (H, W, 1), got shape {np.shape(depth)}")
    if map_x.shape != map_y.shape:
        raise ValueError(f"map_x {map_x.shape} and map_y {map_y.shape} must have the same shape")
    if not (math.isfinite(focal_px) and focal_px > 0):
        raise ValueError(f"focal_px must be a positive number of pixels, got {focal_px!r}")
    h, w = z.shape
    good = np.isfinite(z) & (z > 0)
    inv = np.where(good, 1.0 / np.where(good, z, 1.0), 0.0)
    x0 = np.clip(np.floor(map_x).astype(np.int64), 0, max(w - 2, 0))
    y0 = np.clip(np.floor(map_y).astype(np.int64), 0, max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx = np.clip(map_x - x0, 0.0, 1.0)
    fy = np.clip(map_y - y0, 0.0, 1.0)
    taps = np.stack([inv[y0, x0], inv[y0, x1], inv[y1, x0], inv[y1, x1]])
    blend = (1 - fy) * ((1 - fx) * taps[0] + fx * taps[1]) + fy * ((1 - fx) * taps[2] + fx * taps[3])
    w_min, w_max = taps.min(axis=0), taps.max(axis=0)
    tan = math.tan(math.radians(max_grazing_angle_deg))
    smooth = (w_min > 0) & (w_max - w_min <= w_min * tan / focal_px)
    nearest = cv2.remap(
        np.where(good, z, 0.0).astype(np.float32),
        map_x,
        map_y,
        cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return np.where(smooth, 1.0 / np.where(smooth, blend, 1.0), nearest).astype(np.float32)


class DepthResampler:
    """:func:`resample_depth` through one fixed map: ``DepthResampler(map_x, map_y, (H, W), f)(depth)``.

    Precomputes what depends on the map only (the four taps' flat indices, the bilinear weights, the
    continuity threshold's factor); each call gathers the taps, inverts them and blends, exactly as
    :func:`resample_depth` does on the whole image (identical output, bit for bit).
    """

    def __init__(
        self,
        map_x: np.ndarray,
        map_y: np.ndarray,
        source_shape: tuple[int, int],
        focal_px: float,
        max_grazing_angle_deg: float = 87.0,
    ) -> None:
        if map_x.shape != map_y.shape:
            raise ValueError(f"map_x {map_x.shape} and map_y {map_y.shape} must have the same shape")
        if not (math.isfinite(focal_px) and focal_px > 0):
            raise ValueError(f"focal_px must be a positive number of pixels, got {focal_px!r}")
        h, w = (int(v) for v in source_shape)
        if h < 1 or w < 1:
            raise ValueError(f"source_shape: expected (H, W) of the source depth, got {source_shape!r}")
        self.source_shape = (h, w)
        self.map_x, self.map_y = map_x, map_y
        self.focal_px = float(focal_px)
        x0 = np.clip(np.floor(map_x).astype(np.int64), 0, max(w - 2, 0))
        y0 = np.clip(np.floor(map_y).astype(np.int64), 0, max(h - 2, 0))
        x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
        self._taps = np.stack([y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1])
        self._fx = np.clip(map_x - x0, 0.0, 1.0)
        self._fy = np.clip(map_y - y0, 0.0, 1.0)
        self._gx, self._gy = 1 - self._fx, 1 - self._fy
        self._tan = math.tan(math.radians(max_grazing_angle_deg))

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        """Depth (H, W) or (H, W, 1) of the source -> (H', W') float32; 0 = invalid."""
        z = np.asarray(depth)
        if z.ndim == 3 and z.shape[-1] == 1:
            z = z[..., 0]
        if z.shape != self.source_shape:
            raise ValueError(
                f"depth: expected shape {self.source_shape} (or {(*self.source_shape, 1)}), the source this "
                f"resampler was built for, got shape {np.shape(depth)}"
            )
        # the four taps in one gather; float32 -> float64 is exact: the values resample_depth inverts
        t = np.take(z.reshape(-1), self._taps).astype(np.float64, copy=False)
        # 1/z where z > 0, else 0: resample_depth's where(good, 1/z, 0) (an inf tap gives 1/inf = 0 there too)
        ok = t > 0
        inv = np.divide(1.0, t, out=np.zeros_like(t), where=ok)
        fx, fy, gx, gy = self._fx, self._fy, self._gx, self._gy
        blend = gy * (gx * inv[0] + fx * inv[1]) + fy * (gx * inv[2] + fx * inv[3])
        w_min = np.minimum(np.minimum(inv[0], inv[1]), np.minimum(inv[2], inv[3]))
        w_max = np.maximum(np.maximum(inv[0], inv[1]), np.maximum(inv[2], inv[3]))
        smooth = (w_min > 0) & (w_max - w_min <= w_min * self._tan / self.focal_px)
        if z.dtype == np.float32:  # remap first, then zero what was not a valid depth: 4x fewer pixels
            nearest = cv2.remap(z, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
            nearest[~(np.isfinite(nearest) & (nearest > 0))] = 0.0
        else:
            source = np.where(np.isfinite(z) & (z > 0), z, 0.0).astype(np.float32)
            nearest = cv2.remap(
                source, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE
            )
        out = nearest.astype(np.float64)
        np.divide(1.0, blend, out=out, where=smooth)
        return out.astype(np.float32)
