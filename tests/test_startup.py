"""The start-up charge mode: feedforward algebra, the trim, the hand-over, its equilibria and
margins against the averaged closed loop, and its place in the ANN controller."""

import math

import numpy as np
import pytest

from workbench.ann.controller import improved_ann
from workbench.controllers.startup import ChargeLoop, StartupCharge
from workbench.core.errors import ParameterError
from workbench.dataset.ocp import precharged_state
from workbench.model.operating import ideal_duty, ideal_gain
from workbench.model.plant import load_plant
from workbench.sim.averaged_loop import simulate_averaged
from workbench.sim.interface import Measurement
from workbench.tuning.charge import charge_equilibrium, charge_margin_table

V_SET = 31.81
T_SW = 1.0 / 30e3


@pytest.fixture(scope="module")
def plant():
    return load_plant("default")


class _ChargeOnly:
    """The mode alone as a controller (reference out of reach: it never hands over)."""

    initial_duty = 0.0

    def __init__(self, spec, plant):
        self.loop = ChargeLoop(spec, plant.converter.d_min, plant.converter.d_max)

    def reset(self, m, duty0):
        self.loop.reset(m.t_s)

    def step(self, m):
        return self.loop.step(m.t_s, m.v_ref_V, m.v_out_V, m.v_pv_V)


def _m(t, v_ref, v_out, v_pv):
    return Measurement(t_s=t, v_ref_V=v_ref, v_out_V=v_out, v_pv_V=v_pv, i_L1_A=0.0, i_L2_A=0.0, i_L3_A=0.0,
                       v_C1_V=0.0, v_Cin_V=v_pv, v_Co_V=v_out, irradiance_W_m2=1000.0, duty_applied=0.0, i_pv_A=0.0)


@pytest.mark.parametrize("v_out", [40.0, 100.0, 250.0, 390.0])
def test_feedforward_inverts_the_ideal_gain(v_out):
    st = StartupCharge(V_SET, 0.5)
    d = st.feedforward(v_out)
    assert ideal_gain(d) * V_SET == pytest.approx(v_out, rel=1e-12)
    assert ideal_duty(ideal_gain(0.6)) == pytest.approx(0.6, abs=1e-12)


def test_feedforward_below_the_set_point_is_zero():
    st = StartupCharge(V_SET, 0.5)
    assert st.feedforward(0.0) == 0.0 and st.feedforward(V_SET * 0.9) == 0.0
    assert st.feedforward_slope(10.0) == 0.0


@pytest.mark.parametrize("v_out", [60.0, 180.0, 300.0])
def test_feedforward_slope_matches_finite_differences(v_out):
    st = StartupCharge(V_SET, 0.5)
    h = 1e-4
    fd = (st.feedforward(v_out + h) - st.feedforward(v_out - h)) / (2 * h)
    assert st.feedforward_slope(v_out) == pytest.approx(fd, rel=1e-6)


def test_trim_integrates_the_pv_error_and_is_clipped():
    st = StartupCharge(V_SET, ki=2.0, handover_V=10.0, z_max=0.05)
    loop = ChargeLoop(st, 0.0, 0.8)
    loop.reset(0.0)
    dt = 1e-4
    for k in range(1, 101):  # 10 ms with v_pv 1 V above the set point
        d = loop.step(k * dt, 250.0, 150.0, V_SET + 1.0)
    assert loop.trim == pytest.approx(2.0 * 1.0 * 100 * dt, rel=1e-12)  # hand-checked: ki e t = 0.02
    assert d == pytest.approx(st.feedforward(150.0) + 0.02, rel=1e-12)
    for k in range(101, 2001):
        loop.step(k * dt, 250.0, 150.0, V_SET + 1.0)
    assert loop.trim == pytest.approx(0.05)  # authority


def test_trim_holds_when_the_duty_saturates():
    st = StartupCharge(V_SET, ki=5.0, z_max=0.5)
    loop = ChargeLoop(st, 0.0, 0.8)
    loop.reset(0.0)
    v_out = V_SET * ideal_gain(0.79)  # feedforward 0.79: the trim pushes into d_max
    for k in range(1, 400):
        d = loop.step(k * 1e-4, 5000.0, v_out, V_SET + 2.0)
    assert d == 0.8
    assert loop.trim <= 0.8 - 0.79 + 5.0 * 2.0 * 1e-4 + 1e-12  # stopped where the limit was hit


def test_hand_over_is_latched_until_reset():
    loop = ChargeLoop(StartupCharge(V_SET, 0.5, handover_V=10.0), 0.0, 0.8)
    loop.reset(0.0)
    assert loop.step(1e-4, 250.0, 200.0, 32.0) is not None
    assert loop.step(2e-4, 250.0, 240.0, 32.0) is None  # 10 V below the reference
    assert not loop.active
    assert loop.step(3e-4, 250.0, 100.0, 32.0) is None  # stays handed over
    loop.reset(1.0)
    assert loop.active and loop.step(1.0001, 250.0, 100.0, 32.0) is not None


def test_bad_settings_name_the_parameter():
    with pytest.raises(ParameterError, match="v_pv_set_V"):
        StartupCharge(-1.0, 0.5)
    with pytest.raises(ParameterError, match="ki"):
        StartupCharge(V_SET, math.nan)
    with pytest.raises(ParameterError, match="z_max"):
        StartupCharge(V_SET, 0.5, z_max=2.0)
    with pytest.raises(ParameterError, match="unknown fields"):
        StartupCharge.coerce({"v_pv_set_V": 31.0, "ki": 0.5, "kp": 1.0})
    assert StartupCharge.coerce(StartupCharge(V_SET, 0.5).to_dict()) == StartupCharge(V_SET, 0.5)


@pytest.mark.parametrize("G, factor", [(1000.0, 0.5), (600.0, 1.0)])
def test_equilibrium_is_where_the_averaged_loop_settles(plant, G, factor):
    """Reference out of reach from the precharged state: the loop settles at the PV set point and
    at the output voltage of charge_equilibrium (two independent computations)."""
    st = StartupCharge(V_SET, 0.5)
    R = plant.load.R_load * factor
    op = charge_equilibrium(plant, st, G, R)
    assert op is not None and op.v_pv_V == V_SET and op.reason == "power_limit"
    r = simulate_averaged(plant, _ChargeOnly(st, plant), t_end=0.6, irradiance=G, v_ref=1000.0, load=R,
                          x0=precharged_state(plant, G, R_load=R), duty0=0.0)
    tail = r.t_s > 0.55
    assert abs(r.v_pv_V[tail].mean() - V_SET) < 0.01
    assert r.v_out_V[tail].mean() == pytest.approx(op.v_out_V, rel=2e-3)


def test_margin_table_predicts_the_limit_cycle(plant):
    """ki = 2 is unstable at 200 W/m2 by the table; the averaged loop oscillates there, and
    ki = 0.5 (stable by the table) does not."""
    for ki, stable in ((0.5, True), (2.0, False)):
        table, _ = charge_margin_table(plant, StartupCharge(V_SET, ki), irradiances=[200.0], load_factors=[1.0])
        assert table.rows[0].margins.stable is stable
        r = simulate_averaged(plant, _ChargeOnly(StartupCharge(V_SET, ki), plant), t_end=0.5, irradiance=200.0,
                              v_ref=1000.0, x0=precharged_state(plant, 200.0), duty0=0.0)
        pp = np.ptp(r.v_pv_V[r.t_s > 0.45])
        assert (pp < 0.1) if stable else (pp > 1.0)


def test_ann_controller_charges_at_maximum_power(plant):
    """From the precharged state at 700 W/m2 to 250 V on the averaged plant: while the mode is in
    control the module gives at least 97 % of its maximum power, and the output enters the 2 %
    band within 100 ms (the optimal start-up of the near-time-optimal OCP takes 79.5 ms)."""
    from workbench.model.pv import characteristic, current

    p_mp = characteristic(plant.pv, 700.0, plant.load.temperature_C).p_mp_W
    c = improved_ann(plant)
    charging = []
    orig = c.step

    def step(m):
        u = orig(m)
        charging.append(c.charging)
        return u

    c.step = step
    r = simulate_averaged(plant, c, t_end=0.2, irradiance=700.0, v_ref=250.0, x0=precharged_state(plant, 700.0),
                          duty0=0.0)
    n = min(len(charging), r.t_s.size)
    on = np.zeros(r.t_s.size, bool)
    on[:n] = charging[:n]
    on &= r.t_s > 0.005  # after the first milliseconds (the inductor current builds up)
    assert on.sum() > 1000  # tens of milliseconds of charging
    p_pv = r.v_pv_V * np.asarray(current(r.v_pv_V, plant.pv.at(700.0, plant.load.temperature_C)))
    assert p_pv[on].mean() > 0.97 * p_mp
    outside = np.flatnonzero(np.abs(r.v_out_V - 250.0) > 5.0)
    assert r.t_s[outside[-1] + 1] < 0.1
    assert not c.charging and c.settings()["startup"]["v_pv_set_V"] == V_SET


def test_cap_trim_runs_only_while_binding():
    st = StartupCharge(V_SET, ki=2.0, cap=True)
    loop = ChargeLoop(st, 0.0, 0.8)
    loop.reset(0.0)
    assert loop.step(1e-4, 250.0, 245.0, 35.0) is None  # handed over
    c0 = loop.cap(2e-4, 245.0, 35.0, binding=False)
    assert c0 == pytest.approx(st.feedforward(245.0)) and loop.trim == 0.0
    c1 = loop.cap(3e-4, 245.0, V_SET - 1.0, binding=True)  # PV 1 V below the set point: the cap comes down
    assert loop.trim == pytest.approx(-2.0 * 1.0 * 1e-4) and c1 < c0
    with pytest.raises(ParameterError, match="cap"):
        StartupCharge(V_SET, 0.5, cap=1)


def test_cap_holds_the_power_limit_with_the_residual_integrator(plant):
    """The improved controller with its residual integrator, irradiance 1000 -> 400 W/m2 under a
    reference above the reachable voltage (averaged plant): the cap keeps the PV voltage at or
    right of the set point and the output at the reachable voltage; without the cap the integrator
    winds the PV voltage past the maximum-power point and the output falls."""
    from workbench.model.operating import max_output, operating_point
    from workbench.sim.profiles import Profile

    mx = max_output(plant, 400.0, plant.load.temperature_C, plant.load.R_load)
    v_ref = 1.03 * mx.v_out_V
    op = operating_point(plant, 1000.0, v_ref)
    tails = {}
    for cap in (True, False):
        c = improved_ann(plant, ki=0.1, startup=dict(improved_ann(plant).startup.to_dict(), cap=cap))
        r = simulate_averaged(plant, c, t_end=0.4, v_ref=v_ref, x0=op.x, duty0=op.duty,
                              irradiance=Profile.steps(1000.0, [(0.1, 400.0)]))
        tail = r.t_s >= 0.35
        tails[cap] = (r.v_out_V[tail].mean(), r.v_pv_V[tail].mean())
    assert tails[True][0] > 0.99 * mx.v_out_V and tails[True][1] > V_SET - 0.5  # at or right of the MPP
    assert tails[False][0] < 0.97 * mx.v_out_V and tails[False][1] < V_SET - 3.0  # pulled left of it


def test_conversion_ratio_governor_bounds_the_duty_far_from_the_reference(plant):
    """Beyond overvoltage_V from the reference the duty is capped at (above) or raised to (below)
    ideal_duty(v_ref / v_pv); within the band the network alone decides."""
    base = improved_ann(plant, startup=None, precharge_v=None, precharge_fraction=None, ki=0.0)
    gov = improved_ann(plant, startup=None, precharge_v=None, precharge_fraction=None, ki=0.0, overvoltage_V=10.0)
    d_ideal = ideal_duty(160.0 / 37.0)
    for v_out in (175.0, 300.0):  # above: capped
        for c in (base, gov):
            c.reset(_m(0.0, 160.0, v_out, 37.0), 0.3)
        d_gov = gov.step(_m(T_SW, 160.0, v_out, 37.0))
        d_net = base.step(_m(T_SW, 160.0, v_out, 37.0))
        assert d_gov == pytest.approx(min(d_net, d_ideal), abs=1e-12)
    for c in (base, gov):  # below: raised
        c.reset(_m(0.0, 250.0, 200.0, 37.0), 0.3)
    d_net, d_gov = base.step(_m(T_SW, 250.0, 200.0, 37.0)), gov.step(_m(T_SW, 250.0, 200.0, 37.0))
    assert d_gov == pytest.approx(max(d_net, ideal_duty(250.0 / 37.0)), abs=1e-12)
    for c in (base, gov):  # within the band: the same
        c.reset(_m(0.0, 250.0, 245.0, 37.0), 0.3)
    assert gov.step(_m(T_SW, 250.0, 245.0, 37.0)) == pytest.approx(base.step(_m(T_SW, 250.0, 245.0, 37.0)), abs=1e-12)
    with pytest.raises(ParameterError, match="overvoltage_V"):
        improved_ann(plant, overvoltage_V=-1.0)


def test_set_point_and_interlock_follow_the_module(plant):
    """A set point that follows V_mp(G, T) needs the module's table; with it, the charge loop's set
    point at a hot module is its V_mp there, not the 25 degC value."""
    from workbench.controllers.mpp import mpp_map
    from workbench.model.pv import characteristic

    st = StartupCharge(V_SET, 0.5, v_pv_fraction=1.0)
    with pytest.raises(ParameterError, match="MppMap"):
        ChargeLoop(st, 0.0, 0.8)
    loop = ChargeLoop(st, 0.0, 0.8, mpp=mpp_map(plant.pv, 25.0))
    assert loop.set_point(600.0, 70.0) == pytest.approx(characteristic(plant.pv, 600.0, 70.0).v_mp_V, abs=0.02)
    assert loop.set_point(600.0, 70.0) < 27.0 < V_SET
