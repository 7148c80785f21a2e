"""The averaged closed-loop simulator: bad input and numerical faults named where they start."""

import math

import pytest

from workbench.core.errors import ParameterError, SimulationDiverged
from workbench.model.plant import load_plant
from workbench.sim.averaged_loop import simulate_averaged
from workbench.sim.interface import ConstantDuty
from workbench.sim.profiles import Profile


@pytest.fixture(scope="module")
def plant():
    return load_plant("default")


class NaNAfter:
    """Duty 0.5, then NaN after ``t_nan`` [s]."""

    def __init__(self, t_nan):
        self.t_nan = t_nan

    def reset(self, m, d0):
        pass

    def step(self, m):
        return math.nan if m.t_s > self.t_nan else 0.5


def test_nan_controller_names_time_state_and_point(plant):
    with pytest.raises(SimulationDiverged, match=r"duty = nan at t = 0\.0002.*v_Cin = .*v_Co = .*"
                                                 r"1000 W/m2, v_ref 250 V, load"):
        simulate_averaged(plant, NaNAfter(2e-4), t_end=1e-3, irradiance=1000.0, v_ref=250.0)


def test_diverging_state_names_time_and_state(plant):
    with pytest.raises(SimulationDiverged, match=r"diverged at t = 0 s: .* became non-finite from state v_Cin"):
        simulate_averaged(plant, ConstantDuty(0.5), t_end=1e-3, irradiance=1000.0, v_ref=250.0,
                          x0=[1e307] * 6)


@pytest.mark.parametrize("kw,match", [
    (dict(load=0.0), r"^load = 0 ohm is out of range: must be > 0 ohm$"),
    (dict(v_ref=Profile([0.0, 0.1], [250.0, -1.0])), r"^v_ref values\[1\] = -1 V \(at t = 0\.1 s\) .*must be > 0 V$"),
    (dict(irradiance=-5.0), r"^irradiance = -5 W/m2 is out of range"),
    (dict(t_end=-1.0), r"t_end = -1 s"),
    (dict(temperature_C=300.0), r"temperature_C = 300 degC"),
    (dict(substeps=0), r"substeps must be an integer >= 1"),
    (dict(x0=[0.0] * 5), r"x0 must hold 6 finite states"),
])
def test_bad_input(plant, kw, match):
    args = dict(t_end=1e-3, irradiance=1000.0, v_ref=250.0)
    args.update(kw)
    with pytest.raises(ParameterError, match=match):
        simulate_averaged(plant, ConstantDuty(0.5), **args)


def test_too_long_a_run_is_refused_before_allocating(plant):
    with pytest.raises(ParameterError, match=r"t_end = 1e\+06 s is out of range: at most 100 s"):
        simulate_averaged(plant, ConstantDuty(0.5), t_end=1e6, irradiance=1000.0, v_ref=250.0)
