"""Run a LeRobot console script (``lerobot-record``, ``lerobot-rollout``) with its control loops on a virtual clock.

Usage: ``python tests/robots/virtual_clock_cli.py lerobot-record --robot.type=xarm ...``

LeRobot's loops pace themselves with ``time.perf_counter()`` and ``precise_sleep(period - dt)``. Here
``precise_sleep`` sleeps no wall time: it adds its argument to an offset that the loops'
``perf_counter`` includes. Every loop iteration still does all its real work, timed by the real clock,
and the loop sees exactly the timeline it would have seen in real time (same number of frames, same
durations), without waiting out the idle part of each period. Why: the CLI tests run the real entry
points end to end on the simulator, whose steps take a fraction of the 6 Hz period; sleeping the rest
adds seconds per test and tests nothing.

The entry point is the installed console script's own function (looked up by name in the
``console_scripts`` entry points), so everything but the clock is the real CLI. Patching is explicit
and fails loudly if LeRobot moves a loop (a module or attribute named below no longer exists).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import sys
import threading
import time
import types

# The modules whose control loops read time.perf_counter() and call precise_sleep (lerobot 0.6).
LOOP_MODULES = (
    "lerobot.scripts.lerobot_record",
    "lerobot.rollout.strategies.base",
    "lerobot.rollout.strategies.core",
)


class VirtualClock:
    """Real ``perf_counter`` plus the total of all sleeps skipped so far."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.slept = 0.0

    def perf_counter(self) -> float:
        with self._lock:
            return time.perf_counter() + self.slept

    def precise_sleep(self, seconds: float, *args, **kwargs) -> None:
        with self._lock:
            self.slept += max(float(seconds), 0.0)


def install(clock: VirtualClock) -> None:
    shim = types.SimpleNamespace(
        **{name: getattr(time, name) for name in dir(time) if not name.startswith("_")}
    )
    shim.perf_counter = clock.perf_counter
    for name in LOOP_MODULES:
        module = importlib.import_module(name)
        for attr in ("time", "precise_sleep"):
            if not hasattr(module, attr):
                raise RuntimeError(
                    f"{name} has no attribute {attr!r}: LeRobot moved its control loop; update LOOP_MODULES in "
                    f"{__file__}"
                )
        module.time = shim
        module.precise_sleep = clock.precise_sleep


def main(argv: list[str]) -> int:
    if not argv:
        raise SystemExit(f"usage: python {__file__} <console script, e.g. lerobot-record> [args...]")
    name, args = argv[0], argv[1:]
    (entry,) = [e for e in importlib.metadata.entry_points(group="console_scripts") if e.name == name] or [
        None
    ]
    if entry is None:
        raise SystemExit(f"{name!r} is not an installed console script")
    clock = VirtualClock()
    install(clock)
    sys.argv = [name, *args]
    try:
        result = entry.load()()
    finally:
        print(f"virtual clock: skipped {clock.slept:.2f} s of sleeping", file=sys.stderr)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
