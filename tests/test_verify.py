"""Verification harness: closed-loop smoke runs, power-limit judgement, the switched AC sweep."""

import json

import numpy as np
import pytest

from workbench.cli.main import main
from workbench.sim.frequency_response import switched_frequency_response, zoh_response
from workbench.study.scenarios import load_scenario
from workbench.study.verify import verify


@pytest.fixture(scope="module")
def run_c(plant):
    return verify(plant, "paper-c", "pi")


def test_verify_cli_writes_waveform_and_metrics(tmp_path, capsys):
    out = tmp_path / "a"
    assert main(["verify", "--scenario", "paper-a", "--controller", "pi", "--out", str(out), "--json"]) == 0
    header = (out / "waveform.csv").read_text().splitlines()[0].split(",")
    assert header[:6] == ["t_s", "v_ref_V", "v_out_V", "v_pv_V", "irradiance_W_m2", "duty"]
    segs = json.loads((out / "metrics.json").read_text())
    keys = {"t_start_s", "t_end_s", "v_ref_V", "irradiance_W_m2", "feasible", "rise_time_s", "overshoot_pct",
            "overshoot_V", "settling_time_s", "settled", "steady_state_error_V"}
    assert len(segs) == 1 and keys <= set(segs[0])
    s = segs[0]
    assert s["feasible"] and s["settled"] and s["steady_state_error_V"] < 0.5
    assert 0.02 < s["rise_time_s"] < 0.3  # start-up: the PI is slow but gets there


def test_power_limited_segment_is_judged_on_the_reachable_voltage(run_c, plant):
    seg = run_c.segments[1]
    assert seg.metrics.irradiance_W_m2 == 500.0
    assert not seg.metrics.feasible and seg.reason_infeasible == "power_limit"
    assert seg.v_reachable_V == pytest.approx(243.1, abs=0.5)
    assert seg.metrics.v_target_V == pytest.approx(seg.v_reachable_V)
    # the simple PI's integrator drives the duty to its limit: the PV voltage collapses, and the
    # harness says so (the optimised PID's anti-windup must prevent it)
    assert seg.pv_collapsed
    assert seg.v_pv_tail_V < 0.7 * seg.v_mp_V


def test_all_paper_scenarios_run_with_pi(plant, run_c):
    for name in ("paper-b", "paper-d"):
        v = verify(plant, name, "pi")
        assert len(v.segments) == len(load_scenario(name).segments)
        assert all(s.metrics.settled for s in v.segments)  # all feasible, the PI settles each
    assert len(run_c.segments) == 3


def test_unknown_names_exit_2(tmp_path, capsys):
    assert main(["verify", "--scenario", "paper-z", "--controller", "pi", "--out", str(tmp_path)]) == 2
    assert "known: paper-a" in capsys.readouterr().err
    assert main(["verify", "--scenario", "paper-a", "--controller", "nope", "--out", str(tmp_path)]) == 2
    assert "known:" in capsys.readouterr().err and not list(tmp_path.iterdir())


def test_nan_controller_stops_with_time_and_state(plant):
    from workbench.core.errors import SimulationDiverged

    class Bad:
        initial_duty = 0.3

        def reset(self, m, d):
            pass

        def step(self, m):
            return float("nan") if m.t_s > 1e-3 else 0.3

    with pytest.raises(SimulationDiverged, match=r"t = 0\.001"):
        verify(plant, "paper-a", Bad())


def test_zoh_phase():
    T = 1 / 30e3
    w = 2 * np.pi * 3e3
    assert np.degrees(np.angle(zoh_response([w], T)))[0] == pytest.approx(-18.0, abs=1e-9)


def test_switched_frequency_response_matches_averaged_with_hold(plant):
    """10 Hz to f_sw/10 at the nominal point: within 1 dB and 5 deg of the averaged model x ZOH."""
    sweep = switched_frequency_response(plant, 1000.0, 250.0, [10.0, 60.0, 216.0, 500.0, 1500.0, 3000.0],
                                        settle_s=0.1, min_window_s=0.02)
    assert np.all(np.abs(sweep.error_db) < 1.0)
    assert np.all(np.abs(sweep.error_deg) < 5.0)
    # the hold matters: without it the phase at 3 kHz would be off by about 18 deg
    raw = np.degrees(np.angle(sweep.switched[-1] / sweep.averaged[-1]))
    assert raw == pytest.approx(-18.0, abs=3.0)


def _steady_scenario(tmp_path, v_ref=250.0, irradiance=1000.0, temperature=25.0, t_end=0.1):
    p = tmp_path / "steady.toml"
    p.write_text(f'[scenario]\nt_end_s = {t_end}\nstart = "steady"\ntemperature_C = {temperature}\n\n'
                 f'[[segments]]\nt_start_s = 0.0\nv_ref_V = {v_ref}\nirradiance_W_m2 = {irradiance}\n')
    return load_scenario(str(p))


@pytest.mark.parametrize("controller", ["pid", "ann-improved", "pi"])
def test_steady_start_begins_at_the_reference(tmp_path, plant, controller):
    """``start = "steady"``: the periodic steady state at the first segment's operating point, the
    controller reset bumplessly there: no start-up, the output stays at the reference."""
    from workbench.model.operating import operating_point
    from workbench.study.scenarios import scenario_start

    scn = _steady_scenario(tmp_path)
    start = scenario_start(plant, scn)
    duty0 = start.duty0
    op = operating_point(plant, 1000.0, 250.0)
    assert start.x0 == "pss" and duty0 == pytest.approx(op.duty, abs=1e-12)
    v = verify(plant, scn, controller)
    p = v.result.period
    assert p.v_out_V[0] == pytest.approx(250.0, rel=0.01)      # the first period is already at the reference
    assert p.duty[0] == pytest.approx(duty0, abs=1e-12)        # the duty applied before the first output
    assert np.max(np.abs(p.v_out_V - 250.0)) < 0.02 * 250.0     # it never leaves the 2 % band
    m = v.segments[0].metrics
    assert m.settled and m.steady_state_error_V < 0.5


def test_steady_start_at_a_power_limited_reference_starts_at_the_reachable_voltage(tmp_path, plant):
    scn = _steady_scenario(tmp_path, v_ref=250.0, irradiance=500.0)
    v = verify(plant, scn, "pid")
    seg = v.segments[0]
    assert not seg.metrics.feasible
    assert v.result.period.v_out_V[0] == pytest.approx(seg.v_reachable_V, rel=0.01)
