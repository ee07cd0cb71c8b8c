"""Kill a child process at a chosen moment: the crash-safety tests' one way to SIGKILL a writer mid-job."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable


def sigkill_when(
    proc: subprocess.Popen,
    ready: Callable[[], bool],
    *,
    what: str,
    timeout_s: float,
    poll_s: float,
    wait_s: float = 30.0,
) -> None:
    """Poll ``ready()`` every ``poll_s``, then SIGKILL ``proc`` and assert it died of that signal.

    Fails if ``proc`` exits on its own first (it finished, or failed, before the moment to test) or if
    ``ready()`` stays false for ``timeout_s``; a ``proc`` left running by a failure is killed.
    """
    try:
        deadline = time.monotonic() + timeout_s
        while not ready():
            assert proc.poll() is None, f"{what} exited before it could be killed"
            assert time.monotonic() < deadline, f"{what}: not ready to be killed within {timeout_s} s"
            time.sleep(poll_s)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=wait_s)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
