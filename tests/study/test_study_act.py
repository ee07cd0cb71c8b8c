"""LeRobot's ACT as rows of the study grid: the ``lerobot-train`` flags of its cells, the normal image data
step, the live ``normal_estimation`` step in its saved preprocessor, its evaluation env and its report rows.

No subprocess here (the step runners are faked where one would run); the flags are parsed by LeRobot's
own ``TrainPipelineConfig``, the preprocessor is LeRobot's ACT pipeline saved and loaded by LeRobot, and
the feature check is LeRobot's ``make_policy`` one. ``test_study_act_e2e.py`` (slow) runs the real thing.
"""

from __future__ import annotations

import json
from pathlib import Path

import draccus
import pytest
import torch

from lerobot_normals.study import data, evaluate, train
from lerobot_normals.study.grid import Cell
from lerobot_normals.study.markers import is_done, read_marker, write_marker
from lerobot_normals.study.train import TrainSettings

N = 32  # image size
CAMERA = {
    "model": "equidistant",
    "intrinsics": [[18.3, 0.0, 15.5], [0.0, 18.3, 15.5], [0.0, 0.0, 1.0]],
    "distortion": [],
    "height": N,
    "width": N,
}
RGB, DEPTH, NORMAL_IMAGE = (
    "observation.images.wrist",
    "observation.images.wrist_depth",
    "observation.images.wrist_normal",
)
STATE = "observation.state"
IMAGE = {"dtype": "image", "shape": [N, N, 3], "names": ["height", "width", "channels"]}
#: the inputs each row must name: derived from the features written below, not from the code under test
EXPECTED = {
    "act": {RGB: {"type": "VISUAL", "shape": [3, N, N]}, STATE: {"type": "STATE", "shape": [7]}},
    "act_normal": {
        RGB: {"type": "VISUAL", "shape": [3, N, N]},
        NORMAL_IMAGE: {"type": "VISUAL", "shape": [3, N, N]},
        STATE: {"type": "STATE", "shape": [7]},
    },
}
#: flags only visuo_normal takes: none may reach ACT's lerobot-train
VISUO_NORMAL_ONLY = (
    "--policy.fusion",
    "--policy.encoder_init",
    "--policy.freeze_encoder",
    "--policy.feature_cache",
    "--policy.normal_estimator",
    "--policy.greenscreen",
    "--policy.rgb_encoder_path",
    "--policy.normal_encoder_path",
)


def _dataset(root: Path, normal_image: bool) -> Path:
    """A dataset's meta/info.json as generate (and, with ``normal_image``, annotate) write it."""
    scalar = {"shape": [1], "names": None}
    features = {
        RGB: {**IMAGE, "info": {"camera": CAMERA}},
        DEPTH: {
            **IMAGE,
            "shape": [N, N, 1],
            "info": {"is_depth_map": True, "camera": CAMERA, "depth_unit": "m"},
        },
        "observation.normal": {**IMAGE, "info": {"estimator": "depth"}},
        STATE: {"dtype": "float32", "shape": [7], "names": [f"s{i}" for i in range(7)]},
        "action": {"dtype": "float32", "shape": [7], "names": [f"a{i}" for i in range(7)]},
        "timestamp": {"dtype": "float32", **scalar},
        "frame_index": {"dtype": "int64", **scalar},
        "episode_index": {"dtype": "int64", **scalar},
        "index": {"dtype": "int64", **scalar},
        "task_index": {"dtype": "int64", **scalar},
    }
    if normal_image:
        features[NORMAL_IMAGE] = {**IMAGE, "info": {"estimator": "depth", "camera": CAMERA}}
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"features": features}))
    return root


def _settings(**kw) -> TrainSettings:
    return TrainSettings(steps=7, batch_size=3, chunk_size=5, lr=3e-4, image_size=N, **kw)


def _flags(argv: list[str]) -> dict[str, str]:
    return dict(a.split("=", 1) for a in argv)


@pytest.mark.parametrize("fusion", ["act", "act_normal"])
def test_act_cells_train_lerobots_act_on_exactly_their_inputs(tmp_path: Path, fusion: str) -> None:
    root = _dataset(tmp_path / "ds", normal_image=True)
    cell = Cell("plug_in_socket", fusion, False, 2)
    argv = train.act_train_argv(cell, root, tmp_path / "run", _settings(n_action_steps=3), num_workers=1)
    flags = _flags(argv)
    assert flags["--policy.type"] == "act"
    assert flags["--policy.pretrained_backbone_weights"] == "null"
    assert json.loads(flags["--policy.input_features"]) == EXPECTED[fusion]  # no depth, no observation.normal
    assert (flags["--policy.chunk_size"], flags["--policy.n_action_steps"]) == ("5", "3")
    assert flags["--policy.optimizer_lr"] == flags["--policy.optimizer_lr_backbone"] == "0.0003"
    assert (flags["--steps"], flags["--batch_size"], flags["--seed"]) == ("7", "3", "1002")
    assert flags["--dataset.root"] == str(root.resolve())
    assert not [a for a in argv if a.startswith(VISUO_NORMAL_ONLY)]
    # what LeRobot's lerobot-train makes of them
    import lerobot.policies  # noqa: F401  (registers the policy configs)
    from lerobot.configs.train import TrainPipelineConfig

    cfg = draccus.parse(TrainPipelineConfig, args=argv)
    assert type(cfg.policy).__name__ == "ACTConfig" and cfg.policy.pretrained_backbone_weights is None
    assert {k: [ft.type.value, list(ft.shape)] for k, ft in cfg.policy.input_features.items()} == {
        k: [v["type"], v["shape"]] for k, v in EXPECTED[fusion].items()
    }
    assert cfg.policy.optimizer_lr == cfg.policy.optimizer_lr_backbone == 3e-4 and cfg.num_workers == 1


def test_act_rows_refuse_what_they_cannot_be(tmp_path: Path) -> None:
    plain = _dataset(tmp_path / "plain", normal_image=False)
    with pytest.raises(ValueError, match=r"no \['observation.images.wrist_normal'\].*ensure_normal_images"):
        train.act_train_argv(
            Cell("plug_in_socket", "act_normal", False, 0), plain, tmp_path / "r", _settings()
        )
    with pytest.raises(ValueError, match="no augmented cell"):
        train.act_train_argv(Cell("plug_in_socket", "act", True, 0), plain, tmp_path / "r", _settings())
    with pytest.raises(ValueError, match="act_train_argv"):
        train.train_argv(Cell("plug_in_socket", "act", False, 0), plain, tmp_path / "r", _settings())
    with pytest.raises(ValueError, match="not an ACT row"):
        train.act_train_argv(Cell("plug_in_socket", "rgb", False, 0), plain, tmp_path / "r", _settings())
    # visuo_normal cells keep their flags, and the study's pretraining never runs for an ACT cell
    vn = train.train_argv(Cell("plug_in_socket", "late", False, 0), plain, tmp_path / "r", _settings())
    assert _flags(vn)["--policy.type"] == "visuo_normal" and "--policy.normal_estimator=depth" in vn
    pretrain = _settings(
        pretrain={"method": "byol", "steps": 1, "batch_size": 2, "lr": 1e-3, "method_options": {}}
    )
    assert not train.will_pretrain(Cell("plug_in_socket", "act", False, 0), tmp_path, pretrain)
    assert train.will_pretrain(Cell("plug_in_socket", "rgb", False, 0), tmp_path, pretrain)


def _act_checkpoint(directory: Path) -> Path:
    """What lerobot-train saves for an act_normal cell: LeRobot's ACT preprocessor, with dataset stats."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.factory import make_pre_post_processors

    features = {
        k: PolicyFeature(FeatureType(v["type"]), tuple(v["shape"])) for k, v in EXPECTED["act_normal"].items()
    }
    cfg = ACTConfig(
        input_features=features,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        pretrained_backbone_weights=None,
        device="cpu",
    )

    def stats(c: int, mean: float, std: float) -> dict:
        return {
            "mean": torch.full((c, 1, 1) if c == 3 else (c,), mean),
            "std": torch.full((c, 1, 1) if c == 3 else (c,), std),
        }

    pre, _ = make_pre_post_processors(
        cfg,
        dataset_stats={
            RGB: stats(3, 0.4, 0.2),
            NORMAL_IMAGE: stats(3, 0.5, 0.25),
            STATE: stats(7, 0.0, 1.0),
            "action": stats(7, 0.0, 1.0),
        },
    )
    pre.save_pretrained(directory)
    return directory


def test_live_normal_images_step_round_trips_through_lerobots_loader(tmp_path: Path) -> None:
    from lerobot.processor import PolicyProcessorPipeline

    from lerobot_normals.processor import NormalEstimationProcessorStep

    ckpt = _act_checkpoint(tmp_path / "pretrained_model")
    root = _dataset(tmp_path / "ds", normal_image=True)
    path = train.add_live_normal_images(ckpt, root, _settings())
    written = path.read_bytes()
    assert train.add_live_normal_images(ckpt, root, _settings()).read_bytes() == written  # idempotent

    pre = PolicyProcessorPipeline.from_pretrained(ckpt, config_filename="policy_preprocessor.json")
    kinds = [type(s).__name__ for s in pre.steps]
    at = kinds.index("NormalEstimationProcessorStep")
    assert kinds[at + 1] == "NormalizerProcessorStep" and kinds.count("NormalEstimationProcessorStep") == 1
    step = pre.steps[at]
    assert (step.estimator, step.cameras, step.image_keys, step.overwrite, step.depth_unit) == (
        "depth",
        ["wrist"],
        True,
        True,
        "m",
    )
    assert (
        step.camera_model == "equidistant" and step.intrinsics == CAMERA["intrinsics"]
    )  # the recorded camera

    # it runs: the loaded pipeline makes the normal image from the depth and normalises it with its stats
    torch.manual_seed(0)
    raw = {
        RGB: torch.rand(3, N, N),
        DEPTH: 0.2 + 0.05 * torch.rand(1, N, N),
        STATE: torch.zeros(7),
    }
    out = pre(dict(raw))
    fresh = NormalEstimationProcessorStep(
        intrinsics=CAMERA["intrinsics"], camera_model="equidistant", cameras=["wrist"], image_keys=True
    ).observation({RGB: raw[RGB][None], DEPTH: raw[DEPTH][None]})
    assert torch.allclose(out[NORMAL_IMAGE], (fresh[NORMAL_IMAGE] - 0.5) / 0.25)

    with pytest.raises(ValueError, match="normal_estimation step already.*remove it first"):
        train.add_live_normal_images(ckpt, root, _settings(estimator_options={"max_depth": 1.0}))
    with pytest.raises(ValueError, match="no camera recorded with 'observation.images.wrist_normal'"):
        train.add_live_normal_images(ckpt, _dataset(tmp_path / "plain", normal_image=False), _settings())


def test_insert_preprocessor_step_names_what_is_wrong(tmp_path: Path) -> None:
    from lerobot_normals.processor import NormalEstimationProcessorStep, insert_preprocessor_step

    step = NormalEstimationProcessorStep(fovy_deg=60.0, image_keys=True)
    with pytest.raises(ValueError, match="no policy_preprocessor.json in .*pretrained_model directory"):
        insert_preprocessor_step(tmp_path, step)
    (tmp_path / "policy_preprocessor.json").write_text(
        json.dumps({"steps": [{"registry_name": "to_batch_processor"}]})
    )
    with pytest.raises(ValueError, match=r"no step 'normalizer_processor'.*\['to_batch_processor'\]"):
        insert_preprocessor_step(tmp_path, step)
    insert_preprocessor_step(tmp_path, step, before="to_batch_processor")
    names = [
        s["registry_name"] for s in json.loads((tmp_path / "policy_preprocessor.json").read_text())["steps"]
    ]
    assert names == ["normal_estimation", "to_batch_processor"]


def test_normal_images_are_annotated_once_and_redone_only_for_new_demos(tmp_path: Path, monkeypatch) -> None:
    calls: list[list[str]] = []

    def fake_annotate(cmd: list[str], log_path, *, what: str) -> float:
        calls.append(cmd)
        out = Path(next(a.split("=", 1)[1] for a in cmd if a.startswith("--output_root=")))
        _dataset(out, normal_image=True)
        return 12.0

    monkeypatch.setattr(data, "run_logged", fake_annotate)
    demos = tmp_path / "data" / "plug_in_socket_train_ep2_px32"
    with pytest.raises(ValueError, match="not generated yet"):
        data.ensure_normal_images(demos)
    write_marker(demos, {"root": str(demos / "dataset")})
    root = data.ensure_normal_images(demos)
    assert root.parent.parent == demos.parent and is_done(root.parent)
    flags = _flags(calls[0][calls[0].index("annotate") + 1 :])
    assert flags == {
        "--root": str(demos / "dataset"),
        "--repo_id": f"local/{demos.name}",
        "--output_root": str(root),
        "--estimator": "depth",
        "--camera": "wrist",
        "--normal_image_keys": "true",
        "--overwrite": "true",  # generate's rendered observation.normal is redone by the estimator
    }
    assert data.ensure_normal_images(demos) == root and len(calls) == 1  # reused
    assert read_marker(root.parent)["wall_s"] == 12.0
    with pytest.raises(ValueError, match="made with .*'estimator_options': {}.*delete"):
        data.ensure_normal_images(demos, "depth", {"max_depth": 1.0})
    write_marker(demos, {"root": str(demos / "dataset")})  # the demos regenerated: a new marker time
    assert data.ensure_normal_images(demos) == root and len(calls) == 2


def test_act_normal_evaluates_with_the_normal_image_declared(tmp_path: Path, monkeypatch) -> None:
    """The env flags of each row, and LeRobot's feature check, which refuses the ACT cell without them."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.envs.utils import env_to_policy_features
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.utils import validate_visual_features_consistency

    from lerobot_normals.envs.configs import XArmInsertionEnvConfig

    envs: dict[str, dict] = {}

    def fake_eval(cmd: list[str], log_path, *, what: str) -> float:
        spec = json.loads(Path(cmd[-1]).read_text())
        for job in spec["jobs"]:
            envs[what.split()[1]] = job["env"]
            Path(job["output"]).write_text(json.dumps({"successes": [True]}))
        return 1.0

    monkeypatch.setattr(evaluate, "run_logged", fake_eval)
    for fusion in ("rgb", "act", "act_normal"):
        evaluate.ensure_evaluated(
            Cell("plug_in_socket", fusion, False, 0), tmp_path, tmp_path, ["heldout"], 1, N
        )
    base = {
        "task": "plug_in_socket",
        "image_size": N,
        "normals": False,
        "appearance": "heldout",
        "geometry_shift": False,
    }
    assert envs["plug_in_socket/rgb-noaug/seed0"] == envs["plug_in_socket/act-noaug/seed0"] == base
    assert envs["plug_in_socket/act_normal-noaug/seed0"] == {**base, "normal_image": True}

    features = {
        k: PolicyFeature(FeatureType(v["type"]), tuple(v["shape"])) for k, v in EXPECTED["act_normal"].items()
    }
    act_normal = ACTConfig(input_features=features, pretrained_backbone_weights=None, device="cpu")
    declared = env_to_policy_features(XArmInsertionEnvConfig(**envs["plug_in_socket/act_normal-noaug/seed0"]))
    assert declared[NORMAL_IMAGE] == PolicyFeature(FeatureType.VISUAL, (3, N, N))
    validate_visual_features_consistency(act_normal, declared)
    with pytest.raises(ValueError, match="Missing features: \\['observation.images.wrist_normal'\\]"):
        validate_visual_features_consistency(
            act_normal, env_to_policy_features(XArmInsertionEnvConfig(**base))
        )


def test_report_tables_act_normal_against_act_seed_by_seed() -> None:
    from lerobot_normals.study.report import EvalRecord, StudyResults, render_markdown

    def rec(fusion: str, seed: int, k: int) -> EvalRecord:
        return EvalRecord("plug_in_socket", fusion, False, seed, "heldout", (True,) * k + (False,) * (10 - k))

    records = [
        rec("rgb", 0, 5),
        rec("rgb", 1, 5),
        rec("act", 0, 2),
        rec("act", 1, 4),
        rec("act_normal", 0, 5),
        rec("act_normal", 1, 3),
    ]
    md = render_markdown(StudyResults("t", records, {"chunk_size": 10, "lr": 1e-4, "episodes": 2}))
    table = md.split("## LeRobot's ACT with normals against ACT")[1].split("\n\n![")[0]
    # (5 - 2) * 10 points and (3 - 4) * 10, mean +10
    assert "| Plug in socket | act_normal | no | +30, -10 (mean +10) |" in table
    assert "| act |" not in table
    vs_rgb = (
        md.split("## Normals against RGB")[1].split("## LeRobot's ACT")[0]
        if "## Normals against RGB" in md
        else ""
    )
    assert "act" not in vs_rgb  # the ACT rows are not visuo_normal fusions
    assert "- ACT rows: LeRobot's own `act` policy" in md and "| Plug in socket | act_normal | no |" in md
