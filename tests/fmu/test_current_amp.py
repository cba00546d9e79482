"""The third-party amplifier FMU made by qfmu (``make amp``, ``tools/current_amp.py``).

Built here into a temporary directory with the qfmu venv, when it exists (``make amp`` creates it).
"""
from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[2]
QFMU_PYTHON = ROOT / ".venv-qfmu" / "bin" / "python"
T = 1.0 / 2500.0
TAU = 1.0 / (2.0 * math.pi * 1500.0)


@pytest.fixture(scope="module")
def amp(tmp_path_factory):
    if not QFMU_PYTHON.exists():
        pytest.skip("no .venv-qfmu: run `make amp`")
    dest = tmp_path_factory.mktemp("amp") / "CurrentAmp.fmu"
    subprocess.run([str(QFMU_PYTHON), str(ROOT / "tools" / "current_amp.py"), "--dest", str(dest)],
                   check=True, capture_output=True, text=True)
    return dest


def test_model_description_is_valid_and_declares_no_feedthrough(amp):
    assert validate_fmu(str(amp)) == []
    md = read_model_description(str(amp))
    assert md.coSimulation.modelIdentifier == "CurrentAmp"
    assert md.coSimulation.canBeInstantiatedOnlyOncePerProcess
    ports = {v.name: v.causality for v in md.modelVariables if v.causality in ("input", "output")}
    assert ports == {"u1": "input", "y1": "output"}
    (out,) = md.outputs
    assert out.variable.name == "y1" and out.dependencies == []
    assert float(md.defaultExperiment.stepSize) == pytest.approx(T)


def test_step_response_has_the_current_loop_time_constant(amp):
    n = 10
    inp = np.array([(0.0, 1.0), (1.0, 1.0)], dtype=[("time", float), ("u1", float)])
    res = simulate_fmu(str(amp), stop_time=n * T, step_size=T, output_interval=T, input=inp,
                       output=["y1"])
    t, y = res["time"], res["y1"]
    assert y[0] == 0.0, "strictly proper: the step does not reach y1 at t = 0"
    tau_est = -t[1:4] / np.log1p(-y[1:4])
    np.testing.assert_allclose(tau_est, TAU, rtol=1e-6)
    np.testing.assert_allclose(y, 1.0 - np.exp(-t / TAU), rtol=0, atol=1e-9)
    assert y[-1] == pytest.approx(1.0, abs=1e-12), "unit DC gain"


def test_inserted_between_controller_and_plant_from_the_command_line(amp, fmu_dir, tmp_path):
    """The wiring is data: --add and two --connect edits insert the third-party FMU; nothing else changes."""
    from orchestrate import scenario
    from orchestrate.api import simulate

    scen = scenario.load("ch2-p2p-sdcarc")
    base = dict(stop_time=2.0, fmu_dir=fmu_dir)
    plain = simulate(scen, **base)
    with_amp = simulate(scen.edited(add=(f"amp={amp}",), connect=("controller.u->amp.u1", "amp.y1->plant.u")),
                        out=tmp_path, plot=False, **base)
    assert plain.ok and with_amp.ok, with_amp.failure
    # results.csv records the signals of the edited wiring
    assert "amp.y1" in (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    r = with_amp
    # the plant applies over [t_k, t_k+1) what the amplifier delivers at t_k (plant.u_amp of row k+1 is the
    # voltage applied over the previous interval); the amplifier follows the controller's command
    assert np.array_equal(r["plant.u_amp"][1:], np.clip(r["amp.y1"][:-1], -10, 10))
    assert np.max(np.abs(r["amp.y1"][1:] - r["controller.u"][:-1])) < 0.1 * np.max(np.abs(r["controller.u"]))
    # and it is exactly the zero-order-hold first-order current loop: y(t_k+1) = Phi y(t_k) + (1 - Phi) u_k
    phi = math.exp(-T / TAU)
    y, u = r["amp.y1"], r["controller.u"]
    np.testing.assert_allclose(y[1:], phi * y[:-1] + (1.0 - phi) * u[:-1], rtol=0, atol=1e-9)
    print("indices plain:", {k: round(plain.metrics[k], 4) for k in ("eM_um", "eF_um", "L2e_um", "L2u_V", "Cu")})
    print("indices amp:  ", {k: round(with_amp.metrics[k], 4) for k in ("eM_um", "eF_um", "L2e_um", "L2u_V", "Cu")})
    assert with_amp.metrics["L2e_um"] != plain.metrics["L2e_um"]  # the amplifier lag is seen in the loop


def test_coil_amplifier_has_a_2khz_loop_stable_at_25khz_only(tmp_path):
    """CoilAmp (RL coil + PI current loop, pole-zero cancellation): u1 -> y1 is w_c / (s + w_c), w_c = 2 pi
    2 kHz; one Euler step per communication step: y_n = 1 - (1 - w_c h)^n for a unit step, stable at 25 kHz,
    growing fourfold per step at 2.5 kHz."""
    if not QFMU_PYTHON.exists():
        pytest.skip("no .venv-qfmu: run `make amp`")
    coil = tmp_path / "CoilAmp.fmu"
    subprocess.run([str(QFMU_PYTHON), str(ROOT / "tools" / "current_amp.py"), "--model", "coil", "--dest", str(coil)],
                   check=True, capture_output=True, text=True)
    md = read_model_description(str(coil))
    assert md.coSimulation.modelIdentifier == "CoilAmp" and md.outputs[0].dependencies == []
    wc = 2.0 * math.pi * 2000.0
    inp = np.array([(0.0, 1.0), (1.0, 1.0)], dtype=[("time", float), ("u1", float)])
    for h, n in ((1.0 / 25000.0, 200), (T, 12)):
        y = simulate_fmu(str(coil), stop_time=n * h, step_size=h, output_interval=h, input=inp, output=["y1"])["y1"]
        # qfmu writes the matrices with 10 significant digits
        np.testing.assert_allclose(y, 1.0 - (1.0 - wc * h) ** np.arange(n + 1), rtol=1e-7, atol=1e-9)
    assert abs(y[-1]) > 1e6, "diverges at 2.5 kHz"


def test_replace_by_a_compatible_fmu(fmu_dir, tmp_path):
    import shutil

    from orchestrate import scenario
    from orchestrate.api import simulate

    other = tmp_path / "OtherPlant.fmu"
    shutil.copyfile(fmu_dir / "Plant.fmu", other)
    scen = scenario.load("ch2-p2p-pid")
    a = simulate(scen, stop_time=0.5, fmu_dir=fmu_dir)
    b = simulate(scen.replace_component("plant", other), stop_time=0.5, fmu_dir=fmu_dir)
    assert a.ok and b.ok and np.array_equal(a["plant.x_meas"], b["plant.x_meas"])
