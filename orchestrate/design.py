"""``orchestrate design``: the GUUB design check of a scenario's controller, with the trajectory's limits."""
from __future__ import annotations

from orchestrate.master import ConfigurationError

__all__ = ["design_report"]


def design_report(scen, overrides: dict | None = None, h: float | None = None):
    """The controller's GUUB design check for a scenario, with the trajectory's own limits.

    Returns (report or None, notes). The controller FMU runs the same check with its own
    ``<law>.v_d_max``/``a_d_max``; a note says when those differ from the trajectory's limits.
    """
    from fmus.controller.block import COMMON, Controller
    from fmus.controller.design import check_law
    from fmus.controller.laws import LAWS
    from fmus.trajectory.profiles import Trajectory

    system = scen.system()
    merged = scen.with_parameters(overrides or {}).parameters
    values = {}
    for name in ("controller", "trajectory"):
        try:
            comp = system.component(name)
        except KeyError:
            raise ConfigurationError([f"scenario {scen.name}: no component '{name}' to design for"]) from None
        values[name] = {**comp.parameters, **merged.get(name, {})}
    ctrl = Controller(**values["controller"])
    cfg = ctrl.cfg._asdict()
    law = LAWS[cfg["law"]]
    own = {p.name: cfg[f"{law.NAME}__{p.name}"] for p in law.PARAMS}
    common = {p.name: cfg[p.name] for p in COMMON}
    notes = []
    traj = Trajectory(**values["trajectory"])
    v_max, a_max = traj.limits()
    if "v_d_max" in own:
        if (own["v_d_max"], own["a_d_max"]) != (v_max, a_max):
            notes.append(f"the law's design limits ({law.NAME}.v_d_max = {own['v_d_max']:g} m/s, a_d_max = "
                         f"{own['a_d_max']:g} m/s2) differ from the trajectory's ({v_max:g} m/s, {a_max:g} m/s2); "
                         "the check below uses the trajectory's, the controller FMU uses its own")
        own = {**own, "v_d_max": v_max, "a_d_max": a_max}
    return check_law(law.NAME, own, common, h=h), notes

