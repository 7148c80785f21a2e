"""Closed-loop co-simulation on ngspice (libngspice through ctypes) against the switched simulator.

The ngspice runs are marked ``ngspice`` and skipped when libngspice is not installed.  The ideal
device level runs with c_oss = 10 pF (the switched model has no switch capacitance).
"""

import csv
import json
import math

import numpy as np
import pytest

from workbench.cli.main import main as cli_main
from workbench.controllers.pi import SimplePI
from workbench.core.errors import ExternalToolMissing, ParameterError, SimulationDiverged
from workbench.model.operating import operating_point
from workbench.sim.interface import ConstantDuty
from workbench.sim.profiles import Profile
from workbench.sim.switched import periodic_steady_state, simulate
from workbench.spice import libngspice
from workbench.spice.netlist import netlist
from workbench.spice.ngspice import run_transient
from workbench.study.cosim import cosim_scenario, cosimulate, truncate_scenario
from workbench.study.scenarios import load_scenario
from workbench.study.verify import WAVEFORM_COLUMNS, verify


def needs_lib(test):
    """Mark a test as an ngspice run (CI installs libngspice0: a missing library fails loudly)."""
    return pytest.mark.ngspice(test)


@pytest.fixture(scope="module")
def plant10p(plant):
    return plant.with_converter(c_oss=10e-12)


class StepDuty:
    """Open loop through the controller interface: duty d1, then d2 from the sample at t_step."""

    def __init__(self, d1, d2, t_step):
        self.d1, self.d2, self.t_step = d1, d2, t_step
        self.initial_duty = d1
        self.times = []

    def reset(self, m, duty0):
        self.times = []

    def step(self, m):
        self.times.append(m.t_s)
        return self.d2 if m.t_s >= self.t_step - 1e-12 else self.d1


def _on_fraction(t, i, T, n):
    """Per period: the fraction of time in which i rises (L1 charges only while the switches are on)."""
    di = np.diff(i)
    dt = np.diff(t)
    k = np.floor(t[:-1] / T + 1e-9).astype(int)
    rising = np.bincount(k, weights=np.where(di > 0, dt, 0.0), minlength=n)[:n]
    return rising / T


# ---------------------------------------------------------------- netlist text (no ngspice)

def test_external_gate_and_pwl_sources_in_the_netlist(plant):
    text = netlist(plant, duty=0.5, irradiance=1000.0, t_end=1e-3, gate="external",
                   irradiance_pwl=([0.0, 1e-3, 1.001e-3], [1000.0, 1000.0, 500.0]),
                   load_pwl=([0.0, 1e-3], [445.0, 300.0]))
    lines = text.splitlines()
    assert "VGATE gate 0 external" in lines and "PULSE" not in text
    il = next(ln for ln in lines if ln.startswith("IL "))
    p1, p2 = plant.pv.at(1000.0, 25.0), plant.pv.at(500.0, 25.0)
    assert f"{p1.i_l:.12g}" in il and f"{p2.i_l:.12g}" in il
    gsh = next(ln for ln in lines if ln.startswith("VGSH"))
    assert f"{1 / p2.r_sh:.12g}" in gsh
    assert "BSH j neg I = v(j,neg) * v(gsh)" in lines and "BLOAD o r I = v(o,r) * v(gload)" in lines
    assert not any(ln.startswith("RLOAD") for ln in lines)
    spice = netlist(plant, duty=0.5, irradiance=1000.0, t_end=1e-3, gate="external", devices="spice")
    assert "VGATE gate 0 external" in spice and "EG3 g3d r gate 0 1" in spice and "PULSE" not in spice
    with pytest.raises(ParameterError, match="gate"):
        netlist(plant, duty=0.5, irradiance=1000.0, t_end=1e-3, gate="pwm")
    with pytest.raises(ParameterError, match="increasing"):
        netlist(plant, duty=0.5, irradiance=1000.0, t_end=1e-3, irradiance_pwl=([0.0, 0.0], [1000.0, 500.0]))


def test_truncate_scenario_keeps_the_segments_before_the_cut():
    scn = load_scenario("paper-b")
    cut = truncate_scenario(scn, 0.7)
    assert cut.t_end_s == 0.7 and len(cut.segments) == 2
    assert truncate_scenario(scn, 5.0) is scn


# ---------------------------------------------------------------- the mechanism

@pytest.mark.ngspice
@needs_lib
def test_external_gate_reproduces_the_pulse_gate(plant10p):
    """Constant duty through the external source and breakpoints = ngspice batch with the PULSE gate."""
    x0 = periodic_steady_state(plant10p, 0.5, 1000.0)
    t_end = 100 * plant10p.converter.t_sw
    ref = run_transient(netlist(plant10p, duty=0.5, irradiance=1000.0, t_end=t_end, x0=x0),
                        vectors=("v_out", "v_pv", "i_L1"))
    res = cosimulate(plant10p, ConstantDuty(0.5), t_end=t_end, irradiance=1000.0, x0=x0, duty0=0.5)
    assert res.n_points == pytest.approx(ref.t_s.size, rel=0.01)
    for name, avg in (("v_out", res.period.v_out_V), ("v_pv", res.period.v_pv_V), ("i_L1", res.period.state("i_L1"))):
        assert avg.mean() == pytest.approx(ref.mean(name, last=1.0), rel=1e-6), name


@needs_lib
def test_the_duty_changes_between_periods(plant10p):
    T = plant10p.converter.t_sw
    n = 60
    ctrl = StepDuty(0.53, 0.45, 30 * T)
    res = cosimulate(plant10p, ctrl, t_end=n * T, irradiance=1000.0, x0="pss", keep_waveforms=True)
    assert ctrl.times == pytest.approx(list(np.arange(n) * T), abs=1e-15)  # one sample per period start
    expect = np.where(np.arange(n) <= 30, 0.53, 0.45)  # the sample at period 30 applies from 31
    assert res.period.duty == pytest.approx(expect)
    assert res.late_samples == 0
    w = res.waveforms
    frac = _on_fraction(w.t_s, w["i_L1"], T, n)
    assert frac[1:31] == pytest.approx(0.53, abs=0.01)
    assert frac[31:] == pytest.approx(0.45, abs=0.01)
    sw = simulate(plant10p, StepDuty(0.53, 0.45, 30 * T), t_end=n * T, irradiance=1000.0, x0="pss")
    assert res.period.state("i_L1") == pytest.approx(sw.period.state("i_L1"), rel=5e-3)
    assert res.period.v_out_V == pytest.approx(sw.period.v_out_V, rel=1e-3)


@needs_lib
def test_irradiance_and_load_steps_follow_the_switched_simulation(plant10p):
    T = plant10p.converter.t_sw
    kw = dict(t_end=240 * T, irradiance=Profile.steps(1000.0, [(60 * T, 600.0)]),
              load=Profile.steps(445.0, [(150 * T, 300.0)]), x0="pss", duty0=0.5)
    res = cosimulate(plant10p, ConstantDuty(0.5), **kw)
    sw = simulate(plant10p, ConstantDuty(0.5), **kw)
    assert res.period.irradiance_W_m2[59:61] == pytest.approx([1000.0, 600.0])
    assert res.period.load_ohm[149:151] == pytest.approx([445.0, 300.0])
    for name in ("v_out_V", "v_pv_V", "i_pv_A"):
        assert getattr(res.period, name) == pytest.approx(getattr(sw.period, name), rel=2e-3), name
    assert res.period.v_pv_V[100] < res.period.v_pv_V[50] - 0.3  # the step did reach the module


SCENARIO = """
[meta]
name = "cosim-short"
description = "steady at 250 V, Vref 240 V at 20 ms, 800 W/m2 at 40 ms"
[scenario]
t_end_s = 0.06
start = "steady"
[[segments]]
t_start_s = 0.0
v_ref_V = 250.0
irradiance_W_m2 = 1000.0
[[segments]]
t_start_s = 0.02
v_ref_V = 240.0
irradiance_W_m2 = 1000.0
[[segments]]
t_start_s = 0.04
v_ref_V = 240.0
irradiance_W_m2 = 800.0
"""


@needs_lib
def test_pi_closed_loop_agrees_with_the_switched_simulation(plant10p, tmp_path):
    path = tmp_path / "cosim-short.toml"
    path.write_text(SCENARIO)
    c = plant10p.converter
    d0 = operating_point(plant10p, 1000.0, 250.0).duty

    def pi():
        return SimplePI(1e-4, 0.05, d_min=c.d_min, d_max=c.d_max, duty0=d0)

    sw = verify(plant10p, str(path), pi(), controller_name="pi")
    co = cosim_scenario(plant10p, str(path), pi(), controller_name="pi")
    a, b = sw.result.period, co.result.period
    assert b.t_s == pytest.approx(a.t_s)
    # measured: 3e-5 relative in v_out and v_pv, 1e-5 in the duty
    assert b.v_out_V == pytest.approx(a.v_out_V, rel=1e-3)
    assert b.v_pv_V == pytest.approx(a.v_pv_V, rel=1e-3)
    assert b.duty == pytest.approx(a.duty, abs=1e-4)
    assert b.state("i_L1") == pytest.approx(a.state("i_L1"), rel=5e-3)
    assert b.irradiance_W_m2 == pytest.approx(a.irradiance_W_m2)
    # the loop did move: the reference and irradiance steps show in v_out and the duty
    assert a.v_out_V[-1] == pytest.approx(240.0, abs=3.0) and abs(b.duty[-1] - b.duty[0]) > 0.005
    for s1, s2 in zip(sw.segments, co.segments):
        assert s2.metrics.steady_state_error_V == pytest.approx(s1.metrics.steady_state_error_V, abs=0.05)
    wf, mj = co.write(tmp_path / "out")
    with open(wf) as fh:
        assert tuple(next(csv.reader(fh))) == WAVEFORM_COLUMNS
    assert len(json.loads(mj.read_text())) == 3


@needs_lib
def test_device_level_closes_the_loop(plant):
    c = plant.converter
    d0 = operating_point(plant, 1000.0, 250.0).duty
    kw = dict(t_end=0.006, irradiance=1000.0, v_ref=250.0, x0="pss")
    res = cosimulate(plant, SimplePI(1e-4, 0.05, d_min=c.d_min, d_max=c.d_max, duty0=d0), devices="spice", **kw)
    sw = simulate(plant, SimplePI(1e-4, 0.05, d_min=c.d_min, d_max=c.d_max, duty0=d0), **kw)
    assert res.devices == "spice" and res.late_samples == 0
    # MUR840/VDMOS models against the workbench's element models: close, not equal
    assert res.period.v_out_V[-20:].mean() == pytest.approx(sw.period.v_out_V[-20:].mean(), rel=0.03)
    assert np.all(np.isfinite(res.period.x))


# ---------------------------------------------------------------- bad input

class Boom:
    initial_duty = 0.5

    def reset(self, m, duty0):
        pass

    def step(self, m):
        if m.t_s > 10e-5:
            raise RuntimeError("controller failed")
        return 0.5


class NaNDuty(Boom):
    def step(self, m):
        return math.nan if m.t_s > 10e-5 else 0.5


@needs_lib
def test_controller_failures_stop_the_run(plant10p):
    kw = dict(t_end=0.002, irradiance=1000.0, x0="pss")
    with pytest.raises(RuntimeError, match="controller failed"):
        cosimulate(plant10p, Boom(), **kw)
    with pytest.raises(SimulationDiverged, match="duty = nan"):
        cosimulate(plant10p, NaNDuty(), **kw)
    # the library is usable afterwards
    res = cosimulate(plant10p, ConstantDuty(0.5), t_end=10 * plant10p.converter.t_sw, irradiance=1000.0)
    assert res.period.t_s.size == 10


@needs_lib
def test_cli_failure_writes_nothing(tmp_path, monkeypatch):
    from workbench.study import registry

    monkeypatch.setattr(registry, "make_controller", lambda name, plant, **kw: Boom())
    out = tmp_path / "out"
    with pytest.raises(RuntimeError):
        cli_main(["cosim", "--scenario", "paper-b", "--controller", "boom", "--out", str(out), "--t-end", "0.002"])
    assert not out.exists()


@needs_lib
def test_nonconvergence_names_the_time():

    class NaNSource(libngspice.Client):
        def vsrc(self, name, t):
            return math.nan if t > 5e-6 else 1.0

    ng = libngspice.shared()
    ng.load("* nan\nV1 1 0 external\nR1 1 2 1k\nC1 2 0 1n\n.tran 1u 20u uic\n.end\n")
    with pytest.raises(SimulationDiverged, match=r"(?i)timestep too small; time = 5"):
        ng.run(NaNSource())


def test_missing_libngspice_says_how_to_install(plant10p, monkeypatch, tmp_path):
    with pytest.raises(ExternalToolMissing, match="apt-get install -y libngspice0"):
        libngspice.NgSpiceShared(str(tmp_path / "libngspice.so.0"))
    monkeypatch.setattr(libngspice, "_SHARED", None)
    monkeypatch.setenv(libngspice.LIB_ENV, str(tmp_path / "nothing.so"))
    with pytest.raises(ExternalToolMissing, match="apt-get install -y libngspice0"):
        cosimulate(plant10p, ConstantDuty(0.5), t_end=1e-4, irradiance=1000.0)


@needs_lib
def test_cli_cosim_writes_what_verify_writes(tmp_path):
    out = tmp_path / "b"
    rc = cli_main(["cosim", "--scenario", "paper-b", "--controller", "pi", "--out", str(out), "--t-end", "0.004",
                   "--c-oss", "1e-11", "--json"])
    assert rc == 0
    assert {p.name for p in out.iterdir()} >= {"waveform.csv", "metrics.json", "cosim.json", "netlist.cir"}
    info = json.loads((out / "cosim.json").read_text())
    assert info["devices"] == "ideal" and info["simulated_s_per_wall_s"] > 0
    with open(out / "waveform.csv") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == WAVEFORM_COLUMNS and len(rows) == 1 + 120
