"""The ANN with one control interval of memory: forms, data columns, controller timing, linearisation."""

import cmath

import numpy as np
import pytest

from workbench.ann.analysis import ann_loop_channels, ann_sensitivities, steady_signals
from workbench.ann.controller import AnnController
from workbench.ann.network import MEMORY_INPUTS, AnnArchitecture, FastAnn, casadi_function, forward, random_weights
from workbench.ann.train import memory_columns
from workbench.core.errors import ParameterError
from workbench.sim.interface import Measurement

MEAN = [220.0, 200.0, 34.0, 20.0, 0.5, 0.0, 0.0]
SCALE = [45.0, 70.0, 3.0, 60.0, 0.1, 2.0, 0.5]


@pytest.fixture(scope="module")
def mweights():
    arch = AnnArchitecture(hidden=(10, 7), inputs=MEMORY_INPUTS, d_min=0.05, d_max=0.8)
    return random_weights(arch, seed=2, input_mean=MEAN, input_scale=SCALE, gain=3.0)


def _m(t, v_out, v_pv, v_ref=250.0):
    return Measurement(t_s=t, v_ref_V=v_ref, v_out_V=v_out, v_pv_V=v_pv, i_L1_A=5.0, i_L2_A=1.0, i_L3_A=1.0,
                       v_C1_V=80.0, v_Cin_V=v_pv, v_Co_V=v_out, irradiance_W_m2=1000.0, duty_applied=0.5)


def _x(vr, vo, vp, dp, vo_p, vp_p):
    return np.array([vr, vo, vp, vr - vo, dp, vo - vo_p, vp - vp_p])


def test_memory_network_three_forms_agree(mweights):
    net = FastAnn(mweights)
    assert net.signals == ("v_ref", "v_out", "v_pv", "d_prev", "v_out_prev", "v_pv_prev")
    assert net.memory == ("d_prev", "v_out_prev", "v_pv_prev")
    f_sig = casadi_function(mweights, signals=True)
    f_x = casadi_function(mweights)
    rng = np.random.default_rng(2)
    for _ in range(25):
        s = rng.normal([220, 200, 34, 0.5, 200, 34], [60, 90, 6, 0.15, 90, 6])
        x = _x(*s)
        ref = forward(mweights, x)
        assert net(*s) == pytest.approx(ref, abs=1e-9)
        assert float(f_sig(s)) == pytest.approx(ref, abs=1e-9)
        assert float(f_x(x)) == pytest.approx(ref, abs=1e-9)
    # the measurement path needs the memory
    with pytest.raises(ParameterError, match="memory signals d_prev"):
        net.from_measurement(_m(0.0, 240.0, 35.0))


def test_memory_columns_restart_at_each_trajectory():
    arrays = {"traj": np.array([0, 0, 0, 4, 4]), "duty_prev": np.array([0.5, 0.5, 0.6, 0.3, 0.31]),
              "v_out": np.array([200.0, 201.0, 203.5, 150.0, 149.0]),
              "v_pv": np.array([36.0, 35.5, 35.0, 38.0, 38.5])}
    c = memory_columns(arrays)
    np.testing.assert_array_equal(c[:, 0], arrays["duty_prev"])
    np.testing.assert_allclose(c[:, 1], [0.0, 1.0, 2.5, 0.0, -1.0])
    np.testing.assert_allclose(c[:, 2], [0.0, -0.5, -0.5, 0.0, 0.5])


def test_controller_updates_every_n_periods_with_the_previous_update_as_memory(mweights):
    c = AnnController(mweights, d_min=0.05, d_max=0.8, update_every=3)
    c.reset(_m(0.0, 240.0, 35.0), 0.4)
    seq = [(240.0, 35.0), (241.0, 34.8), (242.0, 34.6), (243.0, 34.5), (244.0, 34.4), (245.0, 34.3), (246.0, 34.2)]
    out = [c.step(_m(k * 1e-4, vo, vp)) for k, (vo, vp) in enumerate(seq)]
    # update 0 at call 0: memory = the reset measurement and duty
    d0 = forward(mweights, _x(250.0, 240.0, 35.0, 0.4, 240.0, 35.0))
    d1 = forward(mweights, _x(250.0, 243.0, 34.5, d0, 240.0, 35.0))  # call 3, memory of call 0
    d2 = forward(mweights, _x(250.0, 246.0, 34.2, d1, 243.0, 34.5))  # call 6, memory of call 3
    np.testing.assert_allclose(out, [d0, d0, d0, d1, d1, d1, d2], atol=1e-12)
    assert c.settings()["update_every"] == 3
    with pytest.raises(ParameterError, match="update_every"):
        AnnController(mweights, d_min=0.05, d_max=0.8, update_every=0)


def test_memory_channels_are_the_linearised_recursion(mweights):
    """C_e, C_pv against finite differences of the network and the hand-derived recursion
    d_k = J_vo v_k + J_vo' v_{k-1} + J_pv p_k + J_pv' p_{k-1} + J_d d_{k-1}."""
    net = FastAnn(mweights)
    vr, vo, vp, d = 250.0, 238.0, 35.2, 0.47
    base = steady_signals(net, vr, vo, vp, d)
    assert base == [vr, vo, vp, d, vo, vp]
    h = 1e-5
    fd = []
    for k in range(len(base)):
        up, dn = list(base), list(base)
        up[k] += h
        dn[k] -= h
        fd.append((net(*up) - net(*dn)) / (2 * h))
    J = np.array(ann_sensitivities(mweights)(base)).ravel()
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-9)
    dt = 5e-4
    c_e, c_pv = ann_loop_channels(ann_sensitivities(mweights), vr, vo, vp, dt, signals=net.signals, duty=d)
    _, j_vo, j_pv, j_d, j_vo1, j_pv1 = fd
    for w in (10.0, 300.0, 2000.0):
        z = cmath.exp(1j * w * dt)
        expect_e = -(j_vo + j_vo1 / z) / (1 - j_d / z)
        expect_pv = (j_pv + j_pv1 / z) / (1 - j_d / z)
        assert complex(c_e(z)) == pytest.approx(expect_e, rel=1e-5)
        assert complex(c_pv(z)) == pytest.approx(expect_pv, rel=1e-5)
    with pytest.raises(ParameterError, match="duty needed"):
        ann_loop_channels(ann_sensitivities(mweights), vr, vo, vp, dt, signals=net.signals)


def test_memory_equilibrium_holds_its_own_duty(mweights):
    """At the loop's equilibrium the memory holds the equilibrium: f(steady signals) = d."""
    from workbench.ann.analysis import ann_equilibrium
    from workbench.model.plant import load_plant

    plant = load_plant()
    c = AnnController(mweights, d_min=plant.converter.d_min, d_max=plant.converter.d_max, update_every=15)
    eq = ann_equilibrium(plant, c, 1000.0, 220.0)
    assert eq.exists and eq.note == "" and 0.1 < eq.duty < 0.7    # an interior root (seed 2)
    net = FastAnn(mweights)
    assert net(*steady_signals(net, 220.0, eq.v_out_V, eq.v_pv_V, eq.duty)) == pytest.approx(eq.duty, abs=1e-9)
