"""The switched model's device levels against ngspice on the netlist of the same level.

Both start from the level's periodic steady state and run the same short window
(:func:`workbench.spice.fidelity.compare`).  ``capacitive`` (the plant's own 1 nF across each switch,
the workbench's element models) at the open-loop points of ``tests/test_switched_ngspice.py`` and a
light-load DCM point: v_out and v_pv averages within 0.5 %, i_L1 within 2 % (ngspice at T_sw / 1000:
its default T_sw / 200 damps the L1-c_oss ring in DCM, see the module).  ``full`` (the MUR840/IRFP264
device-model netlist) at the nominal point: averages within 1 %, i_L1 within 3 %, efficiency within
0.3 percentage points.  The full level's light-load DCM misses are measured in ``reports/fidelity.md``.
"""

import pytest

from workbench.spice.fidelity import compare

pytestmark = pytest.mark.ngspice

POINTS = [(1000.0, 0.53, 445.0), (200.0, 0.30, 2000.0), (1000.0, 0.30, 4450.0), (600.0, 0.25, 3000.0)]


@pytest.mark.parametrize("g,duty,R", POINTS)
def test_capacitive_matches_ngspice(plant, g, duty, R):
    a = compare(plant, "capacitive", irradiance=g, duty=duty, R_load=R, t_end=0.002,
                t_step_max=plant.converter.t_sw / 1000)
    assert abs(a.rel("v_out")) < 0.005, a
    assert abs(a.rel("v_pv")) < 0.005, a
    assert abs(a.rel("i_L1")) < 0.02, a


def test_full_matches_ngspice_at_the_nominal_point(plant):
    a = compare(plant, "full", irradiance=1000.0, duty=0.53, R_load=445.0, t_end=0.003)
    assert abs(a.rel("v_out")) < 0.01, a
    assert abs(a.rel("v_pv")) < 0.01, a
    assert abs(a.rel("i_L1")) < 0.03, a
    assert abs(a.eff_points) < 0.3, a
    # the device losses are there: the full level is well below the ideal model's 96.9 %
    assert a.eff_model < 0.96


def test_full_level_netlist_has_the_device_models(plant):
    from workbench.spice.netlist import netlist

    text = netlist(plant, duty=0.53, irradiance=1000.0, t_end=1e-3, devices="full")
    assert "MUR840" in text and "IRFP264" in text
    assert text.replace("Device level 'full'", "Device level 'spice'") == netlist(
        plant, duty=0.53, irradiance=1000.0, t_end=1e-3, devices="spice")
    cap = netlist(plant, duty=0.53, irradiance=1000.0, t_end=1e-3, devices="capacitive")
    assert "COSS1 s 0 1e-09" in cap and "MUR840" not in cap
