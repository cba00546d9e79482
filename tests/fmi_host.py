"""A minimal FMI 2.0 host in a separate process, for tests of what a host tool sees.

The worker (``python fmi_host.py FMU_DIR``) reads one JSON request per line from stdin, runs it on a fresh
instance through fmpy's low-level API and answers one JSON line: the status of every call (0 OK …
4 fatal), returned values and the log messages each call produced. Calls that crash the process crash
only the worker: the client (:class:`Host`) reports that as :class:`HostCrashed`, with the request, and
starts a new worker, so a pytest run survives it.

Request: ``{"fmu": "Plant", "logging": true, "calls": [[name, *args], ...]}``. Calls:
``set NAME VALUE`` (type from the model description), ``get NAME``, ``setvr KIND VR VALUE``,
``getvr KIND VR``, ``setup T0``, ``enter``, ``exit``, ``init`` (setup 0, enter, exit), ``step T H``,
``terminate``, ``reset``, ``debuglog ON``, ``getstate SLOT``, ``setstate SLOT``, ``freestate SLOT``,
``serialize SLOT`` (bytes kept in the slot ``SLOT.bytes``), ``hex SLOT`` (the bytes in a slot, as hex),
``deserialize SLOT SRC`` (SRC: a slot name holding bytes, or a hex string), ``drive T0 H N SEED`` (N
steps t_k = k H from T0; every input set before each step to a deterministic function of (k, SEED);
returns every output after every step),
``gc`` (force a garbage collection in the host), ``refs`` (reference counts of the live adapter
instances, their classes, log queues and module dicts: a debugging aid for pythonfmu's refcount bugs).

Two measuring modes print one JSON line and then exit normally (interpreter finalization and library
unload included, where pythonfmu's reference-count and static-destructor bugs corrupted the heap):
``--cycles NAME N WARMUP`` (instantiate/free cycles) and ``--refusals NAME N INSTANCES`` (N refused
fmi2SetReal calls on each of INSTANCES instances, one after the other, freed at the end).
"""
from __future__ import annotations

import ctypes
import gc
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


# --------------------------------------------------------------------------------------------------
# worker side

def _worker(fmu_dir: Path) -> None:
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException, calloc, free
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy

    log: list = []

    def logger(env, inst, status, category, message):
        log.append([int(status), category.decode() if category else "", message.decode("utf-8", "replace")])

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(ctypes.byref(callbacks))
    loaded: dict = {}

    def load(name):
        if name not in loaded:
            path = str(fmu_dir / f"{name}.fmu")
            md = read_model_description(path)
            loaded[name] = (md, extract(path), {v.name: v for v in md.modelVariables})
        return loaded[name]

    for line in sys.stdin:
        req = json.loads(line)
        md, unzip, variables = load(req["fmu"])
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=req.get("instance", "inst"))
        del log[:]
        s.instantiate(callbacks=callbacks, loggingOn=req.get("logging", True))
        slots: dict = {}
        results = []
        inputs = [v for v in md.modelVariables if v.causality == "input"]
        outputs = [v for v in md.modelVariables if v.causality == "output"]
        for call in req["calls"]:
            name, args = call[0], call[1:]
            n_log = len(log)
            status, value = 0, None
            if len(call) < 50:
                print(json.dumps({"progress": call}), file=sys.stderr, flush=True)
            try:
                value = _call(s, name, args, variables, slots, inputs, outputs)
            except FMICallException as e:
                status = e.status
            results.append({"call": call, "status": status, "value": value, "log": log[n_log:]})
        s.freeInstance()
        print(json.dumps({"results": results}), flush=True)


def _setter(s, v):
    return {"Real": s.setReal, "Integer": s.setInteger, "Enumeration": s.setInteger, "Boolean": s.setBoolean,
            "String": s.setString}[v.type]


def _getter(s, typ):
    return {"Real": s.getReal, "Integer": s.getInteger, "Enumeration": s.getInteger, "Boolean": s.getBoolean,
            "String": s.getString}[typ]


def _signal(k: int, j: int, seed: int) -> float:
    return 0.1 * math.sin(0.37 * k + 1.3 * j + seed) + 0.01 * seed


def _call(s, name, args, variables, slots, inputs, outputs):
    if name == "set":
        v = variables[args[0]]
        _setter(s, v)([v.valueReference], [args[1]])
    elif name == "get":
        v = variables[args[0]]
        out = _getter(s, v.type)([v.valueReference])[0]
        return out.decode() if isinstance(out, bytes) else out
    elif name == "setvr":
        {"Real": s.setReal, "Integer": s.setInteger, "Boolean": s.setBoolean, "String": s.setString}[args[0]](
            [args[1]], [args[2]])
    elif name == "getvr":
        out = _getter(s, args[0])([args[1]])[0]
        return out.decode() if isinstance(out, bytes) else out
    elif name == "setup":
        s.setupExperiment(startTime=args[0])
    elif name == "enter":
        s.enterInitializationMode()
    elif name == "exit":
        s.exitInitializationMode()
    elif name == "init":
        s.setupExperiment(startTime=args[0] if args else 0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
    elif name == "step":
        s.doStep(args[0], args[1])
    elif name == "terminate":
        s.terminate()
    elif name == "reset":
        s.reset()
    elif name == "debuglog":
        s.setDebugLogging(bool(args[0]), [])
    elif name == "getstate":
        slots[args[0]] = s.getFMUstate()
    elif name == "setstate":
        s.setFMUstate(slots[args[0]])
    elif name == "freestate":
        s.freeFMUstate(slots.pop(args[0]))
    elif name == "serialize":
        data = s.serializeFMUstate(slots[args[0]])
        slots[args[0] + ".bytes"] = bytes(data)
        return len(data)
    elif name == "hex":
        return slots[args[0]].hex()
    elif name == "deserialize":
        src = slots[args[1]] if args[1] in slots else bytes.fromhex(args[1])
        slots[args[0]] = s.deSerializeFMUstate(src)
    elif name == "drive":
        t0, h, n, seed = args
        in_vr = [v.valueReference for v in inputs]
        out_vr = [v.valueReference for v in outputs]
        trace = []
        k0 = int(round(t0 / h))
        for k in range(k0, k0 + n):
            if in_vr:
                s.setReal(in_vr, [_signal(k, j, seed) for j in range(len(in_vr))])
            s.doStep(k * h, h)
            trace.append(list(s.getReal(out_vr)) if out_vr else [])
        return trace
    elif name == "gc":
        gc.collect()
    elif name == "refs":  # debugging aid: reference counts of the live adapter instances
        out = []
        for o in gc.get_objects():
            if hasattr(type(o), "CORE") and hasattr(o, "log_queue"):
                mod = sys.modules.get(type(o).__module__)
                out.append([type(o).__name__, id(o), sys.getrefcount(o), sys.getrefcount(type(o)),
                            sys.getrefcount(o.log_queue), sys.getrefcount(mod.__dict__) if mod else None])
        return out
    else:
        raise ValueError(f"unknown call {name!r}")
    return None


# --------------------------------------------------------------------------------------------------
# client side

class HostCrashed(AssertionError):
    """The host process died while running a request (a crash of a real host tool)."""


class Host:
    """Client of one worker process; restarts it after a crash."""

    def __init__(self, fmu_dir: Path):
        self.fmu_dir = Path(fmu_dir)
        self.proc = None
        #: requests sent to the current worker (replayed by hand to reproduce a crash)
        self.history: list[str] = []

    def _start(self):
        self.history = []
        env = dict(os.environ, PYTHONFAULTHANDLER="1")
        # stderr to a file: a pipe nobody reads would fill up with the progress lines and block the worker
        self.err = tempfile.TemporaryFile("w+")
        self.proc = subprocess.Popen([sys.executable, __file__, str(self.fmu_dir)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.err, text=True, env=env)

    def run(self, fmu: str, calls: list, logging: bool = True, timeout: float = 120.0) -> list[dict]:
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        req = json.dumps({"fmu": fmu, "calls": calls, "logging": logging})
        self.history.append(req)
        try:
            self.proc.stdin.write(req + "\n")
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        except BrokenPipeError:
            line = ""
        if not line:
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            self.err.seek(0)
            err = self.err.read()
            code = self.proc.returncode
            self.proc = None
            if os.environ.get("SARC_HOST_HISTORY"):
                Path(os.environ["SARC_HOST_HISTORY"]).write_text("\n".join(self.history) + "\n")
            self.history = []
            last = [ln for ln in err.splitlines() if ln.startswith('{"progress"')][-1:]
            raise HostCrashed(f"host process died (exit status {code}) running {fmu} {calls}; last call "
                              f"{last}; stderr tail:\n" + "\n".join(err.splitlines()[-15:]))
        return json.loads(line)["results"]

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None


def _cycles(fmu_dir: Path, name: str, n: int, warmup: int) -> None:
    """n instantiate/initialize/step/terminate/free cycles; prints RSS [MB] after warm-up and at the end."""
    import time

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    def rss():
        with open("/proc/self/status") as f:
            return next(int(ln.split()[1]) / 1024.0 for ln in f if ln.startswith("VmRSS:"))

    path = str(fmu_dir / f"{name}.fmu")
    md = read_model_description(path)
    unzip = extract(path)
    marks = {}
    t0 = time.perf_counter()
    for i in range(n):
        if i == warmup:
            gc.collect()
            marks["rss_after_warmup_mb"], t0 = rss(), time.perf_counter()
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=f"i{i}")
        s.instantiate(loggingOn=False)
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.doStep(0.0, 0.0004)
        s.doStep(0.0004, 0.0004)
        s.terminate()
        s.freeInstance()
    gc.collect()
    marks["rss_end_mb"] = rss()
    marks["cycles_measured"] = n - warmup
    marks["ms_per_cycle"] = 1e3 * (time.perf_counter() - t0) / (n - warmup)
    marks["growth_mb"] = marks["rss_end_mb"] - marks["rss_after_warmup_mb"]
    marks["growth_kb_per_cycle"] = 1024 * marks["growth_mb"] / (n - warmup)
    print(json.dumps(marks))


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) / 1024.0 for ln in f if ln.startswith("VmRSS:"))


def _refusals(fmu_dir: Path, name: str, n: int, instances: int) -> None:
    """n refused calls (a fixed parameter set after initialization) on each instance, logging on.

    Prints the RSS [MB] after the first 1,000 refusals and at the end, the refused count, the number of
    adapter instances still alive after fmi2FreeInstance and a garbage collection, and the messages seen.
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException, calloc, free
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy

    seen = {"error": 0, "fatal": 0}

    def logger(env, inst, status, category, message):
        if status in (3, 4):
            seen[STATUS[status]] += 1

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(ctypes.byref(callbacks))
    path = str(fmu_dir / f"{name}.fmu")
    md = read_model_description(path)
    unzip = extract(path)
    vr = next(v.valueReference for v in md.modelVariables if v.causality == "parameter"
              and v.variability == "fixed" and v.type == "Real")
    marks: dict = {"refused": 0}
    for k in range(instances):
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=f"r{k}")
        s.instantiate(callbacks=callbacks, loggingOn=True)
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        for i in range(n):
            if k == 0 and i == min(1000, n // 2):
                gc.collect()
                marks["rss_start_mb"] = _rss_mb()
            try:
                s.setReal([vr], [1.0])
            except FMICallException as e:
                marks["refused"] += e.status == 4
        s.terminate()
        s.freeInstance()
    gc.collect()
    marks["rss_end_mb"] = _rss_mb()
    marks["growth_mb"] = marks["rss_end_mb"] - marks["rss_start_mb"]
    marks["alive_after_free"] = sum(1 for o in gc.get_objects() if hasattr(type(o), "CORE")
                                    and hasattr(o, "log_queue"))
    marks["messages"] = seen
    print(json.dumps(marks), flush=True)


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[2] == "--cycles":
        _cycles(Path(sys.argv[1]), sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))
    elif len(sys.argv) > 2 and sys.argv[2] == "--refusals":
        _refusals(Path(sys.argv[1]), sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))
    else:
        _worker(Path(sys.argv[1]))
