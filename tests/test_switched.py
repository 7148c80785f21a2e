"""Switched simulator: physics against an independent reference, averages, DCM events, control timing.

The reference integrates each mode with scipy's DOP853 (rtol 1e-10) by calling the CasADi mode
functions of :mod:`workbench.model.topology` directly, with the PV current solved from the single-diode
residual at every right-hand-side evaluation (brentq), the switching instant and diode events
handled by solve_ivp itself.  It shares no code with the simulator beyond the mode functions.
"""

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from workbench.controllers.pi import SimplePI
from workbench.core.errors import ParameterError, SimulationDiverged
from workbench.model.operating import ideal_gain, steady_state_at_duty, steady_state_at_pv_voltage
from workbench.model.pv import single_diode_residual
from workbench.model.topology import mode_functions, off_entry_projection
from workbench.sim import kernel as K
from workbench.sim.affine import affine_modes
from workbench.sim.interface import ConstantDuty, Measurement
from workbench.sim.profiles import Profile
from workbench.sim.switched import MODE_NAMES, period_map, periodic_steady_state, simulate

ON, OFF, D1B, DOB, BB = range(5)


# ---------------------------------------------------------------------------------------------
# independent reference
# ---------------------------------------------------------------------------------------------

def _reference(plant, x0, duty, G, n_periods, R=None, T_C=25.0, rtol=1e-10):
    """Periods of the switched circuit by solve_ivp on the CasADi mode functions.

    Returns the state at each period boundary and the list of diode events (t, mode, guard).
    """
    conv = plant.converter
    R = plant.load.R_load if R is None else R
    fs = mode_functions(conv)
    prm = plant.pv.at(G, T_C)
    T = conv.t_sw

    def ipv(x, f):
        return brentq(lambda i: single_diode_residual(i, float(f(x, i, R)[1]), *prm), -100.0, 100.0,
                      xtol=1e-14, rtol=1e-15)

    def outputs(x, name):
        f = fs[name]
        return [float(v) for v in f(x, ipv(x, f), R)[1:]]  # v_pv, v_out, i_d1, i_do, drv_d1, drv_do

    def rhs(name):
        f = fs[name]
        return lambda t, x: np.array(f(x, ipv(x, f), R)[0]).ravel()

    def off_name(d1, do):
        return {(1, 1): "off", (0, 1): "off_d1_blocked", (1, 0): "off_do_blocked",
                (0, 0): "off_both_blocked"}[(d1, do)]

    x = np.array(x0, dtype=float)
    states, events = [x.copy()], []
    for k in range(n_periods):
        t_k = k * T
        if duty > 0:
            x = solve_ivp(rhs("on"), (t_k, t_k + duty * T), x, method="DOP853", rtol=rtol,
                          atol=1e-12).y[:, -1]
        x = off_entry_projection(x, conv)
        o = outputs(x, "off")
        d1, do = int(o[2] > 0), int(o[3] > 0)
        if not d1:
            x[1] = 0.0
        if not do:
            x[3] = x[4] = 0.0
        for _ in range(2):
            o = outputs(x, off_name(d1, do))
            if not d1 and o[4] > 0:
                d1 = 1
            elif not do and o[5] > 0:
                do = 1
            else:
                break
        t = t_k + duty * T
        while t < t_k + T - 1e-15:
            name = off_name(d1, do)
            f = fs[name]

            def guard(idx, direction, f=f):
                def g(tt, xx):
                    return float(f(xx, ipv(xx, f), R)[idx])
                g.terminal, g.direction = True, direction
                return g

            evs = [guard(3, -1) if d1 else guard(5, 1), guard(4, -1) if do else guard(6, 1)]
            sol = solve_ivp(rhs(name), (t, t_k + T), x, method="DOP853", rtol=rtol, atol=1e-12,
                            events=evs)
            x, t = sol.y[:, -1].copy(), sol.t[-1]
            if sol.status == 1:
                i = 0 if sol.t_events[0].size else 1
                events.append((t, name, i))
                if i == 0:
                    if d1:
                        x[1] = 0.0
                    d1 = 1 - d1
                else:
                    if do:
                        x[3] = x[4] = 0.0
                    do = 1 - do
        states.append(x.copy())
    return np.array(states), events


def _rel_err(a, b):
    scale = np.maximum(np.max(np.abs(b), axis=0), 1e-9)
    return np.max(np.abs(a - b) / scale)


def _ours(plant, x0, duty, G, n, R=None, N=20):
    xs = [np.asarray(x0, float)]
    for _ in range(n):
        xs.append(period_map(plant, duty, G, xs[-1], R_load=R, samples_per_period=N))
    return np.array(xs)


# ---------------------------------------------------------------------------------------------
# (a) physics against the reference
# ---------------------------------------------------------------------------------------------

def test_ccm_periods_match_reference(plant):
    x0 = steady_state_at_duty(plant, 0.53, 1000.0)[0]
    ref, events = _reference(plant, x0, 0.53, 1000.0, 3)
    assert not events  # CCM
    errs = {N: _rel_err(_ours(plant, x0, 0.53, 1000.0, 3, N=N), ref) for N in (5, 20)}
    assert errs[20] < 1e-6
    assert errs[20] < errs[5] / 8  # second order in the sub-step (PV current linear per sub-step)


def test_mismatched_inductors_match_reference(plant):
    """L3 != L2: the ON -> OFF transition forces i_L2 = i_L3 (flux-conserving projection)."""
    p = plant.with_converter(L3=2e-3, r_L3=0.08)
    x0 = steady_state_at_duty(plant, 0.53, 1000.0)[0]  # (the CCM averaged model ignores the jump)
    x0[4] *= 1.1  # unequal currents at the first edge
    ref, _ = _reference(p, x0, 0.53, 1000.0, 2)
    ours = _ours(p, x0, 0.53, 1000.0, 2)
    assert _rel_err(ours, ref) < 1e-6
    # at the end of a period (OFF) L2 and L3 are in series: one current, to rounding
    for k in (1, 2):
        assert ours[k, 3] == pytest.approx(ours[k, 4], rel=1e-9)
    # but not the current of matched inductors: ON charged L2 and L3 at different rates
    matched = _ours(plant, x0, 0.53, 1000.0, 2)
    assert abs(ours[1, 3] - matched[1, 3]) > 2e-3 * abs(matched[1, 3])  # about 1 % apart


@pytest.mark.parametrize("duty", [0.1, 0.53])
def test_startup_periods_match_reference(plant, duty):
    # from discharged capacitors: D1 and Do start blocked and turn on/off inside the periods
    x0 = np.zeros(6)
    ref, events = _reference(plant, x0, duty, 1000.0, 4)
    kinds = {(name, i) for _t, name, i in events}
    assert ("off", 1) in kinds  # Do turn-off
    if duty == 0.1:  # D1 turns off, and on again when the PV voltage exceeds v_C1 + V_F
        assert ("off_do_blocked", 0) in kinds and ("off_both_blocked", 0) in kinds
    assert _rel_err(_ours(plant, x0, duty, 1000.0, 4), ref) < 1e-6


def test_dcm_periods_match_reference(plant):
    G, d, R = 200.0, 0.2, 20000.0
    x0 = periodic_steady_state(plant, d, G, R_load=R)
    ref, events = _reference(plant, x0, d, G, 3, R=R)
    kinds = {(name, i) for _t, name, i in events}
    assert ("off", 0) in kinds or ("off_do_blocked", 0) in kinds  # D1 stops
    assert ("off", 1) in kinds  # Do stops
    assert _rel_err(_ours(plant, x0, d, G, 3, R=R), ref) < 1e-6


def test_affine_matrices_reproduce_mode_functions(plant):
    """The Jacobian extraction against direct evaluation of the mode functions at random points."""
    conv, R = plant.converter, 445.0
    fs = mode_functions(conv)
    am = affine_modes(conv, R)
    rng = np.random.default_rng(1)
    for name, m in am.items():
        for _ in range(3):
            x, u = rng.normal(size=6) * [30, 3, 80, 1, 1, 250], rng.normal() * 5
            out = fs[name](x, u, R)
            np.testing.assert_allclose(m.A @ x + m.b * u + m.c, np.array(out[0]).ravel(), rtol=1e-12, atol=1e-9)
            y = np.array([float(v) for v in out[1:]])
            np.testing.assert_allclose(m.C @ x + m.D * u + m.E, y, rtol=1e-12, atol=1e-9)


def test_taylor_propagator_matches_expm(plant):
    """Kernel propagator (with subdivision and a defective matrix) against scipy expm."""
    am = affine_modes(plant.converter, 445.0)
    rng = np.random.default_rng(2)
    T = plant.converter.t_sw
    for name in ("on", "off_both_blocked"):  # the latter is defective (nilpotent part)
        aff = np.zeros((1, 5, K.N_AFFINE))
        m = am[name]
        aff[0, :, K.O_A:K.O_A + 36] = m.A.ravel()
        rec = K.prepare_sets(aff, T / 20)[0, 0]
        for s in (T / 20, 3 * T, 20 * T):  # 20 T needs subdivision (||A|| s ~ 5)
            x0, r0, r1 = rng.normal(size=6), rng.normal(size=6) * 1e3, rng.normal(size=6) * 1e7
            M = np.zeros((14, 14))  # [x, 1, tau, int x]
            M[:6, :6], M[:6, 6], M[:6, 7], M[7, 6], M[8:, :6] = m.A, r0, r1, 1.0, np.eye(6)
            z = scipy.linalg.expm(M * s) @ np.concatenate([x0, [1.0, 0.0], np.zeros(6)])
            xo, io, work = np.zeros(6), np.zeros(6), np.zeros((6, 6))
            K.taylor(rec, x0, r0, r1, s, xo, io, work, K.TAYLOR_TOL)
            np.testing.assert_allclose(xo, z[:6], rtol=1e-12, atol=1e-12 * np.max(np.abs(z[:6])))
            np.testing.assert_allclose(io, z[8:], rtol=1e-12, atol=1e-12 * np.max(np.abs(z[8:])))


def test_kernel_pv_newton_matches_pv_module(plant):
    """The kernel's Newton on the single-diode residual against workbench.model.pv.current (Lambert W)."""
    from workbench.model.pv import current

    r_x = plant.converter.esr_Cin
    for G in (0.0, 50.0, 1000.0, 1500.0):
        prm = plant.pv.at(G, 25.0)
        g_sh = 0.0 if math.isinf(prm.r_sh) else 1.0 / prm.r_sh
        for v in (-2.0, 0.0, 20.0, 35.0, 38.0, 42.0):
            i_ref = current(v, prm, r_series_extra=r_x)
            for guess in (0.0, prm.i_l, 50.0):
                i = K.pv_solve(v, prm.r_s + r_x, prm.i_l, prm.i_o, g_sh, prm.n_ns_vth, guess)
                assert abs(i - i_ref) <= 1e-11 * max(1.0, abs(i_ref))


# ---------------------------------------------------------------------------------------------
# (b) ideal converter against the averaged model and the ideal gain; (e) periodic steady state
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("v_pv, R", [(15.0, 60.0), (None, 445.0)])
def test_ideal_converter_matches_averaged_model(ideal_plant, v_pv, R):
    """Lossless converter: switched period averages against the averaged model and (1+D)/(1-D)^2.

    ``v_pv = 15 V`` puts the module on its current-source side (left of the maximum power point),
    ``None`` is the nominal duty 0.53 on the voltage side.
    """
    G, T = 1000.0, ideal_plant.converter.t_sw
    if v_pv is None:
        duty = 0.53
        x_avg, _v_pv, v_out_avg = steady_state_at_duty(ideal_plant, duty, G, R_load=R)
    else:
        x_avg, duty, v_out_avg, _i = steady_state_at_pv_voltage(ideal_plant, v_pv, G, R_load=R)
    # 9000 periods from the averaged state: the small start-up ring (the period-start state is not
    # the average) decays and the period averages settle on the averaged steady state
    res = simulate(ideal_plant, ConstantDuty(duty), t_end=0.3, irradiance=G, load=R, x0=x_avg,
                   record_raw=False)
    assert np.max(np.abs(res.period.v_out_V[-1000:] / v_out_avg - 1.0)) < 2e-3
    xp = periodic_steady_state(ideal_plant, duty, G, R_load=R, x_guess=x_avg)
    pss = simulate(ideal_plant, ConstantDuty(duty), t_end=T, irradiance=G, load=R, x0=xp,
                   samples_per_period=100)
    p = pss.period
    assert abs(p.v_out_V[0] / v_out_avg - 1.0) < 5e-4  # measured 5e-5 (ripple effects)
    assert abs(p.v_out_V[0] / (ideal_gain(duty) * p.v_pv_V[0]) - 1.0) < 2e-3
    # lossless: PV power equals load power (trapezoid on 100 samples per period)
    p_pv = np.trapezoid(pss.v_pv_V * pss.i_pv_A, pss.t_s) / T
    p_out = np.trapezoid(pss.v_out_V ** 2, pss.t_s) / T / R
    assert abs(p_out / p_pv - 1.0) < 1e-4
    # exact period averages against the trapezoid on the raw samples
    np.testing.assert_allclose(p.x[0], np.trapezoid(pss.x, pss.t_s, axis=0) / T, rtol=1e-5, atol=1e-6)


def test_periodic_steady_state_is_periodic(plant):
    d, G = 0.53, 1000.0
    x = periodic_steady_state(plant, d, G)
    x1 = period_map(plant, d, G, x)
    scale = np.maximum(np.abs(x), 1e-3 * np.max(np.abs(x)))
    assert np.all(np.abs(x1 - x) <= 1e-9 * scale)
    T = plant.converter.t_sw
    res = simulate(plant, ConstantDuty(d), t_end=T, irradiance=G, x0=x)
    p = res.period
    np.testing.assert_allclose(res.x_end, x, rtol=1e-9, atol=1e-9)
    # charge balance of Cin from the exact averages: mean(i_pv - i_L1) = Cin (v(T) - v(0)) / T ~ 0
    dq = plant.converter.Cin * (res.x_end[0] - x[0]) / T
    assert abs(p.i_pv_A[0] - p.x[0, 1] - dq) < 1e-10 * p.x[0, 1]
    assert abs(p.i_pv_A[0] / p.x[0, 1] - 1.0) < 1e-6
    # the averaged model is close but not equal (ripple, ESR and diode drops make the difference)
    v_avg = steady_state_at_duty(plant, d, G)[2]
    assert abs(p.v_out_V[0] / v_avg - 1.0) < 2e-3


# ---------------------------------------------------------------------------------------------
# (c) discontinuous conduction and its events
# ---------------------------------------------------------------------------------------------

def test_dcm_zero_current_intervals_and_event_location(plant):
    G, d, R = 200.0, 0.2, 20000.0
    conv = plant.converter
    x0 = periodic_steady_state(plant, d, G, R_load=R)
    res = simulate(plant, ConstantDuty(d), t_end=5 * conv.t_sw, irradiance=G, load=R, x0=x0)
    i1, i2 = res.state("i_L1"), res.state("i_L2")
    blocked_d1 = np.isin(res.mode, [D1B, BB])
    assert blocked_d1.sum() >= 5 and np.all(i1[blocked_d1] == 0.0)
    assert np.all(i2 >= 0.0) and np.all(res.state("i_L3") >= 0.0)
    assert np.any(np.isin(res.mode, [DOB, BB]))
    # D1 turn-off events: a raw sample where the mode changes from D1-conducting to D1-blocked
    fs = mode_functions(conv)
    prm = plant.pv.at(G, 25.0)
    ev = [k for k in range(1, res.t_s.size) if res.mode[k] in (D1B, BB) and res.mode[k - 1] in (OFF, DOB)]
    assert len(ev) >= 3
    for k in ev[:3]:
        assert i1[k] == 0.0 and i1[k - 1] > 0.0
        # independent location: integrate the previous sample's mode from the previous sample
        name = MODE_NAMES[res.mode[k - 1]]
        f = fs[name]

        def ipv(x, f=f):
            return brentq(lambda i: single_diode_residual(i, float(f(x, i, R)[1]), *prm), -100, 100, xtol=1e-14)

        def rhs(t, x, f=f):
            return np.array(f(x, ipv(x), R)[0]).ravel()

        def g(t, x):
            return x[1]
        g.terminal, g.direction = True, -1
        sol = solve_ivp(rhs, (res.t_s[k - 1], res.t_s[k - 1] + conv.t_sw), res.x[k - 1], method="DOP853",
                        rtol=1e-12, atol=1e-14, events=g)
        assert sol.t_events[0].size == 1
        assert abs(sol.t_events[0][0] - res.t_s[k]) < 1e-9


def test_startup_from_discharged_reaches_averaged_steady_state(plant):
    d, G = 0.53, 1000.0
    T = plant.converter.t_sw
    early = simulate(plant, ConstantDuty(d), t_end=0.005, irradiance=G)
    assert set(np.unique(early.mode)) >= {ON, OFF, DOB}  # passes through DCM (Do blocked)
    assert np.all(early.state("i_L2") >= 0.0) and np.all(early.state("i_L1") >= 0.0)
    res = simulate(plant, ConstantDuty(d), t_end=0.3, irradiance=G, thin_raw_before=0.29)
    np.testing.assert_allclose(res.period.v_out_V[:150], early.period.v_out_V, rtol=1e-13)
    v_avg = steady_state_at_duty(plant, d, G)[2]
    assert abs(res.period.v_out_V[-1] / v_avg - 1.0) < 2e-3
    assert np.all(np.diff(res.t_s) >= 0.0)
    # thinned: one raw sample per period before 0.29 s, all samples after it
    n_thin = int(np.ceil(0.29 / T - 1e-9))
    assert np.sum(res.t_s < (n_thin - 0.5) * T) == n_thin
    assert np.sum(res.t_s > (n_thin - 0.5) * T) >= 20 * (res.period.t_s.size - n_thin)


# ---------------------------------------------------------------------------------------------
# time-varying inputs
# ---------------------------------------------------------------------------------------------

def test_load_and_irradiance_steps_equal_chained_runs(plant):
    T = plant.converter.t_sw
    t1, t2 = 60 * T, 150 * T
    x0 = periodic_steady_state(plant, 0.53, 1000.0)
    full = simulate(plant, ConstantDuty(0.53), t_end=t2, x0=x0,
                    irradiance=Profile.steps(1000.0, [(t1, 600.0)]), load=Profile.steps(445.0, [(t1, 300.0)]))
    a = simulate(plant, ConstantDuty(0.53), t_end=t1, x0=x0, irradiance=1000.0, load=445.0)
    b = simulate(plant, ConstantDuty(0.53), t_end=t2, t0=t1, x0=a.x_end, irradiance=600.0, load=300.0)
    np.testing.assert_allclose(full.x_end, b.x_end, rtol=1e-12, atol=1e-12)
    k = full.period.t_s.size - b.period.t_s.size
    np.testing.assert_allclose(full.period.v_out_V[k:], b.period.v_out_V, rtol=1e-12)
    assert full.period.load_ohm[k - 1] == 445.0 and full.period.load_ohm[k] == 300.0


def test_profile_semantics():
    p = Profile([0.0, 1.0, 1.0, 2.0], [0.0, 10.0, 20.0, 40.0])
    np.testing.assert_allclose(p.at([-1.0, 0.5, 1.0 - 1e-12, 1.0, 1.5, 3.0]), [0, 5, 10, 20, 30, 40], atol=1e-9)
    assert Profile.constant(3.0).at(7.0) == 3.0
    s = Profile.steps(1.0, [(0.1, 2.0), (0.2, 3.0)])
    assert (s.at(0.0999), s.at(0.1), s.at(0.25)) == (1.0, 2.0, 3.0)
    with pytest.raises(ParameterError, match=r"times\[2\]"):
        Profile([0.0, 0.2, 0.1], [1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match=r"times\[0\].*negative"):
        Profile([-0.1, 0.2], [1.0, 2.0])
    with pytest.raises(ParameterError, match="values"):
        Profile([0.0, 0.2], [1.0, math.nan])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 10.0), st.floats(-1e3, 1e3)), min_size=1, max_size=6),
       st.lists(st.floats(-1.0, 12.0), min_size=1, max_size=20))
def test_profile_interpolates_within_bounds(points, ts):
    points = sorted(points, key=lambda p: p[0])
    prof = Profile([p[0] for p in points], [p[1] for p in points])
    v = prof.at(np.array(ts))
    lo, hi = min(p[1] for p in points), max(p[1] for p in points)
    assert np.all(v >= lo - 1e-9) and np.all(v <= hi + 1e-9)
    for t_i, _ in points:  # right-continuous: at a breakpoint time, the last value with that time
        last = [p[1] for p in points if p[0] == t_i][-1]
        assert prof.at(t_i) == pytest.approx(last, abs=1e-9)


# ---------------------------------------------------------------------------------------------
# (f) closed loop: sampling, delay, saturation
# ---------------------------------------------------------------------------------------------

class _Script:
    """Returns a scripted duty sequence and records what it saw."""

    def __init__(self, duties):
        self.duties, self.seen, self.reset_args = list(duties), [], None

    def reset(self, measurement, duty0):
        self.reset_args = (measurement, duty0)

    def step(self, measurement):
        self.seen.append(measurement)
        return self.duties[len(self.seen) - 1]


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_closed_loop_delay_and_saturation(plant, delay):
    conv = plant.converter
    seq = [0.3, 0.5, 0.95, -0.2, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65]
    c = _Script(seq)
    res = simulate(plant, c, t_end=10 * conv.t_sw, irradiance=800.0, v_ref=200.0, duty0=0.1,
                   delay_periods=delay)
    sat = np.clip(seq, conv.d_min, conv.d_max)
    expect = np.concatenate([[0.1] * delay, sat])[:10]
    np.testing.assert_allclose(res.period.duty, expect)
    assert len(c.seen) == 10 and c.reset_args[1] == 0.1
    for k, m in enumerate(c.seen):
        assert isinstance(m, Measurement)
        assert m.t_s == pytest.approx(k * conv.t_sw, abs=1e-15)
        assert m.v_ref_V == 200.0 and m.irradiance_W_m2 == 800.0
        assert m.duty_applied == (0.1 if k == 0 else expect[k - 1])
        assert m.v_out_V == res.period.v_out_start_V[k] and m.i_L1_A == res.period.x_start[k, 1]


def test_closed_loop_every_n_and_average_sample(plant):
    conv = plant.converter
    c = _Script([0.2, 0.4, 0.6, 0.7])
    res = simulate(plant, c, t_end=12 * conv.t_sw, irradiance=1000.0, v_ref=100.0, duty0=0.0,
                   control_every=3, delay_periods=1, sample="average", x0="pss")
    np.testing.assert_allclose(res.period.duty, [0.0] * 1 + [0.2] * 3 + [0.4] * 3 + [0.6] * 3 + [0.7] * 2)
    assert [round(m.t_s / conv.t_sw) for m in c.seen] == [0, 3, 6, 9]
    assert c.seen[1].v_out_V == res.period.v_out_V[2]  # average over the period before the sample


def test_constant_duty_open_loop_equals_closed_loop_path(plant):
    """The compiled open loop and the Python-driven loop give identical results."""

    class Same:
        def reset(self, m, d0):
            pass

        def step(self, m):
            return 0.53

    T = plant.converter.t_sw
    a = simulate(plant, ConstantDuty(0.53), t_end=40 * T, irradiance=1000.0)
    b = simulate(plant, Same(), t_end=40 * T, irradiance=1000.0, duty0=0.53)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.period.v_out_V, b.period.v_out_V)


def test_simple_pi_regulates(plant):
    conv = plant.converter
    pi = SimplePI(1e-4, 0.05, d_min=conv.d_min, d_max=conv.d_max, duty0=0.5)
    res = simulate(plant, pi, t_end=0.15, irradiance=1000.0, v_ref=250.0, x0="pss", record_raw=False)
    assert abs(res.period.v_out_V[-1] - 250.0) < 2.0


def test_controller_nan_stops_run(plant):
    class Bad:
        def reset(self, m, d0):
            pass

        def step(self, m):
            return math.nan if m.t_s > 2e-4 else 0.5

    with pytest.raises(SimulationDiverged, match=r"t = 0\.00023.*v_Cin"):
        simulate(plant, Bad(), t_end=1e-3, irradiance=1000.0)


# ---------------------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------------------

def test_to_csv_columns_and_values(plant, tmp_path):
    res = simulate(plant, ConstantDuty(0.5), t_end=3 * plant.converter.t_sw, irradiance=900.0, v_ref=240.0)
    head = ["t_s", "v_out_V", "v_pv_V", "i_L1_A", "i_L2_A", "i_L3_A", "v_C1_V", "duty", "v_Cin_V",
            "v_Co_V", "i_pv_A", "v_ref_V", "irradiance_W_m2"]
    for kind, n in (("raw", res.t_s.size), ("period", 3)):
        path = res.to_csv(tmp_path / f"{kind}.csv", kind=kind)
        lines = path.read_text().splitlines()
        assert lines[0].split(",")[:13] == head
        data = np.loadtxt(path, delimiter=",", skiprows=1)
        assert data.shape[0] == n
    raw = np.loadtxt(tmp_path / "raw.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(raw[:, 3], res.state("i_L1"), rtol=1e-11, atol=1e-12)
    assert res.t_s.size >= 3 * 20 + 1
    assert not list(tmp_path.glob(".*.tmp*"))
    with pytest.raises(ParameterError, match="kind"):
        res.to_csv(tmp_path / "x.csv", kind="bogus")


# ---------------------------------------------------------------------------------------------
# (g) bad input
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, match", [
    (dict(t_end=0.0), "t_end"),
    (dict(t_end=-1.0), "t_end"),
    (dict(t_end=1e-3, t0=-1e-3), "t0"),
    (dict(t_end=1e-3, irradiance=2000.0), "irradiance"),
    (dict(t_end=1e-3, load=-5.0), "load"),
    (dict(t_end=1e-3, v_ref=0.0), "v_ref"),
    (dict(t_end=1e-3, samples_per_period=0), "samples_per_period"),
    (dict(t_end=1e-3, control_every=0), "control_every"),
    (dict(t_end=1e-3, delay_periods=-1), "delay_periods"),
    (dict(t_end=1e-3, sample="mean"), "sample"),
    (dict(t_end=1e-3, x0=np.zeros(5)), "x0"),
    (dict(t_end=1e-3, x0=[0, 0, math.nan, 0, 0, 0]), r"x0\[2\].*v_C1"),
    (dict(t_end=1e-3, x0="steady"), "x0"),
    (dict(t_end=1e-3, duty0=1.0), "duty0"),
    (dict(t_end=1e-3, temperature_C=150.0), "temperature_C"),
])
def test_bad_input_raises(plant, kwargs, match):
    kw = dict(irradiance=1000.0)
    kw.update(kwargs)
    with pytest.raises(ParameterError, match=match):
        simulate(plant, ConstantDuty(0.5), **kw)


def test_bad_duty_and_controller(plant):
    with pytest.raises(ParameterError, match="duty"):
        ConstantDuty(1.0)
    with pytest.raises(ParameterError, match="duty"):
        ConstantDuty(-0.1)
    with pytest.raises(ParameterError, match="controller"):
        simulate(plant, object(), t_end=1e-3, irradiance=1000.0)
    with pytest.raises(ParameterError, match="duty"):
        periodic_steady_state(plant, 1.2, 1000.0)


def test_runaway_state_raises_naming_state(plant):
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2e7])
    with pytest.raises(SimulationDiverged, match=r"t = .* v_Co"):
        simulate(plant, ConstantDuty(0.5), t_end=1e-3, irradiance=1000.0, x0=x0)
