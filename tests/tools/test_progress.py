"""Progress of long commands: plain lines when stderr is not a terminal, nothing when quiet, never a log record."""
from __future__ import annotations

import io
import logging

import pytest

from orchestrate import api, cli, progress
from orchestrate.reports import runner as chapter


@pytest.fixture
def shown():
    """Progress on, as the command line turns it on, onto a stream that is not a terminal."""
    stream = io.StringIO()
    progress.configure(True, stream)
    yield stream
    progress.configure(False)


def test_lines_name_the_task_what_is_done_and_the_note(shown, monkeypatch):
    clock = iter([0.0, 0.0, 0.5, 1.2, 1.3, 5.0])  # started, then one reading per update
    monkeypatch.setattr(progress.time, "monotonic", lambda: next(clock))
    with progress.task(4, "report ch9", "runs") as bar:
        bar.update(0, note="a")  # t = 0: the first line
        bar.update(1, note="b")  # t = 0.5: within the interval, no line
        bar.update(1)            # t = 1.2: a line
        bar.update(1)            # t = 1.3: none
        bar.update(1)            # t = 5.0: done: the last line, always
    assert shown.getvalue().splitlines() == ["report ch9: 0/4 runs (0 %) a", "report ch9: 2/4 runs (50 %) b",
                                             "report ch9: 4/4 runs (100 %) b"]


def test_a_task_with_a_delay_says_nothing_when_it_ends_sooner(shown):
    with progress.task(10.0, "run x", "s simulated", delay=60.0) as bar:
        bar.set(10.0)
    assert shown.getvalue() == ""


def test_nothing_unless_turned_on_and_nothing_when_quiet(capsys):
    progress.configure(False)
    with progress.task(2, "sweep", "runs") as bar:
        bar.update(2)
    assert capsys.readouterr().err == ""
    assert cli.main(["--quiet", "list"]) == 0 and not progress.enabled()
    assert capsys.readouterr().err == ""


def test_a_run_shows_simulated_time_and_no_warning_record(shown, monkeypatch, caplog):
    monkeypatch.setattr(api, "RUN_PROGRESS_DELAY", 0.0)
    with caplog.at_level(logging.INFO, logger="orchestrate"):
        api.simulate("ch2-p2p-pid", stop_time=4.0, backend="core")
    lines = shown.getvalue().splitlines()
    # 10000 rows: the master tells the progress at row 8192 (3.2768 s), then the run's end
    assert lines == ["run ch2-p2p-pid: 3.277/4 s simulated (82 %)", "run ch2-p2p-pid: 4/4 s simulated (100 %)"]
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_a_report_shows_each_run_and_logs_no_warning(shown, caplog, tmp_path):
    chap = chapter.Chapter("chX", "test", runs=(chapter.RunSpec("ch2-p2p-pid", "PID", "nominal"),
                                                chapter.RunSpec("ch2-p2p-pid", "PID", "heavy", {"plant": {"m": 4.0}},
                                                                variant="heavy")))
    with caplog.at_level(logging.INFO, logger="orchestrate"):
        outs = chapter.run_all(chap, tmp_path, api.RunOptions(stop_time=0.05, backend="core"))
    assert set(outs) == {"ch2-p2p-pid", "ch2-p2p-pid+heavy"}
    lines = shown.getvalue().splitlines()
    assert lines[0] == "report chX: 0/2 runs (0 %) ch2-p2p-pid" and lines[-1].startswith("report chX: 2/2 runs (100 %)")
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
