"""Background sources for green-screen replacement, behind one registry.

Each source is a small class with ``sample(n, height, width, generator) -> (n, 3, H, W)`` float in
[0, 1]. All randomness comes from the ``torch.Generator`` passed in, so a seed fixes the output.
Procedural textures are made on the fly (no files to ship); ``folder`` draws random crops of user
images. ``make_background_source(name, **kwargs)`` is the one entry point.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from lerobot_normals.registry import Registry

__all__ = [
    "BACKGROUND_SOURCES",
    "BackgroundSource",
    "register_background",
    "make_background_source",
    "PROCEDURAL_FAMILIES",
]

BACKGROUND_SOURCES: Registry[BackgroundSource] = Registry("background source")
register_background = BACKGROUND_SOURCES.register


def make_background_source(name: str, **kwargs) -> BackgroundSource:
    """Build a registered background source by name (``procedural``, ``noise``, ``folder``, ...)."""
    return BACKGROUND_SOURCES.build(name, **kwargs)


class BackgroundSource(ABC):
    name: str = ""

    @abstractmethod
    def sample(self, n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        """``n`` backgrounds, float32 (n, 3, height, width) in [0, 1]."""


def _rand(generator: torch.Generator, *shape: int) -> torch.Tensor:
    return torch.rand(shape, generator=generator)


def _colours(generator: torch.Generator, n: int) -> torch.Tensor:
    """(n, 3, 1, 1) random colours."""
    return _rand(generator, n, 3, 1, 1)


def _coords(n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
    """Per-image rotated pixel coordinates (n, H, W), in pixels along a random direction."""
    theta = _rand(generator, n, 1, 1) * math.pi
    yy, xx = torch.meshgrid(
        torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32), indexing="ij"
    )
    return xx * torch.cos(theta) + yy * torch.sin(theta), -xx * torch.sin(theta) + yy * torch.cos(theta)


@register_background("solid")
class SolidColour(BackgroundSource):
    """A uniform random colour: the simplest colour field."""

    def sample(self, n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        return _colours(generator, n).expand(n, 3, height, width).contiguous()


@register_background("color_field")
class ColourField(BackgroundSource):
    """Smooth random colour blobs: a coarse random RGB grid upsampled bicubically."""

    def __init__(self, min_cells: int = 2, max_cells: int = 5) -> None:
        self.min_cells, self.max_cells = int(min_cells), int(max_cells)

    def sample(self, n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        out = []
        for _ in range(n):
            cells = int(torch.randint(self.min_cells, self.max_cells + 1, (1,), generator=generator))
            grid = _rand(generator, 1, 3, cells, cells)
            out.append(F.interpolate(grid, size=(height, width), mode="bicubic", align_corners=True))
        return torch.cat(out).clamp_(0.0, 1.0)


@register_background("noise")
class FractalNoise(BackgroundSource):
    """Multi-octave value noise tinted between two random colours (Perlin-like clutter)."""

    def __init__(
        self, octaves: int = 4, base_cells: tuple[int, int] = (2, 8), persistence: float = 0.55
    ) -> None:
        self.octaves, self.base_cells, self.persistence = int(octaves), tuple(base_cells), float(persistence)

    def sample(self, n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        out = []
        for _ in range(n):
            cells = int(torch.randint(self.base_cells[0], self.base_cells[1] + 1, (1,), generator=generator))
            field = torch.zeros(1, 1, height, width)
            amp, total = 1.0, 0.0
            for o in range(self.octaves):
                c = min(cells * 2**o, max(height, width))
                grid = _rand(generator, 1, 1, c + 1, c + 1)
                field += amp * F.interpolate(grid, size=(height, width), mode="bilinear", align_corners=True)
                total += amp
                amp *= self.persistence
            field = field / total
            lo, hi = field.amin(), field.amax()
            t = (field - lo) / (hi - lo + 1e-6)
            a, b = _colours(generator, 2)
            out.append(a * (1 - t) + b * t)
        return torch.cat(out)


@register_background("stripes")
class Stripes(BackgroundSource):
    """Two-colour stripes at a random angle, period and softness."""

    def __init__(self, min_period: float = 4.0, max_period: float = 40.0) -> None:
        self.min_period, self.max_period = float(min_period), float(max_period)

    def sample(self, n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        u, _ = _coords(n, height, width, generator)
        period = self.min_period + _rand(generator, n, 1, 1) * (self.max_period - self.min_period)
        phase = _rand(generator, n, 1, 1) * 2 * math.pi
        sharp = 1.0 + 9.0 * _rand(generator, n, 1, 1)
        t = torch.sigmoid(sharp * torch.sin(2 * math.pi * u / period + phase)).unsqueeze(1)
        a, b = _colours(generator, n), _colours(generator, n)
        return a * (1 - t) + b * t


@register_background("checkers")
class Checkers(BackgroundSource):
    """A rotated two-colour checkerboard with a random cell size."""

    def __init__(self, min_cell: float = 4.0, max_cell: float = 32.0) -> None:
        self.min_cell, self.max_cell = float(min_cell), float(max_cell)

    def sample(self, n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        u, v = _coords(n, height, width, generator)
        cell = self.min_cell + _rand(generator, n, 1, 1) * (self.max_cell - self.min_cell)
        t = ((torch.floor(u / cell) + torch.floor(v / cell)) % 2).unsqueeze(1)
        a, b = _colours(generator, n), _colours(generator, n)
        return a * (1 - t) + b * t


@register_background("gradient")
class Gradient(BackgroundSource):
    """A linear gradient between two random colours along a random direction."""

    def sample(self, n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        u, _ = _coords(n, height, width, generator)
        lo = u.flatten(1).amin(1).view(n, 1, 1)
        hi = u.flatten(1).amax(1).view(n, 1, 1)
        t = ((u - lo) / (hi - lo + 1e-6)).unsqueeze(1)
        a, b = _colours(generator, n), _colours(generator, n)
        return a * (1 - t) + b * t


PROCEDURAL_FAMILIES: tuple[str, ...] = ("solid", "color_field", "noise", "stripes", "checkers", "gradient")


@register_background("procedural")
class Procedural(BackgroundSource):
    """Each image from a uniformly drawn procedural family (the default; GreenAug found random textures best)."""

    def __init__(self, families: tuple[str, ...] | list[str] = PROCEDURAL_FAMILIES) -> None:
        unknown = [f for f in families if f not in PROCEDURAL_FAMILIES]
        if unknown or not families:
            raise ValueError(
                f"families must be a non-empty subset of {PROCEDURAL_FAMILIES}, got {families!r}"
            )
        self.sources = [BACKGROUND_SOURCES[f]() for f in families]

    def sample(self, n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        picks = torch.randint(len(self.sources), (n,), generator=generator).tolist()
        return torch.cat([self.sources[k].sample(1, height, width, generator) for k in picks])


_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".webp"}


@register_background("folder")
class ImageFolder(BackgroundSource):
    """Random crops of the images in a folder, at a random scale of the image, resized to the frame."""

    def __init__(
        self, path: str | Path, min_scale: float = 0.3, max_scale: float = 1.0, cache_size: int = 256
    ) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise FileNotFoundError(f"background folder {str(self.path)!r} does not exist")
        self.files = sorted(p for p in self.path.rglob("*") if p.suffix.lower() in _IMAGE_SUFFIXES)
        if not self.files:
            raise ValueError(f"no images ({', '.join(sorted(_IMAGE_SUFFIXES))}) in {str(self.path)!r}")
        if not 0.0 < min_scale <= max_scale <= 1.0:
            raise ValueError(f"need 0 < min_scale <= max_scale <= 1, got {min_scale}, {max_scale}")
        self.min_scale, self.max_scale, self.cache_size = float(min_scale), float(max_scale), int(cache_size)
        self._cache: dict[int, np.ndarray] = {}

    def _load(self, idx: int) -> np.ndarray:
        if idx not in self._cache:
            bgr = cv2.imread(str(self.files[idx]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError(f"could not read background image {str(self.files[idx])!r}")
            if len(self._cache) >= self.cache_size:
                self._cache.pop(next(iter(self._cache)))
            self._cache[idx] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return self._cache[idx]

    def sample(self, n: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
        out = []
        for _ in range(n):
            img = self._load(int(torch.randint(len(self.files), (1,), generator=generator)))
            ih, iw = img.shape[:2]
            scale = self.min_scale + float(_rand(generator, 1)) * (self.max_scale - self.min_scale)
            # largest crop with the frame's aspect ratio, shrunk by sqrt(scale) per side (scale = area fraction)
            ch = min(ih, iw * height / width) * math.sqrt(scale)
            cw = ch * width / height
            ch, cw = max(1, int(round(ch))), max(1, int(round(cw)))
            y0 = int(float(_rand(generator, 1)) * (ih - ch + 1))
            x0 = int(float(_rand(generator, 1)) * (iw - cw + 1))
            crop = img[y0 : y0 + ch, x0 : x0 + cw]
            interp = cv2.INTER_AREA if ch > height else cv2.INTER_LINEAR
            crop = cv2.resize(crop, (width, height), interpolation=interp)
            out.append(torch.from_numpy(crop).permute(2, 0, 1).float().div_(255.0))
        return torch.stack(out)
