"""Console progress for the long jobs (study, ``generate``, ``pretrain``): elapsed time and time left.

Why: a study runs for many minutes with every step's output going to a log file, and ``generate`` or
``pretrain`` log through ``logging`` only; the user should see where a job is and how long it still
takes. Contract:

* :func:`loop_line` is the one progress line of a loop of ``n`` equal items (episodes, steps), its time
  left the mean time per item so far times the items left (:func:`loop_time_left`).
* :func:`time_left` estimates a job of unequal stages (data, pretrain, train, eval) from the stages of
  each kind finished so far; see there.
* :data:`PROGRESS_PATTERN` matches the progress lines of LeRobot's tools (``lerobot-train``'s
  ``step:... loss:...`` lines, tqdm bars) and of :func:`loop_line`, so a parent that logs a child's
  output can show those lines on its console (``study.subproc.run_logged``).

Lines are printed to stdout with ``flush=True`` (a child's stdout is a pipe, block buffered otherwise).
"""

from __future__ import annotations

import re
import sys
from collections.abc import Mapping, Sequence

__all__ = [
    "PROGRESS_PATTERN",
    "format_duration",
    "loop_time_left",
    "loop_line",
    "time_left",
    "describe_left",
    "emit",
]

#: A progress line of lerobot-train (``step:200 smpl:1K ... loss:0.123``), a tqdm bar (``40%|####``,
#: ``3/10 [00:02<00:05, 1.2it/s]``) or :func:`loop_line` (``... about 2.0 min left``).
PROGRESS_PATTERN = re.compile(r"\bstep:\s*\d|\d+%\||\[\d+:\d+<|\d+/\d+\b.*\b(left|unknown)\b")


def format_duration(seconds: float) -> str:
    """``45 s``, ``2.1 min`` or ``1.5 h``: precise enough for a progress line, short enough to read."""
    seconds = max(float(seconds), 0.0)
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def loop_time_left(elapsed: float, done: int, total: int) -> float | None:
    """Seconds left of ``total`` equal items when ``done`` took ``elapsed``: the mean item time times
    the items left; None before the first item is done (nothing to estimate from)."""
    if done <= 0:
        return None
    return elapsed / done * max(total - done, 0)


def describe_left(seconds: float | None) -> str:
    """``about 2.0 min left``, or ``time left unknown yet`` for None."""
    return "time left unknown yet" if seconds is None else f"about {format_duration(seconds)} left"


def loop_line(what: str, done: int, total: int, elapsed: float, detail: str = "", started_at: int = 0) -> str:
    """``generate: episode 3/10 (54 frames), elapsed 1.2 min, about 2.8 min left``.

    ``started_at``: items done before this run began (a resumed run); ``elapsed`` is this run's time,
    so the rate counts this run's items only.
    """
    detail = f" ({detail})" if detail else ""
    left = describe_left(loop_time_left(elapsed, done - started_at, total - started_at))
    return f"{what} {done}/{total}{detail}, elapsed {format_duration(elapsed)}, {left}"


def time_left(durations: Mapping[str, Sequence[float]], pending: Mapping[str, int]) -> float | None:
    """Seconds left of a job of stages of several kinds, estimated from the stages finished so far.

    ``durations[kind]``: the wall times of the stages of that kind that ran (reused ones are not
    counted: they cost nothing and say nothing about the next one); ``pending[kind]``: how many stages
    of that kind are still to run. The estimate is the sum over kinds of the mean duration of the kind
    times its pending count: each kind (data, pretrain, train, eval) has its own cost, and one kind's
    stages cost about the same as each other (same steps, same episodes). None when a kind has pending
    stages but none has run yet: there is nothing to estimate its cost from.
    """
    total = 0.0
    for kind, n in pending.items():
        if n <= 0:
            continue
        done = durations.get(kind) or ()
        if not done:
            return None
        total += sum(done) / len(done) * n
    return total


def emit(line: str) -> None:
    """Print one progress line on the console (stdout, flushed at once)."""
    print(line, file=sys.stdout, flush=True)
