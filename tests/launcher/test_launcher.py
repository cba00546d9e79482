"""The native launcher in its parts: the C pieces under a unit test, the launch module, and the FMI edges
under AddressSanitizer and UndefinedBehaviorSanitizer.

``native/text_test.c`` tests ``fmubuild/native/text.c`` (URIs, UTF-8, paths of any length, the files of
a resources folder, messages holding '%') on its own.
For the edges, the launcher is compiled once more with ``-fsanitize=address,undefined`` into a copy of
the Plant FMU and driven by ``native/edge_host.c``, built the same way: NULL pointers where FMI 2.0 forbids
or allows them, state buffers of the wrong size, states passed back to be overwritten, sizes of 2^63 and
more, value reference 4294967295, a resources folder thousands of bytes long.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import pytest
from fmpy import extract, read_model_description

from fmubuild import launcher
from fmus.fmi import launch

NATIVE_TESTS = Path(__file__).resolve().parents[1] / "native"
SANITIZE = ("-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-fno-sanitize-recover=undefined", "-g")
#: Python keeps its objects until the process ends, by design: leaks are not what these tests look for
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0", "UBSAN_OPTIONS": "print_stacktrace=1"}


def _gcc():
    if shutil.which("gcc") is None:
        pytest.skip("no gcc: the sanitizer builds need GCC's AddressSanitizer runtime")
    return "gcc"


def test_the_text_pieces_pass_their_unit_test(tmp_path):
    exe = tmp_path / "text_test"
    subprocess.run([_gcc(), *SANITIZE, *launcher.WARNINGS, f"-I{launcher.NATIVE}", "-o", str(exe),
                    str(NATIVE_TESTS / "text_test.c"), str(launcher.NATIVE / "text.c")], check=True)
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    done = subprocess.run([str(exe), str(scratch)], capture_output=True, text=True, timeout=60,
                          env=SANITIZER_ENV)
    assert done.returncode == 0 and "0 failures" in done.stdout, done.stdout + done.stderr


def test_launch_names_the_cause_and_the_remedy(monkeypatch):
    class Model:
        def __init__(self, **kwargs):
            self.kwargs = kwargs

    module = types.ModuleType("sarc_launch_probe")
    module.Model = Model
    monkeypatch.setitem(sys.modules, "sarc_launch_probe", module)
    slave, why = launch.instantiate("sarc_launch_probe", "Model", {"instance_name": "a", "visible": 0})
    assert why is None and slave.kwargs == {"instance_name": "a", "visible": 0}
    slave, why = launch.instantiate("sarc_launch_no_such_module", "Model", {})
    assert slave is None and "ModuleNotFoundError: No module named 'sarc_launch_no_such_module'" in why
    assert "Remedy: the module is part of the FMU" in why and "unzipped whole" in why
    slave, why = launch.instantiate("sarc_launch_probe", "Other", {})
    assert slave is None and "AttributeError" in why and "Remedy: check the FMU's parameters" in why
    monkeypatch.setattr(launch, "SUPPORTED", ((3, 0), (3, 1)))
    assert launch.problem(ValueError("x")).startswith("this FMU runs on CPython 3.0 to 3.1; the host runs Python ")


@pytest.fixture(scope="module")
def sanitized(tmp_path_factory, fmu_dir):
    """(edge host, the Plant FMU unzipped with the sanitized launcher as its binary, its model description)."""
    gcc = _gcc()
    root = tmp_path_factory.mktemp("sanitized")
    host = root / "edge_host"
    subprocess.run([gcc, *SANITIZE, *launcher.WARNINGS, f"-I{launcher.NATIVE / 'fmi2'}", "-o", str(host),
                    str(NATIVE_TESTS / "edge_host.c"), "-ldl"], check=True)
    d = Path(extract(str(fmu_dir / "Plant.fmu"), str(root / "Plant")))
    md = read_model_description(str(d))
    binary = d / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    subprocess.run(launcher.compile_command(binary, cc=[gcc], extra=SANITIZE), check=True)
    return host, d, md


def _edge(sanitized, scenario, *args, folder=None, asan=""):
    host, d, md = sanitized
    folder = folder or d
    binary = folder / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    done = subprocess.run([str(host), str(binary), (folder / "resources").as_uri(), md.guid, scenario, *map(str, args)],
                          capture_output=True, text=True, timeout=300,
                          env={**SANITIZER_ENV, "ASAN_OPTIONS": SANITIZER_ENV["ASAN_OPTIONS"] + asan})
    assert done.returncode == 0 and "ERROR: AddressSanitizer" not in done.stderr \
        and "runtime error" not in done.stderr, done.stdout[-3000:] + done.stderr[-5000:]
    assert done.stdout.splitlines()[-1] == "end", done.stdout[-3000:]
    statuses, logs = {}, []
    for line in done.stdout.splitlines():
        if line.startswith("log "):
            logs.append(line[4:])
        elif len(line.split()) >= 2:
            statuses[line.split()[0]] = line.split()[1:]
    return statuses, logs


def _status(statuses, check):
    return int(statuses[check][0])


OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4


@pytest.mark.fmu
@pytest.mark.slow
def test_null_pointers_are_refused_or_ignored_as_fmi_says(sanitized):
    st, logs = _edge(sanitized, "nulls")
    for check in ("debuglogging_null_array", "debuglogging_null_element", "getstate_null", "setstate_null",
                  "size_null", "size_null_state", "serialize_null", "deserialize_null_bytes",
                  "deserialize_null_state", "realstatus_null", "booleanstatus_null", "status_null"):
        assert _status(st, check) == ERROR, check
    for check in ("debuglogging_none", "freestate_null", "freestate_null_state", "getstate", "realstatus",
                  "booleanstatus", "freestate", "freed_state_is_null", "terminate"):
        assert _status(st, check) == OK, check
    assert _status(st, "status") == ERROR and _status(st, "integerstatus") == DISCARD
    assert any("fmi2SetDebugLogging: categories[1] is NULL" in m for m in logs), logs
    assert any("fmi2SerializeFMUstate: the byte array is NULL" in m for m in logs), logs
    assert any("fmi2GetRealStatus: the value pointer is NULL" in m for m in logs), logs


@pytest.mark.fmu
@pytest.mark.slow
def test_a_state_serializes_only_into_a_buffer_of_its_exact_size(sanitized):
    st, logs = _edge(sanitized, "serialize")
    n = int(st["state_bytes"][0])
    assert n > 1000
    for check in ("serialize_larger", "serialize_one_more", "serialize_one_less", "serialize_16"):
        assert _status(st, check) == ERROR, check
        assert st[f"{check}_touched"] == ["0"], check  # nothing written into a refused buffer
    for check in ("serialize_exact", "deserialize_exact", "setstate_back", "deserialize_reuse", "freestate",
                  "freestate_back"):
        assert _status(st, check) == OK, check
    assert any(f"size = {n + 4096} bytes, but the state serializes to {n}" in m for m in logs), logs
    assert _status(st, "deserialize_cut") == ERROR  # the FMU's own check: the digest does not match
    assert _status(st, "deserialize_huge") == ERROR and _status(st, "deserialize_max") == ERROR
    assert any(f"size = {2 ** 63} bytes is more than any state" in m for m in logs), logs
    assert any(f"size = {2 ** 64 - 1} bytes is more than any state" in m for m in logs), logs


@pytest.mark.fmu
@pytest.mark.slow
def test_a_state_passed_back_to_get_fmu_state_is_reused(sanitized):
    # AddressSanitizer keeps freed blocks in quarantine (256 MB): none, so that resident memory is the program's
    st, _ = _edge(sanitized, "reuse", 20000, asan=":quarantine_size_mb=0")
    before, after = map(int, st["rss_kb"])
    assert _status(st, "getstate_reused") == OK
    # a new state per call would hold 20000 states of ~8 KB: 160 MB
    assert after - before < 16 * 1024, (before, after)


@pytest.mark.fmu
@pytest.mark.slow
def test_value_reference_4294967295_is_named_as_such(sanitized):
    st, logs = _edge(sanitized, "references")
    assert _status(st, "getreal_vr_max") == FATAL and _status(st, "setinteger_vr_max") == FATAL
    assert any("value reference 4294967295" in m for m in logs), logs
    assert not any("value reference -1" in m for m in logs), logs


@pytest.mark.fmu
@pytest.mark.slow
def test_a_resources_folder_thousands_of_bytes_long_runs(sanitized, tmp_path):
    _, d, _ = sanitized
    deep = tmp_path
    while len(os.fsencode(deep)) < 2900:  # bytes: the kernel allows 4095 for the whole path
        deep = deep / ("ü" * 40 + "%20 (1)")
    shutil.copytree(d, deep / "Plant", symlinks=True)
    st, logs = _edge(sanitized, "nulls", folder=deep / "Plant")
    assert st["instance"] == ["OK"] and _status(st, "step") == OK, logs
    assert len(os.fsencode(deep / "Plant" / "resources")) > 2900


def _without(sanitized, tmp_path, *remove):
    _, d, _ = sanitized
    copy = tmp_path / "Plant"
    shutil.copytree(d, copy, symlinks=True)
    for rel in remove:
        target = copy / "binaries" / "linux64" / rel
        shutil.rmtree(target) if target.is_dir() else target.unlink()
    return copy


@pytest.mark.fmu
@pytest.mark.slow
@pytest.mark.parametrize("remove, cause", [
    (("python",), "the FMU's runtime is missing"),
    (("python/lib/libffi.so.8",), "the FMU's runtime is broken, "),
    (("python/lib/libpython3.11.so.1.0",), "the FMU's runtime is missing"),
    (("python/lib/python311.zip",), "the FMU's runtime is broken, "),
    (("python/lib/python3.11/lib-dynload",), "the FMU's runtime is broken, "),
])
def test_a_missing_or_broken_runtime_is_one_fatal_line_never_another_python(sanitized, tmp_path, remove, cause):
    """On this machine other Pythons exist (the build's, the system's): none is used in their place."""
    st, logs = _edge(sanitized, "nulls", folder=_without(sanitized, tmp_path, *remove))
    assert st["instance"] == ["NULL"]
    assert len(logs) == 1 and logs[0].startswith("4 logStatusFatal fmi2Instantiate: no usable Python runtime: "), logs
    assert cause in logs[0] and "Remedy:" in logs[0] and "glibc >= 2.28" in logs[0], logs
    assert remove[0].split("/")[-1] in logs[0] or remove == ("python",), logs


@pytest.mark.fmu
@pytest.mark.slow
def test_sarc_fmu_libpython_is_taken_as_given(sanitized, tmp_path):
    host, d, md = sanitized
    binary = d / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    done = subprocess.run([str(host), str(binary), (d / "resources").as_uri(), md.guid, "nulls"], capture_output=True,
                          text=True, timeout=120, env={**SANITIZER_ENV, "SARC_FMU_LIBPYTHON": str(tmp_path / "none.so")})
    assert done.returncode == 0 and "instance NULL" in done.stdout, done.stdout + done.stderr
    (fatal,) = [line for line in done.stdout.splitlines() if line.startswith("log 4 ")]
    assert f"SARC_FMU_LIBPYTHON={tmp_path / 'none.so'} does not load" in fatal and "Remedy:" in fatal
