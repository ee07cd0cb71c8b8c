"""`lerobot-normals demo` runs end to end and reports the accuracy it promises."""

from __future__ import annotations

import json

from PIL import Image

from lerobot_normals.scripts.cli import main as cli_main
from lerobot_normals.scripts.demo import DemoConfig, run_demo


def test_demo_writes_picture_and_accuracy(tmp_path):
    results = run_demo(DemoConfig(output_dir=tmp_path, image_size=64, cameras=("front", "top")))
    assert set(results) == {"front", "top"}
    for r in results.values():
        assert r["interior_mean_deg"] < 1.0
        assert r["edge_mean_deg"] < 10.0
        assert r["valid_fraction"] > 0.95
    assert json.loads((tmp_path / "accuracy.json").read_text()) == results
    assert Image.open(tmp_path / "rgb_estimated_exact.png").size == (3 * 64, 2 * 64)


def test_cli_dispatch(tmp_path, capsys):
    assert (
        cli_main(
            ["demo", f"--output_dir={tmp_path}", "--image_size=32", "--cameras=[front]", "--study=false"]
        )
        == 0
    )
    assert "interior mean" in capsys.readouterr().out
    assert cli_main(["--help"]) == 0
    assert cli_main(["no-such-command"]) == 2
