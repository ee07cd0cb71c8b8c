"""A LeRobot dataset written in parts that a kill does not lose, then joined by LeRobot's own
``aggregate_datasets``: for writers whose frames take longer than a session to make.

Why: ``generate --env=franka_kitchen`` renders the kitchen study's 566 demos (124.7k frames) in about
4 h at 128 px on the 2-core VM, longer than one working session there; written as one dataset, a kill
at 3 h lost all of it (the study then removed the ``.partial`` and started over, so the kitchen study
could never get past its data step on that machine). Written in parts, a killed run redoes one part.

Contract (:class:`DatasetInParts`):

- **Work folder** ``<root>.partial`` (the generator's, as before), holding ``.lerobot_normals/parts.json``
  (the job's fingerprint: whatever decides the output's content, e.g. the states' digest, the image
  size and the part size) and ``parts/part_0000``, ``parts/part_0001``, ...: each a complete LeRobot
  dataset of the episodes ``[k * part_episodes, (k + 1) * part_episodes)``.
- **Parts.** The caller writes part ``k`` into :meth:`DatasetInParts.begin` 's fresh directory (a
  hidden temporary name beside the part's); :meth:`~DatasetInParts.commit` syncs every file in it and
  renames it to ``part_k`` in one step. So a ``part_k`` that exists is complete, and anything else a
  kill left (a temporary part, the merge's folder) is removed before it is rebuilt.
- **Resume.** The same fingerprint keeps the finished parts (:meth:`~DatasetInParts.done`); a different
  one is refused (``ValueError`` naming the work folder, the fields that differ, and what to do), as is
  a work folder without this job file (``FileExistsError``: not ours, never deleted). The writer's code
  is not in the fingerprint: after changing what it writes (the renderer), start over
  (``generate --overwrite_partial=true``), or the parts would mix the two versions' frames.
- **Publishing** (:meth:`~DatasetInParts.publish`): one part is renamed to ``root`` as it is; several are
  joined by ``lerobot.datasets.aggregate.aggregate_datasets`` (LeRobot's ``lerobot-edit-dataset
  merge``: episode, frame and task indices renumbered, per-episode statistics kept, global statistics
  aggregated from them) into ``<work>/merged``, which is renamed to ``root``; then the work folder is
  removed. ``root`` appears complete or not at all, and a kill during the merge redoes only the merge.

Why not reopen one dataset and append (as ``lerobot-record --resume`` does): LeRobot v3 appends a
file's episodes to an open parquet writer whose footer is written at ``finalize()``, so a kill leaves a
data file that does not read, holding every episode since the file was opened.

The join copies the data once, and the disk needs room for the parts and the joined copy together
until the parts are removed. Measured on the 2-core VM (2026-12-18, at nice 10 beside a training
cell): three copies of a 200-episode 64 px study dataset (6189 frames of RGB, depth and normals,
137 MB each) joined in 188 s, ~100 frames/s; at that rate the kitchen study's 124.7k frames take
~20 min, a tenth of their render. Frames are copied, not re-encoded:
the joined dataset's decoded frames equal the parts' (tests/datasets/test_parts.py checks it with
:func:`lerobot_normals.datasets.digest.dataset_digest` against a dataset written in one go).
"""

from __future__ import annotations

import contextlib
import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from lerobot_normals.datasets.derived import partial_dir
from lerobot_normals.fileio import atomic_write, fsync_dir, fsync_tree, replace_dir

__all__ = ["DatasetInParts", "JOB_FILE"]

#: the job file in the work folder, relative to it
JOB_FILE = Path(".lerobot_normals") / "parts.json"
_JOB = "dataset_in_parts"


@contextlib.contextmanager
def _datasets_cache(directory: Path) -> Iterator[None]:
    """Point Hugging Face ``datasets``' cache at ``directory`` for the join: ``aggregate_datasets`` reads
    each part with ``datasets.Dataset.from_parquet``, which leaves an Arrow copy of it in
    ``~/.cache/huggingface/datasets`` for good (gigabytes at the kitchen study's size); in the work
    folder it goes with the work folder. ``datasets`` reads ``config.HF_DATASETS_CACHE`` when a reader is
    built, so setting it there (and putting it back) is enough."""
    from datasets import config

    before = config.HF_DATASETS_CACHE
    config.HF_DATASETS_CACHE = directory
    try:
        yield
    finally:
        config.HF_DATASETS_CACHE = before


class DatasetInParts:
    """The work folder of one dataset written in parts (module docstring)."""

    def __init__(self, root: str | Path, fingerprint: dict[str, Any], *, part_episodes: int):
        if int(part_episodes) < 1:
            raise ValueError(f"part_episodes must be >= 1, got {part_episodes}")
        self.root = Path(root)
        self.work = partial_dir(self.root)
        self.part_episodes = int(part_episodes)
        self.fingerprint = json.loads(json.dumps({**fingerprint, "part_episodes": self.part_episodes}))

    @property
    def job_file(self) -> Path:
        return self.work / JOB_FILE

    def open(self) -> DatasetInParts:
        """Start the work folder, or take up the one a killed run left (same fingerprint); returns self."""
        if self.root.exists():
            raise FileExistsError(f"{self.root} already exists; refusing to overwrite it (pick a new --root)")
        if self.work.exists():
            if not self.job_file.is_file():
                raise FileExistsError(
                    f"{self.work} exists but holds no {JOB_FILE} (it was not made by a run of this "
                    "version in parts); delete it, or pass --overwrite_partial=true to start over"
                )
            found = json.loads(self.job_file.read_text())
            if found.get("job") != _JOB or found.get("fingerprint") != self.fingerprint:
                was = found.get("fingerprint") or {}
                differ = sorted(k for k in {*was, *self.fingerprint} if was.get(k) != self.fingerprint.get(k))
                raise ValueError(
                    f"{self.work} is an interrupted run with other settings (they differ in {differ}: "
                    f"{ {k: was.get(k) for k in differ} } there, { {k: self.fingerprint.get(k) for k in differ} } "
                    "now); rerun with its settings to finish it, or pass --overwrite_partial=true to start over"
                )
            for leftover in [*self.work.glob("parts/.part_*"), self.work / "merged"]:
                if leftover.exists():
                    shutil.rmtree(leftover)
        else:
            self.work.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(self.job_file, json.dumps({"job": _JOB, "fingerprint": self.fingerprint}, indent=2))
        (self.work / "parts").mkdir(exist_ok=True)
        return self

    def n_parts(self, n_episodes: int) -> int:
        return -(-int(n_episodes) // self.part_episodes)

    def episodes(self, k: int, n_episodes: int) -> range:
        """The episode indices of part ``k``."""
        return range(k * self.part_episodes, min((k + 1) * self.part_episodes, int(n_episodes)))

    def part_dir(self, k: int) -> Path:
        return self.work / "parts" / f"part_{k:04d}"

    def done(self, k: int) -> bool:
        return self.part_dir(k).is_dir()

    def _tmp_dir(self, k: int) -> Path:
        return self.part_dir(k).with_name(f".part_{k:04d}.tmp")

    def begin(self, k: int) -> Path:
        """A fresh, absent directory for part ``k`` (LeRobot's ``create`` makes it)."""
        tmp = self._tmp_dir(k)
        if tmp.exists():
            shutil.rmtree(tmp)
        return tmp

    def commit(self, k: int) -> Path:
        """Make part ``k`` (written into :meth:`begin`'s directory and finalized) durable and complete."""
        fsync_tree(self._tmp_dir(k))
        return replace_dir(self._tmp_dir(k), self.part_dir(k))

    def publish(self, n_parts: int, repo_id: str) -> Path:
        """Join parts ``0 .. n_parts - 1`` (all done) into ``root``; remove the work folder; returns root."""
        missing = [k for k in range(n_parts) if not self.done(k)]
        if missing:
            raise RuntimeError(f"{self.work}: parts {missing} are not written yet")
        if n_parts == 1:
            replace_dir(self.part_dir(0), self.root)
        else:
            from lerobot.datasets.aggregate import aggregate_datasets

            merged = self.work / "merged"
            if merged.exists():
                shutil.rmtree(merged)
            parts = [self.part_dir(k) for k in range(n_parts)]
            with _datasets_cache(self.work / "hf_datasets_cache"):
                aggregate_datasets([repo_id] * n_parts, repo_id, roots=parts, aggr_root=merged)
            fsync_tree(merged)
            replace_dir(merged, self.root)
        shutil.rmtree(self.work)
        fsync_dir(self.root.parent)
        return self.root
