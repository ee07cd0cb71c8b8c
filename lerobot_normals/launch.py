"""Start ``python -m MODULE ARGS`` (or ``python SCRIPT ARGS``) children without paying Python's imports in
every one.

Why: each study step is a process of its own (a fresh interpreter per step: no EGL renderer, dataloader
or memory leaks from one cell into the next, a crash fails one step with its log kept), and so is every
real-command test. Each such child spends its first seconds importing torch, torchvision's ops (which
pull in ``torch._dynamo``), LeRobot's configs and datasets, ``datasets``, transformers and diffusers
before a line of its own work: ``import lerobot.scripts.lerobot_train`` costs 14.7 s user + 1.3 s sys
on the 2-core VM (2026-12-17, shared), about 2-3 CPU-s of it torch alone. A study run pays it once per
step (``make demo``: two encoders' pretraining, data, two trainings, two evaluations), the test suite a
dozen times per worker.

How: the standard library's fork server (``multiprocessing``'s ``forkserver`` start method). A fresh
interpreter is started once per parent process; it imports :data:`PRELOAD` and then forks one child per
request. Each child is a new process, as a fresh ``python -m`` is (its own pid, memory, EGL context and
exit status, nothing of the caller's threads or state), and runs ``MODULE`` as ``__main__`` with the
request's ``sys.argv``, working directory, environment and stdout/stderr file descriptors, then the
interpreter's exit handlers (``atexit``), as an interpreter does at exit. Forking a process that has
imported torch but not touched a GPU is what PyTorch's own DataLoader does on Linux. Measured with
:data:`PRELOAD` (prototype, same VM): ``lerobot-train --help`` 17.4 s for the first child (the
server's imports), then 1.9 s; ``lerobot-eval --help`` 1.6 s.

What differs from a fresh interpreter, and the rule that follows: the modules of :data:`PRELOAD` were
imported in the server, under the server's environment, so a variable read at import time
(``HF_HUB_OFFLINE`` by huggingface_hub, ``OMP_NUM_THREADS`` when libgomp loads) keeps the server's
value. So a request runs in the fork server only if its environment is the one the server was started
with (the first request's), but for the variables of :data:`READ_AT_USE` and :data:`SET_BY_IMPORTS`; any other request runs as a plain :class:`subprocess.Popen`, a
fresh interpreter, as does every request where there is no ``forkserver`` start method (Windows) or
where ``LEROBOT_NORMALS_FORKSERVER=0`` turns it off. Output written by C code goes to the same file
descriptors, as in a fresh process.
"""

from __future__ import annotations

import atexit
import multiprocessing
import multiprocessing.reduction
import os
import runpy
import subprocess
import sys
import tempfile
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = [
    "PRELOAD",
    "READ_AT_USE",
    "ModuleChild",
    "popen_module",
    "popen_script",
    "run_module",
    "run_script",
    "forkserver_enabled",
    "server_env",
]

#: What the fork server imports before it forks: the heavy imports shared by LeRobot's train and eval
#: commands and the study's steps (the commands themselves are not preloaded: ``runpy`` would run a
#: second copy of an imported module as ``__main__``, with a warning a fresh interpreter does not give).
PRELOAD = (
    "torch",
    "torchvision",
    "lerobot.common.train_utils",
    "lerobot.configs.train",
    "lerobot.datasets.lerobot_dataset",
    "lerobot.policies.factory",
    "lerobot.envs.factory",
)

#: Variables a request may set differently from the server's environment: each is read when it is used,
#: not when a module of :data:`PRELOAD` is imported (``TORCH_HOME``: ``torch.hub.get_dir()`` reads it on
#: every call; ``PYTHONUNBUFFERED``: the child sets its stdout's buffering from the request's value).
READ_AT_USE = frozenset({"TORCH_HOME", "PYTHONUNBUFFERED"})

#: Variables that libraries set in ``os.environ`` when they are imported. Measured (2026-12-17): a process
#: started without them that imports torch, LeRobot's train command, the plugin and the xArm sim has
#: ``TORCHINDUCTOR_CACHE_DIR`` (torch) and ``PYGAME_HIDE_SUPPORT_PROMPT`` set, and cv2's wheel directory
#: prepended to ``LD_LIBRARY_PATH``. A parent that has imported those differs from the environment it
#: started the server with by exactly these, which the server's own imports set alike; so they are left
#: out of the comparison (``LD_LIBRARY_PATH`` without its site-packages entries), and the child still
#: gets the request's values.
SET_BY_IMPORTS = frozenset({"TORCHINDUCTOR_CACHE_DIR", "PYGAME_HIDE_SUPPORT_PROMPT"})

_OFF_VAR = "LEROBOT_NORMALS_FORKSERVER"
_lock = threading.Lock()
_server_env: dict[str, str] | None = None  # the environment the fork server was started with


def forkserver_enabled() -> bool:
    """True where this platform has the fork server and ``LEROBOT_NORMALS_FORKSERVER`` is not ``0``."""
    return os.environ.get(_OFF_VAR, "1") != "0" and "forkserver" in multiprocessing.get_all_start_methods()


def server_env() -> dict[str, str] | None:
    """The environment the fork server was started with (a request must match it), None before then."""
    return None if _server_env is None else dict(_server_env)


def _rebuild_fd(dup) -> int:
    return dup.detach()


class _PassFd:
    """A file descriptor handed to the fork server's child (``multiprocessing.reduction.DupFd``)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self):
        return _rebuild_fd, (multiprocessing.reduction.DupFd(self.fd),)


def _child_main(
    target: tuple[str, str], args: list[str], env: dict[str, str], cwd: str, out_fd: int, err_fd: int
) -> None:
    """In the forked child: become ``python -m MODULE *args`` (``target = ("module", MODULE)``) or
    ``python SCRIPT *args`` (``("path", SCRIPT)``) in ``cwd`` with ``env``, output on the fds."""
    kind, name = target
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(out_fd, 1)
    os.dup2(err_fd, 2)
    for fd in {out_fd, err_fd} - {1, 2}:
        os.close(fd)
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    # ``python -m`` puts the working directory first on the path, ``python SCRIPT`` the script's directory
    sys.path[0:1] = [cwd if kind == "module" else str(Path(name).parent)]
    # a fresh interpreter's stdout is unbuffered exactly when the request's PYTHONUNBUFFERED is set
    sys.stdout.reconfigure(write_through=bool(env.get("PYTHONUNBUFFERED")))
    sys.argv = [name, *args]
    try:
        if kind == "module":
            runpy.run_module(name, run_name="__main__", alter_sys=True)
        else:
            runpy.run_path(name, run_name="__main__")
    finally:
        try:
            atexit._run_exitfuncs()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()


class ModuleChild:
    """A child started by the fork server, with the part of :class:`subprocess.Popen`'s API callers use."""

    def __init__(self, process: multiprocessing.process.BaseProcess, args: list[str]) -> None:
        self._process = process
        self.pid = process.pid
        # the command it stands for: [sys.executable, "-m", module, *args] or [sys.executable, script, *args]
        self.args = args

    @property
    def returncode(self) -> int | None:
        return self._process.exitcode

    def poll(self) -> int | None:
        return self._process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self._process.join(timeout)
        if self._process.exitcode is None:
            raise subprocess.TimeoutExpired(self.args, timeout)
        return self._process.exitcode

    def kill(self) -> None:
        self._process.kill()


def _use_server(env: dict[str, str]) -> bool:
    """Whether a request with ``env`` may run in the fork server (starting it with ``env`` if none runs)."""
    global _server_env
    if not forkserver_enabled():
        return False
    with _lock:
        if _server_env is None:
            import multiprocessing.forkserver as forkserver

            forkserver.set_forkserver_preload(list(PRELOAD))
            saved = dict(os.environ)
            os.environ.clear()
            os.environ.update(env)
            try:  # the server inherits the environment it is started under
                forkserver.ensure_running()
            finally:
                os.environ.clear()
                os.environ.update(saved)
            _server_env = dict(env)
        return _strict(env) == _strict(_server_env)


def _strict(env: Mapping[str, str]) -> dict[str, str]:
    """The part of ``env`` a request must share with the server (module docstring)."""
    out = {k: v for k, v in env.items() if k not in READ_AT_USE and k not in SET_BY_IMPORTS}
    if "LD_LIBRARY_PATH" in out:
        kept = [d for d in out.pop("LD_LIBRARY_PATH").split(os.pathsep) if d and "site-packages" not in d]
        if kept:
            out["LD_LIBRARY_PATH"] = os.pathsep.join(kept)
    return out


def popen_module(
    module: str,
    args: Sequence[str],
    *,
    stdout: int,
    stderr: int,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike | None = None,
) -> ModuleChild | subprocess.Popen:
    """Start ``python -m module *args`` with its stdout and stderr on the file descriptors given.

    ``env`` defaults to this process's environment, ``cwd`` to its working directory. A fork-server
    child when the rules of this module allow, else a :class:`subprocess.Popen` of ``sys.executable``.
    The caller closes its copies of ``stdout``/``stderr`` when it no longer needs them.
    """
    return _popen(("module", module), args, stdout=stdout, stderr=stderr, env=env, cwd=cwd)


def popen_script(
    script: str | os.PathLike,
    args: Sequence[str],
    *,
    stdout: int,
    stderr: int,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike | None = None,
) -> ModuleChild | subprocess.Popen:
    """:func:`popen_module` for ``python script *args`` (the script's directory first on ``sys.path``)."""
    script = str(Path(script).resolve())
    return _popen(("path", script), args, stdout=stdout, stderr=stderr, env=env, cwd=cwd)


def _popen(
    target: tuple[str, str],
    args: Sequence[str],
    *,
    stdout: int,
    stderr: int,
    env: Mapping[str, str] | None,
    cwd: str | os.PathLike | None,
) -> ModuleChild | subprocess.Popen:
    env = dict(os.environ if env is None else env)
    cwd = str(Path(cwd if cwd is not None else os.getcwd()).resolve())
    args = [str(a) for a in args]
    kind, name = target
    head = ["-m", name] if kind == "module" else [name]
    cmd = [sys.executable, *head, *args]
    if not _use_server(env):
        return subprocess.Popen(cmd, stdout=stdout, stderr=stderr, env=env, cwd=cwd)
    ctx = multiprocessing.get_context("forkserver")
    fds = (_PassFd(stdout), _PassFd(stderr))
    process = ctx.Process(
        target=_child_main, args=(target, args, env, cwd, *fds), name=" ".join(["python", *head])
    )
    process.start()
    return ModuleChild(process, cmd)


def run_module(
    module: str,
    args: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike | None = None,
    timeout: float | None = None,
) -> subprocess.CompletedProcess:
    """Run ``python -m module *args`` to its end, as ``subprocess.run(..., capture_output=True, text=True)``.

    Output goes through temporary files (a full pipe cannot stall the child); a child still running at
    ``timeout`` is killed and :class:`subprocess.TimeoutExpired` raised, as ``subprocess.run`` does.
    """
    return _run(popen_module, module, args, env=env, cwd=cwd, timeout=timeout)


def run_script(
    script: str | os.PathLike,
    args: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike | None = None,
    timeout: float | None = None,
) -> subprocess.CompletedProcess:
    """:func:`run_module` for ``python script *args``."""
    return _run(popen_script, script, args, env=env, cwd=cwd, timeout=timeout)


def _run(popen, target, args, *, env, cwd, timeout) -> subprocess.CompletedProcess:
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = popen(target, args, stdout=out.fileno(), stderr=err.fileno(), env=env, cwd=cwd)
        try:
            returncode = proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise
        texts = []
        for f in (out, err):
            f.seek(0)
            texts.append(f.read().decode("utf-8", errors="replace"))
    return subprocess.CompletedProcess(proc.args, returncode, *texts)
