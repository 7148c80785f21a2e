"""Device levels of the switched model: against solve_ivp on the extended per-mode equations, the
ideal level pinned to the code before the levels existed, the small-capacitance limit, bad input."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from workbench.core.errors import ModelFileError, ParameterError
from workbench.model.device_topology import N_DEVICE_STATES, device_mode_equations, mode_flags, mode_index, n_elements
from workbench.model.devices import DEVICE_TABLE_OPTIONAL, DeviceParams, device_params
from workbench.model.files import find_model_file
from workbench.model.operating import steady_state_at_duty
from workbench.model.plant import load_plant
from workbench.sim import kernel as K
from workbench.sim.device_switched import device_periodic_steady_state, pv_rows
from workbench.sim.interface import ConstantDuty
from workbench.sim.switched import periodic_steady_state, simulate


def _reference(plant, duty, G, R, x0, n_periods):
    """The device-level circuit by solve_ivp (Radau): every mode from the CasADi equations, the
    single-diode module solved at each evaluation, guard crossings as terminal events."""
    c, dev = plant.converter, plant.device_model()
    n_el = n_elements(dev)
    x, u = ca.SX.sym("x", N_DEVICE_STATES), ca.SX.sym("u")
    fun = {}
    for k in range(2 ** (n_el + 1)):
        gate, flags = mode_flags(k, n_el)
        e = device_mode_equations(x, u, R, c, dev, gate, flags)
        fun[k] = ca.Function("f", [x, u], [e.xdot, e.guards, e.v_pv])
    pvr = pv_rows(plant, G, plant.load.temperature_C)[0]

    def i_pv(k, xs):
        # v_pv is affine in i_pv: v = v0 + r i
        v0 = float(fun[k](xs, 0.0)[2])
        r = float(fun[k](xs, 1.0)[2]) - v0
        return K.pv_solve(v0, pvr[2] + r, pvr[0], pvr[1], pvr[3], pvr[4], pvr[0])

    def guards(k, xs):
        return np.array(fun[k](xs, i_pv(k, xs))[1]).ravel()

    def select(gate, k, xs):
        k = (k & ~1) | gate
        for _ in range(20):
            g = guards(k, xs)
            bad = [e for e in range(n_el) if ((k >> (e + 1)) & 1) != (g[e] > 0.0) and g[e] != 0.0]
            if not bad:
                return k
            k ^= 1 << (bad[0] + 1)
        raise AssertionError("no consistent mode")

    jac = {k: np.array(ca.Function("J", [x, u], [ca.jacobian(f(x, u)[0], x)])(np.zeros(N_DEVICE_STATES), 0.0))
           for k, f in fun.items()}
    T = c.t_sw
    n_events = 0
    xs = np.asarray(x0, float)
    k = select(0, 0, xs)
    for p in range(n_periods):
        for gate, a, b in ((1, p * T, (p + duty) * T), (0, (p + duty) * T, (p + 1) * T)):
            k = select(gate, k, xs)
            t = a
            while t < b - 1e-15:
                evs = []
                for e in range(n_el):
                    def ev(_t, y, e=e, k=k):
                        return guards(k, y)[e]
                    ev.terminal = True
                    ev.direction = -1.0 if (k >> (e + 1)) & 1 else 1.0
                    evs.append(ev)
                sol = solve_ivp(lambda _t, y, k=k: np.array(fun[k](y, i_pv(k, y))[0]).ravel(), (t, b), xs,
                                method="Radau", rtol=1e-9, atol=1e-8, events=evs, jac=jac[k])
                xs = sol.y[:, -1]
                t = sol.t[-1]
                if sol.status == 1:  # the element whose guard crossed changes state
                    fired = [e for e in range(n_el) if len(sol.t_events[e])]
                    k ^= 1 << (fired[0] + 1)
                    n_events += 1
                    assert n_events < 50 * n_periods, "reference chatters"
    return xs


@pytest.fixture(scope="module")
def plant():
    return load_plant()


@pytest.mark.parametrize("level,g,duty,R", [("capacitive", 1000.0, 0.53, 445.0),
                                            ("capacitive", 200.0, 0.30, 2000.0),
                                            ("full", 1000.0, 0.53, 445.0)])
def test_kernel_matches_solve_ivp(plant, level, g, duty, R):
    pl = plant.with_devices(level)
    x0 = np.concatenate([steady_state_at_duty(plant, duty, g, R_load=R)[0], np.zeros(3)])
    x0 = simulate(pl, ConstantDuty(duty), t_end=3 * pl.converter.t_sw, irradiance=g, load=R, x0=x0,
                  duty0=duty, record_raw=False).x_devices_end
    pl_nodelay = pl  # the reference has no gate-drive delays: compare on a level without them
    if level == "full":
        dev = dataclasses.replace(pl.device_model(), t_d_on=0.0, t_d_off=0.0, e_on=0.0, e_off=0.0, q_rr=0.0,
                                  e_oss=0.0)
        table = {f: getattr(dev, f) for f in pl.device_table}
        pl_nodelay = dataclasses.replace(pl, device_table=table)
    ref = _reference(pl_nodelay, duty, g, R, x0, 1)
    res = simulate(pl_nodelay, ConstantDuty(duty), t_end=pl.converter.t_sw, irradiance=g, load=R, x0=x0,
                   duty0=duty, samples_per_period=40)
    got = res.x_devices_end
    scale = np.array([40.0, 5.0, 100.0, 1.0, 1.0, 250.0, 100.0, 200.0, 200.0])
    err = np.max(np.abs(got - ref) / scale)
    assert err < 1e-6, (err, got, ref)


# the ideal level, pinned: these numbers are what simulate() and periodic_steady_state() returned
# at commit d416c09, before the device levels existed (run from `git archive d416c09`)
_PIN = {
    (1000.0, 0.53, 445.0): [36.85542752423211, 3.887532478398048, 77.5083068642913, 0.9207124184506636,
                            0.9207124184506634, 248.07374558169894, 248.07141154365826, 4.017672647686955,
                            36.85904692711676, 3691],
    (200.0, 0.3, 2000.0): [36.02375771784743, 0.11884570463889922, 50.661977013375235, 0.0, 0.0,
                           93.47473170273298, 93.46782930864241, 0.18283137624601692, 36.02569132273109, 3650],
}
_PIN_PSS = [36.937931928343076, 3.753364180962627, 76.84503313635409, 0.9608476719733352, 0.9608476719733359,
            248.05112784328009]


@pytest.mark.parametrize("point", list(_PIN))
def test_ideal_level_is_unchanged(plant, point):
    g, d, R = point
    assert plant.devices == "ideal"
    x0 = steady_state_at_duty(plant, d, g, R_load=R)[0]
    r = simulate(plant, ConstantDuty(d), t_end=0.003, irradiance=g, load=R, x0=x0, duty0=d, samples_per_period=40)
    got = list(r.x_end) + [r.period.v_out_V[-10:].mean(), r.period.state("i_L1")[-10:].mean(), r.v_pv_V[-1]]
    assert np.allclose(got, _PIN[point][:9], rtol=1e-12, atol=1e-12)
    assert len(r.t_s) == _PIN[point][9]
    assert r.devices == "ideal" and r.x_devices is None
    assert np.allclose(periodic_steady_state(plant, 0.53, 1000.0), _PIN_PSS, rtol=1e-11, atol=1e-12)


def test_small_capacitance_tends_to_the_ideal_model(plant):
    """With 1 pF at the switch nodes the capacitive level is the ideal model within 0.05 %."""
    small = plant.with_converter(c_oss=1e-12)
    x0 = steady_state_at_duty(plant, 0.53, 1000.0)[0]
    runs = [simulate(p, ConstantDuty(0.53), t_end=0.003, irradiance=1000.0, x0=x0, duty0=0.53, record_raw=False)
            for p in (small, small.with_devices("capacitive"))]
    for name in ("v_out_V", "v_pv_V"):
        a, b = (getattr(r.period, name)[-20:].mean() for r in runs)
        assert b == pytest.approx(a, rel=5e-4)
    a, b = (r.period.state("i_L1")[-20:].mean() for r in runs)
    assert b == pytest.approx(a, rel=2e-3)


def test_device_pss_is_periodic(plant):
    pl = plant.with_devices("capacitive")
    x = device_periodic_steady_state(pl, 0.53, 1000.0)
    r = simulate(pl, ConstantDuty(0.53), t_end=pl.converter.t_sw, irradiance=1000.0, x0=x, duty0=0.53,
                 record_raw=False)
    assert np.allclose(r.x_devices_end, x, rtol=1e-7, atol=1e-6)


def test_collapsed_run_stays_physical(plant):
    """A module pulled far past its short-circuit current (200 W/m2, 30 ohm, D = 0.8): the ideal model
    drives v_pv and v_C1 tens of volts negative; the full level's body and bypass diodes clamp them."""
    x0 = periodic_steady_state(plant, 0.53, 1000.0)
    kw = dict(t_end=0.02, irradiance=200.0, load=30.0, x0=x0, duty0=0.8)
    ideal = simulate(plant, ConstantDuty(0.8), **kw)
    full = simulate(plant.with_devices("full"), ConstantDuty(0.8), **kw)
    assert ideal.v_pv_V.min() < -10.0 and ideal.state("v_C1").min() < -10.0  # the failure being fixed
    dev = plant.with_devices("full").device_model()
    assert full.v_pv_V.min() > -(dev.bypass_v_f + 0.5)
    assert full.state("v_C1").min() > -3.0
    assert full.x_devices[:, 6:].min() > -(dev.body_v_f + 0.3)
    assert np.all(full.state("v_Co") > 0.0)


def test_mode_index_round_trip():
    for k in range(128):
        g, f = mode_flags(k, 6)
        assert mode_index(g, f) == k


def test_bad_device_input(plant, tmp_path):
    with pytest.raises(ParameterError, match="c_oss_S1"):
        DeviceParams("capacitive", -1e-9, 1e-9, 1e-9)
    with pytest.raises(ParameterError, match="e_on"):
        DeviceParams("full", 1e-9, 1e-9, 1e-9, e_on=-1e-6)
    with pytest.raises(ParameterError, match="unknown"):
        plant.with_devices("spice")
    with pytest.raises(ParameterError, match="c_oss > 0"):
        device_params(dataclasses.replace(plant.converter, c_oss=0.0), "capacitive")
    with pytest.raises(ParameterError, match=r"\[devices\] table"):
        device_params(plant.converter, "full", None)
    bad = tmp_path / "conv.toml"
    text = find_model_file("converters", "hgbc_paper").read_text()
    assert 'c_j_D1   = { value = 108.0' in text
    bad.write_text(text.replace('c_j_D1   = { value = 108.0', 'c_j_D1   = { value = -108.0'))
    with pytest.raises(ModelFileError, match="c_j_D1"):
        load_plant(converter=str(bad))
    assert math.isfinite(plant.with_devices("full").device_model().e_on)
    # the optional keys: a diode line comes whole, the reverse current and E_oss exponent in range
    with pytest.raises(ParameterError, match="rect_v_f and rect_r_d"):
        DeviceParams("full", 1e-9, 1e-9, 1e-9, rect_v_f=0.6)
    with pytest.raises(ParameterError, match="rect_i_r"):
        DeviceParams("full", 1e-9, 1e-9, 1e-9, rect_i_r=-1e-3)
    with pytest.raises(ParameterError, match="e_oss_exp"):
        DeviceParams("full", 1e-9, 1e-9, 1e-9, e_oss=1e-6, e_oss_exp=0.5)
    assert 'rect_i_r = { value = 664.0' in text
    bad.write_text(text.replace('rect_i_r = { value = 664.0', 'rect_i_r = { value = -664.0'))
    with pytest.raises(ModelFileError, match="rect_i_r"):
        load_plant(converter=str(bad))
    # a [devices] table without the optional keys: the converter's diode line, no E_oss, no reverse current
    lines = [ln for ln in text.splitlines() if ln.split("=")[0].strip() not in DEVICE_TABLE_OPTIONAL]
    bad.write_text("\n".join(lines) + "\n")
    old = load_plant(converter=str(bad)).with_devices("full").device_model()
    assert old.diode(plant.converter) == (plant.converter.diode_v_f, plant.converter.diode_r_d)
    assert old.e_oss == 0.0 and old.rect_i_r == 0.0 and old.e_oss_at(100.0) == 0.0
