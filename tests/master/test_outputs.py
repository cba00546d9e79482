"""Output folders and files that stay whole: one writer per folder (a lock), rows written whole, a full disk
or an unusable folder named as such (exit 1 during a run, exit 2 before it, never a traceback), a run's
files moved in place only when it ends (an earlier run's results are never mixed with or replaced by a
failed run's), the FMU extractions of killed processes removed, and the tuning's inputs checked up front."""
from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrate import outputs
from orchestrate.cli import main

SWEEP = """
description = "output test sweep"
scenario = "ch2-p2p-pid"
stop_time = 0.1
backend = "core"
[grid]
"plant.m" = [2.0, 3.0, 4.0, 5.0]
"""
TUNE = ["tune", "ch2-p2p-sdcarc", "--trials", "2", "--stop-time", "0.2", "--workers", "1", "--no-progress"]


def cli(capsys, *args: str) -> tuple[int, str]:
    code = main(list(args))
    return code, capsys.readouterr().err


def whole_rows(path: Path) -> list[list[str]]:
    """The rows of a CSV file, checked whole: it ends with a newline and every row has the header's width."""
    text = path.read_text()
    assert text == "" or text.endswith("\n"), "a cut last row"
    table = list(csv.reader(text.splitlines()))
    assert all(len(r) == len(table[0]) for r in table), "a row of another width"
    return table


@pytest.fixture
def tiny_disk(tmp_path):
    """A 2 MB tmpfs (we are root in CI and here); skipped where mounting is not allowed."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(disk: Path, leave: int = 0) -> None:
    """Fill ``disk`` up to ``leave`` bytes."""
    st = os.statvfs(disk)
    free = st.f_bavail * st.f_frsize
    with open(disk / "filler", "wb") as f:
        f.write(b"\0" * max(0, free - leave))


# -- one writer per output folder ------------------------------------------------------------------------

@pytest.mark.parametrize("command", ["run", "sweep", "tune"])
def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys, command):
    out = tmp_path / "o"
    out.mkdir()
    spec = tmp_path / "two.toml"
    spec.write_text(SWEEP)
    argv = {"run": ["run", "ch2-p2p-pid", "--backend", "core", "--stop-time", "0.01"],
            "sweep": ["sweep", str(spec), "--executor", "processes", "--workers", "1", "--no-progress"],
            "tune": TUNE}[command]
    with outputs.locked(out, "sweep other"):
        code, err = cli(capsys, *argv, "--out", str(out))
    assert code == 2 and f"the output folder {out} is in use by process {os.getpid()} (sweep other)" in err, err
    assert "Traceback" not in err
    assert not (out / "results.csv").exists() and not (out / "trials.csv").exists()


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / outputs.LOCK_NAME).write_text(json.dumps({"pid": 2**22 + 1, "command": "run killed"}))
    code, err = cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--stop-time", "0.01", "--out", str(out))
    assert code == 0, err
    assert json.loads((out / "metrics.json").read_text())["steps"] == 25


def test_two_sweeps_started_together_into_one_folder(tmp_path):
    """Both with --executor processes: one runs the sweep, the other is refused (exit 2) naming the folder;
    the table holds each grid point once, whole."""
    spec = tmp_path / "two.toml"
    spec.write_text(SWEEP)
    out = tmp_path / "o"
    argv = [sys.executable, "-m", "orchestrate.cli", "sweep", str(spec), "--executor", "processes", "--workers",
            "2", "--no-progress", "--out", str(out)]
    procs = [subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [p.communicate(timeout=300) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], results
    refused = next(err for p, (_, err) in zip(procs, results) if p.returncode == 2)
    assert f"the output folder {out} is in use by process" in refused and "Traceback" not in refused
    table = whole_rows(out / "results.csv")
    assert len(table) == 5 and len({r[0] for r in table[1:]}) == 4
    assert all(len(r[0]) == 12 for r in table[1:])


# -- resumed rows are checked ---------------------------------------------------------------------------

def test_a_spliced_row_is_refused_on_resume(tmp_path, capsys):
    spec = tmp_path / "two.toml"
    spec.write_text(SWEEP)
    out = tmp_path / "o"
    sweep = ["sweep", str(spec), "--executor", "processes", "--workers", "1", "--no-progress", "--out", str(out)]
    assert cli(capsys, *sweep)[0] == 0
    lines = (out / "results.csv").read_text().splitlines(keepends=True)
    lines[2] = "a" + lines[2]  # a 13-character run id, as two writers splicing their rows made
    (out / "results.csv").write_text("".join(lines))
    code, err = cli(capsys, *sweep)
    assert code == 2 and "results.csv line 3 (run_id 'a" in err and "not a run id (12 hex digits)" in err, err
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["ok"] == 4 and summary["runs"] == 4


@pytest.mark.parametrize("column,value,needle", [
    ("objective", "nan", "objective = 'nan': allowed a finite number >= 0 (the file was edited)"),
    ("nominal.eM_um", "-5", "nominal.eM_um = '-5': allowed a finite number >= 0"),
])
def test_edited_trials_are_refused_on_resume_naming_the_row(tmp_path, capsys, column, value, needle):
    out = tmp_path / "t"
    assert cli(capsys, *TUNE, "--out", str(out))[0] == 0
    with open(out / "trials.csv", newline="") as f:
        table = list(csv.DictReader(f))
    ok = next(i for i, r in enumerate(table) if r["status"] == "ok")
    table[ok][column] = value
    with open(out / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    code, err = cli(capsys, *TUNE, "--out", str(out))
    assert code == 2 and f"trials.csv line {ok + 2} (run_id '{table[ok]['run_id']}'): {needle}" in err, err
    assert "Traceback" not in err


@pytest.mark.parametrize("name,content,needle", [
    ("trials.csv", b"run_id,trial\n\xff\xfe\n", "trials.csv: not a UTF-8 text file (invalid start byte at byte 13)"),
    ("trials.csv", b"run_id,trial\n" + b"x" * (200 << 10) + b",1\n", "trials.csv line 2: not a results table (field "
     "larger than field limit (131072))"),
    ("tune.json", b"{not json", "tune.json: not a JSON file written by orchestrate"),
    ("tune.json", b"[1, 2]", "tune.json: holds a JSON list, not the object orchestrate writes"),
], ids=["trials-not-utf8", "trials-long-field", "tune-not-json", "tune-list"])
def test_an_unreadable_file_of_the_tuning_is_named_on_resume(tmp_path, capsys, name, content, needle):
    out = tmp_path / "t"
    assert cli(capsys, *TUNE, "--out", str(out))[0] == 0
    (out / name).write_bytes(content)
    code, err = cli(capsys, *TUNE, "--out", str(out))
    assert code == 2 and needle in err and "Traceback" not in err, err


# -- the tuning's inputs checked before any trial --------------------------------------------------------

@pytest.mark.parametrize("argv,needle", [
    (["--seed", "-1"], "tune seed = -1: allowed an integer in [0, 4294967295]"),
    (["--seed", "4294967296"], "tune seed = 4294967296: allowed an integer in [0, 4294967295]"),
    (["--stop-time", "1e300"], "tune --stop-time: stop_time / step_size = 2.5e+303 steps: allowed at most 1e+09"),
    (["--stop-time", "1e-5"], "tune --stop-time: step_size = 0.0004 s is longer than stop_time = 1e-05 s"),
    (["--stop-time", "nan"], "tune stop_time = nan s: must be a finite number > 0"),
    (["--backend", "fmu", "--fmu-dir", "/nonexistent"], "tune --fmu-dir /nonexistent: no such folder"),
    (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler tcp://127.0.0.1:1: no Dask scheduler reachable there"),
    (["--scheduler", "nowhere"], "--scheduler 'nowhere': expected a Dask scheduler address tcp://HOST:PORT"),
])
def test_tune_input_every_trial_would_fail_on_is_refused_up_front(tmp_path, capsys, argv, needle):
    code, err = cli(capsys, *TUNE, "--out", str(tmp_path / "t"), *argv)
    assert code == 2 and needle in err and "Traceback" not in err, err
    assert not (tmp_path / "t" / "trials.csv").exists()


# -- unusable output folders, before anything runs -------------------------------------------------------

@pytest.fixture
def read_only(tmp_path):
    """A read-only folder (a read-only tmpfs: root writes through permission bits)."""
    mnt = tmp_path / "ro"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(mnt)],
                      capture_output=True).returncode:
        mnt.chmod(0o555)
        if os.access(mnt, os.W_OK):
            pytest.skip("no read-only folder can be made here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False, capture_output=True)


@pytest.mark.parametrize("command", ["run", "sweep", "tune", "export", "identify", "report"])
@pytest.mark.parametrize("where", ["file", "proc", "read-only"])
def test_an_unusable_output_is_refused_before_the_run(tmp_path, capsys, request, command, where):
    spec = tmp_path / "two.toml"
    spec.write_text(SWEEP)
    if where == "file":
        base = tmp_path / "afile"
        base.write_text("x")
    elif where == "proc":
        base = Path("/proc/sarc")
    else:
        base = request.getfixturevalue("read_only") / "o"
    out = base / "x.ssp" if command == "export" else base
    argv = {"run": ["run", "ch2-p2p-pid", "--backend", "core", "--stop-time", "0.01"],
            "sweep": ["sweep", str(spec), "--no-progress"], "tune": TUNE,
            "export": ["export", "ch2-p2p-pid"], "identify": ["identify", "--backend", "core"],
            "report": ["report", "ch2", "--backend", "core"]}[command]
    code, err = cli(capsys, *argv, "--out", str(out))
    assert code == 2 and "cannot write results there" in err and "Traceback" not in err, err


# -- a full disk during the run --------------------------------------------------------------------------

@pytest.mark.parametrize("stop", ["100", "20"])
def test_a_full_disk_stops_the_run_naming_the_disk(tiny_disk, capsys, stop):
    """100 s streams its rows (it fills the disk in the loop), 20 s keeps them in memory (it fills it when
    saving): exit 1, the disk named, not the plant; results.csv whole rows; failure.json written."""
    out = tiny_disk / "o"
    code, err = cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--stop-time", stop, "--out", str(out))
    assert code == 1 and "No space left on device: the disk holding" in err and "Traceback" not in err, err
    assert "plant:" not in err
    kept = out if (out / "results.csv").exists() else out / "failed"
    table = whole_rows(kept / "results.csv")
    assert len(table) >= 1
    if stop == "100":
        failure = json.loads((kept / "failure.json").read_text())
        assert failure["component"] == "master" and failure["call"] == "write results"
        assert len(table) > 1000  # the rows before the disk filled


def test_a_full_disk_stops_a_sweep_and_a_tune_with_whole_rows(tiny_disk, tmp_path, capsys):
    spec = tmp_path / "two.toml"
    spec.write_text(SWEEP)
    fill(tiny_disk, leave=0)
    code, err = cli(capsys, "sweep", str(spec), "--executor", "processes", "--workers", "1", "--no-progress",
                    "--out", str(tiny_disk / "s"))
    assert code == 1 and "No space left on device: the disk holding" in err and "Traceback" not in err, err
    code, err = cli(capsys, *TUNE, "--out", str(tiny_disk / "t"))
    assert code == 1 and "No space left on device: the disk holding" in err and "Traceback" not in err, err
    for table in (tiny_disk / "s" / "results.csv", tiny_disk / "t" / "trials.csv"):
        if table.exists():
            whole_rows(table)


def test_rows_written_whole_or_not_at_all(tmp_path, monkeypatch):
    """A write the disk takes only part of is cut back: the file ends with the rows before it."""
    f = outputs.RowFile(tmp_path / "r.csv")
    f.write("a,b\n1,2\n")
    f.commit()
    real = os.write

    def short(fd, data):
        if fd == f.fd and len(data) > 4:
            real(fd, data[:4])
            raise OSError(28, "No space left on device")
        return real(fd, data)

    monkeypatch.setattr(os, "write", short)
    f.write("3,4\n5,6\n")
    with pytest.raises(outputs.OutputError, match="No space left on device: the disk holding"):
        f.commit()
    monkeypatch.undo()
    f.write("7,8\n")
    f.commit()
    f.close()
    assert (tmp_path / "r.csv").read_text() == "a,b\n1,2\n7,8\n"


# -- a run never mixes its files with an earlier run's ---------------------------------------------------

def test_a_killed_run_leaves_the_earlier_results_as_they_were(tmp_path, capsys):
    out = tmp_path / "o"
    assert cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--stop-time", "0.4", "--out", str(out))[0] == 0
    before = {name: (out / name).read_bytes() for name in ("results.csv", "metrics.json")}
    proc = subprocess.Popen([sys.executable, "-m", "orchestrate.cli", "run", "ch2-p2p-pid", "--backend", "core",
                             "--stop-time", "200", "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    partial = out / f".partial-{proc.pid}" / "results.csv"
    deadline = time.time() + 120
    while not (partial.exists() and partial.stat().st_size > 100_000) and time.time() < deadline:
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    assert partial.exists()
    assert {name: (out / name).read_bytes() for name in before} == before
    assert not (out / "failure.json").exists()
    # the next run into the folder keeps the killed run's rows in failed/ and installs its own
    assert cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--stop-time", "0.2", "--out", str(out))[0] == 0
    assert json.loads((out / "metrics.json").read_text())["steps"] == 500
    assert len((out / "failed" / "results.csv").read_text().splitlines()) > 1000
    assert not list(out.glob(".partial-*"))


def test_a_failed_run_keeps_the_earlier_results_and_says_where_its_own_are(tmp_path, capsys, fmu_dir):
    out = tmp_path / "o"
    assert cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--stop-time", "0.4", "--out", str(out))[0] == 0
    def files():
        return {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and not p.name.startswith(".")}

    before = files()
    # a refused value: nothing runs, nothing is written
    code, err = cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--stop-time", "0.4", "--set",
                    "plant.m=-1", "--out", str(out))
    assert code == 2 and "allowed a finite number in (0, 10000] kg" in err
    assert files() == before and not (out / "failed").exists()
    # a run that fails midway (a NaN into the plant at 0.1 s)
    toml = tmp_path / "nan.toml"
    toml.write_text('system = "bundled:systems/ch2_stage.ssd"\nstop_time = 0.4\n[[signals]]\ntarget = '
                    '"plant.u_dist"\ntimes = [0.0, 0.1]\nvalues = [0.0, nan]\n')
    code, err = cli(capsys, "run", str(toml), "--backend", "fmu", "--fmu-dir", str(fmu_dir), "--out", str(out))
    assert code == 1
    assert f"failure.json kept in {out / 'failed'}/ (the earlier run's results in {out}/ are unchanged)" in err
    assert files() == before
    assert json.loads((out / "failed" / "failure.json").read_text())["component"] == "plant"
    # into a folder without results, the failed run's files are where they always were
    code, err = cli(capsys, "run", str(toml), "--backend", "fmu", "--out", str(tmp_path / "new"))
    assert code == 1 and (tmp_path / "new" / "failure.json").exists()


# -- FMU extractions of killed processes -----------------------------------------------------------------

def test_extractions_of_a_killed_process_are_removed_never_a_live_ones(tmp_path, monkeypatch, fmu_dir):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setenv("SARC_FMU_DIR", str(fmu_dir))
    code = ("import os, sys\nfrom orchestrate.cosim import files\nfrom orchestrate.scenario import fmu_dir\n"
            "print(files.extract_fmu(fmu_dir() / 'Plant.fmu'), flush=True)\n"
            "sys.stdin.read() if sys.argv[1] == 'live' else os.kill(os.getpid(), 9)\n")
    live = subprocess.Popen([sys.executable, "-c", code, "live"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, env={**os.environ, "TMPDIR": str(tmp)})
    live_dir = Path(live.stdout.readline().strip()).parent
    dead = subprocess.run([sys.executable, "-c", code, "dead"], stdout=subprocess.PIPE, text=True,
                          env={**os.environ, "TMPDIR": str(tmp)})
    dead_dir = Path(dead.stdout.strip()).parent
    assert dead.returncode == -9 and dead_dir.exists() and live_dir.exists()
    foreign = tmp / "sarc_fmus_other"  # no lock file: another program's, or one being created
    foreign.mkdir()
    third = subprocess.run([sys.executable, "-c", code, "dead"], stdout=subprocess.PIPE, text=True,
                           env={**os.environ, "TMPDIR": str(tmp)})
    assert not dead_dir.exists(), "the killed process's extractions are removed"
    assert live_dir.exists() and foreign.exists(), "a live process's, and an unknown folder, are kept"
    live.communicate("")
    assert not live_dir.exists()  # removed by its own exit
    shutil.rmtree(Path(third.stdout.strip()).parent, ignore_errors=True)


# -- signals while unpacking -----------------------------------------------------------------------------

@pytest.mark.fmu
@pytest.mark.parametrize("signum,status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_while_unpacking_exits_with_its_status(tmp_path, capsys, monkeypatch, signum, status):
    """The signal lands inside the unpacking of an FMU (the extraction raises, as the handler does there):
    the command ends with 128 + the signal, blaming no component."""
    import fmpy

    from orchestrate.scenario import fmu_dir

    copy = tmp_path / "Plant.fmu"
    shutil.copyfile(fmu_dir() / "Plant.fmu", copy)  # not extracted yet in this process
    real = fmpy.extract

    def interrupted(*a, **kw):
        signal.raise_signal(signum)
        return real(*a, **kw)

    monkeypatch.setattr(fmpy, "extract", interrupted)
    code, err = cli(capsys, "run", "ch2-p2p-pid", "--replace", f"plant={copy}", "--stop-time", "0.01",
                    "--out", str(tmp_path / "o"))
    assert code == status and "component 'plant'" not in err and "Traceback" not in err, err
