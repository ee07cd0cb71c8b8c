"""`lerobot-normals annotate` end to end on small LeRobot v3 datasets rendered from the reference scene."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import draccus
import numpy as np
import pytest
import torch

from lerobot_normals.datasets import annotate as annotation
from lerobot_normals.datasets.derived import PROGRESS_DIR, UNIT_DELAY_ENV, encode_png
from lerobot_normals.normals import decode_normals, intrinsics_from_fovy
from lerobot_normals.normals.metrics import angular_error_deg
from lerobot_normals.scripts import annotate as annotate_mod
from tests.scripts.annotate_data import FOVY, H, W, args, build_dataset, render_views, tree_hashes
from tests.subprocesses import sigkill_when

PNG_BOUND_DEG = 0.4  # worst case of 8-bit storage after renormalising (research note, codec docstring)


def interior_mask(view) -> np.ndarray:
    """Valid pixels at least 2 px away from any geometry, crease (box edges) or validity edge."""
    ids = np.where(view.valid, view.geom_ids, -2)
    n = view.normals
    keep = view.valid.copy()
    for dy in range(-2, 3):
        for dx in range(-2, 3):
            keep &= np.roll(np.roll(ids, dy, 0), dx, 1) == ids
            keep &= (np.roll(np.roll(n, dy, 1), dx, 2) * n).sum(0) > np.cos(np.radians(25.0))
    keep[:2] = keep[-2:] = False
    keep[:, :2] = keep[:, -2:] = False
    return keep


@pytest.fixture(scope="module")
def views() -> list:
    return render_views(8)


@pytest.fixture(scope="module")
def video_source(tmp_path_factory, views) -> Path:
    return build_dataset(tmp_path_factory.mktemp("src") / "ds", views, episodes=2, rgb_video=True)


def test_annotate_writes_exact_normals_and_keeps_source(video_source: Path, views, tmp_path: Path) -> None:
    from lerobot.datasets import LeRobotDataset

    before = tree_hashes(video_source)
    out = tmp_path / "out"
    assert annotate_mod.main(args(video_source, out)) == 0
    assert tree_hashes(video_source) == before, "the source dataset must stay byte-identical"
    assert not (out / PROGRESS_DIR).exists() and not (tmp_path / "out.partial").exists()
    manifest = json.loads((out / annotation.MANIFEST).read_text())
    assert manifest["keys"] == ["observation.normal"] and manifest["settings"]["fovy_deg"] == FOVY
    # the same command on the finished output does nothing
    finished = tree_hashes(out)
    assert annotate_mod.main(args(video_source, out)) == 0
    assert tree_hashes(out) == finished

    src = LeRobotDataset("test/normals_src", root=video_source, video_backend="pyav")
    ds = LeRobotDataset("test/normals_src_normals", root=out, video_backend="pyav")
    assert len(ds) == len(src) == 8
    assert ds.meta.features["observation.normal"]["dtype"] == "image"
    assert tuple(ds.meta.features["observation.normal"]["shape"]) == (H, W, 3)
    # stats exist (lerobot-train needs them) with LeRobot's image layout
    assert np.asarray(ds.meta.stats["observation.normal"]["mean"]).shape == (3, 1, 1)
    # videos are copied byte for byte
    vids = [p for p in before if p.startswith("videos/")]
    assert vids and all(tree_hashes(out)[p] == before[p] for p in vids)

    K = intrinsics_from_fovy(H, W, FOVY)
    assert torch.allclose(K.double(), torch.from_numpy(views[0].intrinsics))
    for idx in range(len(ds)):
        item, ref = ds[idx], src[idx]
        assert (
            item["observation.normal"].shape == (3, H, W)
            and item["observation.normal"].dtype == torch.float32
        )
        for key in (
            "observation.state",
            "action",
            "observation.images.front_depth",
            "observation.images.front",
        ):
            assert torch.equal(item[key], ref[key]), key
        normals, valid = decode_normals(item["observation.normal"])
        view = views[idx]
        mask = interior_mask(view)
        assert mask.sum() > 0.5 * H * W
        err = angular_error_deg(normals, torch.from_numpy(view.normals))
        assert valid[0][torch.from_numpy(mask)].all()
        assert err[torch.from_numpy(mask)].max() < PNG_BOUND_DEG
        # background (no depth) stays invalid (0, 0, 0)
        bg = torch.from_numpy(view.depth == 0)
        assert not valid[0][bg].any()


def test_an_existing_output_that_is_not_this_annotation_is_refused(
    video_source: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "something.txt").write_text("x")
    with pytest.raises(
        FileExistsError, match="already exists and is not a finished `lerobot-normals annotate`"
    ):
        annotation.annotate(
            annotate_mod.AnnotateConfig(root=str(video_source), output_root=str(out), camera="front")
        )
    assert annotate_mod.main(args(video_source, out)) == 2
    # an unfinished run of the earlier version (progress in <output_root>/.annotate) is named, not resumed
    (out / "something.txt").unlink()
    (out / ".annotate").mkdir()
    with pytest.raises(
        FileExistsError, match=r"\.annotate is an unfinished `lerobot-normals annotate` of an earlier"
    ):
        annotation.annotate(draccus.parse(annotate_mod.AnnotateConfig, args=args(video_source, out)))


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--camera=wrist"], r"no feature 'observation.images.wrist'.*\['front'\]"),
        (["--estimator=nope"], r"unknown normal estimator 'nope'"),
        (["--intrinsics=[[50,0,400],[0,50,20],[0,0,1]]"], r"principal point .* outside"),
        (["--camera_model=fish"], r"--camera_model=fish .*unknown camera model 'fish'; available"),
        (["--camera_model=equidistant"], r"--camera_model=equidistant needs --intrinsics"),
        (
            [
                "--camera_model=opencv_fisheye",
                "--distortion=[0.1,0.2]",
                "--intrinsics=[[40,0,31.5],[0,40,23.5],[0,0,1]]",
            ],
            r"'opencv_fisheye' takes 4 \(k1..k4\) distortion coefficients, got 2",
        ),
    ],
)
def test_bad_input_fails_before_any_work(video_source: Path, tmp_path: Path, extra, message) -> None:
    out = tmp_path / "out"
    cfg = draccus.parse(annotate_mod.AnnotateConfig, args=args(video_source, out, *extra))
    with pytest.raises(ValueError, match=message):
        annotation.annotate(cfg)
    assert not out.exists(), "nothing may be written before the inputs are checked"


def test_missing_depth_and_resolution_mismatch(tmp_path: Path, views) -> None:
    no_depth = build_dataset(tmp_path / "nodepth", views[:2], episodes=1, depth=False)
    cfg = annotate_mod.AnnotateConfig(root=str(no_depth), output_root=str(tmp_path / "o1"), camera="front")
    with pytest.raises(
        ValueError,
        match=r"needs the depth feature 'observation.images.front_depth'.*observation.images.front",
    ):
        annotation.annotate(cfg)
    mismatch = build_dataset(tmp_path / "mismatch", views[:2], episodes=1, depth_hw=(24, 32))
    cfg = annotate_mod.AnnotateConfig(root=str(mismatch), output_root=str(tmp_path / "o2"), camera="front")
    with pytest.raises(ValueError, match=r"resolution mismatch.*\(48, 64\).*\(24, 32\)"):
        annotation.annotate(cfg)
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_kill_and_resume_equals_uninterrupted(tmp_path: Path, views) -> None:
    src = build_dataset(tmp_path / "src", views, episodes=4, one_file_per_episode=True)
    assert len(list((src / "data").glob("*/*.parquet"))) == 4
    before = tree_hashes(src)

    clean = tmp_path / "clean"
    assert annotate_mod.main(args(src, clean)) == 0

    killed = tmp_path / "killed"
    work = tmp_path / "killed.partial"  # where the run works until it is complete
    env = {**os.environ, UNIT_DELAY_ENV: "2.0"}
    cmd = [sys.executable, "-m", "lerobot_normals.scripts.annotate", *args(src, killed)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def a_data_file_is_written() -> bool:
        return bool(list((work / "data").glob("*/*.parquet")))

    sigkill_when(proc, a_data_file_is_written, what="annotate", timeout_s=120, poll_s=0.05)
    assert not killed.exists(), "output_root appears only when complete"
    assert (work / PROGRESS_DIR / "job.json").is_file()
    assert len(list((work / "data").glob("*/*.parquet"))) < 4

    # a different setting must not silently continue someone else's run
    with pytest.raises(ValueError, match="different source or with different settings"):
        annotation.annotate(
            draccus.parse(annotate_mod.AnnotateConfig, args=args(src, killed, "--fovy_deg=50"))
        )

    assert annotate_mod.main(args(src, killed)) == 0
    assert tree_hashes(killed) == tree_hashes(clean)
    assert tree_hashes(src) == before


def test_validation_catches_corrupt_normals(tmp_path: Path, views) -> None:
    src = build_dataset(tmp_path / "src", views[:2], episodes=1)
    out = tmp_path / "out"
    assert annotate_mod.main(args(src, out)) == 0
    plan = annotation.plan_annotation(
        draccus.parse(annotate_mod.AnnotateConfig, args=args(src, tmp_path / "x"))
    )
    plan.out_root = out
    annotation.validate_output(plan)  # the real output passes
    # overwrite one stored normal with a non-unit colour and check the validator objects
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = out / plan.data_files[0]
    table = pq.read_table(path)
    cells = table.column("observation.normal").to_pylist()
    cells[1] = {
        "bytes": encode_png(np.full((H, W, 3), 128, np.uint8), 1),
        "path": cells[1]["path"],
    }
    i = table.schema.get_field_index("observation.normal")
    table = table.set_column(i, table.schema.field(i), pa.array(cells, type=table.schema.field(i).type))
    pq.write_table(table, path)
    with pytest.raises(RuntimeError, match=r"row 1 key observation.normal: \d+ pixels decode to non-unit"):
        annotation.validate_output(plan)
    info = json.loads((out / "meta/info.json").read_text())
    assert info["features"]["observation.normal"]["info"]["estimator"] == "depth"


def test_rgb_estimator_reads_video_frames(video_source: Path, tmp_path: Path) -> None:
    """A learned (RGB) estimator on a video camera goes through the per-item LeRobotDataset path.

    A tiny deterministic RGB "estimator" registered here stands in for DSINE/Marigold (no weights
    offline); the stored normals must equal it applied to the decoded video frames.
    """
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.normals.estimators.base import (
        ESTIMATOR_REGISTRY,
        NormalEstimator,
        register_estimator,
    )

    def colour_normals(rgb: torch.Tensor) -> torch.Tensor:
        v = torch.stack([rgb[:, 0] - 0.5, rgb[:, 1] - 0.5, -(rgb[:, 2] + 0.5)], 1)
        return v / v.norm(dim=1, keepdim=True)

    @register_estimator("test_colour")
    class ColourEstimator(NormalEstimator):
        def _estimate(self, rgb, depth, intrinsics):
            n = colour_normals(rgb)
            return n, torch.ones_like(n[:, :1], dtype=torch.bool)

    try:
        out = tmp_path / "out"
        argv = [a for a in args(video_source, out) if not a.startswith(("--estimator", "--fovy_deg"))]
        assert annotate_mod.main([*argv, "--estimator=test_colour"]) == 0
        src = LeRobotDataset("test/normals_src", root=video_source)
        ds = LeRobotDataset("test/normals_src_normals", root=out)
        for i in (0, len(ds) - 1):
            expected = colour_normals(src[i]["observation.images.front"][None].float())
            stored, valid = decode_normals(ds[i]["observation.normal"][None])
            assert valid.all()
            assert angular_error_deg(stored, expected).max() < 0.5  # 8-bit PNG quantisation only
    finally:
        ESTIMATOR_REGISTRY.pop("test_colour", None)


@pytest.fixture(scope="module")
def rgb_only_source(tmp_path_factory, views) -> Path:
    """An RGB-only dataset (no depth): what a learned estimator annotates."""
    return build_dataset(tmp_path_factory.mktemp("rgb_only") / "ds", views[:4], episodes=2, depth=False)


def test_learned_estimator_annotates_an_rgb_only_dataset(
    rgb_only_source: Path, tmp_path: Path, tiny_marigold_options
) -> None:
    """The real ``marigold`` estimator (tiny random weights): the stored normals are its output per frame."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.normals import make_estimator

    out = tmp_path / "out"
    argv = [
        a
        for a in args(rgb_only_source, out)
        if not a.startswith(("--estimator", "--fovy_deg", "--batch_size"))
    ]
    # one frame per estimator call, so each frame gets the noise a single call gives it (seeded per call)
    assert (
        annotate_mod.main(
            [
                *argv,
                "--estimator=marigold",
                f"--estimator_options={json.dumps(tiny_marigold_options)}",
                "--batch_size=1",
            ]
        )
        == 0
    )
    ds = LeRobotDataset("test/normals_src_normals", root=out)
    assert ds.meta.features["observation.normal"]["info"]["estimator"] == "marigold"
    assert ds.meta.features["observation.normal"]["info"]["source_camera"] == "observation.images.front"
    src = LeRobotDataset("test/normals_src", root=rgb_only_source)
    est = make_estimator("marigold", **tiny_marigold_options)
    for i in range(len(ds)):
        expected, _ = est(src[i]["observation.images.front"][None].float())
        stored, valid = decode_normals(ds[i]["observation.normal"][None])
        assert stored.shape == (1, 3, H, W) and valid.all()
        assert angular_error_deg(stored, expected).max() < PNG_BOUND_DEG  # 8-bit PNG storage only


def test_learned_estimator_offline_is_one_clear_error_before_any_output(
    rgb_only_source: Path, tmp_path: Path, monkeypatch, capsys
) -> None:
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))  # an empty torch.hub cache
    out = tmp_path / "out"
    argv = [a for a in args(rgb_only_source, out) if not a.startswith(("--estimator", "--fovy_deg"))]
    assert annotate_mod.main([*argv, "--estimator=dsine", "--estimator_options={device: cpu}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(
        "lerobot-normals annotate: error: could not load DSINE from torch.hub repo 'hugoycj/DSINE-hub'"
    )
    assert "torch.hub.load('hugoycj/DSINE-hub', 'DSINE', trust_repo=True)" in err
    assert "Traceback" not in err and "KeyError" not in err
    assert not out.exists(), "a missing download must fail before anything is written"


@pytest.fixture(scope="module")
def two_camera_source(tmp_path_factory, views) -> Path:
    """``front`` (48x64, with depth) and ``side`` (24x32, RGB only): an RGB-D and an RGB camera."""
    from lerobot.datasets import LeRobotDataset

    root = tmp_path_factory.mktemp("two_cams") / "ds"
    image = {"dtype": "image", "names": ["height", "width", "channels"]}
    features = {
        "observation.images.front": {**image, "shape": (H, W, 3)},
        "observation.images.front_depth": {**image, "shape": (H, W, 1), "info": {"is_depth_map": True}},
        "observation.images.side": {**image, "shape": (H // 2, W // 2, 3)},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    ds = LeRobotDataset.create("test/normals_src", fps=10, features=features, root=root, use_videos=False)
    for i, v in enumerate(views[:3]):
        ds.add_frame(
            {
                "observation.images.front": v.rgb,
                "observation.images.front_depth": v.depth[..., None],
                "observation.images.side": np.ascontiguousarray(v.rgb[::2, ::2]),
                "observation.state": np.array([0, i], np.float32),
                "action": np.zeros(2, np.float32),
                "task": "look",
            }
        )
    ds.save_episode()
    ds.finalize()
    return root


def test_learned_estimator_annotates_every_camera_from_its_own_rgb(
    two_camera_source: Path, tmp_path: Path, tiny_marigold_options
) -> None:
    """Several cameras, one with depth: each normal key is the estimator on that camera's RGB, at its size."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.normals import make_estimator

    out = tmp_path / "out"
    argv = [
        f"--root={two_camera_source}",
        f"--output_root={out}",
        "--camera=front,side",
        "--batch_size=1",
        "--estimator=marigold",
        f"--estimator_options={json.dumps(tiny_marigold_options)}",
    ]
    assert annotate_mod.main(argv) == 0
    ds = LeRobotDataset("test/normals_src_normals", root=out)
    src = LeRobotDataset("test/normals_src", root=two_camera_source)
    est = make_estimator("marigold", **tiny_marigold_options)
    for cam, hw in (("front", (H, W)), ("side", (H // 2, W // 2))):
        assert tuple(ds.meta.features[f"observation.normal.{cam}"]["shape"]) == (*hw, 3)
        for i in range(len(ds)):
            expected, _ = est(src[i][f"observation.images.{cam}"][None].float())
            stored, _ = decode_normals(ds[i][f"observation.normal.{cam}"][None])
            assert angular_error_deg(stored, expected).max() < PNG_BOUND_DEG


def test_depth_estimator_on_a_camera_without_depth_names_the_key(
    two_camera_source: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "out"
    argv = [f"--root={two_camera_source}", f"--output_root={out}", "--camera=front,side", "--estimator=depth"]
    assert annotate_mod.main(argv) == 2
    err = capsys.readouterr().err
    assert "needs the depth feature 'observation.images.side_depth' for camera 'side'" in err
    assert not out.exists()


def test_fisheye_dataset_is_annotated_through_its_recorded_camera(tmp_path: Path) -> None:
    """generate records the sim's equidistant fisheye; annotate uses it with no camera flag at all."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim
    from lerobot_normals.normals import depth_to_normals
    from lerobot_normals.normals.cameras import Camera
    from lerobot_normals.scripts.generate import dataset_features

    src, out = tmp_path / "sim", tmp_path / "sim_normals"
    with XArmInsertionSim("usb_insertion", image_size=48) as sim:
        features = dataset_features(48, video=False, camera=sim.camera)  # generate's own features ...
        del features["observation.normal"]  # ... without the normals, as an RGB-D recording has them
        ds = LeRobotDataset.create("local/sim", fps=6, features=features, root=src, use_videos=False)
        obs = sim.reset(seed=3)
        for _ in range(3):
            ds.add_frame(
                {
                    "observation.images.wrist": obs["wrist"],
                    "observation.images.wrist_depth": obs["wrist_depth"],
                    "observation.state": obs["state"],
                    "action": sim.expert_action().astype(np.float32),
                    "task": "t",
                }
            )
            sim.apply_action(sim.expert_action())
            obs = sim.observation()
        ds.save_episode()
        ds.finalize()
    argv = [
        f"--root={src}",
        "--repo_id=local/sim",
        f"--output_root={out}",
        "--estimator=depth",
        "--camera=wrist",
    ]
    assert annotate_mod.main(argv) == 0
    ds = LeRobotDataset("local/sim_normals", root=out, depth_output_unit="m")
    recorded = Camera.from_feature(ds.meta.features["observation.images.wrist"], "wrist")
    assert recorded.model == "equidistant"
    assert Camera.from_feature(ds.meta.features["observation.normal"], "observation.normal") == recorded
    for idx in (0, len(ds) - 1):
        item = ds[idx]
        depth = item["observation.images.wrist_depth"][None]
        exact, exact_valid = depth_to_normals(depth, recorded.matrix(), camera_model="equidistant")
        stored, valid = decode_normals(item["observation.normal"])
        assert torch.equal(valid[0], exact_valid[0, 0])
        assert angular_error_deg(stored, exact[0])[valid[0]].max() < PNG_BOUND_DEG  # storage alone
        pinhole, _ = depth_to_normals(depth, recorded.matrix())
        assert angular_error_deg(pinhole[0], exact[0])[valid[0]].mean() > 5.0  # what a pinhole reading costs
