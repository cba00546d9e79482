"""The FMUs of dist/fmus load on the Linux machines users have and carry nothing of the build machine.

* Every ELF file in every FMU asks for symbol versions up to the manylinux_2_28 floor only
  (:data:`FLOOR`): read with pyelftools, every versioned undefined symbol is named with its file.
* No file of an FMU holds an absolute path of the build machine (the checkout, the venv, the base
  interpreter, $HOME, the build's temporary folders), and no ELF file has a run path outside ``$ORIGIN``.
* In a Debian 11 root file system (``make debian11``: ``debootstrap --variant=minbase bullseye``, cached
  in build/debian11/; glibc 2.31, GCC 10's libstdc++, no Python) a C host built for glibc 2.31 runs every
  FMU and a four-FMU closed loop bit-identical to fmpy in this process.
"""
from __future__ import annotations

import io
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import H
from fmubuild import build, launcher, runtime, toolchain
from fmus.registry import FMUS
from helpers import Program

ROOT = Path(__file__).resolve().parents[2]
#: the newest version of each versioned library an FMU may ask for (manylinux_2_28)
FLOOR = {"GLIBC": toolchain.GLIBC_FLOOR, "GLIBCXX": (3, 4, 25), "CXXABI": (1, 3, 11)}
#: the Debian 11 root file system of ``make debian11``
DEBIAN11 = ROOT / "build" / "debian11" / "root"
#: the glibc of Debian 11, which the host run inside it is built for
DEBIAN11_GLIBC = "2.31"


def _fmus() -> list[Path]:
    """Every FMU in dist/fmus (ours and the third-party amplifiers of `make amp`), ours all there."""
    found = sorted(build.DEFAULT_DEST.glob("*.fmu"))
    if not {f"{name}.fmu" for name in FMUS} <= {p.name for p in found}:
        pytest.skip(f"the FMUs are not all built in {build.DEFAULT_DEST}: run `make fmus`")
    return found


def _ours() -> list[Path]:
    return [p for p in _fmus() if p.stem in FMUS]


def _members(fmu: Path):
    with zipfile.ZipFile(fmu) as z:
        for info in z.infolist():
            if not info.is_dir():
                yield info.filename, z.read(info)


def _elf_members(fmu: Path):
    return [(name, data) for name, data in _members(fmu) if data[:4] == b"\x7fELF"]


def _too_new(version: str) -> bool:
    name, _, number = version.partition("_")
    if name not in FLOOR or not re.fullmatch(r"[0-9]+(\.[0-9]+)*", number):
        return False
    return tuple(int(p) for p in number.split(".")) > FLOOR[name]


def symbol_versions(data: bytes) -> list[tuple[str, str]]:
    """(symbol, version) of every undefined dynamic symbol of the ELF ``data`` bound to a library version."""
    from elftools.elf.elffile import ELFFile
    from elftools.elf.gnuversions import GNUVerNeedSection, GNUVerSymSection

    elf = ELFFile(io.BytesIO(data))
    needed, versym, dynsym = {}, None, elf.get_section_by_name(".dynsym")
    for section in elf.iter_sections():
        if isinstance(section, GNUVerNeedSection):
            for _, auxiliaries in section.iter_versions():
                for aux in auxiliaries:
                    needed[aux["vna_other"]] = aux.name
        elif isinstance(section, GNUVerSymSection):
            versym = section
    if dynsym is None or versym is None:
        return []
    out = []
    for i, sym in enumerate(dynsym.iter_symbols()):
        index = versym.get_symbol(i)["ndx"]
        if sym["st_shndx"] == "SHN_UNDEF" and isinstance(index, int) and index & 0x7FFF in needed:
            out.append((sym.name, needed[index & 0x7FFF]))
    return out


def run_paths(data: bytes) -> list[str]:
    """The DT_RUNPATH and DT_RPATH entries of the ELF ``data``."""
    from elftools.elf.dynamic import DynamicSection
    from elftools.elf.elffile import ELFFile

    out = []
    for section in ELFFile(io.BytesIO(data)).iter_sections():
        if isinstance(section, DynamicSection):
            for tag in section.iter_tags():
                if tag.entry.d_tag == "DT_RUNPATH":
                    out += tag.runpath.split(":")
                elif tag.entry.d_tag == "DT_RPATH":
                    out += tag.rpath.split(":")
    return out


def test_the_symbol_reader_sees_what_this_machines_libraries_need():
    """The audit reads real version requirements: this machine's own libstdc++ needs GLIBC_2.3x."""
    libstdcxx = Path("/usr/lib/x86_64-linux-gnu/libstdc++.so.6")
    if not libstdcxx.exists():
        pytest.skip("no libstdc++ at the Debian path")
    versions = {v for _, v in symbol_versions(libstdcxx.resolve().read_bytes())}
    assert "GLIBC_2.2.5" in versions and any(_too_new(v) for v in versions), sorted(versions)


def test_every_elf_file_of_every_fmu_needs_at_most_the_floor():
    over, seen = [], 0
    for fmu in _fmus():
        for name, data in _elf_members(fmu):
            seen += 1
            over += [f"{fmu.name}:{name}: {sym}@{version}" for sym, version in symbol_versions(data)
                     if _too_new(version)]
    assert seen >= len(FMUS), "each of our FMUs carries at least its launcher"
    assert not over, f"{len(over)} symbols above {FLOOR}:\n" + "\n".join(over)


def _build_machine_paths() -> list[bytes]:
    """Absolute paths of this machine that a build could leave in a file."""
    home = os.path.expanduser("~")
    paths = {str(ROOT), sys.prefix, sys.base_prefix, os.path.realpath(sys.base_prefix), home + "/",
             "/tmp/sarc_", "/tmp/pytest-of-", str(toolchain.CACHE), str(runtime.DEFAULT_ROOT)}
    return sorted({p.encode() for p in paths if len(p) > 4})


def test_no_file_of_any_fmu_holds_a_path_of_the_build_machine():
    needles = _build_machine_paths()
    found = []
    for fmu in _fmus():
        for name, data in _members(fmu):
            if name.endswith(".zip"):  # the standard library: scanned member by member
                with zipfile.ZipFile(io.BytesIO(data)) as inner:
                    parts = [(f"{name}/{n}", inner.read(n)) for n in inner.namelist()]
            else:
                parts = [(name, data)]
            for part, blob in parts:
                found += [f"{fmu.name}:{part}: {n.decode()}" for n in needles if n in blob]
    assert not found, "\n".join(found)


def test_no_elf_file_of_any_fmu_has_a_run_path_outside_its_own_folder():
    bad = []
    for fmu in _fmus():
        for name, data in _elf_members(fmu):
            bad += [f"{fmu.name}:{name}: {p}" for p in run_paths(data) if not p.startswith(("$ORIGIN", "${ORIGIN}"))]
    assert not bad, "\n".join(bad)


# --- Debian 11 ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def debian11():
    """The Debian 11 root of ``make debian11``, checked to be one: glibc 2.31, GCC 10's libstdc++, no Python."""
    if os.geteuid() != 0 or (shutil.which("chroot") is None and not Path("/usr/sbin/chroot").exists()):
        pytest.skip("chroot into the Debian 11 root needs root and chroot")
    release = DEBIAN11 / "etc" / "debian_version"
    if not release.is_file():
        pytest.skip(f"no Debian 11 root in {DEBIAN11}: run `make debian11` (debootstrap, apt-get install debootstrap)")
    assert release.read_text().startswith("11."), release.read_text()
    libc = list((DEBIAN11 / "lib" / "x86_64-linux-gnu").glob("libc-*.so"))
    assert [p.name for p in libc] == [f"libc-{DEBIAN11_GLIBC}.so"]
    libstdcxx = sorted((DEBIAN11 / "usr" / "lib" / "x86_64-linux-gnu").glob("libstdc++.so.6.0.*"))
    assert [p.name for p in libstdcxx] == ["libstdc++.so.6.0.28"], "GCC 10's libstdc++"
    assert not list((DEBIAN11 / "usr" / "bin").glob("python*")) and not list(DEBIAN11.glob("usr/lib/*/libpython*"))
    return DEBIAN11


@pytest.fixture(scope="module")
def work(debian11):
    """A folder inside the Debian 11 root for one module's FMUs and host, removed afterwards."""
    inside = debian11 / "tmp" / f"sarc-floor-{os.getpid()}"
    inside.mkdir(parents=True)
    yield inside
    shutil.rmtree(inside, ignore_errors=True)


@pytest.fixture(scope="module")
def unzipped(work):
    """dist/fmus unzipped inside the Debian 11 root: name -> (directory, model description)."""
    from fmpy import extract, read_model_description

    out = {}
    for fmu in _ours():
        d = Path(extract(str(fmu), str(work / fmu.stem)))
        out[fmu.stem] = (d, read_model_description(str(d)))
    if not (out["Plant"][0] / "binaries" / "linux64" / runtime.RUNTIME_DIR).is_dir():
        pytest.skip("the FMUs carry no Python runtime (make runtime failed; see build/runtime/build.log)")
    return out


@pytest.fixture(scope="module")
def debian11_host(work):
    """tests/native/host.c built by the toolchain for Debian 11's glibc, inside the root."""
    exe = work / "host"
    cc = toolchain.cc()
    cc[cc.index("-target") + 1] = f"x86_64-linux-gnu.{DEBIAN11_GLIBC}"
    subprocess.run([*cc, "-O1", *launcher.WARNINGS, f"-I{launcher.NATIVE / 'fmi2'}", "-o", str(exe),
                    str(ROOT / "tests" / "native" / "host.c"), "-ldl"], check=True)
    return exe


def _chroot(root: Path, argv: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    """``argv`` run in the root ``root`` with an empty environment; its paths and file URIs under ``root``
    become the same paths seen from inside."""
    prefix = str(root)
    inside = [a[len(prefix):] if a.startswith(prefix + "/") else
              "file://" + a[len("file://" + prefix):] if a.startswith("file://" + prefix + "/") else a for a in argv]
    chroot = shutil.which("chroot") or "/usr/sbin/chroot"
    return subprocess.run([chroot, str(root), *inside], env={}, capture_output=True, text=True, timeout=timeout)


def _run(debian11, program, host, n):
    res = _chroot(debian11, program.argv(host, H, n))
    assert res.returncode == 0, res.stderr[-3000:]
    return np.loadtxt(res.stdout.splitlines(), ndmin=2)


@pytest.mark.slow
@pytest.mark.fmu
@pytest.mark.parametrize("name", list(FMUS))
def test_every_fmu_alone_in_debian11_equals_fmpy(debian11, unzipped, debian11_host, name):
    prog = Program.alone(unzipped, name)
    n = 400
    rows = _run(debian11, prog, debian11_host, n)
    assert rows.shape[0] == n and np.all(np.isfinite(rows))
    np.testing.assert_array_equal(rows, prog.run_fmpy(H, n))


@pytest.mark.slow
@pytest.mark.fmu
def test_closed_loop_of_four_fmus_in_debian11_equals_fmpy(debian11, unzipped, debian11_host):
    n = 1000
    prog = Program.closed_loop(unzipped)
    rows = _run(debian11, prog, debian11_host, n)
    np.testing.assert_array_equal(rows, prog.run_fmpy(H, n))
    assert np.ptp(rows[:, 4]) > 0, "the estimate must move in this loop"
