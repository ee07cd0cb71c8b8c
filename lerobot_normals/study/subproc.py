"""Run one study step in a child process, its output going to a log file kept next to the artefact."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["StepFailed", "run_logged", "python_module_cmd", "source_commit"]


class StepFailed(RuntimeError):
    """A step's subprocess exited non-zero; the message carries the log's tail."""


def source_commit() -> str | None:
    """The git commit of the code a step runs, ``-dirty`` when the package has uncommitted changes.

    Only the package's own files count (a README edit does not make a run dirty); None outside git.
    """
    package = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short=7", "HEAD"], capture_output=True, text=True,
                              check=True, cwd=package).stdout.strip()
        changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "."],
                                 capture_output=True, text=True, check=True, cwd=package).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return f"{head}-dirty" if changed else head or None


def python_module_cmd(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def run_logged(cmd: list[str], log_path: str | Path, *, what: str) -> float:
    """Run ``cmd`` with output appended to ``log_path``; return its wall time, raise StepFailed on error."""
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault("HF_HUB_OFFLINE", "1")
    env.setdefault("HF_DATASETS_OFFLINE", "1")
    env.setdefault("TOKENIZERS_PARALLELISM", "false")
    t0 = time.time()
    with open(log_path, "a") as log:
        log.write(f"\n$ {' '.join(cmd)}\n")
        log.flush()
        proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, check=False)
    wall = time.time() - t0
    if proc.returncode != 0:
        tail = "".join(log_path.read_text(errors="replace").splitlines(keepends=True)[-30:])
        raise StepFailed(f"{what} failed (exit {proc.returncode}); log: {log_path}\n--- last lines ---\n{tail}")
    return wall
