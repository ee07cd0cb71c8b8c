"""``lerobot_normals.launch``: ``python -m`` children from the fork server behave as fresh interpreters.

Each check runs a small module written here, in a working directory of its own, once through the fork
server (a request with the server's environment) and, where it says so, once as the plain subprocess a
request with another environment gets; both must give the same observable result.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from lerobot_normals import launch

PROBE = textwrap.dedent(
    """
    import atexit, json, os, sys
    import probe_state
    probe_state.COUNT += 1  # a module-level global: a fresh process always starts from 0
    atexit.register(lambda: print("atexit ran", flush=True))
    os.write(1, b"c-level stdout\\n")  # what C code writes goes to the same descriptor
    print("to stderr", file=sys.stderr)
    print(json.dumps({"argv": sys.argv[1:], "cwd": os.getcwd(), "path0": sys.path[0], "pid": os.getpid(),
                      "ppid": os.getppid(), "var": os.environ.get("LAUNCH_PROBE"), "count": probe_state.COUNT,
                      "name": __name__}))
    sys.exit(int(os.environ.get("LAUNCH_EXIT", "0")))
    """
)


@pytest.fixture
def probe_dir(tmp_path: Path) -> Path:
    (tmp_path / "launch_probe.py").write_text(PROBE)
    (tmp_path / "probe_state.py").write_text("COUNT = 0\n")
    return tmp_path


def _server_env(**extra: str) -> dict[str, str]:
    """The fork server's environment (it starts with this one if none runs yet), with ``extra``."""
    env = launch.server_env() or dict(os.environ)
    return {**env, **extra}


def _json_line(stdout: str) -> dict:
    import json

    return json.loads(next(line for line in stdout.splitlines() if line.startswith("{")))


needs_forkserver = pytest.mark.skipif(not launch.forkserver_enabled(), reason="no fork server here")


@needs_forkserver
def test_a_forked_child_is_a_fresh_python_m_run(probe_dir):
    env = _server_env()
    runs = [
        launch.run_module("launch_probe", ["--a=1", "b"], env=env, cwd=probe_dir, timeout=120) for _ in "12"
    ]
    assert launch.server_env() == env  # so both ran in the fork server
    seen = []
    for proc in runs:
        assert proc.returncode == 0, proc.stderr
        out = _json_line(proc.stdout)
        assert out["argv"] == ["--a=1", "b"] and out["name"] == "__main__"
        assert out["cwd"] == out["path0"] == str(probe_dir.resolve())
        assert out["count"] == 1  # nothing of the first child's state reaches the second
        assert out["pid"] != os.getpid() and out["ppid"] != os.getpid()  # the server's child, not ours
        assert "c-level stdout" in proc.stdout and "atexit ran" in proc.stdout
        assert proc.stderr.strip() == "to stderr"
        seen.append(out["pid"])
    assert seen[0] != seen[1]


@needs_forkserver
def test_a_script_child_is_a_fresh_python_script_run(probe_dir, tmp_path):
    """``run_script``: ``python SCRIPT`` semantics, the script's directory (not the cwd) first on the path."""
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    env = _server_env()
    script = probe_dir / "launch_probe.py"
    fresh = subprocess.run(
        [sys.executable, str(script), "x"], env=env, cwd=cwd, capture_output=True, text=True, timeout=120
    )
    served = launch.run_script(script, ["x"], env=env, cwd=cwd, timeout=120)
    assert launch.server_env() == env  # so the second ran in the fork server
    for proc in (fresh, served):
        out = _json_line(proc.stdout)
        assert proc.returncode == 0, proc.stderr
        assert out["argv"] == ["x"] and out["name"] == "__main__" and out["count"] == 1
        assert out["path0"] == str(probe_dir.resolve()) and out["cwd"] == str(cwd.resolve())
        assert "atexit ran" in proc.stdout
    assert _json_line(fresh.stdout)["ppid"] == os.getpid() != _json_line(served.stdout)["ppid"]
    assert served.args == [sys.executable, str(script.resolve()), "x"]


@needs_forkserver
def test_the_request_s_environment_and_exit_status_reach_the_child(probe_dir):
    proc = launch.run_module(
        "launch_probe", [], env=_server_env(), cwd=probe_dir, timeout=120
    )  # the server's own environment
    assert _json_line(proc.stdout)["var"] is None
    env = _server_env(LAUNCH_PROBE="x", LAUNCH_EXIT="3")
    child = launch.popen_module("launch_probe", [], stdout=1, stderr=2, env=env, cwd=probe_dir)
    # another environment: a fresh interpreter, since a preloaded module may have read the variable
    assert isinstance(child, subprocess.Popen)
    child.wait(120)
    proc = launch.run_module("launch_probe", [], env=env, cwd=probe_dir, timeout=120)
    assert proc.returncode == 3 and _json_line(proc.stdout)["var"] == "x"


def test_turned_off_it_is_a_plain_subprocess(probe_dir, monkeypatch):
    monkeypatch.setenv("LEROBOT_NORMALS_FORKSERVER", "0")
    assert not launch.forkserver_enabled()
    with open(os.devnull, "wb") as null:
        child = launch.popen_module(
            "launch_probe", [], stdout=null.fileno(), stderr=null.fileno(), cwd=probe_dir
        )
        assert isinstance(child, subprocess.Popen) and child.wait(120) == 0


@needs_forkserver
def test_failures_end_as_in_a_fresh_interpreter(probe_dir):
    (probe_dir / "raises.py").write_text("raise ValueError('bad input: x')\n")
    (probe_dir / "exits.py").write_text("import sys\nsys.exit('a message')\n")
    raised = launch.run_module("raises", [], env=_server_env(), cwd=probe_dir, timeout=120)
    assert raised.returncode == 1 and "ValueError: bad input: x" in raised.stderr
    exited = launch.run_module("exits", [], env=_server_env(), cwd=probe_dir, timeout=120)
    assert exited.returncode == 1 and exited.stderr.strip().endswith("a message")
    missing = launch.run_module("no_such_module_here", [], env=_server_env(), cwd=probe_dir, timeout=120)
    assert missing.returncode == 1 and "No module named no_such_module_here" in missing.stderr


@needs_forkserver
def test_a_child_past_its_timeout_is_killed(probe_dir):
    (probe_dir / "sleeps.py").write_text("import time\nprint('started', flush=True)\ntime.sleep(600)\n")
    with pytest.raises(subprocess.TimeoutExpired):
        launch.run_module("sleeps", [], env=_server_env(), cwd=probe_dir, timeout=3)


def test_run_logged_streams_a_module_step_into_its_log(probe_dir, tmp_path, monkeypatch, capsys):
    """The study's steps: ``python_module_cmd`` through ``run_logged`` (the fork server where allowed)."""
    from lerobot_normals.study.subproc import StepFailed, python_module_cmd, run_logged

    monkeypatch.chdir(probe_dir)
    log = tmp_path / "logs" / "step.log"
    run_logged(python_module_cmd("launch_probe", "--x"), log, what="probe")
    text = log.read_text()
    assert "$ " in text and "to stderr" in text and "c-level stdout" in text and "atexit ran" in text
    assert _json_line(text)["argv"] == ["--x"]
    (probe_dir / "fails.py").write_text("import sys\nprint('last words')\nsys.exit(4)\n")
    with pytest.raises(StepFailed, match="exit 4") as err:
        run_logged(python_module_cmd("fails"), log, what="failing step")
    assert "last words" in str(err.value)
    # a command list of the same shape built by hand is a plain subprocess: only python_module_cmd's
    # ModuleCommand goes to the fork server
    cmd = python_module_cmd("launch_probe")
    assert cmd == [sys.executable, "-m", "launch_probe"] and (cmd.module, cmd.args) == ("launch_probe", [])
    run_logged([sys.executable, "-m", "launch_probe"], log, what="plain")
    assert _json_line(log.read_text().split("$ ")[-1])["ppid"] == os.getpid()


def test_what_imports_set_in_the_environment_does_not_count_as_another_environment():
    """A parent that imported torch or cv2 after starting the server differs from it by what they set."""
    base = {"PATH": "/usr/bin", "HF_HUB_OFFLINE": "1"}
    imported = {
        **base,
        "TORCHINDUCTOR_CACHE_DIR": "/tmp/torchinductor_u",
        "PYGAME_HIDE_SUPPORT_PROMPT": "hide",
        "LD_LIBRARY_PATH": "/venv/lib/python3.12/site-packages/cv2/../../lib64:",
        "TORCH_HOME": "/elsewhere",
    }
    assert launch._strict(imported) == launch._strict(base) == base
    # what a user sets is another environment: an offline flag, a library path of their own
    assert launch._strict({**base, "HF_HUB_OFFLINE": "0"}) != launch._strict(base)
    assert launch._strict({**base, "LD_LIBRARY_PATH": "/opt/cuda/lib64"}) != launch._strict(base)
    assert launch._strict({**imported, "LD_LIBRARY_PATH": "/opt/x:/v/site-packages/cv2/lib"}) == {
        **base,
        "LD_LIBRARY_PATH": "/opt/x",
    }
