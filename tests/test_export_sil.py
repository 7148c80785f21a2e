"""The exported C in the loop equals the Python controller (double bit for bit; float within bounds)."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.export.ann_c import ScalarAnn
from workbench.export.emit import build_exportable, export_c
from workbench.export.sil import CController, Lockstep
from workbench.model.plant import load_plant
from workbench.study.registry import make_controller
from workbench.study.verify import verify

pytestmark = pytest.mark.skipif(__import__("shutil").which("gcc") is None, reason="gcc is not installed (apt-get install -y gcc; .ci/run installs it)")


@pytest.fixture(scope="module")
def plant():
    return load_plant()


@pytest.fixture(scope="module")
def exports(plant, tmp_path_factory):
    root = tmp_path_factory.mktemp("exports")
    return {(n, p): export_c(n, plant, root / f"{n}-{p}", precision=p)
            for n in ("pid", "ann-improved") for p in ("double", "float")}


def _bits(x):
    return np.asarray(x, dtype=np.float64).view(np.int64)


def test_double_pid_is_bit_identical_over_paper_b(plant, exports):
    lock = Lockstep(build_exportable("pid", plant), CController(exports["pid", "double"], plant))
    verify(plant, "paper-b", lock)
    assert len(lock.duties_a) == 54000
    assert np.array_equal(_bits(lock.duties_a), _bits(lock.duties_b))


def test_double_ann_improved_is_bit_identical_with_the_network_in_c_order(plant, exports):
    """Interlock, charge mode, hand-over, cap, governor and integrator all run in paper-a; the network
    is evaluated in the C's order (FastAnn's compiled evaluator, and ScalarAnn, that order in plain
    Python, agree with it exactly), so the whole duty sequence is bit-identical."""
    py = build_exportable("ann-improved", plant)
    fast, scalar = py.net, ScalarAnn(py.net)
    lock = Lockstep(py, CController(exports["ann-improved", "double"], plant))
    verify(plant, "paper-a", lock)
    a = np.array(lock.duties_a)
    assert np.array_equal(_bits(a), _bits(lock.duties_b))
    assert np.unique(a).size > 1000 and a.min() == 0.0  # the interlock's d_min and a real trajectory
    x = np.random.default_rng(0).uniform([150, 0, 20], [300, 300, 40], (2000, 3))
    assert all(fast(*r) == scalar(*r) for r in x)


def test_float_ann_improved_within_bounds(plant, exports):
    ref = verify(plant, "paper-a", "ann-improved")
    c = verify(plant, "paper-a", CController(exports["ann-improved", "float"], plant))
    assert np.max(np.abs(c.result.period.duty - ref.result.period.duty)) <= 1e-5
    for s0, s1 in zip(ref.segments, c.segments):
        assert s0.metrics.settled and s1.metrics.settled
        assert abs(s0.metrics.settling_time_s - s1.metrics.settling_time_s) <= 1.0 / plant.converter.f_sw


@pytest.mark.parametrize("scenario", ["paper-a", "paper-d"])
def test_float_pid_within_bounds(plant, exports, scenario):
    """The float PID (compensated integrators and ramp) against the Python duty over paper-a
    (start-up, ramp, guard floor, discharge mode) and paper-d (a start-up held at the power limit by
    the PV guard): within the issue's 1e-5 of duty (measured 2.5e-6 and 2.8e-6) and one switching
    period of settling.  Two things stood in the way and are gone: the guard's in-control test
    compared the cap with the clamped duty, a rounding decision (0.033 of duty and 203 us apart on
    paper-d), and the unbounded derivative (kd / (tf + dt) = 0.49 per V) made one float32 ulp of the
    measured output 7.5e-6 of duty and up to 1.5e-5 through its filter (now |C(-1)| <= 0.15 per V:
    kd ulp / dt = 9.6e-6 at worst, 2.1e-6 measured)."""
    ref = verify(plant, scenario, "pid")
    c = verify(plant, scenario, CController(exports["pid", "float"], plant))
    diff = np.abs(c.result.period.duty - ref.result.period.duty)
    assert np.max(diff) <= 1e-5
    for s0, s1 in zip(ref.segments, c.segments):
        assert s0.metrics.settled and s1.metrics.settled
        assert abs(s0.metrics.settling_time_s - s1.metrics.settling_time_s) <= 1.0 / plant.converter.f_sw


@pytest.mark.parametrize("scenario", ["paper-a", "paper-d"])
def test_float32_measurements_floor_of_the_float_pid(plant, scenario):
    """The Python PID fed its measurements rounded to float32 (what a float export's struct holds)
    moves from itself by about what the float C does, well above its arithmetic's rounding and
    within the 1e-5 of the issue: the measurement's representation, times the derivative's gain,
    is the floor of the float bound.  On paper-d (a start-up held at the power limit by the PV
    guard) this was 3.2e-2 while the guard's in-control test compared the cap with the clamped
    duty, a rounding decision.  The wrapper hands the controller exactly the rounded values."""
    from workbench.export.sil import Float32Measurements

    seen = []

    class Rec:
        initial_duty = 0.0

        def reset(self, m, d0):
            seen.append(m)

        def step(self, m):
            seen.append(m)
            return 0.1

    w = Float32Measurements(Rec())
    verify(plant, scenario, w)
    for m in seen:
        for f in ("v_ref_V", "v_out_V", "v_pv_V", "irradiance_W_m2", "temperature_C"):
            assert getattr(m, f) == float(np.float32(getattr(m, f)))
    ref = verify(plant, scenario, "pid")
    f32 = verify(plant, scenario, Float32Measurements(make_controller("pid", plant)))
    floor = float(np.max(np.abs(f32.result.period.duty - ref.result.period.duty)))
    assert 1e-7 < floor <= 1e-5


def test_c_dir_runs_through_the_registry(plant, exports):
    ctrl = make_controller(f"c:{exports['pid', 'double']}", plant)
    assert isinstance(ctrl, CController) and ctrl.precision == "double"
    assert ctrl.initial_duty == build_exportable("pid", plant).initial_duty


def test_double_pid_guard_branches_are_bit_identical(plant, exports):
    """Lockstep over measurements that walk the PV voltage from below the guard's floor to a band
    above it and back while the reference rises and falls: the guard takes control, is released
    (within half its band by its PI alone, beyond it also by the headroom tracking), and its cap
    jumps up to the headroom when out of control; every duty of the double C equals the Python's."""
    from workbench.sim.interface import Measurement

    py = build_exportable("pid", plant)
    lock = Lockstep(py, CController(exports["pid", "double"], plant))
    rng = np.random.default_rng(7)
    dt = 1.0 / plant.converter.f_sw
    def m(k, v_pv, v_ref, v_out):
        return Measurement(t_s=k * dt, v_ref_V=v_ref, v_out_V=v_out, v_pv_V=v_pv, i_L1_A=0.0, i_L2_A=0.0,
                           i_L3_A=0.0, v_C1_V=0.0, v_Cin_V=v_pv, v_Co_V=v_out, irradiance_W_m2=600.0,
                           duty_applied=0.0, temperature_C=25.0)
    lock.reset(m(0, 30.0, 200.0, 150.0), 0.2)
    floor = py.floor_V(m(0, 30.0, 200.0, 150.0))
    active = released = 0
    for k in range(1, 6000):
        v_pv = floor + 12.0 * np.sin(2 * np.pi * k / 1500.0) + 0.3 * rng.standard_normal()
        v_ref = 200.0 + 40.0 * np.sin(2 * np.pi * k / 2300.0)
        lock.step(m(k, v_pv, v_ref, v_ref - 20.0 + 5.0 * rng.standard_normal()))
        active += py._guard_active
        released += py._guard_active and (v_pv - floor) > 0.5 * py.guard.band_V
    assert active > 100 and released > 10  # the branches ran
    assert np.array_equal(_bits(lock.duties_a), _bits(lock.duties_b))


def test_double_pid_restart_and_discharge_stall_are_bit_identical(plant, exports):
    """Lockstep over measurements of a discharged start whose output runs ahead of the rising ramp
    (the loop restarts from it), then a 100 V step down whose output stops 9 V above the reference
    (the discharge mode ends on the stall) and a second stall far above it (the mode starts again):
    every duty of the double C equals the Python's."""
    from workbench.sim.interface import Measurement

    py = build_exportable("pid", plant)
    lock = Lockstep(py, CController(exports["pid", "double"], plant))
    dt = 1.0 / plant.converter.f_sw
    def m(k, v_ref, v_out, v_pv=35.0):
        return Measurement(t_s=k * dt, v_ref_V=v_ref, v_out_V=v_out, v_pv_V=v_pv, i_L1_A=0.0, i_L2_A=0.0,
                           i_L3_A=0.0, v_C1_V=0.0, v_Cin_V=v_pv, v_Co_V=v_out, irradiance_W_m2=800.0,
                           duty_applied=0.0, temperature_C=25.0)
    lock.reset(m(0, 300.0, 0.0), 0.0)
    segments = [(300.0, np.linspace(0.0, 70.0, 200)),      # 0.35 V per period on its own, the ramp 0.15
                (300.0, np.linspace(70.0, 300.0, 3000)), (300.0, np.full(600, 300.0)),
                (200.0, np.linspace(300.0, 209.0, 2000)),  # the discharge mode ...
                (200.0, np.full(400, 209.0)),              # ... stalls 9 V above: the loop takes over
                (200.0, np.full(300, 200.0)), (200.0, np.linspace(200.0, 225.0, 100)),
                (200.0, np.full(400, 225.0))]              # 25 V above: the mode again, and its stall
    refs = np.concatenate([np.full(y.size, r) for r, y in segments])
    ys = np.concatenate([y for _, y in segments])
    modes = []
    for k, (r, y) in enumerate(zip(refs, ys), start=1):
        lock.step(m(k, float(r), float(y)))
        modes.append(py._discharging)
    modes = np.array(modes)
    ends = np.flatnonzero(np.diff(modes.astype(int)) == -1) + 1
    assert ends.size >= 2 and all(ys[k] > 204.0 for k in ends)  # it ended on a stall, twice
    assert np.array_equal(_bits(lock.duties_a), _bits(lock.duties_b))


def test_non_finite_input_raises_like_python(plant, exports):
    from workbench.core.errors import ParameterError
    from workbench.sim.interface import Measurement

    m = Measurement(t_s=0.0, v_ref_V=250.0, v_out_V=float("nan"), v_pv_V=36.0, i_L1_A=0.0, i_L2_A=0.0, i_L3_A=0.0,
                    v_C1_V=0.0, v_Cin_V=36.0, v_Co_V=0.0, irradiance_W_m2=1000.0, duty_applied=0.0)
    for key in (("pid", "double"), ("ann-improved", "float")):
        c = CController(exports[key], plant)
        with pytest.raises(ParameterError, match="non-finite"):
            c.reset(m, 0.0)
            c.step(m)


@pytest.mark.ngspice
def test_cosim_runs_the_c_controller_bit_identically(plant, exports):
    """``workbench cosim --controller c:DIR``: the C in the loop of the ngspice circuit, in lockstep
    with the Python PID (5 ms of start-up)."""
    from workbench.study.cosim import cosim_scenario

    lock = Lockstep(build_exportable("pid", plant), make_controller(f"c:{exports['pid', 'double']}", plant))
    cosim_scenario(plant, "paper-a", lock, t_end=0.005)
    assert len(lock.duties_a) >= 140
    assert np.array_equal(_bits(lock.duties_a), _bits(lock.duties_b))


def test_double_pid_discharge_mode_is_bit_identical(plant, tmp_path):
    """The PID's discharge mode of a large downward step (``discharge_V``), exported from a
    controller object: paper-b's 250 -> 200 V step enters it with a 20 V threshold."""
    from workbench.controllers.pid import designed_pid
    from workbench.export.emit import export_controller

    d = export_controller(designed_pid(plant, discharge_V=20.0), "pid", plant, tmp_path / "dis")
    py = designed_pid(plant, discharge_V=20.0)
    entered = []
    step = py.step

    def spy(m):
        u = step(m)
        if py._discharging:
            entered.append(1)
        return u

    py.step = spy
    lock = Lockstep(py, CController(d, plant))
    verify(plant, "paper-b", lock)
    assert len(entered) > 100
    assert np.array_equal(_bits(lock.duties_a), _bits(lock.duties_b))


def test_double_ann_improved_voltage_scaling_is_bit_identical_hot(plant, tmp_path):
    """The network's voltage scaling by V_mp(G, 25 degC) / V_mp(G, T), exported from a controller
    object, on a case at 68.7 degC (the scale is 1.2 there): bit-identical in double."""
    from workbench.export.emit import export_controller
    from workbench.study.cases import Case, Change

    ctrl = make_controller("ann-improved", plant, voltage_scaling=True)
    d = export_controller(ctrl, "ann-improved", plant, tmp_path / "scaled")
    py = make_controller("ann-improved", plant, voltage_scaling=True)
    case = Case(68.7, "steady", 658.0, 287.4, 1.12, (Change("irradiance", 845.0),))
    lock = Lockstep(py, CController(d, plant))
    verify(plant, case.scenario(plant), lock)
    assert np.array_equal(_bits(lock.duties_a), _bits(lock.duties_b))


def test_double_ann_improved_handover_ramp_is_bit_identical(plant, tmp_path):
    """The hand-over ramp (the reference the network sees after the charge mode, ramped at
    ramp_V_per_s) exported from a controller object: bit-identical in double over a cold start-up."""
    from workbench.export.emit import export_controller
    from workbench.study.cases import Case, Change

    opts = {"ramp_V_per_s": 2000.0, "startup": {"v_pv_set_V": 31.81, "ki": 0.25, "handover_V": 30.0, "z_max": 0.2,
                                                "cap": True, "v_pv_fraction": 1.0}}
    d = export_controller(make_controller("ann-improved", plant, **opts), "ann-improved", plant, tmp_path / "ramp")
    assert "#define HAS_RAMP 1" in (d / "ann_improved.c").read_text()
    py = make_controller("ann-improved", plant, **opts)
    lock = Lockstep(py, CController(d, plant))
    verify(plant, Case(-2.9, "discharged", 985.0, 158.6, 1.63, (Change("irradiance", 662.0),)).scenario(plant), lock)
    assert np.array_equal(_bits(lock.duties_a), _bits(lock.duties_b))


def test_double_ann_improved_residual_pd_is_bit_identical(plant, tmp_path):
    """The residual PD (kp on the error, filtered kd on the measured output) exported from a controller
    object: bit-identical in double over a start-up and an irradiance step up under a power-limited
    output (the case that made the PD necessary)."""
    from workbench.export.emit import export_controller
    from workbench.study.cases import Case, Change

    opts = {"kp_residual": 0.005, "kd_residual": 1e-5, "tf_residual_s": 1.0 / plant.converter.f_sw}
    d = export_controller(make_controller("ann-improved", plant, **opts), "ann-improved", plant, tmp_path / "pd")
    src = (d / "ann_improved.c").read_text()
    assert "#define HAS_KP 1" in src and "#define HAS_KD 1" in src
    py = make_controller("ann-improved", plant, **opts)
    lock = Lockstep(py, CController(d, plant))
    verify(plant, Case(64.7, "discharged", 228.0, 172.7, 1.3, (Change("irradiance", 986.0),)).scenario(plant), lock)
    assert np.array_equal(_bits(lock.duties_a), _bits(lock.duties_b))


def test_c_export_on_another_plant_warns_naming_both(plant, exports, caplog):
    """A C export run on a plant it was not made for (here Co + 20 %: same f_sw and duty limits)
    runs, with a one-line warning naming both plants' fingerprints; on its own plant, no warning."""
    from workbench.model.fingerprint import plant_fingerprint

    d = exports[("pid", "double")]
    assert CController(d, plant).plant_matches is True
    assert caplog.records == []
    other = plant.with_converter(Co=plant.converter.Co * 1.2)
    c = CController(d, other)
    assert c.plant_matches is False
    assert [r.levelname for r in caplog.records] == ["WARNING"]
    err = caplog.messages[0]
    assert "\n" not in err and err.startswith("C export")
    assert plant_fingerprint(plant)[:8] in err and plant_fingerprint(other)[:8] in err
