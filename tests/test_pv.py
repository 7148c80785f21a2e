"""Tests of workbench.model.pv: De Soto/CEC parameters, single-diode solution, CasADi twin, fit, files."""

from __future__ import annotations

import dataclasses
import functools

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pvlib import pvsystem
from pvlib.ivtools.sdm import fit_desoto
from scipy import optimize

from workbench.core.errors import ModelFileError, ParameterError, SolverFailed
from workbench.model.files import find_model_file
from workbench.model.pv import (
    DiodeParams,
    PVModule,
    casadi_current_function,
    casadi_desoto,
    characteristic,
    current,
    current_derivative,
    fit_single_diode,
    load_pv_module,
    mpp_voltage,
    open_circuit_voltage,
    single_diode_residual,
)

MODULES = ["jkm275pp60_paper", "jkm275pp60_cec"]
CEC_KEY = "Jinko_Solar_Co___Ltd_JKM275PP_60"


@functools.cache
def _cec_row():
    return pvsystem.retrieve_sam("CECMod")[CEC_KEY]


def _grid():
    g, t, f = np.meshgrid([50.0, 200.0, 500.0, 800.0, 1000.0, 1200.0, 1500.0],
                          [-40.0, -10.0, 25.0, 60.0, 100.0], np.linspace(0.0, 1.0, 21), indexing="ij")
    return g.ravel(), t.ravel(), f.ravel()


def _pvlib_params(m: PVModule, g, t):
    return pvsystem.calcparams_cec(g, t, m.alpha_sc, m.a_ref, m.i_l_ref, m.i_o_ref, m.r_sh_ref, m.r_s,
                                   m.adjust, EgRef=m.eg_ref, dEgdT=m.deg_dt, irrad_ref=m.g_ref,
                                   temp_ref=m.t_ref_C)


# --- the paper's module: datasheet fit -------------------------------------------------------

def test_paper_module_reproduces_table_I_at_stc():
    m = load_pv_module("jkm275pp60_paper")
    c = characteristic(m, 1000.0, 25.0)
    assert c.i_sc_A == pytest.approx(9.38, rel=1e-9)
    assert c.v_oc_V == pytest.approx(38.7, rel=1e-9)
    assert c.v_mp_V == pytest.approx(32.0, rel=5e-3)
    assert c.i_mp_A == pytest.approx(8.61, rel=5e-3)
    assert c.v_mp_V * c.i_mp_A == pytest.approx(32.0 * 8.61, rel=5e-3)
    assert c.p_mp_W == pytest.approx(275.0, rel=5e-3)
    # the fit is exact, not merely within tolerance
    assert abs(c.v_mp_V - 32.0) < 1e-8 and abs(c.i_mp_A - 8.61) < 1e-8


def test_paper_module_dvoc_dt_equals_beta_oc():
    m = load_pv_module("jkm275pp60_paper")
    dv = (characteristic(m, 1000.0, 25.5).v_oc_V - characteristic(m, 1000.0, 24.5).v_oc_V) / 1.0
    assert dv == pytest.approx(m.beta_oc, rel=1e-5)


def test_fit_agrees_with_pvlib_fit_desoto():
    """pvlib's fit_desoto (forward 2 K step for beta_oc) lands within 0.1 % of our central fit."""
    ours = fit_single_diode(9.38, 38.7, 32.0, 8.61, 60, -0.127075, 0.005947)
    guess = dict(zip(["IL_0", "Io_0", "Rs_0", "Rsh_0", "a_0"], ours))
    ref, _ = fit_desoto(32.0, 8.61, 38.7, 9.38, 0.005947, -0.127075, 60, init_guess=guess)
    for mine, key in zip(ours, ["I_L_ref", "I_o_ref", "R_s", "R_sh_ref", "a_ref"]):
        assert mine == pytest.approx(ref[key], rel=1e-2 if key == "I_o_ref" else 1e-3), key


def test_fit_reproduces_cec_row_points():
    """Fitting the CEC row's own datasheet values (with its Adjust) gives a physical module."""
    fit = fit_single_diode(9.15, 39.1, 32.0, 8.61, 60, -0.127075, 0.005947, adjust=10.059989)
    assert fit.r_s > 0 and fit.r_sh_ref > 0 and fit.i_o_ref > 0
    m = PVModule("refit", 60, *fit, alpha_sc=0.005947, beta_oc=-0.127075, gamma_pmp=-0.00426,
                 adjust=10.059989)
    c = characteristic(m, 1000.0, 25.0)
    assert (c.i_sc_A, c.v_oc_V, c.v_mp_V, c.i_mp_A) == pytest.approx((9.15, 39.1, 32.0, 8.61), rel=1e-9)


def test_fit_rejects_impossible_datasheet():
    with pytest.raises(SolverFailed, match="fit"):
        fit_single_diode(9.38, 38.7, 38.0, 9.3, 60, -0.127075, 0.005947)
    with pytest.raises(ParameterError, match="i_mp"):
        fit_single_diode(9.38, 38.7, 32.0, 9.5, 60, -0.127075, 0.005947)


# --- cross-checks against pvlib ------------------------------------------------------------

def test_cec_file_equals_pvlib_database_row():
    row = _cec_row()
    m = load_pv_module("jkm275pp60_cec")
    pairs = {"i_l_ref": "I_L_ref", "i_o_ref": "I_o_ref", "r_s": "R_s", "r_sh_ref": "R_sh_ref",
             "a_ref": "a_ref", "adjust": "Adjust", "alpha_sc": "alpha_sc", "beta_oc": "beta_oc",
             "n_s": "N_s", "i_sc_ref": "I_sc_ref", "v_oc_ref": "V_oc_ref", "v_mp_ref": "V_mp_ref",
             "i_mp_ref": "I_mp_ref"}
    for ours, theirs in pairs.items():
        assert getattr(m, ours) == pytest.approx(float(row[theirs]), rel=1e-12), ours
    assert m.gamma_pmp == pytest.approx(float(row["gamma_r"]) / 100.0, rel=1e-12)


@pytest.mark.parametrize("name", MODULES)
def test_at_equals_pvlib_calcparams(name):
    m = load_pv_module(name)
    g, t, _ = _grid()
    ours = m.at(g, t)
    theirs = _pvlib_params(m, g, t)
    if m.adjust == 0.0:  # plain De Soto: the same as calcparams_desoto
        d = pvsystem.calcparams_desoto(g, t, m.alpha_sc, m.a_ref, m.i_l_ref, m.i_o_ref, m.r_sh_ref, m.r_s)
        np.testing.assert_allclose(np.array(d), np.array(theirs), rtol=1e-14)
    for a, b in zip(ours, theirs):
        np.testing.assert_allclose(a, b, rtol=1e-13)


@pytest.mark.parametrize("name", MODULES)
def test_current_equals_pvlib_brentq_and_lambertw(name):
    m = load_pv_module(name)
    g, t, f = _grid()
    p, pp = m.at(g, t), _pvlib_params(m, g, t)
    v_oc = open_circuit_voltage(p)
    v = f * v_oc  # pvlib's brentq brackets 0 <= V <= Voc
    assert np.max(np.abs(current(v, p) - pvsystem.i_from_v(v, *pp, method="brentq"))) < 1e-8
    v = -5.0 + f * (v_oc + 15.0)  # the whole domain, beyond Voc
    assert np.max(np.abs(current(v, p) - pvsystem.i_from_v(v, *pp, method="lambertw"))) < 1e-10


@pytest.mark.parametrize("name", MODULES)
def test_characteristic_equals_pvlib_singlediode(name):
    m = load_pv_module(name)
    g, t = np.array([100.0, 500.0, 1000.0, 1500.0, 800.0]), np.array([-40.0, 10.0, 25.0, 100.0, 60.0])
    sd = pvsystem.singlediode(*_pvlib_params(m, g, t), method="brentq")
    for k, (gk, tk) in enumerate(zip(g, t)):
        c = characteristic(m, gk, tk)
        assert c.i_sc_A == pytest.approx(sd["i_sc"][k], rel=1e-9)
        assert c.v_oc_V == pytest.approx(sd["v_oc"][k], rel=1e-9)
        assert c.p_mp_W == pytest.approx(sd["p_mp"][k], rel=1e-9)
        assert c.v_mp_V == pytest.approx(sd["v_mp"][k], rel=1e-6)


# --- properties of the solution ----------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(g=st.floats(0.0, 1500.0), t=st.floats(-40.0, 100.0), v=st.floats(-5.0, 55.0),
       r_x=st.sampled_from([0.0, 0.03, 0.5]), name=st.sampled_from(MODULES))
def test_current_solves_the_residual(g, t, v, r_x, name):
    p = load_pv_module(name).at(g, t)
    i = current(v, p, r_x)
    scale = max(1.0, abs(i))
    assert abs(single_diode_residual(i, v, p.i_l, p.i_o, p.r_s + r_x, p.r_sh, p.n_ns_vth)) < 1e-12 * scale


@settings(max_examples=60, deadline=None)
@given(g=st.floats(0.0, 1500.0), t=st.floats(-40.0, 100.0), v=st.floats(-5.0, 55.0),
       r_x=st.sampled_from([0.0, 0.03]), no_rs=st.booleans(), name=st.sampled_from(MODULES))
def test_scalar_current_equals_the_array_path(g, t, v, r_x, no_rs, name):
    """current() of a float voltage and float parameters takes its scalar path: the same numbers."""
    p = load_pv_module(name).at(g, t)
    if no_rs:
        p = dataclasses.replace(p, r_s=0.0)
    i = current(v, p, r_x)
    assert isinstance(i, float)
    i_array = current(np.array([v, v]), p, r_x)[0]  # the vectorised path
    assert abs(i - i_array) <= 4e-16 * max(1.0, abs(i_array))


@settings(max_examples=25, deadline=None)
@given(g=st.floats(1e-6, 1500.0), t=st.floats(-40.0, 100.0), name=st.sampled_from(MODULES))
def test_open_circuit_and_mpp_solve_their_equations(g, t, name):
    m = load_pv_module(name)
    p = m.at(g, t)
    c = characteristic(m, g, t)
    assert abs(single_diode_residual(0.0, c.v_oc_V, *p)) < 1e-12 * max(p.i_l, 1e-12) + 1e-20
    assert abs(c.i_sc_A - current(0.0, p)) == 0.0 and 0 < c.v_mp_V < c.v_oc_V
    slope = c.i_mp_A + c.v_mp_V * current_derivative(c.v_mp_V, p)  # dP/dV at the MPP
    assert abs(slope) < 1e-9 * c.i_sc_A


@pytest.mark.parametrize("name", MODULES)
def test_current_is_monotonic_decreasing(name):
    m = load_pv_module(name)
    v = np.linspace(-5.0, 50.0, 2001)
    for g, t in [(0.0, 25.0), (50.0, -40.0), (1000.0, 25.0), (1500.0, 100.0)]:
        p = m.at(g, t)
        assert np.all(np.diff(current(v, p)) < 0)
        assert np.all(current_derivative(v, p) < 0)


def test_r_series_extra_folds_into_r_s():
    p = load_pv_module("jkm275pp60_paper").at(800.0, 40.0)
    r_x = 0.08
    for v_behind in [-3.0, 0.0, 20.0, 31.0, 36.0, 40.0]:
        i = current(v_behind, p, r_series_extra=r_x)
        # the module terminal sits at v_behind + i*r_x and there the plain module gives i
        assert current(v_behind + i * r_x, p) == pytest.approx(i, abs=1e-11)
        root = optimize.brentq(single_diode_residual, -200.0, 20.0, xtol=1e-14,
                               args=(v_behind, p.i_l, p.i_o, p.r_s + r_x, p.r_sh, p.n_ns_vth))
        assert i == pytest.approx(root, abs=1e-11)


def test_dark_module():
    m = load_pv_module("jkm275pp60_cec")
    p = m.at(0.0, 25.0)
    assert p.i_l == 0.0 and np.isinf(p.r_sh)
    assert current(0.0, p) == pytest.approx(0.0, abs=1e-15)
    assert current(-1.0, p) > 0 > current(1.0, p)
    c = characteristic(m, 0.0, 25.0)
    assert (c.i_sc_A, c.v_oc_V, c.p_mp_W) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_mpp_voltage_is_maximum():
    p = load_pv_module("jkm275pp60_paper").at(600.0, 45.0)
    v_mp = mpp_voltage(p)
    power = lambda v: v * current(v, p)  # noqa: E731
    assert power(v_mp) >= max(power(v_mp - 1e-3), power(v_mp + 1e-3))


# --- CasADi twin -------------------------------------------------------------------------

@pytest.mark.parametrize("r_x", [0.0, 0.05])
def test_casadi_current_equals_numpy_and_its_derivative_is_implicit(r_x):
    m = load_pv_module("jkm275pp60_cec")
    g_s, t_s, v_s = ca.SX.sym("g"), ca.SX.sym("t"), ca.SX.sym("v")
    f = casadi_current_function(r_x)
    i_sym = f(v_s, *casadi_desoto(m, g_s, t_s))
    fn = ca.Function("i_and_didv", [v_s, g_s, t_s], [i_sym, ca.jacobian(i_sym, v_s)])
    g, t, fr = _grid()
    v = -5.0 + fr * 55.0
    i_ca, d_ca = (np.array(x).ravel() for x in fn.map(g.size)(v, g, t))
    p = m.at(g, t)
    np.testing.assert_allclose(i_ca, current(v, p, r_x), rtol=0, atol=1e-9)
    np.testing.assert_allclose(d_ca, current_derivative(v, p, r_x), rtol=1e-9, atol=1e-12)
    h = 1e-5
    fd = (current(v + h, p, r_x) - current(v - h, p, r_x)) / (2 * h)
    np.testing.assert_allclose(d_ca, fd, rtol=1e-6, atol=1e-8)


def test_casadi_current_on_mx_and_dark():
    m = load_pv_module("jkm275pp60_paper")
    g, t, v = ca.MX.sym("g"), ca.MX.sym("t"), ca.MX.sym("v")
    fn = ca.Function("i_mx", [v, g, t], [casadi_current_function()(v, *casadi_desoto(m, g, t))])
    for vv, gg, tt in [(30.0, 1000.0, 25.0), (10.0, 0.0, 25.0), (45.0, 300.0, -20.0)]:
        assert float(fn(vv, gg, tt)) == pytest.approx(current(vv, m.at(gg, tt)), abs=1e-12)
    assert casadi_current_function().name() == "pv_current"
    assert casadi_current_function().name_in() == ["v", "i_l", "i_o", "r_s", "r_sh", "n_ns_vth"]


def test_casadi_desoto_equals_at():
    m = load_pv_module("jkm275pp60_cec")
    g, t = ca.SX.sym("g"), ca.SX.sym("t")
    fn = ca.Function("p", [g, t], list(casadi_desoto(m, g, t)))
    for gg, tt in [(1000.0, 25.0), (321.0, -33.0), (1500.0, 100.0)]:
        ours = [float(x) for x in fn(gg, tt)]
        assert ours == pytest.approx(list(m.at(gg, tt)), rel=1e-14)


def test_single_diode_residual_on_symbols():
    i, v = ca.SX.sym("i"), ca.SX.sym("v")
    r = single_diode_residual(i, v, 9.0, 1e-10, 0.3, 400.0, 1.6)
    assert isinstance(r, ca.SX)
    assert float(ca.Function("r", [i, v], [r])(9.0, 0.0)) == pytest.approx(
        single_diode_residual(9.0, 0.0, 9.0, 1e-10, 0.3, 400.0, 1.6), rel=1e-15)


# --- bad input ---------------------------------------------------------------------------

@pytest.mark.parametrize("g, t, match", [
    (float("nan"), 25.0, "irradiance"), (-1.0, 25.0, "irradiance"), (1600.0, 25.0, "irradiance"),
    ([100.0, np.nan], 25.0, "irradiance"), (500.0, 300.0, "temperature_C"),
    (500.0, float("nan"), "temperature_C"),
])
def test_at_rejects_bad_conditions(g, t, match):
    with pytest.raises(ParameterError, match=match):
        load_pv_module("jkm275pp60_cec").at(g, t)


@pytest.mark.parametrize("field, value", [("r_s", -0.1), ("r_sh_ref", 0.0), ("i_o_ref", -1e-10),
                                          ("a_ref", 50.0), ("n_s", 0), ("n_s", 60.5), ("adjust", 150.0)])
def test_pvmodule_rejects_bad_parameters(field, value):
    base = load_pv_module("jkm275pp60_cec")
    with pytest.raises(ParameterError, match=field):
        dataclasses.replace(base, **{field: value})


def test_negative_series_resistance_rejected():
    p = load_pv_module("jkm275pp60_cec").at(1000.0, 25.0)
    with pytest.raises(ParameterError, match="r_series_extra"):
        current(10.0, p, -0.1)
    with pytest.raises(ParameterError, match="r_series_extra"):
        casadi_current_function(-0.1)


def test_unknown_module_name():
    with pytest.raises(ModelFileError, match="no_such_module"):
        load_pv_module("no_such_module")


def _write(tmp_path, text, name="m.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_malformed_and_unknown_keys(tmp_path):
    good = find_model_file("pv_modules", "jkm275pp60_cec").read_text()
    assert load_pv_module(_write(tmp_path, good, "copy.toml")).r_s == 0.266513
    with pytest.raises(ModelFileError, match="malformed"):
        load_pv_module(_write(tmp_path, good.replace("[parameters]", "[parameters")))
    with pytest.raises(ModelFileError, match="colour"):
        load_pv_module(_write(tmp_path, good + 'colour = { value = 1, unit = "1" }\n'))
    with pytest.raises(ModelFileError, match="kind"):
        load_pv_module(_write(tmp_path, good.replace('kind = "single_diode"', 'kind = "pvsyst"')))
    with pytest.raises(ModelFileError, match="r_s"):
        load_pv_module(_write(tmp_path, good.replace('unit = "ohm", source = "CEC row Jinko_Solar_Co___Ltd_'
                                                     'JKM275PP_60, R_s', 'unit = "V", source = "x')))
    with pytest.raises(ModelFileError, match="r_s"):
        load_pv_module(_write(tmp_path, good.replace("value = 0.266513", "value = -0.266513")))


def test_datasheet_file_inconsistent_power(tmp_path):
    text = find_model_file("pv_modules", "jkm275pp60_paper").read_text()
    with pytest.raises(ModelFileError, match="p_mp_ref"):
        load_pv_module(_write(tmp_path, text.replace("value = 275.0", "value = 300.0")))


def test_module_is_frozen_and_hashable():
    m = load_pv_module("jkm275pp60_paper")
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.r_s = 1.0
    assert hash(m) == hash(load_pv_module("jkm275pp60_paper"))
    assert isinstance(m.at(1000.0, 25.0), DiodeParams)
