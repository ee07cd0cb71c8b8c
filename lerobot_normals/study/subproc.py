"""Run one study step in a child process, its output going to a log file kept next to the artefact.

A step given as ``python_module_cmd(module, ...)`` (all of the study's) starts from the fork server of
:mod:`lerobot_normals.launch` (a new process that skips the ~15 CPU-s of LeRobot's imports, or a plain
subprocess where that module's rules say so); any other command is a plain subprocess.

The child's output is copied byte for byte into the log (as before), and its progress lines (those
matching :data:`lerobot_normals.progress.PROGRESS_PATTERN`: lerobot-train's ``step:... loss:...``,
tqdm bars, ``generate``'s and ``pretrain``'s own) are also shown on the console, at most one every
``echo_every`` seconds, so a long step shows it is moving without flooding the console with the
log. tqdm redraws its bar with ``\r``: both ``\r`` and ``\n`` end a line for the echo.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from lerobot_normals.launch import popen_module
from lerobot_normals.progress import PROGRESS_PATTERN, emit

__all__ = [
    "StepFailed",
    "ProgressEcho",
    "ModuleCommand",
    "run_logged",
    "python_module_cmd",
    "source_commit",
    "step_env",
]


class StepFailed(RuntimeError):
    """A step's subprocess exited non-zero; the message carries the log's tail."""


def source_commit() -> str | None:
    """The git commit of the code a step runs, ``-dirty`` when the package has uncommitted changes.

    Only the package's own files count (a README edit does not make a run dirty); None outside git.
    """
    package = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short=7", "HEAD"], capture_output=True, text=True, check=True, cwd=package
        ).stdout.strip()
        changed = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "."],
            capture_output=True,
            text=True,
            check=True,
            cwd=package,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return f"{head}-dirty" if changed else head or None


def step_env() -> dict[str, str]:
    """The environment a step runs with: this process's, offline and unbuffered unless it says otherwise."""
    env = dict(os.environ)
    env.setdefault("HF_HUB_OFFLINE", "1")
    env.setdefault("HF_DATASETS_OFFLINE", "1")
    env.setdefault("TOKENIZERS_PARALLELISM", "false")
    env.setdefault("PYTHONUNBUFFERED", "1")  # progress reaches the pipe when it is printed
    return env


class ModuleCommand(list):
    """``[sys.executable, "-m", module, *args]`` as a type of its own, so :func:`run_logged` starts it
    from the fork server by what it is, not by the shape of a list."""

    def __init__(self, module: str, args: Sequence[str]) -> None:
        super().__init__([sys.executable, "-m", module, *(str(a) for a in args)])

    @property
    def module(self) -> str:
        return self[2]

    @property
    def args(self) -> list[str]:
        return self[3:]


def python_module_cmd(module: str, *args: str) -> ModuleCommand:
    """The command ``python -m module *args`` (a list, as :class:`subprocess.Popen` takes it)."""
    return ModuleCommand(module, args)


class ProgressEcho:
    """Feed it a child's output in chunks; it shows the progress lines, one per ``every`` seconds at most.

    A line longer than ``width`` characters is cut (a tqdm bar is about 100, a LeRobot log line 200).
    """

    _LINE_END = re.compile(rb"[\r\n]")
    # terminal control sequences (nested tqdm bars move the cursor with ESC [A): not text to show
    _ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")

    def __init__(self, what: str, every: float = 10.0, width: int = 200) -> None:
        self.what, self.every, self.width = what, float(every), int(width)
        self._pending = b""
        self._last: float | None = None

    def feed(self, chunk: bytes) -> None:
        *lines, self._pending = self._LINE_END.split(self._pending + chunk)
        for raw in lines:
            self._consider(raw)

    def close(self) -> None:
        """The output ended: a last line without a line end counts too."""
        if self._pending:
            self._consider(self._pending)
            self._pending = b""

    def _consider(self, raw: bytes) -> None:
        line = self._ANSI.sub("", raw.decode("utf-8", errors="replace")).strip()
        if not line or not PROGRESS_PATTERN.search(line):
            return
        now = time.monotonic()
        if self._last is not None and now - self._last < self.every:
            return
        self._last = now
        emit(f"    {self.what}: {line[: self.width]}")


def run_logged(cmd: list[str], log_path: str | Path, *, what: str, echo_every: float = 10.0) -> float:
    """Run ``cmd`` with output appended to ``log_path``; return its wall time, raise StepFailed on error.

    Its progress lines are echoed to stdout as well (see :class:`ProgressEcho`, ``echo_every`` seconds
    apart at most); the log gets everything, unchanged.
    """
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    env = step_env()
    echo = ProgressEcho(what, echo_every)
    t0 = time.time()
    with open(log_path, "ab") as log:
        log.write(f"\n$ {' '.join(cmd)}\n".encode())
        log.flush()
        read_fd, write_fd = os.pipe()
        try:
            if isinstance(cmd, ModuleCommand):  # python_module_cmd's
                proc = popen_module(cmd.module, cmd.args, stdout=write_fd, stderr=write_fd, env=env)
            else:
                proc = subprocess.Popen(cmd, stdout=write_fd, stderr=write_fd, env=env)
        except BaseException:
            os.close(read_fd)
            raise
        finally:
            os.close(write_fd)  # the child holds its own copy: the pipe ends when the child does
        output = os.fdopen(read_fd, "rb")
        try:
            while chunk := output.read1(1 << 16):
                log.write(chunk)
                log.flush()
                echo.feed(chunk)
            echo.close()
            returncode = proc.wait()
        finally:  # as subprocess.run: a parent interrupted (Ctrl-C) does not leave the child running
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            output.close()
    wall = time.time() - t0
    if returncode != 0:
        tail = "".join(log_path.read_text(errors="replace").splitlines(keepends=True)[-30:])
        raise StepFailed(f"{what} failed (exit {returncode}); log: {log_path}\n--- last lines ---\n{tail}")
    return wall
