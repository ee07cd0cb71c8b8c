"""lerobot_patches.fast_delta_queries: the same samples as LeRobot's own reader, decoding fewer images."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from lerobot.datasets import lerobot_dataset
from lerobot.datasets.dataset_reader import DatasetReader
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_normals import lerobot_patches

H = W = 16
FPS = 10


def _make(root) -> None:
    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (3,), "names": None},
        "observation.images.wrist": {
            "dtype": "image",
            "shape": (H, W, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.images.wrist_depth": {
            "dtype": "image",
            "shape": (H, W, 1),
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True},
        },
    }
    ds = LeRobotDataset.create("test/patches", fps=FPS, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for ep, n in enumerate((7, 5, 9)):
        for k in range(n):
            ds.add_frame(
                {
                    "observation.state": np.array([ep, k], np.float32),
                    "action": rng.normal(size=3).astype(np.float32),
                    "observation.images.wrist": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                    "observation.images.wrist_depth": rng.integers(1, 5000, (H, W, 1)).astype(np.uint16),
                    "task": "t",
                }
            )
        ds.save_episode()
    ds.finalize()


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("patches") / "ds"
    _make(root)
    return root


def _items(root, episodes=None) -> list[dict]:
    # a 4-step action chunk and 2 past states: padded at both episode ends
    delta = {"action": [k / FPS for k in range(4)], "observation.state": [-1 / FPS, 0.0]}
    ds = LeRobotDataset("test/patches", root=root, delta_timestamps=delta, episodes=episodes)
    return [ds[i] for i in range(len(ds))]


@pytest.fixture
def unpatched(monkeypatch):
    """LeRobot's own reader during the test, whatever an earlier test did (the patch is process-wide)."""
    monkeypatch.setattr(lerobot_dataset, "DatasetReader", DatasetReader)


@pytest.mark.parametrize("episodes", [None, [0, 2]])
def test_the_patched_reader_returns_exactly_lerobot_s_samples(root, unpatched, episodes) -> None:
    original = _items(root, episodes)
    assert lerobot_patches.fast_delta_queries() is True
    assert lerobot_dataset.DatasetReader is lerobot_patches.FastQueryDatasetReader
    assert lerobot_patches.fast_delta_queries() is True  # idempotent
    patched = _items(root, episodes)
    assert len(original) == len(patched) == (21 if episodes is None else 16)
    for a, b in zip(original, patched, strict=True):
        assert a.keys() == b.keys()
        for key, value in a.items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(value, b[key]), key
            else:
                assert value == b[key], key
    # the chunk of the last frame of episode 0 is padded after it (frames 7, 8, 9 do not exist)
    last = patched[6]
    assert last["action_is_pad"].tolist() == [False, True, True, True]


def test_the_patched_query_decodes_no_image(root, unpatched, monkeypatch) -> None:
    from datasets.features import image as hf_image

    lerobot_patches.fast_delta_queries()
    ds = LeRobotDataset("test/patches", root=root, delta_timestamps={"action": [k / FPS for k in range(4)]})
    ds[3]  # load the reader
    decoded = []
    original = hf_image.Image.decode_example
    monkeypatch.setattr(
        hf_image.Image, "decode_example", lambda self, *a, **k: decoded.append(1) or original(self, *a, **k)
    )
    ds[3]
    # the row itself has 2 images (RGB and depth); LeRobot's own query would decode 4 rows' 8 more
    assert len(decoded) == 2


def test_the_reader_survives_pickling_as_spawned_dataloader_workers_receive_it(root, unpatched) -> None:
    """lerobot-train's DataLoader workers are spawned: they get the dataset pickled, its reader by class name."""
    lerobot_patches.fast_delta_queries()
    ds = LeRobotDataset("test/patches", root=root, delta_timestamps={"action": [k / FPS for k in range(4)]})
    ds[0]
    clone = pickle.loads(pickle.dumps(ds))
    assert type(clone.reader) is lerobot_patches.FastQueryDatasetReader
    assert torch.equal(clone[5]["action"], ds[5]["action"])


def test_a_reader_without_the_method_is_left_alone(monkeypatch, caplog) -> None:
    class Other:  # a LeRobot whose reader has another layout
        pass

    monkeypatch.setattr(lerobot_dataset, "DatasetReader", Other)
    assert lerobot_patches.fast_delta_queries() is False
    assert lerobot_dataset.DatasetReader is Other
    assert "no _query_hf_dataset" in caplog.text
