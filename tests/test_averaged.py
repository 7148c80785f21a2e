"""Per-mode equations and the averaged model against closed forms and a time simulation."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from workbench.model.averaged import averaged_model
from workbench.model.operating import ideal_gain, operating_point, steady_state_at_duty
from workbench.model.topology import mode_functions, off_entry_projection


def test_mode_equations_hand_checked_ideal(ideal_plant):
    """Ideal converter: each mode's derivatives are the textbook inductor/capacitor equations."""
    c = ideal_plant.converter
    f = mode_functions(c)
    x = np.array([36.0, 8.0, 80.0, 1.2, 1.1, 250.0])
    i_pv, R = 7.5, 445.0
    on = np.array(f["on"](x, i_pv, R)[0]).ravel()
    assert on == pytest.approx([(i_pv - 8.0) / c.Cin, 36.0 / c.L1, -(1.2 + 1.1) / c.C1,
                                80.0 / c.L2, 80.0 / c.L3, -250.0 / R / c.Co], rel=1e-12)
    off = np.array(f["off"](x, i_pv, R)[0]).ravel()
    i_loop = (1.2 + 1.1) / 2
    assert off == pytest.approx([(i_pv - 8.0) / c.Cin, (36.0 - 80.0) / c.L1, (8.0 - i_loop) / c.C1,
                                 (80.0 - 250.0) / (c.L2 + c.L3), (80.0 - 250.0) / (c.L2 + c.L3),
                                 (i_loop - 250.0 / R) / c.Co], rel=1e-12)
    # D1 blocked: i_L1 frozen, C1 only discharges; Do blocked: loop frozen, Co only feeds R
    d1b = np.array(f["off_d1_blocked"](x * [1, 0, 1, 1, 1, 1], i_pv, R)[0]).ravel()
    assert d1b[1] == 0.0 and d1b[2] == pytest.approx(-i_loop / c.C1)
    dob = np.array(f["off_do_blocked"](x * [1, 1, 1, 0, 0, 1], i_pv, R)[0]).ravel()
    assert dob[3] == 0.0 and dob[4] == 0.0 and dob[5] == pytest.approx(-250.0 / R / c.Co)


def test_turn_on_drive_of_blocked_diodes(plant):
    f = mode_functions(plant.converter)
    c = plant.converter
    x = np.array([36.0, 0.0, 30.0, 0.0, 0.0, 20.0])
    out = f["off_both_blocked"](x, 5.0, 445.0)
    drive_d1, drive_do = float(out[5]), float(out[6])
    v_p = 36.0 + c.esr_Cin * 5.0
    assert drive_d1 == pytest.approx(v_p - 30.0 - c.diode_v_f)
    assert drive_do == pytest.approx(30.0 - 20.0 * 445.0 / (445.0 + c.esr_Co) - c.diode_v_f)


def test_off_entry_projection_conserves_flux(plant):
    import dataclasses

    c = dataclasses.replace(plant.converter, L3=1.5e-3)
    x = np.array([30.0, 5.0, 70.0, 2.0, 1.0, 200.0])
    y = off_entry_projection(x, c)
    assert y[3] == y[4]
    assert c.L2 * y[3] + c.L3 * y[4] == pytest.approx(c.L2 * 2.0 + c.L3 * 1.0)
    assert np.array_equal(off_entry_projection(x * [1, 1, 1, 1, 0, 1] + [0, 0, 0, 0, 2, 0], plant.converter)[3:5], [2.0, 2.0])


@pytest.mark.parametrize("duty,R", [(0.2, 445.0), (0.4, 445.0), (0.5, 445.0), (0.6, 445.0), (0.7, 1500.0)])
def test_ideal_gain_formula(ideal_plant, duty, R):
    """Without parasitics the averaged steady state has G = (1+D)/(1-D)^2 to 1e-6."""
    x, v_pv, v_out = steady_state_at_duty(ideal_plant, duty, 1000.0, R_load=R)
    assert v_out / v_pv == pytest.approx(ideal_gain(duty), rel=1e-6)
    # volt-second balance of the first stage and power balance (lossless)
    assert x[2] == pytest.approx(v_pv / (1 - duty), rel=1e-6)
    assert x[1] * v_pv == pytest.approx(v_out ** 2 / R, rel=1e-6)
    assert ideal_gain(0.6) == pytest.approx(10.0)


def test_losses_lower_gain_and_efficiency(plant):
    op = operating_point(plant, 1000.0, 250.0)
    assert op.v_out_V / op.v_pv_V < ideal_gain(op.duty)
    assert 0.9 < op.efficiency < 0.99


def test_steady_state_matches_time_simulation(plant):
    """Integrating the nonlinear averaged ODE from a perturbed state converges to the computed steady state."""
    am = averaged_model(plant)
    duty = 0.5
    x_ss, v_pv, v_out = steady_state_at_duty(plant, duty, 800.0)
    f = lambda t, x: np.array(am.f(x, duty, 800.0, 25.0, 445.0)).ravel()  # noqa: E731
    x0 = x_ss * np.array([0.95, 0.8, 0.9, 0.9, 0.9, 0.9])
    sol = solve_ivp(f, (0, 0.8), x0, method="LSODA", rtol=1e-9, atol=1e-9)
    assert sol.success
    assert sol.y[:, -1] == pytest.approx(x_ss, rel=2e-4, abs=1e-4)
    y = np.array(am.h(sol.y[:, -1], duty, 800.0, 25.0, 445.0)).ravel()
    assert y[0] == pytest.approx(v_out, rel=2e-4) and y[1] == pytest.approx(v_pv, rel=2e-4)


def test_pv_current_closed_loop_matches_numpy_model(plant):
    from workbench.model.pv import current

    am = averaged_model(plant)
    x = np.array([35.0, 6.0, 75.0, 1.0, 1.0, 230.0])
    i = float(am.pv_current(x, 900.0, 40.0))
    # v_pv = v_Cin + esr (i - i_L1) and i = I(v_pv): check the implicit relation directly
    v_pv = 35.0 + plant.converter.esr_Cin * (i - 6.0)
    assert i == pytest.approx(float(current(v_pv, plant.pv.at(900.0, 40.0))), rel=1e-10)
