"""The real ``lerobot-train`` CLI on an RGB-only dataset with a live learned (RGB) normal estimator.

An RGB-only dataset (one camera ``high``, no depth, no stored normals) is what a learned estimator is
for. Trained with the tiny random-weight Marigold pipeline behind the real ``marigold`` estimator
(tests/conftest.py), saved, then reloaded through LeRobot's ``from_pretrained`` and its saved
processors: the reloaded preprocessor must make the normals from the RGB exactly as the estimator
does, and the policy must act on them. Offline, DSINE (fetched by torch.hub) must fail with its
download instructions, and the ``depth`` estimator must name the missing depth key; neither may end
in a KeyError. ``lerobot-eval`` runs a saved policy whose only source of normals is its learned
estimator, in the sim suite with the env's rendered normals turned off.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import torch

from tests.lerobot_commands import run_lerobot
from tests.policies.synthetic_data import ACTION_DIM, make_dataset
from tests.policies.visuo_normal_helpers import first_frames

SIZE = 32
SMALL = [
    "--policy.dim_model=64",
    "--policy.n_layers=1",
    "--policy.dim_feedforward=128",
    "--policy.late_fusion_hidden_dim=64",
    "--policy.action_head_hidden_dim=64",
]


def _train(data_root: Path, out: Path, *flags: str, torch_home: Path) -> subprocess.CompletedProcess:
    argv = [
        "--policy.type=visuo_normal",
        "--policy.fusion=late",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--dataset.repo_id=local/visuo_normal_test",
        f"--dataset.root={data_root}",
        "--dataset.video_backend=pyav",
        "--num_workers=0",
        "--batch_size=2",
        "--steps=2",
        "--save_freq=2",
        "--log_freq=1",
        "--wandb.enable=false",
        f"--output_dir={out}",
        *SMALL,
        *flags,
    ]
    return run_lerobot("lerobot-train", argv, cwd=out.parent, env={"TORCH_HOME": str(torch_home)})


@pytest.fixture(scope="module")
def rgb_only(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("vn_rgb_only") / "data"
    make_dataset(root, camera="high", size=SIZE, with_normals=False, n_episodes=1, n_frames=6)
    return root


def test_lerobot_train_with_a_learned_estimator_on_rgb_only_data_then_reload(
    rgb_only, tmp_path, tiny_marigold_options
):
    from lerobot.datasets import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_normals.normals import intrinsics_from_assumed_fov, make_estimator
    from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import VisuoNormalPolicy

    out = tmp_path / "run"
    proc = _train(
        rgb_only,
        out,
        "--policy.normal_estimator=marigold",
        f"--policy.normal_estimator_options={json.dumps(tiny_marigold_options)}",
        torch_home=tmp_path / "torch",
    )
    assert proc.returncode == 0, f"lerobot-train failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    saved = json.loads((ckpt / "config.json").read_text())
    assert saved["normal_estimator"] == "marigold"
    assert saved["input_features"]["observation.normal"]["shape"] == [3, SIZE, SIZE]
    steps = json.loads((ckpt / "policy_preprocessor.json").read_text())["steps"]
    step = next(s for s in steps if s.get("registry_name") == "normal_estimation")
    assert step["config"]["estimator"] == "marigold" and step["config"]["cameras"] == ["high"]
    assert step["config"]["estimator_options"] == tiny_marigold_options

    # reload the way lerobot-eval / lerobot-rollout do: the plugin registers its steps when LeRobot imports
    # it, then the policy and its saved processors are loaded
    import lerobot_policy_normals  # noqa: F401

    policy = VisuoNormalPolicy.from_pretrained(ckpt)
    policy.eval()
    pre, post = make_pre_post_processors(
        policy.config,
        pretrained_path=str(ckpt),
        preprocessor_overrides={"device_processor": {"device": "cpu"}},
    )
    assert policy.config.normal_source_key == "observation.images.high"
    raw = first_frames(LeRobotDataset("local/visuo_normal_test", root=rgb_only), n=2)
    batch = pre(dict(raw))
    est = make_estimator("marigold", **tiny_marigold_options)
    expected, _ = est(raw["observation.images.high"].float(), None, intrinsics_from_assumed_fov(SIZE, SIZE))
    torch.testing.assert_close(batch["observation.normal"], expected, atol=1e-5, rtol=0)
    assert torch.linalg.vector_norm(batch["observation.normal"], dim=1).sub(1).abs().max() < 1e-4
    action = post(policy.select_action(batch))
    assert action.shape == (2, ACTION_DIM) and torch.isfinite(action).all()


#: DSINE's offline error, as the user sees it: what failed, then the command that fetches it
DSINE_OFFLINE = (
    r"could not load DSINE from torch\.hub repo 'hugoycj/DSINE-hub': the download failed.*\n"
    r".*\n  python -c \"import torch; "
    r"torch\.hub\.load\('hugoycj/DSINE-hub', 'DSINE', trust_repo=True\)\""
)


def test_offline_dsine_fails_with_a_clear_message_on_lerobot_train_s_first_batch(
    rgb_only, tmp_path, monkeypatch
):
    """In process, as lerobot-train does it: the policy and its processors built by LeRobot's factories
    (make_policy, make_pre_post_processors; tests/policies/visuo_normal_helpers.build), then the
    preprocessor run on a first batch, where the live step loads its estimator. Offline, with an empty
    torch.hub cache, that raises DSINE's download error itself, with no KeyError anywhere in its chain.
    The same through the real lerobot-train subprocess is the slow test below (a LeRobot start-up of its
    own for one error message; issue 23)."""
    import re
    import traceback

    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.normals.estimators import WeightsDownloadError
    from tests.policies.visuo_normal_helpers import build

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))  # no cached hub repo or weights
    dataset = LeRobotDataset("local/visuo_normal_test", root=rgb_only)
    _, pre, _ = build(dataset, fusion="late", normal_estimator="dsine")
    with pytest.raises(WeightsDownloadError) as info:
        pre(first_frames(dataset, n=2))
    assert re.search(DSINE_OFFLINE, str(info.value)), str(info.value)
    chain = "".join(traceback.format_exception(info.value))
    assert "KeyError" not in chain, chain[-4000:]


@pytest.mark.parametrize(
    ("estimator", "message"),
    [
        pytest.param(
            "dsine",
            DSINE_OFFLINE,
            marks=pytest.mark.slow,  # checked in-process too, by the test above
        ),
        pytest.param(
            "depth",
            r"ValueError: normal_estimator='depth' reads the depth camera 'observation\.images\.high_depth' "
            r"to estimate 'observation\.normal', which the inputs lack; record the camera's depth",
            marks=pytest.mark.slow,  # checked in-process too, by test_visuo_normal_live_estimators
        ),
    ],
)
def test_lerobot_train_offline_or_without_depth_fails_with_a_clear_message(
    rgb_only, tmp_path, estimator, message
):
    import re

    proc = _train(
        rgb_only, tmp_path / "run", f"--policy.normal_estimator={estimator}", torch_home=tmp_path / "torch"
    )
    assert proc.returncode != 0
    assert "KeyError" not in proc.stderr, proc.stderr[-4000:]
    # the message is the error the run ends with (after the traceback), not buried in it
    tail = proc.stderr[proc.stderr.rfind("Traceback (most recent call last)") :]
    assert re.search(message, tail), proc.stderr[-4000:]
    assert not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.parametrize("estimator", ["marigold", pytest.param("dsine", marks=pytest.mark.slow)])
def test_lerobot_eval_in_sim_with_a_learned_estimator(tmp_path, request, estimator):
    """lerobot-eval on xarm_insertion with its rendered normals off (``--env.normals=false``): the policy
    needs ``observation.normal``, which only the saved learned estimator can then make, from the RGB."""
    env_configs = pytest.importorskip("lerobot_normals.envs.configs")
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

    options = request.getfixturevalue(f"tiny_{estimator}_options")
    cfg = VisuoNormalConfig(
        fusion="late",
        normal_estimator=estimator,
        normal_estimator_options=options,
        device="cpu",
        push_to_hub=False,
        dim_model=64,
        n_layers=1,
        dim_feedforward=128,
        late_fusion_hidden_dim=64,
    )
    env_cfg = env_configs.XArmInsertionEnvConfig(episode_length=3, normals=False)
    assert "normal" not in env_cfg.features  # the env gives RGB and depth only
    policy = make_policy(cfg, env_cfg=env_cfg)
    assert cfg.normal_source_key == "observation.images.wrist"
    pre, post = make_pre_post_processors(cfg)
    for obj in (policy, pre, post):
        obj.save_pretrained(tmp_path / "model")
    proc = run_lerobot(
        "lerobot-eval",
        [
            f"--policy.path={tmp_path / 'model'}",
            "--env.type=xarm_insertion",
            "--env.episode_length=3",
            "--env.normals=false",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            "--policy.device=cpu",
            f"--output_dir={tmp_path / 'eval'}",
        ],
        cwd=tmp_path,
        env={"MUJOCO_GL": "egl"},
    )
    assert proc.returncode == 0, proc.stderr[-6000:]
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
