"""Generality: mismatched L2/L3 and the CEC modules, end to end.

* L2 != L3 (or r_L2 != r_L3): the averaged model (:mod:`workbench.model.averaged`, with the
  ON-interval current difference the ON -> OFF projection resets every period) against the periodic
  steady state and the frequency response of the switched simulation, and the switched simulation
  against ngspice; the operating point, linearisation, switched run, OCP and netlist through the CLI
  on a converter file with L2 = 1.5 L3.
* The CEC modules (the Jinko row and the Canadian Solar CS6K-275P row of pvlib's CEC table): the
  file against pvlib's row and ``singlediode``, then the same chain with ``--module``.
"""

import json

import casadi as ca
import numpy as np
import pytest

from workbench.cli.main import main
from workbench.dataset.ocp import solve_ocp
from workbench.model.averaged import _averaged_converter, averaged_model, matched_inductors
from workbench.model.files import find_model_file
from workbench.model.linear import linearise
from workbench.model.operating import operating_point, steady_state_at_duty
from workbench.model.plant import load_plant
from workbench.model.pv import characteristic, load_pv_module
from workbench.model.topology import N_STATES
from workbench.sim.frequency_response import switched_frequency_response
from workbench.sim.interface import ConstantDuty
from workbench.sim.switched import periodic_steady_state, simulate
from workbench.spice.netlist import netlist

MISMATCH = {  # the paper's L3 = 3 mH, r_L2 = r_L3 = 120 mohm
    "L2=1.5L3": {"L2": 4.5e-3},
    "L2=0.5L3": {"L2": 1.5e-3},
    "L3=0.5L2": {"L3": 1.5e-3},
    "r_L3=80mohm": {"r_L3": 0.08},
}
CEC_MODULES = {"jkm275pp60_cec": "Jinko_Solar_Co___Ltd_JKM275PP_60",
               "cs6k275p_cec": "Canadian_Solar_Inc__CS6K_275P"}


# ---------------------------------------------------------------------------------------------
# L2 != L3: the averaged model against the switched simulation
# ---------------------------------------------------------------------------------------------

def test_general_equations_are_the_plain_average_for_matched_inductors(plant):
    """The mismatched-inductor equations reduce to d f_on + (1 - d) f_off when L2 = L3."""
    c = plant.converter
    assert matched_inductors(c) and not matched_inductors(plant.with_converter(r_L2=0.1).converter)
    x, d, i, R = ca.SX.sym("x", N_STATES), ca.SX.sym("d"), ca.SX.sym("i"), ca.SX.sym("R")
    f = {g: ca.Function("f", [x, d, i, R], [_averaged_converter(x, d, i, R, c, general=g)[2]]) for g in (False, True)}
    rng = np.random.default_rng(3)
    for _ in range(20):
        xk = rng.normal(size=6) * [30, 3, 80, 1, 1, 250]
        xk[4] = xk[3] + rng.normal() * 0.3  # also with unequal currents (the difference mode)
        args = (xk, rng.uniform(0, 0.8), rng.normal() * 5, rng.uniform(50, 5000))
        a, b = np.array(f[False](*args)).ravel(), np.array(f[True](*args)).ravel()
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9 * np.max(np.abs(a)))


@pytest.mark.parametrize("change", MISMATCH.values(), ids=MISMATCH.keys())
def test_mismatched_steady_state_matches_switched(plant, change):
    """Averaged steady state at d = 0.53 against the switched periodic steady state's period averages.

    Measured: v_out -3.3e-5 (L2 = 1.5 L3), -6.2e-5 (0.5 L3), -4.1e-5 (r_L3 = 80 mohm), as the
    matched plant (-4.1e-5); i_L2, i_L3 within 3e-4 A.  (The plain average of ON and OFF gave
    59 V at the nominal PV voltage with L2 = 1.5 L3; without the ON-interval difference the error
    is -1.45e-3 at 0.5 L3 and i_L2 = i_L3.)
    """
    p = plant.with_converter(**change)
    d, G = 0.53, 1000.0
    x, v_pv, v_out = steady_state_at_duty(p, d, G)
    xp = periodic_steady_state(p, d, G, x_guess=x)
    per = simulate(p, ConstantDuty(d), t_end=p.converter.t_sw, irradiance=G, x0=xp, samples_per_period=100).period
    assert v_out == pytest.approx(per.v_out_V[0], rel=2e-4)  # the matched tests allow 2e-3
    assert v_pv == pytest.approx(per.v_pv_V[0], rel=1e-4)
    np.testing.assert_allclose(x[[1, 3, 4]], per.x[0, [1, 3, 4]], atol=1e-3)
    np.testing.assert_allclose(x[[0, 2, 5]], per.x[0, [0, 2, 5]], rtol=5e-4)
    # the period-average split of L2 and L3 (the ON ramps differ; OFF carries one current)
    split = per.x[0, 3] - per.x[0, 4]
    assert x[3] - x[4] == pytest.approx(split, rel=0.02, abs=2e-4)


def test_mismatched_small_signal_matches_switched(plant):
    """Duty -> v_out of the linearisation x hold against the switched sweep, L2 = 0.5 L3.

    The tolerance is the matched plant's (tests/test_verify.py: 1 dB, 5 deg); measured within
    0.29 dB and 1.4 deg at 10 Hz - 3 kHz (matched 0.24 dB, 1.46 deg).  The L2 + L3 resonance moves
    from 1381 to 1567 rad/s.
    """
    p = plant.with_converter(L2=1.5e-3)
    sweep = switched_frequency_response(p, 1000.0, 250.0, [60.0, 216.0, 1500.0, 3000.0],
                                        settle_s=0.1, min_window_s=0.02)
    assert np.all(np.abs(sweep.error_db) < 1.0) and np.all(np.abs(sweep.error_deg) < 5.0)
    assert np.all(np.abs(sweep.error_db) < 0.5)  # measured 0.29 dB at 3 kHz
    w_res = np.max(np.abs(linearise(p, 1000.0, 250.0).poles.imag))
    w_matched = np.max(np.abs(linearise(plant, 1000.0, 250.0).poles.imag))
    assert w_res == pytest.approx(w_matched * np.sqrt(6.0 / 4.5), rel=0.02)  # 1/sqrt(L2 + L3)


@pytest.mark.ngspice  # as tests/test_switched_ngspice.py: a missing ngspice fails (deselect with -m)
def test_mismatched_switched_matches_ngspice(plant):
    """L2 = 0.5 L3: the switched simulation (flux-conserving jump) against the ngspice circuit.

    ``ideal`` netlist with 10 pF switch capacitance, 0.02 s from the averaged steady state, averages
    over the last 20 %: measured v_out 1.6e-5, v_pv 4.8e-5, i_L1 8e-4, i_L2 2e-3, i_L3 1e-3 apart
    (the tolerances of tests/test_switched_ngspice.py are 0.5 % and 1 %).
    """
    from workbench.spice.ngspice import run_transient

    p = plant.with_converter(L2=1.5e-3, c_oss=10e-12)
    d, G, t_end = 0.53, 1000.0, 0.02
    x0 = steady_state_at_duty(p, d, G)[0]
    ng = run_transient(netlist(p, duty=d, irradiance=G, t_end=t_end, x0=x0))
    sw = simulate(p, ConstantDuty(d), t_end=t_end, irradiance=G, x0=x0, duty0=d, samples_per_period=40,
                  record_raw=False)
    n = len(sw.period.t_s)
    last = slice(n - n // 5, n)
    assert sw.period.v_out_V[last].mean() == pytest.approx(ng.mean("v_out"), rel=5e-4)
    assert sw.period.v_pv_V[last].mean() == pytest.approx(ng.mean("v_pv"), rel=5e-4)
    for name in ("i_L1", "i_L2", "i_L3"):
        assert sw.period.state(name)[last].mean() == pytest.approx(ng.mean(name), rel=1e-2), name


def _mismatched_converter_file(tmp_path):
    text = find_model_file("converters", "hgbc_paper").read_text()
    line = 'L2  = { value = 3.0, unit = "mH", source = "paper Table I" }'
    assert line in text
    path = tmp_path / "hgbc_l2_4p5mH.toml"
    path.write_text(text.replace(line, 'L2  = { value = 4.5, unit = "mH", source = "test: 1.5 L3" }'))
    return path


def test_mismatched_converter_file_end_to_end(tmp_path, capsys):
    """A converter file with L2 = 1.5 L3 through the CLI (operating point, linearisation, switched run,
    netlist) and the OCP."""
    conv = str(_mismatched_converter_file(tmp_path))
    base = ["--converter", conv, "--irradiance", "1000", "--json"]
    assert main(["operating-point", *base, "--vref", "250"]) == 0
    op = json.loads(capsys.readouterr().out)
    assert op["feasible"] and op["duty"] == pytest.approx(0.532, abs=2e-3)
    assert op["i_L3_A"] - op["i_L2_A"] == pytest.approx(0.040, abs=3e-3)  # the switched split: 0.0398 A
    assert main(["linearise", *base, "--vref", "250"]) == 0
    lin = json.loads(capsys.readouterr().out)
    assert len(lin["poles"]) == 6 and all(re < 0 for re, _im in lin["poles"])
    csv = tmp_path / "run.csv"
    assert main(["simulate", *base, "--duty", "0.53", "--t-end", "0.001", "--start", "pss", "--out", str(csv)]) == 0
    capsys.readouterr()
    assert csv.stat().st_size > 0
    net = tmp_path / "run.cir"
    assert main(["netlist", *base, "--duty", "0.53", "--t-end", "0.01", "--start", "steady", "--out", str(net)]) == 0
    capsys.readouterr()
    assert "L2 c xl2 0.0045" in net.read_text()
    p = load_plant(converter=conv)
    o = operating_point(p, 1000.0, 250.0)
    res = solve_ocp(p, o.x, [230.0] * 20, [1000.0] * 20, d_prev=o.duty)
    assert res.status == "Solve_Succeeded" and res.residual_v_out_V < 1e-3
    assert np.all(res.x[:, 3] >= -1e-6) and np.all(res.x[:, 4] >= -1e-6)


def test_mismatched_operating_points_near_open_circuit(plant):
    """L1 = L2 = 1 mH, L3 = 2 mH: every operating point of the envelope is found, also where the
    duty-0 bound lies within a few tens of mV of open circuit (600 W/m2 at twice the load: the
    averaged model has no steady state at strongly negative duty there, and the back-off from open
    circuit in steps of 4 jumped over the 12 mV band between that and duty 0, SolverFailed).  Each
    point is a steady state of the averaged equations (residual checked here) with v_out = v_ref
    where feasible."""
    p = plant.with_converter(L1=1e-3, L2=1e-3, L3=2e-3)
    am = averaged_model(p)
    for G, T in ((600.0, 25.0), (600.0, 7.5), (700.0, -10.0)):
        for v_ref in (150.0, 225.0, 300.0):
            op = operating_point(p, G, v_ref, temperature_C=T, R_load=2.0 * p.load.R_load)
            xdot, v_out, v_pv = (np.asarray(a, dtype=float).ravel()
                                 for a in am.f_conv(op.x, op.duty, op.i_pv_A, op.load_ohm))
            assert np.max(np.abs(xdot)) < 1e-4 and v_pv[0] == pytest.approx(op.v_pv_V, abs=1e-6)
            assert p.converter.d_min <= op.duty <= p.converter.d_max
            if op.feasible:
                assert v_out[0] == pytest.approx(v_ref, abs=1e-6)
            else:
                assert op.reason in ("power_limit", "duty_limit")


def test_conduction_margins_mark_where_the_averaged_model_leaves_ccm(plant):
    """The sign of the margin predicts discontinuous conduction of the switched circuit."""
    from workbench.model.operating import conduction_margins

    m = conduction_margins(plant, operating_point(plant, 1000.0, 250.0))
    assert m["d1"] == pytest.approx(0.97, abs=0.01) and m["do"] == pytest.approx(0.81, abs=0.01)
    small = plant.with_converter(L1=3e-4, L2=3e-4, L3=3e-4)  # ten times smaller inductors
    for p, R, ccm in ((plant, 2000.0, True), (plant, 2500.0, False), (small, 445.0, False)):
        o = operating_point(p, 1000.0, 250.0, R_load=R)
        margin = conduction_margins(p, o)["do"]
        xp = periodic_steady_state(p, o.duty, 1000.0, R_load=R, x_guess=o.x)
        res = simulate(p, ConstantDuty(o.duty), t_end=p.converter.t_sw, irradiance=1000.0, load=R, x0=xp,
                       samples_per_period=100)
        dcm = bool(np.any(np.isin(res.mode, [3, 4])))  # Do blocked
        assert (margin > 0) == ccm and dcm == (not ccm), (R, margin)
        v = res.period.v_out_V[0]
        assert (abs(v / 250.0 - 1) < 2e-3) == ccm, v  # the averaged point holds in CCM only


def test_ocp_refuses_substeps_too_long_for_the_plant_and_names_the_fix(plant):
    """At f_sw = 5 kHz the default 3 RK4 substeps per 15 periods are 1 ms: h |lambda| = 7.1 for the
    fastest averaged pole (7066 rad/s), unstable (IPOPT stopped at its iteration limit).  The OCP
    refuses with the substeps needed; with them it solves."""
    import re

    from workbench.core.errors import ParameterError
    from workbench.dataset.ocp import OCPConfig

    p = plant.with_converter(f_sw=5e3)
    o = operating_point(p, 1000.0, 250.0)
    with pytest.raises(ParameterError, match=r"fastest averaged pole is 70\d\d rad/s .* OCPConfig\(substeps=15\)") as err:
        solve_ocp(p, o.x, [230.0] * 20, [1000.0] * 20, d_prev=o.duty)
    assert len(str(err.value).splitlines()) == 1
    n = int(re.search(r"substeps=(\d+)", str(err.value)).group(1))
    res = solve_ocp(p, o.x, [230.0] * 20, [1000.0] * 20, d_prev=o.duty, config=OCPConfig(substeps=n))
    assert res.status == "Solve_Succeeded" and res.residual_v_out_V < 1e-3


# ---------------------------------------------------------------------------------------------
# the CEC modules
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", CEC_MODULES)
def test_cec_module_equals_pvlib_row_and_singlediode(name):
    from pvlib import pvsystem

    row = pvsystem.retrieve_sam("CECMod")[CEC_MODULES[name]]
    m = load_pv_module(name)
    pairs = {"i_l_ref": "I_L_ref", "i_o_ref": "I_o_ref", "r_s": "R_s", "r_sh_ref": "R_sh_ref",
             "a_ref": "a_ref", "adjust": "Adjust", "alpha_sc": "alpha_sc", "beta_oc": "beta_oc",
             "n_s": "N_s", "i_sc_ref": "I_sc_ref", "v_oc_ref": "V_oc_ref", "v_mp_ref": "V_mp_ref",
             "i_mp_ref": "I_mp_ref"}
    for ours, theirs in pairs.items():
        assert getattr(m, ours) == pytest.approx(float(row[theirs]), rel=1e-12), ours
    assert m.gamma_pmp == pytest.approx(float(row["gamma_r"]) / 100.0, rel=1e-12)
    g, t = np.array([100.0, 200.0, 500.0, 1000.0, 1500.0, 800.0]), np.array([-40.0, -10.0, 10.0, 25.0, 100.0, 70.0])
    prm = pvsystem.calcparams_cec(g, t, m.alpha_sc, m.a_ref, m.i_l_ref, m.i_o_ref, m.r_sh_ref, m.r_s, m.adjust,
                                  EgRef=m.eg_ref, dEgdT=m.deg_dt, irrad_ref=m.g_ref, temp_ref=m.t_ref_C)
    sd = pvsystem.singlediode(*prm, method="brentq")
    for k, (gk, tk) in enumerate(zip(g, t)):
        c = characteristic(m, gk, tk)
        assert c.i_sc_A == pytest.approx(sd["i_sc"][k], rel=1e-9)
        assert c.v_oc_V == pytest.approx(sd["v_oc"][k], rel=1e-9)
        assert c.p_mp_W == pytest.approx(sd["p_mp"][k], rel=1e-9)
        assert c.v_mp_V == pytest.approx(sd["v_mp"][k], rel=1e-6)
    # the database's STC point, to the rounding of its columns
    c = characteristic(m, 1000.0, 25.0)
    assert c.p_mp_W == pytest.approx(float(row["STC"]), rel=2e-3)
    assert c.v_mp_V == pytest.approx(float(row["V_mp_ref"]), rel=5e-3)


@pytest.mark.parametrize("name", CEC_MODULES)
def test_cec_module_end_to_end(name, tmp_path, capsys):
    """``--module``: characteristic, operating point, linearisation, switched run, netlist; then the OCP.

    Both modules are 60-cell 275 W parts (V_mp 32.0 and 31.0 V), so the default converter and
    envelope apply: 250 V at 1000 W/m2 is feasible near d = 0.53, 500 W/m2 is power-limited.
    """
    base = ["--module", name, "--irradiance", "1000", "--json"]
    assert main(["pv", *base]) == 0
    pv = json.loads(capsys.readouterr().out)
    assert pv["p_mp_W"] == pytest.approx(275.0, rel=5e-3)
    assert main(["operating-point", *base, "--vref", "250"]) == 0
    op = json.loads(capsys.readouterr().out)
    assert op["feasible"] and 0.5 < op["duty"] < 0.56
    assert main(["operating-point", "--module", name, "--irradiance", "500", "--vref", "250", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["reason"] == "power_limit"
    assert main(["linearise", *base, "--vref", "250"]) == 0
    lin = json.loads(capsys.readouterr().out)
    assert all(re < 0 for re, _im in lin["poles"]) and any(z[0] > 0 for z in lin["zeros"])  # RHP zero
    csv = tmp_path / "run.csv"
    assert main(["simulate", *base, "--duty", "0.53", "--t-end", "0.001", "--start", "steady", "--out", str(csv)]) == 0
    net = tmp_path / "run.cir"
    assert main(["netlist", *base, "--duty", "0.53", "--t-end", "0.01", "--out", str(net)]) == 0
    capsys.readouterr()
    assert f"module '{name}'" in net.read_text().splitlines()[0]
    # the Python API on the same plant
    p = load_plant(pv_module=name)
    assert p.pv.name == name
    o = operating_point(p, 1000.0, 250.0)
    assert o.duty == pytest.approx(op["duty"], rel=1e-12)
    xp = periodic_steady_state(p, o.duty, 1000.0, x_guess=o.x)
    per = simulate(p, ConstantDuty(o.duty), t_end=p.converter.t_sw, irradiance=1000.0, x0=xp).period
    assert per.v_out_V[0] == pytest.approx(250.0, rel=2e-3)  # the averaged point, as for the paper's module
    res = solve_ocp(p, o.x, [230.0] * 20, [1000.0] * 20, d_prev=o.duty)
    assert res.status == "Solve_Succeeded" and res.residual_v_out_V < 1e-3
    assert float(averaged_model(p).pv_current(o.x, 1000.0, 25.0)) == pytest.approx(o.i_pv_A, rel=1e-9)
