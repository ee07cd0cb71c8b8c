"""LeRobot integration: env factory, observation keys through preprocess_observation, generated datasets."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

import lerobot_normals.envs.configs  # noqa: F401  (registers xarm_insertion and the gym ids)
from lerobot_normals.envs.configs import XArmInsertionEnvConfig


def test_env_factory_and_observation_keys() -> None:
    from lerobot.envs.factory import make_env, make_env_config
    from lerobot.envs.utils import preprocess_observation

    cfg = make_env_config("xarm_insertion", task="plug_in_socket", appearance="heldout")
    env = make_env(cfg, n_envs=1)["xarm_insertion"][0]
    try:
        obs, _ = env.reset(seed=[3])
        assert env.call("_max_episode_steps")[0] == 60
        pre, _ = cfg.get_env_processors()
        out = pre(preprocess_observation(obs))
        assert out["observation.images.wrist"].shape == (1, 3, 128, 128)
        assert out["observation.state"].shape == (1, 7)
        depth = out["observation.images.wrist_depth"]
        assert depth.shape == (1, 1, 128, 128)
        np.testing.assert_allclose(depth[0, 0].numpy(), obs["wrist_depth"][0, ..., 0])  # metres, not /255
        assert 0.05 < float(depth.max()) < 5.0
        sim = env.envs[0].unwrapped.sim
        # normals arrive in the datasets' stored form (float image in [0, 1]) and decode to the sim's
        from lerobot_normals.normals import decode_normals

        stored = out["observation.normal"]
        assert stored.shape == (1, 3, 128, 128) and float(stored.min()) >= 0.0 and float(stored.max()) <= 1.0
        decoded, valid = decode_normals(stored)
        exact, exact_valid = sim.normals()
        assert torch.equal(valid[0, 0], torch.from_numpy(exact_valid)) and exact_valid.mean() > 0.9
        err = torch.rad2deg(
            torch.arccos((decoded[0].permute(1, 2, 0) * torch.from_numpy(exact)).sum(-1).clamp(-1, 1))
        )
        assert float(err[torch.from_numpy(exact_valid)].max()) < 0.5  # only 8-bit quantisation
        from lerobot.envs.utils import env_to_policy_features

        assert env_to_policy_features(cfg)["observation.normal"].shape == (3, 128, 128)
        done = False
        for _ in range(60):
            obs, _, term, trunc, info = env.step(sim.expert_action()[None])
            if term[0] or trunc[0]:
                done = True
                break
        assert done and bool(info["final_info"]["is_success"][0])
        frame = env.envs[0].render()
        assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
    finally:
        env.close()


def test_env_config_validation() -> None:
    with pytest.raises(ValueError, match="card_swipe"):
        XArmInsertionEnvConfig(task="peg")
    with pytest.raises(ValueError, match="greenscreen"):
        XArmInsertionEnvConfig(appearance="dark")
    assert XArmInsertionEnvConfig().package_name == "lerobot_normals.envs.configs"


def test_generate_writes_loadable_dataset(tmp_path: Path) -> None:
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.normals import decode_normals
    from lerobot_normals.scripts.generate import main

    root = tmp_path / "ds"
    argv = ["--task", "usb_insertion", "--episodes", "1", "--root", str(root), "--video=false", "--seed=5"]
    assert main(argv) == 0
    ds = LeRobotDataset("local/test", root=root, depth_output_unit="m")
    feats = ds.meta.features
    assert feats["observation.images.wrist_depth"]["info"]["is_depth_map"] is True
    assert feats["observation.images.wrist_depth"]["info"]["depth_unit"] == "m"
    assert feats["observation.normal"]["dtype"] == "image"
    # the wrist camera travels with the data: the fisheye's model, matrix and image size
    from lerobot_normals.normals.cameras import Camera

    cameras = {
        k: Camera.from_feature(feats[k], k)
        for k in ("observation.images.wrist", "observation.images.wrist_depth")
    }
    assert cameras["observation.images.wrist"] == cameras["observation.images.wrist_depth"]
    cam = cameras["observation.images.wrist"]
    assert cam.model == "equidistant" and (cam.height, cam.width) == (128, 128)
    assert cam.intrinsics[0][0] == pytest.approx(
        64 / np.radians(50)
    )  # 100 degrees across: f = (n/2) / (fov/2)
    assert (
        feats["action"]["names"][0] == "delta_x.pos"
        and feats["observation.state"]["names"][6] == "gripper.pos"
    )
    assert ds.meta.fps == 6 and 30 <= ds.meta.total_frames <= 60
    item = ds[0]
    assert item["observation.images.wrist"].shape == (3, 128, 128)
    assert item["observation.images.wrist_depth"].shape == (1, 128, 128)
    assert item["task"] == "Insert the USB plug into the port."
    # stored depth is lossless and equals the sim's first frame for that seed
    from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim

    with XArmInsertionSim("usb_insertion") as sim:
        obs = sim.reset(seed=5)
        np.testing.assert_array_equal(
            item["observation.images.wrist_depth"][0].numpy(), obs["wrist_depth"][..., 0]
        )
        n_ref, v_ref = sim.normals()
    n, valid = decode_normals(item["observation.normal"])
    assert (valid[0].numpy() == v_ref).mean() > 0.999
    cos = (n.permute(1, 2, 0).numpy() * n_ref)[v_ref].sum(-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5
    # never overwrite an existing root; a leftover partial run is an explicit error
    with pytest.raises(FileExistsError, match="already exists"):
        main(argv)
    (tmp_path / "ds2.partial").mkdir()
    with pytest.raises(FileExistsError, match="interrupted"):
        main(["--task", "usb_insertion", "--episodes", "1", "--root", str(tmp_path / "ds2")])


def test_generate_prints_one_progress_line_per_episode(tmp_path: Path, capsys) -> None:
    from lerobot_normals.scripts.generate import main

    argv = ["--episodes=2", f"--root={tmp_path / 'ds'}", "--video=false", "--image_size=32", "--seed=5"]
    assert main(argv) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("generate: episode")]
    assert [line.split(" (")[0] for line in lines] == ["generate: episode 1/2", "generate: episode 2/2"]
    # one episode done: about its time again to go
    assert re.search(r"\(\d+ frames, seed 5\), elapsed [\d.]+ (s|min), about [\d.]+ (s|min) left$", lines[0])
    assert lines[1].endswith("about 0 s left")
