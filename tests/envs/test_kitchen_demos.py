"""Kitchen demonstrations (lerobot_normals/envs/franka_kitchen/demos.py, ``generate --env=franka_kitchen``).

Contract checked: phase 1 keeps only episodes that complete their 4 tasks and labels them with the
clean expert action (the executed one is what the sim ran); a recorded state re-renders the live env's
frame bit-identically; the dataset's keys, shapes, state and camera are the env's; re-rendering at
another size runs no physics; ``.partial`` and the states file make a crash recoverable; bad input
exits 2 with one message; ``--source`` converts DynaMo's layout; a killed render resumes from its
finished parts and ends with the dataset an uninterrupted render writes. Episodes are cut short (a few steps)
where the test is about the plumbing, and images are 32-64 px, to keep the module fast; one real
4-task episode (physics only) runs in full.
"""

from __future__ import annotations

import numpy as np
import pytest

import lerobot_normals.envs.configs  # noqa: F401  (registers franka_kitchen)
from lerobot_normals.envs.franka_kitchen import demos
from lerobot_normals.envs.franka_kitchen.expert import EXPERT_TASKS
from lerobot_normals.envs.franka_kitchen.gym_env import FrankaKitchenEnv, KitchenCamera, make_kitchen
from lerobot_normals.scripts import cli


@pytest.fixture(scope="module")
def kitchen():
    k = make_kitchen()
    yield k
    k.close()


def test_orders_are_seeded_4_task_orders_of_the_expert_tasks() -> None:
    orders = [tuple(demos.sample_order(s)) for s in range(40)]
    assert orders[3] == tuple(demos.sample_order(3))
    assert all(len(set(o)) == 4 and set(o) <= set(EXPERT_TASKS) for o in orders)
    assert len(EXPERT_TASKS) == 7 and "hinge cabinet" in EXPERT_TASKS  # all 7 since the expert's sixth pass
    assert len(set(orders)) > 30  # varied, not one chain


def test_labels_are_the_clean_actions_and_the_sim_ran_the_noisy_ones(kitchen) -> None:
    import mujoco

    ep, ok = demos.rollout(kitchen, demos.sample_order(0), 0, noise_std=0.1, max_steps=12)
    assert not ok and len(ep) == 12
    assert ep.physics.shape == (12, mujoco.mj_stateSize(kitchen.model, mujoco.mjtState.mjSTATE_INTEGRATION))
    noise = ep.executed - ep.action
    assert np.all(noise[:, 7:] == 0) and 0.05 < noise[:, :7].std() < 0.15  # arm only, ~N(0, 0.1)
    clean, _ = demos.rollout(kitchen, demos.sample_order(0), 0, noise_std=0.0, max_steps=12)
    np.testing.assert_array_equal(clean.executed, clean.action)
    np.testing.assert_array_equal(clean.action[0], ep.action[0])  # same start, same expert: same label
    # restoring frame t's state and running the executed action reproduces frame t+1; the label does not
    m, d = kitchen.model, kitchen.data
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    for t in (3, 7):  # the env builds its position target from the observed qpos: restore that too
        mujoco.mj_setState(m, d, ep.physics[t], spec)
        kitchen.robot_env._last_robot_qpos = ep.state[t].copy()
        kitchen.step(ep.executed[t])
        np.testing.assert_array_equal(d.qpos, ep.qpos[t + 1])
        mujoco.mj_setState(m, d, ep.physics[t], spec)
        kitchen.robot_env._last_robot_qpos = ep.state[t].copy()
        kitchen.step(ep.action[t])
        assert np.abs(d.qpos[:7] - ep.qpos[t + 1][:7]).max() > 1e-4


def test_phase_one_keeps_only_the_episodes_that_do_all_four(monkeypatch) -> None:
    real = demos.rollout
    calls: list[int] = []

    def every_other_fails(kitchen, order, seed, **kw):
        calls.append(seed)
        ep, _ = real(kitchen, order, seed, noise_std=kw["noise_std"], max_steps=3)
        return ep, seed % 2 == 0

    monkeypatch.setattr(demos, "rollout", every_other_fails)
    lines: list[str] = []
    states = demos.record_states(2, seed=10, max_failures=5, progress=lines.append)
    assert [e.seed for e in states.episodes] == [10, 12] and states.failures == 1 and calls == [10, 11, 12]
    assert [ln.split(" (")[0] for ln in lines if "physics episode" in ln] == [
        "generate: physics episode 1/2",
        "generate: physics episode 2/2",
    ]
    monkeypatch.setattr(demos, "rollout", lambda k, o, s, **kw: (real(k, o, s, max_steps=2)[0], False))
    with pytest.raises(RuntimeError, match="failed 3 times .*--max_failures=2"):
        demos.record_states(1, max_failures=2)


def test_a_real_expert_episode_completes_its_four_tasks(kitchen) -> None:
    """Physics only, in full: the chain the research note found reliable (3-5 s here)."""
    order = ["kettle", "bottom burner", "top burner", "slide cabinet"]
    ep, ok = demos.rollout(kitchen, order, 1, noise_std=0.1)
    assert ok and set(order) <= set(ep.completed) and len(ep) < 280
    assert not np.array_equal(ep.executed, ep.action)


def test_a_recorded_state_renders_the_live_frame_bit_identically(kitchen) -> None:
    ep, _ = demos.rollout(kitchen, demos.sample_order(2), 2, noise_std=0.1, max_steps=6)
    env = FrankaKitchenEnv(image_size=48)
    view = KitchenCamera(make_kitchen().model, 48)  # a fresh model and renderer: only qpos travels
    try:
        obs, _ = env.reset(seed=2)
        for t in range(len(ep)):
            np.testing.assert_array_equal(env.data.qpos, ep.qpos[t])
            np.testing.assert_array_equal(obs["agent_pos"], ep.state[t].astype(np.float32))  # as at eval
            again = view.observation(ep.qpos[t])
            np.testing.assert_array_equal(obs["pixels"]["front"], again["front"])
            np.testing.assert_array_equal(obs["front_depth"], again["front_depth"])
            np.testing.assert_array_equal(obs["normal"], again["normal"])
            obs, *_ = env.step(ep.executed[t])
        assert obs["pixels"]["front"].std() > 10  # a real image, not a blank
    finally:
        env.close()
        view.close()


def _short_episodes(monkeypatch, steps: int = 4) -> None:
    """Phase 1 on the real expert and physics, cut to ``steps`` frames and counted as complete."""
    real = demos.rollout

    def short(kitchen, order, seed, **kw):
        ep, _ = real(kitchen, order, seed, noise_std=kw["noise_std"], max_steps=steps)
        return ep, True

    monkeypatch.setattr(demos, "rollout", short)


def _load(root):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset("local/test", root=root, depth_output_unit="m")


def test_generate_writes_the_env_features_and_rerenders_from_states(
    tmp_path, monkeypatch, capsys, kitchen
) -> None:
    from lerobot.envs.utils import env_to_policy_features

    from lerobot_normals.envs.configs import FrankaKitchenEnvConfig
    from lerobot_normals.normals.cameras import Camera

    _short_episodes(monkeypatch)
    root = tmp_path / "kit"
    base = ["generate", "--env=franka_kitchen", "--video=false", "--seed=3"]
    assert cli.main([*base, "--episodes=2", "--image_size=64", f"--root={root}"]) == 0
    out = capsys.readouterr().out
    assert [ln.split(" (")[0] for ln in out.splitlines() if ln.startswith("generate: render")] == [
        "generate: render episode 1/2",
        "generate: render episode 2/2",
    ]
    states_file = tmp_path / "kit.states.npz"
    assert states_file.is_file() and not (tmp_path / "kit.partial").exists()
    ds = _load(root)
    assert ds.meta.fps == 12 and ds.num_episodes == 2 and ds.meta.total_frames == 8
    # the keys and shapes a policy gets from --env.type=franka_kitchen at eval
    env_feats = env_to_policy_features(FrankaKitchenEnvConfig(image_size=64))
    for key, feat in env_feats.items():
        assert key in ds.meta.features, key
        item_shape = tuple(ds[0][key].shape)
        assert item_shape == tuple(feat.shape), (key, item_shape, feat.shape)
    feats = ds.meta.features
    assert feats["observation.images.front_depth"]["info"]["is_depth_map"] is True
    cam = Camera.from_feature(feats["observation.images.front"], "observation.images.front")
    assert cam == Camera.from_feature(feats["observation.normal"], "observation.normal")
    view = KitchenCamera(kitchen.model, 64)
    try:
        assert cam.model == "pinhole" and np.allclose(cam.intrinsics, view.intrinsics)
        states = demos.load_states(states_file)
        first = view.observation(states.episodes[0].qpos[0])
    finally:
        view.close()
    item = ds[0]
    np.testing.assert_array_equal(
        item["observation.state"].numpy(), states.episodes[0].state[0].astype(np.float32)
    )
    np.testing.assert_array_equal(item["action"].numpy(), states.episodes[0].action[0])
    np.testing.assert_array_equal(
        item["observation.images.front_depth"][0].numpy(), first["front_depth"][..., 0]
    )
    rgb = (item["observation.images.front"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(rgb, first["front"])  # PNG: lossless
    assert item["task"].startswith("complete as many of: microwave")

    # another size from the same states: no physics at all
    monkeypatch.setattr(demos, "rollout", lambda *a, **k: pytest.fail("phase 1 ran"))
    small = tmp_path / "kit32"
    assert (
        cli.main([*base, "--image_size=32", f"--root={small}", f"--kitchen.states_from={states_file}"]) == 0
    )
    ds32 = _load(small)
    assert tuple(ds32[0]["observation.images.front"].shape) == (3, 32, 32)
    np.testing.assert_array_equal(ds32[5]["action"].numpy(), ds[5]["action"].numpy())
    assert not (tmp_path / "kit32.states.npz").exists()  # it rendered from the given file


def test_a_killed_render_keeps_its_parts_and_the_same_command_finishes_it(
    tmp_path, monkeypatch, capsys
) -> None:
    from lerobot_normals.datasets.digest import dataset_digest

    _short_episodes(monkeypatch, steps=2)
    monkeypatch.setattr(demos, "PART_EPISODES", 1)  # one part per episode: 3 parts
    real_observation = KitchenCamera.observation
    rendered = []

    def observation(self, qpos):
        rendered.append(1)
        if crash_at is not None and len(rendered) == crash_at:
            raise OSError("disk on fire")
        return real_observation(self, qpos)

    monkeypatch.setattr(KitchenCamera, "observation", observation)
    root = tmp_path / "kit"
    argv = ["generate", "--env=franka_kitchen", "--episodes=3", "--video=false", "--image_size=32"]
    crash_at = 5  # the first frame of the third episode: parts 0 and 1 are finished
    with pytest.raises(OSError, match="disk on fire"):
        cli.main([*argv, f"--root={root}"])
    partial, states_file = tmp_path / "kit.partial", tmp_path / "kit.states.npz"
    assert not root.exists() and states_file.is_file()
    assert sorted(p.name for p in (partial / "parts").iterdir()) == [
        ".part_0002.tmp",
        "part_0000",
        "part_0001",
    ]
    # the same command would rerun the physics over the states: refused; rendering from them resumes
    assert cli.main([*argv, f"--root={root}"]) == 2
    assert "--kitchen.states_from" in capsys.readouterr().err
    crash_at, rendered[:] = None, []
    assert cli.main([*argv, f"--root={root}", f"--kitchen.states_from={states_file}"]) == 0
    assert len(rendered) == 2  # only the third episode's 2 frames were rendered again
    assert "resuming" in capsys.readouterr().out and root.is_dir() and not partial.exists()
    # the resumed dataset is the one an uninterrupted render of the same states writes
    monkeypatch.setattr(demos, "PART_EPISODES", 20)  # one part, renamed as it is: no join
    whole = tmp_path / "whole"
    assert cli.main([*argv, f"--root={whole}", f"--kitchen.states_from={states_file}"]) == 0
    assert dataset_digest(root) == dataset_digest(whole) and _load(root).num_episodes == 3
    assert cli.main([*argv, f"--root={root}", f"--kitchen.states_from={states_file}"]) == 2  # root exists


def test_a_leftover_render_of_other_settings_is_refused_unless_overwritten(
    tmp_path, monkeypatch, capsys
) -> None:
    _short_episodes(monkeypatch, steps=2)
    monkeypatch.setattr(demos, "PART_EPISODES", 1)
    real_observation = KitchenCamera.observation
    calls = []

    def observation(self, qpos):
        calls.append(1)
        if len(calls) == 3:
            raise OSError("killed")
        return real_observation(self, qpos)

    monkeypatch.setattr(KitchenCamera, "observation", observation)
    root = tmp_path / "kit"
    argv = ["generate", "--env=franka_kitchen", "--episodes=2", "--video=false", f"--root={root}"]
    with pytest.raises(OSError, match="killed"):
        cli.main([*argv, "--image_size=32"])
    monkeypatch.setattr(KitchenCamera, "observation", real_observation)
    states = f"--kitchen.states_from={tmp_path / 'kit.states.npz'}"
    assert cli.main([*argv, "--image_size=48", states]) == 2  # another size: not that run's parts
    err = capsys.readouterr().err
    assert "image_size" in err and "--overwrite_partial=true" in err and "Traceback" not in err
    assert cli.main([*argv, "--image_size=48", states, "--overwrite_partial=true"]) == 0
    assert tuple(_load(root)[0]["observation.images.front"].shape) == (3, 48, 48)


def _dynamo_dir(path, kitchen, lengths=(3, 5), horizon=6):
    """A tiny directory in DynaMo's sim_kitchen layout: T x N x 60 observations (qpos first)."""
    kitchen.reset(seed=0)
    qpos0 = kitchen.data.qpos.copy()
    rng = np.random.default_rng(0)
    n = len(lengths)
    obs = np.zeros((horizon, n, 60), dtype=np.float32)
    mask = np.zeros((horizon, n), dtype=np.float32)
    for i, length in enumerate(lengths):
        for t in range(length):
            q = qpos0.copy()
            q[:7] += 0.05 * t * (i + 1)  # the arm moves: each frame differs
            obs[t, i, :30] = q
        mask[:length, i] = 1
    actions = rng.uniform(-1, 1, (horizon, n, 9)).astype(np.float32)
    path.mkdir()
    np.save(path / "observations_seq.npy", obs)
    np.save(path / "actions_seq.npy", actions)
    np.save(path / "existence_mask.npy", mask)
    return obs, actions


def test_source_converts_dynamo_demos_through_the_same_renderer(tmp_path, kitchen) -> None:
    src = tmp_path / "sim_kitchen"
    obs, actions = _dynamo_dir(src, kitchen)
    before = {p.name: p.read_bytes() for p in src.iterdir()}
    root = tmp_path / "relay"
    argv = ["generate", "--env=franka_kitchen", f"--source={src}", "--video=false", "--image_size=32"]
    assert cli.main([*argv, f"--root={root}"]) == 0
    assert {p.name: p.read_bytes() for p in src.iterdir()} == before  # the source is never modified
    ds = _load(root)
    assert ds.num_episodes == 2 and ds.meta.total_frames == 8
    last = ds[7]  # episode 1, frame 4
    np.testing.assert_array_equal(last["observation.state"].numpy(), obs[4, 1, :9])
    np.testing.assert_array_equal(last["action"].numpy(), actions[4, 1])
    view = KitchenCamera(kitchen.model, 32)
    try:
        ref = view.observation(obs[4, 1, :30].astype(np.float64))
    finally:
        view.close()
    np.testing.assert_array_equal(
        last["observation.images.front_depth"][0].numpy(), ref["front_depth"][..., 0]
    )
    assert not np.array_equal(ds[3]["observation.images.front"], ds[4]["observation.images.front"])
    # --episodes takes the first N
    assert cli.main([*argv, f"--root={tmp_path / 'one'}", "--episodes=1"]) == 0
    assert _load(tmp_path / "one").num_episodes == 1


def test_the_failure_budget_grows_with_the_episodes_unless_given() -> None:
    """At the held-out 93/100 the study's 566 demos expect ~40 failed attempts: a fixed 20 would stop it."""
    from lerobot_normals.scripts.generate import GenerateConfig

    cfg = GenerateConfig(env="franka_kitchen")
    assert [cfg.failures_allowed(n) for n in (1, 50, 100, 101, 566)] == [20, 20, 20, 20, 113]
    assert GenerateConfig(env="franka_kitchen", max_failures=3).failures_allowed(566) == 3


def test_a_source_missing_a_file_names_it(tmp_path, capsys, kitchen) -> None:
    src = tmp_path / "sim_kitchen"
    _dynamo_dir(src, kitchen)
    (src / "actions_seq.npy").unlink()
    argv = ["generate", "--env=franka_kitchen", f"--source={src}", f"--root={tmp_path / 'out'}"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "missing actions_seq.npy (expected float array T x N x 9" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.partial").exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--env=mujoco"], "--env=mujoco: unknown env; valid envs are ['xarm_insertion', 'franka_kitchen']"),
        (["--env=franka_kitchen", "--task=usb_insertion"], "--task applies to --env=xarm_insertion only"),
        (["--env=franka_kitchen", "--kitchen.noise_std=2"], "--kitchen.noise_std must be in [0, 1]"),
        (["--env=franka_kitchen", "--kitchen.max_steps=0"], "--kitchen.max_steps must be in"),
        (
            ["--env=franka_kitchen", "--kitchen.tasks=[kettle,microwave,light switch,dishwasher]"],
            "(unknown: ['dishwasher'])",
        ),
        (["--env=franka_kitchen", "--kitchen.robot_mesh_cell_mm=0"], "--kitchen.robot_mesh_cell_mm must be"),
        (["--env=franka_kitchen", "--image_size=8"], "--image_size: image_size must be in [16, 1024]"),
        (["--env=franka_kitchen", "--source=MISSING"], "no such directory (expected DynaMo's sim_kitchen"),
        (["--env=franka_kitchen", "--kitchen.states_from=MISSING"], "no such file"),
        (["--source=MISSING"], "--source applies to --env=franka_kitchen only"),
        (["--kitchen.noise_std=0.2"], "--kitchen.* options apply to --env=franka_kitchen only"),
        (["--env=franka_kitchen", "--max_failures=-1"], "--max_failures must be >= 0, got -1"),
    ],
)
def test_bad_input_exits_2_naming_the_flag(flags, message, tmp_path, capsys) -> None:
    flags = [f.replace("MISSING", str(tmp_path / "missing")) for f in flags]
    assert cli.main(["generate", *flags, f"--root={tmp_path / 'out'}"]) == 2
    err = capsys.readouterr().err
    assert "lerobot-normals generate: error:" in err and message in err, err
    assert "Traceback" not in err and not (tmp_path / "out").exists()
