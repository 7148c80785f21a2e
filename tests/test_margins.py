"""Sampled-loop margins: closed-form cases, python-control and brute-force cross-checks, bad input."""

import math

import control
import numpy as np
import pytest

from workbench.controllers.pid import PIDGains, designed_pid, pid_feedback_tf
from workbench.core.errors import ParameterError
from workbench.model.linear import Linearisation, linearise
from workbench.tuning.margin_table import envelope_grid, margin_table
from workbench.tuning.margins import MarginSpec, frequency_grid, loop_margins, loop_model, margins, sampled_plant

F_SW = 30e3
T = 1.0 / F_SW


@pytest.fixture(scope="module")
def nominal(plant):
    return linearise(plant, 1000.0, 250.0)


@pytest.fixture(scope="module")
def shipped(plant):
    """The PID of workbench/data/designs/pid_gains.json."""
    return designed_pid(plant)


@pytest.fixture(scope="module")
def corner_grid(plant):
    """A few envelope points spanning the DC gain range (cached for the module)."""
    return envelope_grid(plant, [200.0, 1000.0], [150.0, 300.0], [0.5, 2.0])


def integrator_lin(nominal, b):
    """A hand-made 'plant' v_out' = b d (and v_pv = 0) wrapped as a Linearisation."""
    return Linearisation(nominal.op, np.zeros((1, 1)), np.array([[b, 0.0]]),
                         np.array([[1.0], [0.0], [0.0]]), np.zeros((3, 2)))


@pytest.mark.parametrize("a", [0.2, 0.5, 0.8])
def test_closed_form_integrator_with_delay(nominal, a):
    # L(z) = a / (z (z - 1)): |L| = a / (2 sin(th/2)), arg L = -(pi/2 + 3 th/2)
    b = 1000.0
    k = a / (b * T)
    m = loop_margins(integrator_lin(nominal, b), control.tf([k], [1.0], T), f_sw_hz=F_SW)
    th_c = 2 * math.asin(a / 2)
    assert m.w_gc_rad_s == pytest.approx(th_c / T, rel=1e-7)
    assert m.pm_deg == pytest.approx(math.degrees(math.pi / 2 - 1.5 * th_c), abs=1e-6)
    assert m.w_pc_rad_s == pytest.approx(math.pi / 3 / T, rel=1e-7)
    assert m.gm_db == pytest.approx(-20 * math.log10(a), abs=1e-6)
    assert m.delay_margin_s == pytest.approx(math.radians(m.pm_deg) / m.w_gc_rad_s, rel=1e-9)
    # closed loop z^2 - z + a = 0
    expected = np.roots([1.0, -1.0, a])
    assert np.sort_complex(m.closed_loop_poles) == pytest.approx(np.sort_complex(expected), abs=1e-9)
    assert m.stable
    # Ms by brute force on a very dense grid
    w = np.linspace(1e-3, math.pi / T, 400001)
    z = np.exp(1j * w * T)
    assert m.ms == pytest.approx(np.max(1 / np.abs(1 + a / (z * (z - 1)))), rel=1e-6)


def test_unstable_loop_is_flagged(nominal):
    m = loop_margins(integrator_lin(nominal, 1000.0), control.tf([1.2 / (1000.0 * T)], [1.0], T), f_sw_hz=F_SW)
    assert not m.stable and m.spectral_radius > 1
    assert m.gm_db < 0
    assert "unstable" in " ".join(m.violations(MarginSpec()))


def test_sampled_plant_equals_zoh_times_delay(nominal):
    sp = sampled_plant(nominal, F_SW)
    Pd = control.c2d(nominal.duty_to_vout, T, "zoh")
    w = np.logspace(0, math.log10(math.pi / T), 50)
    z = np.exp(1j * w * T)
    expected = np.array([Pd(zz) for zz in z]).ravel() / z
    assert sp.frequency_response(w)[0] == pytest.approx(expected, rel=1e-7)


def test_fractional_delay_matches_fine_rate_simulation(nominal):
    N = 3
    sp = sampled_plant(nominal, F_SW, periods_per_sample=N, delay_periods=1)
    Pf = control.c2d(nominal.duty_to_vout, T, "zoh")
    u = np.random.default_rng(1).standard_normal(40)
    uf = np.zeros(40 * N)
    for k in range(40):
        uf[k * N + 1:k * N + 1 + N] = u[k]  # held from one period after the sample
    yf = np.asarray(control.forced_response(Pf, np.arange(uf.size) * T, uf).outputs).ravel()
    yc = np.asarray(control.forced_response(sp.ss[0, 0], np.arange(40) * N * T, u).outputs).ravel()
    assert yc == pytest.approx(yf[::N], abs=1e-9 * np.max(np.abs(yf)))


def _python_control_margins(loop):
    """python-control's margins of the same loop on a dense frequency-response sweep."""
    w = np.logspace(-1, math.log10(math.pi / loop.dt) - 1e-9, 4000)
    frd = control.frd(loop.return_ratio_ss, w)
    gm, pm, sm, wpc, wgc, wms = control.stability_margins(frd, returnall=True, method="frd")
    return gm, pm, sm, wpc, wgc


def test_shipped_design_margins_independently(shipped, corner_grid):
    """Margins of the returned design: ours vs python-control vs brute-force Nyquist."""
    spec = MarginSpec()
    for pt in corner_grid:
        loop = loop_model(pt.lin, shipped, f_sw_hz=F_SW)
        m = margins(loop)
        gm, pm, sm, wpc, wgc = _python_control_margins(loop)
        assert min(np.abs(pm)) == pytest.approx(m.pm_deg, abs=0.02)
        assert wgc[np.argmin(np.abs(pm))] == pytest.approx(m.w_gc_rad_s, rel=1e-3)
        k = np.argmin(np.abs(np.log(gm)))
        assert 20 * math.log10(gm[k]) == pytest.approx(m.gm_db, abs=0.02)
        # brute force: the distance of the Nyquist curve to -1 on a dense linear grid
        w = np.linspace(0.5, math.pi / loop.dt, 30001)
        L = loop.return_ratio(w)
        assert 1 / np.min(np.abs(1 + L)) == pytest.approx(m.ms, rel=2e-3)
        assert 1 / np.min(np.abs(1 + L)) <= m.ms * (1 + 1e-9)
        assert 1 / np.min(sm) == pytest.approx(m.ms, rel=1e-3)
        assert m.stable and not m.violations(spec), pt.label


def test_pid_object_and_transfer_function_agree(shipped, nominal):
    c_e, c_pv = shipped.loop_transfer_functions()
    assert c_pv is None
    a = loop_margins(nominal, shipped, f_sw_hz=F_SW)
    b = loop_margins(nominal, c_e, f_sw_hz=F_SW)
    assert a.pm_deg == b.pm_deg and a.ms == b.ms


def test_second_channel_from_v_pv(nominal):
    """L = C_e P_vout - C_pv P_vpv: a v_pv-only controller sees -P_vpv."""
    sp = sampled_plant(nominal, F_SW)
    k = 1e-3
    loop = loop_model(nominal, control.tf([0.0], [1.0], T), control.tf([k], [1.0], T), f_sw_hz=F_SW)
    w = np.array([10.0, 1000.0, 20000.0])
    assert loop.return_ratio(w) == pytest.approx(-k * sp.frequency_response(w)[1], rel=1e-12)
    both = loop_model(nominal, control.tf([2e-4], [1.0], T), control.tf([k], [1.0], T), f_sw_hz=F_SW)
    P = sp.frequency_response(w)
    assert both.return_ratio(w) == pytest.approx(2e-4 * P[0] - k * P[1], rel=1e-12)
    # the return-ratio system matches the frequency response
    Lss = both.return_ratio_ss
    assert np.array([Lss(np.exp(1j * x * T)) for x in w]).ravel() == pytest.approx(both.return_ratio(w), rel=1e-9)


def test_return_ratio_realisation_against_python_control(nominal):
    """The one-system realisation of L (dynamic channels on both signals, with direct terms), its
    scalar path and python-control's own series/parallel evaluation agree."""
    c_e = pid_feedback_tf(PIDGains(kp=2.65e-4, ki=0.0534, kd=1e-7, tf_s=2 * T), T)
    c_pv = control.tf([3e-4, -2e-4], [1.0, -0.6], T)
    loop = loop_model(nominal, c_e, c_pv, f_sw_hz=F_SW)
    w = frequency_grid(T)[::37]
    L = loop.return_ratio(w)
    ref = np.array(control.frd(loop.return_ratio_ss, w).complex).ravel()
    assert L == pytest.approx(ref, rel=1e-9)
    assert np.array([loop.return_ratio_at(x) for x in w]) == pytest.approx(L, rel=1e-12)
    A, B, C, D = loop.realisation
    assert A.shape == (loop.plant.ss.nstates + 2 + 1,) * 2 and B.shape == C.shape == (A.shape[0],)


def test_discrete_response_against_forced_response(nominal):
    """The compiled recursion of the PID's linear step response against python-control's
    forced_response (scipy's dlsim) on the sampled loop, and a first-order case in closed form."""
    from workbench.tuning.lsim import discrete_response

    sp = sampled_plant(nominal, F_SW)
    cl = control.feedback(control.series(pid_feedback_tf(PIDGains(kp=2.65e-4, ki=0.0534), T), sp.ss[0, 0]), 1)
    n = 3000
    u = np.sin(np.arange(n) * 0.01) + 1.0
    ref = np.asarray(control.forced_response(cl, np.arange(n) * T, u).outputs).ravel()
    got = discrete_response(cl, u)
    assert got.shape == (n,) and np.max(np.abs(got - ref)) < 1e-12 * np.max(np.abs(ref)) * n
    a = 0.9  # y[k+1] = a y[k] + (1 - a) u: unit step from rest -> 1 - a^k
    step = discrete_response(control.ss([[a]], [[1.0 - a]], [[1.0]], [[0.0]], T), np.ones(50))
    assert step == pytest.approx(1.0 - a ** np.arange(50), abs=1e-15)
    with pytest.raises(ParameterError, match="u must be finite"):
        discrete_response(cl, np.full(5, np.nan))
    with pytest.raises(ParameterError, match="discrete-time"):
        discrete_response(control.tf([1.0], [1.0, 1.0]), np.ones(3))


def test_margin_table_and_callable_controller(corner_grid):
    c = pid_feedback_tf(PIDGains(kp=2.65e-4, ki=0.0534), T)
    t1 = margin_table(corner_grid, c, f_sw_hz=F_SW)
    t2 = margin_table(corner_grid, lambda pt: (c, None), f_sw_hz=F_SW)
    assert [r.margins.pm_deg for r in t1.rows] == [r.margins.pm_deg for r in t2.rows]
    w = t1.worst()
    assert w["n_points"] == len(corner_grid) and w["all_stable"]
    assert w["worst_ms"] == max(r.margins.ms for r in t1.rows)
    md = t1.to_markdown(MarginSpec())
    assert md.count("\n") == len(corner_grid) + 2
    assert t1.to_dict()["rows"][0]["irradiance_W_m2"] == corner_grid[0].irradiance_W_m2


def test_envelope_grid_bad_input(plant):
    with pytest.raises(ParameterError, match="no feasible operating point"):
        envelope_grid(plant, [200.0], [300.0], [1.0])
    with pytest.raises(ParameterError, match="empty: no v_ref"):
        envelope_grid(plant, [200.0], [], [1.0])
    with pytest.raises(ParameterError, match="the envelope grid is empty"):
        margin_table([], control.tf([1.0], [1.0], T), f_sw_hz=F_SW)


def test_controller_bad_input(nominal):
    with pytest.raises(ParameterError, match="discrete-time with dt"):
        loop_margins(nominal, control.tf([1.0], [1.0, 1.0]), f_sw_hz=F_SW)
    with pytest.raises(ParameterError, match="discrete-time with dt"):
        loop_margins(nominal, control.tf([1.0], [1.0], 2 * T), f_sw_hz=F_SW)
    with pytest.raises(ParameterError, match="LTI"):
        loop_margins(nominal, 0.01, f_sw_hz=F_SW)
    with pytest.raises(ParameterError, match="periods_per_sample"):
        sampled_plant(nominal, F_SW, periods_per_sample=0)
    with pytest.raises(ParameterError, match="omega"):
        loop_margins(nominal, control.tf([1e-4], [1.0], T), f_sw_hz=F_SW, omega=[1.0, 2.0])
    with pytest.raises(ParameterError, match="ms_max"):
        MarginSpec(ms_max=0.9)
    assert frequency_grid(T, 100)[-1] == pytest.approx(math.pi / T)


def test_pole_summary_of_known_poles():
    """Continuous equivalents of hand-placed z-plane poles: a real pole of 20 ms (the slowest), a 0.05-damped
    pair at 220 Hz, a delay at the origin (left out)."""
    import math

    import numpy as np

    from workbench.tuning.margins import Margins

    dt = 1 / 30e3
    wn = 2 * math.pi * 220.0
    s_pair = -0.05 * wn + 1j * wn * math.sqrt(1 - 0.05 ** 2)
    poles = np.exp(np.array([-50.0, s_pair, np.conj(s_pair), -5000.0]) * dt)  # the pair decays at 69 1/s
    poles = np.r_[poles, 0.0]
    nan = math.nan
    m = Margins(nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, True, float(np.max(np.abs(poles))), poles, dt_s=dt)
    p = m.pole_summary()
    assert p["slowest_tau_s"] == pytest.approx(0.02, rel=1e-9)
    assert p["least_damping"] == pytest.approx(0.05, rel=1e-9)
    assert p["least_damping_hz"] == pytest.approx(220.0, rel=1e-9)
    unstable = Margins(nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, False, 1.01, np.array([1.01]), dt_s=dt)
    assert unstable.pole_summary()["slowest_tau_s"] == math.inf
    assert math.isnan(unstable.pole_summary()["least_damping"])
