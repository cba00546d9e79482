"""The launcher finds an FMU's resources from any fmuResourceLocation a host gives: any folder the OS
allows (percent-encoded, unencoded or a plain path, fmpy and a C host agreeing bit for bit), a downloaded
copy under a non-ASCII TMPDIR; and any location at all gives an instance, or NULL and one fatal line,
never a signal (fuzzed)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from urllib.parse import quote

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from helpers import FUZZ, H, OK, no_signal, run_fmpy, unzipped

pytestmark = pytest.mark.fmu

#: extraction folders that a URI must encode (RFC 3986 reserved or not ASCII) or that pythonfmu's own
#: parsing of the location misread; the last is not UTF-8 (the OS allows any byte but '/' and NUL)
AWKWARD_FOLDERS = ["Plant (1)", "ü", "模型", "a%b", "a#b", "a?b", "a;b", "a+b", "a'b", "a[b]", "a&b", "sp ace",
                   "a%20b", b"x\xffy"]



def _plant_x_after(host, fmu_dir, folder, steps=25):
    """Plant's x after ``steps`` steps at 1 V, run from ``folder`` by fmpy and by the C host ``host``
    (``native/host.c``) given the URI as fmpy and libcosim write it (percent-encoded), as some hosts write
    it (unencoded), and a plain path: the four values."""
    md = unzipped(fmu_dir, "Plant", folder)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    via_fmpy = run_fmpy(folder, fmu_dir / "Plant.fmu",
                         {"calls": [["steps", steps, vr["x"], vr["u"], 1.0]]})
    assert via_fmpy["instance"] and set(via_fmpy["statuses"]) == {OK}, via_fmpy
    resources = os.fsencode(folder) + b"/resources"
    encoded = "file://" + quote(resources, safe="/")
    native = []
    for uri in (encoded.encode(), b"file://" + resources, resources):  # the last: a plain path, not a URI
        p = no_signal(subprocess.run([str(host), repr(H), str(steps), "fmu", "Plant",
                                       os.fsencode(folder) + b"/binaries/linux64/Plant.so", uri, md.guid,
                                       "set", "Plant", str(vr["u"]), "1.0", "step", "Plant", "print",
                                       "out", "Plant", str(vr["x"])], capture_output=True, timeout=120, env={}))
        assert p.returncode == 0, p.stderr.decode("utf-8", "replace")[-2000:]
        native.append(float(p.stdout.split()[-1]))
    return [via_fmpy["real"], *native]


@pytest.fixture(scope="module")
def cosim_host(tmp_path_factory):
    """``native/host.c``, the fixed-step C host of tests/launcher/test_native_host.py."""
    from fmubuild.launcher import SOURCE

    exe = tmp_path_factory.mktemp("cosim_host") / "host"
    subprocess.run(["gcc", "-O1", "-Wall", "-Werror", f"-I{SOURCE.parent / 'fmi2'}", "-o", str(exe),
                    str(Path(__file__).resolve().parents[1].joinpath("native") / "host.c"), "-ldl"], check=True)
    return exe


@pytest.mark.parametrize("folder", AWKWARD_FOLDERS, ids=lambda f: os.fsdecode(f))
def test_an_fmu_runs_from_any_folder_the_os_allows(fmu_dir, tmp_path, cosim_host, folder):
    plain = _plant_x_after(cosim_host, fmu_dir, tmp_path / "plain")
    assert plain[0] > 0 and plain == [plain[0]] * 4  # fmpy and the C host agree bit for bit
    assert _plant_x_after(cosim_host, fmu_dir, os.fsencode(tmp_path) + b"/" + os.fsencode(folder)) == plain
    assert not list(Path("/tmp").glob("sarc_fmu_*")), "the private link is removed with its instance"


def test_a_run_from_a_downloaded_copy_under_a_non_ascii_tmpdir(fmu_dir, tmp_path):
    """A downloaded copy's name, ``Plant (1).fmu``, given to ``--replace`` and extracted under a TMPDIR
    with ``ü`` and spaces."""
    scratch = tmp_path / "tmp ü (1)"
    scratch.mkdir()
    shutil.copy2(fmu_dir / "Plant.fmu", tmp_path / "Plant (1).fmu")
    p = no_signal(subprocess.run([sys.executable, "-m", "orchestrate.cli", "run", "ch2-p2p-pid", "--stop-time",
                                   "0.02", "--backend", "fmu", "--replace", f"plant={tmp_path / 'Plant (1).fmu'}",
                                   "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=300,
                                  env={**os.environ, "TMPDIR": str(scratch), "SARC_FMU_DIR": str(fmu_dir)}))
    assert p.returncode == 0, p.stderr[-2000:]
    assert len((tmp_path / "o" / "results.csv").read_text().splitlines()) == 1 + 50 + 1



URI_PARTS = ["file:", "//", "localhost", "/", "%", "%2", "%20", "%C3%BC", "%FF", "%00", "%zz", "?", "#", "..", "ü",
             "(", ")", ";", "+", "&", "'", "[", "]", " ", "http:", "resources", "tmp", "@RAW", "@ENC"]


@pytest.fixture(scope="module")
def plant_folder(fmu_dir, tmp_path_factory):
    """Plant extracted under a folder whose name needs encoding; its binary and GUID."""
    from fmpy import read_model_description

    folder = tmp_path_factory.mktemp("fuzz") / "Plant (1) ü%20#"
    with zipfile.ZipFile(fmu_dir / "Plant.fmu") as z:
        z.extractall(folder)
    return folder, read_model_description(str(folder)).guid


#: locations of the real folder that must give an instance (as fmpy and libcosim write it, first)
WELL_FORMED = (["file:", "//", "@ENC"], ["file:", "//", "localhost", "@RAW"], ["@RAW"],
               ["file:", "//", "@ENC", "#", "x"])


@FUZZ
@given(parts=st.lists(st.sampled_from(URI_PARTS), max_size=10))
@example(parts=WELL_FORMED[0])
@example(parts=WELL_FORMED[1])
@example(parts=WELL_FORMED[2])
@example(parts=WELL_FORMED[3])
def test_resource_location_fuzz(args_host, plant_folder, parts):
    """Any fmuResourceLocation: an instance, or NULL and one fatal line; never a signal."""
    folder, guid = plant_folder
    resources = str(folder / "resources")
    uri = "".join({"@RAW": resources, "@ENC": quote(resources)}.get(p, p) for p in parts)
    p = subprocess.run([str(args_host), str(folder / "binaries" / "linux64" / "Plant.so"), "inst", "cs", guid, uri,
                        "logger"], capture_output=True, text=True, timeout=120, env={})
    assert p.returncode == 0, f"{uri!r}: exit {p.returncode}: {p.stderr[-1000:]}"
    if parts in WELL_FORMED:
        assert p.stdout.splitlines() == ["instance OK", "end"], (uri, p.stderr)
    if p.stdout.splitlines() == ["instance NULL", "end"]:
        lines = p.stderr.splitlines()
        assert len(lines) == 1 and "logStatusFatal" in lines[0], (uri, p.stderr)
    else:
        assert p.stdout.splitlines() == ["instance OK", "end"] and p.stderr == "", (uri, p.stdout, p.stderr)
