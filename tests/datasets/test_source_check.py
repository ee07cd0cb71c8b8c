"""Every derived-dataset writer refuses a source with a missing or damaged data or video file
(``derived.check_source_files``): ``augment`` and ``downsample`` here, ``annotate`` in
tests/scripts/test_annotate_ray.py (which runs without Ray). Through the console script's own entry
point: exit 2, one message naming the file, no traceback, and nothing written (no ``output_root``, no
``.partial`` work folder).

One tiny source serves every case: an xarm-named 30 Hz dataset (what ``downsample`` takes) with an RGB
video camera (what ``augment`` rewrites) and the data in one parquet file.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from lerobot_normals.datasets.derived import check_source_files, source_metadata
from lerobot_normals.robots.xarm.config_xarm import ACTION_KEYS, STATE_KEYS
from lerobot_normals.scripts import cli

CAMERA = "observation.images.wrist"


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from lerobot.datasets import LeRobotDataset

    root = tmp_path_factory.mktemp("src") / "xarm30"
    features = {
        CAMERA: {"dtype": "video", "shape": (48, 64, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (7,), "names": list(STATE_KEYS)},
        "action": {"dtype": "float32", "shape": (7,), "names": list(ACTION_KEYS)},
    }
    ds = LeRobotDataset.create("local/xarm30", fps=30, root=root, features=features, use_videos=True)
    rng = np.random.default_rng(0)
    for _ in range(2):
        for _ in range(10):
            ds.add_frame(
                {
                    CAMERA: rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
                    "observation.state": rng.normal(size=7).astype(np.float32),
                    "action": (rng.normal(size=7) * 1e-3).astype(np.float32),
                    "task": "insert",
                }
            )
        ds.save_episode()
    ds.finalize()
    assert len(list((root / "data").rglob("*.parquet"))) == 1
    assert len(list((root / "videos").rglob("*.mp4"))) == 1
    return root


def test_an_intact_source_passes(source: Path) -> None:
    assert check_source_files(source_metadata(source), source) is None


DAMAGES = {
    # damage: (the folder of the damaged file, what it does to it, what the error says)
    "missing video": ("videos", lambda p: p.unlink(), "is missing"),
    "corrupt video": ("videos", lambda p: p.write_bytes(b"\x00not an mp4" * 100), "cannot be decoded"),
    "missing data": ("data", lambda p: p.unlink(), "is missing"),
    "truncated data": (
        "data",
        lambda p: p.write_bytes(p.read_bytes()[:-64]),
        "is not a readable parquet file",
    ),
}
COMMANDS = {
    "augment": ["augment", "--root=SRC", "--output_root=OUT", "--camera=wrist"],
    "downsample": ["downsample", "--root=SRC", "--output_root=OUT", "--fps=6"],
}


@pytest.mark.parametrize("damage", sorted(DAMAGES))
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_missing_or_damaged_file_is_named_and_nothing_is_written(
    source: Path, tmp_path: Path, capsys, command: str, damage: str
) -> None:
    folder, spoil, what = DAMAGES[damage]
    src = tmp_path / "src"
    shutil.copytree(source, src)
    (victim,) = (p for p in (src / folder).rglob("*") if p.is_file())
    spoil(victim)
    out = tmp_path / "out"
    argv = [a.replace("SRC", str(src)).replace("OUT", str(out)) for a in COMMANDS[command]]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"lerobot-normals {command}: error: the source dataset is " in err, err
    assert f"{victim} " in err and what in err, err
    if folder == "videos":
        assert f"({CAMERA}, episode 0)" in err, err
    else:
        assert "(episode 0's data)" in err, err
    assert "Traceback" not in err
    assert not out.exists() and not (tmp_path / "out.partial").exists()
