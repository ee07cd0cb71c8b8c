"""NormalEstimationTransform on a small LeRobot v3 dataset with native depth features."""

from __future__ import annotations

import pickle
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from lerobot_normals import NormalEstimationTransform
from lerobot_normals.envs.reference_scene import ReferenceScene
from lerobot_normals.normals.metrics import angular_error_deg

H, W, FOVY = 40, 56, 60.0


def render(cameras: list[str], n: int) -> list[dict]:
    scene = ReferenceScene(H, W)
    frames = []
    for i in range(n):
        views = {}
        for cam in cameras:
            cid = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
            scene.model.cam_fovy[cid] = FOVY  # one shared camera model for every camera
            if i:
                scene.model.cam_pos[cid] += np.array([0.03, 0.0, 0.01])
            mujoco.mj_forward(scene.model, scene.data)
            views[cam] = scene.render(cam)
        frames.append(views)
    scene.close()
    return frames


def build(root: Path, frames: list[dict], episodes: int = 2) -> Path:
    from lerobot.datasets import LeRobotDataset

    cams = list(frames[0])
    features = {
        "observation.state": {"dtype": "float32", "shape": (1,), "names": None},
        "action": {"dtype": "float32", "shape": (1,), "names": None},
    }
    for cam in cams:
        features[f"observation.images.{cam}"] = {
            "dtype": "image",
            "shape": (H, W, 3),
            "names": ["height", "width", "channels"],
        }
        features[f"observation.images.{cam}_depth"] = {
            "dtype": "image",
            "shape": (H, W, 1),
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True},
        }
    ds = LeRobotDataset.create("test/transform", fps=10, features=features, root=root, use_videos=False)
    per = len(frames) // episodes
    for ep in range(episodes):
        for views in frames[ep * per : (ep + 1) * per]:
            frame = {
                "observation.state": np.zeros(1, np.float32),
                "action": np.zeros(1, np.float32),
                "task": "t",
            }
            for cam, v in views.items():
                frame[f"observation.images.{cam}"] = v.rgb
                # uint16 millimetres, as a RealSense would record it
                frame[f"observation.images.{cam}_depth"] = np.round(v.depth * 1000).astype(np.uint16)[
                    ..., None
                ]
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def one_cam(tmp_path_factory):
    frames = render(["front"], 4)
    return build(tmp_path_factory.mktemp("t") / "ds", frames), frames


def _open(root: Path, **kw):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset("test/transform", root=root, video_backend="pyav", **kw)


def test_adds_observation_normal(one_cam) -> None:
    root, frames = one_cam
    ds = NormalEstimationTransform(_open(root), estimator="depth", fovy_deg=FOVY)
    assert ds.normal_keys == ["observation.normal"] and len(ds) == 4
    assert ds.meta.total_frames == 4  # attribute access passes through to the dataset
    for i in range(4):
        item = ds[i]
        n = item["observation.normal"]
        assert n.shape == (3, H, W) and n.dtype == torch.float32
        assert n.min() >= -1 and n.max() <= 1
        view = frames[i]["front"]
        # mm-quantised depth (uint16 PNG) -> the normals are close, not exact
        err = angular_error_deg(n, torch.from_numpy(view.normals))
        valid = (n != 0).any(0) & torch.from_numpy(view.valid)
        assert valid.float().mean() > 0.7
        assert err[valid].median() < 2.0
        assert "observation.images.front" in item and "action" in item


def test_picklable_and_works_in_dataloader_workers(one_cam) -> None:
    root, _ = one_cam
    ds = NormalEstimationTransform(_open(root), estimator="depth", fovy_deg=FOVY)
    clone = pickle.loads(pickle.dumps(ds))
    torch.testing.assert_close(clone[1]["observation.normal"], ds[1]["observation.normal"])
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=1, multiprocessing_context="spawn")
    batches = list(loader)
    assert len(batches) == 2
    torch.testing.assert_close(batches[0]["observation.normal"][1], ds[1]["observation.normal"])


def test_time_axis_from_delta_timestamps(one_cam) -> None:
    root, _ = one_cam
    ds = NormalEstimationTransform(
        _open(root, delta_timestamps={"observation.images.front_depth": [-0.1, 0.0]}),
        estimator="depth",
        fovy_deg=FOVY,
    )
    item = ds[1]
    assert item["observation.normal"].shape == (2, 3, H, W)
    torch.testing.assert_close(
        item["observation.normal"][1],
        NormalEstimationTransform(_open(root), estimator="depth", fovy_deg=FOVY)[1]["observation.normal"],
    )


def test_several_cameras_get_suffixed_keys(tmp_path: Path) -> None:
    frames = render(["front", "top"], 2)
    root = build(tmp_path / "ds", frames, episodes=1)
    ds = NormalEstimationTransform(_open(root), estimator="depth", fovy_deg=FOVY)
    assert sorted(ds.normal_keys) == ["observation.normal.front", "observation.normal.top"]
    item = ds[0]
    for cam in ("front", "top"):
        n = item[f"observation.normal.{cam}"]
        err = angular_error_deg(n, torch.from_numpy(frames[0][cam].normals))
        valid = (n != 0).any(0) & torch.from_numpy(frames[0][cam].valid)
        assert err[valid].median() < 2.0, cam
    assert "observation.normal" not in item


def test_missing_camera_is_a_clear_error(one_cam) -> None:
    root, _ = one_cam
    with pytest.raises(
        ValueError, match=r"no feature \['observation.images.wrist_depth'\].*observation.images.front"
    ):
        NormalEstimationTransform(_open(root), estimator="depth", cameras=["wrist"])
    with pytest.raises(ValueError, match="give camera names like 'front'"):
        NormalEstimationTransform(_open(root), cameras=["observation.images.front"])


def test_item_transform_without_dataset() -> None:
    tf = NormalEstimationTransform(estimator="depth", fovy_deg=FOVY, cameras=["cam"])
    depth = torch.full((1, 8, 10), 2.0)  # fronto-parallel wall, metres
    out = tf({"observation.images.cam": torch.rand(3, 8, 10), "observation.images.cam_depth": depth})
    torch.testing.assert_close(
        out["observation.normal"], torch.tensor([0.0, 0.0, -1.0]).view(3, 1, 1).expand(3, 8, 10)
    )


def test_normal_features_take_their_size_from_the_key_the_estimator_reads() -> None:
    """A depth-only camera (no RGB key) is sized from its depth, an RGB estimator from the RGB."""
    from types import SimpleNamespace

    features = {
        "observation.images.tof_depth": {"dtype": "image", "shape": (20, 28, 1)},
        "observation.images.front": {"dtype": "image", "shape": (H, W, 3)},
    }
    meta = SimpleNamespace(
        features=features, depth_keys=["observation.images.tof_depth"], camera_keys=sorted(features)
    )
    dataset = SimpleNamespace(meta=meta, repo_id="test/fake", depth_output_unit="m")
    depth = NormalEstimationTransform(dataset, estimator="depth", cameras=["tof"])
    assert depth.normal_features()["observation.normal"]["shape"] == (20, 28, 3)
    rgb = NormalEstimationTransform(dataset, estimator="marigold", cameras=["front"])
    assert rgb.normal_features()["observation.normal"]["shape"] == (H, W, 3)
