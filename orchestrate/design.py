"""The GUUB design check of a scenario (``orchestrate design``), from the host side.

The controller FMU checks its law with the design limits it is given (``<law>.v_d_max``/``a_d_max``);
here the same check (the law's ``design()``) runs with the limits of the scenario's own trajectory, which
is what the theorems ask for, and says when the two differ.
"""
from __future__ import annotations

from typing import Any

from fmus.controller.block import COMMON, Controller
from fmus.controller.guub import DesignReport
from fmus.controller.laws import LAWS
from fmus.trajectory.profiles import Trajectory
from orchestrate.cosim import ConfigurationError
from orchestrate.scenario import Scenario

__all__ = ["design_report"]


def design_report(scen: Scenario, overrides: dict[str, dict[str, Any]] | None = None,
                  h: float | None = None) -> tuple[DesignReport | None, list[str]]:
    """The controller's GUUB design report for scenario ``scen`` (None for a law without constraints)
    and notes, with ``overrides`` (component -> parameter -> value) applied and the sampling period ``h``.

    Raises :class:`ConfigurationError` when the scenario has no ``controller`` or ``trajectory``, and
    :class:`~fmus.common.contract.ParameterError` (naming the parameter and its range) for a value the
    controller or the trajectory refuses.
    """
    system = scen.system()
    merged = scen.with_parameters(overrides or {}).parameters
    values = {}
    for name in ("controller", "trajectory"):
        try:
            comp = system.component(name)
        except KeyError:
            raise ConfigurationError([f"scenario {scen.name}: no component '{name}' to design for"]) from None
        values[name] = {**comp.parameters, **merged.get(name, {})}
    cfg = Controller(**values["controller"]).cfg._asdict()
    traj = Trajectory(**values["trajectory"])
    law = LAWS[cfg["law"]]
    own = {p.name: cfg[f"{law.NAME}__{p.name}"] for p in law.PARAMS}
    common = {p.name: cfg[p.name] for p in COMMON}
    notes = []
    v_max, a_max = traj.limits()
    if "v_d_max" in own:
        if (own["v_d_max"], own["a_d_max"]) != (v_max, a_max):
            notes.append(f"the law's design limits ({law.NAME}.v_d_max = {own['v_d_max']:g} m/s, a_d_max = "
                         f"{own['a_d_max']:g} m/s2) differ from the trajectory's ({v_max:g} m/s, {a_max:g} m/s2); "
                         "the check below uses the trajectory's, the controller FMU uses its own")
        own = {**own, "v_d_max": v_max, "a_d_max": a_max}
    return law.design(own, common, h), notes
