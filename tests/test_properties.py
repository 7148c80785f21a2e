"""Property-based tests (hypothesis) of the PV model and the operating-point solver."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from workbench.model.operating import operating_point
from workbench.model.plant import load_plant
from workbench.model.pv import characteristic, current

PLANT = load_plant()


@settings(max_examples=40, deadline=None)
@given(g=st.floats(50.0, 1200.0), t=st.floats(-20.0, 75.0))
def test_pv_curve_monotone_and_bounded(g, t):
    p = PLANT.pv.at(g, t)
    ch = characteristic(PLANT.pv, g, t)
    v = np.linspace(0.0, ch.v_oc_V, 200)
    i = current(v, p)
    assert np.all(np.diff(i) < 0)  # strictly decreasing I-V
    assert abs(i[0] - ch.i_sc_A) < 1e-9 * ch.i_sc_A and abs(i[-1]) < 1e-9 * ch.i_sc_A
    assert np.all(i >= -1e-9) and np.all(i <= ch.i_sc_A + 1e-12)
    assert np.max(v * i) <= ch.p_mp_W * (1 + 1e-6)


@settings(max_examples=25, deadline=None)
@given(g=st.floats(200.0, 1000.0), v_ref=st.floats(150.0, 300.0), load=st.floats(0.5, 2.0))
def test_operating_point_power_balance_and_duty_range(g, v_ref, load):
    R = 445.0 * load
    op = operating_point(PLANT, g, v_ref, R_load=R)
    c = PLANT.converter
    assert c.d_min - 1e-9 <= op.duty <= c.d_max + 1e-9
    assert op.p_out_W == np.float64(op.v_out_V ** 2 / R)
    assert 0.0 < op.p_out_W < op.p_pv_W < 1.15 * op.p_out_W + 1.0  # losses positive, a few percent
    assert op.p_pv_W <= characteristic(PLANT.pv, g, 25.0).p_mp_W * (1 + 1e-6)
    if op.feasible:
        assert abs(op.v_out_V - v_ref) < 1e-6 * v_ref
    else:
        assert op.reason in ("power_limit", "duty_limit", "voltage_limit")
        if op.reason == "power_limit":
            assert op.v_out_max_V < v_ref
