"""Progress on the console: the study's line per stage per cell, its time-left estimate, the step echo.

The study runs with the fake steps of test_study_resume.py, each moving a fake clock by the seconds it
"takes", so the durations, elapsed times and estimates in the lines are exact numbers; ``run_logged``
runs a real child process that prints LeRobot-like progress between other output.
"""

from __future__ import annotations

import re
import sys

import pytest

from lerobot_normals.progress import PROGRESS_PATTERN, format_duration, loop_line, loop_time_left, time_left
from lerobot_normals.study import data, evaluate, runner, train
from lerobot_normals.study import pretrain as study_pretrain
from lerobot_normals.study.subproc import StepFailed, run_logged
from tests.study import test_study_resume as resume


@pytest.fixture
def timed_fake(monkeypatch):
    """The resume tests' fake steps, each advancing the progress clock by the wall time it returns."""
    steps = resume.FakeSteps()
    clock = [0.0]

    def step(cmd, log_path, *, what):
        wall = steps(cmd, log_path, what=what)
        clock[0] += wall
        return wall

    for module in (data, study_pretrain, train, evaluate):
        monkeypatch.setattr(module, "run_logged", step)
    monkeypatch.setattr(runner, "_progress_clock", lambda: clock[0])
    return steps


def _lines(out: str) -> list[str]:
    return [line for line in out.splitlines() if line.startswith("[cell ")]


def test_time_left_is_the_mean_of_each_kind_times_its_pending_count() -> None:
    durations = {"data": [60.0], "train": [100.0, 200.0], "eval": [10.0]}
    assert time_left(durations, {"data": 0, "train": 2, "eval": 3}) == pytest.approx(150 * 2 + 10 * 3)
    assert time_left(durations, {"data": 0, "train": 0, "eval": 0}) == 0.0
    assert time_left(durations, {"pretrain": 1, "train": 1}) is None  # no pretraining ran yet
    assert time_left({"pretrain": [5.0]}, {"pretrain": 0, "train": 0}) == 0.0
    assert loop_time_left(30.0, 3, 10) == pytest.approx(70.0)
    assert loop_time_left(0.0, 0, 10) is None
    assert [format_duration(s) for s in (45, 126, 5400)] == ["45 s", "2.1 min", "1.5 h"]
    line = loop_line("generate: episode", 3, 10, 30.0, "40 frames")
    assert line == "generate: episode 3/10 (40 frames), elapsed 30 s, about 70 s left"
    # a resumed run (4 steps done before it) estimates from its own 2 steps in 10 s
    assert loop_line("step", 6, 10, 10.0, started_at=4).endswith("about 20 s left")
    assert PROGRESS_PATTERN.search(line) and not PROGRESS_PATTERN.search("INFO loading 3/4 shards")


def test_study_prints_each_stage_of_each_cell_and_reused_on_rerun(tmp_path, timed_fake, capsys) -> None:
    cfg = resume._cfg(tmp_path)  # 4 cells: rgb/late x noaug/aug, 2 datasets (train, greenscreen)
    runner.run_study(cfg)
    lines = _lines(capsys.readouterr().out)
    done = [line for line in lines if " done in " in line]
    # data for the 2 datasets, train and eval for each of the 4 cells; each announced before it runs
    assert [re.search(r"(\w+) done in", line).group(1) for line in done].count("data") == 2
    assert sum(" train done in " in line for line in done) == 4
    assert sum(" eval done in " in line for line in done) == 4
    assert len([line for line in lines if line.endswith(" ...")]) == len(done) == 10
    assert {re.match(r"\[cell (\d)/4\]", line).group(1) for line in lines} == {"1", "2", "3", "4"}
    first = [line for line in lines if line.startswith("[cell 1/4] plug_in_socket/rgb-noaug/seed0: ")]
    assert first[1].endswith("data done in 60 s (elapsed 60 s, time left unknown yet)")  # no train ran yet
    # after cell 1: 1 dataset (60 s each), 3 trainings (300 s) and 3 evals (85 s) to do
    assert first[-1].endswith(
        f"eval done in 85 s (elapsed 7.4 min, about {format_duration(60 + 3 * 300 + 3 * 85)} left)"
    )
    assert lines[-1].startswith("[cell 4/4]")
    assert lines[-1].endswith("about 0 s left)")
    reused_now = [line for line in lines if line.endswith(" reused")]
    assert len(reused_now) == 2  # the datasets of cells 3 and 4 were made by cells 1 and 2

    timed_fake.calls.clear()
    runner.run_study(cfg)
    again = _lines(capsys.readouterr().out)
    assert timed_fake.calls == []
    assert len(again) == 4 * 3 and all(line.endswith(" reused") for line in again)
    assert {line.rsplit(": ", 1)[1] for line in again} == {"data reused", "train reused", "eval reused"}


def test_a_pretraining_study_has_a_pretrain_line_per_cell(tmp_path, timed_fake, capsys) -> None:
    cfg = resume._cfg(tmp_path)
    cfg.grid.augs = [False]
    cfg.train.pretrain = "byol"
    runner.run_study(cfg)
    lines = _lines(capsys.readouterr().out)
    pretrain = [line for line in lines if ": pretrain " in line and not line.endswith(" ...")]
    # rgb pretrains its RGB encoder; late reuses it and pretrains a normal one (both in one stage)
    assert [line.split(": ", 1)[1].split(" (")[0] for line in pretrain] == [
        "pretrain done in 2.0 min",
        "pretrain done in 2.0 min",
    ]
    assert timed_fake.calls.count("pretrain plug_in_socket/rgb-noaug/seed0 rgb") == 1
    runner.run_study(cfg)
    assert sum(line.endswith("pretrain reused") for line in _lines(capsys.readouterr().out)) == 2


def test_a_failed_stage_says_so_and_the_study_goes_on(tmp_path, monkeypatch, capsys) -> None:
    def fail(cmd, log_path, *, what):
        raise StepFailed(f"{what} failed (exit 1); log: {log_path}")

    for module in (data, study_pretrain, train, evaluate):
        monkeypatch.setattr(module, "run_logged", fail)
    cfg = resume._cfg(tmp_path)
    cfg.grid.fusions, cfg.grid.augs = ["rgb"], [False]
    runner.run_study(cfg)
    lines = _lines(capsys.readouterr().out)
    assert lines[-1].startswith("[cell 1/1] plug_in_socket/rgb-noaug/seed0: data FAILED after ")


CHILD = r"""
import sys, time
out = sys.stdout
out.write("loading things\n")
out.write("INFO 2026-12-17 lerobot_train.py:380 step:10 smpl:40 ep:1 epch:0.10 loss:0.512\n")
out.flush()
sys.stderr.write("Stepping through eval batches:  50%|#####     | 1/2\r")
sys.stderr.write("Stepping through eval batches: 100%|##########| 2/2\x1b[A\n")
out.write("done\n")
sys.exit(int(sys.argv[1]))
"""


def test_run_logged_keeps_the_whole_log_and_echoes_progress_lines(tmp_path, capsys) -> None:
    log = tmp_path / "step.log"
    run_logged([sys.executable, "-c", CHILD, "0"], log, what="train x", echo_every=0.0)
    echoed = capsys.readouterr().out.splitlines()
    assert echoed == [
        "    train x: INFO 2026-12-17 lerobot_train.py:380 step:10 smpl:40 ep:1 epch:0.10 loss:0.512",
        "    train x: Stepping through eval batches:  50%|#####     | 1/2",
        "    train x: Stepping through eval batches: 100%|##########| 2/2",
    ]
    text = log.read_bytes().decode()
    assert "loading things\n" in text and "done\n" in text
    assert "| 1/2\rStepping through eval batches: 100%" in text  # the log keeps tqdm's bytes as they were

    # rate-limited: one progress line per echo_every seconds at most
    run_logged([sys.executable, "-c", CHILD, "0"], log, what="train x", echo_every=3600.0)
    assert len(capsys.readouterr().out.splitlines()) == 1
    with pytest.raises(StepFailed, match=r"(?s)eval y failed \(exit 3\); log: .*step\.log.*done"):
        run_logged([sys.executable, "-c", CHILD, "3"], log, what="eval y")
