"""``lerobot-normals pretrain`` end to end on tiny datasets: the frames it reads, the encoder it writes
(loaded by the policy with ``encoder_init=path``), resuming a killed run, and refusals."""

from __future__ import annotations

import json

import pytest
import torch

from lerobot_normals.normals import decode_normals
from lerobot_normals.normals.estimators import NormalEstimationSettings
from lerobot_normals.scripts import pretrain as cli
from lerobot_normals.ssl.frames import FrameSet, load_frames, select_frames
from lerobot_normals.ssl.methods import BYOL
from lerobot_normals.ssl.pretrain import CHECKPOINT_FILE, ENCODER_FILE, read_encoder_metadata

TINY = [
    "--steps=4",
    "--batch_size=4",
    "--warmup_steps=1",
    "--log_freq=1",
    "--method_options={hidden_dim: 32, projection_dim: 16}",
]


@pytest.fixture(scope="module")
def data_root(tmp_path_factory, make_dataset):
    """Stored normals, RGB and depth for one camera."""
    root = tmp_path_factory.mktemp("ssl") / "data"
    make_dataset(root, with_depth=True, n_episodes=2, n_frames=6, size=32)
    return root


def _dataset(root):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset("local/visuo_normal_test", root=root)


def test_frames_are_the_stored_or_estimated_normals(data_root):
    ds = _dataset(data_root)
    stored = load_frames(ds, "early")
    assert len(stored) == len(ds) == 12 and stored.image_size == (32, 32)
    item = ds[5]
    batch = stored.batch(torch.tensor([5]))
    assert torch.allclose(batch[0, :3], item["observation.images.wrist"], atol=0.5 / 255)
    assert torch.equal(batch[0, 3:], decode_normals(item["observation.normal"])[0])

    from lerobot_normals.transforms import NormalEstimationTransform

    estimated = load_frames(ds, "normal", estimation=NormalEstimationSettings("depth", fovy_deg=60.0))
    # the estimator only fills missing normals, so with stored ones it must not be used...
    assert torch.equal(estimated.normals, stored.normals)
    # ...and on a dataset without them (or when asked to recompute) it gives what the dataset transform gives
    reference = NormalEstimationTransform(
        ds, estimator="depth", cameras=["wrist"], fovy_deg=60.0, overwrite=True
    )[5]
    from_depth = load_frames(
        _without_normals(ds), "normal", estimation=NormalEstimationSettings("depth", fovy_deg=60.0)
    )
    recomputed = load_frames(
        ds, "normal", estimation=NormalEstimationSettings("depth", fovy_deg=60.0), recompute_normals=True
    )
    assert torch.equal(recomputed.normals, from_depth.normals)
    assert not torch.equal(recomputed.normals, stored.normals)
    assert torch.allclose(from_depth.batch(torch.tensor([5]))[0], reference["observation.normal"], atol=0.01)
    with pytest.raises(ValueError, match="recompute_normals needs an estimator"):
        load_frames(ds, "normal", recompute_normals=True)

    sub = load_frames(ds, "rgb", max_frames=4)
    assert sub.indices.tolist() == [0, 4, 7, 11] and sub.normals is None


class _NoNormals(torch.utils.data.Dataset):
    """The dataset as if it stored no normals (its meta and items without the normal key)."""

    def __init__(self, ds):
        import copy

        self.ds = ds
        self.depth_output_unit = ds.depth_output_unit
        self.meta = copy.copy(ds.meta)
        self.meta.info = copy.deepcopy(ds.meta.info)
        del self.meta.info.features["observation.normal"]

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, i):
        item = dict(self.ds[i])
        item.pop("observation.normal")
        return item


def _without_normals(ds):
    wrapped = _NoNormals(ds)
    assert "observation.normal" not in wrapped.meta.features
    return wrapped


def test_missing_normals_need_an_estimator(data_root):
    with pytest.raises(
        ValueError, match="no 'observation.normal' feature for camera 'wrist'.*lerobot-normals annotate"
    ):
        load_frames(_without_normals(_dataset(data_root)), "normal")
    with pytest.raises(
        ValueError, match="camera 'front': the dataset has no feature 'observation.images.front'"
    ):
        load_frames(_dataset(data_root), "rgb", camera="front")


@pytest.mark.parametrize(
    "modality, fusion, path_field",
    [("early", "early", "rgb_encoder_path"), ("normal", "normal", "normal_encoder_path")],
)
def test_cli_writes_an_encoder_the_policy_loads(tmp_path, data_root, modality, fusion, path_field):
    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
    from lerobot_normals.policies.visuo_normal.encoders import VisuoNormalEncoder

    out = tmp_path / "byol"
    assert (
        cli.main([f"--dataset.root={data_root}", f"--modality={modality}", f"--output_dir={out}", *TINY]) == 0
    )
    encoder = out / ENCODER_FILE
    meta = read_encoder_metadata(encoder)
    assert meta["method"] == "byol" and meta["modality"] == modality
    assert meta["in_channels"] == ("6" if modality == "early" else "3")
    assert not (out / CHECKPOINT_FILE).exists()
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [e["step"] for e in log] == [1, 2, 3, 4] and all(e["loss"] > 0 for e in log)

    from safetensors.torch import load_file

    weights = load_file(str(encoder))
    cfg = VisuoNormalConfig(fusion=fusion, encoder_init="path", **{path_field: str(encoder)})
    loaded = VisuoNormalEncoder(cfg).trunks()[0].state_dict()
    assert set(weights) == set(loaded)
    assert all(torch.equal(weights[k], loaded[k]) for k in weights)
    random_init = BYOL(modality, hidden_dim=32, projection_dim=16).encoder.state_dict()
    assert not torch.equal(weights["conv1.weight"], random_init["conv1.weight"])


def test_cli_prints_step_loss_elapsed_and_time_left_every_log_freq(tmp_path, data_root, capsys):
    args = [
        f"--dataset.root={data_root}",
        "--modality=normal",
        f"--output_dir={tmp_path / 'out'}",
        "--steps=4",
        "--batch_size=4",
        "--warmup_steps=1",
        "--log_freq=2",
        "--method_options={hidden_dim: 32, projection_dim: 16}",
    ]
    assert cli.main(args) == 0
    lines = [
        line for line in capsys.readouterr().out.splitlines() if line.startswith("pretrain byol normal: ")
    ]
    log = [json.loads(line) for line in (tmp_path / "out" / "log.jsonl").read_text().splitlines()]
    assert [line.split(", elapsed")[0] for line in lines] == [
        f"pretrain byol normal: step {e['step']}/4 (loss {e['loss']:.4f})" for e in log
    ]
    assert [e["step"] for e in log] == [2, 4]
    assert "about" in lines[0] and lines[0].endswith(" left") and lines[1].endswith("about 0 s left")


def test_killed_run_resumes_to_the_same_weights(tmp_path, data_root, monkeypatch):
    from safetensors.torch import load_file

    args = [f"--dataset.root={data_root}", "--modality=normal", "--save_freq=2", *TINY]
    assert cli.main([*args, f"--output_dir={tmp_path / 'whole'}"]) == 0

    original = BYOL.after_step

    def killed_at_step_4(self, step, total):
        original(self, step, total)
        if step == 4:  # after step 3 was logged, two steps after the last checkpoint
            raise KeyboardInterrupt

    monkeypatch.setattr(BYOL, "after_step", killed_at_step_4)
    with pytest.raises(KeyboardInterrupt):
        cli.main([*args, f"--output_dir={tmp_path / 'cut'}"])
    monkeypatch.setattr(BYOL, "after_step", original)
    assert (tmp_path / "cut" / CHECKPOINT_FILE).is_file() and not (tmp_path / "cut" / ENCODER_FILE).exists()
    assert cli.main([*args, f"--output_dir={tmp_path / 'cut'}"]) == 2  # no silent restart over it
    assert cli.main([*args, f"--output_dir={tmp_path / 'cut'}", "--resume=true"]) == 0
    whole = load_file(str(tmp_path / "whole" / ENCODER_FILE))
    cut = load_file(str(tmp_path / "cut" / ENCODER_FILE))
    assert all(torch.equal(whole[k], cut[k]) for k in whole)
    steps_and_losses = [
        [
            (e["step"], e["loss"])
            for e in map(json.loads, (tmp_path / run / "log.jsonl").read_text().splitlines())
        ]
        for run in ("whole", "cut")
    ]
    assert steps_and_losses[0] == steps_and_losses[1]  # the steps logged after the checkpoint, once
    assert cli.main([*args, f"--output_dir={tmp_path / 'cut'}", "--resume=true"]) == 2  # finished: refused


def test_cli_refusals(tmp_path, data_root, capsys):
    base = [f"--dataset.root={data_root}", *TINY]
    assert cli.main([*base]) == 2
    assert "--output_dir is required" in capsys.readouterr().err
    assert cli.main([*base, "--modality=depth", f"--output_dir={tmp_path / 'a'}"]) == 2
    assert "--modality=depth: unknown" in capsys.readouterr().err
    assert cli.main([*base, "--method=simclr", f"--output_dir={tmp_path / 'a'}"]) == 2
    assert "registered methods are ['byol', 'dynamo']" in capsys.readouterr().err
    assert cli.main([*base, "--method_options={depth: 3}", f"--output_dir={tmp_path / 'a'}"]) == 2
    assert "not options of 'byol'" in capsys.readouterr().err
    assert cli.main(["--dataset.root=" + str(tmp_path / "nowhere"), f"--output_dir={tmp_path / 'a'}"]) == 2
    assert "no LeRobot dataset there" in capsys.readouterr().err
    assert cli.main([*base, "--batch_size=1", f"--output_dir={tmp_path / 'a'}"]) == 2
    assert "batch_size: expected >= 2" in capsys.readouterr().err
    out = tmp_path / "b"
    assert cli.main([*base, f"--output_dir={out}", "--steps=2"]) == 0
    assert cli.main([*base, f"--output_dir={tmp_path / 'c'}", "--steps=3", "--save_freq=1"]) == 0
    # resuming with other settings than the run was started with is refused
    (tmp_path / "c" / ENCODER_FILE).unlink()
    assert cli.main([*base, f"--output_dir={tmp_path / 'c'}", "--steps=5", "--resume=true"]) == 2
    assert "started with other settings" in capsys.readouterr().err


def test_windows_are_consecutive_frames_of_one_episode():
    indices = torch.tensor([0, 1, 2, 3, 5, 6, 7, 8])
    episodes = torch.tensor([0, 0, 1, 1, 1, 1, 2, 2])
    frames = FrameSet("rgb", torch.zeros(8, 3, 2, 2, dtype=torch.uint8), None, indices, episodes)
    assert frames.window_starts(2).tolist() == [0, 2, 4, 6]  # not 1-2 (episodes), 3-4 (a gap), 5-6 (episodes)
    assert frames.window_starts(3).tolist() == []
    idx = frames.sample(50, 2, torch.Generator().manual_seed(0))
    assert (
        idx.shape == (50, 2)
        and set(idx[:, 0].tolist()) == {0, 2, 4, 6}
        and (idx[:, 1] == idx[:, 0] + 1).all()
    )
    assert frames.batch(idx).shape == (50, 2, 3, 2, 2)
    with pytest.raises(ValueError, match="no 3 consecutive frames of one episode"):
        frames.sample(4, 3)
    # subsampling for windows keeps runs of consecutive frames, spread over the dataset
    picked = select_frames(1000, 128, window=2)
    assert len(picked) == 128 and picked[0] == 0 and picked[-1] == 999
    assert ((picked[1:] - picked[:-1]) == 1).float().mean() > 0.9
    assert select_frames(1000, 100).diff().min() > 1  # single frames: evenly spread


def test_dynamo_cli_on_episode_windows(tmp_path, data_root):
    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
    from lerobot_normals.policies.visuo_normal.encoders import VisuoNormalEncoder

    out = tmp_path / "dynamo"
    options = (
        "--method_options={window: 3, dim: 24, n_layers: 1, n_heads: 2, latent_action_dim: 8, "
        "input_normalization: paper}"
    )
    assert (
        cli.main(
            [
                f"--dataset.root={data_root}",
                "--method=dynamo",
                "--modality=rgb",
                f"--output_dir={out}",
                "--steps=3",
                "--batch_size=4",
                "--log_freq=1",
                options,
            ]
        )
        == 0
    )
    meta = read_encoder_metadata(out / ENCODER_FILE)
    assert meta["method"] == "dynamo" and meta["modality"] == "rgb" and meta["recipe"] == "2"
    recorded = json.loads((out / "pretrain_config.json").read_text())
    assert recorded["method_options"]["window"] == 3 and recorded["recipe"] == 2
    assert meta["input_normalization"] == "paper"
    path = str(out / ENCODER_FILE)
    cfg = VisuoNormalConfig(
        fusion="rgb", encoder_init="path", rgb_encoder_path=path, input_normalization="paper"
    )
    VisuoNormalEncoder(cfg)  # loads
    with pytest.raises(ValueError, match=r"set --policy.input_normalization=paper"):  # the policy must match
        VisuoNormalEncoder(VisuoNormalConfig(fusion="rgb", encoder_init="path", rgb_encoder_path=path))


@pytest.fixture(scope="module")
def rgb_only_root(tmp_path_factory, make_dataset):
    """One RGB camera ``high``, no depth, no stored normals: normals can only come from an RGB estimator."""
    root = tmp_path_factory.mktemp("ssl_rgb") / "data"
    make_dataset(root, camera="high", with_normals=False, n_episodes=2, n_frames=6, size=32)
    return root


def test_learned_estimator_gives_the_normals_of_an_rgb_only_dataset(rgb_only_root, tiny_marigold_options):
    from lerobot_normals.normals import encode_normals, make_estimator

    ds = _dataset(rgb_only_root)
    frames = load_frames(ds, "early", estimation=NormalEstimationSettings("marigold", tiny_marigold_options))
    assert len(frames) == 12 and frames.image_size == (32, 32)
    # one estimator call over every frame (the loader's batch holds them all), as load_frames makes it
    rgb = torch.stack([ds[i]["observation.images.high"] for i in range(len(ds))])
    expected, valid = make_estimator("marigold", **tiny_marigold_options)(rgb)
    assert valid.all()
    assert torch.equal(frames.normals, encode_normals(expected))
    with pytest.raises(
        ValueError,
        match=r"no feature \['observation.images.high_depth'\] needed by the 'depth' "
        r"estimator for camera 'high'",
    ):
        load_frames(ds, "normal", estimation=NormalEstimationSettings("depth"))


def test_cli_pretrains_on_learned_normals_and_offline_is_one_clear_error(
    tmp_path, rgb_only_root, capsys, monkeypatch, tiny_marigold_options
):
    base = [f"--dataset.root={rgb_only_root}", "--modality=normal", *TINY]
    out = tmp_path / "marigold"
    assert (
        cli.main(
            [
                *base,
                "--normal_estimator=marigold",
                f"--normal_estimator_options={json.dumps(tiny_marigold_options)}",
                f"--output_dir={out}",
            ]
        )
        == 0
    )
    assert read_encoder_metadata(out / ENCODER_FILE)["modality"] == "normal"
    capsys.readouterr()

    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))  # an empty torch.hub cache
    offline = tmp_path / "dsine"
    assert (
        cli.main(
            [
                *base,
                "--normal_estimator=dsine",
                "--normal_estimator_options={device: cpu}",
                f"--output_dir={offline}",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.startswith(
        "lerobot-normals pretrain: error: could not load DSINE from torch.hub repo 'hugoycj/DSINE-hub'"
    )
    assert "torch.hub.load('hugoycj/DSINE-hub', 'DSINE', trust_repo=True)" in err and "Traceback" not in err
    assert not offline.exists()


def test_learned_estimator_reads_the_chosen_camera_s_rgb(tmp_path, make_dataset, tiny_marigold_options):
    """``high`` (32 px, RGB-D) and ``wrist`` (48 px, RGB only): normals from the chosen camera's RGB."""
    from lerobot_normals.normals import encode_normals, make_estimator

    root = tmp_path / "multi"
    make_dataset(
        root,
        camera="high",
        size=32,
        with_depth=True,
        with_normals=False,
        extra_cameras={"wrist": 48},
        n_episodes=1,
        n_frames=4,
    )
    ds = _dataset(root)
    options = {"estimation": NormalEstimationSettings("marigold", tiny_marigold_options)}
    with pytest.raises(ValueError, match=r"the dataset has 2 RGB cameras \['high', 'wrist'\]; choose one"):
        load_frames(ds, "normal", **options)
    est = make_estimator("marigold", **tiny_marigold_options)
    for cam, size in (("high", 32), ("wrist", 48)):
        frames = load_frames(ds, "normal", camera=cam, **options)
        assert frames.image_size == (size, size)
        rgb = torch.stack([ds[i][f"observation.images.{cam}"] for i in range(len(ds))])
        assert torch.equal(frames.normals, encode_normals(est(rgb)[0])), cam


def test_a_run_of_an_older_recipe_is_not_resumed_as_this_one(tmp_path):
    from dataclasses import asdict

    from lerobot_normals.ssl.methods import DynaMo
    from lerobot_normals.ssl.pretrain import CONFIG_FILE, PretrainSettings, _prepare

    settings = PretrainSettings(method="dynamo", modality="rgb")
    assert settings.recipe == DynaMo.recipe == 2  # filled in from the method
    # a run killed before recipes were recorded: its settings lack the field (it was recipe 1)
    out = tmp_path / "old"
    out.mkdir()
    old = {k: v for k, v in asdict(settings).items() if k != "recipe"}
    (out / CONFIG_FILE).write_text(json.dumps(old))
    with pytest.raises(ValueError, match=r"--resume=true: .* was started with other settings"):
        _prepare(out, settings, resume=True)
    (out / CONFIG_FILE).write_text(json.dumps({**old, "recipe": 1}))  # or recorded as recipe 1
    with pytest.raises(ValueError, match=r"--resume=true: .* was started with other settings"):
        _prepare(out, settings, resume=True)
    (out / CONFIG_FILE).write_text(json.dumps(asdict(settings)))  # the same recipe resumes (no checkpoint)
    assert _prepare(out, settings, resume=True) is None
    with pytest.raises(ValueError, match=r"recipe: 'dynamo' is recipe 2 in this code, not 1"):
        PretrainSettings(method="dynamo", modality="rgb", recipe=1)
