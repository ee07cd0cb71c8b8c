"""Procedural frames of a *physical* green screen, with the true background mask (tests, benchmark).

Why: the MuJoCo scene (:mod:`.scene`) shows one even key green, and any keyer scores ~1.0 on it; a
cloth or painted screen in a lab does not. These frames reproduce what a camera sees of one, so the
keyer can be measured where it fails, without shipping image files. Every frame is built at twice
the size and area-downsampled (anti-aliased edges, mixed pixels as a lens gives them), and has:

- a screen green drawn from measured-looking paints (``SCREEN_GREENS``: broadcast green and duller,
  bluer and yellower greens such as (40, 151, 86) and (55, 152, 78));
- uneven light: a linear gradient in a random direction whose far corner is at ``dim`` (0.45-0.6) of
  the bright one, a vignette, low-frequency cloth shading (+-4 %), and a white-balance drift of a few
  per cent across the frame;
- a robot arm (grey/white links, black gripper) entering from an edge and casting a soft shadow on
  the screen (the screen in it at 0.5-0.7 of its light);
- three to six shaded objects of ordinary, non-green colours (``FOREGROUND_COLOURS``), with green
  spill on their edges (up to 30 % screen light, fading over ~3 px);
- lens blur (sigma 0.5-1.3 px), sensor noise (read sigma 2-5 grey levels plus shot noise) and JPEG
  compression at quality 60-90 (``cv2.imencode``, 4:2:0 chroma).

About 20 % of a frame is foreground (the smallest screen share in 48 frames: 73 %). On
``physical_screen_set(24)`` the old fixed-key default scores a mean background IoU of 0.203 (7
frames without key), the default keyer 0.973 (see ``keying.py``); on clean frames (no noise, blur or
JPEG, even light) the default scores 0.987, the old default 0.73 (it keys only the broadcast green).

:func:`physical_screen_frame` makes one frame from a seed; :func:`physical_screen_episode` makes
consecutive frames of one episode (static scene, one moving object, independent noise per frame).
``background`` is the area fraction of screen in each output pixel > 0.5, taken before blur/noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "SCREEN_GREENS",
    "FOREGROUND_COLOURS",
    "PhysicalScreenFrame",
    "physical_screen_frame",
    "physical_screen_episode",
    "physical_screen_set",
]

#: screen paints/cloths under a white light, 8-bit RGB: broadcast green, then duller, bluer, yellower
SCREEN_GREENS: tuple[tuple[int, int, int], ...] = (
    (0, 177, 64),
    (40, 151, 86),
    (55, 152, 78),
    (30, 150, 110),
    (70, 165, 60),
    (25, 135, 70),
)

#: ordinary object colours (none of them green): red, blue, yellow, orange, white, black, grey, skin,
#: wood, purple, navy, pink, cardboard
FOREGROUND_COLOURS: tuple[tuple[int, int, int], ...] = (
    (190, 40, 35),
    (40, 70, 180),
    (220, 190, 40),
    (230, 120, 30),
    (225, 225, 220),
    (30, 30, 32),
    (128, 128, 130),
    (205, 150, 125),
    (140, 95, 55),
    (120, 60, 140),
    (45, 55, 95),
    (220, 110, 150),
    (180, 150, 110),
)


_OVERRIDABLE = ("dim", "blur", "noise", "quality", "wb_drift", "spill", "shadow_strength")


@dataclass
class PhysicalScreenFrame:
    rgb: np.ndarray  # (H, W, 3) uint8, what the camera delivers (after blur, noise, JPEG)
    background: np.ndarray  # (H, W) bool, True where the screen is seen
    screen_rgb: tuple[int, int, int]  # the paint under full light
    params: dict  # the drawn settings, for messages
    extra_masks: list[np.ndarray]  # (H, W) bool of each of ``extra_objects``


def _screen_light(rng: np.random.Generator, h: int, w: int, dim: float) -> np.ndarray:
    """(H, W) multiplicative light on the screen: gradient to ``dim``, vignette, cloth shading."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    theta = rng.uniform(0, 2 * np.pi)
    t = xx * np.cos(theta) + yy * np.sin(theta)
    t = (t - t.min()) / max(float(t.max() - t.min()), 1.0)
    light = 1.0 - (1.0 - dim) * t
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    light *= 1.0 - 0.06 * r2 / 2.0
    cloth = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), h / 10)
    cloth /= max(float(np.abs(cloth).max()), 1e-6)
    return light * (1.0 + 0.04 * cloth)


def _white_balance(rng: np.random.Generator, h: int, w: int, drift: float) -> np.ndarray:
    """(H, W, 3) per-channel gain drifting by up to ``drift`` across the frame (mixed light temperatures)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    theta = rng.uniform(0, 2 * np.pi)
    t = (xx * np.cos(theta) + yy * np.sin(theta)) / max(h, w)
    gains = rng.uniform(-drift, drift, size=3).astype(np.float32)
    return 1.0 + t[..., None] * gains


def _arm(rng: np.random.Generator, h: int, w: int) -> tuple[list[np.ndarray], list[int]]:
    """Polyline joints of an arm entering from the top or a side, and link widths (pixels)."""
    edge = rng.integers(3)
    if edge == 0:
        start = np.array([rng.uniform(0.2, 0.8) * w, -0.05 * h])
    elif edge == 1:
        start = np.array([-0.05 * w, rng.uniform(0.1, 0.5) * h])
    else:
        start = np.array([1.05 * w, rng.uniform(0.1, 0.5) * h])
    target = np.array([rng.uniform(0.3, 0.7) * w, rng.uniform(0.35, 0.65) * h])
    elbow = (start + target) / 2 + rng.uniform(-0.15, 0.15, size=2) * np.array([w, h])
    widths = [int(rng.uniform(0.1, 0.15) * w), int(rng.uniform(0.08, 0.12) * w)]
    return [start, elbow, target], widths


def _draw_arm(img, mask, joints, widths, colours, scale) -> None:
    for (a, b), width, colour in zip(zip(joints[:-1], joints[1:], strict=True), widths, colours, strict=True):
        pa, pb = tuple(int(v) for v in a * scale), tuple(int(v) for v in b * scale)
        cv2.line(img, pa, pb, colour, int(width * scale), cv2.LINE_AA)
        cv2.line(mask, pa, pb, 1.0, int(width * scale), cv2.LINE_8)
    tip = tuple(int(v) for v in joints[-1] * scale)
    r = int(widths[-1] * scale * 0.7)
    cv2.circle(img, tip, r, (25.0, 25.0, 28.0), -1, cv2.LINE_AA)
    cv2.circle(mask, tip, r, 1.0, -1, cv2.LINE_8)


def _draw_object(rng, img, mask, cx, cy, size, colour) -> None:
    """A filled ellipse, rotated rectangle or polygon in ``colour``, shaded by a linear ramp."""
    h, w = mask.shape
    shape = np.zeros((h, w), np.uint8)
    kind = rng.integers(3)
    if kind == 0:
        axes = (int(size * rng.uniform(0.6, 1.0)), int(size * rng.uniform(0.4, 0.8)))
        cv2.ellipse(shape, (int(cx), int(cy)), axes, rng.uniform(0, 180), 0, 360, 255, -1)
    elif kind == 1:
        box = cv2.boxPoints(
            ((cx, cy), (size * rng.uniform(1.0, 1.8), size * rng.uniform(0.7, 1.3)), rng.uniform(0, 90))
        )
        cv2.fillPoly(shape, [box.astype(np.int32)], 255)
    else:
        n = rng.integers(5, 8)
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = size * rng.uniform(0.6, 1.0, n)
        pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], -1).astype(np.int32)
        cv2.fillPoly(shape, [pts], 255)
    inside = shape > 0
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    theta = rng.uniform(0, 2 * np.pi)
    ramp = ((xx - cx) * np.cos(theta) + (yy - cy) * np.sin(theta)) / max(size, 1.0)
    shade = np.clip(0.85 + 0.2 * ramp, 0.55, 1.15)
    img[inside] = np.clip(np.asarray(colour, np.float32)[None] * shade[inside][:, None], 0, 255)
    mask[inside] = 1.0


def _compose(scene: dict, h: int, w: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """The clean frame (float, 0-255), drawn at 2x and area-downsampled, its foreground coverage, and
    the coverage of each of ``scene["extra"]``'s objects."""
    s = 2
    H, W = h * s, w * s
    lrng = np.random.default_rng(scene["light_seed"])
    light = cv2.resize(_screen_light(lrng, h, w, scene["dim"]), (W, H), interpolation=cv2.INTER_LINEAR)
    balance = cv2.resize(
        _white_balance(lrng, h, w, scene["wb_drift"]), (W, H), interpolation=cv2.INTER_LINEAR
    )
    joints, widths = scene["arm"]
    # the screen, lit unevenly, with the arm's soft shadow
    shadow = np.zeros((H, W), np.float32)
    offset = scene["shadow_offset"]
    _draw_arm(
        np.zeros((H, W, 3), np.float32), shadow, [j + offset for j in joints], widths, scene["arm_colours"], s
    )
    light = light * (1.0 - scene["shadow_strength"] * cv2.GaussianBlur(shadow, (0, 0), 0.04 * W))
    screen = np.asarray(scene["screen_rgb"], np.float32)[None, None] * light[..., None]
    img = screen.copy()
    fg = np.zeros((H, W), np.float32)
    for cx, cy, size, colour, seed in scene["objects"]:
        _draw_object(np.random.default_rng(seed), img, fg, cx * s, cy * s, size * s, colour)
    _draw_arm(img, fg, joints, widths, scene["arm_colours"], s)
    extra = []  # on top of everything, so all of each is seen
    for cx, cy, size, colour in scene["extra"]:
        own = np.zeros((H, W), np.float32)
        _draw_object(np.random.default_rng(0), img, own, cx * w * s, cy * h * s, size * w * s, colour)
        for other in extra:
            other *= 1.0 - own
        fg = np.maximum(fg, own)
        extra.append(own)
    # green spill: the screen's light on object edges, fading over ~3 px
    spill = (scene["spill"] * cv2.GaussianBlur(1.0 - fg, (0, 0), 3.0 * s) * fg)[..., None]
    img = (img * (1.0 - spill) + spill * screen) * balance
    down = [cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA) for x in (img, fg, *extra)]
    return down[0], down[1], down[2:]


def _camera(rng: np.random.Generator, img: np.ndarray, blur: float, noise: float, quality: int) -> np.ndarray:
    """Lens blur, sensor noise (read + shot), 8-bit quantisation and JPEG, like a webcam stream."""
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    sigma = np.sqrt(noise**2 + 0.02 * np.maximum(img, 0.0))
    img = img + rng.standard_normal(img.shape).astype(np.float32) * sigma
    u8 = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(u8, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # pragma: no cover
        raise RuntimeError("JPEG encoding failed")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _scene(rng: np.random.Generator, h: int, w: int, screen_rgb: tuple[int, int, int] | None) -> dict:
    if screen_rgb is None:
        screen_rgb = SCREEN_GREENS[int(rng.integers(len(SCREEN_GREENS)))]
    grey = rng.uniform(150, 220)
    arm_colours = [(grey, grey, grey * rng.uniform(0.97, 1.03)), (grey * 0.9,) * 3]
    n_obj = int(rng.integers(3, 7))
    objects = []
    for _ in range(n_obj):
        colour = FOREGROUND_COLOURS[int(rng.integers(len(FOREGROUND_COLOURS)))]
        objects.append(
            (
                rng.uniform(0.15, 0.85) * w,
                rng.uniform(0.45, 0.9) * h,
                rng.uniform(0.1, 0.2) * w,
                colour,
                int(rng.integers(2**31)),
            )
        )
    return {
        "screen_rgb": tuple(int(c) for c in screen_rgb),
        "dim": float(rng.uniform(0.45, 0.6)),
        "arm": _arm(rng, h, w),
        "arm_colours": arm_colours,
        "objects": objects,
        "shadow_offset": rng.uniform(-0.12, 0.12, size=2) * np.array([w, h]),
        "shadow_strength": float(rng.uniform(0.3, 0.5)),
        "light_seed": int(rng.integers(2**31)),
        "blur": float(rng.uniform(0.5, 1.3)),
        "noise": float(rng.uniform(2.0, 5.0)),
        "quality": int(rng.integers(60, 91)),
        "wb_drift": 0.04,
        "spill": 0.3,
        "extra": [],
    }


def _render(scene: dict, h: int, w: int, camera_rng: np.random.Generator) -> PhysicalScreenFrame:
    img, cover, extra = _compose(scene, h, w)
    rgb = _camera(camera_rng, img, scene["blur"], scene["noise"], scene["quality"])
    params = {k: scene[k] for k in ("screen_rgb", *_OVERRIDABLE)}
    return PhysicalScreenFrame(rgb, cover < 0.5, scene["screen_rgb"], params, [e >= 0.5 for e in extra])


def physical_screen_frame(
    seed: int,
    height: int = 128,
    width: int = 128,
    *,
    screen_rgb: tuple[int, int, int] | None = None,
    extra_objects: list[tuple[float, float, float, tuple[int, int, int]]] = (),
    **overrides,
) -> PhysicalScreenFrame:
    """One frame of a physical screen; everything random comes from ``seed``.

    ``extra_objects``: (cx, cy, size, rgb) with position and size as fractions of the frame, drawn
    on top of the random objects (their masks come back in ``extra_masks``: e.g. a green object).
    ``overrides``: any of ``dim, blur, noise, quality, wb_drift, spill, shadow_strength`` (a harder
    or easier camera than the drawn one)."""
    unknown = set(overrides) - set(_OVERRIDABLE)
    if unknown:
        raise ValueError(
            f"physical_screen_frame: unknown overrides {sorted(unknown)}; expected {_OVERRIDABLE}"
        )
    rng = np.random.default_rng(seed)
    scene = _scene(rng, height, width, screen_rgb)
    scene.update(overrides, extra=list(extra_objects))
    return _render(scene, height, width, rng)


def physical_screen_set(
    n: int = 24, height: int = 128, width: int = 128, *, first_seed: int = 0
) -> list[PhysicalScreenFrame]:
    """``n`` frames cycling through ``SCREEN_GREENS`` (each green the same number of times +-1)."""
    return [
        physical_screen_frame(first_seed + i, height, width, screen_rgb=SCREEN_GREENS[i % len(SCREEN_GREENS)])
        for i in range(n)
    ]


def physical_screen_episode(
    seed: int, n_frames: int = 8, height: int = 128, width: int = 128, *, step: float = 3.0
) -> tuple[list[PhysicalScreenFrame], list[np.ndarray]]:
    """Consecutive frames of one episode: the scene is fixed, the first object moves ``step`` px per
    frame to the right, every frame has its own sensor noise (and JPEG of that noise).

    Returns the frames and, per frame, the (H, W) bool mask of pixels the moving object covers or
    comes within 3 px of (the region that is allowed to change)."""
    rng = np.random.default_rng(seed)
    scene = _scene(rng, height, width, None)
    frames, moving = [], []
    cx0, cy, size, colour, obj_seed = scene["objects"][0]
    for t in range(n_frames):
        sc = dict(scene)
        sc["objects"] = [(cx0 + step * t, cy, size, colour, obj_seed), *scene["objects"][1:]]
        frames.append(_render(sc, height, width, np.random.default_rng([seed, t])))
        cover = np.zeros((2 * height, 2 * width), np.float32)
        scratch = np.zeros((2 * height, 2 * width, 3), np.float32)
        _draw_object(
            np.random.default_rng(obj_seed), scratch, cover, (cx0 + step * t) * 2, cy * 2, size * 2, colour
        )
        cover = cv2.resize(cover, (width, height), interpolation=cv2.INTER_AREA) > 0
        moving.append(cv2.dilate(cover.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0)
    return frames, moving
