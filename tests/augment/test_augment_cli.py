"""`lerobot-normals augment`: an augmented copy, source untouched, other keys byte-identical, kill-safe."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

import lerobot_normals.scripts.augment as augment_cli
from lerobot_normals.scripts.augment import main


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _make_dataset(root: Path, views, *, video: bool) -> None:
    from lerobot.datasets import LeRobotDataset

    shape = views[0].rgb.shape
    img = {"dtype": "video" if video else "image", "shape": shape, "names": ["height", "width", "channels"]}
    feats = {
        "observation.images.front": img,
        "observation.images.wrist": dict(img),
        "observation.normal": {"dtype": "image", "shape": shape, "names": ["height", "width", "channels"]},
        "observation.mask.front": {
            "dtype": "image",
            "shape": shape,
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    ds = LeRobotDataset.create("local/gs", fps=10, root=root, features=feats, use_videos=video)
    rng = np.random.default_rng(0)
    for ep in range(2):
        for i in range(3):
            v = views[(ep * 3 + i) % len(views)]
            ds.add_frame(
                {
                    "observation.images.front": v.rgb,
                    "observation.images.wrist": v.rgb[::-1].copy(),
                    "observation.normal": rng.integers(0, 256, shape, dtype=np.uint8),
                    "observation.mask.front": np.repeat(v.background[..., None] * 255, 3, -1).astype(
                        np.uint8
                    ),
                    "observation.state": rng.normal(size=2).astype(np.float32),
                    "action": rng.normal(size=2).astype(np.float32),
                    "task": "insert",
                }
            )
        ds.save_episode()
    ds.finalize()


@pytest.fixture(scope="module")
def small_views(sim_views):
    import cv2

    class V:  # 64x64 copies keep the dataset tests fast
        def __init__(self, v):
            self.rgb = cv2.resize(v.rgb, (64, 64), interpolation=cv2.INTER_AREA)
            self.background = (
                cv2.resize(v.background.astype(np.uint8), (64, 64), interpolation=cv2.INTER_NEAREST) > 0
            )

    return [V(v) for v in sim_views]


@pytest.fixture(scope="module")
def image_dataset(tmp_path_factory, small_views):
    root = tmp_path_factory.mktemp("src") / "gs_images"
    _make_dataset(root, small_views, video=False)
    return root


def _load(root: Path):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset("local/gs", root=root)


def test_copy_augments_camera_and_keeps_everything_else(image_dataset, tmp_path):
    before = _tree_digest(image_dataset)
    out = tmp_path / "aug"
    assert main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front", "--seed=0"]) == 0
    assert _tree_digest(image_dataset) == before  # source byte-identical
    assert not (tmp_path / "aug.partial").exists()
    src, dst = _load(image_dataset), _load(out)
    assert len(dst) == len(src) == 6
    changed = 0
    for i in range(len(src)):
        a, b = src[i], dst[i]
        for key in (
            "observation.normal",
            "observation.images.wrist",
            "observation.mask.front",
            "observation.state",
            "action",
        ):
            assert (a[key] == b[key]).all(), key
        changed += int(not (a["observation.images.front"] == b["observation.images.front"]).all())
    assert changed == 6  # p=1: every frame got a new background
    stats = augment_cli._read_json(out / "meta" / "stats.json")
    src_stats = augment_cli._read_json(image_dataset / "meta" / "stats.json")
    assert stats["observation.normal"] == src_stats["observation.normal"]
    assert stats["observation.images.front"]["mean"] != src_stats["observation.images.front"]["mean"]
    assert np.asarray(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    # running again with the same flags is a no-op; different flags into the same folder is refused
    assert main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front", "--seed=0"]) == 0
    with pytest.raises(FileExistsError):
        main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front", "--seed=1"])


def test_given_mask_key_and_bad_flags(image_dataset, tmp_path):
    out = tmp_path / "masked"
    main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front", "--mask_source=given",
          "--mask_key=observation.mask.front", "--spill=false"])  # fmt: skip
    src, dst = _load(image_dataset), _load(out)
    for i in range(len(src)):
        fg = src[i]["observation.mask.front"][0] < 0.5
        assert (src[i]["observation.images.front"][:, fg] == dst[i]["observation.images.front"][:, fg]).all()
    with pytest.raises(ValueError, match="normal/depth/mask"):
        main([f"--root={image_dataset}", f"--output_root={tmp_path / 'x'}", "--camera=observation.normal"])
    with pytest.raises(ValueError, match="not in the dataset"):
        main([f"--root={image_dataset}", f"--output_root={tmp_path / 'x'}", "--camera=top"])
    with pytest.raises(ValueError, match="must not be the source"):
        main([f"--root={image_dataset}", f"--output_root={image_dataset}"])
    with pytest.raises(FileNotFoundError):
        main([f"--root={tmp_path / 'nope'}", f"--output_root={tmp_path / 'x'}"])


def test_killed_run_resumes_to_identical_output(image_dataset, tmp_path, monkeypatch):
    flags = [f"--root={image_dataset}", "--camera=front,wrist", "--seed=3", "--p=0.5"]
    ref = tmp_path / "ref"
    main([*flags, f"--output_root={ref}"])

    out = tmp_path / "resumed"
    real = augment_cli._process_parquet
    calls = {"n": 0}

    def dies_on_second_file(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # as if the process were killed mid-run
        return real(*args, **kwargs)

    monkeypatch.setattr(augment_cli, "_process_parquet", dies_on_second_file)
    with pytest.raises(KeyboardInterrupt):
        main([*flags, f"--output_root={out}"])
    assert not out.exists() and (tmp_path / "resumed.partial").is_dir()  # never a half-written output
    with pytest.raises(RuntimeError, match="different flags"):
        main([*flags[:-1], "--p=0.9", f"--output_root={out}"])
    monkeypatch.setattr(augment_cli, "_process_parquet", real)
    main([*flags, f"--output_root={out}"])
    assert calls["n"] == 2  # the first file was not redone
    a, b = _load(ref), _load(out)
    for i in range(len(a)):
        for key in ("observation.images.front", "observation.images.wrist"):
            assert (a[i][key] == b[i][key]).all()


def test_video_dataset(tmp_path, small_views):
    src = tmp_path / "gs_video"
    _make_dataset(src, small_views, video=True)
    before = _tree_digest(src)
    out = tmp_path / "aug_video"
    main([f"--root={src}", f"--output_root={out}", "--camera=wrist", "--seed=0"])
    assert _tree_digest(src) == before
    after = _tree_digest(out)
    for rel, digest in before.items():
        if "observation.images.wrist" not in rel and not rel.startswith("meta/"):
            assert after[rel] == digest, rel  # the other camera's video and the data are byte-identical
    a, b = _load(src), _load(out)
    assert len(b) == len(a)
    diff = float((a[4]["observation.images.wrist"] - b[4]["observation.images.wrist"]).abs().mean())
    assert diff > 0.05
    assert (a[4]["observation.images.front"] == b[4]["observation.images.front"]).all()


def test_interrupted_copy_restarts_and_foreign_partial_is_refused(image_dataset, tmp_path):
    import json

    out = tmp_path / "aug"
    partial = tmp_path / "aug.partial"
    (partial / "data").mkdir(parents=True)
    (partial / "data" / "half-copied.parquet").write_bytes(b"junk")
    with pytest.raises(FileExistsError, match="not made by"):
        main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front"])
    # the same folder, marked as ours with the copy unfinished (killed during the copy): start over
    cfg = augment_cli.AugmentConfig(root=str(image_dataset), output_root=str(out), camera="front")
    (partial / augment_cli._MARKER).write_text(
        json.dumps({"config": cfg.fingerprint(), "copied": False, "done": {}})
    )
    main([f"--root={image_dataset}", f"--output_root={out}", "--camera=front"])
    assert not partial.exists() and not (out / "data" / "half-copied.parquet").exists()
    assert len(_load(out)) == 6
