"""``lerobot-normals annotate --normal_image_keys=true``, then LeRobot's own ACT trained on RGB + normals.

The annotated dataset gets ``observation.images.<cam>_normal`` beside ``observation.normal``; ACT, through
the real ``lerobot-train`` CLI, takes it as a camera; the live ``normal_estimation`` step gives the policy
the very values it was trained on.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
from pathlib import Path

import draccus
import numpy as np
import pytest
import torch

from lerobot_normals.datasets import annotate as annotation
from lerobot_normals.datasets.derived import encode_png
from lerobot_normals.scripts import annotate as annotate_mod
from tests.lerobot_commands import run_lerobot
from tests.scripts.annotate_data import FOVY, H, W, args, build_dataset, render_views, tree_hashes

IMG = "observation.images.front_normal"
NORMAL = "observation.normal"
OUT_REPO = "test/normals_src_normals"
HINT = re.compile(r"--policy\.input_features='(.+)'")


def _annotate(src: Path, out: Path, *extra: str) -> str:
    """Run the CLI entry point in-process; return what it printed."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert annotate_mod.main(args(src, out, *extra)) == 0
    return buf.getvalue()


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    # 2 episodes of 3 frames: ACT's chunk of 2 actions fits in every episode
    views = render_views(6)
    for v in views:
        v.depth[:6, :8] = 0.0  # a patch without depth (the scene has none): invalid normals there
    return build_dataset(tmp_path_factory.mktemp("src") / "ds", views, episodes=2)


@pytest.fixture(scope="module")
def annotated(source: Path, tmp_path_factory) -> tuple[Path, str, dict]:
    before = tree_hashes(source)
    out = tmp_path_factory.mktemp("out") / "ds"
    printed = _annotate(source, out, "--normal_image_keys=true")
    return out, printed, before


def test_annotate_writes_the_normal_image_key(source: Path, annotated) -> None:
    import pyarrow.parquet as pq
    from lerobot.datasets import LeRobotDataset

    out, _, before = annotated
    assert tree_hashes(source) == before, "the source dataset must stay byte-identical"
    info = json.loads((out / "meta/info.json").read_text())
    normal, image = info["features"][NORMAL], info["features"][IMG]
    # the same lossless PNG image feature, the same metadata, plus what a user of the image key needs
    assert image["dtype"] == "image" and image["shape"] == [H, W, 3] == normal["shape"]
    assert image["names"] == normal["names"]
    assert image["info"] == {
        **normal["info"],
        **annotation.NORMAL_IMAGE_FEATURE_INFO,
        "same_pixels_as": NORMAL,
    }
    assert "(n + 1) / 2" in image["info"]["normal_image"]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert stats[IMG] == stats[NORMAL]
    # stored twice on purpose (module docstring): the very same PNG bytes in both columns
    for rel in sorted((out / "data").glob("*/*.parquet")):
        table = pq.read_table(rel, columns=[NORMAL, IMG])
        assert table.column(IMG).to_pylist() == table.column(NORMAL).to_pylist()
    ds = LeRobotDataset(OUT_REPO, root=out)
    for idx in range(len(ds)):
        item = ds[idx]
        img = item[IMG]
        assert img.shape == (3, H, W) and img.dtype == torch.float32
        assert img.min() >= 0 and img.max() <= 1
        assert torch.equal(img, item[NORMAL])
        # invalid pixels (no depth) are 0 in every channel
        no_depth = item["observation.images.front_depth"][0] == 0
        assert no_depth.sum() == 6 * 8 and (img[:, no_depth] == 0).all()


def test_the_live_step_gives_the_stored_values(source: Path, annotated) -> None:
    """A policy trained on the annotated dataset sees the same numbers live, bit for bit."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.processor import NormalEstimationProcessorStep

    out, _, _ = annotated
    src = LeRobotDataset("test/normals_src", root=source, depth_output_unit="m")
    stored = LeRobotDataset(OUT_REPO, root=out)
    step = NormalEstimationProcessorStep(fovy_deg=FOVY, image_keys=True)
    for idx in (0, len(src) - 1):
        item = src[idx]
        live = step.observation(
            {k: item[k] for k in ("observation.images.front", "observation.images.front_depth")}
        )
        assert torch.equal(live[IMG], stored[idx][IMG])


def test_printed_input_features_select_rgb_normal_images_and_state(annotated) -> None:
    out, printed, _ = annotated
    hint = HINT.search(printed)
    assert hint, printed
    expected = {
        "observation.images.front": {"type": "VISUAL", "shape": [3, H, W]},
        "observation.state": {"type": "STATE", "shape": [2]},
        IMG: {"type": "VISUAL", "shape": [3, H, W]},
    }
    assert json.loads(hint.group(1)) == expected  # no depth camera, no observation.normal
    info = json.loads((out / "meta/info.json").read_text())
    assert annotation.image_policy_input_features(info["features"]) == expected


def test_no_hint_and_no_image_key_without_the_option(source: Path, tmp_path: Path) -> None:
    printed = _annotate(source, tmp_path / "out")
    assert not HINT.search(printed)
    assert IMG not in json.loads((tmp_path / "out/meta/info.json").read_text())["features"]


def test_resume_refuses_a_changed_option(source: Path, tmp_path: Path) -> None:
    parse = draccus.parse
    for started, resumed in ((), ("--normal_image_keys=true",)), (("--normal_image_keys=true",), ()):
        out = tmp_path / f"out{len(started)}"
        plan = annotation.plan_annotation(
            parse(annotate_mod.AnnotateConfig, args=args(source, out, *started))
        )
        plan.ds.open()  # an unfinished run, as a kill would leave it
        with pytest.raises(ValueError, match="different source or with different settings"):
            annotation.annotate(parse(annotate_mod.AnnotateConfig, args=args(source, out, *resumed)))
        assert not (out / "data").exists()


def test_bad_input_exits_2_or_names_the_problem(source: Path, annotated, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert annotate_mod.main(args(source, out, "--normal_image_keys=maybe")) == 2
    err = capsys.readouterr().err
    assert "normal_image_keys" in err and "Traceback" not in err
    with pytest.raises(ValueError, match=r"--normal_image_keys must be true or false, got 'yes'"):
        annotation.annotate(
            annotate_mod.AnnotateConfig(root=str(source), output_root=str(out), normal_image_keys="yes")
        )
    # the annotated dataset as a source: its normal image is no camera, neither named nor discovered
    annotated_root = annotated[0]
    cfg = annotate_mod.AnnotateConfig(root=str(annotated_root), output_root=str(out), camera="front_normal")
    with pytest.raises(
        ValueError, match=r"'observation.images.front_normal' holds normals as an image.*'front'"
    ):
        annotation.annotate(cfg)
    cfg = annotate_mod.AnnotateConfig(root=str(annotated_root), output_root=str(out), normal_image_keys=True)
    # one camera found (front), so the key is the unsuffixed observation.normal, which exists already
    with pytest.raises(ValueError, match=r"already has a feature 'observation.normal'; nothing to annotate"):
        annotation.annotate(cfg)
    assert not out.exists(), "nothing may be written before the inputs are checked"


def test_overwrite_recomputes_the_normal_keys_a_source_has(source: Path, annotated, tmp_path: Path) -> None:
    """--overwrite=true on a source holding both keys (here from a 60 degree camera) redoes them with the
    given camera: the copy holds what annotating the plain source with that camera gives, in both keys."""
    import pyarrow.parquet as pq

    def argv(src: Path, out: Path, *extra: str) -> list[str]:
        camera = f"--fovy_deg={FOVY / 2}"
        return [a if not a.startswith("--fovy_deg=") else camera for a in args(src, out, *extra)]

    fresh, redone = tmp_path / "fresh", tmp_path / "redone"
    assert annotate_mod.main(argv(source, fresh, "--normal_image_keys=true")) == 0
    with pytest.raises(ValueError, match=r"--overwrite=true recomputes it"):
        annotation.annotate(
            draccus.parse(
                annotate_mod.AnnotateConfig, args=argv(annotated[0], redone, "--normal_image_keys=true")
            )
        )
    assert annotate_mod.main(argv(annotated[0], redone, "--normal_image_keys=true", "--overwrite=true")) == 0
    rel = sorted((fresh / "data").glob("*/*.parquet"))[0].relative_to(fresh)
    old = pq.read_table(annotated[0] / rel, columns=[NORMAL]).column(NORMAL).to_pylist()
    want = pq.read_table(fresh / rel, columns=[NORMAL]).column(NORMAL).to_pylist()
    assert old != want  # the other camera gives other normals, so the check below can fail
    for key in (NORMAL, IMG):
        assert pq.read_table(redone / rel, columns=[key]).column(key).to_pylist() == want, key
    info = json.loads((redone / "meta/info.json").read_text())["features"]
    fresh_info = json.loads((fresh / "meta/info.json").read_text())["features"]
    assert info[NORMAL] == fresh_info[NORMAL] and info[IMG] == fresh_info[IMG]
    stats = json.loads((redone / "meta/stats.json").read_text())
    assert stats[NORMAL] == json.loads((fresh / "meta/stats.json").read_text())[NORMAL]


def test_validation_catches_an_image_key_that_differs(source: Path, annotated, tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = tmp_path / "copy"
    shutil.copytree(annotated[0], out)
    cfg = draccus.parse(
        annotate_mod.AnnotateConfig, args=args(source, tmp_path / "x", "--normal_image_keys=true")
    )
    plan = annotation.plan_annotation(cfg)
    plan.out_root = out
    annotation.validate_output(plan)  # the real output passes
    path = out / plan.data_files[0]
    table = pq.read_table(path)
    cells = table.column(IMG).to_pylist()
    # a valid encoding of another normal (a wall facing the camera): only the comparison can catch it
    wall = np.broadcast_to(np.array([128, 128, 0], np.uint8), (H, W, 3))
    cells[1] = {"bytes": encode_png(wall, 1), "path": cells[1]["path"]}
    i = table.schema.get_field_index(IMG)
    pq.write_table(
        table.set_column(i, table.schema.field(i), pa.array(cells, type=table.schema.field(i).type)), path
    )
    with pytest.raises(
        RuntimeError, match=r"row 1 key observation.images.front_normal: differs from observation.normal"
    ):
        annotation.validate_output(plan)


def test_transform_on_the_annotated_dataset(annotated) -> None:
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals import NormalEstimationTransform

    ds = LeRobotDataset(OUT_REPO, root=annotated[0])
    tf = NormalEstimationTransform(ds, estimator="depth", fovy_deg=FOVY, image_keys=True)
    assert tf.cameras == ["front"] and tf.normal_keys == [NORMAL] and tf.normal_image_keys == [IMG]
    assert tf.normal_features()[IMG] == {
        "dtype": "image",
        "shape": (H, W, 3),
        "names": ["height", "width", "channels"],
    }
    assert torch.equal(tf[2][IMG], ds[2][IMG])  # stored keys are kept (overwrite=False)


def test_act_trains_on_rgb_and_normal_images(source: Path, annotated, tmp_path: Path) -> None:
    """LeRobot's ACT, through the real lerobot-train, on RGB + normals; then live, with normal_estimation
    run before its preprocessor and inserted into its saved preprocessor (same action both ways)."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_normals.processor import NormalEstimationProcessorStep

    data, printed, _ = annotated
    input_features = HINT.search(printed).group(1)
    run = tmp_path / "act"
    args = [
        "--policy.type=act",
        f"--dataset.repo_id={OUT_REPO}",
        f"--dataset.root={data}",
        f"--policy.input_features={input_features}",
        "--policy.pretrained_backbone_weights=null",  # no ImageNet download offline
        "--policy.dim_model=32",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.latent_dim=8",
        "--policy.chunk_size=2",
        "--policy.n_action_steps=2",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--dataset.video_backend=pyav",
        "--num_workers=0",
        "--batch_size=2",
        "--steps=2",
        "--save_freq=2",
        "--log_freq=1",
        f"--output_dir={run}",
    ]
    proc = run_lerobot("lerobot-train", args, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, f"lerobot-train failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    ckpt = run / "checkpoints" / "last" / "pretrained_model"
    assert (ckpt / "model.safetensors").is_file()
    cfg = ACTConfig.from_pretrained(ckpt)
    assert cfg.type == "act"
    assert list(cfg.image_features) == ["observation.images.front", IMG]
    assert cfg.image_features[IMG].shape == (3, H, W)

    # deploy: the live step makes the normal image from depth, ACT's own processors and policy act on it
    policy = ACTPolicy.from_pretrained(ckpt)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(ckpt))
    item = LeRobotDataset("test/normals_src", root=source, depth_output_unit="m")[0]
    raw = {
        k: item[k]
        for k in ("observation.images.front", "observation.images.front_depth", "observation.state")
    }
    step = NormalEstimationProcessorStep(cameras=["front"], fovy_deg=FOVY, image_keys=True)
    with torch.inference_mode():
        action = post(policy.select_action(pre(step.observation(dict(raw)))))
    assert action.shape == (1, 2) and torch.isfinite(action).all()

    # the README's recipe for lerobot-rollout / -record / -eval: the step inside the saved preprocessor
    live = tmp_path / "act_live"
    shutil.copytree(ckpt, live)
    pre_json = live / "policy_preprocessor.json"
    config = json.loads(pre_json.read_text())
    at = [s["registry_name"] for s in config["steps"]].index("normalizer_processor")
    config["steps"].insert(at, {"registry_name": "normal_estimation", "config": step.get_config()})
    pre_json.write_text(json.dumps(config))
    pre_live, _ = make_pre_post_processors(cfg, pretrained_path=str(live))
    assert [type(s).__name__ for s in pre_live.steps][at] == "NormalEstimationProcessorStep"
    policy.reset()
    with torch.inference_mode():
        assert torch.equal(post(policy.select_action(pre_live(dict(raw)))), action)
