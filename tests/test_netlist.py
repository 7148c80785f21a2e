"""SPICE netlist of the converter and the ngspice runner.

The ngspice runs (marked ``ngspice``, skipped when the binary is missing) check that the netlist
is the workbench's circuit: the PV subcircuit's DC sweep against :func:`workbench.model.pv.current`,
the piecewise-linear diode construction against ``v_f + r_d i``, and a transient at the nominal
point against the averaged steady state.
"""

import re

import numpy as np
import pytest

from workbench.core.errors import ExternalToolMissing, ParameterError, SimulationDiverged
from workbench.model.operating import steady_state_at_duty
from workbench.model.pv import current, open_circuit_voltage
from workbench.spice.netlist import GATE_EDGE_S, IRFP264_MODEL, STANDARD_VECTORS, netlist
from workbench.spice.ngspice import TransientResult, diode_iv_sweep, parse_raw, pv_iv_sweep, run_dc, run_transient


def needs_ngspice(test):
    """Mark a test as an ngspice run (CI installs ngspice: a missing binary fails loudly)."""
    return pytest.mark.ngspice(test)


NOMINAL = dict(duty=0.53, irradiance=1000.0)


def _spice_numbers(line):
    return [float(v) for v in re.findall(r"[-+]?\d*\.?\d+(?:e[-+]?\d+)?", line)]


# ---------------------------------------------------------------- netlist text (no ngspice)

def test_netlist_is_the_topology_with_the_plant_values(plant):
    c = plant.converter
    x0 = [36.9, 3.86, 76.8, 1.19, 1.19, 248.0]
    text = netlist(plant, **NOMINAL, t_end=0.02, x0=x0)
    lines = text.splitlines()
    assert lines[0].startswith("*") and plant.name in lines[0]  # title line, also a comment
    assert "D = 0.53" in text and "1000 W/m2" in text and "445 ohm" in text
    elements = {ln.split()[0]: ln.split()[1:] for ln in lines
                if ln and ln[0].isalpha() and not ln.startswith(("DJ", "VF", "RD", "IL", "RS"))}
    expect = {  # element: (node+, node-, value) — the nodes of workbench/topology.py
        "L1": ("p", "xl1", c.L1), "RL1": ("xl1", "s", c.r_L1),
        "L2": ("c", "xl2", c.L2), "RL2": ("xl2", "a", c.r_L2),
        "L3": ("r", "xl3", c.L3), "RL3": ("xl3", "0", c.r_L3),
        "CIN": ("xcin", "0", c.Cin), "RCIN": ("p", "xcin", c.esr_Cin),
        "C1": ("xc1", "0", c.C1), "RC1": ("c", "xc1", c.esr_C1),
        "CO": ("xco", "r", c.Co), "RCO": ("o", "xco", c.esr_Co),
        "RLOAD": ("o", "r", plant.load.R_load),
        "COSS1": ("s", "0", c.c_oss), "COSS2": ("a", "0", c.c_oss), "COSS3": ("c", "r", c.c_oss),
    }
    for name, (n1, n2, value) in expect.items():
        assert elements[name][:2] == [n1, n2], name
        assert float(elements[name][2]) == pytest.approx(value, rel=1e-11), name
    assert elements["S1"][:2] == ["s", "0"] and elements["S2"][:2] == ["a", "0"]
    assert elements["S3"][:2] == ["c", "r"]  # drain c, source r
    assert elements["XD1"] == ["s", "c", "DPWL"] and elements["XDO"] == ["a", "o", "DPWL"]
    assert elements["XPV"] == ["p", "0", "PVMOD"]
    # initial conditions: capacitor voltages behind the ESR, inductor currents
    for name, k in (("CIN", 0), ("L1", 1), ("C1", 2), ("L2", 3), ("L3", 4), ("CO", 5)):
        assert float(elements[name][3].split("=")[1]) == pytest.approx(x0[k], rel=1e-11), name
    assert f"RON={c.r_ds_on:.12g}" in text
    tran = next(ln for ln in lines if ln.startswith(".tran"))
    assert tran.endswith("UIC") and _spice_numbers(tran)[3] == pytest.approx(c.t_sw / 200)
    assert "method=gear" in text and "reltol=1e-3" in text and "TEMP=25 TNOM=25" in text
    assert text.rstrip().endswith(".end") and ".control" not in text


@pytest.mark.parametrize("duty", [0.1, 0.53, 0.9])
def test_gate_pulse_has_the_exact_duty(plant, duty):
    text = netlist(plant, duty=duty, irradiance=1000.0, t_end=1e-3)
    pulse = next(ln for ln in text.splitlines() if ln.startswith("VGATE"))
    v1, v2, td, tr, tf, pw, per = _spice_numbers(pulse.split("PULSE", 1)[1])
    t_sw = plant.converter.t_sw
    assert (v1, v2) == (10.0, 0.0) and tr == tf == GATE_EDGE_S and per == pytest.approx(t_sw, rel=1e-11)
    assert td + tr / 2 == pytest.approx(duty * t_sw, rel=1e-10)  # off at d T (mid-edge)
    assert td + tr + pw + tf / 2 == pytest.approx(t_sw, rel=1e-10)  # on again at T


def test_spice_level_uses_the_device_models(plant):
    text = netlist(plant, **NOMINAL, t_end=1e-3, devices="spice")
    assert ".model MUR840 D(IS=664u RS=22m N=4.52" in text
    assert re.search(r"\.model IRFP264 VDMOS\(nchan", text)
    assert re.search(r"^M3 c g3 r IRFP264", text, re.M)  # high side
    assert re.search(r"^VG3 g3d r PULSE", text, re.M)  # its driver is referenced to its source
    assert "SWIDEAL" not in text and "DPWL" not in text


@pytest.mark.parametrize("kwargs, match", [
    (dict(devices="pspice"), "devices"),
    (dict(duty=1.0), "duty"),
    (dict(duty=1e-5), "gate edges"),
    (dict(x0=[1.0, 2.0]), "x0 must have 6"),
    (dict(x0=[np.nan] * 6), "x0"),
    (dict(irradiance=-1.0), "irradiance"),
    (dict(t_end=0.0), "t_end"),
    (dict(R_load=0.0), "R_load"),
])
def test_netlist_rejects_bad_input(plant, kwargs, match):
    args = dict(NOMINAL, t_end=1e-3) | kwargs
    with pytest.raises(ParameterError, match=match):
        netlist(plant, **args)


def test_result_averages_and_ripple_on_a_known_waveform():
    t_sw = 1e-4
    t = np.sort(np.r_[np.linspace(0.0, 0.01, 20001), np.random.default_rng(0).uniform(0, 0.01, 3000)])
    tri = 2.0 * np.abs((t / t_sw) % 1.0 - 0.5)  # triangle 0..1, mean 0.5
    y = 5.0 + tri + 0.5 * t / 0.01  # plus a slow ramp
    res = TransientResult(t, {"y": y}, {"y": "v(y)"}, wall_s=0.0)
    assert res.mean("y", last=0.2) == pytest.approx(5.5 + 0.5 * 0.9, rel=1e-4)
    # plain peak-to-peak: max 6.5 at t = 0.01, min 5.4025 at the first trough (t = 8.05 ms)
    assert res.ripple("y", last=0.2) == pytest.approx(1.0975, abs=1e-3)
    # per period the ramp adds at most 0.5 * T_sw / 0.01 = 0.005
    assert res.ripple("y", last=0.2, period=t_sw) == pytest.approx(1.0, abs=0.005)
    with pytest.raises(KeyError, match="v_Cin"):
        _ = res.states
    # a 2 ns spike is in the raw points' peak-to-peak, not on a T_sw / 200 grid
    ts = np.sort(np.r_[t, 9.00001e-3, 9.00002e-3, 9.00003e-3])
    ys = np.interp(ts, t, y) + np.where((ts > 9.00001e-3) & (ts < 9.00003e-3), 0.5, 0.0)
    spiky = TransientResult(ts, {"y": ys}, {"y": "v(y)"}, wall_s=0.0)
    assert spiky.ripple("y", period=t_sw) > res.ripple("y", period=t_sw)
    grid = spiky.resample(t_sw / 200)
    assert np.allclose(np.diff(grid.t_s), t_sw / 200) and grid.t_s[-1] == pytest.approx(0.01)
    clean = res.resample(t_sw / 200).ripple("y", period=t_sw)
    assert grid.ripple("y", period=t_sw) == pytest.approx(clean, abs=1e-9)


# ---------------------------------------------------------------- ngspice runs

@pytest.fixture(scope="module")
def nominal_run(plant):
    """25 ms at the nominal point from the averaged steady state."""
    x0, v_pv, v_out = steady_state_at_duty(plant, NOMINAL["duty"], NOMINAL["irradiance"])
    text = netlist(plant, **NOMINAL, t_end=0.025, x0=x0)
    return run_transient(text), x0, v_pv, v_out


@needs_ngspice
def test_nominal_point_matches_the_averaged_steady_state(plant, nominal_run):
    res, x0, v_pv, v_out = nominal_run
    assert set(STANDARD_VECTORS) <= set(res.names)
    assert res.t_s[-1] == pytest.approx(0.025, rel=1e-9) and np.all(np.diff(res.t_s) > 0)
    assert np.max(np.diff(res.t_s)) <= plant.converter.t_sw / 200 * (1 + 1e-6)
    assert res.states[0] == pytest.approx(x0, rel=1e-3, abs=1e-3)  # starts from x0
    assert res.mean("v_out") == pytest.approx(v_out, rel=0.015)
    assert res.mean("v_pv") == pytest.approx(v_pv, rel=0.015)
    assert res.mean("i_L1") == pytest.approx(x0[1], rel=0.05)
    np.testing.assert_allclose(res["i_L2"], res["i_L3"], atol=1e-3)  # matched L2, L3
    # the ripple the averaged model does not see: i_L1 rises by v_pv D T / L in each on-time
    c = plant.converter
    assert res.ripple("i_L1", period=c.t_sw) == pytest.approx(v_pv * 0.53 * c.t_sw / c.L1, rel=0.05)
    assert 0.0 < res.wall_s < 30.0


@needs_ngspice
def test_small_switch_capacitance_matches_the_averaged_model_closely(plant, nominal_run):
    """With c_oss = 10 pF the netlist is the workbench's circuit up to ripple effects (0.02 %).

    The plant's 1 nF delays the commutations (about 100 ns of each period) and raises v_out by
    about 0.45 % and i_L1 by 1.6-1.9 %: the reason the switched-simulator comparison uses 10 pF.
    """
    x0, v_pv, v_out = nominal_run[1:]
    res = run_transient(netlist(plant.with_converter(c_oss=10e-12), **NOMINAL, t_end=0.025, x0=x0))
    assert res.mean("v_out") == pytest.approx(v_out, rel=2e-3)
    assert res.mean("v_pv") == pytest.approx(v_pv, rel=2e-3)
    assert res.mean("i_L1") == pytest.approx(x0[1], rel=0.01)  # a 220 Hz swing remains in 25 ms
    bias = nominal_run[0].mean("v_out") / res.mean("v_out") - 1.0
    assert 0.002 < bias < 0.008


@needs_ngspice
def test_ascii_and_binary_raw_files_agree(plant):
    text = netlist(plant, **NOMINAL, t_end=5e-4)
    a = run_transient(text, vectors=("v_out", "i(L1)"), raw_format="ascii")
    b = run_transient(text, vectors=("v_out", "i(L1)"), raw_format="binary")
    np.testing.assert_allclose(a.t_s, b.t_s, rtol=1e-14)
    np.testing.assert_allclose(a["i(L1)"], b["i(L1)"], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(a["v_out"], b["v_out"], rtol=1e-12, atol=1e-14)
    assert a.expressions["v_out"] == "v(o,r)"


@needs_ngspice
def test_pwl_diode_construction_follows_vf_plus_rd_i(plant):
    c = plant.converter
    i = np.geomspace(0.05, 10.0, 41)
    v = diode_iv_sweep(plant, i)
    err = v - (c.diode_v_f + c.diode_r_d * i)
    assert np.max(np.abs(err)) < 0.7e-3  # N Vt ln(200) / 2 = 0.68 mV at 25 degC
    # the MUR840 model that the PWL values were fitted to (1-8 A), for comparison
    m = (i >= 1.0) & (i <= 8.0)
    v_mur = diode_iv_sweep(plant, i[m], devices="spice")
    assert np.max(np.abs(v_mur - (c.diode_v_f + c.diode_r_d * i[m]))) < 0.06


@needs_ngspice
@pytest.mark.parametrize("g, t_c", [(1000.0, 25.0), (500.0, 45.0), (200.0, 0.0), (0.0, 25.0)])
def test_pv_dc_sweep_matches_the_workbench_current(plant, g, t_c):
    p = plant.pv.at(g, t_c)
    v_oc = open_circuit_voltage(p) if g > 0 else 30.0
    v = np.r_[np.linspace(0.0, 1.02 * v_oc, 40), 0.5 * v_oc]  # unsorted on purpose
    i_spice = pv_iv_sweep(plant, g, t_c, v)
    i_wb = current(v, p)
    scale = np.maximum(np.abs(i_wb), 1e-3)
    assert np.max(np.abs(i_spice - i_wb) / scale) < 1e-4


@needs_ngspice
def test_spice_device_level_runs(plant):
    x0, _v_pv, v_out = steady_state_at_duty(plant, NOMINAL["duty"], NOMINAL["irradiance"])
    res = run_transient(netlist(plant, **NOMINAL, t_end=2e-3, x0=x0, devices="spice"))
    assert res.t_s[-1] == pytest.approx(2e-3, rel=1e-9)
    assert res.mean("v_out", last=0.5) == pytest.approx(v_out, rel=0.05)
    assert np.all(res["i_L1"] > 0.0)


@needs_ngspice
def test_irfp264_model_has_the_datasheet_on_resistance(plant):
    text = "\n".join(["IRFP264 on-resistance at V_GS = 10 V", ".options TEMP=25 TNOM=25", IRFP264_MODEL,
                      "M1 d g 0 IRFP264", "VG g 0 DC 10", "ID 0 d DC 1", ".dc ID 1 23 1", ".end", ""])
    res = run_dc(text, {"v_ds": "v(d)"})
    np.testing.assert_allclose(res["v_ds"] / res["sweep"], plant.converter.r_ds_on, rtol=0.02)


def test_missing_binary_says_how_to_install(plant, monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("WORKBENCH_NGSPICE", raising=False)
    text = netlist(plant, **NOMINAL, t_end=1e-4)
    with pytest.raises(ExternalToolMissing, match="apt-get install -y ngspice"):
        run_transient(text)
    with pytest.raises(ExternalToolMissing, match="apt-get install"):
        pv_iv_sweep(plant, 1000.0, 25.0, [0.0, 10.0])


def test_missing_binary_by_name(plant, monkeypatch):
    monkeypatch.setenv("WORKBENCH_NGSPICE", "no-such-ngspice-binary")
    with pytest.raises(ExternalToolMissing, match="apt-get install"):
        run_transient(netlist(plant, **NOMINAL, t_end=1e-4))


_NO_SOLUTION = """no solution on purpose: a node that must equal its own negation
B1 x 0 V = v(x) > 0.5 ? 0 : 1
R1 x 0 1k
.tran 1u 1m UIC
.end
"""


@needs_ngspice
def test_non_convergence_raises_with_ngspice_message():
    with pytest.raises(SimulationDiverged, match="(?i)timestep too small"):
        run_transient(_NO_SOLUTION, vectors={"v": "v(x)"})


@needs_ngspice
def test_timeout_and_rejected_netlist(plant):
    text = netlist(plant, **NOMINAL, t_end=0.5)
    with pytest.raises(SimulationDiverged, match="timeout_s"):
        run_transient(text, timeout_s=0.3)
    with pytest.raises(ParameterError, match="rejected"):
        run_transient(text.replace("XD1 s c DPWL", "XD1 s c NOSUCHSUBCKT"), timeout_s=30)
    with pytest.raises(ParameterError, match=r"\.save line"):
        run_transient(netlist(plant, **NOMINAL, t_end=1e-4), vectors=("v(xl1)",))
    with pytest.raises(ParameterError, match=".control"):
        run_transient(text.replace(".end\n", ".control\nrun\n.endc\n.end\n"))


def test_parse_raw_rejects_truncated_files():
    head = (b"Title: t\nPlotname: Transient Analysis\nFlags: real\nNo. Variables: 2\nNo. Points: 3\n"
            b"Variables:\n\t0\ttime\ttime\n\t1\tv(a)\tvoltage\n")
    ok = parse_raw(head + b"Values:\n 0\t0.0\n\t1.0\n\n 1\t1e-3\n\t2.0\n\n 2\t2e-3\n\t3.0\n")
    assert ok.names == ("time", "v(a)") and ok.data[:, 1].tolist() == [1.0, 2.0, 3.0]
    binary = parse_raw(head + b"Binary:\n" + np.array([[0, 1], [1e-3, 2], [2e-3, 3]], "<f8").tobytes())
    np.testing.assert_array_equal(binary.data, ok.data)
    from workbench.core.errors import SolverFailed

    with pytest.raises(SolverFailed, match="truncated"):
        parse_raw(head + b"Values:\n 0\t0.0\n\t1.0\n")
