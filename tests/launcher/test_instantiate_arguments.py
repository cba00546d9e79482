"""The launcher checks every argument before the slave sees it: bad fmi2Instantiate arguments give NULL
and one fatal line (through fmpy and through a C host with a logger, without one, or with NULL
callbacks); fmi2SetString refuses NULL and invalid UTF-8 naming the value reference; NULL arrays and
NULL components are refused, never dereferenced."""
from __future__ import annotations

import pytest

from helpers import ERROR, FATAL, OK, run_args_host, run_fmpy, unzipped

pytestmark = pytest.mark.fmu


#: (case, fmi2Instantiate arguments changed from the valid ones, fragment of the one fatal line)
BAD_INSTANTIATE = [
    ("nonexistent folder", {"uri": "file:///nonexistent"}, "names the folder /nonexistent, which does not exist"),
    ("http location", {"uri": "http://example.com/Plant/resources"},
     "has the scheme 'http': only a local file: URI"),
    ("relative path", {"uri": "resources"}, "is a relative path, not a URI"),
    ("relative file URI", {"uri": "file:resources"}, "holds no absolute path"),
    ("remote host", {"uri": "file://server/tmp/resources"}, "names the host 'server': only local files"),
    ("not a resources folder", {"uri": "file:///tmp"}, "has no slavemodule.txt"),
    ("nonexistent plain path", {"uri": "/nonexistent"},
     "'/nonexistent' (a plain path, taken as written) does not exist"),
    ("bad percent-encoding", {"uri": "file:///tmp/a%zz"}, "cannot be decoded (RFC 3986"),
    ("NULL location", {"uri": None}, "fmuResourceLocation is NULL"),
    ("NULL instanceName", {"name": None}, "instanceName is NULL or empty"),
    ("empty instanceName", {"name": ""}, "instanceName is NULL or empty"),
    ("wrong GUID", {"guid": "{00000000-0000-0000-0000-000000000000}"},
     "fmuGUID '{00000000-0000-0000-0000-000000000000}' does not match this FMU's GUID"),
    ("NULL GUID", {"guid": None}, "fmuGUID is NULL and does not match this FMU's GUID"),
    ("Model Exchange", {"type": 0}, "fmuType = 0 (fmi2ModelExchange) is not provided: this FMU implements "
                                    "Co-Simulation only"),
]


@pytest.mark.parametrize("case,changed,fragment", BAD_INSTANTIATE, ids=[c[0] for c in BAD_INSTANTIATE])
def test_bad_instantiate_arguments_give_null_and_one_fatal_line(fmu_dir, tmp_path, args_host, case, changed,
                                                                fragment):
    md = unzipped(fmu_dir, "Plant", tmp_path / "Plant")
    via_fmpy = run_fmpy(tmp_path / "Plant", fmu_dir / "Plant.fmu", {"instantiate": changed})
    assert not via_fmpy["instance"] and len(via_fmpy["log"]) == 1, via_fmpy
    status, category, message = via_fmpy["log"][0]
    assert (status, category) == (FATAL, "logStatusFatal") and fragment in message, message
    a = {"name": "inst", "type": 1, "guid": md.guid, "uri": (tmp_path / "Plant" / "resources").as_uri(), **changed}
    args = ["@null" if a[k] is None else str(a[k]) for k in ("name", "type", "guid", "uri")]
    args[1] = "me" if a["type"] == 0 else "cs"
    binary = str(tmp_path / "Plant" / "binaries" / "linux64" / "Plant.so")
    for callbacks in ("logger", "nologger", "null"):  # a host without a logger: the line goes to stderr
        p = run_args_host(args_host, binary, *args, callbacks)
        assert p.returncode == 0 and p.stdout.splitlines() == ["instance NULL", "end"], p.stderr
        lines = p.stderr.splitlines()
        assert len(lines) == 1 and "logStatusFatal" in lines[0] and fragment in lines[0], p.stderr


def test_set_string_refuses_null_and_invalid_utf8_naming_the_value_reference(fmu_dir, tmp_path, args_host):
    md = unzipped(fmu_dir, "Signal", tmp_path / "Signal")
    (schedule,) = [v for v in md.modelVariables if v.type == "String"]
    vr, start = schedule.valueReference, schedule.start
    null = f"fmi2SetString: the value of value reference {vr} (element 0) is a NULL char*"
    invalid = f"fmi2SetString: the value of value reference {vr} (element 0) is not valid UTF-8 (byte 0xFF at offset 1)"
    for value, fragment in ((None, null), ("30ff3a31", invalid), ("c0af", invalid.replace("0xFF at offset 1",
                                                                                          "0xC0 at offset 0"))):
        via_fmpy = run_fmpy(tmp_path / "Signal", fmu_dir / "Signal.fmu",
                             {"calls": [["setstring", vr, value], ["getstring", vr]]})
        assert via_fmpy["statuses"] == [ERROR, OK] and via_fmpy["string"] == start  # nothing applied
        assert [m[:2] for m in via_fmpy["log"]] == [[ERROR, "logStatusError"]] and fragment in via_fmpy["log"][0][2]
        p = run_args_host(args_host, str(tmp_path / "Signal" / "binaries" / "linux64" / "Signal.so"), "inst", "cs",
                           md.guid, (tmp_path / "Signal" / "resources").as_uri(), "logger", "setstring", str(vr),
                           "@null" if value is None else f"@hex:{value}", "getstring", str(vr))
        assert p.stdout.splitlines() == ["instance OK", "fmi2SetString 3", "fmi2GetString 0", f"string {vr} {start}",
                                         "end"], p.stdout + p.stderr
        assert fragment in p.stderr
    ok = run_fmpy(tmp_path / "Signal", fmu_dir / "Signal.fmu",
                   {"calls": [["setstring", vr, "0:1 0.5:2".encode().hex()], ["getstring", vr]]})
    assert ok["statuses"] == [OK, OK] and ok["string"] == "0:1 0.5:2"


def test_null_arrays_and_null_components_are_refused_not_dereferenced(fmu_dir, tmp_path, args_host):
    md = unzipped(fmu_dir, "Plant", tmp_path / "Plant")
    p = run_args_host(args_host, str(tmp_path / "Plant" / "binaries" / "linux64" / "Plant.so"), "inst", "cs",
                       md.guid, (tmp_path / "Plant" / "resources").as_uri(), "logger", "nullarrays", "nullcomponent")
    assert p.stdout.splitlines() == ["instance OK", "fmi2GetReal 3", "fmi2SetReal 3", "fmi2GetString 3",
                                     "fmi2SetString 3", "fmi2DoStep 3", "fmi2GetReal 3", "end"], p.stderr
    assert "fmi2GetReal: the value reference array vr[] is NULL with n = 1" in p.stderr
    assert "fmi2SetReal: the value array is NULL with n = 1" in p.stderr
    assert "fmi2DoStep: NULL component, not an instance made by fmi2Instantiate" in p.stderr
