"""Linearisation: CasADi Jacobians vs finite differences and vs a small-step nonlinear simulation."""

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from workbench.model.averaged import averaged_model
from workbench.model.linear import bode_plot, linearise


@pytest.fixture(scope="module")
def nominal(plant):
    return linearise(plant, 1000.0, 250.0)


def _fd_jacobians(plant, op, h=1e-6):
    am = averaged_model(plant)
    T, R = op.temperature_C, op.load_ohm

    def f(x, u):
        return np.array(am.f(x, u[0], u[1], T, R)).ravel()

    def g(x, u):
        return np.array(am.h(x, u[0], u[1], T, R)).ravel()

    x0, u0 = op.x, np.array([op.duty, op.irradiance_W_m2])
    out = []
    for fun in (f, g):
        jx = np.column_stack([(fun(x0 + e, u0) - fun(x0 - e, u0)) / (2 * np.linalg.norm(e))
                              for e in np.eye(6) * h * np.maximum(1.0, np.abs(x0))[:, None]])
        ju = np.column_stack([(fun(x0, u0 + e) - fun(x0, u0 - e)) / (2 * np.linalg.norm(e))
                              for e in np.diag([1e-6, 1e-3])])
        out += [jx, ju]
    return out


@pytest.mark.parametrize("g,v", [(1000.0, 250.0), (400.0, 180.0)])
def test_jacobians_match_finite_differences(plant, g, v):
    lin = linearise(plant, g, v)
    A, B, C, D = _fd_jacobians(plant, lin.op)
    for exact, fd in ((lin.A, A), (lin.B, B), (lin.C, C), (lin.D, D)):
        scale = np.abs(exact).max()
        assert np.abs(exact - fd).max() <= 1e-6 * scale


def test_nominal_plant_structure(nominal):
    """Lightly damped pair near 220 Hz and a right-half-plane zero of a few kHz."""
    cplx = [p for p in nominal.poles if p.imag > 0]
    res = min(cplx, key=lambda p: -p.real / abs(p))
    assert abs(res) / (2 * np.pi) == pytest.approx(220.0, rel=0.1)
    assert -res.real / abs(res) < 0.08
    rhp = [z for z in nominal.zeros() if z.real > 1.0]
    assert len(rhp) == 1 and 1e3 < rhp[0].real / (2 * np.pi) < 1e4
    assert all(p.real < 0 for p in nominal.poles)
    assert nominal.dc_gain() > 0


def test_dc_gain_matches_steady_state_sensitivity(plant, nominal):
    from workbench.model.operating import steady_state_at_duty

    d = nominal.op.duty
    v_hi = steady_state_at_duty(plant, d + 1e-4, 1000.0)[2]
    v_lo = steady_state_at_duty(plant, d - 1e-4, 1000.0)[2]
    assert nominal.dc_gain() == pytest.approx((v_hi - v_lo) / 2e-4, rel=1e-4)


def test_small_step_matches_nonlinear_simulation(plant, nominal):
    """A 0.2 % duty step on the nonlinear averaged ODE follows the linear step response."""
    am = averaged_model(plant)
    op = nominal.op
    dd = 2e-3
    t = np.linspace(0.0, 0.03, 601)
    f = lambda _t, x: np.array(am.f(x, op.duty + dd, op.irradiance_W_m2, op.temperature_C, op.load_ohm)).ravel()  # noqa: E731
    sol = solve_ivp(f, (0.0, t[-1]), op.x, t_eval=t, method="LSODA", rtol=1e-10, atol=1e-10)
    v_nl = np.array([float(am.h(x, op.duty + dd, op.irradiance_W_m2, op.temperature_C, op.load_ohm)[0])
                     for x in sol.y.T]) - op.v_out_V
    resp = control.step_response(nominal.duty_to_vout, t)
    v_lin = dd * np.asarray(resp.outputs).ravel()
    peak = np.abs(v_lin).max()
    assert peak > 1.0  # a visible ring of the 220 Hz pair
    assert np.abs(v_nl - v_lin).max() < 0.03 * peak


def test_disturbance_channel_sign(nominal):
    assert nominal.dc_gain("irradiance", "v_out") > 0  # more sun, higher voltage at fixed duty
    assert nominal.dc_gain("duty", "v_pv") < 0  # more duty draws the PV voltage down


def test_power_limited_linearisation_flags(plant):
    lin = linearise(plant, 500.0, 250.0)
    assert not lin.op.feasible
    assert abs(lin.dc_gain()) < 0.02 * linearise(plant, 500.0, 200.0).dc_gain()


def test_bode_png(tmp_path, nominal):
    path = tmp_path / "bode.png"
    bode_plot([nominal.duty_to_vout], ["nominal"], path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
