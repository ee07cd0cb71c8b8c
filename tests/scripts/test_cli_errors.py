"""Every ``lerobot-normals`` subcommand: bad input exits 2 with one message naming the flag, no traceback.

In process through ``cli.main``, which is the console script's entry point itself.
"""

from __future__ import annotations

import logging

import pytest

from lerobot_normals.scripts import cli


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["generate", "--task=peg", "--root=OUT"], "unknown task 'peg'; valid tasks are"),
        (["generate", "--episodes=0", "--root=OUT"], "episodes must be >= 1, got 0"),
        (["generate", "--appearance=dark", "--root=OUT"], "unknown appearance 'dark'"),
        # the scene's checks are the env config's own (SceneOptions), so generate refuses these up front too
        (["generate", "--image_size=8", "--root=OUT"], "image_size must be in [32, 512], got 8"),
        (["generate", "--render_profile=ultra", "--root=OUT"], "unknown render_profile 'ultra'"),
        (
            ["generate", "--noise_scale=-1", "--root=OUT"],
            "--noise_scale must be >= 0 (0: the clean expert), got -1.0",
        ),
        (["generate", "--seed=-1", "--root=OUT"], "--seed must be >= 0"),
        (["generate", "--hold_frames=-1", "--root=OUT"], "--hold_frames must be >= 0"),
        (["study", "--preset=huge"], "unknown preset 'huge'; valid presets are"),
        (["study", "--preset=quick", "--eval.n_episodes=0"], "--eval.n_episodes=0: must be an integer >= 1"),
        (["study", "--preset=quick", "--device=tpu9"], "--device='tpu9'"),
        (["augment", "--root=MISSING", "--output_root=OUT"], "is not a LeRobotDataset folder"),
        (["downsample", "--root=MISSING", "--output_root=OUT"], "is not a LeRobotDataset folder"),
        (["downsample", "--root", "MISSING", "--out-root", "OUT"], "--out-root is now --output_root"),
        (
            ["downsample", "--root=MISSING", "--output_root=OUT", "--actions=sum"],
            "--actions='sum': expected one of",
        ),
        (
            ["downsample", "--root=MISSING", "--output_root=OUT", "--fps=0"],
            "--fps=0: expected a whole number",
        ),
        (
            ["annotate", "--root=MISSING", "--output_root=OUT", "--camera_model=fish"],
            "unknown camera model 'fish'",
        ),
        (
            ["pretrain", "--dataset.root=MISSING", "--output_dir=OUT", "--method=simclr"],
            "--method=simclr: unknown",
        ),
    ],
)
def test_bad_input_exits_2_with_one_message(argv, message, tmp_path, capsys) -> None:
    argv = [
        a.replace("MISSING", str(tmp_path / "missing")).replace("OUT", str(tmp_path / "out")) for a in argv
    ]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"lerobot-normals {argv[0]}: error:" in err and message in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_bugs_are_not_hidden(monkeypatch) -> None:
    """Only input errors become exit 2: anything else keeps its traceback."""
    import lerobot_normals.scripts.generate as generate

    def broken(argv=None):
        raise KeyError("a bug")

    monkeypatch.setattr(generate, "main", broken)
    with pytest.raises(KeyError, match="a bug"):
        cli.main(["generate"])


def test_policy_config_errors_are_logged_for_lerobot_train(caplog) -> None:
    """draccus (inside lerobot-train) replaces our ValueError by a generic line; the log keeps ours."""
    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

    with caplog.at_level(logging.ERROR), pytest.raises(ValueError, match="fusion: expected one of"):
        VisuoNormalConfig(fusion="rgbd")
    assert (
        "--policy.type=visuo_normal: fusion: expected one of ('rgb', 'normal', 'early', 'late', 'none'), got 'rgbd'"
        in caplog.text
    )
