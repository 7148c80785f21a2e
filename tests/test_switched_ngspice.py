"""The switched simulator against ngspice on the same circuit (open loop, three operating points).

Both start from the same state and run the same window; compared over the last 20 %: the averages
of v_out and v_pv within 0.5 %, i_L1 within 1 %, and the peak-to-peak ripple of v_out and i_L1
within 10 %.  The netlist is the ``ideal`` device level (the workbench's PWL diode and resistive
switches) with the switch output capacitance at 10 pF: the switched model has none, and the plant
file's 1 nF (for the device level) alone shifts v_out by 0.45 % at the nominal point.
"""

import numpy as np
import pytest

from workbench.core.errors import InfeasibleOperatingPoint
from workbench.model.operating import steady_state_at_duty
from workbench.sim.interface import ConstantDuty
from workbench.sim.switched import simulate
from workbench.spice.netlist import netlist
from workbench.spice.ngspice import run_transient

pytestmark = pytest.mark.ngspice

POINTS = [  # (irradiance W/m2, duty, load ohm, window s, expected conduction)
    (1000.0, 0.53, 445.0, 0.03, "ccm"),
    (200.0, 0.30, 2000.0, 0.03, "dcm"),
    (1000.0, 0.30, 4450.0, 0.03, "dcm"),
]


def _start(plant, duty, g, R):
    try:
        return steady_state_at_duty(plant, duty, g, R_load=R)[0]
    except InfeasibleOperatingPoint:
        return np.zeros(6)


@pytest.fixture(scope="module")
def plant10p(plant):
    return plant.with_converter(c_oss=10e-12)


@pytest.mark.parametrize("g,duty,R,t_end,kind", POINTS)
def test_switched_matches_ngspice(plant10p, g, duty, R, t_end, kind):
    x0 = _start(plant10p, duty, g, R)
    ng = run_transient(netlist(plant10p, duty=duty, irradiance=g, R_load=R, t_end=t_end, x0=x0))
    sw = simulate(plant10p, ConstantDuty(duty), t_end=t_end, irradiance=g, load=R, x0=x0, duty0=duty,
                  samples_per_period=40)
    T = plant10p.converter.t_sw
    n = len(sw.period.t_s)
    last = slice(n - n // 5, n)
    t0 = sw.period.t_s[last][0]
    raw = sw.t_s >= t0
    ng_fine = ng.resample(T / 200)
    checks = {
        "v_out": (sw.period.v_out_V[last].mean(), ng.mean("v_out"), 0.005),
        "v_pv": (sw.period.v_pv_V[last].mean(), ng.mean("v_pv"), 0.005),
        "i_L1": (sw.period.state("i_L1")[last].mean(), ng.mean("i_L1"), 0.01),
    }
    for name, (a, b, tol) in checks.items():
        assert a == pytest.approx(b, rel=tol), f"{name} average: switched {a:.5g}, ngspice {b:.5g}"
    for name, a in (("v_out", np.ptp(sw.v_out_V[raw])), ("i_L1", np.ptp(sw.state("i_L1")[raw]))):
        b = ng_fine.ripple(name)
        assert a == pytest.approx(b, rel=0.10), f"{name} ripple: switched {a:.4g}, ngspice {b:.4g}"
    modes = set(np.asarray(sw.mode[raw]).tolist())
    dcm = {sw.mode_names.index(m) for m in sw.mode_names if "blocked" in m}
    assert bool(modes & dcm) == (kind == "dcm")
