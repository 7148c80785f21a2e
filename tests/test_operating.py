"""Operating points: the stable branch, feasibility verdicts, consistency with the PV model."""

import math

import pytest

from workbench.core.errors import InfeasibleOperatingPoint, ParameterError
from workbench.model.operating import max_output, operating_point, steady_state_at_duty
from workbench.model.pv import characteristic


def test_nominal_point_feasible_near_053(plant):
    op = operating_point(plant, 1000.0, 250.0)
    assert op.feasible and op.reason is None
    assert op.duty == pytest.approx(0.53, abs=0.01)
    assert op.v_out_V == pytest.approx(250.0, abs=1e-6)
    ch = characteristic(plant.pv, 1000.0, 25.0)
    assert ch.v_mp_V < op.v_pv_V < ch.v_oc_V  # right of the maximum power point
    assert op.v_pv_V == pytest.approx(37.0, abs=0.3)
    # power balance: PV power = load power + losses, with losses a few percent
    assert op.p_out_W == pytest.approx(250.0 ** 2 / 445.0)
    assert op.p_out_W < op.p_pv_W < 1.06 * op.p_out_W
    # states: i_L1 carries the PV current, L2/L3 matched
    s = op.states
    assert s["i_L1"] == pytest.approx(op.i_pv_A, rel=1e-9)
    assert s["i_L2"] == pytest.approx(s["i_L3"], rel=1e-9)


def test_power_limited_point(plant):
    """500 W/m2 cannot give 250 V across 445 ohm (140 W needed, ~138 W available)."""
    op = operating_point(plant, 500.0, 250.0)
    assert not op.feasible and op.reason == "power_limit"
    assert op.v_out_max_V < 250.0
    assert op.v_out_max_V == pytest.approx(op.v_out_V)
    p_mp = characteristic(plant.pv, 500.0, 25.0).p_mp_W
    assert op.v_out_max_V ** 2 / 445.0 < p_mp  # losses
    assert op.v_out_max_V == pytest.approx(math.sqrt(p_mp * 445.0), rel=0.03)
    assert op.v_pv_V == pytest.approx(characteristic(plant.pv, 500.0, 25.0).v_mp_V, rel=0.02)


def test_maximum_is_the_top_of_the_branch(plant):
    mx = max_output(plant, 700.0, 25.0, 445.0)
    for dv in (-0.3, 0.3):
        from workbench.model.operating import steady_state_at_pv_voltage

        assert steady_state_at_pv_voltage(plant, mx.v_pv_V + dv, 700.0, 25.0, 445.0)[2] < mx.v_out_V


def test_duty_limit(plant):

    p = plant.with_converter(d_max=0.45)
    op = operating_point(p, 1000.0, 250.0)
    assert not op.feasible and op.reason == "duty_limit"
    assert op.duty == pytest.approx(0.45, abs=1e-6)


@pytest.mark.parametrize("g,v", [(1000.0, 150.0), (800.0, 220.0), (600.0, 200.0), (300.0, 150.0)])
def test_steady_state_at_duty_round_trip(plant, g, v):
    op = operating_point(plant, g, v)
    assert op.feasible
    x, v_pv, v_out = steady_state_at_duty(plant, op.duty, g)
    assert v_out == pytest.approx(v, rel=1e-7)
    assert x == pytest.approx(op.x, rel=1e-6)


def test_beyond_branch_duty_rejected(plant):
    with pytest.raises(InfeasibleOperatingPoint, match="duty = 0.7"):
        steady_state_at_duty(plant, 0.7, 500.0)


def test_load_and_temperature_move_the_point(plant):
    hot = operating_point(plant, 1000.0, 250.0, temperature_C=60.0)
    light = operating_point(plant, 1000.0, 250.0, R_load=890.0)
    nominal = operating_point(plant, 1000.0, 250.0)
    assert hot.v_pv_V < nominal.v_pv_V  # Voc falls with temperature
    assert light.duty < nominal.duty and light.p_pv_W < nominal.p_pv_W


def test_zero_irradiance_is_infeasible(plant):
    op = operating_point(plant, 0.0, 100.0)
    assert not op.feasible and op.v_out_max_V == 0.0


@pytest.mark.parametrize("kw,match", [({"irradiance": float("nan")}, "irradiance"),
                                      ({"irradiance": -1.0}, "irradiance = -1"),
                                      ({"v_ref": 0.0}, "v_ref"),
                                      ({"temperature_C": 300.0}, "temperature = 300"),
                                      ({"R_load": -5.0}, "load")])
def test_bad_input(plant, kw, match):
    args = {"irradiance": 1000.0, "v_ref": 250.0}
    args.update(kw)
    with pytest.raises(ParameterError, match=match):
        operating_point(plant, **args)


def test_bad_duty(plant):
    with pytest.raises(ParameterError, match=r"duty = 1 is out of range: allowed \[0, 1\)"):
        steady_state_at_duty(plant, 1.0, 1000.0)


def test_voltage_limit(plant):
    op = operating_point(plant, 1500.0, 420.0, temperature_C=-20.0, R_load=890.0)
    assert not op.feasible and op.reason == "voltage_limit"
    assert op.v_out_V == pytest.approx(420.0) and op.v_out_max_V > 420.0


def test_steady_states_from_threads_equal_sequential_ones(plant):
    """The steady-state Newton runs through one shared CasADi buffer (a lock) and a cache: threads
    get the numbers of a sequential run, and each caller its own copy of the states."""
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np

    from workbench.model import operating as O

    v0 = operating_point(plant, 1000.0, 250.0).v_pv_V
    pts = [(v0 - 0.05 * k, 1000.0 - 5.0 * (k % 5)) for k in range(40)]
    O._steady_state.cache_clear()
    seq = [O.steady_state_at_pv_voltage(plant, v, g) for v, g in pts]
    O._steady_state.cache_clear()
    with ThreadPoolExecutor(4) as ex:
        par = list(ex.map(lambda a: O.steady_state_at_pv_voltage(plant, *a), pts))
    for a, b in zip(seq, par):
        assert np.array_equal(a[0], b[0]) and a[1:] == b[1:]
    x = O.steady_state_at_pv_voltage(plant, *pts[0])[0]
    x[:] = 0.0  # the caller's copy
    assert np.array_equal(O.steady_state_at_pv_voltage(plant, *pts[0])[0], seq[0][0])
