"""Add ``observation.normal`` to LeRobot data on the fly.

LeRobot's ``ImageTransforms`` can only modify existing camera keys, so a derived key needs either a
dataset wrapper (:class:`NormalEstimationTransform`, here) or a policy ProcessorStep
(:mod:`lerobot_normals.processor`). Both share :class:`NormalAnnotator`, which holds the settings,
builds the estimator lazily (so it is never pickled into DataLoader workers or saved configs) and
knows the key conventions:

* camera ``<cam>`` is ``observation.images.<cam>``; its depth is ``observation.images.<cam>_depth``;
* one configured camera -> ``observation.normal``; several -> ``observation.normal.<cam>``;
* with ``image_keys=True``, every camera's normals also as ``observation.images.<cam>_normal``, in the
  storage encoding as a float image: ``encode_normals(n, valid) / 255`` (channel-first, in [0, 1],
  invalid pixels 0), exactly what LeRobot returns for a normal stored as a PNG ``image`` feature. LeRobot's
  image policies (ACT, Diffusion Policy, VQ-BeT, SmolVLA) take any ``observation.images.<name>`` as a
  camera, so this is how normals reach them, in training from an annotated dataset and live at
  deployment alike (the same values, bit for bit). Like ``_depth``, the ``_normal`` suffix marks a key
  that is not an RGB camera: :func:`camera_names` skips it and a camera may not be named ``<x>_normal``.

This module does not import LeRobot, so it stays cheap to import.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

import torch

from lerobot_normals.normals.cameras import Camera, check_camera_model
from lerobot_normals.normals.codec import encode_normals
from lerobot_normals.normals.estimators import NormalEstimationSettings, NormalEstimator
from lerobot_normals.normals.geometry import intrinsics_from_assumed_fov

__all__ = [
    "IMAGE_PREFIX",
    "NORMAL_KEY",
    "DEPTH_SUFFIX",
    "NORMAL_IMAGE_SUFFIX",
    "NormalAnnotator",
    "NormalEstimationTransform",
    "normal_key",
    "depth_key",
    "image_key",
    "camera_names",
    "normal_image_key",
    "is_normal_image_key",
    "normals_as_image",
    "recorded_cameras",
]

logger = logging.getLogger(__name__)

IMAGE_PREFIX = "observation.images."
NORMAL_KEY = "observation.normal"
DEPTH_SUFFIX = "_depth"
NORMAL_IMAGE_SUFFIX = "_normal"


def image_key(camera: str) -> str:
    return f"{IMAGE_PREFIX}{camera}"


def depth_key(camera: str) -> str:
    return f"{IMAGE_PREFIX}{camera}{DEPTH_SUFFIX}"


def normal_key(camera: str, multi: bool) -> str:
    """``observation.normal`` for a single configured camera, ``observation.normal.<cam>`` for several."""
    return f"{NORMAL_KEY}.{camera}" if multi else NORMAL_KEY


def normal_image_key(camera: str) -> str:
    """``observation.images.<cam>_normal``: the camera's normals as a LeRobot image (see the module docstring)."""
    return f"{IMAGE_PREFIX}{camera}{NORMAL_IMAGE_SUFFIX}"


def is_normal_image_key(key: str) -> bool:
    """``observation.images.<cam>_normal``: normals as an image, never an RGB camera."""
    return key.startswith(IMAGE_PREFIX) and key.endswith(NORMAL_IMAGE_SUFFIX)


def camera_names(keys: Sequence[str], depth_keys: Sequence[str] = ()) -> list[str]:
    """RGB camera names among ``keys``: every ``observation.images.<cam>`` that is not a depth key
    (``_depth`` suffix or listed in ``depth_keys``) and not a normal image (``_normal`` suffix)."""
    depth = set(depth_keys)
    return [
        k[len(IMAGE_PREFIX) :]
        for k in keys
        if k.startswith(IMAGE_PREFIX)
        and not k.endswith(DEPTH_SUFFIX)
        and not is_normal_image_key(k)
        and k not in depth
    ]


def normals_as_image(normals: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Normals (..., 3, H, W) in [-1, 1] -> float32 image in [0, 1]: ``encode_normals(normals, valid) / 255``.

    The storage encoding round((n + 1) / 2 * 255) / 255, invalid pixels (outside ``valid`` or all-zero)
    exactly 0: the values LeRobot reads back from a normal stored as a PNG ``image`` feature, so a
    policy sees the same numbers live as in training. ``decode_normals`` inverts it (within the 8-bit
    storage error, under 0.4 degrees).
    """
    return encode_normals(normals, valid).float() / 255.0


def _as_rgb(x: Any, key: str) -> tuple[torch.Tensor, bool]:
    """-> ((B, 3, H, W) float in [0, 1], was_batched). Accepts (B,3,H,W), (3,H,W), (H,W,3); uint8 is /255."""
    t = torch.as_tensor(x)
    if t.ndim == 3 and t.shape[0] != 3 and t.shape[-1] == 3:
        t = t.permute(2, 0, 1)
    batched = t.ndim == 4
    if t.ndim == 3:
        t = t.unsqueeze(0)
    if t.ndim != 4 or t.shape[1] != 3:
        raise ValueError(
            f"{key}: expected an RGB image (B, 3, H, W), (3, H, W) or (H, W, 3), got shape {tuple(t.shape)}"
        )
    if t.dtype == torch.uint8:
        t = t.float() / 255.0
    elif not t.is_floating_point():
        raise ValueError(f"{key}: expected float in [0, 1] or uint8, got {t.dtype}")
    return t.float(), batched


def _as_rgb_shape(x: Any) -> tuple[int, int] | None:
    """(H, W) of an RGB image in any accepted layout, without converting it."""
    shape = tuple(torch.as_tensor(x).shape) if not hasattr(x, "shape") else tuple(x.shape)
    if len(shape) == 4 and shape[1] == 3:
        return shape[2], shape[3]
    if len(shape) == 3 and shape[0] == 3:
        return shape[1], shape[2]
    if len(shape) == 3 and shape[-1] == 3:
        return shape[0], shape[1]
    return None


def _as_depth(x: Any, key: str, unit: str) -> torch.Tensor:
    """-> (B, 1, H, W) metres. Accepts (B,1,H,W), (1,H,W), (H,W,1), (H,W); integers are millimetres."""
    t = torch.as_tensor(x)
    if t.ndim == 2:
        t = t.unsqueeze(0)
    if t.ndim == 3 and t.shape[0] != 1 and t.shape[-1] == 1:
        t = t.permute(2, 0, 1)
    if t.ndim == 4 and t.shape[1] != 1 and t.shape[-1] == 1:
        t = t.permute(0, 3, 1, 2)
    if t.ndim == 3:
        t = t.unsqueeze(0)
    if t.ndim != 4 or t.shape[1] != 1:
        raise ValueError(
            f"{key}: expected a depth image (B, 1, H, W), (1, H, W), (H, W, 1) or (H, W), got shape {tuple(t.shape)}"
        )
    if not t.is_floating_point():
        return t.float() / 1000.0  # LeRobot convention: integer depth is millimetres
    if unit == "mm":
        return t.float() / 1000.0
    return t.float()


def recorded_cameras(features: Mapping[str, Mapping[str, Any]]) -> dict[str, Camera]:
    """camera name -> the :class:`Camera` recorded in a dataset's features (RGB key, else its depth key)."""
    out: dict[str, Camera] = {}
    for key, feature in features.items():
        if not key.startswith(IMAGE_PREFIX) or is_normal_image_key(key):
            continue
        cam = key[len(IMAGE_PREFIX) :].removesuffix(DEPTH_SUFFIX)
        found = Camera.from_feature(feature, key)
        if found is not None and (cam not in out or not key.endswith(DEPTH_SUFFIX)):
            out[cam] = found
    return out


class NormalAnnotator:
    """Settings + lazily built estimator; adds normal keys to an observation dict.

    Args:
        estimator: registered estimator name (``depth``, ``dsine``, ``marigold``).
        estimator_options: keyword options for that estimator.
        cameras: camera names (suffix of ``observation.images.<cam>``); None = every RGB camera
            (:func:`camera_names`: not a depth key, not a ``_normal`` image).
        intrinsics: 3x3 pixel intrinsics at the image resolution, shared by all cameras.
        fovy_deg: vertical field of view to build intrinsics when ``intrinsics`` is None; when both are
            None, a 60 degree field of view across the longer side is assumed.
        overwrite: recompute a normal key that is already present (default: keep it).
        depth_unit: unit of float depth images ("m" or "mm"); integer depth is always millimetres.
        image_keys: also add ``observation.images.<cam>_normal`` per camera, the normals as a LeRobot
            image (:func:`normals_as_image`), for LeRobot's own image policies. An image key already
            present is kept unless ``overwrite``; it is computed from the estimator, never from an
            existing normal key (whose range, stored [0, 1] or decoded [-1, 1], cannot be told apart).
        camera_model, distortion: the lens of ``intrinsics`` (:mod:`lerobot_normals.normals.cameras`:
            ``pinhole``, ``equidistant``, ``opencv_fisheye`` with k1..k4); a non-pinhole model needs
            ``intrinsics``.
        camera_info: per camera, the :class:`~lerobot_normals.normals.cameras.Camera` recorded with the
            data (``features[key]["info"]["camera"]``), used when no ``intrinsics`` are given.

    Which camera a frame is estimated with, first match wins: ``intrinsics`` (+ ``camera_model``,
    ``distortion``); the recorded ``camera_info``; a pinhole with ``fovy_deg``; a pinhole with a
    60-degree field of view (the estimator warns once).

    The estimator and camera arguments are one
    :class:`~lerobot_normals.normals.estimators.NormalEstimationSettings` (``self.settings``), which
    checks them and owns the camera rule; :meth:`from_settings` builds an annotator from one.
    """

    def __init__(
        self,
        estimator: str = "depth",
        estimator_options: Mapping[str, Any] | None = None,
        cameras: Sequence[str] | None = None,
        intrinsics: Sequence[Sequence[float]] | None = None,
        fovy_deg: float | None = None,
        overwrite: bool = False,
        depth_unit: str = "m",
        *,
        image_keys: bool = False,
        camera_model: str = "pinhole",
        distortion: Sequence[float] | None = None,
        camera_info: Mapping[str, Camera | Mapping[str, Any]] | None = None,
    ) -> None:
        if depth_unit not in ("m", "mm"):
            raise ValueError(f"depth_unit must be 'm' or 'mm', got {depth_unit!r}")
        if not isinstance(image_keys, bool):
            raise ValueError(
                f"image_keys: expected True or False, got {image_keys!r} ({type(image_keys).__name__}); "
                "True also adds observation.images.<camera>_normal for LeRobot's image policies"
            )
        self.image_keys = image_keys
        # The estimator and camera settings: declared, checked and resolved by NormalEstimationSettings.
        self.settings = NormalEstimationSettings(
            estimator=estimator,
            estimator_options=dict(estimator_options or {}),
            intrinsics=None
            if intrinsics is None
            else torch.as_tensor(intrinsics, dtype=torch.float32).tolist(),
            fovy_deg=None if fovy_deg is None else float(fovy_deg),
            camera_model=str(camera_model),
            distortion=None if distortion is None else [float(c) for c in distortion],
        )
        self.settings.check(registry=False)
        self.estimator_name = self.settings.estimator
        self.estimator_options = self.settings.estimator_options
        self.cameras = None if cameras is None else [str(c) for c in cameras]
        if self.cameras is not None:
            for cam in self.cameras:
                if cam.startswith(IMAGE_PREFIX):
                    raise ValueError(
                        f"cameras: give camera names like {cam[len(IMAGE_PREFIX) :]!r}, not the key {cam!r}"
                    )
                if is_normal_image_key(image_key(cam)):
                    raise ValueError(
                        f"cameras: {cam!r} names the normal image {image_key(cam)!r}, not an RGB camera; "
                        f"give the camera it was computed from ({cam.removesuffix(NORMAL_IMAGE_SUFFIX)!r})"
                    )
        s_ = self.settings
        self.intrinsics = None if s_.intrinsics is None else torch.tensor(s_.intrinsics, dtype=torch.float32)
        self.camera_model = s_.camera_model
        self.distortion = check_camera_model(s_.camera_model).check_coefficients(s_.distortion)
        self.camera_info: dict[str, Camera] = {
            str(cam): c if isinstance(c, Camera) else Camera.from_info(c, where=f"camera_info[{cam!r}]")
            for cam, c in (camera_info or {}).items()
        }
        self.fovy_deg = s_.fovy_deg
        self.overwrite = bool(overwrite)
        self.depth_unit = depth_unit
        # Validate the name and options now (cheap: learned backends load weights on first call).
        self._estimator: NormalEstimator | None = self.settings.make_estimator()

    @classmethod
    def from_settings(
        cls,
        settings: NormalEstimationSettings,
        cameras: Sequence[str] | None = None,
        *,
        overwrite: bool = False,
        depth_unit: str = "m",
        image_keys: bool = False,
        camera_info: Mapping[str, Camera | Mapping[str, Any]] | None = None,
    ) -> NormalAnnotator:
        """An annotator for ``settings`` (any :class:`NormalEstimationSettings`, or a subclass of it)."""
        s = settings.estimation_settings()
        return cls(
            s.estimator,
            s.estimator_options,
            cameras,
            s.intrinsics,
            s.fovy_deg,
            overwrite,
            depth_unit,
            image_keys=image_keys,
            camera_model=s.camera_model,
            distortion=s.distortion,
            camera_info=camera_info,
        )

    @property
    def estimator(self) -> NormalEstimator:
        if self._estimator is None:
            self._estimator = self.settings.make_estimator()
        return self._estimator

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_estimator"] = None  # rebuilt lazily in the worker
        return state

    def resolve_cameras(self, keys: Sequence[str], depth_keys: Sequence[str] = ()) -> list[str]:
        if self.cameras is not None:
            return list(self.cameras)
        cams = camera_names(keys, depth_keys)
        if not cams:
            raise ValueError(
                f"no camera found: expected keys like '{IMAGE_PREFIX}<camera>', got {sorted(keys)}"
            )
        return cams

    def output_keys(self, cameras: Sequence[str]) -> dict[str, str]:
        """camera -> normal key."""
        multi = len(cameras) > 1
        return {cam: normal_key(cam, multi) for cam in cameras}

    def image_output_keys(self, cameras: Sequence[str]) -> dict[str, str]:
        """camera -> ``observation.images.<cam>_normal`` when ``image_keys`` is set, else empty."""
        return {cam: normal_image_key(cam) for cam in cameras} if self.image_keys else {}

    def camera_for(self, camera: str | None, height: int, width: int) -> Camera | None:
        """The camera a ``camera`` frame of (height, width) is estimated with (see the class docstring).

        None: nothing is known, and the estimator assumes a 60-degree pinhole. A recorded camera of
        another image size is refused (its intrinsics would be wrong by the scale).
        """
        where = "image" if camera is None else image_key(camera)
        recorded = self.camera_info.get(camera) if camera is not None else None
        return self.settings.camera_for(height, width, recorded, where)

    def camera_intrinsics(self, height: int, width: int, camera: str | None = None) -> torch.Tensor:
        """The 3x3 matrix of :meth:`camera_for` (a 60-degree pinhole when nothing is known)."""
        cam = self.camera_for(camera, height, width)
        return intrinsics_from_assumed_fov(height, width) if cam is None else cam.matrix()

    def estimate(
        self, rgb: torch.Tensor | None, depth: torch.Tensor | None, camera: str | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Batched estimation: rgb (B,3,H,W) [0,1] and/or depth (B,1,H,W) metres -> (normals, valid).

        ``camera`` (a camera name) selects its recorded lens, see :meth:`camera_for`.
        """
        ref = depth if depth is not None else rgb
        assert ref is not None
        cam = self.camera_for(camera, ref.shape[-2], ref.shape[-1])
        if cam is None:
            return self.estimator(rgb, depth, None)
        return self.estimator(
            rgb, depth, cam.matrix().to(ref.device), camera_model=cam.model, distortion=cam.distortion
        )

    def needed_keys(self, camera: str) -> list[str]:
        """The observation keys the estimator reads for ``camera``."""
        return [depth_key(camera)] if self.estimator.requires_depth else [image_key(camera)]

    def add_normals(self, observation: dict[str, Any], depth_keys: Sequence[str] = ()) -> dict[str, Any]:
        """Return ``observation`` with the normal key(s) added; inputs are left untouched.

        Output layout follows the input: batched (B,3,H,W) in, (B,3,H,W) out; unbatched in, (3,H,W) out;
        a batch of observation windows (B,T,C,H,W: a policy reading several frames, e.g. the vqbet head's
        10) is estimated frame by frame, (B,T,3,H,W) out. Float32 on the input's device, invalid pixels
        exactly 0. With ``image_keys``, also ``observation.images.<cam>_normal`` in the same layout, in
        [0, 1] (:func:`normals_as_image`).
        """
        windows = {
            k: v
            for k, v in observation.items()
            if k.startswith(IMAGE_PREFIX) and torch.is_tensor(v) and v.ndim == 5
        }
        if windows:
            b, t = next(iter(windows.values())).shape[:2]
            flat = {k: v.reshape(b * t, *v.shape[2:]) if k in windows else v for k, v in observation.items()}
            estimated = self.add_normals(flat, depth_keys)
            out = dict(observation)
            for k, v in estimated.items():
                if k not in flat or v is not flat[k]:  # added or recomputed here
                    out[k] = v.reshape(b, t, *v.shape[1:])
            return out
        cameras = self.resolve_cameras(list(observation), depth_keys)
        out = dict(observation)
        image_keys = self.image_output_keys(cameras)
        for cam, key in self.output_keys(cameras).items():
            img_key = image_keys.get(cam)
            want_normal = self.overwrite or key not in observation
            want_image = img_key is not None and (self.overwrite or img_key not in observation)
            if not (want_normal or want_image):
                continue
            missing = [k for k in self.needed_keys(cam) if k not in observation]
            if missing:
                present = sorted(k for k in observation if k.startswith("observation."))
                raise ValueError(
                    f"normal estimation ({self.estimator_name!r}) for camera {cam!r} needs {missing}, "
                    f"which the observation does not have; it has {present}"
                )
            if self.estimator.requires_depth:
                raw = observation[depth_key(cam)]
                depth = _as_depth(raw, depth_key(cam), self.depth_unit)
                batched = torch.as_tensor(raw).ndim == 4
                rgb = None
                if image_key(cam) in observation:  # not used by the estimator, but must agree with the depth
                    rgb_shape = _as_rgb_shape(observation[image_key(cam)])
                    if rgb_shape is not None and rgb_shape != tuple(depth.shape[-2:]):
                        raise ValueError(
                            f"{image_key(cam)} has resolution {rgb_shape} but {depth_key(cam)} has "
                            f"{tuple(depth.shape[-2:])}; they must match"
                        )
            else:
                rgb, batched = _as_rgb(observation[image_key(cam)], image_key(cam))
                depth = None
            normals, valid = self.estimate(rgb, depth, cam)
            if want_normal:
                out[key] = normals if batched else normals[0]
            if want_image:
                image = normals_as_image(normals, valid)
                out[img_key] = image if batched else image[0]
        return out


class NormalEstimationTransform(torch.utils.data.Dataset):
    """A dataset wrapper (or item transform) that adds ``observation.normal`` to each item.

    ``NormalEstimationTransform(dataset, estimator="depth", cameras=["wrist"])[i]`` is
    ``dataset[i]`` plus ``observation.normal`` (float (3,H,W) in [-1,1], 0 = invalid), or
    ``observation.normal.<cam>`` per camera when several are configured. Items with a time axis
    (``delta_timestamps``) get (T,3,H,W). Without a dataset, call it on an item dict.
    ``image_keys=True`` also adds ``observation.images.<cam>_normal`` (float (3,H,W) in [0,1], the
    storage encoding (n+1)/2 with invalid pixels 0), the form LeRobot's image policies take.

    Picklable (the estimator is rebuilt lazily in each DataLoader worker). Depth is read in the
    wrapped dataset's ``depth_output_unit`` (LeRobot's default is millimetres). The estimator and camera
    keywords are :class:`~lerobot_normals.normals.estimators.NormalEstimationSettings`' fields, checked
    there; :meth:`from_settings` takes a settings object.
    """

    def __init__(
        self,
        dataset: Any | None = None,
        *,
        estimator: str = "depth",
        estimator_options: Mapping[str, Any] | None = None,
        cameras: Sequence[str] | None = None,
        intrinsics: Sequence[Sequence[float]] | None = None,
        fovy_deg: float | None = None,
        overwrite: bool = False,
        depth_unit: str | None = None,
        image_keys: bool = False,
        camera_model: str = "pinhole",
        distortion: Sequence[float] | None = None,
    ) -> None:
        self.dataset = dataset
        meta = getattr(dataset, "meta", None)
        if depth_unit is None:
            depth_unit = getattr(dataset, "depth_output_unit", None) or "m"
        self.annotator = NormalAnnotator(
            estimator,
            estimator_options,
            cameras,
            intrinsics,
            fovy_deg,
            overwrite,
            depth_unit=depth_unit,
            image_keys=image_keys,
            camera_model=camera_model,
            distortion=distortion,
            camera_info=None if meta is None else recorded_cameras(meta.features),
        )
        self._depth_keys: list[str] = list(getattr(meta, "depth_keys", []) or [])
        self.cameras: list[str] | None = None
        if meta is not None:
            features = meta.features
            self.cameras = self.annotator.resolve_cameras(list(features), self._depth_keys)
            for cam in self.cameras:
                missing = [k for k in self.annotator.needed_keys(cam) if k not in features]
                if missing:
                    raise ValueError(
                        f"dataset {getattr(dataset, 'repo_id', '')!r} has no feature {missing} needed by the "
                        f"{estimator!r} estimator for camera {cam!r}; its camera features are {meta.camera_keys}"
                    )
            self.annotator.cameras = self.cameras

    @classmethod
    def from_settings(
        cls,
        dataset: Any | None,
        settings: NormalEstimationSettings,
        *,
        cameras: Sequence[str] | None = None,
        overwrite: bool = False,
        depth_unit: str | None = None,
        image_keys: bool = False,
    ) -> NormalEstimationTransform:
        """The transform for ``settings`` (a :class:`NormalEstimationSettings` or a subclass of it)."""
        return cls(
            dataset,
            **settings.estimation_settings().to_dict(),
            cameras=cameras,
            overwrite=overwrite,
            depth_unit=depth_unit,
            image_keys=image_keys,
        )

    @property
    def normal_keys(self) -> list[str]:
        if self.cameras is None:
            raise ValueError("normal_keys is known only when a dataset is wrapped (or cameras are given)")
        return list(self.annotator.output_keys(self.cameras).values())

    @property
    def normal_image_keys(self) -> list[str]:
        """The ``observation.images.<cam>_normal`` keys added (empty without ``image_keys``)."""
        if self.cameras is None:
            raise ValueError("normal_image_keys is known only when a dataset is wrapped")
        return list(self.annotator.image_output_keys(self.cameras).values())

    def normal_features(self) -> dict[str, dict]:
        """LeRobot feature specs of the added keys (HWC shapes, as in ``meta.features``).

        Normal image keys are ``image`` features: LeRobot's ``dataset_to_policy_features`` makes only
        ``image``/``video`` features VISUAL, which is what makes a policy take them as cameras.
        """
        meta = self.dataset.meta
        specs = {}
        names = ["height", "width", "channels"]
        for cam, key in self.annotator.output_keys(self.cameras or []).items():
            h, w = meta.features[self.annotator.needed_keys(cam)[0]]["shape"][:2]  # the key it reads
            specs[key] = {"dtype": "float32", "shape": (h, w, 3), "names": names}
        for cam, key in self.annotator.image_output_keys(self.cameras or []).items():
            h, w = meta.features[self.annotator.needed_keys(cam)[0]]["shape"][:2]
            specs[key] = {"dtype": "image", "shape": (h, w, 3), "names": names}
        return specs

    def __call__(self, item: dict[str, Any]) -> dict[str, Any]:
        return self.annotator.add_normals(item, self._depth_keys)

    def __len__(self) -> int:
        if self.dataset is None:
            raise TypeError("NormalEstimationTransform has no dataset to take the length of")
        return len(self.dataset)

    def __getitem__(self, idx: int) -> dict[str, Any]:
        if self.dataset is None:
            raise TypeError("NormalEstimationTransform has no dataset to index; call it on an item instead")
        return self(self.dataset[idx])

    def __getattr__(self, name: str) -> Any:
        # Delegate meta, fps, features, episodes, ... to the wrapped dataset (samplers read them).
        if name in ("dataset", "annotator", "cameras", "_depth_keys") or name.startswith("__"):
            raise AttributeError(name)
        dataset = self.__dict__.get("dataset")
        if dataset is None:
            raise AttributeError(name)
        return getattr(dataset, name)
