"""Tests of workbench.sim.metrics: closed-form reference cases, properties and bad inputs."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workbench.core.errors import ParameterError
from workbench.sim.metrics import (
    REASONS,
    SegmentMetrics,
    band_entry_time,
    default_min_dwell,
    segment_metrics,
    tail_window,
)
from workbench.sim.segments import find_segments, scenario_metrics

LN9 = math.log(9.0)


def first_order(t, v0, vr, tau, t0=0.0):
    """v0 before t0, then v0 + (vr - v0)(1 - exp(-(t - t0)/tau))."""
    x = np.clip(t - t0, 0.0, None)
    return v0 + (vr - v0) * (1.0 - np.exp(-x / tau))


def second_order(t, v0, vr, zeta, wn):
    """Underdamped unit-step response of wn^2/(s^2 + 2 zeta wn s + wn^2), from v0 to vr."""
    wd = wn * math.sqrt(1.0 - zeta**2)
    decay = np.exp(-zeta * wn * t)
    y = 1.0 - decay * (np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * t))
    return v0 + (vr - v0) * y


def peak_overshoot(zeta):
    return math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta**2))


def zeta_for_overshoot(mp):
    return -math.log(mp) / math.sqrt(math.pi**2 + math.log(mp) ** 2)


def brute_settling(t, v, vt, band):
    """Independent settling time: last fine-grid sample outside the band (upper bound)."""
    outside = np.flatnonzero(np.abs(v - vt) > band * vt)
    return 0.0 if outside.size == 0 else t[outside[-1] + 1] - t[0]


def brute_first(t, v, level, s):
    return t[np.flatnonzero(s * (v - level) >= 0.0)[0]]


# ------------------------------------------------------------------------------------------
# reference cases


@pytest.mark.parametrize(
    "v0, vr, tau",
    [(0.0, 250.0, 0.05), (50.0, 250.0, 0.02), (250.0, 200.0, 0.05), (200.0, 220.0, 0.1)],
)
def test_first_order_step_closed_form(v0, vr, tau):
    t = np.linspace(0.0, 1.0, 100_001)
    m = segment_metrics(t, first_order(t, v0, vr, tau), t_start=0.0, t_end=1.0, v_ref=vr)
    step = abs(vr - v0)
    assert m.v_start_V == v0
    assert m.rise_time_s == pytest.approx(tau * LN9, rel=1e-6)
    assert m.overshoot_V == 0.0 and m.overshoot_pct == 0.0
    assert m.settled and m.reason is None
    assert m.settling_time_s == pytest.approx(tau * math.log(step / (0.02 * vr)), rel=1e-6)
    # tail [0.9, 1]: mean of step*exp(-t/tau)
    sse = step * tau * (math.exp(-0.9 / tau) - math.exp(-1.0 / tau)) / 0.1
    assert m.steady_state_error_V == pytest.approx(sse, rel=1e-6, abs=1e-12)
    assert m.steady_state_error_target_V == m.steady_state_error_V


def test_first_order_step_inside_a_longer_run():
    """A down-step at t = 0.5 s within a run; values before t_start do not count."""
    t = np.linspace(0.0, 2.0, 200_001)
    v = first_order(t, 250.0, 200.0, 0.04, t0=0.5)
    m = segment_metrics(t, v, t_start=0.5, t_end=2.0, v_ref=200.0, irradiance=1000.0)
    assert m.v_start_V == pytest.approx(250.0)
    assert m.rise_time_s == pytest.approx(0.04 * LN9, rel=1e-6)
    assert m.settling_time_s == pytest.approx(0.04 * math.log(50.0 / 4.0), rel=1e-6)
    assert m.irradiance_W_m2 == 1000.0


def test_segment_ends_between_samples_are_interpolated():
    t = np.linspace(0.0, 1.0, 1001)
    v = 100.0 + 50.0 * t  # linear: interpolation is exact
    m = segment_metrics(t, v, t_start=0.10005, t_end=0.90005, v_ref=150.0)
    assert m.v_start_V == pytest.approx(100.0 + 50.0 * 0.10005, rel=1e-12)
    assert m.tail_ripple_V == pytest.approx(50.0 * 0.08, rel=1e-9)


@pytest.mark.parametrize("zeta, wn", [(0.2, 40.0), (0.5, 30.0), (0.7, 60.0)])
def test_second_order_step(zeta, wn):
    v0, vr = 0.0, 250.0
    t = np.linspace(0.0, 1.5, 30_001)
    m = segment_metrics(t, second_order(t, v0, vr, zeta, wn), t_start=0.0, t_end=1.5, v_ref=vr)
    mp = peak_overshoot(zeta)
    assert m.overshoot_V == pytest.approx(mp * (vr - v0), rel=1e-4)
    assert m.overshoot_pct == pytest.approx(100.0 * mp, rel=1e-4)
    tf = np.linspace(0.0, 1.5, 1_500_001)
    vf = second_order(tf, v0, vr, zeta, wn)
    dt = t[1] - t[0]
    assert m.settled and m.reason is None
    assert abs(m.settling_time_s - brute_settling(tf, vf, vr, 0.02)) < dt
    rise = brute_first(tf, vf, 0.9 * vr, 1) - brute_first(tf, vf, 0.1 * vr, 1)
    assert m.rise_time_s == pytest.approx(rise, abs=2e-6)


def test_down_step_overshoot_is_relative_to_the_final_reference():
    """250 -> 200 V: the undershoot below 200 V counts, in % of 200 V (the paper's 15.48 %)."""
    zeta = zeta_for_overshoot(30.96 / 50.0)
    t = np.linspace(0.0, 1.0, 100_001)
    v = second_order(t, 250.0, 200.0, zeta, 50.0)
    assert v.min() < 200.0 < v.max() and v[np.argmin(v):].max() > 200.0  # under-, then over-
    m = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=200.0)
    assert m.overshoot_V == pytest.approx(30.96, rel=1e-5)
    assert m.overshoot_pct == pytest.approx(15.48, rel=1e-5)
    assert m.settled


def test_sustained_oscillation():
    t = np.linspace(0.0, 1.0, 10_001)
    v = 250.0 + 20.0 * np.sin(2.0 * np.pi * 10.0 * t)  # the 0.1 s tail holds one period
    m = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0)
    assert not m.settled and m.settling_time_s is None and m.reason == "oscillation"
    assert m.rise_time_s is None  # no reference step: it starts at 250 V
    assert m.overshoot_V == pytest.approx(20.0, rel=1e-9)
    assert m.tail_ripple_V == pytest.approx(40.0, rel=1e-9)
    assert m.steady_state_error_V == pytest.approx(40.0 / np.pi, rel=1e-5)


def test_oscillation_sampled_too_coarsely_to_land_in_the_band():
    """Samples alternate 240/260 V: never inside the band, but crossing the target."""
    t = np.linspace(0.0, 1.0, 41)
    v = 250.0 + 10.0 * (-1.0) ** np.arange(41)
    m = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0)
    assert m.reason == "oscillation" and m.overshoot_V == 10.0


def test_ringing_that_outlasts_the_segment_is_oscillation():
    t = np.linspace(0.0, 0.5, 20_001)
    m = segment_metrics(t, second_order(t, 0.0, 250.0, 0.02, 60.0), t_start=0.0, t_end=0.5,
                        v_ref=250.0)
    assert m.reason == "oscillation"
    assert m.overshoot_V == pytest.approx(250.0 * peak_overshoot(0.02), rel=1e-3)


def test_slow_ramp_is_end_of_segment():
    t = np.linspace(0.0, 1.0, 1001)
    m = segment_metrics(t, 100.0 * t, t_start=0.0, t_end=1.0, v_ref=250.0)
    assert m.reason == "end_of_segment" and not m.settled
    assert m.rise_time_s is None and m.overshoot_V == 0.0
    assert m.steady_state_error_V == pytest.approx(155.0, rel=1e-12)
    assert m.tail_ripple_V == pytest.approx(10.0, rel=1e-12)


def test_short_dwell_is_end_of_segment():
    """Enters the band 0.02 s before the end: inside, but less than the minimum dwell."""
    tau = 0.05
    t_end = tau * math.log(50.0) + 0.02
    t = np.linspace(0.0, t_end, 5001)
    m = segment_metrics(t, first_order(t, 0.0, 250.0, tau), t_start=0.0, t_end=t_end,
                        v_ref=250.0)
    assert not m.settled and m.reason == "end_of_segment"
    m2 = segment_metrics(t, first_order(t, 0.0, 250.0, tau), t_start=0.0, t_end=t_end,
                         v_ref=250.0, min_dwell_s=0.01)
    assert m2.settled and m2.settling_time_s == pytest.approx(tau * math.log(50.0), rel=1e-5)


def test_power_limited_segment():
    """Start-up towards 250 V that can only reach 244.6 V (the paper's 5.4 V error)."""
    t = np.linspace(0.0, 1.0, 10_001)
    v = first_order(t, 0.0, 244.6, 0.05)
    on_ref = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0, feasible=False)
    assert not on_ref.settled and on_ref.reason == "power_limit"
    assert on_ref.steady_state_error_V == pytest.approx(5.4, rel=1e-6)
    reachable = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0, v_target=244.6,
                                feasible=False)
    assert reachable.settled and reachable.reason is None
    assert reachable.settling_time_s == pytest.approx(0.05 * math.log(50.0), rel=1e-4)
    assert reachable.steady_state_error_V == pytest.approx(5.4, rel=1e-6)
    assert reachable.steady_state_error_target_V == pytest.approx(
        244.6 * 0.05 * (math.exp(-18.0) - math.exp(-20.0)) / 0.1, rel=1e-3)
    assert reachable.rise_time_s == pytest.approx(0.05 * LN9, rel=1e-4)
    declared_feasible = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0)
    assert declared_feasible.reason == "end_of_segment"


def test_power_limited_irradiance_drop():
    t = np.linspace(0.0, 1.0, 10_001)
    v = first_order(t, 250.0, 244.6, 0.05)
    m = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0, irradiance=500.0,
                        feasible=False)
    assert m.reason == "power_limit" and m.overshoot_V == 0.0 and m.rise_time_s is None


@pytest.mark.parametrize("level, overshoot", [(247.0, 0.0), (253.0, 3.0)])
def test_constant_offset(level, overshoot):
    t = np.linspace(0.0, 1.0, 101)
    m = segment_metrics(t, np.full(t.size, level), t_start=0.0, t_end=1.0, v_ref=250.0)
    assert m.settled and m.settling_time_s == 0.0 and m.reason is None
    assert m.steady_state_error_V == 3.0
    assert m.tail_ripple_V == 0.0
    assert m.rise_time_s is None
    assert m.overshoot_V == pytest.approx(overshoot)
    assert m.overshoot_pct == pytest.approx(100.0 * overshoot / 250.0)


def test_tail_has_at_least_three_samples():
    t = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    v = np.array([0.0, 200.0, 240.0, 250.0, 250.0])
    m = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0, min_dwell_s=0.0)
    assert m.tail_ripple_V == 10.0  # tail = last three samples 240, 250, 250
    assert m.steady_state_error_V == pytest.approx((0.5 * 10.0 * 0.25) / 0.5)


def test_steady_state_error_is_exact_across_a_crossing():
    t = np.array([0.0, 0.5, 1.0])
    v = np.array([248.0, 252.0, 252.0])  # |e| integrates as two triangles plus a rectangle
    m = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0, tail_fraction=1.0)
    assert m.steady_state_error_V == pytest.approx((0.25 * 2 / 2 * 2 + 0.5 * 2) / 1.0)


def test_to_dict_is_json_ready_and_result_is_frozen():
    t = np.linspace(0.0, 1.0, 1001)
    m = segment_metrics(t, 100.0 * t, t_start=0.0, t_end=1.0, v_ref=np.float64(250.0))
    d = m.to_dict()
    assert list(d) == [f.name for f in dataclasses.fields(SegmentMetrics)]
    assert d["rise_time_s"] is None and d["settling_time_s"] is None
    assert d["irradiance_W_m2"] is None  # NaN (unknown) becomes None
    assert d["reason"] in REASONS and d["settled"] is False
    assert all(type(x) in (float, bool, str, type(None)) for x in d.values())
    json.dumps(d, allow_nan=False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.settled = True


# ------------------------------------------------------------------------------------------
# segments and scenarios


def test_find_segments_steps():
    t = np.linspace(0.0, 1.5, 1501)
    vr = np.where(t < 0.5 - 1e-9, 250.0, np.where(t < 1.0 - 1e-9, 200.0, 220.0))
    segs = find_segments(t, vr, 1000.0)
    assert segs == [
        (0.0, t[500], 250.0, 1000.0),
        (t[500], t[1000], 200.0, 1000.0),
        (t[1000], 1.5, 220.0, 1000.0),
    ]
    assert all(type(x) is float for seg in segs for x in seg)


def test_find_segments_joint_change_and_irradiance():
    t = np.arange(10.0)
    vr = [250, 250, 250, 200, 200, 200, 200, 200, 200, 200]
    g = [700, 700, 700, 500, 500, 500, 800, 800, 800, 800]
    assert find_segments(t, vr, g) == [
        (0.0, 3.0, 250.0, 700.0), (3.0, 6.0, 200.0, 500.0), (6.0, 9.0, 200.0, 800.0)
    ]


def test_find_segments_merges_a_ramp():
    t = np.linspace(0.0, 1.5, 1501)
    vr = np.interp(t, [0.0, 0.5, 0.6, 1.5], [250.0, 250.0, 200.0, 200.0])
    segs = find_segments(t, vr, 1000.0)
    assert len(segs) == 2
    assert segs[0][:3] == (0.0, t[501], 250.0)
    assert segs[1][:3] == (t[600], 1.5, 200.0)


def test_find_segments_drops_a_change_at_the_very_end_and_ignores_tiny_changes():
    t = np.arange(6.0)
    assert find_segments(t, [1, 1, 1, 1, 1, 2], 0.0) == [(0.0, 5.0, 1.0, 0.0)]
    assert len(find_segments(t, 250.0 * (1 + 1e-12 * t), 0.0)) == 1
    # with rel_tol = 0 the same run is one ramp from t[1] to t[5]: nothing is left to judge
    assert find_segments(t, 250.0 * (1 + 1e-12 * t), 0.0, rel_tol=0.0) == []


def test_scenario_metrics_reference_steps():
    t = np.linspace(0.0, 1.5, 15_001)
    tau = 0.03
    v = np.where(t < 0.5, first_order(t, 0.0, 250.0, tau),
                 np.where(t < 1.0, first_order(t, 250.0, 200.0, tau, 0.5),
                          first_order(t, 200.0, 220.0, tau, 1.0)))
    vr = np.where(t < 0.5, 250.0, np.where(t < 1.0, 200.0, 220.0))
    ms = scenario_metrics(t, v, vr, 1000.0, band=0.02)
    assert [m.v_ref_V for m in ms] == [250.0, 200.0, 220.0]
    assert all(m.settled for m in ms)
    for m in ms:
        assert m.rise_time_s == pytest.approx(tau * LN9, rel=1e-4)
    assert ms[1].settling_time_s == pytest.approx(tau * math.log(50.0 / 4.0), rel=1e-4)
    judged = scenario_metrics(t, v, vr, 1000.0, targets=lambda seg: 0.99 * seg[2],
                              feasibility=[True, False, True])
    assert [m.v_target_V for m in judged] == pytest.approx([247.5, 198.0, 217.8])
    assert [m.feasible for m in judged] == [True, False, True]


# ------------------------------------------------------------------------------------------
# properties

PROP = settings(max_examples=40, deadline=None)


@PROP
@given(v0=st.floats(0.0, 300.0), vr=st.floats(150.0, 300.0), tau=st.floats(0.005, 0.1))
def test_refinement_first_order(v0, vr, tau):
    ms = []
    for n in (2001, 8001):
        t = np.linspace(0.0, 1.0, n)
        ms.append(segment_metrics(t, first_order(t, v0, vr, tau), t_start=0.0, t_end=1.0,
                                  v_ref=vr))
    a, b = ms
    assert a.settled == b.settled and a.reason == b.reason
    assert (a.rise_time_s is None) == (b.rise_time_s is None)
    if a.rise_time_s is not None:
        assert a.rise_time_s == pytest.approx(b.rise_time_s, abs=1e-5)
    assert a.settling_time_s == pytest.approx(b.settling_time_s, abs=1e-5)
    assert a.steady_state_error_V == pytest.approx(b.steady_state_error_V, abs=1e-6)


@PROP
@given(zeta=st.floats(0.1, 0.9), wn=st.floats(10.0, 200.0), vr=st.floats(150.0, 300.0))
def test_refinement_second_order_overshoot_and_rise(zeta, wn, vr):
    ms = []
    for n in (2001, 8001):
        t = np.linspace(0.0, 1.0, n)
        ms.append(segment_metrics(t, second_order(t, 0.0, vr, zeta, wn), t_start=0.0,
                                  t_end=1.0, v_ref=vr))
    a, b = ms
    assert a.overshoot_V == pytest.approx(b.overshoot_V, abs=5e-3 * vr)
    assert b.overshoot_V == pytest.approx(vr * peak_overshoot(zeta), abs=1e-3 * vr)
    # linear interpolation between samples: the crossing error is of order wn * dt^2
    assert a.rise_time_s == pytest.approx(b.rise_time_s, abs=wn * 5e-4**2)


signals = st.lists(st.floats(1.0, 500.0), min_size=3, max_size=40)


@PROP
@given(v=signals, vr=st.floats(50.0, 400.0), band=st.floats(0.001, 0.49),
       frac=st.floats(0.01, 1.0), feasible=st.booleans())
def test_invariants_on_arbitrary_signals(v, vr, band, frac, feasible):
    t = np.linspace(0.0, 1.0, len(v))
    m = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=vr, band=band,
                        tail_fraction=frac, feasible=feasible)
    assert m.overshoot_V >= 0.0 and m.overshoot_pct >= 0.0
    assert m.steady_state_error_V >= 0.0 and m.tail_ripple_V >= 0.0
    assert m.settled == (m.reason is None) == (m.settling_time_s is not None)
    assert m.reason is None or m.reason in REASONS
    if m.settled:
        assert 0.0 <= m.settling_time_s <= 1.0
    if m.rise_time_s is not None:
        assert 0.0 <= m.rise_time_s <= 1.0
    if m.reason == "power_limit":
        assert not feasible


@PROP
@given(v=signals, vr=st.floats(50.0, 400.0), c=st.sampled_from([0.125, 0.5, 2.0, 16.0]),
       k=st.sampled_from([0.25, 0.5, 2.0, 8.0]), feasible=st.booleans())
def test_time_and_voltage_scaling(v, vr, c, k, feasible):
    """Powers of two scale exactly: times scale with t, voltages with v, ratios stay."""
    t = np.linspace(0.0, 1.0, len(v))
    v = np.asarray(v)
    base = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=vr, min_dwell_s=0.1,
                           feasible=feasible)
    ts = segment_metrics(c * t, v, t_start=0.0, t_end=c, v_ref=vr, min_dwell_s=0.1 * c,
                         feasible=feasible)
    vs = segment_metrics(t, k * v, t_start=0.0, t_end=1.0, v_ref=k * vr, min_dwell_s=0.1,
                         feasible=feasible)
    for other in (ts, vs):
        assert (other.settled, other.reason) == (base.settled, base.reason)
        assert (other.rise_time_s is None) == (base.rise_time_s is None)
        assert other.overshoot_pct == pytest.approx(base.overshoot_pct, rel=1e-12, abs=1e-12)
    if base.rise_time_s is not None:
        assert ts.rise_time_s == pytest.approx(c * base.rise_time_s, rel=1e-12, abs=1e-15)
        assert vs.rise_time_s == pytest.approx(base.rise_time_s, rel=1e-12, abs=1e-15)
    if base.settled:
        assert ts.settling_time_s == pytest.approx(c * base.settling_time_s, rel=1e-12,
                                                   abs=1e-15)
    assert vs.overshoot_V == pytest.approx(k * base.overshoot_V, rel=1e-12, abs=1e-12)
    assert vs.steady_state_error_V == pytest.approx(k * base.steady_state_error_V, rel=1e-12,
                                                    abs=1e-12)
    assert ts.steady_state_error_V == pytest.approx(base.steady_state_error_V, rel=1e-12,
                                                    abs=1e-12)


# ------------------------------------------------------------------------------------------
# bad inputs

T = np.linspace(0.0, 1.0, 11)
V = np.full(11, 250.0)


def call(**kw):
    args = dict(t_start=0.0, t_end=1.0, v_ref=250.0)
    args.update(kw)
    t = args.pop("t", T)
    v = args.pop("v", V)
    return segment_metrics(t, v, **args)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(t=T[::-1]), r"t must be strictly increasing; t\[1\]"),
        (dict(t=np.r_[T[:5], T[4], T[6:]]), "strictly increasing"),
        (dict(t=T[:2], v=V[:2], t_end=T[1]), "at least 3"),
        (dict(v=V[:10]), r"v must have the shape of t \(11,\)"),
        (dict(v=np.r_[V[:3], np.nan, V[4:]]), "v must be finite everywhere; entry 3"),
        (dict(t_start=-0.1), r"t_start = -0.1 s is out of range: allowed \[0, 1\]"),
        (dict(t_end=1.5), r"t_end = 1.5 s is out of range"),
        (dict(t_start=0.5, t_end=0.5), r"t_end = 0.5 s is out of range: it must be > t_start"),
        (dict(t_start=T[1], t_end=T[2]), "holds 2 points; at least 3"),
        (dict(v_ref=-250.0), r"v_ref = -250 V is out of range: it must be > 0"),
        (dict(v_ref=float("inf")), "v_ref must be finite"),
        (dict(v_target=0.0), "v_target = 0 V is out of range"),
        (dict(irradiance=-5.0), r"irradiance = -5 W/m2 is out of range: allowed \[0, inf\)"),
        (dict(band=0.0), r"band = 0 is out of range: allowed \(0, 0.5\)"),
        (dict(band=0.5), r"band = 0.5 is out of range: allowed \(0, 0.5\)"),
        (dict(tail_fraction=0.0), r"tail_fraction = 0 is out of range: allowed \(0, 1\]"),
        (dict(tail_fraction=1.5), "tail_fraction = 1.5 is out of range"),
        (dict(min_dwell_s=-1.0), r"min_dwell_s = -1 s is out of range"),
        (dict(feasible="yes"), "feasible must be True or False"),
    ],
)
def test_segment_metrics_rejects_bad_input(kw, match):
    with pytest.raises(ParameterError, match=match):
        call(**kw)


def test_find_segments_and_scenario_reject_bad_input():
    with pytest.raises(ParameterError, match=r"irradiance must have the shape of t"):
        find_segments(T, V, np.ones(3))
    with pytest.raises(ParameterError, match=r"rel_tol = -1 is out of range"):
        find_segments(T, V, 0.0, rel_tol=-1.0)
    with pytest.raises(ParameterError, match="targets has 2 entries but the scenario has 1"):
        scenario_metrics(T, V, V, 1000.0, targets=[250.0, 250.0])
    with pytest.raises(ParameterError, match="feasibility must be None, a callable or a seq"):
        scenario_metrics(T, V, V, 1000.0, feasibility="yes")
    with pytest.raises(ParameterError, match=r"unknown keyword\(s\) \['bnad'\]"):
        scenario_metrics(T, V, V, 1000.0, bnad=0.02)
    with pytest.raises(ValueError):  # ParameterError is a ValueError
        call(band=1.0)


# ------------------------------------------------------------------------------------------
# the shared pieces: tail window, default dwell, band entry of a sampled trajectory


def inline_tail_mask(t, t_start, t_end, include_end):
    """The tail as the scripts wrote it before tail_window: sil (half-open), cases and sweep (closed)."""
    lo = t_end - 0.1 * (t_end - t_start)
    return (t >= lo) & ((t <= t_end) if include_end else (t < t_end))


@st.composite
def tail_cases(draw):
    """A strictly increasing grid and a segment, the grid holding samples on and one ulp either
    side of the tail's start and of the segment's end (where a rounding decides membership)."""
    n = draw(st.integers(1, 60))
    t0 = draw(st.floats(-1.0, 1.0))
    dt = np.array(draw(st.lists(st.floats(1e-6, 1e-2), min_size=n, max_size=n)))
    t = t0 + np.cumsum(dt)
    if draw(st.booleans()):  # segment ends on the grid, as the verification's segments do
        i = draw(st.integers(0, n - 1))
        j = draw(st.integers(0, n - 1))
        a, b = float(min(t[i], t[j])), float(max(t[i], t[j]))
        if a == b:
            b = a + float(dt[0])
    else:
        a = draw(st.floats(-1.5, 1.5))
        b = a + draw(st.floats(1e-6, 0.5))
    lo = b - 0.1 * (b - a)
    edges = [lo, b] if draw(st.booleans()) else []
    extra = [x for e in edges for x in (np.nextafter(e, -np.inf), e, np.nextafter(e, np.inf))]
    return np.unique(np.concatenate([t, extra])), a, b


@settings(max_examples=300, deadline=None)
@given(case=tail_cases(), include_end=st.booleans())
def test_tail_window_selects_the_samples_of_the_inline_formulas(case, include_end):
    t, a, b = case
    sl = tail_window(t, a, b, include_end=include_end)
    mask = inline_tail_mask(t, a, b, include_end)
    assert np.array_equal(np.arange(t.size)[sl], np.flatnonzero(mask))
    # the averages the callers take (a column of a 2-D array, as PeriodAverages.v_out_V) are the same floats
    per = np.random.default_rng(t.size).normal(200.0, 5.0, (t.size, 3))
    if mask.any():
        assert np.mean(per[:, 1][sl]) == np.mean(per[:, 1][mask])
        assert np.ptp(per[:, 1][sl]) == np.ptp(per[:, 1][mask])


def test_tail_window_boundary_samples():
    t = np.array([0.0, 0.5, 0.9, 0.95, 1.0, 1.1])
    assert tail_window(t, 0.0, 1.0) == slice(2, 5)  # 0.9 = 1 - 0.1 * 1 on the grid: in
    assert tail_window(t, 0.0, 1.0, include_end=False) == slice(2, 4)  # the sample on t_end: out
    assert tail_window(t, 0.0, 1.0, fraction=0.04) == slice(4, 5)
    assert tail_window(t, 0.0, 1.0, fraction=0.04, include_end=False) == slice(4, 4)  # empty
    assert tail_window(t, 0.0, 1.0, fraction=1.0) == slice(0, 5)
    t2 = np.array([np.nextafter(0.9, 0.0), 0.95, 1.0])  # one ulp before the start: out
    assert tail_window(t2, 0.0, 1.0) == slice(1, 3)


def test_segment_metrics_tail_is_the_tail_window():
    """Segment on the grid, tail start on a sample: the steady-state error is the exact mean of
    |e| over the samples tail_window selects (trapezoid of a one-signed linear signal)."""
    t = np.linspace(0.0, 1.0, 101)
    v = 240.0 + 5.0 * t
    m = segment_metrics(t, v, t_start=0.2, t_end=1.0, v_ref=250.0)
    sl = tail_window(t, 0.2, 1.0)
    tt, e = t[sl], 250.0 - v[sl]
    assert (tt[0], tt[-1]) == (t[92], 1.0)
    ref = float(np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(tt)) / (tt[-1] - tt[0]))
    assert m.steady_state_error_V == pytest.approx(ref, rel=1e-12)
    assert m.tail_ripple_V == pytest.approx(np.ptp(v[sl]), rel=1e-12)


@pytest.mark.parametrize(
    "args, kw, match",
    [
        ((np.array([0.0, 0.2, 0.1]), 0.0, 0.2), {}, "t must be strictly increasing"),
        ((np.zeros((2, 2)), 0.0, 0.2), {}, "t must be one-dimensional"),
        ((np.array([]), 0.0, 0.2), {}, "t has 0 samples; at least 1"),
        ((T, 0.5, 0.5), {}, r"t_end = 0.5 s is out of range: it must be > t_start = 0.5 s"),
        ((T, 0.0, float("nan")), {}, "t_end must be finite"),
        ((T, 0.0, 1.0), {"fraction": 0.0}, r"fraction = 0 is out of range: allowed \(0, 1\]"),
        ((T, 0.0, 1.0), {"fraction": 1.5}, "fraction = 1.5 is out of range"),
        ((T, 0.0, 1.0), {"include_end": 1}, "include_end"),
    ],
)
def test_tail_window_rejects_bad_input(args, kw, match):
    with pytest.raises(ParameterError, match=match):
        tail_window(*args, **kw)


@settings(max_examples=200, deadline=None)
@given(length=st.floats(1e-6, 100.0))
def test_default_min_dwell_is_the_inline_rule(length):
    """max(50 ms, 10 %) capped at the length; uncapped (as cases.py wrote it) from 50 ms on."""
    d = default_min_dwell(length)
    assert d == min(max(0.05, 0.1 * length), length)
    if length >= 0.05:
        assert d == max(0.05, 0.1 * length)
    assert 0.0 < d <= length


def test_default_min_dwell_is_what_segment_metrics_asks():
    """Inside the band for exactly the default dwell: settled; entered a little later: not."""
    t = np.linspace(0.0, 1.0, 100_001)
    for t_in, settled in ((0.9, True), (0.9001, False)):
        v = np.where(t < t_in, 200.0, 250.0)
        m = segment_metrics(t, v, t_start=0.0, t_end=1.0, v_ref=250.0)
        assert 1.0 - (m.settling_time_s or t_in) == pytest.approx(default_min_dwell(1.0), abs=2e-4)
        assert m.settled is settled
    with pytest.raises(ParameterError, match=r"length_s = 0 s is out of range: it must be > 0"):
        default_min_dwell(0.0)


def brute_entry(t, v, vt, band):
    """Independent band entry: scan back from the end while inside; the first inside sample of
    that run, if something before it was outside."""
    vt = np.broadcast_to(vt, v.shape)
    inside = [abs(x - r) <= band * r for x, r in zip(v, vt)]
    k = len(inside)
    while k > 0 and inside[k - 1]:
        k -= 1
    return None if k == len(inside) or k == 0 else float(t[k])


@settings(max_examples=200, deadline=None)
@given(v=st.lists(st.floats(150.0, 350.0), min_size=1, max_size=30), vt=st.floats(200.0, 300.0),
       band=st.floats(0.001, 0.4), per_sample=st.booleans())
def test_band_entry_time_against_brute_force_and_the_inline_formula(v, vt, band, per_sample):
    v = np.array(v)
    t = 0.5e-3 * np.arange(v.size)
    target = vt * (1.0 + 0.01 * np.sin(np.arange(v.size))) if per_sample else vt
    got = band_entry_time(t, v, target, band)
    assert got == brute_entry(t, v, target, band)
    # the formula ann_study.py and ocp_weights.py wrote before
    outside = np.flatnonzero(np.abs(v - target) > band * target)
    old = float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < t.size else None
    assert got == old


def test_band_entry_time_cases_and_bad_input():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    assert band_entry_time(t, [0.0, 245.0, 260.0, 250.0], 250.0) == 3.0  # 260 V is outside 2 %
    assert band_entry_time(t, [250.0] * 4, 250.0) is None  # never outside: no entry
    assert band_entry_time(t, [250.0, 250.0, 250.0, 0.0], 250.0) is None  # ends outside
    assert band_entry_time(t, [0.0, 240.0, 240.0, 240.0], 250.0, band=0.05) == 1.0
    with pytest.raises(ParameterError, match=r"v must have the shape of t \(4,\)"):
        band_entry_time(t, [1.0, 2.0], 250.0)
    with pytest.raises(ParameterError, match=r"v_target = 0 V at sample 2 is out of range"):
        band_entry_time(t, [1.0] * 4, [1.0, 1.0, 0.0, 1.0])
    with pytest.raises(ParameterError, match=r"band = 0.5 is out of range"):
        band_entry_time(t, [1.0] * 4, 250.0, band=0.5)
