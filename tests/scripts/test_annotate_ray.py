"""``lerobot-normals annotate --executor=ray`` on a local Ray cluster (2 CPUs, no GPU).

What is checked: the output is byte-identical to ``--executor=local``, with whole-file blocks and with
``--block_frames`` slices of one file (and then to the whole-file output); a worker SIGKILLed mid-block is
restarted by Ray and the output is still identical; a driver killed mid-run is resumed (only the
unfinished blocks are redone) to the same bytes; a damaged source names the file and leaves nothing
that looks complete; without Ray, asking for it is one clear error (exit 2, no traceback).

The Ray tests share one module-scoped local cluster and are slow-marked: starting a cluster and its
actors (each imports torch and LeRobot) took 40 s and a run of 8 frames 2 min on the loaded 2-core VM
(2026-12-17). They skip where the ``[ray]`` extra is not installed (``[dev]`` does not pull it).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lerobot_normals.datasets.annotate_ray import KILL_WORKER_ENV, BlockError
from lerobot_normals.datasets.derived import PROGRESS_DIR, UNIT_DELAY_ENV
from lerobot_normals.scripts import annotate as annotate_mod
from tests.scripts.annotate_data import args, build_dataset, render_views, tree_hashes
from tests.subprocesses import sigkill_when

HAS_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAS_RAY, reason="needs the [ray] extra: pip install -e '.[ray]'")
RAY_ARGS = ("--executor=ray", "--num_workers=2")
# Past the suite's 600 s: on the loaded 2-core VM (load average 7-10, 2026-12-17) the first test's fixtures,
# the cluster and a pool of two actors (each importing torch and LeRobot) took more than that.
RAY_TIMEOUT_S = 1800


@pytest.fixture(scope="module")
def views() -> list:
    return render_views(8)


@pytest.fixture(scope="module")
def source(tmp_path_factory, views) -> Path:
    """4 episodes, one data file each: 4 blocks."""
    src = build_dataset(tmp_path_factory.mktemp("src") / "ds", views, episodes=4, one_file_per_episode=True)
    assert len(list((src / "data").glob("*/*.parquet"))) == 4
    return src


@pytest.fixture(scope="module")
def local_output(source: Path, tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("local") / "out"
    assert annotate_mod.main(args(source, out)) == 0
    return tree_hashes(out)


@pytest.fixture(scope="module")
def ray_cluster():
    import ray

    kwargs = {"num_cpus": 2, "include_dashboard": False, "log_to_driver": False, "logging_level": "warning"}
    try:
        ray.init(**kwargs)
    except Exception:  # noqa: BLE001  Ray gives its raylet 30 s to register: an overloaded machine misses it
        ray.shutdown()
        ray.init(**kwargs)
    yield ray
    ray.shutdown()


# ---- without a cluster ------------------------------------------------------------------------------


def test_ray_executor_without_ray_is_one_clear_error(
    source: Path, tmp_path: Path, monkeypatch, capsys
) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name.split(".")[0] == "ray" else real(name, *a)
    )
    out = tmp_path / "out"
    assert annotate_mod.main(args(source, out, *RAY_ARGS)) == 2
    err = capsys.readouterr().err
    assert err.startswith(
        "lerobot-normals annotate: error: --executor=ray needs Ray Data, which is not installed"
    )
    assert "pip install 'lerobot_policy_normals[ray]'" in err and "--executor=local" in err
    assert "Traceback" not in err
    assert not out.exists() and not (tmp_path / "out.partial").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--executor=spark"], r"--executor must be one of \['local', 'ray'\], got 'spark'"),
        (["--executor=ray", "--num_workers=0"], r"--num_workers must be an integer >= 1"),
        (["--executor=ray", "--gpus_per_worker=-1"], r"--gpus_per_worker must be >= 0"),
    ],
)
def test_bad_executor_flags_exit_2(source: Path, tmp_path: Path, capsys, extra, message) -> None:
    import re

    assert annotate_mod.main(args(source, tmp_path / "out", *extra)) == 2
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def video_source(tmp_path_factory, views) -> Path:
    return build_dataset(tmp_path_factory.mktemp("vsrc") / "ds", views[:4], episodes=2, rgb_video=True)


@pytest.mark.parametrize("damage", ["missing", "corrupt"])
def test_missing_or_corrupt_video_file_is_named_before_any_work(
    video_source: Path, tmp_path: Path, capsys, damage: str
) -> None:
    """Checked in the plan, so for every executor: the file is named and nothing at all is written."""
    src = tmp_path / "src"
    shutil.copytree(video_source, src)
    video = sorted((src / "videos").rglob("*.mp4"))[-1]
    if damage == "missing":
        video.unlink()
    else:
        video.write_bytes(b"\x00not an mp4" * 100)
    out = tmp_path / "out"
    assert annotate_mod.main(args(src, out)) == 2
    err = capsys.readouterr().err
    what = "is missing" if damage == "missing" else "cannot be decoded"
    assert f"video file {video} (observation.images.front, episode " in err and what in err
    assert "Traceback" not in err
    assert not out.exists() and not (tmp_path / "out.partial").exists()


# ---- on a local Ray cluster -------------------------------------------------------------------------


@needs_ray
@pytest.mark.slow
@pytest.mark.timeout(RAY_TIMEOUT_S)
def test_ray_output_is_byte_identical_to_local(
    source, local_output, ray_cluster, tmp_path: Path, views
) -> None:
    out = tmp_path / "out"
    assert annotate_mod.main(args(source, out, *RAY_ARGS)) == 0
    assert tree_hashes(out) == local_output
    assert not (tmp_path / "out.partial").exists()
    # slices of one data file (4 episodes of 2 frames, --block_frames=2: 4 blocks): both executors run
    # the same block plan, and the assembled file is the whole-file run's
    one_file = build_dataset(tmp_path / "one_file", views, episodes=4)
    assert len(list((one_file / "data").glob("*/*.parquet"))) == 1
    sliced = ("--block_frames=2",)
    local_sliced, ray_sliced, whole = tmp_path / "local_sliced", tmp_path / "ray_sliced", tmp_path / "whole"
    assert annotate_mod.main(args(one_file, local_sliced, *sliced)) == 0
    assert annotate_mod.main(args(one_file, ray_sliced, *sliced, *RAY_ARGS)) == 0
    assert tree_hashes(ray_sliced) == tree_hashes(local_sliced)
    assert annotate_mod.main(args(one_file, whole)) == 0
    assert tree_hashes(ray_sliced) == tree_hashes(whole)


@needs_ray
@pytest.mark.slow
@pytest.mark.timeout(RAY_TIMEOUT_S)
def test_a_worker_killed_mid_block_is_retried(
    source, local_output, ray_cluster, tmp_path: Path, monkeypatch
) -> None:
    marker = tmp_path / "killed.pid"
    monkeypatch.setenv(KILL_WORKER_ENV, str(marker))  # read by the driver, handed to the actors
    out = tmp_path / "out"
    assert annotate_mod.main(args(source, out, *RAY_ARGS)) == 0
    assert marker.is_file(), "the hook must have SIGKILLed a worker (after its file, before its record)"
    assert tree_hashes(out) == local_output


@needs_ray
@pytest.mark.slow
@pytest.mark.timeout(RAY_TIMEOUT_S)
def test_resume_after_the_driver_is_killed(source, local_output, ray_cluster, tmp_path: Path) -> None:
    out, work = tmp_path / "out", tmp_path / "out.partial"
    # a second driver on the test's cluster (RAY_ADDRESS), SIGKILLed once a block is recorded; Ray then
    # ends its actors, as it does for any driver that dies
    address = ray_cluster.get_runtime_context().gcs_address
    env = {**os.environ, UNIT_DELAY_ENV: "3.0", "RAY_ADDRESS": address}
    cmd = [
        sys.executable,
        "-m",
        "lerobot_normals.scripts.annotate",
        *args(source, out, "--executor=ray", "--num_workers=1"),
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def a_block_is_recorded() -> bool:
        return bool(list((work / PROGRESS_DIR / "units").rglob("*.json")))

    sigkill_when(proc, a_block_is_recorded, what="annotate", timeout_s=400, poll_s=0.1, wait_s=60)
    time.sleep(5)  # let Ray end the dead driver's actor (a block it finishes now is still a good block)
    assert not out.exists(), "output_root appears only when complete"
    done = {p.name for p in (work / PROGRESS_DIR / "units").rglob("*.json")}
    assert 1 <= len(done) < 4
    finished_before = {
        str(p.relative_to(work)): p.stat().st_mtime_ns for p in (work / "data").rglob("*.parquet")
    }

    assert annotate_mod.main(args(source, out, *RAY_ARGS)) == 0
    assert tree_hashes(out) == local_output
    # the blocks recorded before the kill were not redone
    for rel, mtime in finished_before.items():
        if f"{Path(rel).name}.json" in done:
            assert (out / rel).stat().st_mtime_ns == mtime, f"{rel} was redone"


@needs_ray
@pytest.mark.slow
@pytest.mark.timeout(RAY_TIMEOUT_S)
def test_a_damaged_data_file_is_named_and_nothing_looks_complete(source, ray_cluster, tmp_path: Path) -> None:
    """An image cell that does not decode fails its block (not retried): the error names the data file,
    and only the work folder exists."""
    src = tmp_path / "src"
    shutil.copytree(source, src)
    bad = sorted((src / "data").rglob("*.parquet"))[2]
    table = pq.read_table(bad)
    key = "observation.images.front_depth"
    cells = table.column(key).to_pylist()
    cells[0] = {"bytes": b"\x89PNG broken", "path": cells[0]["path"]}
    i = table.schema.get_field_index(key)
    table = table.set_column(i, table.schema.field(i), pa.array(cells, type=table.schema.field(i).type))
    pq.write_table(table, bad)
    out = tmp_path / "out"
    with pytest.raises(BlockError, match=rf"{bad.relative_to(src)}: ValueError: could not decode an image"):
        annotate_mod.main(args(src, out, *RAY_ARGS))
    assert not out.exists()
    assert not (tmp_path / "out.partial" / "meta" / "normals_annotate.json").exists()
