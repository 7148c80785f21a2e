"""The switched model's device levels against ngspice on the netlist of the same level.

:func:`workbench.spice.fidelity.compare` runs the same window on both.  ``capacitive`` (the plant's
own 1 nF across each switch, the workbench's element models) at the open-loop points of
``tests/test_switched_ngspice.py`` and a light-load DCM point, both from the model's periodic steady
state (the two circuits are the same, so their steady states are too): v_out and v_pv averages
within 0.5 %, i_L1 within 2 % (ngspice at T_sw / 1000: its default T_sw / 200 damps the L1-c_oss
ring in DCM, see the module).  ``full`` (the MUR840/IRFP264 device-model netlist), each from its
own periodic steady state (ngspice's by quasi-Newton shooting): averages within 1 %, i_L1 within
3 % at the nominal point and at the three light-load DCM points, efficiency within 0.3 percentage
points at the nominal point.  The power budget and the linear-capacitance netlist show where the
light-load differences of the past came from (``reports/fidelity.md``).
"""

import dataclasses

import numpy as np
import pytest

from workbench.spice.fidelity import (
    FIDELITY_POINTS,
    compare,
    linear_capacitance_netlist,
    model_power_budget,
    model_start,
    ngspice_periodic_steady_state,
    power_budget,
)

pytestmark = pytest.mark.ngspice

POINTS = [p[:3] for p in FIDELITY_POINTS]
DCM = POINTS[1:]


@pytest.mark.parametrize("g,duty,R", POINTS)
def test_capacitive_matches_ngspice(plant, g, duty, R):
    a = compare(plant, "capacitive", irradiance=g, duty=duty, R_load=R, t_end=0.002,
                t_step_max=plant.converter.t_sw / 1000, start="model")
    assert abs(a.rel("v_out")) < 0.005, a
    assert abs(a.rel("v_pv")) < 0.005, a
    assert abs(a.rel("i_L1")) < 0.02, a


def test_full_matches_ngspice_at_the_nominal_point(plant):
    a = compare(plant, "full", irradiance=1000.0, duty=0.53, R_load=445.0, t_end=0.003)
    assert a.start == "pss" and a.pss_iterations <= 6, a
    assert abs(a.rel("v_out")) < 0.01, a
    assert abs(a.rel("v_pv")) < 0.01, a
    assert abs(a.rel("i_L1")) < 0.03, a
    assert abs(a.eff_points) < 0.3, a
    # the device losses are there: the full level is well below the ideal model's 96.9 %
    assert a.eff_model < 0.96


@pytest.mark.parametrize("g,duty,R", DCM)
def test_full_matches_ngspice_in_light_load_dcm(plant, g, duty, R):
    """Measured (each from its own periodic steady state): v_out within 0.6 %, i_L1 within 1.3 %,
    efficiency within 0.25 points; before the output-capacitance corrections of the full level
    v_out was 1.4-5.2 % low."""
    a = compare(plant, "full", irradiance=g, duty=duty, R_load=R, t_end=0.002,
                t_step_max=plant.converter.t_sw / 1000)
    assert abs(a.rel("v_out")) < 0.01, a
    assert abs(a.rel("v_pv")) < 0.01, a
    assert abs(a.rel("v_C1")) < 0.01, a
    assert abs(a.rel("i_L1")) < 0.03, a
    assert abs(a.eff_points) < 0.5, a


def test_power_budget_at_a_light_load_point(plant):
    """1000 W/m2, D = 0.3, 4450 ohm.  ngspice's budget closes; in its own steady state nothing is
    stored and its losses are the model's within 10 %; from the model's steady state part of the
    module's power goes into C1 and Co (ngspice's transient), which a window efficiency counts as loss."""
    g, d, R = 1000.0, 0.30, 4450.0
    pl = plant.with_devices("full")
    pss = ngspice_periodic_steady_state(pl, "full", irradiance=g, duty=d, R_load=R)
    own = power_budget(pl, irradiance=g, duty=d, R_load=R, x0=pss.x)
    assert abs(own.residual_W) < 1e-3 * own.sources_W["pv"], own
    assert abs(own.stored_W) < 5e-3 * own.sources_W["pv"], own
    for name in ("S1_drain", "S2_drain", "S3_drain", "D1", "Do", "R_gate1", "driver1"):
        assert own.sinks_W.get(name, own.sources_W.get(name)) > 0.0, name
    model = model_power_budget(pl, irradiance=g, duty=d, R_load=R)
    assert abs(model.residual_W) < 1e-3 * model.sources_W["pv"], model
    ng_loss = own.sources_W["pv"] - own.sinks_W["load"]
    assert abs(model.losses_W - ng_loss) < 0.1 * ng_loss, (model.losses_W, ng_loss)
    assert abs(model.efficiency - own.efficiency) < 0.003
    # the turn-on dump of the switch-node capacitances is the largest item of both
    assert model.sinks_W["S2S3_cap_dump"] == max(v for k, v in model.sinks_W.items() if k != "load")
    start = power_budget(pl, irradiance=g, duty=d, R_load=R, x0=model_start(pl, d, g, R), t_end=0.004)
    assert abs(start.stored_W) > 10 * abs(own.stored_W)
    assert abs(start.efficiency - own.efficiency) > 0.01


def test_linear_capacitance_netlist_isolates_the_nonlinearity(plant):
    """With its device capacitances made the full level's constants, ngspice's light-load steady
    state is the model's without the nonlinear-capacitance corrections within 0.4 % (v_out), while
    the netlist's own nonlinear capacitances move v_out by more than 1 %."""
    g, d, R = 1000.0, 0.30, 4450.0
    pl = plant.with_devices("full")
    lin = ngspice_periodic_steady_state(pl, "full", irradiance=g, duty=d, R_load=R,
                                        transform=lambda t: linear_capacitance_netlist(t, pl))
    table = dict(pl.device_table, e_oss=0.0)
    plain = dataclasses.replace(pl, device_table=table)
    x = model_start(plain, d, g, R)
    assert abs(x[5] / lin.x[5] - 1.0) < 0.004, (x[5], lin.x[5])
    assert abs(x[2] / lin.x[2] - 1.0) < 0.003, (x[2], lin.x[2])
    full = ngspice_periodic_steady_state(pl, "full", irradiance=g, duty=d, R_load=R)
    assert full.x[5] / lin.x[5] - 1.0 > 0.01


def test_device_table_matches_the_netlist_models(plant):
    """The ``[devices]`` values that come from the netlist's models, measured again."""
    from workbench.spice.characterise import BLOCKING_V, diode_line, diode_reverse_current, output_charge

    dev = plant.with_devices("full").device_model()
    mos, dio = output_charge("IRFP264"), output_charge("MUR840")
    for name, c in (("S1", dev.c_oss_S1), ("S2", dev.c_oss_S2), ("S3", dev.c_oss_S3)):
        assert mos.charge_equivalent(BLOCKING_V[name]) == pytest.approx(c, rel=0.01), name
    assert dio.charge_equivalent(BLOCKING_V["D1"]) == pytest.approx(dev.c_j_D1, rel=0.01)
    assert dio.charge_equivalent(BLOCKING_V["Do"]) == pytest.approx(dev.c_j_Do, rel=0.01)
    e100, k = mos.energy_power_law(dev.v_sw_ref)
    assert e100 == pytest.approx(dev.e_oss, rel=0.01) and k == pytest.approx(dev.e_oss_exp, abs=0.01)
    for v in (20.0, 55.0, 165.0):  # the power law holds within 6 % over the range it is used in
        assert dev.e_oss_at(v) == pytest.approx(mos.energy(v), rel=0.06), v
    vf, rd = diode_line()
    assert (vf, rd) == pytest.approx(dev.diode(plant.converter), rel=0.01)
    assert diode_reverse_current(100.0) == pytest.approx(dev.rect_i_r, rel=0.01)
    assert np.all(np.diff(mos.q_C) > 0)


def test_full_level_netlist_has_the_device_models(plant):
    from workbench.spice.netlist import netlist

    text = netlist(plant, duty=0.53, irradiance=1000.0, t_end=1e-3, devices="full")
    assert "MUR840" in text and "IRFP264" in text
    assert text.replace("Device level 'full'", "Device level 'spice'") == netlist(
        plant, duty=0.53, irradiance=1000.0, t_end=1e-3, devices="spice")
    cap = netlist(plant, duty=0.53, irradiance=1000.0, t_end=1e-3, devices="capacitive")
    assert "COSS1 s 0 1e-09" in cap and "MUR840" not in cap
    sensed = netlist(plant, duty=0.53, irradiance=1000.0, t_end=1e-3, devices="full", sense=True)
    assert "VSM1 s m1d DC 0" in sensed and "D1 d1a c MUR840" in sensed
    lin = linear_capacitance_netlist(text, plant)
    assert "m=0.5" not in lin and "IRFP264L2" in lin and "M=0.333" not in lin
