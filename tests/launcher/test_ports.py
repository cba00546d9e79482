"""The Real ports an instance shares with the launcher: the block's layout (``fmus.fmi.ports``, and
``ports.h`` declaring the same), its C side (``fmubuild/native/ports.c``, unit-tested by
``native/ports_test.c`` under AddressSanitizer and UndefinedBehaviorSanitizer), a slave behind the real C
code answering every call as the slave alone, and the built FMUs: a master's set and get of ports enter
no Python, and instances stepped in threads of their own give what they give one after the other.
"""
from __future__ import annotations

import ctypes
import math
import re
import shutil
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fmubuild import launcher
from fmus.fmi import ports
from fmus.fmi.slave import BlockSlave
from fmus.registry import FMUS, core_class
from helpers import run_fmpy

NATIVE_TESTS = Path(__file__).resolve().parents[1] / "native"
SANITIZE = ("-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-fno-sanitize-recover=undefined", "-g")


def _gcc() -> str:
    if shutil.which("gcc") is None:
        pytest.skip("no gcc: the C side of the port block is compiled with it")
    return "gcc"


def test_a_port_block_is_laid_out_as_the_launcher_reads_it():
    block = ports.PortBlock([7, 3], [11])
    raw = bytes(block.block)
    assert struct.unpack_from("=IIII", raw) == (ports.MAGIC, 2, 1, 0) and raw[:4] == b"SARP"
    assert struct.unpack_from("=3I", raw, 16) == (11, 7, 3)  # outputs first
    flags = ports.flags_offset(3)
    assert flags == 32 and len(raw) == flags + 8 + 3 * 8
    block.publish((3.0,), (1.0, 2.0), stale=False, settable=True)
    assert block.values() == (3.0, 1.0, 2.0) and block.flags() == (True, False, False)
    assert block.take_inputs() is None  # nothing set by the launcher
    struct.pack_into("=d", block.block, flags + 8 + 16, -4.5)  # as ports.c sets input 3
    block.block[flags + ports.PENDING] = block.block[flags + ports.STALE] = 1
    assert block.take_inputs() == (1.0, -4.5) and block.flags() == (True, False, True)
    assert block.take_inputs() is None
    block.write_step(False, False, False, 5.0)
    assert block.values() == (5.0, 1.0, -4.5) and block.flags() == (False, False, False)
    with pytest.raises(BufferError):  # the launcher holds the bytes: they never move
        block.block.extend(b"x")
    with pytest.raises(ValueError, match="each value reference once"):
        ports.PortBlock([1, 2], [2])
    assert ports.PortBlock([], []).block[:16] == struct.pack("=IIII", ports.MAGIC, 0, 0, 0)


def test_ports_h_declares_the_layout_of_ports_py():
    header = (launcher.NATIVE / "ports.h").read_text()
    magic = re.search(r"#define SARC_PORTS_MAGIC (0x[0-9a-fA-F]+)u", header)
    refs = re.search(r"SARC_PORTS_REFS = (\d+)", header)
    flags = re.search(r"SARC_PORTS_SETTABLE = (\d+), SARC_PORTS_PENDING = (\d+), SARC_PORTS_STALE = (\d+)", header)
    assert magic and refs and flags, "ports.h no longer declares MAGIC, REFS and the flags as this test reads them"
    assert int(magic[1], 16) == ports.MAGIC
    assert int(refs[1]) == struct.calcsize("=IIII")  # the references follow the header
    assert tuple(map(int, flags.groups())) == (ports.SETTABLE, ports.PENDING, ports.STALE)
    # ports.c finds the flags where ports.py puts them, for any number of ports
    source = (launcher.NATIVE / "ports.c").read_text()
    assert "(SARC_PORTS_REFS + 4 * n + 7) / 8 * 8" in source
    assert [ports.flags_offset(n) for n in range(5)] == [(16 + 4 * n + 7) // 8 * 8 for n in range(5)]


def test_the_c_side_of_the_port_block_passes_its_unit_test(tmp_path):
    block = ports.PortBlock([7, 3], [11, 0])
    block.publish((0.25, 1e300), (1.5, -2.0), stale=False, settable=True)
    (tmp_path / "block").write_bytes(block.block)
    exe = tmp_path / "ports_test"
    subprocess.run([_gcc(), *SANITIZE, *launcher.WARNINGS, f"-I{launcher.NATIVE}", "-o", str(exe),
                    str(NATIVE_TESTS / "ports_test.c"), str(launcher.NATIVE / "ports.c"), "-lm"], check=True)
    done = subprocess.run([str(exe), str(tmp_path / "block")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "0 failures" in done.stdout, done.stdout + done.stderr


class _Launcher:
    """What values.c does with a slave's ports, through the real ports.c: fmi2SetReal and fmi2GetReal in C
    when the block allows, else the slave's own set_real/get_real."""

    def __init__(self, lib: ctypes.CDLL, slave: BlockSlave):
        self.lib, self.slave = lib, slave
        block = slave.port_block()
        self.buffer = (ctypes.c_ubyte * len(block)).from_buffer(block)
        self.ports = ctypes.create_string_buffer(64)  # sarc_ports: two pointers and two sizes
        assert lib.sarc_ports_open(self.ports, self.buffer, len(block)) == 1
        self.in_c = 0

    def set_real(self, vrs, values):
        n = len(vrs)
        if self.lib.sarc_ports_set(self.ports, (ctypes.c_uint32 * n)(*vrs), n, (ctypes.c_double * n)(*values)):
            self.in_c += 1
        else:
            self.slave.set_real(vrs, values)

    def get_real(self, vrs):
        n = len(vrs)
        out = (ctypes.c_double * n)()
        if self.lib.sarc_ports_get(self.ports, (ctypes.c_uint32 * n)(*vrs), n, out):
            self.in_c += 1
            return list(out)
        return self.slave.get_real(vrs)

    def __getattr__(self, name):  # every other call goes to the slave, as the launcher's
        return getattr(self.slave, name)


@pytest.fixture(scope="module")
def ports_lib(tmp_path_factory):
    lib = tmp_path_factory.mktemp("ports") / "ports.so"
    subprocess.run([_gcc(), "-shared", "-fPIC", "-O1", *launcher.WARNINGS, f"-I{launcher.NATIVE}", "-o", str(lib),
                    str(launcher.NATIVE / "ports.c"), "-lm"], check=True)
    return ctypes.CDLL(str(lib))


def _same(a, b) -> bool:
    return len(a) == len(b) and all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


def _session(slave, refs, inputs, outputs) -> list:
    """A co-simulation's calls on one instance, and every value they return: Initialization Mode sets and
    gets, steps with a get after each set (the feed-through case) and after each step, a state taken and
    restored, a step refused for a non-finite input."""
    seen = []
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    ins = [refs[n] for n in inputs]
    outs = [refs[n] for n in outputs]
    if ins:
        slave.set_real(ins, [0.01 * (i + 1) for i in range(len(ins))])
    seen.append(slave.get_real(outs))
    seen.append(slave.get_real(ins[:2]))
    slave.exit_initialization_mode()
    seen.append(slave.get_real(outs))
    state = None
    for k in range(40):
        if ins:
            slave.set_real(ins[:1], [0.002 * k])
        seen.append(slave.get_real(outs))
        if ins[1:]:
            slave.set_real(ins[1:], [0.001 * (k % 7)] * (len(ins) - 1))
        assert slave.do_step(k * 0.0004, 0.0004)
        seen.append(slave.get_real(outs + ins))
        if k == 20:
            state = slave._get_fmu_state()
    slave._set_fmu_state(state)
    seen.append(slave.get_real(outs + ins))
    assert slave.do_step(21 * 0.0004, 0.0004)
    seen.append(slave.get_real(outs))
    if ins:
        slave.set_real(ins[:1], [math.nan])  # not finite: the slave takes it, and refuses the step
        assert not slave.do_step(22 * 0.0004, 0.0004)
        seen.append(slave.get_real(outs + ins))
    slave.terminate()
    seen.append(slave.get_real(outs + ins))
    if ins:
        with pytest.raises(RuntimeError) as refused:  # refused by the slave, with its message
            slave.set_real(ins[:1], [1.0])
        seen.append([str(refused.value)])
    return seen


@pytest.mark.parametrize("name", FMUS)
def test_a_slave_behind_the_port_block_answers_as_the_slave_alone(ports_lib, name):
    core = core_class(name)
    cls = type(name, (BlockSlave,), {"CORE": core})
    alone, shared = cls(instance_name="alone"), cls(instance_name="shared")
    refs = {v.name: v.value_reference for v in alone.vars.values()}
    inputs, outputs = [p.name for p in core.INPUTS], [p.name for p in core.OUTPUTS]
    behind = _Launcher(ports_lib, shared)
    expected, got = _session(alone, refs, inputs, outputs), _session(behind, refs, inputs, outputs)
    assert len(expected) == len(got)
    for i, (a, b) in enumerate(zip(expected, got)):
        assert a == b if a and isinstance(a[0], str) else _same(a, b), (i, a, b)
    assert behind.in_c >= 80  # the sets and the gets after a step stayed in C


# ---- the built FMUs, through the launcher ------------------------------------------------------------

H = 0.0004


class _Fmu:
    """One instance of a built FMU through fmpy (its calls release the GIL, as a C host's would not hold it)."""

    def __init__(self, fmu_dir: Path, name: str, instance: str, unzipped: dict):
        path = fmu_dir / f"{name}.fmu"
        if name not in unzipped:
            unzipped[name] = extract(str(path))
        md = read_model_description(str(path))
        self.inputs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
        self.outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        self.s = FMU2Slave(guid=md.guid, unzipDirectory=unzipped[name], instanceName=instance,
                           modelIdentifier=md.coSimulation.modelIdentifier)
        self.s.instantiate()
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        self.s.exitInitializationMode()
        self.k = 0  # communication steps taken

    def run(self, steps: int, offset: float, get_after_set: bool = False) -> list:
        """A master's communication steps: set every input, (get,) step, get every output."""
        seen = []
        for k in range(steps):
            self.s.setReal(self.inputs, [offset + 1e-3 * ((k * 7 + i) % 5) for i in range(len(self.inputs))])
            if get_after_set:
                seen.append(self.s.getReal(self.outputs))
            self.s.doStep((self.k + k) * H, H)
            seen.append(self.s.getReal(self.outputs))
        self.k += steps
        return seen

    def free(self):
        self.s.terminate()
        self.s.freeInstance()


@pytest.fixture(scope="module")
def unzipped():
    return {}


def _python_calls(run) -> dict[str, int]:
    """How often ``run()`` entered the slave's do_step, set_real and get_real (a profile hook sees every
    Python call, from the launcher's too)."""
    counts = dict.fromkeys(("do_step", "set_real", "get_real"), 0)

    def hook(frame, event, arg):
        if event == "call" and frame.f_code.co_name in counts and "fmi/slave.py" in frame.f_code.co_filename:
            counts[frame.f_code.co_name] += 1

    sys.setprofile(hook)
    try:
        run()
    finally:
        sys.setprofile(None)
    return counts


@pytest.mark.fmu
@pytest.mark.parametrize("name", ["Plant", "Trajectory", "Estimator"])
def test_a_masters_set_and_get_of_ports_enter_no_python(fmu_dir, unzipped, name):
    fmu = _Fmu(fmu_dir, name, "solo", unzipped)
    fmu.run(3, 0.0)  # the first, fully checked step
    assert _python_calls(lambda: fmu.run(50, 0.0)) == {"do_step": 50, "set_real": 0, "get_real": 0}
    fmu.free()


@pytest.mark.fmu
def test_a_get_after_a_set_on_the_feedthrough_controller_asks_the_slave(fmu_dir, unzipped):
    fmu = _Fmu(fmu_dir, "Controller", "solo", unzipped)
    fmu.run(3, 0.0)
    calls = _python_calls(lambda: fmu.run(50, 0.0, get_after_set=True))
    assert calls == {"do_step": 50, "set_real": 0, "get_real": 50}  # the gets after a step stay in C
    fmu.free()


@pytest.mark.fmu
@pytest.mark.parametrize("name", ["Controller", "Plant"])
def test_instances_stepped_in_threads_of_their_own_give_what_they_give_in_turn(fmu_dir, unzipped, name):
    steps, offsets = 400, (0.0, 0.25)
    alone = []
    for i, offset in enumerate(offsets):
        fmu = _Fmu(fmu_dir, name, f"alone{i}", unzipped)
        alone.append(fmu.run(steps, offset, get_after_set=True))
        fmu.free()
    fmus = [_Fmu(fmu_dir, name, f"thread{i}", unzipped) for i in range(len(offsets))]
    together = [None] * len(offsets)
    start = threading.Barrier(len(offsets))

    def work(i):
        start.wait()
        together[i] = fmus[i].run(steps, offsets[i], get_after_set=True)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(offsets))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    for fmu in fmus:
        fmu.free()
    assert together == alone and alone[0] != alone[1]


@pytest.mark.fmu
def test_a_slave_whose_block_the_launcher_cannot_read_is_refused_with_the_reason(fmu_dir, tmp_path):
    unzipped = Path(extract(str(fmu_dir / "Trajectory.fmu"), str(tmp_path / "fmu")))
    (module,) = unzipped.glob("resources/*/fmi/ports.py")
    text = module.read_text()
    assert "MAGIC = 0x50524153\n" in text
    module.write_text(text.replace("MAGIC = 0x50524153\n", "MAGIC = 0x50524154\n"))  # another layout's
    done = run_fmpy(unzipped, fmu_dir / "Trajectory.fmu", {})
    assert [4, "Trajectory FMU cannot be instantiated: RuntimeError(\"the slave's port_block() is not a port block "
            "of this launcher (fmus.fmi.ports and the launcher's ports.h disagree)\")"] in \
        [[status, message] for status, _, message in done["log"]], done
    assert done["instance"] is False
