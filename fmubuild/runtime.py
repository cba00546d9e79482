"""The Python runtime an FMU carries for hosts without Python (``binaries/linux64/python/``).

CPython 3.11 built from Debian bookworm's ``python3.11`` source package (upstream 3.11.2 with Debian's
security patches), for the FMUs' glibc floor: ``make runtime`` (``python -m fmubuild.runtime build``)
fetches the source with ``apt-get source --download-only`` from a private source list under
``build/runtime/`` (nothing is installed on the system and the machine's apt configuration is not
touched), unpacks it with ``dpkg-source -x`` and compiles it with :mod:`fmubuild.toolchain` (zig's clang
for ``x86_64-linux-gnu.2.28``), as a shared libpython. pyexpat links CPython's own copy of expat
(``Modules/expat``) statically; ``_ctypes`` (the standard library's ctypes) links Debian's
``libffi8``, whose library needs GLIBC_2.27 at most and is shipped as Debian builds it; ``zlib`` links the
receiving machine's ``libz.so.1`` (the headers of Debian's ``zlib1g-dev``). The built tree and a key of
everything that went into it are cached in ``build/runtime/``: a second ``make runtime`` with the same
recipe and compiler does nothing and needs no network. Python 3.11 like the build interpreter: the
launcher is compiled against the build interpreter's headers and the standard library is shipped as
3.11 bytecode.

What an FMU carries (:func:`assemble`)::

    python/lib/libpython3.11.so.1.0    python/lib/libffi.so.8 (loaded by the launcher first)
    python/lib/python311.zip           the standard library as .pyc, without tests, GUI and build tools
    python/lib/python3.11/lib-dynload/ the extension modules that need only the C runtime
    python/LICENSE.txt, python/copyright.*   the licences (PSF, Debian's copyright files, expat)

Every shared object of it needs GLIBC_2.28 at most; the receiving machine needs glibc >= 2.28 and libz, no
C++ runtime (the launcher is pure C): see the README's "Platforms".
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import py_compile
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

from fmubuild import toolchain, work_dir

__all__ = ["BUNDLED_LIBS", "DEB_PACKAGES", "DEFAULT_ROOT", "LICENCES", "RUNTIME_DIR", "RuntimeUnavailable", "assemble", "build",
           "debian_mirror", "debootstrap", "fetch_debs", "main", "unpacked"]

VERSION = "3.11"
#: the Debian source package CPython is built from, and the suite it is taken from
SOURCE_PACKAGE, SUITE = f"python{VERSION}", "bookworm"
#: Debian binary packages the build compiles against: libffi (_ctypes) and zlib's headers
DEB_PACKAGES = ("libffi8", "libffi-dev", "zlib1g", "zlib1g-dev")
#: libraries the extension modules link that are shipped beside libpython, loaded by the launcher before it
#: so that their sonames resolve
BUNDLED_LIBS = ("libffi.so.8",)
#: the licences shipped with the runtime: file name in the FMU -> path in the build tree
LICENCES = {"LICENSE.txt": "LICENSE", f"copyright.{SOURCE_PACKAGE}": "copyright.python",
             "copyright.libffi8": "copyright.libffi8", "COPYING.expat": "COPYING.expat"}
#: the keyring Debian's archive is verified with (the machine's own, package debian-archive-keyring)
_KEYRING = "/usr/share/keyrings/debian-archive-keyring.gpg"
#: the checkout's build/runtime, or the user cache folder's runtime/ for an installed package
DEFAULT_ROOT = work_dir("runtime")
#: the runtime's folder inside an FMU, relative to the launcher's binaries/linux64/
RUNTIME_DIR = "python"
#: configure's arguments: a shared libpython, no pip, the optimisation of Debian's build without its
#: profile-guided passes (a build several times longer), no debug information
_CONFIGURE = ("--enable-shared", "--prefix=/usr", "--without-ensurepip", "--with-system-ffi",
              "OPT=-DNDEBUG -fwrapv -O2")
#: modules built by CPython's Makefile rather than setup.py: Debian's security fix to pyexpat includes
#: CPython's internal headers, which a shared module may use only as ``Py_BUILD_CORE_MODULE`` (Debian builds
#: pyexpat into libpython, setup.py builds it without that define)
_SETUP_LOCAL = ("*shared*\n"
                "pyexpat pyexpat.c -DPy_BUILD_CORE_MODULE $(MODULE_PYEXPAT_CFLAGS) $(MODULE_PYEXPAT_LDFLAGS)\n")
#: the version of :func:`build`'s own steps: raised whenever they change what the tree holds
_RECIPE = 3
#: standard-library folders no FMU imports (tests, GUI, packaging and build tools)
_SKIPPED_STDLIB = {"test", "idlelib", "tkinter", "turtledemo", "lib2to3", "ensurepip", "pydoc_data", "site-packages",
                   "dist-packages", "lib-dynload", "__pycache__", "venv", "unittest", "distutils", "sqlite3",
                   "curses", "dbm"}
#: libraries an extension module may link and still be shipped: the C runtime the README asks for
_C_RUNTIME = {"libc.so.6", "libm.so.6", "libz.so.1", "libpthread.so.0", "libdl.so.2", "libutil.so.1", "librt.so.1"}

log = logging.getLogger(__name__)


class RuntimeUnavailable(RuntimeError):
    """The runtime cannot be built here or is not built yet; the message says what to run."""


def _tree(root: Path) -> Path:
    return root / "tree"


def unpacked(root: Path = DEFAULT_ROOT) -> Path:
    """The built runtime under ``root`` (``tree/lib/...``); :class:`RuntimeUnavailable` if :func:`build` has
    not run."""
    tree = _tree(root)
    if not (tree / "lib" / f"python{VERSION}" / "os.py").is_file() or not (tree / "key.json").is_file():
        raise RuntimeUnavailable(f"no built Python runtime in {tree}: run `orchestrate build --runtime` "
                                 f"(in a checkout: make runtime)")
    return tree


def _need(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        raise RuntimeUnavailable(f"{' '.join(missing)} needed to build the runtime (a Debian-based machine; "
                                 "apt-get install dpkg-dev make)")


def fetch_debs(packages: tuple[str, ...], root: Path) -> Path:
    """Download the Debian ``packages`` into ``root/debs`` (``apt-get download``, nothing installed) and unpack
    them into ``root/tree``; the tree. :class:`RuntimeUnavailable` when that fails."""
    _need("apt-get", "dpkg-deb")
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


def _fetch_source(root: Path) -> Path:
    """``apt-get source --download-only`` of :data:`SOURCE_PACKAGE` through a source list of its own under
    ``root/apt`` (the machine's lists are neither read nor changed), unpacked; the source tree."""
    _need("apt-get", "dpkg-source")
    apt = root / "apt"
    (apt / "lists" / "partial").mkdir(parents=True, exist_ok=True)
    (apt / "sources.list").write_text(f"deb-src [signed-by={_KEYRING}] {debian_mirror()} {SUITE} main\n",
                                      encoding="utf-8")
    options = ["-o", f"Dir::Etc::SourceList={apt / 'sources.list'}", "-o", "Dir::Etc::SourceParts=/nonexistent",
               "-o", f"Dir::State::Lists={apt / 'lists'}", "-o", f"Dir::Cache={apt / 'cache'}"]
    res = subprocess.run(["apt-get", *options, "update"], capture_output=True, text=True, check=False, timeout=600)
    if res.returncode != 0:
        raise RuntimeUnavailable(f"apt-get update of the {SUITE} sources failed:\n{res.stderr[-2000:]}")
    download = root / "source"
    if download.exists():
        shutil.rmtree(download)
    download.mkdir()
    res = subprocess.run(["apt-get", *options, "source", "--download-only", SOURCE_PACKAGE], cwd=download,
                         capture_output=True, text=True, check=False, timeout=1200)
    dsc = sorted(download.glob("*.dsc"))
    if res.returncode != 0 or len(dsc) != 1:
        raise RuntimeUnavailable(f"apt-get source {SOURCE_PACKAGE} failed:\n{res.stderr[-2000:]}")
    src = download / "src"
    subprocess.run(["dpkg-source", "-x", dsc[0].name, "src"], cwd=download, capture_output=True, check=True,
                   timeout=600)
    (src / "DSC").write_text(dsc[0].name + "\n", encoding="utf-8")
    return src


def debian_mirror() -> str:
    """The URI of the Debian archive this machine's apt uses for :data:`SUITE` (its sources, one-line or
    deb822); :class:`RuntimeUnavailable` if it has none."""
    stanzas = []
    for path in [Path("/etc/apt/sources.list"), *sorted(Path("/etc/apt/sources.list.d").glob("*"))]:
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            continue
        if path.suffix == ".sources":
            for stanza in text.split("\n\n"):
                fields = dict(line.split(":", 1) for line in stanza.splitlines()
                              if ":" in line and not line.startswith(("#", " ")))
                stanzas += [(uri, fields.get("Suites", "").split()) for uri in fields.get("URIs", "").split()]
        elif path.name == "sources.list" or path.suffix == ".list":
            for line in text.splitlines():
                words = [w for w in line.split("#", 1)[0].split() if not w.startswith("[")]
                if len(words) >= 3 and words[0] == "deb":
                    stanzas.append((words[1], [words[2]]))
    for uri, suites in stanzas:
        if SUITE in suites:
            return uri.rstrip("/")
    raise RuntimeUnavailable(f"this machine's apt sources name no Debian archive for {SUITE}")


def debootstrap(dest: Path, suite: str) -> Path:
    """A minimal Debian root file system of ``suite`` in ``dest`` (``debootstrap --variant=minbase``, from the
    archive of :func:`debian_mirror`), made anew; ``dest``."""
    _need("debootstrap")
    if dest.exists():
        shutil.rmtree(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    res = subprocess.run(["debootstrap", "--variant=minbase", suite, str(dest), debian_mirror()],
                         capture_output=True, text=True, check=False, timeout=3600)
    if res.returncode != 0:
        raise RuntimeUnavailable(f"debootstrap {suite} failed (exit {res.returncode}):\n{res.stdout[-2000:]}"
                                 f"{res.stderr[-2000:]}")
    return dest


def _wrappers(root: Path) -> Path:
    """``cc``, ``ar`` and ``ranlib`` scripts calling the toolchain: configure takes one word per tool."""
    bindir = root / "bin"
    bindir.mkdir(parents=True, exist_ok=True)
    # CPython's Makefile names libpython's soname as -Wl,-h<name>, which zig's linker driver spells -soname
    rewrite = 'for a do shift; case $a in -Wl,-h*) set -- "$@" "-Wl,-soname,${a#-Wl,-h}";; *) set -- "$@" "$a";; esac; done\n'
    for name, cmd in (("cc", toolchain.cc()), ("ar", toolchain.tool("ar")), ("ranlib", toolchain.tool("ranlib"))):
        script = bindir / name
        script.write_text(f"#!/bin/sh\n{rewrite if name == 'cc' else ''}exec {shlex.join(cmd)} \"$@\"\n",
                          encoding="utf-8")
        script.chmod(0o755)
    # setup.py, which builds the extension modules, asks dpkg-architecture for the multiarch folders and
    # adds the build machine's /usr/include/x86_64-linux-gnu (glibc 2.36's headers) and /usr/lib/...; this
    # one, first on PATH, knows none
    stub = bindir / "dpkg-architecture"
    stub.write_text("#!/bin/sh\nexit 1\n", encoding="utf-8")
    stub.chmod(0o755)
    return bindir


def _key() -> dict:
    """What the built runtime depends on besides the source: a change of any of these rebuilds it."""
    zig_version = subprocess.run([str(toolchain.zig()), "version"], capture_output=True, text=True,
                                 check=True).stdout.strip()
    return {"configure": list(_CONFIGURE), "cc": toolchain.cc()[1:], "zig": zig_version, "debs": list(DEB_PACKAGES),
            "source": f"{SOURCE_PACKAGE}/{SUITE}", "setup": _SETUP_LOCAL, "recipe": _RECIPE}


def _lib_dir(tree: Path) -> Path:
    return tree / "usr" / "lib" / "x86_64-linux-gnu"


def _build_date(src: Path) -> str:
    """The make variable giving ``sys.version`` the date of the source's Debian changelog entry instead of
    the compile time (zig rejects ``__DATE__``/``__TIME__``, which make a build unreproducible)."""
    stamp = subprocess.run(["dpkg-parsechangelog", "-S", "Timestamp"], cwd=src, capture_output=True, text=True,
                           check=True).stdout.strip()
    when = time.gmtime(int(stamp))
    return (f"EXTRA_CFLAGS=-DDATE='\"{time.strftime('%b %d %Y', when)}\"' "
            f"-DTIME='\"{time.strftime('%H:%M:%S', when)}\"'")


def _compile(root: Path, obj: Path, jobs: int | None) -> None:
    """Fetch the source and the packages, configure and make CPython in ``obj``."""
    src = _fetch_source(root)
    deps = fetch_debs(DEB_PACKAGES, root / "deps")
    # only these headers and libraries: the compiler sees none of the build machine's others
    include, libdir = root / "deps" / "include", root / "deps" / "lib"
    for d in (include, libdir):
        if d.exists():
            shutil.rmtree(d)
        d.mkdir()
    for header in ("x86_64-linux-gnu/ffi.h", "x86_64-linux-gnu/ffitarget.h", "zlib.h", "zconf.h"):
        shutil.copyfile(deps / "usr" / "include" / header, include / Path(header).name)
    for name, soname in (("libffi.so", "libffi.so.8"), ("libz.so", "libz.so.1")):
        found = [p for d in (_lib_dir(deps), deps / "lib" / "x86_64-linux-gnu") if (p := d / soname).exists()]
        if not found:
            raise RuntimeUnavailable(f"{soname} is not in the unpacked packages {deps}")
        shutil.copyfile(found[0].resolve(), libdir / name)
    bindir = _wrappers(root)
    if obj.exists():
        shutil.rmtree(obj)
    obj.mkdir()
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ.get('PATH', os.defpath)}", "CC": str(bindir / "cc"), "AR": str(bindir / "ar"), "RANLIB": str(bindir / "ranlib"),
           "CPPFLAGS": f"-I{include}", "LDFLAGS": f"-L{libdir}",
           # __FILE__ (in CPython's internal error messages) relative to build/runtime/, not this checkout's path
           "CFLAGS": f"-ffile-prefix-map={root.resolve()}/="}
    log_file = root / "build.log"
    make = ["make", f"-j{jobs or os.cpu_count() or 1}", _build_date(src),
            # the stable-ABI stub libpython3.so is not shipped (zig links no library from libraries only)
            "PY3LIBRARY="]
    with open(log_file, "w", encoding="utf-8") as out:
        # configure named by a relative path: the source folder it records (srcdir, VPATH, which getpath.c
        # compiles into libpython) is then relative too, no path of this checkout
        for cmd in ([os.path.relpath(src / "configure", obj), *_CONFIGURE], make):
            if cmd is make:
                (obj / "Modules" / "Setup.local").write_text(_SETUP_LOCAL, encoding="utf-8")
            log.info("runtime: %s", shlex.join(cmd))
            done = subprocess.run(cmd, cwd=obj, env=env, stdout=out, stderr=subprocess.STDOUT, check=False)
            if done.returncode != 0:
                raise RuntimeUnavailable(f"building CPython failed in {shlex.join(cmd)} (exit {done.returncode}); "
                                         f"see {log_file}")


def build(root: Path = DEFAULT_ROOT, jobs: int | None = None) -> Path:
    """Build the runtime into ``root/tree`` unless the one there has the same key; the tree.

    The layout of ``tree``: ``lib/libpython3.11.so.1.0``, ``lib/libffi.so.8``, ``lib/python3.11/`` (the
    standard library's sources) with ``lib-dynload/``, and the licences, all stripped of debug information.
    """
    root = Path(root)
    key = _key()
    tree = _tree(root)
    try:
        if json.loads((unpacked(root) / "key.json").read_text(encoding="utf-8"))["key"] == key:
            log.info("the runtime in %s is up to date", tree)
            return tree
    except (RuntimeUnavailable, KeyError, ValueError):
        pass
    _need("make", "strip")
    started = time.monotonic()
    obj = root / "obj"
    compiled = obj / "key.json"
    try:  # compiled by an earlier call that failed later: only the tree is made again
        resume = json.loads(compiled.read_text(encoding="utf-8")) == key
    except (OSError, ValueError):
        resume = False
    if not resume:
        _compile(root, obj, jobs)
        compiled.write_text(json.dumps(key), encoding="utf-8")
    src, deps = root / "source" / "src", root / "deps" / "tree"
    if tree.exists():
        shutil.rmtree(tree)
    lib = tree / "lib"
    stdlib = lib / f"python{VERSION}"
    shutil.copytree(src / "Lib", stdlib, ignore=shutil.ignore_patterns("__pycache__"))
    dynload = stdlib / "lib-dynload"
    dynload.mkdir()
    libpython = f"libpython{VERSION}.so.1.0"
    shutil.copyfile(obj / libpython, lib / libpython)
    for so in (obj / "build").glob(f"lib.*-{VERSION}/*.so"):
        if not so.stem.endswith("_failed"):  # setup.py's name for a module that does not import
            shutil.copyfile(so, dynload / so.name)
    shutil.copyfile(_lib_dir(deps) / "libffi.so.8", lib / "libffi.so.8", follow_symlinks=True)
    for so in [lib / libpython, lib / "libffi.so.8", *dynload.glob("*.so")]:
        subprocess.run([*toolchain.tool("strip"), "--strip-unneeded", str(so)], check=True)
    shutil.copyfile(src / "LICENSE", tree / "LICENSE")
    shutil.copyfile(src / "debian" / "copyright", tree / "copyright.python")
    shutil.copyfile(deps / "usr" / "share" / "doc" / "libffi8" / "copyright", tree / "copyright.libffi8")
    shutil.copyfile(src / "Modules" / "expat" / "COPYING", tree / "COPYING.expat")
    (tree / "key.json").write_text(json.dumps({"key": key, "source": (src / "DSC").read_text().strip(),
                                               "seconds": round(time.monotonic() - started)}, indent=1),
                                   encoding="utf-8")
    log.info("built the runtime from %s in %.0f s", (src / "DSC").read_text().strip(), time.monotonic() - started)
    return tree


def _needed(so: Path) -> set[str]:
    out = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    return {line.split("[", 1)[1].split("]", 1)[0] for line in out.splitlines() if "(NEEDED)" in line}


def assemble(out: Path, root: Path = DEFAULT_ROOT) -> Path:
    """Write the runtime folder ``out`` (the layout of the module docstring) from the built tree."""
    if sys.version_info[:2] != tuple(int(p) for p in VERSION.split(".")):
        raise RuntimeUnavailable(f"the runtime's bytecode is compiled by Python {VERSION}; this is "
                                 f"{sys.version_info[0]}.{sys.version_info[1]}")
    tree = unpacked(root)
    stdlib = tree / "lib" / f"python{VERSION}"
    lib = out / "lib"
    dynload = lib / f"python{VERSION}" / "lib-dynload"
    dynload.mkdir(parents=True)
    libpython = f"libpython{VERSION}.so.1.0"
    for name in (libpython, *BUNDLED_LIBS):
        shutil.copyfile(tree / "lib" / name, lib / name)
    for name, built in LICENCES.items():
        shutil.copyfile(tree / built, out / name)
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
    ap = argparse.ArgumentParser(description="Build the FMUs' Python runtime from Debian's CPython source.")
    ap.add_argument("command", choices=("build", "debootstrap"),
                    help="build: the runtime into --root; debootstrap: a minimal Debian --suite into --root")
    ap.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    ap.add_argument("--suite", default="bullseye", help="the Debian release of `debootstrap`")
    ap.add_argument("--jobs", type=int, default=None, help="parallel compile jobs (default: the CPU count)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        print(build(args.root, args.jobs) if args.command == "build" else debootstrap(args.root, args.suite))
    except (RuntimeUnavailable, toolchain.ToolchainUnavailable) as exc:
        print(f"fmubuild.runtime: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
