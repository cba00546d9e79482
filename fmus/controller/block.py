"""The controller block: backward-difference velocity, the selected law, the software input limit.

Per sample k (spec §0.4): x2m(k) = (x1m(k) - x1m(k-1)) / (t_k - t_k-1) with x2m(0) = 0 (or the ``v_true``
input when ``velocity_source = "input"``, as the Ch. 5 scenarios do); u_c = law(sample);
u = sat(u_c, u_limit), held by the plant over [t_k, t_k+1).

A feed-through block (see :mod:`fmus.common.contract`): :meth:`Controller.outputs` is the sample at t_k
from the state and the inputs as they are (no state change, so a host may set and read at one instant
as often as it likes); :meth:`Controller.advance` then moves the state on to t_k+1 from that sample.

Parameters and outputs: the common ones below, then every law's own (``<law>.<name>`` parameters; the
diagnostic outputs the laws declare, one variable per name), so one FMU serves every law.

``guub_check`` (spec §2.5): the law's GUUB design constraints (its ``design()``) are advisory by default
— ``init_warnings(h)`` lists failures (and sampling caveats) for the FMI logger — or, with ``strict``, a
failure refuses the parameter set, naming the constraint and its values.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from types import SimpleNamespace

from fmus.common.contract import HELD, SAMPLED, STALE, Block, Param, ParameterError, Port, check_families
from fmus.common.state import Integer, Nested, Real
from fmus.controller.laws import LAWS, Law

__all__ = ["COMMON", "Controller"]

COMMON = (
    Param("law", "pid", description="control law", choices=tuple(LAWS)),
    Param("m", 3.34, "kg", "nominal moving mass used by the law", min=0.0, open_min=True, max=1e4),
    Param("Kf", 27.79, "N/V", "nominal force constant used by the law", min=0.0, open_min=True, max=1e5),
    Param("u_limit", 10.0, "V", "software limit on the output voltage", min=0.0, open_min=True, max=1e4),
    Param("velocity_source", "difference", description="velocity used by the law: backward difference of "
          "x_meas, or the v_true input", choices=("difference", "input")),
    Param("guub_check", "warn", description="GUUB design constraints of the law (spec §3.2–§3.6): warn = "
          "report failures via init_warnings, strict = refuse initialization", choices=("warn", "strict")),
)


def _prefixed(law: type[Law]) -> tuple[Param, ...]:
    # without their family: a law's families are checked only while it is the selected one (validate)
    return tuple(dataclasses.replace(p, name=f"{law.NAME}.{p.name}", family=None) for p in law.PARAMS)


def _diagnostics(laws: Iterable[type[Law]]) -> tuple[Port, ...]:
    """Every law's diagnostic outputs, each name once, in the order of first declaration."""
    out: dict[str, Port] = {}
    for law in laws:
        for port in law.OUTPUTS:
            if out.setdefault(port.name, port) != port:
                raise TypeError(f"law {law.NAME!r} declares output {port.name!r} unlike an earlier law "
                                f"({port} vs {out[port.name]}); laws share one variable per name")
    return tuple(out.values())


class Controller(Block):
    PARAMS = COMMON + tuple(p for law in LAWS.values() for p in _prefixed(law))
    INPUTS = (
        Port("x_meas", "m", "measured position"),
        Port("x_d", "m", "desired position"),
        Port("v_d", "m/s", "desired velocity"),
        Port("a_d", "m/s2", "desired acceleration"),
        Port("v_true", "m/s", "velocity measurement, used when velocity_source = input"),
        Port("m_hat", "kg", "online mass estimate (sarc_um)"),
        Port("m_star", "kg", "batch mass estimate (sarc_um)"),
        Port("m_star_valid", "", "1 once m_star is valid (sarc_um)"),
        Port("B_hat", "N.s/m", "viscous-friction estimate from the estimator"),
        Port("Fsc_hat", "N", "Coulomb-friction estimate from the estimator"),
        Port("d0_hat", "N", "constant-disturbance estimate from the estimator"),
    )
    OUTPUTS = (
        Port("u", "V", "voltage command after the software limit"),
        Port("u_demand", "V", "voltage demanded by the law before the software limit"),
        Port("v_meas", "m/s", "velocity used by the law"),
    ) + _diagnostics(LAWS.values()) + (
        # set for every law at initialization (m, stage 1); sarc_um updates them
        Port("m_used", "kg", "mass used in the model compensation"),
        Port("stage", "", "adaptation stage (sarc_um: 1 before, 2 after m_star)"),
    )
    FEEDTHROUGH = True
    #: the law's own state, the previous sample of the backward difference (none before the first), and
    #: whether the outputs shown are those of the current inputs (a state taken between a set and a get)
    STATE = {"law": Nested(), "_x_prev": Real(optional=True), "_h_prev": Real(optional=True),
             "sample": Integer(STALE, HELD)}

    def state_restored(self) -> None:
        # a state taken between outputs() and advance(): the law's pending sample is not part of the state,
        # the next outputs() recomputes it, bit for bit, from the restored state and inputs
        if self.sample == SAMPLED:
            self.sample = STALE

    def validate(self, p: dict) -> None:
        law = LAWS[p["law"]]
        prefix = law.NAME + "."
        own = {k[len(prefix):]: v for k, v in p.items() if k.startswith(prefix)}
        check_families(law.PARAMS, own, prefix)
        try:
            law.validate(own, p)
        except ParameterError as e:
            if not e.name.startswith(prefix) and e.name not in p:
                e = ParameterError(prefix + e.name, e.value, e.allowed)
            raise e from None
        if p["guub_check"] == "strict":
            rep = law.design(own, p)
            if rep is not None and rep.failed():
                raise ParameterError("guub_check", "strict", "a law whose GUUB constraints hold; failed: "
                                     + rep.summary_of_failures())

    def _selected_law(self) -> tuple[type, dict]:
        """The law the parameters select, and its own parameters by their short names."""
        cfg = self.cfg._asdict()
        law = LAWS[self.cfg.law]
        return law, {p.name: cfg[f"{law.NAME}__{p.name}"] for p in law.PARAMS}

    def output_bounds(self) -> dict[str, tuple[float, float]]:
        law, own = self._selected_law()
        return {"u": (-self.cfg.u_limit, self.cfg.u_limit), "stage": (1.0, 2.0), **law.bounds(own)}

    def initialize(self, t0: float) -> None:
        c = self.cfg
        cfg = c._asdict()
        law, own = self._selected_law()
        common = SimpleNamespace(**{p.name: cfg[p.name] for p in COMMON})
        self.law = law(own, common)
        self._use_v_true = c.velocity_source == "input"
        self._x_prev = None
        #: the length of the interval that ended at the current sample (the backward difference's)
        self._h_prev = None
        self.m_used = c.m
        self.stage = 1.0

    def init_warnings(self, h: float) -> list[str]:
        """Warnings for the FMI logger at initialization (GUUB failures, sampling caveats)."""
        return self.law.warnings(h)

    def outputs(self) -> None:
        x = self.x_meas
        if self._use_v_true:
            self.v_meas = self.v_true
        else:
            self.v_meas = 0.0 if self._x_prev is None else (x - self._x_prev) / self._h_prev
        u = self.law.output(self, self._h_prev)
        self.u_demand = u
        lim = self.cfg.u_limit
        self.u = lim if u > lim else -lim if u < -lim else u

    def advance(self, t: float, h: float) -> None:
        self._x_prev = self.x_meas
        self._h_prev = h
        self.law.advance(self, h)

    def step(self, t: float, h: float) -> None:
        # Block.step with advance() written out: one Python call less on every sample of the loop
        if self.sample != SAMPLED:
            self.outputs()
        self._x_prev = self.x_meas
        self._h_prev = h
        self.law.advance(self, h)
        self.sample = HELD
