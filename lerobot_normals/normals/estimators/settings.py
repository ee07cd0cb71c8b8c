"""The normal-estimation settings, declared once: which estimator, and which camera it sees through.

:class:`NormalEstimationSettings` owns the six settings (``estimator``, ``estimator_options``,
``intrinsics``, ``fovy_deg``, ``camera_model``, ``distortion``), their defaults, their checks
(:meth:`~NormalEstimationSettings.check`, each error naming the setting as its user spells it) and
the rule for the camera a frame is estimated with (:meth:`~NormalEstimationSettings.camera_for`).
Everything that estimates normals takes them from here:

* ``NormalAnnotator`` / ``NormalEstimationTransform`` (:mod:`lerobot_normals.transforms`) build one
  from their keyword arguments and check it;
* the ``normal_estimation`` processor step and ``lerobot-normals annotate``'s options *are* one
  (dataclass subclasses): their fields, flags (``--estimator=...``) and saved JSON keep the same flat
  names, now inherited instead of written again;
* ``--policy.type=visuo_normal`` (``normal_estimator``, ``normal_estimator_*``) and ``lerobot-normals
  pretrain`` (``normal_estimator``, ``intrinsics``, ...) keep their flat, differently named fields,
  because those names are what users type (``--policy.normal_estimator=depth``) and what every saved
  policy config holds, and a nested dataclass would change both; they only *declare* the fields and
  delegate the checks and the camera rule to a settings object built from them
  (``VisuoNormalConfig.normal_estimation``, ``PretrainConfig.normal_estimation``), with a flag map so
  errors say ``--policy.normal_estimator_intrinsics``;
* the SSL frame reader (:func:`lerobot_normals.ssl.frames.load_frames`) takes a settings object.

Which camera a frame is estimated with, first match wins: ``intrinsics`` (with ``camera_model`` and
``distortion``); the camera recorded with the data; a pinhole with ``fovy_deg``; nothing (the
estimator assumes a 60-degree pinhole and warns once).

Only the core (cameras, estimators) is imported, so every layer may use this module.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from lerobot_normals.normals.cameras import Camera, check_camera_model

__all__ = ["ESTIMATION_FIELDS", "NormalEstimationSettings"]


@dataclass
class NormalEstimationSettings:
    """Which registered estimator makes the normals and the camera it back-projects through."""

    # Registered estimator (depth | dsine | marigold, or one registered later) and its keyword options,
    # e.g. {device: cpu}.
    estimator: str = "depth"
    estimator_options: dict[str, Any] = field(default_factory=dict)
    # Camera: a 3x3 pixel matrix at the image resolution, with its lens (camera_model = pinhole |
    # equidistant | opencv_fisheye, and distortion = k1..k4 for opencv_fisheye), or a vertical FOV in
    # degrees (pinhole). Neither: the camera recorded with the data (info.camera, which `lerobot-normals
    # generate` writes), else a 60 degree FOV across the longer side is assumed.
    intrinsics: list[list[float]] | None = None
    fovy_deg: float | None = None
    camera_model: str = "pinhole"
    distortion: list[float] | None = None

    def estimation_settings(self) -> NormalEstimationSettings:
        """These six settings alone (a subclass, e.g. a processor step or a CLI config, sheds its own fields)."""
        return NormalEstimationSettings(**{name: getattr(self, name) for name in ESTIMATION_FIELDS})

    def check(self, flags: Mapping[str, str] | None = None, *, registry: bool = True) -> None:
        """Raise a ValueError naming the first bad setting (as ``flags[field]`` spells it; default: the
        field's name) and the fix. ``registry``: also build the estimator, which checks its name and
        options (cheap: learned backends load their weights on the first call)."""

        def say(name: str, value: Any) -> str:
            spelled = (flags or {}).get(name, name)
            return f"{spelled}={value}" if spelled.startswith("--") else f"{spelled}={value!r}"

        def flag(name: str) -> str:
            return (flags or {}).get(name, name)

        if not isinstance(self.estimator, str) or not self.estimator:
            raise ValueError(
                f"{say('estimator', self.estimator)}: expected the name of a registered estimator"
            )
        if not isinstance(self.estimator_options, Mapping):
            raise ValueError(
                f"{say('estimator_options', self.estimator_options)}: expected a mapping of the estimator's "
                "options, e.g. {device: cpu}"
            )
        if self.fovy_deg is not None and not (
            isinstance(self.fovy_deg, int | float)
            and math.isfinite(self.fovy_deg)
            and 0 < self.fovy_deg < 180
        ):
            raise ValueError(
                f"{say('fovy_deg', self.fovy_deg)}: expected a vertical field of view in degrees, in (0, 180)"
            )
        try:
            check_camera_model(self.camera_model).check_coefficients(self.distortion)
        except ValueError as err:
            detail = str(err).removeprefix("distortion: ")
            raise ValueError(
                f"{say('camera_model', self.camera_model)} / {flag('distortion')}: {detail}"
            ) from err
        if self.intrinsics is not None:
            try:
                Camera(self.camera_model, self.intrinsics, self.distortion or ())
            except (ValueError, TypeError) as err:
                raise ValueError(f"{flag('intrinsics')}: {str(err).removeprefix('intrinsics: ')}") from err
        elif self.camera_model != "pinhole":
            raise ValueError(
                f"{say('camera_model', self.camera_model)} needs {flag('intrinsics')} (that model's 3x3 matrix at "
                "the image resolution); without them the camera recorded with the data, or a pinhole, is used"
            )
        if registry:
            self.make_estimator()

    def make_estimator(self):  # noqa: ANN201  (a NormalEstimator; imported lazily, it imports the backends)
        """The estimator these settings name, built with their options."""
        from lerobot_normals.normals.estimators import make_estimator

        return make_estimator(self.estimator, **dict(self.estimator_options))

    def camera_for(
        self, height: int, width: int, recorded: Camera | None = None, where: str = "image"
    ) -> Camera | None:
        """The camera a (height, width) frame is estimated with (see the module docstring); None: unknown.

        ``recorded``: the camera recorded with the data, used when no intrinsics are given; one of another
        image size is refused (its intrinsics would be wrong by the scale). ``where`` names the image.
        """
        from lerobot_normals.normals.geometry import intrinsics_from_fovy

        if self.intrinsics is not None:
            cam = Camera(self.camera_model, self.intrinsics, self.distortion or ())
            cx, cy = cam.intrinsics[0][2], cam.intrinsics[1][2]
            if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
                raise ValueError(
                    f"intrinsics: principal point ({cx:g}, {cy:g}) lies outside {where}'s {width}x{height} "
                    "image; intrinsics must be given at the image resolution"
                )
            return cam
        if recorded is not None:
            recorded.check_image(height, width, what=where)
            return recorded
        if self.fovy_deg is not None:
            return Camera("pinhole", intrinsics_from_fovy(height, width, self.fovy_deg).tolist())
        return None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: plain lists and floats."""
        return {
            "estimator": self.estimator,
            "estimator_options": dict(self.estimator_options),
            "intrinsics": None
            if self.intrinsics is None
            else [[float(v) for v in r] for r in self.intrinsics],
            "fovy_deg": None if self.fovy_deg is None else float(self.fovy_deg),
            "camera_model": self.camera_model,
            "distortion": None if self.distortion is None else [float(c) for c in self.distortion],
        }


#: The settings' field names, in declaration order.
ESTIMATION_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(NormalEstimationSettings))
