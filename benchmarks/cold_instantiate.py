"""Cold instantiate of each FMU, its size and the glibc it needs (``make bench-cold``).

C host: unzip the ``.fmu`` into a fresh folder, then a fresh process of ``tests/native/host.c`` with an
empty environment loads the launcher, which starts the FMU's bundled Python, instantiates and initializes
the FMU (setup, enter and exit initialization) and frees it. fmpy: a fresh interpreter that has imported
fmpy times extract + instantiate + initialize in process (the host's Python start is not counted). The
median and the worst of ``--repeat`` runs are printed; the budget is 1 s per FMU in the C host.

The glibc floor is the newest ``GLIBC_x.y`` (and ``GLIBCXX_``) symbol version any shipped ELF file needs.
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

from fmpy import read_model_description

ROOT = Path(__file__).resolve().parent.parent
HOST_SRC = ROOT / "tests" / "native" / "host.c"
FMI_HEADERS = ROOT / "fmubuild" / "native" / "fmi2"
BUDGET_S = 1.0

_FMPY_COLD = """
import sys, time
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
t0 = time.perf_counter()
d = extract(sys.argv[1], sys.argv[2])
md = read_model_description(d)
s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="cold")
s.instantiate()
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
s.exitInitializationMode()
print(time.perf_counter() - t0)
s.terminate()
s.freeInstance()
"""


def _host(tmp: Path) -> Path:
    exe = tmp / "host"
    subprocess.run(["gcc", "-O1", f"-I{FMI_HEADERS}", "-o", str(exe), str(HOST_SRC), "-ldl"], check=True)
    return exe


def cold_c_host(host: Path, fmu: Path, tmp: Path) -> tuple[float, float]:
    """Seconds to unzip ``fmu`` and to run the C host through instantiate + initialize."""
    t0 = time.perf_counter()
    with zipfile.ZipFile(fmu) as z:
        z.extractall(tmp)
    for info in zipfile.ZipFile(fmu).infolist():  # zipfile drops the mode bits the FMU records
        mode = info.external_attr >> 16
        if mode:
            (tmp / info.filename).chmod(mode & 0o777)
    t1 = time.perf_counter()
    md = read_model_description(str(tmp))
    mid = md.coSimulation.modelIdentifier
    subprocess.run([str(host), "0.0004", "0", "fmu", mid, str(tmp / "binaries" / "linux64" / f"{mid}.so"),
                    (tmp / "resources").as_uri(), md.guid], env={}, check=True, capture_output=True, timeout=60)
    return t1 - t0, time.perf_counter() - t1


def cold_fmpy(fmu: Path, tmp: Path) -> float:
    out = subprocess.run([sys.executable, "-c", _FMPY_COLD, str(fmu), str(tmp)], check=True, capture_output=True,
                         text=True, timeout=60).stdout
    return float(out.split()[0])


def glibc_floor(fmu: Path) -> dict[str, str]:
    """The newest GLIBC and GLIBCXX symbol versions needed by the ELF files inside ``fmu``."""
    need: dict[str, tuple[int, ...]] = {}
    with tempfile.TemporaryDirectory() as tmp, zipfile.ZipFile(fmu) as z:
        for name in z.namelist():
            if not (name.endswith(".so") or ".so." in name):
                continue
            path = Path(z.extract(name, tmp))
            dump = subprocess.run(["objdump", "-T", str(path)], capture_output=True, text=True, check=False).stdout
            for lib, ver in re.findall(r"\b(GLIBC|GLIBCXX)_(\d+(?:\.\d+)*)\b", dump):
                v = tuple(int(p) for p in ver.split("."))
                need[lib] = max(need.get(lib, v), v)
    return {lib: ".".join(map(str, v)) for lib, v in sorted(need.items())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu-dir", type=Path, default=ROOT / "dist" / "fmus")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", type=Path, help="also write the numbers here")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat {args.repeat}: must be >= 1")
    from fmus.registry import FMUS

    rows = {}
    with tempfile.TemporaryDirectory(prefix="sarc_cold_") as tmp:
        host = _host(Path(tmp))
        for name in FMUS:
            fmu = args.fmu_dir / f"{name}.fmu"
            unzip, run, py = [], [], []
            for k in range(args.repeat):
                u, r = cold_c_host(host, fmu, Path(tmp) / f"{name}-c{k}")
                unzip.append(u)
                run.append(r)
                py.append(cold_fmpy(fmu, Path(tmp) / f"{name}-py{k}"))
            total = [u + r for u, r in zip(unzip, run)]
            rows[name] = {"size_mb": fmu.stat().st_size / 1e6, "c_host_s": statistics.median(total),
                          "c_host_max_s": max(total), "unzip_s": statistics.median(unzip),
                          "fmpy_s": statistics.median(py), "glibc": glibc_floor(fmu)}
    print(f"cold instantiate, median (worst) of {args.repeat}; budget {BUDGET_S:.0f} s in the C host\n")
    print("| FMU | size [MB] | C host [ms] | of which unzip [ms] | fmpy [ms] | needs |")
    print("|---|---:|---:|---:|---:|---|")
    for name, r in rows.items():
        needs = ", ".join(f"{lib} {v}" for lib, v in r["glibc"].items())
        print(f"| {name} | {r['size_mb']:.2f} | {1e3 * r['c_host_s']:.0f} ({1e3 * r['c_host_max_s']:.0f}) | "
              f"{1e3 * r['unzip_s']:.0f} | {1e3 * r['fmpy_s']:.0f} | {needs} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2), encoding="utf-8")
    over = [n for n, r in rows.items() if r["c_host_s"] > BUDGET_S]
    if over:
        print(f"\nover the {BUDGET_S} s budget: {', '.join(over)}")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
