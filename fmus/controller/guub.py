"""GUUB design helper of the SARC family (spec §2.4, §2.5, §3.2–§3.4, §3.6).

From the parameter box, the design-trajectory limits and the input authority it computes the bound
u_abd of the model compensation (§2.4 sum of worst-case magnitudes), M2 = 0.99 (u_bd - u_abd), L22, the
largest tolerable uncertainty h (§2.5), and checks the theorem constraints:

* Ch. 2 (known mass, normalized units m/s²): (a1)–(d1) for SARC (and, advisory, the direct ARC), (a2)–(d2)
  and the sufficient asymptotic-tracking condition (a*2) for SDCARC;
* Ch. 3 (unknown mass, forces in N): (a3)–(d3) before and (a4)–(d4) after the mass estimate, plus the
  gain-design rule of §3.6 (k1 = largest multiple of 25 1/s in [25, 500] meeting them with h_design);
* LuGre ARC (§3.8.6): the sampling check (T), k_s T / m <= 1.

Besides the numbered constraints the reports contain two shape checks the theorems take for granted:
``(u)`` u_abd < u_bd (the trajectory is trackable at all) and ``(L)`` L21 < L22 (the second slope of
sigma2 actually reaches M2). All checks are advisory by default (§2.5): the controller's ``guub_check``
parameter decides whether a failure only warns or refuses initialization. Each law's ``design()``
(:mod:`fmus.controller.laws`) picks the report that applies to it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from fmus.common.friction import SF_GAIN
from fmus.common.saturation import sigma1_m1, sigma2_l22

__all__ = ["Ch3Box", "Ch3Gains", "Constraint", "DesignReport", "SF_SLOPE_MAX", "ch2_report", "ch3_gains_for",
           "ch3_report", "design_ch3", "lugre_report", "u_abd_ch2", "u_abd_ch3"]

#: max of S_f'(v) = 2 SF_GAIN / pi [s/m], the bound of g in (2.38)
SF_SLOPE_MAX = 2.0 * SF_GAIN / 3.141592653589793


@dataclass(frozen=True)
class Constraint:
    """One design inequality. ``margin`` > 0 (>= 0 for non-strict ones) means satisfied."""

    id: str
    text: str
    lhs: float
    rhs: float
    margin: float
    ok: bool


def _gt(cid: str, text: str, lhs: float, rhs: float) -> Constraint:
    return Constraint(cid, text, lhs, rhs, lhs - rhs, lhs > rhs)


def _lt(cid: str, text: str, lhs: float, rhs: float) -> Constraint:
    return Constraint(cid, text, lhs, rhs, rhs - lhs, lhs < rhs)


def _le(cid: str, text: str, lhs: float, rhs: float) -> Constraint:
    # relative tolerance: M2 = 0.99 (u_bd - u_abd) recomputed from rounded inputs must not fail (d)
    tol = 1e-12 * max(1.0, abs(rhs))
    return Constraint(cid, text, lhs, rhs, rhs - lhs, lhs <= rhs + tol)


@dataclass
class DesignReport:
    """Derived design numbers and constraint checks for one law (and stage)."""

    law: str
    derived: dict[str, float] = field(default_factory=dict)
    constraints: list[Constraint] = field(default_factory=list)
    #: constraint ids that are sufficient-only conditions known to be far from met (reported, never fatal)
    advisory_only: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.failed()

    def failed(self, include_advisory: bool = False) -> list[Constraint]:
        return [c for c in self.constraints
                if not c.ok and (include_advisory or c.id not in self.advisory_only)]

    def get(self, cid: str) -> Constraint:
        for c in self.constraints:
            if c.id == cid:
                return c
        raise KeyError(cid)

    def table(self) -> str:
        """Readable table of the derived numbers and the constraints."""
        lines = [f"GUUB design check — {self.law}"]
        for k, v in self.derived.items():
            lines.append(f"  {k:<22s} = {v:.6g}")
        w = max([len(c.text) for c in self.constraints] + [10])
        lines.append(f"  {'id':<6s} {'constraint':<{w}s} {'lhs':>12s} {'rhs':>12s} {'margin':>12s}  ok")
        for c in self.constraints:
            flag = "yes" if c.ok else ("no (sufficient only)" if c.id in self.advisory_only else "NO")
            lines.append(f"  {c.id:<6s} {c.text:<{w}s} {c.lhs:12.6g} {c.rhs:12.6g} {c.margin:12.4g}  {flag}")
        return "\n".join(lines)

    def summary_of_failures(self) -> str:
        return "; ".join(f"{c.id} {c.text}: lhs={c.lhs:.6g}, rhs={c.rhs:.6g}" for c in self.failed())


# -- Chapter 2 (known mass, normalized) ------------------------------------------------------------------

def u_abd_ch2(variant: str, theta_max: tuple[float, ...], theta_min: tuple[float, ...], k1: float, M1: float,
              v_d_max: float, a_d_max: float) -> float:
    """§2.4 sum of maxima. SDCARC's regressor uses x2d (no M1 in the viscous term); SARC's uses alpha1."""
    d_max = max(abs(theta_min[2]), abs(theta_max[2]))
    v_term = v_d_max if variant == "sdcarc" else v_d_max + M1
    return theta_max[0] * v_term + theta_max[1] + d_max + a_d_max + k1 * M1


def ch2_report(variant: str, *, k1: float, L11: float, L12: float, L21: float, k21: float, k22: float,
               theta_min: tuple[float, ...], theta_max: tuple[float, ...], v_d_max: float, a_d_max: float,
               u_bd: float, h: float, M1: float | None = None, M2: float | None = None) -> DesignReport:
    """Ch. 2 design numbers and constraints. ``variant`` in {"sarc", "sdcarc", "darc"}.

    ``M1`` defaults to the value of the piecewise-quadratic sigma1 (k1 (L11 + L12)/2); passing the
    thesis' printed rounded value is allowed here for comparison with hand calculations. ``M2`` None
    (or <= 0) means M2 = 0.99 (u_bd - u_abd).
    """
    if M1 is None:
        M1 = sigma1_m1(k1, L11, L12)
    u_abd = u_abd_ch2(variant, theta_max, theta_min, k1, M1, v_d_max, a_d_max)
    if M2 is None or M2 <= 0.0:
        M2 = 0.99 * (u_bd - u_abd)
    L22 = sigma2_l22(k21, k22, L21, M2)
    h_tol = M2 - k1 * M1
    n = {"sarc": "1", "darc": "1", "sdcarc": "2"}[variant]
    r = DesignReport(variant)
    r.derived.update(u_bd=u_bd, u_abd=u_abd, M1=M1, M2=M2, L21=L21, L22=L22, h=h, h_tolerable=h_tol,
                     final_error_bound=min(h / (k1 * (k21 - k1)), L11) if k21 > k1 else float("inf"))
    r.constraints += [
        _lt("(u)", "u_abd < u_bd", u_abd, u_bd),
        _lt("(L)", "L21 < L22", L21, L22),
        _gt(f"(a{n})", "k21 > k1", k21, k1),
        _gt(f"(b{n})", "k1 L11 > L22", k1 * L11, L22),
        _lt(f"(c{n})", "h < M2 - k1 M1", h, h_tol),
        _le(f"(d{n})", "M2 <= u_bd - u_abd", M2, u_bd - u_abd),
    ]
    if variant == "sdcarc":
        # (2.43) with k_a -> 0+: k21 >= (s+1)^2/2 + k1 - s, s = B_m + F_scm g; increasing in s >= 0,
        # so the worst case is s_max = B_mu + F_scmu max S_f'.
        s = theta_max[0] + theta_max[1] * SF_SLOPE_MAX
        rhs = 0.5 * (s + 1.0) ** 2 + k1 - s
        r.derived["astar2_s_max"] = s
        r.constraints.append(_gt("(a*2)", "k21 > (s+1)^2/2 + k1 - s, s = B_mu + F_scmu max S_f'", k21, rhs))
        r.advisory_only = ("(a*2)",)
    return r


# -- Chapter 3 (unknown mass, forces in N) --------------------------------------------------------------

@dataclass(frozen=True)
class Ch3Box:
    """§3.6 box (PROPOSED): B, F_sc upper bounds, |d0| and |d_l| bounds."""

    B_u: float = 67.0
    Fsc_u: float = 16.0
    d0_max: float = 33.0
    dl_max: float = 10.0


@dataclass(frozen=True)
class Ch3Gains:
    """One stage's sigma1/sigma2 parameters and the numbers they were designed with."""

    m_d: float
    k1: float
    L11: float
    L12: float
    M1: float
    k21: float
    k22: float
    L21: float
    L22: float
    M2: float
    u_abd: float
    h_tolerable: float


def u_abd_ch3(box: Ch3Box, m_d: float, k1: float, M1: float, v_d_max: float, a_d_max: float) -> float:
    return box.B_u * (v_d_max + M1) + box.Fsc_u + box.d0_max + box.dl_max + m_d * (a_d_max + k1 * M1)


def ch3_gains_for(k1: float, m_d: float, *, u_bd: float, v_d_max: float, a_d_max: float, box: Ch3Box,
                  L11: float = 50e-6, L12: float = 70e-6) -> Ch3Gains:
    """The §3.6 design rule for a given k1 and design mass m_d."""
    M1 = sigma1_m1(k1, L11, L12)
    u_abd = u_abd_ch3(box, m_d, k1, M1, v_d_max, a_d_max)
    M2_max = 0.99 * (u_bd - u_abd)
    k21 = m_d * (k1 + 600.0)
    k22 = k21 + 200.0 * m_d
    L21 = min(0.5 * M1, 0.8 * M2_max / k21)
    L22 = min(L21 + (M2_max - k21 * L21) / k22, 0.9 * k1 * L11)
    M2 = k21 * L21 + k22 * (L22 - L21)
    return Ch3Gains(m_d, k1, L11, L12, M1, k21, k22, L21, L22, M2, u_abd, M2 - k1 * M1 * m_d)


def ch3_report(g: Ch3Gains, *, u_bd: float, h: float, stage: int, m_bound: float | None = None) -> DesignReport:
    """(a3)–(d3) (stage 1, m_bound = m_u) or (a4)–(d4) (stage 2, m_bound = m* with margin)."""
    m_b = g.m_d if m_bound is None else m_bound
    n = "3" if stage == 1 else "4"
    mname = "m_u" if stage == 1 else "m*"
    r = DesignReport(f"sarc_um stage {stage}")
    r.derived.update(m_d=g.m_d, k1=g.k1, M1=g.M1, u_bd=u_bd, u_abd=g.u_abd, k21=g.k21, k22=g.k22, L21=g.L21,
                     L22=g.L22, M2=g.M2, h=h, h_tolerable=g.M2 - g.k1 * g.M1 * m_b)
    r.constraints += [
        _lt("(u)", "u_abd < u_bd", g.u_abd, u_bd),
        _lt("(L)", "L21 < L22", g.L21, g.L22),
        _gt(f"(a{n})", f"k21 > k1 {mname}", g.k21, g.k1 * m_b),
        _gt(f"(b{n})", "k1 L11 > L22", g.k1 * g.L11, g.L22),
        _lt(f"(c{n})", f"h < M2 - k1 M1 {mname}", h, g.M2 - g.k1 * g.M1 * m_b),
        _le(f"(d{n})", "M2 <= u_bd - u_abd", g.M2, u_bd - g.u_abd),
    ]
    return r


def design_ch3(m_d: float, *, u_bd: float, v_d_max: float, a_d_max: float, box: Ch3Box, h_design: float = 10.0,
               stage: int = 1, L11: float = 50e-6, L12: float = 70e-6) -> tuple[Ch3Gains, DesignReport]:
    """§3.6 gain design: the largest k1 in {500, 475, ..., 25} whose set passes all checks with h_design.

    If none passes, the k1 = 25 set is returned with its (failing) report; callers decide (the law keeps
    running with it and the controller's guub_check reports it).
    """
    g = r = None
    for k1 in range(500, 0, -25):
        g = ch3_gains_for(float(k1), m_d, u_bd=u_bd, v_d_max=v_d_max, a_d_max=a_d_max, box=box, L11=L11, L12=L12)
        r = ch3_report(g, u_bd=u_bd, h=h_design, stage=stage)
        if r.ok:
            break
    return g, r


# -- LuGre ARC (normalized by K_f) ----------------------------------------------------------------------

def lugre_report(*, m_n: float, k_s: float, h: float | None = None) -> DesignReport:
    """The LuGre ARC's sampling check (§3.8.6, only with a sampling period ``h``): the ZOH pole of the
    p-loop near 1 - k_s T/m_n stays inside the unit circle while k_s T / m_n <= 1."""
    r = DesignReport("lugre_arc")
    r.derived.update(m_normalized=m_n, k_s=k_s, lambda_V=2.0 * k_s / m_n)
    if h is not None:
        r.derived["T"] = h
        r.constraints.append(_le("(T)", "k_s T / m <= 1 (sampling, §3.8.6)", k_s * h / m_n, 1.0))
    return r
