"""Make pythonfmu FMUs loadable by non-Python FMI hosts (C/C++ tools, OSP libcosim).

pythonfmu 0.7.0's ``binaries/linux64/<id>.so`` expects to be loaded into a running Python: it does not
link libpython, so a C host fails with ``undefined symbol: _Py_NoneStruct``, and a host that loads it
``RTLD_LOCAL`` (FMI Library, libcosim) would hide Python's symbols from Python's own extension
modules even if it did. :func:`add_launcher` therefore moves that binary to ``<id>_pythonfmu.so`` and
puts the small C launcher of ``native/launcher.c`` in its place. The launcher loads libpython
``RTLD_GLOBAL`` when the process has no Python yet, initializes an isolated interpreter that behaves like
the build venv's ``python`` (same ``sys.prefix`` and site-packages), and forwards every FMI 2.0
co-simulation call to the pythonfmu binary. In a Python host (fmpy) it finds the running interpreter
and only forwards, so the numbers are those of the bare pythonfmu binary. In every host it checks the
arguments pythonfmu would crash on or misread first (the resource URI, decoded per RFC 3986; the
instance name; the GUID, which the build records in ``resources/``:data:`GUID_FILE`; the FMU type; NULL
or non-UTF-8 strings and NULL arrays): a refusal is ``NULL`` or ``fmi2Error`` and one logged line.

The launcher is compiled at FMU build time with the system C compiler against the build interpreter's
headers (Python 3.11). In a host without Python it runs the FMU on the runtime the FMU carries
(:mod:`fmubuild.runtime`, ``binaries/linux64/python/``), found relative to the launcher's own file;
``SARC_FMU_LIBPYTHON`` overrides it. Only an FMU built without that runtime falls back to what the build
recorded (libpython path, venv python, base prefix), which ties it to this machine's Python. If the
build Python has no shared libpython (``Py_ENABLE_SHARED`` = 0, e.g. a static pyenv build), a libpython
of the same minor version found by the loader (``ldconfig``) is used for that record instead; if there
is none, or no C compiler, the FMU is left as pythonfmu made it and a warning says why.
"""
from __future__ import annotations

import ctypes.util
import logging
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

from fmubuild.runtime import RUNTIME_DIR

SOURCE = Path(__file__).resolve().parent / "native" / "launcher.c"
#: suffix of the original pythonfmu binary once the launcher has taken its name
INNER_SUFFIX = "_pythonfmu.so"
PLATFORM_DIR = "binaries/linux64/"
#: the file of ``resources/`` holding the FMU's GUID, which the launcher compares with the host's ``fmuGUID``
GUID_FILE = "fmu_guid.txt"

__all__ = ["GUID_FILE", "INNER_SUFFIX", "LauncherUnavailable", "PythonRuntime", "SOURCE", "add_launcher",
           "compile_launcher", "python_runtime"]

log = logging.getLogger(__name__)


class LauncherUnavailable(RuntimeError):
    """No launcher can be built here (no compiler, no shared libpython); the message says which."""


@dataclass(frozen=True)
class PythonRuntime:
    """What the launcher needs to know about the interpreter the FMU's Python code will run on."""

    libpython: str  # absolute path, or a soname for the dynamic loader to search
    soname: str
    executable: str  # the build venv's python: the embedded interpreter takes its sys.prefix
    home: str  # sys.base_prefix, used when ``executable`` is gone
    include: str


def _mapped_libpython() -> str | None:
    """The libpython this very process runs on, if it is a shared one (exact, whatever its name)."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            for line in maps:
                path = line.rsplit(None, 1)[-1]
                if "/libpython3" in path and ".so" in path:
                    return path
    except OSError:
        pass
    return None


def python_runtime() -> PythonRuntime:
    """Locate the shared libpython matching the running interpreter.

    Raises :class:`LauncherUnavailable` when none exists.
    """
    ver = f"{sys.version_info.major}.{sys.version_info.minor}"
    soname = sysconfig.get_config_var("INSTSONAME") or f"libpython{ver}.so.1.0"
    candidates = []
    if sysconfig.get_config_var("Py_ENABLE_SHARED"):
        candidates.append(_mapped_libpython())
        libdir = sysconfig.get_config_var("LIBDIR") or ""
        for name in (soname, sysconfig.get_config_var("LDLIBRARY") or ""):
            candidates.append(os.path.join(libdir, name) if name else None)
    found = next((c for c in candidates if c and os.path.isfile(c)), None)
    if found is None:
        # Static build: the loader may know a same-version libpython (another build of the same
        # minor version is ABI compatible with this stdlib and its extension modules).
        found = ctypes.util.find_library(f"python{ver}")
        if found is None:
            raise LauncherUnavailable(
                f"Python {sys.executable} has no shared libpython (Py_ENABLE_SHARED="
                f"{sysconfig.get_config_var('Py_ENABLE_SHARED')}) and the loader knows no "
                f"libpython{ver}.so; install one (Debian: apt-get install libpython{ver}) or use a "
                f"Python built with --enable-shared")
        log.warning("Python %s is static; the launcher will load %s found by the loader", ver, found)
    return PythonRuntime(
        libpython=os.path.realpath(found) if os.path.isabs(found) else found,
        soname=soname,
        executable=os.path.abspath(sys.executable),
        home=sys.base_prefix,
        include=sysconfig.get_paths()["include"],
    )


def _c_string(value: str) -> str:
    if '"' in value or "\\" in value:
        raise LauncherUnavailable(f"path {value!r} cannot be embedded in the launcher")
    return f'"{value}"'


def compile_launcher(out: Path, runtime: PythonRuntime | None = None) -> Path:
    """Compile ``native/launcher.c`` into the shared library ``out``.

    Raises :class:`LauncherUnavailable` when there is no C compiler or no shared libpython.
    """
    runtime = runtime or python_runtime()
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not cc:
        raise LauncherUnavailable("no C compiler (gcc or cc, or $CC) on PATH")
    defines = {
        "SARC_LIBPYTHON": runtime.libpython,
        "SARC_LIBPYTHON_SONAME": runtime.soname,
        "SARC_PYTHON_EXE": runtime.executable,
        "SARC_PYTHON_HOME": runtime.home,
        "GUID_FILE": GUID_FILE,
    }
    cmd = [*shlex.split(cc), "-shared", "-fPIC", "-O2", "-Wall", "-Werror",
           # no undefined symbol may remain: Python is reached only through dlsym
           "-Wl,-z,defs", f"-I{runtime.include}", f"-I{SOURCE.parent}",
           *(f"-D{k}={_c_string(v)}" for k, v in defines.items()),
           "-o", str(out), str(SOURCE), "-ldl", "-lpthread"]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise LauncherUnavailable(f"compiling {SOURCE.name} failed:\n{shlex.join(cmd)}\n{res.stderr}")
    return out


def add_launcher(fmu: Path, launcher: Path, runtime: Path | None = None) -> bool:
    """Put ``launcher`` in ``fmu`` as its linux64 binary; the pythonfmu binary becomes ``<id>_pythonfmu.so``.

    ``runtime``: a folder made by :func:`fmubuild.runtime.assemble`, added beside the launcher as
    ``binaries/linux64/python/`` (the launcher finds it relative to itself). The GUID pythonfmu wrote into
    ``modelDescription.xml`` (a new one per build) goes to ``resources/``:data:`GUID_FILE`, so that the
    launcher refuses a host whose ``fmuGUID`` is another. Returns False (FMU untouched) if the FMU has no
    linux64 binary or already has the launcher.
    """
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zin:
        names = zin.namelist()
        binaries = [n for n in names if n.startswith(PLATFORM_DIR) and n.endswith(".so")]
        if any(n.endswith(INNER_SUFFIX) for n in binaries) or len(binaries) != 1:
            return False
        binary = binaries[0]
        inner = binary[: -len(".so")] + INNER_SUFFIX
        description = zin.getinfo("modelDescription.xml")
        guid = ElementTree.fromstring(zin.read(description)).get("guid")
        if not guid:
            raise LauncherUnavailable(f"{fmu} has no GUID in its modelDescription.xml")
        fd, tmp = tempfile.mkstemp(suffix=".fmu", dir=fmu.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
                for info in zin.infolist():
                    data = zin.read(info)
                    if info.filename == binary:
                        info.filename = inner
                    zout.writestr(info, data)
                launcher_info = zipfile.ZipInfo.from_file(launcher, binary)
                launcher_info.compress_type = zipfile.ZIP_DEFLATED
                zout.writestr(launcher_info, Path(launcher).read_bytes())
                guid_info = zipfile.ZipInfo("resources/" + GUID_FILE, description.date_time)
                guid_info.compress_type, guid_info.external_attr = zipfile.ZIP_DEFLATED, 0o644 << 16
                zout.writestr(guid_info, guid + "\n")
                for path in sorted(Path(runtime).rglob("*")) if runtime is not None else ():
                    if path.is_file():
                        info = zipfile.ZipInfo.from_file(path, PLATFORM_DIR + RUNTIME_DIR + "/"
                                                         + path.relative_to(runtime).as_posix())
                        info.compress_type = zipfile.ZIP_DEFLATED
                        zout.writestr(info, path.read_bytes())
            os.replace(tmp, fmu)
        except BaseException:
            os.unlink(tmp)
            raise
    return True
