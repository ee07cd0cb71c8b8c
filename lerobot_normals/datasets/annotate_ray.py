"""``lerobot-normals annotate --executor=ray``: the annotation's blocks run in a Ray Data actor pool.

The contract: the output is byte-identical to ``--executor=local`` on the same input, and a rerun after a
crash redoes only the unfinished blocks. Both hold by construction, because this module adds no work of
its own: a block is one source data file (a LeRobot v3 ``data/chunk-*/file-*.parquet``) or, with
``--block_frames=N``, a slice of one of whole episodes of at most N frames, from the one block plan of both
executors (``plan.blocks``, :func:`lerobot_normals.datasets.annotate.plan_blocks`), and each actor runs
:func:`lerobot_normals.datasets.annotate.annotate_block` on it, the very function the local executor
calls, which writes the block's output data file (or the slice's part) and then its record (the rows'
per-episode statistics) through the shared :class:`~lerobot_normals.datasets.derived.DerivedDataset`.
The driver plans, then, once every block is done, assembles each sliced data file from its parts, merges
the metadata and the statistics from the records
(:func:`~lerobot_normals.datasets.annotate.finish_annotation`, again shared), validates and publishes.

* **One model load per actor.** The pool has ``--num_workers`` actors, each reserving one CPU and
  ``--gpus_per_worker`` GPUs; an actor builds the annotator and loads the estimator in its constructor
  and then takes blocks one at a time, estimating ``--batch_size`` frames per call.
* **Killed workers.** An actor that dies (SIGKILL, OOM, a lost node) is restarted and its block rerun
  by Ray, up to :data:`MAX_RETRIES` times; a block writes its file atomically and its record after it,
  so a rerun replaces what a dead actor left. An error raised by the block itself (a damaged source
  file) is not retried: it names the data file and stops the job.
* **Resume.** The records are the commit points, as with the local executor: the same command after
  the driver was killed skips the recorded blocks, whichever executor wrote them.
* **The cluster.** With ``RAY_ADDRESS`` set, or a ``ray.init`` already made in this process, that
  cluster is used (every node must see the source and output folders: a shared filesystem); otherwise
  a local one is started for the job and shut down after it.

Limits, said here so nobody has to find them: by default a block is a whole data file (LeRobot writes
files of ~100 MB, so a dataset has as many blocks as files: a video-backed source's parquet row is ~84
bytes, so 10M frames are ~9 files, ~9 blocks, and a one-file dataset runs on one actor);
``--block_frames=N`` gives a file of F frames about F / N blocks, but never cuts an episode, so a dataset
has at most as many blocks as episodes; the sliced files are assembled by the driver, one after another,
after the last block (reading and writing each file once, as a whole-file block does); the driver's
estimator is not loaded before the work folder is created, so a learned estimator's missing weights fail
in the actors, after ``<output_root>.partial`` is made (still never ``output_root``). Ray is imported
only here, and only when the executor runs: the rest of the package, ``--executor=local`` included,
imports and runs without it.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import time
from typing import Any

__all__ = ["KILL_WORKER_ENV", "MAX_RETRIES", "BlockError", "require_ray", "run_blocks"]

# Restarts of a dead actor, and reruns of its block, before the job fails (Ray Data's default is forever,
# which turns a block that kills every actor it lands on, e.g. by running out of memory, into a hang).
MAX_RETRIES = 3
# Test hook: a path; the first actor to finish writing a block's file (before its record) creates it and
# SIGKILLs itself, so a test sees Ray restart a worker killed mid-block. Read in the driver, passed on.
KILL_WORKER_ENV = "LEROBOT_NORMALS_RAY_KILL_WORKER_ONCE"


class BlockError(RuntimeError):
    """A block failed in a Ray worker; the message names the source data file and the cause."""


def require_ray() -> None:
    """Ray Data is importable, or one ``ValueError`` saying how to get it (the CLI exits 2 on it)."""
    if importlib.util.find_spec("ray") is None or importlib.util.find_spec("ray.data") is None:
        raise ValueError(
            "--executor=ray needs Ray Data, which is not installed: pip install 'lerobot_policy_normals[ray]' "
            "(or drop --executor: the default --executor=local needs no Ray)"
        )


class _BlockWorker:
    """A pool actor: one annotator (one model load) for all the blocks it is given."""

    def __init__(self, plan: Any, kill_marker: str | None) -> None:
        from lerobot_normals.datasets.annotate import _FrameSource, make_annotator

        self.plan = plan
        self.kill_marker = kill_marker
        self.annotator = make_annotator(plan)
        self.annotator.estimator.load()
        self.source = _FrameSource(plan)

    def _maybe_die(self) -> None:
        if self.kill_marker is None:
            return
        try:
            fd = os.open(self.kill_marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        os.kill(os.getpid(), signal.SIGKILL)

    def __call__(self, batch: dict) -> dict:
        from lerobot_normals.datasets.annotate import annotate_block

        files, frames, seconds, pids = [], [], [], []
        for i in batch["block"]:
            block = self.plan.blocks[int(i)]
            start = time.perf_counter()
            counter = _Counter()
            try:
                annotate_block(self.plan, block, self.source, self.annotator, counter, self._maybe_die)
            except Exception as err:  # noqa: BLE001  (named and re-raised; the driver reports it)
                raise BlockError(f"{block.label}: {type(err).__name__}: {err}") from err
            files.append(block.label)
            frames.append(counter.frames)
            seconds.append(time.perf_counter() - start)
            pids.append(os.getpid())
        return {"file": files, "frames": frames, "seconds": seconds, "pid": pids}


class _Counter:
    def __init__(self) -> None:
        self.frames = 0

    def update(self, n: int) -> None:
        self.frames += n


def _block_error(err: BaseException) -> BlockError | None:
    """The :class:`BlockError` behind what Ray raised in the driver (it wraps worker errors), if any."""
    seen, todo = set(), [err]
    while todo:
        e = todo.pop()
        if e is None or id(e) in seen:
            continue
        seen.add(id(e))
        inner = getattr(e, "cause", None)  # Ray's RayTaskError(BlockError) holds the worker's own error
        if isinstance(e, BlockError):
            return inner if isinstance(inner, BlockError) else e
        todo += [e.__cause__, e.__context__, getattr(e, "cause", None)]
    # Ray may rebuild the worker's exception as a subclass of its type only, with the text in str()
    text = str(err)
    if "BlockError" in text:
        for line in text.splitlines():
            if "BlockError: " in line:
                return BlockError(line.split("BlockError: ", 1)[1])
    return None


def run_blocks(plan: Any, todo: list[Any], progress: Any) -> dict[str, Any]:
    """Annotate the blocks ``todo`` (of ``plan.blocks``) in a Ray Data actor pool; returns timing figures.

    ``progress.update(frames)`` is called in the driver as each block finishes. Raises
    :class:`BlockError` naming the data file when a block fails (and is not a dead worker).
    """
    require_ray()
    if not todo:
        return {"blocks": [], "seconds": 0.0}
    import ray
    import ray.data

    cfg = plan.cfg
    started = not ray.is_initialized()
    if started and os.environ.get("RAY_ADDRESS"):
        # an existing cluster: it has its own resources (Ray refuses num_cpus when connecting to one)
        ray.init(log_to_driver=False, logging_level="warning")
    elif started:
        # a local cluster for this job: a CPU per actor, even past the machine's cores (the user asked for them)
        cpus = max(os.cpu_count() or 1, cfg.num_workers)
        ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, logging_level="warning")
    t0 = time.perf_counter()
    blocks: list[dict] = []
    try:
        ctx = ray.data.DataContext.get_current()
        ctx.enable_progress_bars = False  # the driver's tqdm counts frames
        index = {block: i for i, block in enumerate(plan.blocks)}
        items = [{"block": index[block]} for block in todo]
        dataset = ray.data.from_items(items, override_num_blocks=len(items))
        results = dataset.map_batches(
            _BlockWorker,
            fn_constructor_kwargs={"plan": plan, "kill_marker": os.environ.get(KILL_WORKER_ENV) or None},
            batch_size=1,
            batch_format="default",
            compute=ray.data.ActorPoolStrategy(size=min(cfg.num_workers, len(items))),
            num_cpus=1,
            num_gpus=cfg.gpus_per_worker or None,
            max_restarts=MAX_RETRIES,
            max_task_retries=MAX_RETRIES,
        )
        try:
            for row in results.iter_rows():
                blocks.append(dict(row))
                progress.update(int(row["frames"]))
        except Exception as err:
            cause = _block_error(err)
            if cause is None:
                raise
            raise BlockError(cause.args[0] if cause.args else str(cause)) from None
    finally:
        if started:
            ray.shutdown()
    return {"blocks": blocks, "seconds": time.perf_counter() - t0}
