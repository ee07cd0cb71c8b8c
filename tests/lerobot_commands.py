"""LeRobot's console commands in tests: ``lerobot-train ARGS`` run as its module, from the fork server.

``lerobot-train`` is a console script that calls ``lerobot.scripts.lerobot_train:main``; ``python -m
lerobot.scripts.lerobot_train`` runs that ``main`` too (the module ends in ``if __name__ == "__main__":
main()``). Run as a module, the command can start from :mod:`lerobot_normals.launch`'s fork server: a new
process, as a fresh interpreter is, without its ~15 CPU-s of imports. :func:`run_lerobot` checks the
console script still names that module's ``main`` (so the module is the command), and runs it with the
study's step environment (:func:`lerobot_normals.study.subproc.step_env`: offline), so every test
command and study step of a pytest worker shares one server. Plugin discovery in a fresh interpreter is
checked by ``tests/test_plugin.py`` with a plain subprocess. :func:`run_lerobot_on_virtual_clock` runs a
command with its control loops on a virtual clock (``tests/robots/virtual_clock_cli.py``, a script, from
the same server).
"""

from __future__ import annotations

import importlib.metadata
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path

from lerobot_normals.launch import run_module, run_script
from lerobot_normals.study.subproc import step_env

__all__ = ["run_lerobot", "run_lerobot_on_virtual_clock", "module_of"]

VIRTUAL_CLOCK_CLI = Path(__file__).parent / "robots" / "virtual_clock_cli.py"


def module_of(command: str) -> str:
    """The module whose ``main`` the console script ``command`` calls (``lerobot-train`` ->
    ``lerobot.scripts.lerobot_train``), checked against the installed entry point."""
    (entry,) = importlib.metadata.entry_points(group="console_scripts", name=command)
    module, _, func = entry.value.partition(":")
    assert func == "main", f"{command} calls {entry.value}, not a module's main"
    return module


def run_lerobot(
    command: str,
    args: Sequence[str],
    *,
    cwd: str | Path,
    env: Mapping[str, str] | None = None,
    timeout: float = 600,
) -> subprocess.CompletedProcess:
    """``command *args`` in ``cwd`` (stdout and stderr captured as text), with ``env`` on top of the
    step environment."""
    return run_module(module_of(command), args, env={**step_env(), **(env or {})}, cwd=cwd, timeout=timeout)


def run_lerobot_on_virtual_clock(
    command: str,
    args: Sequence[str],
    *,
    cwd: str | Path,
    env: Mapping[str, str] | None = None,
    timeout: float = 600,
) -> subprocess.CompletedProcess:
    """``command *args`` as :func:`run_lerobot` runs it, its control loops on the virtual clock of
    ``tests/robots/virtual_clock_cli.py`` (which looks the console script up itself)."""
    return run_script(
        VIRTUAL_CLOCK_CLI, [command, *args], env={**step_env(), **(env or {})}, cwd=cwd, timeout=timeout
    )
