"""The C compiler of everything native an FMU carries: zig's clang for the glibc floor :data:`GLIBC_FLOOR`.

An FMU's shared objects are loaded on the machines users have, not on the build machine. Compiled by the
build machine's gcc against its glibc, they would ask for that glibc's newest symbol versions (``hypot``
at GLIBC_2.35, ``dlopen`` at 2.34); compiled by zig (PyPI ``ziglang``, pinned in pyproject.toml) for
``x86_64-linux-gnu.2.28`` they link against glibc 2.28's symbol versions, whatever glibc builds them: the
manylinux_2_28 floor (RHEL 8+, Ubuntu 20.04+, Debian 10+). zig ships that glibc's headers and stubs, so it
sees none of the build machine's headers or libraries either; a library it needs beyond the C runtime is
given explicitly (:mod:`fmubuild.runtime`). The code is built for the baseline x86-64 (no FMA), with
``-ffp-contract=off``, so compiled arithmetic rounds as the C source says on every machine.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from fmubuild import work_dir

__all__ = ["GLIBC_FLOOR", "TARGET", "ToolchainUnavailable", "cc", "tool", "zig"]

#: the newest glibc symbol version any shared object of an FMU may need
GLIBC_FLOOR = (2, 28)
TARGET = f"x86_64-linux-gnu.{GLIBC_FLOOR[0]}.{GLIBC_FLOOR[1]}"
#: where zig keeps what it compiles once (glibc stubs, compiler-rt): the checkout's build/ (the user cache
#: folder of an installed package), not zig's default under $HOME
CACHE = work_dir("zig-cache")


class ToolchainUnavailable(RuntimeError):
    """zig is not installed (the ``ziglang`` package of pyproject.toml); the message says what to run."""


def zig() -> Path:
    """The zig executable of the installed ``ziglang`` package."""
    try:
        import ziglang
    except ImportError as exc:
        raise ToolchainUnavailable("the ziglang package is not installed: pip install sarc-fmi installs it "
                                   "(in a checkout: make setup)") from exc
    exe = Path(ziglang.__file__).resolve().parent / "zig"
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        raise ToolchainUnavailable(f"{exe} is not an executable zig: reinstall ziglang")
    return exe


def _environment() -> None:
    # zig's default cache is under $HOME; keep it with the build's other caches
    CACHE.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("ZIG_GLOBAL_CACHE_DIR", str(CACHE))
    os.environ.setdefault("ZIG_LOCAL_CACHE_DIR", str(CACHE))


def cc() -> list[str]:
    """The command of the C compiler for :data:`TARGET` (arguments follow it)."""
    _environment()
    return [str(zig()), "cc", "-target", TARGET, "-mcpu=baseline", "-ffp-contract=off",
            # zig's clang turns on UBSan traps when no -O is given; the FMUs' code never carries them
            "-fno-sanitize=all"]


def tool(name: str) -> list[str]:
    """The command of zig's ``ar`` or ``ranlib``, or of ``strip`` from binutils (zig has none)."""
    if name == "strip":
        found = shutil.which("strip")
        if found is None:
            raise ToolchainUnavailable("strip (binutils) is not on PATH")
        return [found]
    _environment()
    return [str(zig()), name]
