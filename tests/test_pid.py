"""Discrete PID, its design by optimisation, the averaged-model check, anti-windup on the switched simulation."""

import json
import math
from dataclasses import replace

import control
import numpy as np
import pytest

from workbench.cli.main import main as cli_main
from workbench.controllers.pid import DiscretePID, PIDGains, PVGuard, baseline_pid, designed_pid, pid_feedback_tf
from workbench.core.errors import ModelFileError, ParameterError
from workbench.model.linear import linearise
from workbench.model.operating import operating_point
from workbench.model.pv import characteristic
from workbench.sim.averaged_loop import simulate_averaged
from workbench.sim.interface import Measurement
from workbench.sim.metrics import segment_metrics
from workbench.sim.profiles import Profile
from workbench.study.registry import make_controller
from workbench.tuning.margins import MarginSpec, loop_model, margins
from workbench.tuning.pid_design import (
    PIDSpec,
    SpecInfeasible,
    amigo_baseline,
    design_guard,
    design_pid,
    linear_step_response,
    load_spec,
)

F_SW = 30e3
T = 1.0 / F_SW


def meas(t=0.0, v_ref=250.0, v_out=250.0, v_pv=37.0):
    return Measurement(t_s=t, v_ref_V=v_ref, v_out_V=v_out, v_pv_V=v_pv, i_L1_A=0.0, i_L2_A=0.0, i_L3_A=0.0,
                       v_C1_V=0.0, v_Cin_V=v_pv, v_Co_V=v_out, irradiance_W_m2=1000.0, duty_applied=0.5)


GAINS = PIDGains(kp=0.02, ki=6.5, kd=3.7e-5, tf_s=T)


@pytest.fixture(scope="module")
def small_design(plant):
    """A quick design on a small grid (cached for the module)."""
    spec = PIDSpec(margins=MarginSpec(45.0, 6.0, 1.7, 1.3), irradiances=(600.0, 1000.0), v_refs=(200.0, 300.0),
                   load_factors=(1.0,), derivative_filter_samples=(1.0,), n_frequencies=300, min_crossover_hz=5.0)
    return design_pid(plant, spec)


# -- the controller ------------------------------------------------------------------------------

def test_linear_range_matches_transfer_function():
    pid = DiscretePID(GAINS, f_sw_hz=F_SW, d_min=-10.0 + 10.0, d_max=0.99)
    pid.reset(meas(), 0.5)
    y = 250.0 + 0.01 * np.sin(np.arange(200) * 0.3) * np.exp(-np.arange(200) / 80)
    u = np.array([pid.step(meas(t=k * T, v_out=yk)) for k, yk in enumerate(y)])
    c = pid_feedback_tf(GAINS, T)
    expected = 0.5 - np.asarray(control.forced_response(c, np.arange(200) * T, y - 250.0).outputs).ravel()
    assert u == pytest.approx(expected, abs=1e-12)


def test_bumpless_start_and_hold_between_samples():
    g = PIDGains(kp=0.02, ki=6.5, kd=3.7e-5, tf_s=T, periods_per_sample=3)
    pid = DiscretePID(g, f_sw_hz=F_SW, d_min=0.0, d_max=0.8)
    pid.reset(meas(v_out=240.0), 0.42)
    assert pid.step(meas(v_out=240.0)) == pytest.approx(0.42 + 6.5 * 3 * T * 10.0)
    held = pid.step(meas(t=T, v_out=230.0))
    assert held == pid.step(meas(t=2 * T, v_out=220.0))
    assert pid.step(meas(t=3 * T, v_out=240.0)) != held
    assert pid.dt == pytest.approx(3 * T)


@pytest.mark.parametrize("aw", ["clamping", "back-calculation"])
def test_output_limits_and_no_windup(aw):
    pid = DiscretePID(PIDGains(kp=0.002, ki=5.0, anti_windup=aw), f_sw_hz=F_SW, d_min=0.0, d_max=0.8)
    pid.reset(meas(), 0.5)
    for k in range(3000):  # 100 ms of a large positive error
        u = pid.step(meas(t=k * T, v_out=150.0))
        assert 0.0 <= u <= 0.8
    assert u == 0.8
    for k in range(3000, 3010):  # the error reverses: the duty leaves the limit within a few samples
        u = pid.step(meas(t=k * T, v_out=300.0))
    assert u < 0.8


def test_reference_slew_limit_starts_from_the_output():
    pid = DiscretePID(PIDGains(kp=0.0, ki=1.0, slew_V_per_s=1500.0), f_sw_hz=F_SW, d_min=0.0, d_max=0.8)
    pid.reset(meas(v_ref=250.0, v_out=0.0), 0.0)
    u = [pid.step(meas(t=k * T, v_ref=250.0, v_out=0.0)) for k in range(30)]
    # the integrator sees the ramp 1500 V/s * t, not the 250 V step
    assert u[-1] == pytest.approx(sum(1.0 * T * 1500.0 * T * (k + 1) for k in range(30)), rel=1e-9)


def test_output_charging_ahead_of_the_ramp_restarts_the_loop_from_it():
    """A discharged start: the converter charges Co on its own faster than the rising ramp, the ramp
    follows the output, and the set-point weight's term kp (b - 1) v_out would pull the duty to d_min
    and hold it there until the integrator made it up (kp (1 - b) 65 V = 0.78 here).  The loop
    instead restarts from the output while it is ahead, as at reset: each sample the duty moves by
    the ramp's step only, (kp b + ki dt) x slew_up dt, by hand; after the output levels off the loop
    integrates the ramp's lead as usual."""
    g = PIDGains(kp=0.02, ki=6.5, kd=0.0, b=0.4, slew_V_per_s=1500.0, slew_up_V_per_s=4500.0)
    pid = DiscretePID(g, f_sw_hz=F_SW, d_min=0.0, d_max=0.8)
    pid.reset(meas(v_ref=250.0, v_out=0.0), 0.0)
    up = 4500.0 * T
    c = (0.02 * 0.4 + 6.5 * T) * up
    for k in range(1, 66):  # the output rises 1 V per period on its own, ahead of the 0.15 V ramp steps
        u = pid.step(meas(t=k * T, v_ref=250.0, v_out=float(k)))
        assert u == pytest.approx(k * c, rel=1e-9), k
        assert pid._r == float(k) + up
    u66 = pid.step(meas(t=66 * T, v_ref=250.0, v_out=65.0))
    assert u66 == pytest.approx(u + (0.02 * 0.4 + 2 * 6.5 * T) * up, rel=1e-9)


def test_leaving_the_lower_limit_starts_from_it():
    """Duty at d_min, the ramp above the output (e > 0) while the output still rises on its own
    (a start-up at low irradiance): each volt of its rise takes kp from the proportional term, and
    below the limit that deficit would have to be integrated away before the duty moved.  The
    integrator starts from the limit instead.  By hand: per sample the loop's output moves by
    kp (b dr - dy) + ki dt e, and after a sample at d_min it starts from d_min (without it, it
    keeps the deficit)."""
    kp, ki, b = 0.02, 6.5, 0.4
    g = PIDGains(kp=kp, ki=ki, kd=0.0, b=b, slew_V_per_s=1500.0, slew_up_V_per_s=4500.0)
    pid = DiscretePID(g, f_sw_hz=F_SW, d_min=0.0, d_max=0.8)
    pid.reset(meas(v_ref=250.0, v_out=30.0), 0.0)
    up, dy = 4500.0 * T, 0.1  # the output rises 0.1 V per sample from the second, the ramp 0.15 V
    raw = plain = 0.0
    for k in range(1, 121):
        y = 30.0 + (k - 1) * dy
        step = kp * (b * up - (dy if k > 1 else 0.0)) + ki * T * (30.0 + k * up - y)
        raw_new = raw + step
        raw = max(raw_new, 0.0) if raw <= 0.0 else raw_new
        plain += step
        u = pid.step(meas(t=k * T, v_ref=250.0, v_out=y))
        assert u == pytest.approx(max(raw, 0.0), abs=1e-12), k
    assert plain < 0.0 < u  # without it the duty would still be at d_min


def test_gains_validation():
    with pytest.raises(ParameterError, match="kp"):
        PIDGains(kp=-1.0, ki=0.0)
    with pytest.raises(ParameterError, match="anti_windup"):
        PIDGains(kp=0.0, ki=0.0, anti_windup="none")
    with pytest.raises(ParameterError, match="periods_per_sample"):
        PIDGains(kp=0.0, ki=0.0, periods_per_sample=0)
    with pytest.raises(ParameterError, match="guard ki"):
        PVGuard(30.0, 0.0, 0.0)
    pid = DiscretePID(GAINS, f_sw_hz=F_SW)
    pid.reset(meas(), 0.5)
    with pytest.raises(ParameterError, match="finite reference"):
        pid.step(meas(v_ref=math.nan))


def test_factories_and_registry(plant, tmp_path):
    pid = make_controller("pid", plant)
    assert isinstance(pid, DiscretePID) and pid.guard is not None
    base = make_controller("baseline-pid", plant)
    assert base.guard is None and base.gains.kd == 0.0
    assert designed_pid(plant, guard=False).guard is None
    with pytest.raises(ModelFileError, match="not found"):
        designed_pid(plant, path=tmp_path / "missing.json")
    (tmp_path / "g.json").write_text(json.dumps({"pid": {}}))
    with pytest.raises(ModelFileError, match="no 'baseline-pid' gains"):
        baseline_pid(plant, path=tmp_path / "g.json")


# -- the design ----------------------------------------------------------------------------------

def test_design_meets_spec_checked_by_python_control(plant, small_design):
    d = small_design
    assert d.gains.kd > 0 and d.gains.ki > 1.0  # the derivative lets the loop cross above the resonance
    c = pid_feedback_tf(d.gains, T)
    for row in d.table.rows:
        loop = loop_model(row.point.lin, c, f_sw_hz=F_SW)
        w = np.logspace(-1, math.log10(math.pi / T) - 1e-9, 4000)
        gm, pm, sm, *_ = control.stability_margins(control.frd(loop.return_ratio_ss, w), returnall=True, method="frd")
        assert min(np.abs(pm)) >= 45.0 - 0.02
        assert min(abs(20 * np.log10(gm))) >= 6.0
        assert 1.0 / min(sm) <= 1.7 * 1.001
        L = loop.return_ratio(w)
        assert np.max(np.abs(L / (1 + L))) <= 1.3 * 1.001  # Mt, brute force on the same sweep
        assert max(abs(p) for p in row.margins.closed_loop_poles) < 1.0
    s = d.summary()
    assert {"kp", "ki", "kd", "worst_phase_margin_deg", "worst_gain_margin_db", "worst_ms"} <= set(s)
    assert any(b.startswith(("PM", "Ms")) for b in s["binding"])


def test_automatic_setpoint_weight_limits_overshoot(plant, small_design):
    g = small_design.gains
    assert 0.0 <= g.b <= 1.0
    t, y, _ = linear_step_response(linearise(plant, 1000.0, 250.0), g, F_SW, t_end=0.1)
    assert np.max(y) <= 1.05 and abs(y[-1] - 1.0) < 0.02


def test_guard_loop_meets_the_margins(plant):
    spec = PIDSpec(irradiances=(200.0, 1000.0), load_factors=(1.0,), n_frequencies=300)
    guard, worst = design_guard(plant, spec)
    v_mp = characteristic(plant.pv, 200.0, plant.load.temperature_C).v_mp_V
    assert guard.v_pv_min_V == pytest.approx(0.99 * v_mp) and guard.v_pv_fraction == pytest.approx(0.99)
    assert worst["all_stable"] and worst["worst_ms"] <= 1.7 * 1.001 and worst["worst_phase_margin_deg"] >= 45.0
    assert len(worst["points"]) == 2 * 3  # two irradiances at -10, 25 and 70 degC
    assert {p["point"].split(",")[0] for p in worst["points"]} == {"-10 degC", "25 degC", "70 degC"}


def test_guard_out_of_control_keeps_its_headroom_above_a_rising_duty():
    """Out of control the guard's cap follows the applied duty plus the headroom up at once: a duty
    rising by 0.01 per sample (faster than headroom / tt_s = 0.0033 per sample) with v_pv 20 V
    above the floor is never capped.  With a first-order lag upwards too, the cap fell 0.3 behind
    (rate x tt_s) and took over after about ten samples."""
    guard = PVGuard(v_pv_min_V=30.0, kp=1e-5, ki=0.3, headroom=0.1, band_V=10.0, tt_s=1e-3)
    c = DiscretePID(PIDGains(kp=0.02, ki=0.0, b=1.0), f_sw_hz=F_SW, d_min=0.0, d_max=0.95, guard=guard)
    c.reset(meas(0.0, v_ref=100.0, v_out=100.0, v_pv=50.0), 0.0)
    for k in range(1, 41):
        u = c.step(meas(k * T, v_ref=100.0 + 0.5 * k, v_out=100.0, v_pv=50.0))
        assert u == pytest.approx(min(0.02 * 0.5 * k, 0.95), abs=1e-12), k
        assert not c._guard_active and c._ug >= u + 0.1 - 0.01 - 1e-12


def test_guard_in_control_is_released_beyond_half_its_band():
    """The guard in control with v_pv 8 V above its floor (band 10 V) lets the duty follow the loop
    within a few tracking times, instead of raising its cap by its PI alone (ki e_g = 2.4 per
    second: 12 ms per 0.03 of duty); with v_pv 3 V above the floor (within half the band) it stays
    its PI (the loop asks for 0.4 here)."""
    guard = PVGuard(v_pv_min_V=30.0, kp=1e-5, ki=0.3, headroom=0.1, band_V=10.0, tt_s=1e-3)
    for v_pv, released in ((38.0, True), (33.0, False)):
        c = DiscretePID(PIDGains(kp=0.02, ki=0.0, b=1.0), f_sw_hz=F_SW, d_min=0.0, d_max=0.95, guard=guard)
        c.reset(meas(0.0, v_ref=100.0, v_out=100.0, v_pv=25.0), 0.2)  # below the floor: the guard takes control
        c.step(meas(T, v_ref=110.0, v_out=100.0, v_pv=25.0))
        assert c._guard_active
        for k in range(2, 2 + int(5e-3 / T)):  # 5 ms
            u = c.step(meas(k * T, v_ref=110.0, v_out=100.0, v_pv=v_pv))
        assert c._u == pytest.approx(0.4)
        if released:
            assert u == pytest.approx(0.4, abs=1e-9) and not c._guard_active
        else:
            assert u < 0.25 and c._guard_active


def test_guard_floor_follows_the_maximum_power_voltage(plant):
    """The designed PID's floor at the measured irradiance and temperature is 0.99 V_mp(G, T)."""
    from workbench.controllers.pid import designed_pid
    from workbench.sim.interface import Measurement

    c = designed_pid(plant)
    assert c.guard.v_pv_fraction is not None  # the committed design's floor follows the module
    for g, T in ((600.0, 70.0), (1000.0, -10.0), (300.0, 25.0)):
        m = Measurement(0.0, 250.0, 240.0, 30.0, 1.0, 1.0, 1.0, 90.0, 30.0, 240.0, g, 0.5, temperature_C=T)
        v_mp = characteristic(plant.pv, g, T).v_mp_V
        assert c.floor_V(m) == pytest.approx(c.guard.v_pv_fraction * v_mp, abs=0.02)


def test_pi_is_much_slower_than_pid(plant, small_design):
    spec = PIDSpec(irradiances=(600.0, 1000.0), v_refs=(200.0, 300.0), load_factors=(1.0,), structure="pi",
                   n_frequencies=300, min_crossover_hz=0.5)
    pi = design_pid(plant, replace(spec, margins=MarginSpec(45.0, 6.0, 1.7, 1.3)),
                    grid=[r.point for r in small_design.table.rows])
    assert pi.gains.kd == 0.0
    assert pi.gains.ki < 0.1 * small_design.gains.ki


def test_infeasible_spec_names_the_binding_constraint(plant, small_design):
    grid = [r.point for r in small_design.table.rows]
    spec = PIDSpec(margins=MarginSpec(pm_min_deg=88.0), derivative_filter_samples=(1.0,), n_frequencies=200,
                   min_crossover_hz=20.0, max_iterations=30)
    with pytest.raises(SpecInfeasible, match=r"PM binds at .* W/m2, .* V") as err:
        design_pid(plant, spec, grid=grid)
    assert err.value.binding and "crossover" in str(err.value)


def test_empty_grid_is_an_error(plant):
    spec = PIDSpec(irradiances=(200.0,), v_refs=(300.0,), load_factors=(1.0,))
    with pytest.raises(ParameterError, match="no feasible operating point"):
        design_pid(plant, spec)
    with pytest.raises(ParameterError, match="empty"):
        design_pid(plant, spec, grid=[])


def test_spec_file(tmp_path):
    spec = load_spec("workbench/data/designs/pid_spec.toml")
    assert spec.margins == MarginSpec(45.0, 6.0, 1.7, 1.3) and spec.slew_V_per_s == 1500.0
    assert spec.setpoint_weight is None  # "auto"
    bad = tmp_path / "bad.toml"
    bad.write_text("[margins]\nphase_margin = 45\n")
    with pytest.raises(ModelFileError, match="unknown key"):
        load_spec(bad)
    bad.write_text("[margins]\nms_max = 0.5\n")
    with pytest.raises(ParameterError, match="ms_max"):
        load_spec(bad)


def test_cli_tune_pid_json(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text("[envelope]\nirradiance_W_m2 = [1000.0]\nv_ref_V = [250.0]\nload_factor = [1.0]\n"
                    "[controller]\nderivative_filter_samples = [1.0]\n[solver]\nn_frequencies = 200\n")
    assert cli_main(["tune-pid", "--spec", str(spec), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["worst_phase_margin_deg"] >= 45.0 and data["worst_ms"] <= 1.7 + 1e-6 and data["ki"] > 0
    spec.write_text("[margins]\nms_max = 1.01\n[requirement]\nmin_crossover_hz = 5.0\n[envelope]\nirradiance_W_m2 = [1000.0]\nv_ref_V = [250.0]\n"
                    "load_factor = [1.0]\n[controller]\nderivative_filter_samples = [1.0]\n[solver]\nn_frequencies = 200\n")
    assert cli_main(["tune-pid", "--spec", str(spec), "--json"]) == 2
    assert "Ms binds at 1000 W/m2, 250 V, 1x load" in capsys.readouterr().err


def test_amigo_baseline_is_robust_but_slow(plant, small_design):
    g, fit = amigo_baseline(plant)
    assert fit["T_s"] > 0 and fit["L_s"] > 0
    m = margins(loop_model(linearise(plant, 1000.0, 250.0), pid_feedback_tf(g, T), f_sw_hz=F_SW))
    assert m.stable and m.pm_deg > 45 and m.w_gc_rad_s < 0.2 * small_design.table.worst()["slowest_crossover_rad_s"]


# -- against the plant ---------------------------------------------------------------------------

def test_discrete_pid_reproduces_linear_step_on_averaged_model(plant, small_design):
    g = small_design.gains
    for G, v in ((1000.0, 250.0), (600.0, 200.0)):
        lin = linearise(plant, G, v)
        t, y, u = linear_step_response(lin, g, F_SW, step_V=0.5, t_end=0.015)
        pid = DiscretePID(g, f_sw_hz=F_SW, d_min=0.0, d_max=0.8)
        run = simulate_averaged(plant, pid, t_end=0.0172, irradiance=G, v_ref=Profile.steps(v, [(0.002, v + 0.5)]),
                                x0=lin.op.x, duty0=lin.op.duty)
        k0 = 60
        dv = run.v_out_V[k0:k0 + t.size] - lin.op.v_out_V
        du = run.duty[k0 + 1:k0 + t.size] - lin.op.duty  # applied one period after it is computed
        assert np.max(np.abs(dv - y)) < 0.01 * 0.5  # 1 % of the step: the plant's curvature
        assert np.max(np.abs(du - u[:-1])) < 0.02 * np.max(np.abs(u))


def _switched(plant, controller, G, v_ref, t_end):
    from workbench.sim.switched import simulate

    op = operating_point(plant, 1000.0, 250.0)
    return simulate(plant, controller, t_end=t_end, irradiance=G, v_ref=v_ref, x0="pss", duty0=op.duty,
                    record_raw=False).period


def test_anti_windup_keeps_pv_voltage_when_power_limited(plant):
    """500 W/m2, 250 V is power-limited: the guard keeps v_pv near V_mp; without it the PV collapses."""
    G = Profile.steps(1000.0, [(0.01, 500.0)])
    v_mp = characteristic(plant.pv, 500.0, plant.load.temperature_C).v_mp_V
    reach = operating_point(plant, 500.0, 250.0)
    assert not reach.feasible
    p = _switched(plant, designed_pid(plant), G, 250.0, 0.16)
    after = p.t_s > 0.01
    assert np.min(p.v_pv_V[after]) > 0.8 * v_mp
    assert np.max(p.duty) < reach.duty + 0.05
    tail = p.t_s > 0.14
    assert np.mean(p.v_out_V[tail]) == pytest.approx(reach.v_out_max_V, rel=0.02)
    q = _switched(plant, designed_pid(plant, guard=False), G, 250.0, 0.16)
    assert np.mean(q.v_pv_V[q.t_s > 0.14]) < 0.5 * v_mp and np.max(q.duty) == plant.converter.d_max


def test_reference_steps_on_switched_simulation_meet_targets(plant):
    """Scenario B's steps (250 -> 200 -> 220 V at 1000 W/m2), shortened: the issue's targets."""
    p = _switched(plant, designed_pid(plant), 1000.0, Profile.steps(250.0, [(0.01, 200.0), (0.09, 220.0)]), 0.17)
    for t0, t1, v in ((0.01, 0.09, 200.0), (0.09, 0.1699, 220.0)):
        m = segment_metrics(p.t_s, p.v_out_V, t_start=t0, t_end=t1, v_ref=v, min_dwell_s=0.02)
        assert m.settled and m.settling_time_s < 0.05
        assert m.overshoot_pct < 5.0 and m.steady_state_error_V < 0.5


def test_a_falling_ramp_waits_for_the_output():
    """With lead_V the rate-limited reference never runs more than lead_V below an output that cannot
    follow it (the output here is held: a load that cannot discharge Co); without, it runs away."""
    for lead, expect_gap in ((4.0, 4.0), (None, 100.0)):
        g = PIDGains(kp=0.02, ki=6.5, kd=0.0, tf_s=T, slew_V_per_s=1500.0, lead_V=lead)
        pid = DiscretePID(g, f_sw_hz=F_SW, d_min=0.0, d_max=0.8)
        pid.reset(meas(v_ref=250.0, v_out=250.0), 0.5)
        for k in range(3000):  # 0.1 s at 1.5 kV/s would take the ramp 150 V down
            pid.step(meas(t=k * T, v_ref=150.0, v_out=250.0))
        assert 250.0 - pid._r == pytest.approx(expect_gap, abs=1e-9)
    with pytest.raises(ParameterError, match="lead_V"):
        PIDGains(kp=0.02, ki=1.0, lead_V=-1.0)


def test_discharge_mode_law_entry_and_exit():
    """Hand-checked law: entering, the duty is ideal_duty(v_ref / v_pv) plus the entry offset from the
    ideal duty at the output; the integrator tracks it, so the loop takes over from that duty."""
    from workbench.model.operating import ideal_duty

    g = PIDGains(kp=0.02, ki=6.5, kd=0.0, tf_s=T, b=0.4, slew_V_per_s=1500.0, lead_V=4.0, discharge_V=10.0)
    pid = DiscretePID(g, f_sw_hz=F_SW, d_min=0.0, d_max=0.8)
    pid.reset(meas(v_ref=296.0, v_out=296.0, v_pv=30.0), 0.62)
    delta = 0.62 - ideal_duty(296.0 / 30.0)
    u = pid.step(meas(t=0.0, v_ref=152.0, v_out=296.0, v_pv=30.0))
    assert u == pytest.approx(ideal_duty(152.0 / 30.0) + delta, abs=1e-12)
    u = pid.step(meas(t=T, v_ref=152.0, v_out=250.0, v_pv=36.0))  # the module unloads: v_pv rises
    assert u == pytest.approx(ideal_duty(152.0 / 36.0) + delta, abs=1e-12)
    u_mode = pid.step(meas(t=2 * T, v_ref=152.0, v_out=157.0, v_pv=33.0))  # still 5 V > lead_V above
    assert pid._discharging
    u = pid.step(meas(t=3 * T, v_ref=152.0, v_out=155.0, v_pv=33.0))  # within lead_V: the loop takes over
    assert not pid._discharging
    e = 152.0 - 155.0
    assert u == pytest.approx(u_mode + g.kp * (g.b * 152.0 - 155.0) - g.kp * (g.b * 152.0 - 157.0)
                              + g.ki * T * e, abs=1e-12)
    with pytest.raises(ParameterError, match="discharge_V"):
        PIDGains(kp=0.02, ki=1.0, discharge_V=0.0)


def test_discharge_mode_ends_when_the_output_stops_falling():
    """The feedforward duty of the discharge mode carries the entry offset from the ideal duty (the
    losses at the entry's current); where the losses at the new reference are smaller the output
    stops above the exit threshold (a search on a 4 mH / 330 uF / 25 kHz converter found it holding
    9 V above 199.5 V for good).  The mode ends once the output has not fallen to a new low for
    DISCHARGE_STALL_S, and the loop takes over bumplessly; before that the mode holds."""
    from workbench.controllers.pid import DISCHARGE_STALL_S

    g = PIDGains(kp=0.02, ki=6.5, kd=0.0, tf_s=T, b=0.4, slew_V_per_s=1500.0, lead_V=4.0, discharge_V=10.0)
    pid = DiscretePID(g, f_sw_hz=F_SW, d_min=0.0, d_max=0.8)
    pid.reset(meas(v_ref=250.0, v_out=250.0, v_pv=30.0), 0.55)
    pid.step(meas(t=0.0, v_ref=199.5, v_out=250.0, v_pv=30.0))
    k = 1
    for y in np.linspace(249.0, 209.0, 100):  # falling: the mode holds
        pid.step(meas(t=k * T, v_ref=199.5, v_out=float(y), v_pv=36.0))
        k += 1
        assert pid._discharging
    n = round(DISCHARGE_STALL_S * F_SW)
    for j in range(n):  # stalled 9.5 V above the reference, 5.5 V above the exit: still the mode
        y_last = 209.0 + 0.01 * (j % 2)
        pid.step(meas(t=k * T, v_ref=199.5, v_out=y_last, v_pv=36.0))
        k += 1
        assert pid._discharging, j
    u0 = pid._u_applied
    u = pid.step(meas(t=k * T, v_ref=199.5, v_out=209.0, v_pv=36.0))
    assert not pid._discharging and pid._r == 199.5
    # bumpless: the integrator tracked u0, so only the output's last move and one integration step
    assert u == pytest.approx(u0 + g.kp * (y_last - 209.0) + g.ki * T * (199.5 - 209.0), abs=1e-12)


def test_discharge_mode_settles_a_large_down_step_near_the_physical_bound(plant):
    """296 -> 152 V at 1000 W/m2, nominal load, on the switched simulation: with the discharge mode the
    output settles within 1.5x the discharge-through-the-load bound R Co ln(v1 / (1.02 v2)) and without
    undershoot beyond 5 %; the rate-limited ramp alone (the previous law) takes far longer (about
    0.19 s with the PID bounded at the Nyquist frequency, 0.14 s before)."""
    from workbench.sim.switched import simulate
    from workbench.study.bounds import discharge_time_bound

    op = operating_point(plant, 1000.0, 296.0)
    bound = discharge_time_bound(296.0, 1.02 * 152.0, plant.load.R_load, plant.converter.Co)
    ts = {}
    for dv in (10.0, None):
        ctrl = designed_pid(plant, discharge_V=dv, slew_up_V_per_s=4500.0)
        p = simulate(plant, ctrl, t_end=0.3, irradiance=1000.0, v_ref=Profile.steps(296.0, [(0.01, 152.0)]),
                     x0="pss", duty0=op.duty, record_raw=False).period
        m = segment_metrics(p.t_s, p.v_out_V, t_start=0.01, t_end=0.2999, v_ref=152.0, min_dwell_s=0.02)
        assert m.settled and m.overshoot_V < 0.05 * 152.0
        ts[dv] = m.settling_time_s
    assert ts[10.0] < 1.5 * bound
    assert ts[None] > ts[10.0] + 0.02


def test_design_bounds_the_gain_at_the_nyquist_frequency(plant, small_design):
    """``max_hf_gain_per_V`` bounds |C(z = -1)| (python-control's evaluation of the designed law);
    the unbounded small design is above the bound, and the committed design meets its spec's."""
    spec = PIDSpec(margins=MarginSpec(45.0, 6.0, 1.7, 1.3), irradiances=(600.0, 1000.0), v_refs=(200.0, 300.0),
                   load_factors=(1.0,), derivative_filter_samples=(1.0, 4.0), n_frequencies=300,
                   min_crossover_hz=5.0, max_hf_gain_per_V=0.15)
    d = design_pid(plant, spec)

    def nyquist_gain(gains):
        return abs(complex(pid_feedback_tf(gains, T)(-1.0)))

    assert nyquist_gain(small_design.gains) > 0.15
    assert nyquist_gain(d.gains) <= 0.15 * (1 + 1e-6)
    committed = load_spec("workbench/data/designs/pid_spec.toml").max_hf_gain_per_V
    assert committed is not None and nyquist_gain(designed_pid(plant).gains) <= committed * (1 + 1e-6)


def test_tradeoff_rows_on_worker_processes_equal_serial(plant):
    """The trade-off designs through the executor (two local worker processes): the same rows as
    one after the other here, a shared spec designed once; a bad worker count is refused first."""
    from workbench.tuning.pid_design import tradeoff

    spec = PIDSpec(margins=MarginSpec(45.0, 6.0, 1.7, 1.3), irradiances=(600.0, 1000.0), v_refs=(200.0, 300.0),
                   load_factors=(1.0,), derivative_filter_samples=(1.0,), n_frequencies=200)
    specs = [MarginSpec(40.0, 6.0, 1.7, 1.3), MarginSpec(50.0, 6.0, 1.7, 1.3), MarginSpec(60.0, 6.0, 1.7, 1.3),
             MarginSpec(40.0, 6.0, 1.7, 1.3)]
    serial = tradeoff(plant, spec, specs)
    memo: dict = {}
    par = tradeoff(plant, spec, specs, workers=2, memo=memo)
    assert par == serial and len(memo) == 3  # the repeated spec once
    assert not any(r["infeasible"] for r in serial) and serial[0]["ki"] != serial[1]["ki"] != serial[2]["ki"]
    with pytest.raises(ParameterError, match="workers"):
        tradeoff(plant, spec, specs, workers=0)
