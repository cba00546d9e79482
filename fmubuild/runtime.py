"""The Python runtime an FMU carries for hosts without Python (``binaries/linux64/python/``).

Source: Debian's ``libpython3.11`` packages (``libpython3.11-minimal``, ``-stdlib``, ``libpython3.11`` and
``libexpat1`` and ``libffi8``, which libpython and _ctypes link), fetched with ``apt-get download`` and unpacked with ``dpkg-deb -x``
into ``build/runtime/`` (``make runtime``; nothing is installed on the system). They are the one
relocatable CPython a fresh machine gets from a package registry here, security-maintained, and their
libpython builds in most extension modules (math, _struct, _pickle, zlib, pyexpat), so few ``.so`` files
follow it. Python 3.11 like the build interpreter: the launcher is compiled against the build
interpreter's headers and the standard library is shipped as 3.11 bytecode.

What an FMU carries (:func:`assemble`)::

    python/lib/libpython3.11.so.1.0    python/lib/libexpat.so.1, libffi.so.8 (loaded by the launcher first)
    python/lib/python311.zip           the standard library as .pyc, without tests, GUI and build tools
    python/lib/python3.11/lib-dynload/ the extension modules that need only the C runtime
    python/LICENSE.txt, python/copyright.*   the licences (PSF, Debian's copyright files, expat)

The receiving machine needs glibc >= 2.36 (libexpat's ``arc4random_buf``, libpython's ``hypot@GLIBC_2.35``)
and libz, no C++ runtime (the launcher is pure C): see the README's "Platforms".
"""
from __future__ import annotations

import argparse
import logging
import os
import py_compile
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

__all__ = ["BUNDLED_LIBS", "DEB_PACKAGES", "DEFAULT_ROOT", "RUNTIME_DIR", "RuntimeUnavailable", "assemble", "fetch",
           "fetch_debs", "main", "unpacked"]

VERSION = "3.11"
#: Debian packages of the runtime, in dependency order
DEB_PACKAGES = (f"libpython{VERSION}-minimal", f"libpython{VERSION}-stdlib", f"libpython{VERSION}", "libexpat1",
                "libffi8")
#: libraries of those packages that libpython (expat) and _ctypes (ffi, imported by the adapter) link:
#: shipped beside libpython, loaded by the launcher before it so that their sonames resolve
BUNDLED_LIBS = ("libexpat.so.1", "libffi.so.8")
DEFAULT_ROOT = Path(__file__).resolve().parent.parent / "build" / "runtime"
#: the runtime's folder inside an FMU, relative to the launcher's binaries/linux64/
RUNTIME_DIR = "python"
#: standard-library folders no FMU imports (tests, GUI, packaging and build tools)
_SKIPPED_STDLIB = {"test", "idlelib", "tkinter", "turtledemo", "lib2to3", "ensurepip", "pydoc_data", "site-packages",
                   "dist-packages", "lib-dynload", "__pycache__", "venv", "unittest", "distutils", "sqlite3",
                   "curses", "dbm"}
#: libraries an extension module may link and still be shipped: the C runtime the README asks for
_C_RUNTIME = {"libc.so.6", "libm.so.6", "libz.so.1", "libpthread.so.0", "libdl.so.2"}

log = logging.getLogger(__name__)


class RuntimeUnavailable(RuntimeError):
    """The Debian packages cannot be fetched or are not unpacked yet; the message says what to run."""


def _tree(root: Path) -> Path:
    return root / "tree"


def unpacked(root: Path = DEFAULT_ROOT) -> Path:
    """The unpacked packages under ``root``; :class:`RuntimeUnavailable` if :func:`fetch` has not run."""
    tree = _tree(root)
    if not (tree / "usr" / "lib" / f"python{VERSION}" / "os.py").is_file():
        raise RuntimeUnavailable(f"no unpacked Python runtime in {tree}: run `make runtime` "
                                 f"(python -m fmubuild.runtime fetch)")
    return tree


def fetch_debs(packages: tuple[str, ...], root: Path) -> Path:
    """Download the Debian ``packages`` into ``root/debs`` (``apt-get download``, nothing installed) and unpack
    them into ``root/tree`` (``dpkg-deb -x``); the tree. :class:`RuntimeUnavailable` when that fails."""
    if shutil.which("apt-get") is None or shutil.which("dpkg-deb") is None:
        raise RuntimeUnavailable(f"apt-get and dpkg-deb are needed to fetch {' '.join(packages)} (a Debian-based "
                                 "machine)")
    debs = root / "debs"
    if debs.exists():
        shutil.rmtree(debs)
    debs.mkdir(parents=True)
    def download() -> subprocess.CompletedProcess:
        return subprocess.run(["apt-get", "download", *packages], cwd=debs, capture_output=True, text=True,
                              check=False, timeout=600)

    res = download()
    if res.returncode != 0 and os.geteuid() == 0:
        # a fresh machine may have no package lists yet; as root, fetch them once and try again
        subprocess.run(["apt-get", "update", "-qq"], capture_output=True, text=True, check=False, timeout=600)
        res = download()
    files = sorted(debs.glob("*.deb"))
    if res.returncode != 0 or len(files) != len(packages):
        raise RuntimeUnavailable(f"apt-get download {' '.join(packages)} failed (run apt-get update?):\n"
                                 f"{res.stderr}")
    tree = _tree(root)
    if tree.exists():
        shutil.rmtree(tree)
    for deb in files:
        subprocess.run(["dpkg-deb", "-x", str(deb), str(tree)], check=True, timeout=300)
    return tree


def fetch(root: Path = DEFAULT_ROOT) -> Path:
    """Download :data:`DEB_PACKAGES` into ``root/debs`` and unpack them into ``root/tree``."""
    fetch_debs(DEB_PACKAGES, root)
    return unpacked(root)


def _needed(so: Path) -> set[str]:
    out = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    return {line.split("[", 1)[1].split("]", 1)[0] for line in out.splitlines() if "(NEEDED)" in line}


def assemble(out: Path, root: Path = DEFAULT_ROOT) -> Path:
    """Write the runtime folder ``out`` (the layout of the module docstring) from the unpacked packages."""
    if sys.version_info[:2] != tuple(int(p) for p in VERSION.split(".")):
        raise RuntimeUnavailable(f"the runtime's bytecode is compiled by Python {VERSION}; this is "
                                 f"{sys.version_info[0]}.{sys.version_info[1]}")
    tree = unpacked(root)
    stdlib = tree / "usr" / "lib" / f"python{VERSION}"
    lib = out / "lib"
    dynload = lib / f"python{VERSION}" / "lib-dynload"
    dynload.mkdir(parents=True)
    libpython = f"libpython{VERSION}.so.1.0"
    shutil.copyfile(tree / "usr" / "lib" / "x86_64-linux-gnu" / libpython, lib / libpython)
    for name in BUNDLED_LIBS:
        found = [p for p in (tree / "lib" / "x86_64-linux-gnu" / name, tree / "usr" / "lib" / "x86_64-linux-gnu" / name)
                 if p.exists()]
        if not found:
            raise RuntimeUnavailable(f"{name} is not in the unpacked packages {tree}: run `make runtime` again")
        shutil.copyfile(found[0].resolve(), lib / name)
    shutil.copyfile(stdlib / "LICENSE.txt", out / "LICENSE.txt")
    for package in DEB_PACKAGES:
        shutil.copyfile(tree / "usr" / "share" / "doc" / package / "copyright", out / f"copyright.{package}")
    with tempfile.TemporaryDirectory(prefix="sarc_pyc_") as tmp, \
            zipfile.ZipFile(lib / f"python{VERSION.replace('.', '')}.zip", "w", zipfile.ZIP_DEFLATED) as z:
        pyc = Path(tmp) / "m.pyc"
        for src in sorted(stdlib.rglob("*.py")):
            rel = src.relative_to(stdlib)
            if set(rel.parts[:-1]) & _SKIPPED_STDLIB or rel.parts[0].startswith("config-"):
                continue
            # unchecked: the zip never changes, so the interpreter need not stat a source
            py_compile.compile(str(src), cfile=str(pyc), dfile=str(rel), doraise=True,
                               invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
            z.write(pyc, str(rel.with_suffix(".pyc")))
    for so in sorted((stdlib / "lib-dynload").glob("*.so")):
        name = so.name.split(".")[0]
        if not name.startswith(("_test", "xx", "_xx", "_ctypes_test")) and _needed(so) <= _C_RUNTIME | set(BUNDLED_LIBS):
            shutil.copyfile(so, dynload / so.name)
    for so in [lib / libpython, *(lib / name for name in BUNDLED_LIBS), *dynload.glob("*.so")]:
        so.chmod(0o755)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Fetch (apt-get download + dpkg-deb -x) the FMUs' Python runtime.")
    ap.add_argument("command", choices=("fetch",))
    ap.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        print(fetch(args.root))
    except RuntimeUnavailable as exc:
        print(f"fmubuild.runtime: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
