"""Add ``observation.normal`` to LeRobot data on the fly.

LeRobot's ``ImageTransforms`` can only modify existing camera keys, so a derived key needs either a
dataset wrapper (:class:`NormalEstimationTransform`, here) or a policy ProcessorStep
(:mod:`lerobot_normals.processor`). Both share :class:`NormalAnnotator`, which holds the settings,
builds the estimator lazily (so it is never pickled into DataLoader workers or saved configs) and
knows the key conventions:

* camera ``<cam>`` is ``observation.images.<cam>``; its depth is ``observation.images.<cam>_depth``;
* one configured camera -> ``observation.normal``; several -> ``observation.normal.<cam>``.

This module does not import LeRobot, so it stays cheap to import.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

import torch

from lerobot_normals.normals.estimators import NormalEstimator, make_estimator
from lerobot_normals.normals.geometry import intrinsics_from_assumed_fov, intrinsics_from_fovy

__all__ = [
    "IMAGE_PREFIX",
    "NORMAL_KEY",
    "DEPTH_SUFFIX",
    "NormalAnnotator",
    "NormalEstimationTransform",
    "normal_key",
    "depth_key",
    "image_key",
    "camera_names",
]

logger = logging.getLogger(__name__)

IMAGE_PREFIX = "observation.images."
NORMAL_KEY = "observation.normal"
DEPTH_SUFFIX = "_depth"


def image_key(camera: str) -> str:
    return f"{IMAGE_PREFIX}{camera}"


def depth_key(camera: str) -> str:
    return f"{IMAGE_PREFIX}{camera}{DEPTH_SUFFIX}"


def normal_key(camera: str, multi: bool) -> str:
    """``observation.normal`` for a single configured camera, ``observation.normal.<cam>`` for several."""
    return f"{NORMAL_KEY}.{camera}" if multi else NORMAL_KEY


def camera_names(keys: Sequence[str], depth_keys: Sequence[str] = ()) -> list[str]:
    """RGB camera names among ``keys``: every ``observation.images.<cam>`` that is not a depth key."""
    depth = set(depth_keys)
    return [
        k[len(IMAGE_PREFIX) :]
        for k in keys
        if k.startswith(IMAGE_PREFIX) and not k.endswith(DEPTH_SUFFIX) and k not in depth
    ]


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


class NormalAnnotator:
    """Settings + lazily built estimator; adds normal keys to an observation dict.

    Args:
        estimator: registered estimator name (``depth``, ``dsine``, ``marigold``).
        estimator_options: keyword options for that estimator.
        cameras: camera names (suffix of ``observation.images.<cam>``); None = every non-depth camera.
        intrinsics: 3x3 pixel intrinsics at the image resolution, shared by all cameras.
        fovy_deg: vertical field of view to build intrinsics when ``intrinsics`` is None; when both are
            None, a 60 degree field of view across the longer side is assumed.
        overwrite: recompute a normal key that is already present (default: keep it).
        depth_unit: unit of float depth images ("m" or "mm"); integer depth is always millimetres.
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
    ) -> None:
        if depth_unit not in ("m", "mm"):
            raise ValueError(f"depth_unit must be 'm' or 'mm', got {depth_unit!r}")
        self.estimator_name = estimator
        self.estimator_options = dict(estimator_options or {})
        self.cameras = None if cameras is None else [str(c) for c in cameras]
        if self.cameras is not None:
            for cam in self.cameras:
                if cam.startswith(IMAGE_PREFIX):
                    raise ValueError(f"cameras: give camera names like {cam[len(IMAGE_PREFIX):]!r}, not the key {cam!r}")
        self.intrinsics = None
        if intrinsics is not None:
            K = torch.as_tensor(intrinsics, dtype=torch.float32)
            if K.shape != (3, 3):
                raise ValueError(f"intrinsics: expected a 3x3 matrix, got shape {tuple(K.shape)}")
            self.intrinsics = K
        self.fovy_deg = None if fovy_deg is None else float(fovy_deg)
        self.overwrite = bool(overwrite)
        self.depth_unit = depth_unit
        self._estimator: NormalEstimator | None = None
        # Validate the name and options now (cheap: learned backends load weights on first call).
        self._estimator = make_estimator(self.estimator_name, **self.estimator_options)

    @property
    def estimator(self) -> NormalEstimator:
        if self._estimator is None:
            self._estimator = make_estimator(self.estimator_name, **self.estimator_options)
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

    def camera_intrinsics(self, height: int, width: int) -> torch.Tensor:
        if self.intrinsics is not None:
            return self.intrinsics
        if self.fovy_deg is not None:
            return intrinsics_from_fovy(height, width, self.fovy_deg)
        return intrinsics_from_assumed_fov(height, width)

    def estimate(self, rgb: torch.Tensor | None, depth: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Batched estimation: rgb (B,3,H,W) [0,1] and/or depth (B,1,H,W) metres -> (normals, valid)."""
        ref = depth if depth is not None else rgb
        assert ref is not None
        K = self.camera_intrinsics(ref.shape[-2], ref.shape[-1]).to(ref.device)
        return self.estimator(rgb, depth, K)

    def needed_keys(self, camera: str) -> list[str]:
        """The observation keys the estimator reads for ``camera``."""
        return [depth_key(camera)] if self.estimator.requires_depth else [image_key(camera)]

    def add_normals(self, observation: dict[str, Any], depth_keys: Sequence[str] = ()) -> dict[str, Any]:
        """Return ``observation`` with the normal key(s) added; inputs are left untouched.

        Output layout follows the input: batched (B,3,H,W) in, (B,3,H,W) out; unbatched in, (3,H,W) out.
        Float32 on the input's device, invalid pixels exactly 0.
        """
        cameras = self.resolve_cameras(list(observation), depth_keys)
        out = dict(observation)
        for cam, key in self.output_keys(cameras).items():
            if key in observation and not self.overwrite:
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
            normals, _ = self.estimate(rgb, depth)
            out[key] = normals if batched else normals[0]
        return out


class NormalEstimationTransform(torch.utils.data.Dataset):
    """A dataset wrapper (or item transform) that adds ``observation.normal`` to each item.

    ``NormalEstimationTransform(dataset, estimator="depth", cameras=["wrist"])[i]`` is
    ``dataset[i]`` plus ``observation.normal`` (float (3,H,W) in [-1,1], 0 = invalid), or
    ``observation.normal.<cam>`` per camera when several are configured. Items with a time axis
    (``delta_timestamps``) get (T,3,H,W). Without a dataset, call it on an item dict.

    Picklable (the estimator is rebuilt lazily in each DataLoader worker). Depth is read in the
    wrapped dataset's ``depth_output_unit`` (LeRobot's default is millimetres).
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
    ) -> None:
        self.dataset = dataset
        meta = getattr(dataset, "meta", None)
        if depth_unit is None:
            depth_unit = getattr(dataset, "depth_output_unit", None) or "m"
        self.annotator = NormalAnnotator(
            estimator, estimator_options, cameras, intrinsics, fovy_deg, overwrite, depth_unit=depth_unit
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

    @property
    def normal_keys(self) -> list[str]:
        if self.cameras is None:
            raise ValueError("normal_keys is known only when a dataset is wrapped (or cameras are given)")
        return list(self.annotator.output_keys(self.cameras).values())

    def normal_features(self) -> dict[str, dict]:
        """LeRobot feature specs of the added keys (HWC shapes, as in ``meta.features``)."""
        meta = self.dataset.meta
        specs = {}
        for cam, key in self.annotator.output_keys(self.cameras or []).items():
            h, w = meta.features[self.annotator.needed_keys(cam)[0]]["shape"][:2]  # the key it reads
            specs[key] = {"dtype": "float32", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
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
