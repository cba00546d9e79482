"""GUUB design helper (spec §2.4, §2.5, §3.4, §3.6) and its use by the controller."""
import pytest

from fmus.common.contract import ParameterError
from fmus.controller.block import Controller
from fmus.controller.guub import Ch3Box, ch2_report, ch3_gains_for, ch3_report, design_ch3
from fmus.controller.laws import LAWS

U_BD = 27.79 * 10.0 / 3.34     # 83.2 m/s² (§1.5)
BOX = dict(theta_min=(2.0, 0.3, -10.0), theta_max=(20.0, 4.7, 10.0))
SARC = dict(k1=500.0, L11=50e-6, L12=70e-6, L21=0.015, k21=1100.0, k22=1300.0)
SDCARC = dict(k1=750.0, L11=25e-6, L12=30e-6, L21=0.0094, k21=1350.0, k22=1550.0)


def _ch2(variant, gains, **kw):
    args = dict(BOX, v_d_max=1.0, a_d_max=12.0, u_bd=U_BD, h=5.0)
    args.update(kw)
    return ch2_report(variant, **gains, **args)


def test_sarc_derived_table():
    r = _ch2("sarc", SARC)
    d = r.derived
    assert round(d["u_abd"], 2) == 62.30
    assert round(d["M2"], 2) == 20.69
    assert round(d["h_tolerable"], 2) == 5.69
    assert d["final_error_bound"] == pytest.approx(5 / (500 * 600))          # 16.7 µm
    # L22 by the §3.4 formula L21 + (M2 - k21 L21)/k22 = 0.015 + (20.69 - 16.5)/1300 = 0.01823.
    # (The spec's DERIVED table prints 0.01808, which does not follow from its own formula.)
    assert d["L22"] == pytest.approx(0.015 + (d["M2"] - 1100 * 0.015) / 1300, rel=1e-12)
    assert round(d["L22"], 5) == 0.01823
    assert r.ok and all(c.ok for c in r.constraints)


def test_sdcarc_derived_table():
    # The table was computed with the thesis' printed M1 = 0.0206; with it every number matches.
    d = _ch2("sdcarc", SDCARC, M1=0.0206).derived
    assert round(d["u_abd"], 2) == 62.15
    assert round(d["M2"], 2) == 20.84
    assert round(d["L22"], 5) == 0.01466
    assert round(d["h_tolerable"], 2) == 5.39
    assert d["final_error_bound"] == pytest.approx(5 / (750 * 600))          # 11.1 µm
    # With the sigma1 shape's own M1 = 0.020625 (what the law uses) the numbers move slightly.
    r = _ch2("sdcarc", SDCARC)
    e = r.derived
    assert e["M1"] == pytest.approx(0.020625)
    assert round(e["u_abd"], 2) == 62.17 and round(e["M2"], 2) == 20.82
    assert round(e["h_tolerable"], 2) == 5.36 and round(e["L22"], 5) == 0.01465
    assert r.ok
    # (a*2) is a sufficient condition far from met with S_f' up to 573 s/m (§3.3); reported, not fatal
    a = r.get("(a*2)")
    assert not a.ok and a.rhs > 1e6 and a not in r.failed()


def test_4V_limit_fails_c_and_ordering():
    # §3.4: at 4 V (u_bd = 33.28) with the reduced trajectory u_abd ≈ 30.8, M2 ≈ 2.5 < k1 M1
    r = _ch2("sarc", SARC, u_bd=27.79 * 4 / 3.34, v_d_max=0.02, a_d_max=0.1)
    assert round(r.derived["u_bd"], 2) == 33.28
    assert r.derived["u_abd"] == pytest.approx(30.8, abs=0.05)
    assert r.derived["M2"] == pytest.approx(2.5, abs=0.05)
    failed = {c.id for c in r.failed()}
    assert {"(c1)", "(L)"} <= failed and "(a1)" not in failed and "(d1)" not in failed


# §3.6 table: (range, m_d, stage, v, a, k1, M1, u_abd, M2, k21, k22, L21, L22, tol h)
CH3_ROWS = [
    ("a", 12.4, 1, 0.8, 4, 250, 0.0150, 209.7, 67.5, 10540, 13020, 0.00512, 0.00616, 21.0),
    ("a", 3.27, 2, 0.8, 4, 500, 0.0300, 176.7, 85.8, 3597, 4251, 0.01500, 0.02250, 36.8),
    ("b", 6.0, 1, 1.0, 8, 350, 0.0210, 219.5, 57.8, 5700, 6900, 0.00811, 0.00979, 13.7),
    ("b", 3.08, 2, 1.0, 8, 500, 0.0300, 198.8, 78.3, 3388, 4004, 0.01500, 0.02185, 32.1),
    ("c", 4.0, 1, 1.0, 12, 425, 0.0255, 219.1, 58.3, 4100, 4900, 0.01137, 0.01374, 14.9),
    ("c", 3.22, 2, 1.0, 12, 500, 0.0300, 214.9, 62.3, 3542, 4186, 0.01408, 0.01705, 14.0),
]


@pytest.mark.parametrize("row", CH3_ROWS, ids=[f"{r[0]}-stage{r[2]}" for r in CH3_ROWS])
def test_ch3_design_rule_table(row):
    _, m_d, stage, v, a, k1, M1, u_abd, M2, k21, k22, L21, L22, h_tol = row
    g, rep = design_ch3(m_d, u_bd=277.9, v_d_max=v, a_d_max=a, box=Ch3Box(), h_design=10.0, stage=stage)
    assert rep.ok
    assert g.k1 == k1
    assert round(g.M1, 4) == M1 and round(g.u_abd, 1) == u_abd and round(g.M2, 1) == M2
    assert round(g.k21) == k21 and round(g.k22) == k22
    assert round(g.L21, 5) == L21 and round(g.L22, 5) == L22 and round(g.h_tolerable, 1) == h_tol
    ids = {c.id for c in rep.constraints}
    assert {f"(a{stage + 2})", f"(b{stage + 2})", f"(c{stage + 2})", f"(d{stage + 2})"} <= ids
    # k1 is the largest feasible multiple of 25: the next one up fails (c) with h_design = 10 N
    if k1 < 500:
        up = ch3_report(ch3_gains_for(k1 + 25.0, m_d, u_bd=277.9, v_d_max=v, a_d_max=a, box=Ch3Box()),
                        u_bd=277.9, h=10.0, stage=stage)
        assert not up.ok


def test_ch3_infeasible_returns_smallest_k1_and_failing_report():
    g, rep = design_ch3(12.4, u_bd=150.0, v_d_max=1.0, a_d_max=12.0, box=Ch3Box())
    assert g.k1 == 25.0 and not rep.ok


def test_law_design_defaults_pass_and_table_prints():
    common = dict(m=3.34, Kf=27.79, u_limit=10.0)
    for name in ("sarc", "sdcarc", "darc", "sarc_um"):
        defaults = {p.name: p.default for p in LAWS[name].PARAMS}
        rep = LAWS[name].design(defaults, common)
        assert rep.ok, rep.table()
        text = rep.table()
        assert "u_abd" in text and "margin" in text
    assert LAWS["pid"].design({}, common) is None


def test_lugre_design_checks_sampling_only_with_a_period():
    law = LAWS["lugre_arc"]
    p = {q.name: q.default for q in law.PARAMS}
    common = dict(m=0.1472, Kf=1.0, u_limit=10.0)
    assert law.design(p, common).constraints == []
    ok, bad = law.design(p, common, h=1 / 5000), law.design(p, common, h=1 / 2500)
    assert ok.ok and ok.get("(T)").lhs == pytest.approx(400.0 / 5000 / 0.1472)
    assert [c.id for c in bad.failed()] == ["(T)"]


def test_controller_guub_check_strict_refuses_and_warn_reports():
    with pytest.raises(ParameterError) as ei:
        Controller(law="sarc", u_limit=4.0, guub_check="strict")
    assert ei.value.name == "guub_check" and "(c1)" in str(ei.value) and "h < M2 - k1 M1" in str(ei.value)
    c = Controller(law="sarc", u_limit=4.0)        # warn (default) still initializes
    c.initialize(0.0)
    w = c.init_warnings(4e-4)
    assert any("(c1)" in s for s in w)
    ok = Controller(law="sdcarc", guub_check="strict")   # 10 V defaults satisfy (a2)–(d2)
    ok.initialize(0.0)
    assert ok.init_warnings(4e-4) == []


def test_lugre_sampling_warning():
    ch5 = dict(law="lugre_arc", m=0.1472, Kf=1.0)
    c = Controller(**ch5)
    c.initialize(0.0)
    w = c.init_warnings(4e-4)                      # set 1: k_s T / m = 1.09
    assert len(w) == 1 and "1.09" in w[0]
    assert c.init_warnings(1e-4) == []
    c2 = Controller(**ch5, **{"lugre_arc.k_s": 800.0})
    c2.initialize(0.0)
    assert "2.17" in c2.init_warnings(4e-4)[0]


def test_scenario_design_report_uses_the_trajectorys_limits():
    from orchestrate import scenario
    from orchestrate.design import design_report

    rep, notes = design_report(scenario.load("ch2-p2p-sarc"), h=1 / 2500)
    assert rep.law == "sarc" and rep.ok and notes == []
    rep, notes = design_report(scenario.load("ch3-steplike-mass-a"))
    assert rep.law == "sarc_um stage 1" and len(notes) == 1 and "sarc_um.v_d_max = 0.8 m/s" in notes[0]
    rep, _ = design_report(scenario.load("ch2-p2p-sarc"), {"controller": {"u_limit": 4.0}})
    assert "(c1)" in [c.id for c in rep.failed()]
    assert design_report(scenario.load("ch2-p2p-pid")) == (None, [])
