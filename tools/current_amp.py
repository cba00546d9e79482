"""Generate the third-party amplifier FMUs made by qfmu: ``CurrentAmp.fmu`` and ``CoilAmp.fmu``.

Run with the Python of ``.venv-qfmu`` (``make amp``): qfmu 0.2.9 pins numpy 1.24 / scipy 1.10, which
cannot share the project venv. Only the standard library is used here, plus the ``qfmu`` command.

Model (spec §1.1: current-loop bandwidth above 1.5 kHz, neglected in the thesis): unit DC gain, first
order, ``tau = 1 / (2 pi f_bw)``, ``y1' = (u1 - y1) / tau``; input ``u1`` [V], output ``y1`` [V] (the
equivalent voltage, so the block can sit between ``Controller.u`` and ``Plant.u``).

qfmu 0.2.9's co-simulation ``fmi2DoStep`` evaluates the derivative once and then applies it over the
whole communication step in ``-dt`` sized pieces, i.e. it is one forward-Euler step of size h whatever
``-dt`` says. With h = 0.4 ms and tau = 0.106 ms that diverges (|1 - h/tau| = 2.8). The state-space
matrices handed to qfmu are therefore chosen so that one Euler step of size T equals the exact
zero-order-hold discretization: ``A = (Phi - 1) / T``, ``B = (1 - Phi) / T`` with ``Phi = exp(-T/tau)``,
``C = 1``, ``D = 0``. The FMU is exact at the communication step T (default 0.4 ms, written as its
DefaultExperiment stepSize) and wrong at any other step; qfmu already declares
``canHandleVariableCommunicationStepSize="false"``.

``CoilAmp.fmu`` (``--model coil``) is the amplifier as a user would build it: the RL motor coil with its PI
current loop, in continuous time, unaware of the step it will be run at. Coil ``L di/dt = v - R i``; PI
``v = Kp (g u1 - i) + Ki z``, ``z' = g u1 - i``; output ``y1 = i / g`` [V equivalent], input ``u1`` [V]:

    x = [i, z],  A = [[-(Kp + R)/L, Ki/L], [-1, 0]],  B = [[Kp g / L], [g]],  C = [[1/g, 0]],  D = [[0]]

The PI is designed the textbook way (pole-zero cancellation, Ki / Kp = R / L), so u1 -> y1 is exactly
``w_c / (s + w_c)`` with ``w_c = Kp / L``: unit DC gain, -3 dB at 2 kHz with ``Kp = 2 pi 2000 L``. The
eigenvalues of A are -w_c = -12566 s^-1 and -R/L. qfmu's single Euler step multiplies the fast mode by
``1 - w_c h``: -4.03 at h = 0.4 ms (2.5 kHz: diverges), 0.497 at h = 40 us (25 kHz: stable). Coil values
R = 4 ohm, L = 2 mH (electrical time constant 0.5 ms) are representative of an ironless (epoxy-core)
linear-motor coil such as the thesis's Anorad LEM-S-3-S (spec §1.2.5); they are not read from its
datasheet, which the project does not have; the transconductance g = 1 A/V only scales the internal
current (u1 -> y1 does not depend on it). With the cancellation, the result depends on R and L only
through the mode -R/L, which is neither excited nor seen from u1 -> y1.

Two fixes to qfmu's modelDescription.xml: ``y1`` gets ``dependencies=""`` (D = 0: no direct feedthrough;
qfmu writes no dependencies attribute, which in FMI 2.0 means "depends on all inputs"), and
``canBeInstantiatedOnlyOncePerProcess="true"`` (qfmu's C code keeps one static ModelInstance).
"""
from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

IDENTIFIER = "CurrentAmp"
COIL_IDENTIFIER = "CoilAmp"
#: CoilAmp: coil resistance [ohm] and inductance [H], transconductance [A/V], current-loop bandwidth [Hz]
COIL = {"R": 4.0, "L": 2e-3, "g": 1.0, "bandwidth_hz": 2000.0}
#: the rate CoilAmp is meant to be stepped at (one Euler step per communication step is stable there)
COIL_STEP = 1.0 / 25000.0


def coil_matrices(R: float, L: float, g: float, bandwidth_hz: float) -> tuple[list, list, list, list]:
    """(A, B, C, D) of the RL coil with its pole-zero-cancelling PI current loop (module docstring)."""
    if not (R > 0 and L > 0 and g > 0 and bandwidth_hz > 0):
        raise ValueError(f"R = {R!r}, L = {L!r}, g = {g!r}, bandwidth_hz = {bandwidth_hz!r}: all must be > 0")
    kp = 2.0 * math.pi * bandwidth_hz * L
    ki = kp * R / L
    return ([[-(kp + R) / L, ki / L], [-1.0, 0.0]], [[kp * g / L], [g]], [[1.0 / g, 0.0]], [[0.0]])


def discrete_matrices(bandwidth_hz: float, step: float) -> tuple[float, float]:
    """(A, B) whose single Euler step of size ``step`` is the exact ZOH step of the first-order loop."""
    if not bandwidth_hz > 0 or not step > 0:
        raise ValueError(f"bandwidth_hz = {bandwidth_hz!r} and step = {step!r} must both be > 0")
    tau = 1.0 / (2.0 * math.pi * bandwidth_hz)
    phi = math.exp(-step / tau)
    return (phi - 1.0) / step, (1.0 - phi) / step


def _patch_model_description(xml: str, step: float) -> str:
    y1 = re.search(r'<ScalarVariable\s+name="y1"', xml)
    if y1 is None:
        raise RuntimeError("qfmu's modelDescription.xml has no variable y1")
    index = xml[: y1.start()].count("<ScalarVariable") + 1
    outputs = re.search(r"<Outputs>(.*?)</Outputs>", xml, re.S)
    unknown = f'<Unknown index="{index}" />'
    if outputs is None or unknown not in outputs.group(1):
        raise RuntimeError(f"qfmu's ModelStructure/Outputs does not list y1 as {unknown}")
    body = outputs.group(1).replace(unknown, f'<Unknown index="{index}" dependencies="" />')
    xml = xml[: outputs.start(1)] + body + xml[outputs.end(1):]
    xml = xml.replace('canHandleVariableCommunicationStepSize="false"',
                      'canHandleVariableCommunicationStepSize="false"\n    '
                      'canBeInstantiatedOnlyOncePerProcess="true"', 1)
    xml, n = re.subn(r"<DefaultExperiment[^>]*/>",
                     f'<DefaultExperiment startTime="0.0" stopTime="1.0" stepSize="{step!r}"/>', xml)
    if n != 1:
        raise RuntimeError("qfmu's modelDescription.xml has no DefaultExperiment to complete")
    return xml


def build(dest: Path, bandwidth_hz: float = 1500.0, step: float = 1.0 / 2500.0,
          qfmu: str | None = None) -> Path:
    """CurrentAmp.fmu: exact at the communication step ``step`` (module docstring)."""
    a, b = discrete_matrices(bandwidth_hz, step)
    return _build(dest, IDENTIFIER, ([[a]], [[b]], [[1.0]], [[0.0]]), step, qfmu)


def build_coil(dest: Path, qfmu: str | None = None) -> Path:
    """CoilAmp.fmu: the continuous-time coil and PI current loop (module docstring)."""
    return _build(dest, COIL_IDENTIFIER, coil_matrices(**COIL), COIL_STEP, qfmu)


def _build(dest: Path, identifier: str, abcd: tuple, step: float, qfmu: str | None) -> Path:
    qfmu = qfmu or shutil.which("qfmu") or str(Path(sys.executable).with_name("qfmu"))
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="current_amp_") as tmp:
        raw = Path(tmp) / f"{identifier}.fmu"  # qfmu takes the model identifier from the file name
        cmd = [qfmu, "ss"]
        for flag, m in zip(("-A", "-B", "-C", "-D"), abcd):
            cmd += [flag, json.dumps(m)]
        cmd += ["-o", str(raw)]
        subprocess.run(cmd, check=True, cwd=tmp, capture_output=True, text=True)
        with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
            for info in zin.infolist():
                data = zin.read(info)
                if info.filename == "modelDescription.xml":
                    data = _patch_model_description(data.decode("utf-8"), step).encode("utf-8")
                zout.writestr(info, data)
    return dest


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", choices=("current", "coil"), default="current",
                    help="CurrentAmp (first order, exact at --step; default) or CoilAmp (RL coil + PI loop)")
    ap.add_argument("--dest", type=Path, help="default dist/fmus/CurrentAmp.fmu or dist/fmus/CoilAmp.fmu")
    ap.add_argument("--bandwidth", type=float, default=1500.0, help="CurrentAmp: current-loop bandwidth [Hz]")
    ap.add_argument("--step", type=float, default=1.0 / 2500.0, help="CurrentAmp: communication step [s]")
    args = ap.parse_args(argv)
    if args.model == "coil":
        print(build_coil(args.dest or Path("dist/fmus") / f"{COIL_IDENTIFIER}.fmu"))
    else:
        print(build(args.dest or Path("dist/fmus") / f"{IDENTIFIER}.fmu", args.bandwidth, args.step))
    return 0


if __name__ == "__main__":
    sys.exit(main())
