"""The compiled closed loop (a controller's ``compiled_law``) against the Python loop of the same controller.

The Python loop calls the controller once per period; the compiled driver runs the same law on the
same state with the same kernel calls.  Both must give the same duty sequence, waveforms and final
controller state, through everything the loop does: computation delay, a control period of several
switching periods, averaged measurements, raw-buffer growth, loads with more distinct values than
one block of mode records, the PID's discharge mode and its PV guard at the power limit.
"""

from __future__ import annotations

import numpy as np
import pytest

from workbench.controllers.pid import DiscretePID, PIDGains, designed_pid
from workbench.core.errors import ParameterError
from workbench.sim.profiles import Profile
from workbench.sim.switched import simulate


class PythonLoop:
    """The same controller behind a plain object: the simulator calls it from Python."""

    def __init__(self, ctrl):
        self.ctrl = ctrl
        self.initial_duty = ctrl.initial_duty

    def reset(self, m, duty0):
        self.ctrl.reset(m, duty0)

    def step(self, m):
        return self.ctrl.step(m)


def _both(plant, make, **kw):
    a, b = make(), make()
    assert a.compiled_law(np.array([1000.0]), 25.0) is not None
    ra = simulate(plant, a, **kw)
    rb = simulate(plant, PythonLoop(b), **kw)
    return a, b, ra, rb


def _same(ra, rb, a, b):
    np.testing.assert_allclose(ra.period.duty, rb.period.duty, rtol=0, atol=1e-13)
    np.testing.assert_allclose(ra.period.v_out_V, rb.period.v_out_V, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(ra.period.x_start, rb.period.x_start, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(ra.x_end, rb.x_end, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(a._s, b._s, rtol=1e-12, atol=1e-12)
    assert ra.v_out_V.shape == rb.v_out_V.shape


@pytest.mark.parametrize("every, delay, sample", [(1, 1, "instant"), (3, 2, "average"), (2, 0, "instant"),
                                                  (1, 4, "average")])
def test_compiled_pid_start_up_and_step_down_match_the_python_loop(plant, every, delay, sample):
    """A discharged start-up to 250 V then a step to 150 V (the discharge mode), with the designed
    PID and its guard; raw samples recorded from 5 ms (the buffer grows)."""
    vref = Profile(np.array([0.0, 0.03, 0.03]), np.array([250.0, 250.0, 150.0]))
    make = lambda: designed_pid(plant, discharge_V=20.0)  # noqa: E731
    a, b, ra, rb = _both(plant, make, t_end=0.06, irradiance=800.0, v_ref=vref, control_every=every,
                         delay_periods=delay, sample=sample, thin_raw_before=0.005)
    _same(ra, rb, a, b)
    assert a._s[0] == pytest.approx(150.0)  # the reference reached the new value
    assert np.ptp(ra.period.duty) > 0.3  # the loop acted


def test_compiled_pid_at_the_power_limit_and_on_a_varying_load(plant):
    """A reference out of the module's reach at 300 W/m2 (the guard holds the duty) on a load that
    takes more distinct values than one block of mode records (300 within 20 ms)."""
    t = np.linspace(0.0, 0.02, 300)
    load = Profile(t, 445.0 * (1.0 + 0.3 * np.sin(2 * np.pi * 100 * t)))
    make = lambda: designed_pid(plant)  # noqa: E731
    a, b, ra, rb = _both(plant, make, t_end=0.15, irradiance=300.0, v_ref=330.0, load=load, record_raw=False)
    _same(ra, rb, a, b)
    assert a._guard_active and ra.period.v_out_V[-1] < 250.0  # held at the power limit by the guard


def test_steady_start_is_bumpless_in_both_loops(plant):
    make = lambda: designed_pid(plant, duty0=0.5)  # noqa: E731
    a, b, ra, rb = _both(plant, make, t_end=0.01, irradiance=1000.0, v_ref=250.0, x0="pss", duty0=0.5,
                         record_raw=False)
    _same(ra, rb, a, b)
    assert ra.period.duty[0] == 0.5


def test_a_replaced_step_runs_in_python(plant):
    """A subclass or an instance whose ``step`` was replaced is called from Python (its step counts)."""

    class Counting(DiscretePID):
        calls = 0

        def step(self, m):
            Counting.calls += 1
            return super().step(m)

    c = Counting(PIDGains(kp=1e-3, ki=1.0), f_sw_hz=plant.converter.f_sw, d_max=plant.converter.d_max)
    assert c.compiled_law(np.array([1000.0]), 25.0) is None
    simulate(plant, c, t_end=100 * plant.converter.t_sw, irradiance=1000.0, v_ref=100.0, record_raw=False)
    assert Counting.calls == 100
    d = designed_pid(plant)
    seen = []
    d.step = lambda m, s=d.step: seen.append(m.t_s) or s(m)
    assert d.compiled_law(np.array([1000.0]), 25.0) is None
    simulate(plant, d, t_end=10 * plant.converter.t_sw, irradiance=1000.0, v_ref=100.0, record_raw=False)
    assert len(seen) == 10


def test_a_run_without_reference_raises_as_in_python(plant):
    with pytest.raises(ParameterError, match="finite reference"):
        simulate(plant, designed_pid(plant), t_end=1e-3, irradiance=1000.0)


@pytest.mark.parametrize("name, options, every", [
    ("ann-improved", {}, 1),  # interlock, charge mode, hand-over, caps, governor, residual PD, integrator
    ("ann-improved", {"voltage_scaling": True, "ramp_V_per_s": 2000.0}, 2),
    ("ann", {}, 1),
])
def test_compiled_ann_matches_the_python_loop(plant, name, options, every):
    """A discharged start-up at 45 degC to 230 V, then a step down to 170 V and a load change."""
    from workbench.study.cases import Case, Change
    from workbench.study.registry import make_controller

    case = Case(45.0, "discharged", 700.0, 230.0, 1.0, (Change("reference", 170.0),))
    scn = case.scenario(plant)
    prof = scn.profiles(plant)
    make = lambda: make_controller(name, plant, **options)  # noqa: E731
    a, b, ra, rb = _both(plant, make, t_end=scn.t_end_s, irradiance=prof["irradiance"], v_ref=prof["v_ref"],
                         load=prof["load"], temperature_C=45.0, control_every=every, record_raw=False)
    _same(ra, rb, a, b)
    assert abs(ra.period.v_out_V[-1] - 170.0) < 10.0


def test_compiled_memory_network_matches_the_python_loop(plant):
    """The network with memory inputs at its update interval (the duty held in between)."""
    from workbench.study.registry import make_controller

    make = lambda: make_controller("ann-memory", plant)  # noqa: E731
    a, b, ra, rb = _both(plant, make, t_end=0.05, irradiance=900.0, v_ref=240.0, record_raw=False)
    _same(ra, rb, a, b)
    assert a.update_every > 1 and np.unique(ra.period.duty).size > 10
