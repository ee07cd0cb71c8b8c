"""A dataset written in parts (lerobot_normals/datasets/parts.py): joined, it holds the frames a
dataset written in one go holds; a kill keeps the finished parts; another job's work folder is refused.

Datasets are built here with LeRobot's own writer: 8x8 PNG images, a 2-d state, 3-5 frames an episode.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from lerobot_normals.datasets.digest import dataset_digest
from lerobot_normals.datasets.parts import JOB_FILE, DatasetInParts

REPO = "local/parts_test"
FEATURES = {
    "observation.images.wrist": {
        "dtype": "image",
        "shape": (8, 8, 3),
        "names": ["height", "width", "channel"],
    },
    "observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
}
LENGTHS = [3, 5, 4, 3, 4]  # 5 episodes: parts of 2 make 3 parts, the last one short


def _frame(ep: int, t: int) -> dict:
    rng = np.random.default_rng(100 * ep + t)
    return {
        "observation.images.wrist": rng.integers(0, 256, (8, 8, 3), dtype=np.uint8),
        "observation.state": rng.normal(size=2).astype(np.float32),
        "action": rng.normal(size=2).astype(np.float32),
        "task": f"task {ep % 2}",  # two tasks: the join must renumber task indices consistently
    }


def _write(root, episodes) -> None:
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset.create(repo_id=REPO, fps=6, features=FEATURES, root=root, use_videos=False)
    try:
        for ep in episodes:
            for t in range(LENGTHS[ep]):
                ds.add_frame(_frame(ep, t))
            ds.save_episode()
    finally:
        ds.finalize()


def _in_parts(root, fingerprint=None, part_episodes=2, stop_after=None) -> DatasetInParts:
    job = DatasetInParts(root, fingerprint or {"seed": 0}, part_episodes=part_episodes).open()
    n = job.n_parts(len(LENGTHS))
    for k in range(n):
        if job.done(k):
            continue
        if stop_after is not None and k >= stop_after:
            # a kill in the middle of part k: its directory holds a started dataset, never committed
            _write(job.begin(k), list(job.episodes(k, len(LENGTHS)))[:1])
            return job
        _write(job.begin(k), job.episodes(k, len(LENGTHS)))
        job.commit(k)
    job.publish(n, REPO)
    return job


def _load(root):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(REPO, root=root)


def test_joined_parts_hold_the_frames_of_one_dataset_written_in_one_go(tmp_path, monkeypatch) -> None:
    from datasets import config

    whole, joined = tmp_path / "whole", tmp_path / "joined"
    _write(whole, range(len(LENGTHS)))
    user_cache = tmp_path / "user_cache"
    monkeypatch.setattr(config, "HF_DATASETS_CACHE", user_cache)
    _in_parts(joined)
    assert joined.is_dir() and not (tmp_path / "joined.partial").exists()
    # the join's Arrow copies went to the work folder and away with it, not to the user's cache
    assert not user_cache.exists() and user_cache == config.HF_DATASETS_CACHE
    assert dataset_digest(joined) == dataset_digest(whole)
    a, b = _load(whole), _load(joined)
    assert b.num_episodes == len(LENGTHS) and b.meta.total_frames == sum(LENGTHS)
    for i in range(sum(LENGTHS)):  # every frame: image, state, action, indices and task
        x, y = a[i], b[i]
        for key in ("observation.images.wrist", "observation.state", "action"):
            np.testing.assert_array_equal(x[key].numpy(), y[key].numpy(), err_msg=f"{key} frame {i}")
        for key in ("episode_index", "frame_index", "index", "task_index"):
            assert int(x[key]) == int(y[key]), (key, i)
        assert x["task"] == y["task"]
    # statistics: LeRobot aggregates the parts' per-episode ones; counts, min and max are exact
    for key in ("observation.state", "action"):
        sa, sb = a.meta.stats[key], b.meta.stats[key]
        np.testing.assert_array_equal(sa["min"], sb["min"])
        np.testing.assert_array_equal(sa["max"], sb["max"])
        # mean: a count-weighted mean of float32 means (the order of summation differs): 1e-6 relative
        np.testing.assert_allclose(sa["mean"], sb["mean"], rtol=1e-6, atol=1e-7)


def test_a_kill_keeps_the_finished_parts_and_the_rerun_redoes_only_the_rest(tmp_path) -> None:
    root = tmp_path / "ds"
    job = _in_parts(root, stop_after=1)
    assert job.done(0) and not job.done(1) and not root.exists()
    assert (job.work / "parts" / ".part_0001.tmp").is_dir()  # the killed part, never committed
    job = _in_parts(root)
    assert not job.work.exists()
    whole = tmp_path / "whole"
    _write(whole, range(len(LENGTHS)))
    assert dataset_digest(root) == dataset_digest(whole)


def test_the_rerun_does_not_rewrite_a_finished_part(tmp_path) -> None:
    root = tmp_path / "ds"
    job = _in_parts(root, stop_after=2)
    written = []
    again = DatasetInParts(root, {"seed": 0}, part_episodes=2).open()
    assert not (again.work / "parts" / ".part_0002.tmp").exists()  # the killed part is cleared
    for k in range(again.n_parts(len(LENGTHS))):
        if not again.done(k):
            written.append(k)
            _write(again.begin(k), again.episodes(k, len(LENGTHS)))
            again.commit(k)
    assert written == [2] and job.work == again.work
    again.publish(3, REPO)
    assert _load(root).num_episodes == len(LENGTHS)


def test_one_part_is_renamed_as_it_is(tmp_path) -> None:
    root = tmp_path / "ds"
    _in_parts(root, part_episodes=10)
    whole = tmp_path / "whole"
    _write(whole, range(len(LENGTHS)))
    assert dataset_digest(root) == dataset_digest(whole)
    assert not (tmp_path / "ds.partial").exists()


def test_other_settings_a_foreign_folder_and_an_existing_root_are_refused(tmp_path) -> None:
    root = tmp_path / "ds"
    _in_parts(root, fingerprint={"seed": 0, "image_size": 64}, stop_after=1)
    with pytest.raises(ValueError, match=r"differ in \['image_size'\].*64.*128"):
        DatasetInParts(root, {"seed": 0, "image_size": 128}, part_episodes=2).open()
    with pytest.raises(ValueError, match=r"part_episodes"):  # the part size is part of the job
        DatasetInParts(root, {"seed": 0, "image_size": 64}, part_episodes=3).open()
    job_file = tmp_path / "ds.partial" / JOB_FILE
    assert json.loads(job_file.read_text())["fingerprint"]["image_size"] == 64  # left as it was
    job_file.unlink()
    with pytest.raises(FileExistsError, match=r"holds no .*parts\.json"):
        DatasetInParts(root, {"seed": 0, "image_size": 64}, part_episodes=2).open()
    assert (tmp_path / "ds.partial" / "parts" / "part_0000").is_dir()  # a foreign folder is not deleted
    done = tmp_path / "done"
    _in_parts(done)
    with pytest.raises(FileExistsError, match="already exists"):
        DatasetInParts(done, {"seed": 0}, part_episodes=2).open()
    with pytest.raises(ValueError, match="part_episodes must be >= 1"):
        DatasetInParts(tmp_path / "x", {}, part_episodes=0)


def test_publish_refuses_missing_parts(tmp_path) -> None:
    job = _in_parts(tmp_path / "ds", stop_after=1)
    with pytest.raises(RuntimeError, match=r"parts \[1, 2\] are not written yet"):
        job.publish(3, REPO)
