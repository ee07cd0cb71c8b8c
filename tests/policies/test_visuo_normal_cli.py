"""The real ``lerobot-train`` command (its module's ``main``, tests/lerobot_commands.py) trains a visuo_normal policy
offline on CPU, then resumes."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from tests.lerobot_commands import run_lerobot
from tests.policies.synthetic_data import make_dataset

SMALL = [
    "--policy.dim_model=64",
    "--policy.n_layers=2",
    "--policy.dim_feedforward=128",
    "--policy.late_fusion_hidden_dim=256",
]


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    proc = run_lerobot("lerobot-train", args, cwd=cwd)
    assert proc.returncode == 0, f"lerobot-train failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    return proc


def _train_and_resume(fusion: str, data_root: Path, out: Path) -> None:
    common = [
        f"--policy.fusion={fusion}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--num_workers=0",
        "--batch_size=4",
        "--log_freq=1",
        "--save_freq=2",
        "--dataset.video_backend=pyav",
    ]
    _run(
        [
            "--policy.type=visuo_normal",
            "--dataset.repo_id=local/visuo_normal_test",
            f"--dataset.root={data_root}",
            *common,
            *SMALL,
            "--steps=2",
            f"--output_dir={out}",
        ],
        cwd=out.parent,
    )
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["type"] == "visuo_normal" and cfg["fusion"] == fusion
    pre = json.loads((ckpt / "policy_preprocessor.json").read_text())
    names = [s.get("registry_name") for s in pre["steps"]]
    assert names == [
        "rename_observations_processor",
        "to_batch_processor",
        "device_processor",
        "normal_decode",
        "normalizer_processor",
    ]
    train_cfg = json.loads((ckpt / "train_config.json").read_text())
    assert train_cfg["optimizer"]["type"] == "fused_adamw"  # the policy's preset, resumable by name
    _run([f"--config_path={ckpt / 'train_config.json'}", "--resume=true", "--steps=4"], cwd=out.parent)
    assert (out / "checkpoints" / "000004" / "pretrained_model" / "model.safetensors").is_file()
    state = json.loads((out / "checkpoints" / "last" / "training_state" / "training_step.json").read_text())
    assert state["step"] == 4


@pytest.fixture(scope="module")
def cli_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("vn_cli") / "data"
    make_dataset(root, n_episodes=2, n_frames=8)
    return root


def test_lerobot_train_late_fusion_and_resume(cli_dataset, tmp_path):
    _train_and_resume("late", cli_dataset, tmp_path / "run")


@pytest.mark.slow
@pytest.mark.parametrize("fusion", ["rgb", "normal", "early"])
def test_lerobot_train_other_fusions_and_resume(cli_dataset, tmp_path, fusion):
    _train_and_resume(fusion, cli_dataset, tmp_path / "run")


@pytest.mark.slow
def test_lerobot_train_with_live_normal_estimation(tmp_path):
    pytest.importorskip("lerobot_normals.processor")
    data = tmp_path / "data"
    make_dataset(data, with_normals=False, with_depth=True, n_episodes=2, n_frames=6)
    out = tmp_path / "run"
    _run(
        [
            "--policy.type=visuo_normal",
            "--policy.fusion=early",
            "--policy.normal_estimator=depth",
            "--policy.normal_estimator_depth_unit=mm",
            "--dataset.repo_id=local/visuo_normal_test",
            f"--dataset.root={data}",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--num_workers=0",
            "--batch_size=4",
            "--steps=2",
            "--dataset.video_backend=pyav",
            f"--output_dir={out}",
            *SMALL,
        ],
        cwd=tmp_path,
    )
    pre = json.loads(
        (out / "checkpoints" / "last" / "pretrained_model" / "policy_preprocessor.json").read_text()
    )
    names = [s.get("registry_name") for s in pre["steps"]]
    assert (
        names.index("normal_decode") < names.index("normal_estimation") < names.index("normalizer_processor")
    )


@pytest.mark.slow
def test_lerobot_eval_in_sim_with_live_normals(tmp_path):
    """An (untrained) late-fusion policy built from the sim env's features runs through lerobot-eval."""
    env_configs = pytest.importorskip("lerobot_normals.envs.configs")
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

    cfg = VisuoNormalConfig(fusion="late", normal_estimator="depth", device="cpu", push_to_hub=False)
    policy = make_policy(cfg, env_cfg=env_configs.XArmInsertionEnvConfig(episode_length=4))
    pre, post = make_pre_post_processors(cfg)
    for obj in (policy, pre, post):
        obj.save_pretrained(tmp_path / "model")
    proc = run_lerobot(
        "lerobot-eval",
        [
            f"--policy.path={tmp_path / 'model'}",
            "--env.type=xarm_insertion",
            "--env.episode_length=4",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            "--policy.device=cpu",
            f"--output_dir={tmp_path / 'eval'}",
        ],
        cwd=tmp_path,
        env={"MUJOCO_GL": "egl"},
    )
    assert proc.returncode == 0, proc.stderr[-6000:]
    assert "pc_success" in proc.stdout + proc.stderr
