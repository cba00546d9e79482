"""Helpers shared by test modules of several subjects: a fixed-step program for the C host
``native/host.c``, FMI calls through fmpy in a fresh process, the C host of ``native/args_host.c``, and
an SSP archive stripped of its parameter bindings."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from hypothesis import HealthCheck, settings
from lxml import etree

from orchestrate import ssp

def value_reference(md, name):
    return next(v.valueReference for v in md.modelVariables if v.name == name)



class Program:
    """A fixed-step co-simulation program in the vocabulary of ``host.c``, by variable names."""

    def __init__(self, fmus, names, binary="{id}.so"):
        self.fmus, self.names, self.binary = fmus, names, binary
        self.sets, self.body, self.outs = [], [], []

    def set(self, fmu, var, value):
        self.sets.append((fmu, var, value))
        return self

    def copy(self, src, svar, dst, dvar):
        self.body.append(("copy", src, svar, dst, dvar))
        return self

    def step(self, fmu):
        self.body.append(("step", fmu))
        return self

    def print(self):
        self.body.append(("print",))
        return self

    def out(self, fmu, var):
        self.outs.append((fmu, var))
        return self

    @classmethod
    def alone(cls, fmus, name, **kw) -> "Program":
        """FMU ``name`` alone, every Real input held at 0.25, printing every Real output."""
        md = fmus[name][1]
        prog = cls(fmus, [name], **kw)
        for v in md.modelVariables:
            if v.causality == "input" and v.type == "Real":
                prog.set(name, v.name, 0.25)
        prog.print().step(name)
        for v in md.modelVariables:
            if v.causality == "output" and v.type == "Real":
                prog.out(name, v.name)
        return prog

    @classmethod
    def closed_loop(cls, fmus, **kw) -> "Program":
        """The four-FMU closed loop (plant, trajectory, feed-through controller, estimator) in Gauss–Seidel
        order, printing x, x_d, u, m_hat and P_trace (column 4 moves when the estimator works)."""
        prog = cls(fmus, ["Plant", "Trajectory", "Controller", "Estimator"], **kw)
        for src, svar, dvar in [("Plant", "x_meas", "x_meas"), ("Trajectory", "x_d", "x_d"),
                                ("Trajectory", "v_d", "v_d"), ("Trajectory", "a_d", "a_d"),
                                ("Plant", "v", "v_true"), ("Estimator", "m_hat", "m_hat")]:
            prog.copy(src, svar, "Controller", dvar)
        for src, var in [("Controller", "u"), ("Plant", "x_meas"), ("Trajectory", "x_d"), ("Trajectory", "v_d"),
                         ("Trajectory", "a_d"), ("Controller", "z2")]:
            prog.copy(src, var, "Estimator", var)
        prog.step("Controller").copy("Controller", "u", "Plant", "u").print() \
            .step("Plant").step("Trajectory").step("Estimator")
        for fmu, var in [("Plant", "x"), ("Trajectory", "x_d"), ("Controller", "u"), ("Estimator", "m_hat"),
                         ("Estimator", "P_trace")]:
            prog.out(fmu, var)
        return prog

    def _md(self, name):
        return self.fmus[name][1]

    def argv(self, host, h, n):
        args = [str(host), repr(h), str(n)]
        for name in self.names:
            d, md = self.fmus[name]
            mid = md.coSimulation.modelIdentifier
            args += ["fmu", name, str(d / "binaries" / "linux64" / self.binary.format(id=mid)),
                     (d / "resources").as_uri(), md.guid]
        for fmu, var, value in self.sets:
            args += ["set", fmu, str(value_reference(self._md(fmu), var)), repr(value)]
        for item in self.body:
            if item[0] == "copy":
                _, s, sv, t, tv = item
                args += ["copy", s, str(value_reference(self._md(s), sv)), t, str(value_reference(self._md(t), tv))]
            else:
                args += list(item[:1]) + list(item[1:])
        for fmu, var in self.outs:
            args += ["out", fmu, str(value_reference(self._md(fmu), var))]
        return args

    def run_native(self, host, h, n):
        res = subprocess.run(self.argv(host, h, n), env={}, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        return np.loadtxt(res.stdout.splitlines(), ndmin=2)

    def run_chroot(self, root, host, h, n):
        """The program in ``root`` (a chroot holding the C runtime only): each FMU folder is copied to the
        same path inside it, the host to ``/host``; no Python is visible there, the FMUs' own runtime runs."""
        for name in self.names:
            d = self.fmus[name][0]
            inside = root / d.relative_to("/")
            if not inside.exists():
                shutil.copytree(d, inside, symlinks=True)
        shutil.copy2(host, root / "host")
        argv = ["/host", *self.argv(host, h, n)[1:]]
        res = subprocess.run([shutil.which("chroot") or "/usr/sbin/chroot", str(root), *argv], env={},
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr[-3000:] + res.stdout[-1000:]
        return np.loadtxt(res.stdout.splitlines(), ndmin=2)

    def run_fmpy(self, h, n, binary=None):
        """The same program in this process through fmpy; ``binary`` picks the library by identifier."""
        slaves = {}
        for name in self.names:
            d, md = self.fmus[name]
            mid = md.coSimulation.modelIdentifier
            s = FMU2Slave(guid=md.guid, unzipDirectory=str(d), instanceName=name,
                          modelIdentifier=(binary or "{id}").format(id=mid))
            s.instantiate()
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            slaves[name] = s
        for fmu, var, value in self.sets:
            slaves[fmu].setReal([value_reference(self._md(fmu), var)], [value])
        for s in slaves.values():
            s.exitInitializationMode()
        body = []
        for item in self.body:
            if item[0] == "copy":
                _, src, svar, dst, dvar = item
                body.append(("copy", slaves[src], value_reference(self._md(src), svar), slaves[dst],
                             value_reference(self._md(dst), dvar)))
            else:
                body.append((item[0], slaves.get(item[1]) if len(item) > 1 else None))
        outs = [(slaves[f], value_reference(self._md(f), v)) for f, v in self.outs]
        rows = []
        for k in range(n):
            t = k * h
            for kind, a, *rest in body:
                if kind == "copy":
                    rest[1].setReal([rest[2]], a.getReal([rest[0]]))
                elif kind == "step":
                    a.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                else:
                    rows.append([t] + [s.getReal([vr])[0] for s, vr in outs])
        for s in slaves.values():
            s.terminate()
            s.freeInstance()
        return np.array(rows)


def unzipped(fmu_dir, name, folder):
    """FMU ``name`` extracted into ``folder`` (bytes or str); its model description."""
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        z.extractall(os.fsdecode(folder))
    return read_model_description(str(fmu_dir / f"{name}.fmu"))


def no_signal(p):
    assert p.returncode >= 0, f"killed by signal {-p.returncode}: {p.stderr[-2000:]}"
    return p


def run_args_host(args_host, binary, *args, env=None):
    return no_signal(subprocess.run([str(args_host), binary, *args], capture_output=True, text=True, timeout=120,
                                     env=env if env is not None else {}))


#: fmpy in a fresh process: fmi2Instantiate called with the arguments of argv (JSON; null for NULL), then
#: the calls listed, through fmpy's ctypes prototypes (``s.dll``: its wrappers raise on a non-OK status);
#: prints one JSON line: whether there was an instance, the statuses, the log lines
FMPY_CALLS = r"""
import ctypes, json, pathlib, sys
from fmpy import read_model_description
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2String)
from fmpy.logging import addLoggerProxy
folder, fmu, spec = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
md = read_model_description(fmu)
log = []
def logger(env, inst, status, category, message):
    log.append([int(status), category.decode() if category else "", message.decode("utf-8", "replace")])
cb = fmi2CallbackFunctions()
cb.logger = fmi2CallbackLoggerTYPE(logger)
cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(ctypes.byref(cb))
s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier)
enc = lambda v: None if v is None else v.encode("utf-8", "surrogateescape")
a = {"name": "inst", "type": 1, "guid": md.guid, "uri": pathlib.Path(folder, "resources").as_uri(),
     **spec.get("instantiate", {})}
c = s.dll.fmi2Instantiate(enc(a["name"]), a["type"], enc(a["guid"]), enc(a["uri"]), ctypes.byref(cb), 0, 0)
out = {"instance": bool(c), "statuses": [], "log": log}
if c:
    for call in spec.get("calls", []):
        if call[0] == "setstring":
            vr = (ctypes.c_uint * 1)(call[1])
            value = (fmi2String * 1)(None if call[2] is None else bytes.fromhex(call[2]))
            out["statuses"].append(s.dll.fmi2SetString(c, vr, 1, value))
        elif call[0] == "getstring":
            vr, value = (ctypes.c_uint * 1)(call[1]), (fmi2String * 1)()
            out["statuses"].append(s.dll.fmi2GetString(c, vr, 1, value))
            out["string"] = value[0].decode()
        elif call[0] == "steps":  # steps N OUT_VR IN_VR IN_VALUE, as native/host.c runs them
            s.dll.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0)
            s.dll.fmi2EnterInitializationMode(c)
            s.dll.fmi2SetReal(c, (ctypes.c_uint * 1)(call[3]), 1, (ctypes.c_double * 1)(call[4]))
            s.dll.fmi2ExitInitializationMode(c)
            vr, value = (ctypes.c_uint * 1)(call[2]), (ctypes.c_double * 1)()
            for k in range(call[1]):
                out["statuses"].append(s.dll.fmi2DoStep(c, k * 0.0004, 0.0004, 1))
            s.dll.fmi2GetReal(c, vr, 1, value)
            out["real"] = value[0]
    s.dll.fmi2FreeInstance(c)
print(json.dumps(out))
"""


def run_fmpy(folder, fmu, spec):
    """``FMPY_CALLS`` in a fresh process; its JSON answer."""
    p = no_signal(subprocess.run([sys.executable, "-c", FMPY_CALLS, os.fsdecode(folder), str(fmu), json.dumps(spec)],
                                  capture_output=True, text=True, timeout=120))
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.splitlines()[-1])


def unbound(archive: Path, out: Path, fmus: dict[str, Path] | None = None) -> Path:
    """``archive`` with every ParameterBindings element removed (a tool that applies none); ``fmus``: the
    files of resources/ to put in place of the archive's own, by name."""
    with zipfile.ZipFile(archive) as zin, zipfile.ZipFile(out, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "SystemStructure.ssd":
                root = etree.fromstring(data)
                for pb in list(root.iter(f"{{{ssp.NS['ssd']}}}ParameterBindings")):
                    pb.getparent().remove(pb)
                data = etree.tostring(root, xml_declaration=True, encoding="UTF-8")
            elif fmus is not None and info.filename.startswith("resources/"):
                continue
            zout.writestr(info, data)
        for name, path in (fmus or {}).items():
            zout.write(path, f"resources/{name}")
    return out




#: FMI statuses as the host reports them
OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4
#: the communication step of the tests [s]
H = 0.0004
#: parameters that exercise more of the internal state (random generators, extra state variables)
RICH = {
    "Plant": {"friction_model": "lugre", "noise_std": 2e-6, "force_noise_std": 0.3, "noise_seed": 7},
    "Signal": {"schedule": "0:0.5 0.0008:1.5 0.002:-2"},
    "Controller": {"law": "sdcarc"},
    "Estimator": {"method": "diarc"},
    "Trajectory": {"profile": "steplike"},
}


def messages(result, status=None):
    """The log lines of one host call's result, of ``status`` only when given."""
    return [m[2] for m in result["log"] if status is None or m[0] == status]


def errors(result):
    """The Error and Fatal log lines of one host call's result."""
    return [m[2] for m in result["log"] if m[0] >= ERROR]


def rich_calls(name):
    """The host calls setting FMU ``name``'s :data:`RICH` parameters."""
    return [["set", k, v] for k, v in RICH.get(name, {}).items()]


#: hypothesis settings of the fuzz tests: the same examples every run (CI is deterministic);
#: SARC_FUZZ_RANDOM=1 and SARC_FUZZ_EXAMPLES=N (150) explore further
FUZZ = settings(max_examples=int(os.environ.get("SARC_FUZZ_EXAMPLES", "150")), deadline=None,
                derandomize=not os.environ.get("SARC_FUZZ_RANDOM"), database=None,
                suppress_health_check=[HealthCheck.too_slow])
