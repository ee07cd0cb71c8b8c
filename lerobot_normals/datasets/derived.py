"""Writing a derived LeRobot dataset: the source is only read, a kill loses no finished work, and
``output_root`` never holds half a dataset.

The contract (``lerobot-normals annotate`` and ``augment`` both follow it, through :class:`DerivedDataset`):

* **Source check.** Before anything is written, every data and video file the source's episodes name
  must exist and read (:func:`check_source_files`; ``downsample`` runs it too): a missing or damaged
  file is one error naming it, and no ``output_root`` or work folder is made.
* **Work folder.** Everything is written into ``<output_root>.partial``; ``output_root`` appears only
  when the dataset is complete, by one directory rename (:func:`lerobot_normals.fileio.replace_dir`).
* **Units.** The work is cut into units, one output file each (a data parquet file, a video file, a
  file copied as is). A unit reads only the *source* and writes its file with
  :func:`~lerobot_normals.fileio.atomic_write`; then its record (what the metadata needs later, e.g.
  the file's per-episode statistics) is written under ``.lerobot_normals/units/``. The record is the
  unit's commit point: a unit with a record is done, one without is redone from the source, which is
  always safe because no unit reads the output. A unit may also write a *part* of an output file
  (:meth:`DerivedDataset.part_path`, under the progress folder, dropped on publishing); the unit of the
  output file itself then assembles it from its recorded parts, the one exception to "reads only the
  source", safe because a part is read only once its record (its commit point) exists.
* **Resume.** ``.lerobot_normals/job.json`` holds the job's fingerprint: the job, the settings that
  decide the output bytes, and the source's identity (metadata bytes, names and sizes of its data and
  video files). The same command after a kill skips the recorded units and redoes the rest; outputs
  are deterministic, so the result equals an uninterrupted run. A different fingerprint is refused
  (``ValueError``), as is a work folder this code did not make (``FileExistsError``).
* **Publishing.** The job writes the metadata, then the manifest ``meta/<job manifest>.json`` (the
  fingerprint and what was done), the commit point of the whole job; the progress folder and any
  temporary file a kill left are removed and the folder is renamed. A kill between the manifest and
  the rename is finished by the next run. Run again on a finished output with the same settings it
  does nothing; an ``output_root`` holding anything else is refused (``FileExistsError``).

Why this design (annotate and augment used to do the same job two ways; the better of each was kept):

* ``.partial`` + rename (augment's) over building ``output_root`` in place with a progress folder in
  it (annotate's): a reader, a ``push_to_hub`` or a later job never sees an unfinished dataset under
  the final name, and "finished" needs no convention beyond "it exists".
* per-unit records written after the unit's file, every unit reading the source (annotate's), over a
  full copy rewritten in place with one progress file updated afterwards (augment's): there, a kill
  between a file's rewrite and the progress update made the resumed run augment an already augmented
  file, and a kill during the first copy restarted the whole copy. Here nothing is done twice and the
  copy resumes file by file.
* fsync always (only augment's progress file had it): :func:`~lerobot_normals.fileio.atomic_write`
  syncs each file and its directory, so a power cut cannot leave a renamed but empty file that a
  resume would take as done.
* exact statistics (annotate's) over sampled frames (augment's): a uint8 image channel has 256
  values, so one histogram per channel per episode gives min, max, mean, std and quantiles exactly,
  more cheaply than sampling (:func:`image_stats`); every key written gets per-episode stats in
  ``meta/episodes`` (augment used to keep the source's, now wrong, values there) and its global stats
  in ``meta/stats.json`` come from them through LeRobot's own ``aggregate_stats``, so they are what
  LeRobot's tools would compute from the episodes.
* one PNG decoder (:func:`decode_image`: cv2, then PIL for what cv2 cannot read; RGB channel order;
  16-bit and float depth kept) and one encoder (:func:`encode_png`, explicit zlib level, deterministic).
* one camera lookup (:func:`rgb_camera_keys`, :func:`select_cameras`): an RGB camera is an image or
  video feature that is not depth, normals or a mask, by LeRobot's ``is_depth_map`` and this project's
  key conventions; ``--camera`` takes names or keys, and an error lists the RGB cameras there are.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_normals.fileio import atomic_write, remove_temp_files, replace_dir

__all__ = [
    "DerivedDataset",
    "FORMAT_VERSION",
    "PARTIAL_SUFFIX",
    "partial_dir",
    "PROGRESS_DIR",
    "UNIT_DELAY_ENV",
    "check_output_root",
    "check_source_files",
    "check_source_root",
    "decode_image",
    "decode_png_cells",
    "encode_png",
    "image_stats",
    "merge_episode_records",
    "rgb_camera_keys",
    "select_cameras",
    "source_fingerprint",
    "source_metadata",
    "stats_by_episode",
    "write_episode_stats",
    "write_global_stats",
]

logger = logging.getLogger(__name__)

PARTIAL_SUFFIX = ".partial"
PROGRESS_DIR = ".lerobot_normals"
JOB_FILE = "job.json"
UNITS_DIR = "units"
PARTS_DIR = "parts"
FORMAT_VERSION = 1
STAT_NAMES = ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99")
# Debug/test hook: seconds to sleep after each unit that did work (lets a test SIGKILL a run mid-way).
UNIT_DELAY_ENV = "LEROBOT_NORMALS_UNIT_DELAY_S"


# ---------------------------------------------------------------------------------------------
# Source and output
# ---------------------------------------------------------------------------------------------


def partial_dir(root: str | Path) -> Path:
    """The work folder a tool writes ``root`` in before it is renamed into place: ``<root>.partial``."""
    root = Path(root)
    return root.with_name(root.name + PARTIAL_SUFFIX)


def check_source_root(root: str | Path | None, flag: str = "--root") -> Path:
    """The resolved folder of a local LeRobot dataset; ``FileNotFoundError`` naming ``flag`` otherwise."""
    if root is None or str(root) == "":
        raise ValueError(f"{flag} is required: the folder of the source LeRobot dataset")
    path = Path(root).expanduser().resolve()
    if not (path / "meta" / "info.json").is_file():
        raise FileNotFoundError(
            f"{flag}={root} is not a LeRobotDataset folder (no {path / 'meta' / 'info.json'}); give the folder "
            "a dataset was recorded or downloaded to"
        )
    return path


def check_output_root(source: Path, output_root: str | Path | None, flag: str = "--output_root") -> Path:
    """The resolved output folder; a ``ValueError`` when it is missing or overlaps the source."""
    if output_root is None or str(output_root) == "":
        raise ValueError(f"{flag} is required: the derived dataset is written to a new directory")
    out = Path(output_root).expanduser().resolve()
    work = partial_dir(out)
    for path in (out, work):
        if path == source or source in path.parents or path in source.parents:
            raise ValueError(
                f"{flag}={out} overlaps the source dataset at {source} (it must not be the source, inside it "
                "or hold it); choose a separate directory"
            )
    return out


def check_source_files(meta: Any, source: Path) -> None:
    """Every data and video file the episodes name exists and reads: one error naming the file (and an
    episode in it) before anything is written.

    ``meta``: the source's ``LeRobotDatasetMetadata`` (its episodes name the files); ``source``: its
    folder. A data file must exist and be a readable parquet file (its footer is read; the cells are
    not decoded, which is each tool's own work and fails its unit, before any manifest, when a cell is
    damaged); a video file must exist, hold a video stream and decode a frame. Why here, for every
    derived-dataset writer: a missing or damaged file would otherwise be noticed only when copied or
    decoded, halfway through the job, or never (``annotate`` and ``augment`` copy what they do not
    rewrite as is, so a damaged video would be published as part of a "finished" dataset).
    Raises ``FileNotFoundError`` (missing) or ``ValueError`` (unreadable), both saying what to do.
    """
    import av
    import pyarrow as pa
    import pyarrow.parquet as pq

    episodes = range(int(meta.total_episodes))
    data: dict[Path, int] = {}
    for ep in episodes:
        data.setdefault(Path(meta.get_data_file_path(ep)), ep)
    for rel, ep in data.items():
        path = source / rel
        if not path.is_file():
            raise FileNotFoundError(
                f"the source dataset is incomplete: {path} (episode {ep}'s data) is missing; "
                "download or copy the dataset again"
            )
        try:
            pq.read_metadata(path)
        except (pa.ArrowException, OSError) as err:
            raise ValueError(
                f"the source dataset is damaged: data file {path} (episode {ep}'s data) is not a readable "
                f"parquet file ({type(err).__name__}: {err}); download or copy the dataset again"
            ) from err
    videos: dict[Path, tuple[int, str]] = {}
    for key in meta.video_keys:
        for ep in episodes:
            videos.setdefault(Path(meta.get_video_file_path(ep, key)), (ep, key))
    for rel, (ep, key) in videos.items():
        path = source / rel
        if not path.is_file():
            raise FileNotFoundError(
                f"the source dataset is incomplete: video file {path} ({key}, episode {ep}) is missing; "
                "download or copy the dataset again"
            )
        try:
            with av.open(str(path)) as container:
                if not container.streams.video:
                    raise ValueError("no video stream")
                next(container.decode(video=0))
        except (av.FFmpegError, ValueError, StopIteration, OSError) as err:
            raise ValueError(
                f"the source dataset is damaged: video file {path} ({key}, episode {ep}) cannot be decoded "
                f"({type(err).__name__}: {err}); download or copy the dataset again"
            ) from err


def source_metadata(source: Path, repo_id: str | None = None) -> Any:
    """LeRobot's metadata of the local dataset at ``source`` (``repo_id`` default ``local/<folder name>``)."""
    from lerobot.datasets import LeRobotDatasetMetadata

    return LeRobotDatasetMetadata(repo_id or f"local/{source.name}", root=source)


def source_fingerprint(source: Path) -> str:
    """Cheap identity of a dataset: its metadata's bytes, the names and sizes of its data and video files."""
    h = hashlib.sha256()
    meta = [source / "meta" / "info.json", *sorted((source / "meta" / "episodes").rglob("*.parquet"))]
    for path in meta:
        h.update(str(path.relative_to(source)).encode())
        h.update(path.read_bytes())
    for folder in ("data", "videos"):
        for path in sorted(p for p in (source / folder).rglob("*") if p.is_file()):
            h.update(f"{path.relative_to(source)}:{path.stat().st_size}".encode())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# The work folder, its units and publishing
# ---------------------------------------------------------------------------------------------


class DerivedDataset:
    """One derived dataset being written (see the module docstring for the contract).

    Args:
        source: the source dataset's folder (:func:`check_source_root`), only read.
        output: ``output_root`` (:func:`check_output_root`).
        job: the job's name, as the user calls it (``annotate``, ``augment``), for records and errors.
        settings: JSON-ready settings that decide the output bytes (not batch sizes or hub flags).
        manifest: path, relative to the dataset, of the manifest the finished dataset carries.
        legacy: files or folders by which an unfinished run of an earlier version is recognised; such a
            run cannot be resumed and is refused with a message saying what to remove.

    Use: ``if ds.open(): ds.unit(...) ...; ds.publish({...})``.
    """

    def __init__(
        self,
        source: Path,
        output: Path,
        *,
        job: str,
        settings: Mapping[str, Any],
        manifest: str,
        legacy: Sequence[Path] = (),
    ) -> None:
        self.source, self.output, self.job = Path(source), Path(output), job
        self.work = partial_dir(self.output)
        self.manifest = manifest
        self.legacy = [Path(p) for p in legacy]
        self.settings = json.loads(json.dumps(settings))  # JSON-ready, detached from the caller
        identity = {
            "job": job,
            "format": FORMAT_VERSION,
            "settings": self.settings,
            "source": source_fingerprint(self.source),
        }
        self.fingerprint = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()
        self.resumed = False
        self._delay = float(os.environ.get(UNIT_DELAY_ENV, "0") or 0)

    @property
    def progress_dir(self) -> Path:
        return self.work / PROGRESS_DIR

    def _manifest_matches(self, root: Path) -> bool:
        path = root / self.manifest
        if not path.is_file():
            return False
        try:
            return json.loads(path.read_text()).get("fingerprint") == self.fingerprint
        except (OSError, ValueError):
            return False

    def finished(self) -> bool:
        """Whether ``output_root`` is this job's finished output (nothing to do); writes nothing.

        Raises ``FileExistsError`` for an ``output_root`` that holds anything else (an empty folder is
        fine: it is replaced) or for an unfinished run of an earlier version (``legacy``).
        """
        for path in self.legacy:
            if path.exists():
                raise FileExistsError(
                    f"{path} is an unfinished `lerobot-normals {self.job}` of an earlier version, which this one "
                    f"cannot resume; remove {path.parent if path.is_file() else path} and run the command again"
                )
        if not self.output.exists():
            return False
        if self._manifest_matches(self.output):
            logger.info(
                "%s is already a finished %s with these settings; nothing to do", self.output, self.job
            )
            return True
        if self.output.is_dir() and not any(self.output.iterdir()):
            return False
        raise FileExistsError(
            f"--output_root={self.output} already exists and is not a finished `lerobot-normals {self.job}` of "
            "this source with these settings; remove it or choose another path"
        )

    def open(self, command: Sequence[str] | None = None) -> bool:
        """Prepare the work folder; False when there is nothing to do (the output is finished).

        Raises what :meth:`finished` raises, ``FileExistsError`` for a work folder this code did not
        make, and ``ValueError`` for an unfinished run of this job with other settings or another source.
        ``command`` (default: this process's arguments) is recorded for that error message.
        """
        if self.finished():
            return False
        job_file = self.progress_dir / JOB_FILE
        if job_file.is_file():
            state = json.loads(job_file.read_text())
            if state.get("fingerprint") != self.fingerprint:
                raise ValueError(
                    f"{self.work} holds an unfinished `lerobot-normals {state.get('job', self.job)}` of a different "
                    f"source or with different settings (started as {state.get('command')}); run that command "
                    f"again to finish it, or remove {self.work} to start over"
                )
            removed = remove_temp_files(self.work)
            done = len(list((self.progress_dir / UNITS_DIR).rglob("*.json")))
            logger.info(
                "resuming %s: %d unit(s) already done, %d temporary file(s) of the killed run removed",
                self.work,
                done,
                len(removed),
            )
            self.resumed = True
            return True
        if self._manifest_matches(self.work):  # killed after the manifest, before the rename
            self._publish_work()
            return False
        if self.work.exists() and any(self.work.iterdir()):
            raise FileExistsError(
                f"{self.work} exists but was not made by `lerobot-normals {self.job}` (no {PROGRESS_DIR}/{JOB_FILE}); "
                "remove it"
            )
        state = {
            "job": self.job,
            "fingerprint": self.fingerprint,
            "source": str(self.source),
            "settings": self.settings,
            "command": list(sys.argv[1:] if command is None else command),
        }
        atomic_write(job_file, json.dumps(state, indent=2, sort_keys=True))
        return True

    # ---- units ----------------------------------------------------------------------------------

    def _record_path(self, unit: str) -> Path:
        return self.progress_dir / UNITS_DIR / f"{unit}.json"

    def record(self, unit: str) -> dict | None:
        """The record of a finished unit (``unit`` is its output file, relative to the dataset), else None."""
        path = self._record_path(unit)
        return json.loads(path.read_text()) if path.is_file() else None

    def unit(
        self, unit: str, make: Callable[[Path], Mapping[str, Any] | None], path: Path | None = None
    ) -> dict:
        """Do ``unit`` unless it is done: ``make(<work>/<unit>)`` (or ``make(path)``, e.g. a
        :meth:`part_path`) writes the file (atomically, from the source) and returns its record
        (JSON-ready), which is written after it. Returns the record."""
        done = self.record(unit)
        if done is not None:
            return done
        record = dict(make(self.work / unit if path is None else path) or {})
        atomic_write(self._record_path(unit), json.dumps(record, sort_keys=True))
        if self._delay:
            time.sleep(self._delay)
        return record

    def part_path(self, unit: str) -> Path:
        """Where the part ``unit`` of an output file is written: under the progress folder (so publishing
        drops it), for a later unit that assembles the output file from its parts."""
        return self.progress_dir / PARTS_DIR / unit

    def is_done(self, unit: str) -> bool:
        return self._record_path(unit).is_file()

    def copy(self, rel: str | Path) -> None:
        """A unit that copies the source's file ``rel`` byte for byte."""
        rel = str(rel)
        src = self.source / rel

        def make(dst: Path) -> None:
            atomic_write(dst, lambda tmp: shutil.copyfile(src, tmp))

        self.unit(rel, make)

    def source_files(self, exclude: Iterable[str | Path] = ()) -> list[str]:
        """Every file of the source (relative, sorted) except ``exclude``."""
        skip = {str(p) for p in exclude}
        files = (str(p.relative_to(self.source)) for p in self.source.rglob("*") if p.is_file())
        return sorted(f for f in files if f not in skip)

    # ---- publishing -----------------------------------------------------------------------------

    def publish(self, manifest: Mapping[str, Any]) -> Path:
        """Write the manifest (with the fingerprint), drop the progress folder, rename to ``output_root``."""
        payload = {"job": self.job, "fingerprint": self.fingerprint, "settings": self.settings, **manifest}
        atomic_write(self.work / self.manifest, json.dumps(payload, indent=2, sort_keys=True) + "\n")
        return self._publish_work()

    def _publish_work(self) -> Path:
        shutil.rmtree(self.progress_dir, ignore_errors=True)
        remove_temp_files(self.work)
        if self.output.is_dir():
            self.output.rmdir()  # an empty directory the user made (anything else was refused in open)
        replace_dir(self.work, self.output)
        return self.output


# ---------------------------------------------------------------------------------------------
# Images: PNG cells and exact statistics
# ---------------------------------------------------------------------------------------------


def decode_image(data: bytes, mode: str = "unchanged") -> np.ndarray:
    """Stored image bytes (PNG, TIFF, ...) -> array, colour channels in RGB order.

    ``mode``: ``unchanged`` keeps the stored channels and dtype ((H, W) or (H, W, C); 16-bit and float
    depth stay as stored; an alpha channel is dropped), ``rgb`` gives (H, W, 3) uint8, ``gray`` (H, W)
    uint8. cv2 decodes; what it cannot read goes to PIL; neither: a ``ValueError``.
    """
    import cv2

    flags = {"unchanged": cv2.IMREAD_UNCHANGED, "rgb": cv2.IMREAD_COLOR, "gray": cv2.IMREAD_GRAYSCALE}
    if mode not in flags:
        raise ValueError(f"mode: expected one of {sorted(flags)}, got {mode!r}")
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), flags[mode])
    if arr is None:
        import io

        from PIL import Image, UnidentifiedImageError

        try:
            image = Image.open(io.BytesIO(data))
            image = {"rgb": image.convert("RGB"), "gray": image.convert("L")}.get(mode, image)
            return np.asarray(image)
        except (UnidentifiedImageError, OSError) as err:
            raise ValueError(
                f"could not decode an image stored in the dataset ({len(data)} bytes): {err}"
            ) from err
    if arr.ndim == 3 and arr.shape[2] >= 3:
        arr = arr[:, :, [2, 1, 0]]  # BGR(A) -> RGB
    return arr


def decode_png_cells(cells: Sequence[Mapping[str, Any]], mode: str = "unchanged") -> np.ndarray:
    """A parquet image column's cells (``{"bytes", "path"}``) -> stacked arrays (N, H, W[, C])."""
    return np.stack([decode_image(c["bytes"], mode) for c in cells])


def encode_png(image: np.ndarray, level: int = 1) -> bytes:
    """(H, W, 3) RGB or (H, W) uint8 -> PNG bytes: lossless at every zlib ``level``, deterministic."""
    import cv2

    arr = image[:, :, ::-1] if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(arr), [cv2.IMWRITE_PNG_COMPRESSION, int(level)])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's image stats ((C, 1, 1) in [0, 1], count (1,)) of (N, C, H, W) uint8 frames, exactly.

    From a 256-bin histogram per channel over every pixel of every frame (LeRobot samples frames and
    approximates quantiles with a running histogram; on uint8 data this is both exact and ~100x
    cheaper). Quantiles use the inverted-CDF rule on the discrete values.
    """
    if frames.dtype != np.uint8 or frames.ndim != 4:
        raise ValueError(f"frames: expected uint8 (N, C, H, W), got {frames.dtype} {frames.shape}")
    channels = frames.shape[1]
    hist = np.stack([np.bincount(frames[:, c].reshape(-1), minlength=256) for c in range(channels)]).astype(
        np.float64
    )
    values = np.arange(256, dtype=np.float64)
    total = hist.sum(axis=1)
    mean = (hist * values).sum(axis=1) / total
    var = (hist * (values - mean[:, None]) ** 2).sum(axis=1) / total
    cdf = np.cumsum(hist, axis=1) / total[:, None]
    present = hist > 0
    stats = {
        "min": values[present.argmax(axis=1)],
        "max": values[255 - present[:, ::-1].argmax(axis=1)],
        "mean": mean,
        "std": np.sqrt(var),
    }
    for name, q in (("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)):
        stats[name] = values[(cdf < q).sum(axis=1).clip(max=255)]
    out = {k: (v / 255.0).reshape(channels, 1, 1) for k, v in stats.items()}
    out["count"] = np.array([frames.shape[0]])
    return out


def stats_by_episode(frames: np.ndarray, episode_index: np.ndarray) -> dict[str, dict[str, list]]:
    """``{str(episode): image_stats of its frames, as lists}`` for (N, C, H, W) uint8 frames: a unit's record."""
    episode_index = np.asarray(episode_index)
    if len(episode_index) != len(frames):
        raise ValueError(f"episode_index has {len(episode_index)} entries for {len(frames)} frames")
    return {
        str(int(ep)): {k: v.tolist() for k, v in image_stats(frames[episode_index == ep]).items()}
        for ep in np.unique(episode_index)
    }


def merge_episode_records(
    records: Iterable[Mapping[str, Mapping[str, Mapping[str, Any]]]],
) -> dict[int, dict[str, dict[str, np.ndarray]]]:
    """Unit records ``{key: {episode: stats}}`` -> ``{episode: {key: stats}}`` (parts of one episode in
    several units are combined with LeRobot's ``aggregate_stats``)."""
    from lerobot.datasets.compute_stats import aggregate_stats

    parts: dict[int, dict[str, list[dict[str, np.ndarray]]]] = {}
    for record in records:
        for key, episodes in record.items():
            for ep, st in episodes.items():
                parts.setdefault(int(ep), {}).setdefault(key, []).append(
                    {k: np.asarray(v) for k, v in st.items()}
                )
    out: dict[int, dict[str, dict[str, np.ndarray]]] = {}
    for ep, keys in parts.items():
        out[ep] = {
            key: items[0] if len(items) == 1 else aggregate_stats([{key: s} for s in items])[key]
            for key, items in keys.items()
        }
    return out


def write_episode_stats(
    ds: DerivedDataset, per_episode: Mapping[int, Mapping[str, Mapping[str, np.ndarray]]], keys: Sequence[str]
) -> None:
    """``meta/episodes/**.parquet`` of the source with ``stats/<key>/<stat>`` set for ``keys`` (replaced
    where the source has them, appended otherwise), written into the work folder."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    for src in sorted((ds.source / "meta" / "episodes").rglob("*.parquet")):
        rel = src.relative_to(ds.source)
        table = pq.read_table(src)
        episodes = table.column("episode_index").to_pylist()
        for key in keys:
            missing = [ep for ep in episodes if key not in per_episode.get(int(ep), {})]
            if missing:
                raise RuntimeError(f"no statistics of {key!r} for episodes {missing[:5]} (of {len(missing)})")
            for stat in STAT_NAMES:
                name = f"stats/{key}/{stat}"
                column = pa.array([np.asarray(per_episode[int(ep)][key][stat]).tolist() for ep in episodes])
                if name in table.column_names:
                    table = table.set_column(table.column_names.index(name), name, column)
                else:
                    table = table.append_column(name, column)
        atomic_write(ds.work / rel, lambda tmp, t=table: pq.write_table(t, tmp))


def write_global_stats(
    ds: DerivedDataset, per_episode: Mapping[int, Mapping[str, Mapping[str, np.ndarray]]], keys: Sequence[str]
) -> None:
    """``meta/stats.json``: the source's, with ``keys`` aggregated over the episodes by LeRobot's rule."""
    from lerobot.datasets.compute_stats import aggregate_stats

    path = ds.source / "meta" / "stats.json"
    stats = json.loads(path.read_text()) if path.is_file() else {}
    agg = aggregate_stats([dict(per_episode[ep]) for ep in sorted(per_episode)])
    for key in keys:
        stats[key] = {k: np.asarray(v).tolist() for k, v in agg[key].items()}
    atomic_write(ds.work / "meta" / "stats.json", json.dumps(stats, indent=4) + "\n")


# ---------------------------------------------------------------------------------------------
# Cameras
# ---------------------------------------------------------------------------------------------


def _is_rgb_camera(key: str, feature: Mapping[str, Any]) -> bool:
    from lerobot_normals.transforms import DEPTH_SUFFIX, NORMAL_KEY, is_normal_image_key

    if feature.get("dtype") not in ("image", "video") or not key.startswith("observation.image"):
        return False
    last = key.rsplit(".", 1)[-1].lower()
    return not (
        (feature.get("info") or {}).get("is_depth_map")
        or key.endswith(DEPTH_SUFFIX)
        or "depth" in key.lower()
        or key == NORMAL_KEY
        or key.startswith(NORMAL_KEY + ".")
        or is_normal_image_key(key)
        or "normal" in last
        or "mask" in last
    )


def rgb_camera_keys(features: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The RGB cameras among a dataset's features: ``observation.images.<cam>`` (or the legacy
    ``observation.image``) image or video features that are not depth (``info.is_depth_map``, ``depth``
    in the key), normals (``observation.normal*``, ``normal`` in the name) or masks (``mask``)."""
    return [key for key, ft in features.items() if _is_rgb_camera(key, ft)]


def _camera_label(key: str) -> str:
    from lerobot_normals.transforms import IMAGE_PREFIX

    return key.removeprefix(IMAGE_PREFIX)


def select_cameras(
    features: Mapping[str, Mapping[str, Any]], camera: str | None, flag: str = "--camera"
) -> list[str]:
    """The camera keys ``camera`` names (comma separated names like ``wrist`` or keys like
    ``observation.images.wrist``); None: every RGB camera. Errors name ``flag`` and list the RGB cameras."""
    from lerobot_normals.transforms import IMAGE_PREFIX, NORMAL_IMAGE_SUFFIX, is_normal_image_key

    rgb = rgb_camera_keys(features)
    names = [_camera_label(k) for k in rgb]
    if camera is None:
        if not rgb:
            visual = sorted(k for k, ft in features.items() if ft.get("dtype") in ("image", "video"))
            raise ValueError(
                f"the dataset has no RGB camera feature 'observation.images.<camera>'; its image features are {visual}"
            )
        return rgb
    keys = []
    for name in (c.strip() for c in camera.split(",") if c.strip()):
        key = name if name.startswith("observation.") else f"{IMAGE_PREFIX}{name}"
        label = _camera_label(key)
        if is_normal_image_key(key):
            raise ValueError(
                f"{flag}={name}: {key!r} holds normals as an image, not an RGB camera; give the camera they "
                f"were computed from ({label.removesuffix(NORMAL_IMAGE_SUFFIX)!r}); the RGB cameras are {names}"
            )
        if key not in features:
            raise ValueError(
                f"{flag}={name}: the dataset has no feature {key!r}; its RGB cameras are {names}"
            )
        if key not in rgb:
            raise ValueError(
                f"{flag}={name}: {key!r} is a normal/depth/mask feature, not an RGB camera; the RGB cameras are "
                f"{names}"
            )
        keys.append(key)
    if not keys:
        raise ValueError(f"{flag}={camera!r} names no camera; the RGB cameras are {names}")
    return keys
