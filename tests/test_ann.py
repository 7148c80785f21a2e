"""The ANN controller: three consistent forms, weights file, training, controller, margins."""

import json
import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from workbench.ann.controller import APPROACH_NOISE_V, AnnController
from workbench.ann.network import (
    AnnArchitecture,
    AnnWeights,
    FastAnn,
    casadi_function,
    forward,
    load_weights,
    random_weights,
    save_weights,
)
from workbench.core.errors import DatasetMismatch, ModelFileError, ParameterError
from workbench.sim.interface import Measurement
from workbench.study.registry import make_controller

MEAN = [220.0, 200.0, 34.0, 20.0]
SCALE = [45.0, 70.0, 3.0, 60.0]


@pytest.fixture(scope="module")
def weights():
    return random_weights(AnnArchitecture(hidden=(12, 9), d_min=0.05, d_max=0.8), seed=3,
                          input_mean=MEAN, input_scale=SCALE, gain=4.0)


def _inputs(n, seed=0):
    rng = np.random.default_rng(seed)
    s = rng.normal([220.0, 200.0, 34.0], [60.0, 90.0, 6.0], (n, 3))
    return s, np.column_stack([s, s[:, 0] - s[:, 1]])


def _measurement(t=0.0, v_ref=250.0, v_out=240.0, v_pv=36.0):
    return Measurement(t_s=t, v_ref_V=v_ref, v_out_V=v_out, v_pv_V=v_pv, i_L1_A=5.0, i_L2_A=1.0, i_L3_A=1.0,
                       v_C1_V=80.0, v_Cin_V=v_pv, v_Co_V=v_out, irradiance_W_m2=1000.0, duty_applied=0.5)


# --- three forms ------------------------------------------------------------------------------

def test_three_forms_agree(weights):
    import torch

    from workbench.ann.train import torch_module

    sig, X = _inputs(2000)
    d_np = forward(weights, X)
    fast = FastAnn(weights)
    d_fast = np.array([fast(*s) for s in sig])
    d_ca = np.array(casadi_function(weights)(X.T)).ravel()
    d_ca_sig = np.array(casadi_function(weights, signals=True)(sig.T)).ravel()
    with torch.no_grad():
        d_t = torch_module(weights)(torch.as_tensor(X, dtype=torch.float64)).numpy()
    for other in (d_fast, d_ca, d_ca_sig, d_t):
        np.testing.assert_allclose(other, d_np, rtol=0, atol=1e-9)
    assert np.ptp(d_np) > 0.05  # the check is not on a constant


def test_output_stays_in_duty_range(weights):
    fast = FastAnn(weights)
    rng = np.random.default_rng(1)
    extreme = rng.choice([-1e6, -1e3, 0.0, 1e3, 1e6], (500, 3)) * rng.uniform(0.5, 2, (500, 3))
    for s in extreme:
        assert 0.05 <= fast(*s) <= 0.8
    d = forward(weights, np.column_stack([extreme, extreme[:, 0] - extreme[:, 1]]))
    assert np.all((d >= 0.05) & (d <= 0.8))


def test_nan_input_raises(weights):
    fast = FastAnn(weights)
    with pytest.raises(ParameterError, match="finite"):
        fast(250.0, math.nan, 36.0)
    with pytest.raises(ParameterError, match="finite"):
        fast(math.inf, 240.0, 36.0)
    with pytest.raises(ParameterError, match="3 signals"):
        fast(250.0, 240.0)


def test_casadi_jacobian_matches_finite_differences(weights):
    f = casadi_function(weights, signals=True)
    y = ca.SX.sym("y", 3)
    J = ca.Function("J", [y], [ca.jacobian(f(y), y)])
    fast = FastAnn(weights)
    sig, _ = _inputs(20, seed=5)
    for s in sig:
        Jc = np.array(J(s)).ravel()
        h = np.full(3, 1e-3)  # [V]
        fd = [(fast(*(s + h[i] * np.eye(3)[i])) - fast(*(s - h[i] * np.eye(3)[i]))) / (2 * h[i]) for i in range(3)]
        np.testing.assert_allclose(Jc, fd, rtol=1e-6, atol=1e-11)


def test_jacobian_hand_checked_single_neurons():
    # one neuron per hidden layer: d = lo + span s(w3 s(w2 s(w1.u + b1) + b2) + b3), by the chain rule
    arch = AnnArchitecture(hidden=(1, 1), d_min=0.0, d_max=0.8)
    w1, b1, w2, b2, w3, b3 = np.array([[0.3, -0.7, 0.2, 0.5]]), 0.1, 1.5, -0.4, -2.0, 0.3
    layers = ((w1, [b1]), ([[w2]], [b2]), ([[w3]], [b3]))
    w = AnnWeights(arch, MEAN, SCALE, layers)
    s = lambda a: 1 / (1 + math.exp(-a))  # noqa: E731
    vr, vo, vp = 250.0, 230.0, 35.0
    u = (np.array([vr, vo, vp, vr - vo]) - MEAN) / SCALE
    a1 = float(w1[0] @ u) + b1
    a2 = w2 * s(a1) + b2
    a3 = w3 * s(a2) + b3
    chain = 0.8 * s(a3) * (1 - s(a3)) * w3 * s(a2) * (1 - s(a2)) * w2 * s(a1) * (1 - s(a1))
    du = w1[0] / SCALE                                            # d a1 / d (v_ref, v_out, v_pv, e)
    expect = chain * np.array([du[0] + du[3], du[1] - du[3], du[2]])
    from workbench.ann.analysis import ann_sensitivities

    J = np.array(ann_sensitivities(w)([vr, vo, vp])).ravel()
    np.testing.assert_allclose(J, expect, rtol=1e-12)
    assert FastAnn(w)(vr, vo, vp) == pytest.approx(0.8 * s(a3), abs=1e-15)


# --- weights file -----------------------------------------------------------------------------

def test_weights_round_trip_without_pickle(weights, tmp_path):
    w = AnnWeights(weights.architecture, weights.input_mean, weights.input_scale, weights.layers,
                   {"note": "test", "mse": 1.25e-5})
    p = save_weights(w, tmp_path / "w.json")
    doc = json.loads(p.read_text())  # plain JSON
    assert doc["format"] == "workbench-ann" and len(doc["sha256"]) == 64
    back = load_weights(p, expect=w.architecture)
    assert back.architecture == w.architecture and back.meta == w.meta
    for (W, b), (W2, b2) in zip(w.layers, back.layers):
        assert np.array_equal(W, W2) and np.array_equal(b, b2)
    assert np.array_equal(back.input_mean, w.input_mean) and np.array_equal(back.input_scale, w.input_scale)
    assert back.sha256() == w.sha256()


def test_tampered_weights_fail_checksum(weights, tmp_path):
    p = save_weights(weights, tmp_path / "w.json")
    doc = json.loads(p.read_text())
    doc["payload"]["layers"][0]["b"][0] += 1e-12
    p.write_text(json.dumps(doc))
    with pytest.raises(DatasetMismatch, match="SHA-256"):
        load_weights(p)


def test_bad_weights_files(weights, tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        load_weights(tmp_path / "missing.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ModelFileError, match="JSON"):
        load_weights(tmp_path / "junk.json")
    p = save_weights(weights, tmp_path / "w.json")
    with pytest.raises(DatasetMismatch, match="architecture"):
        load_weights(p, expect=AnnArchitecture(hidden=(16, 16), d_min=0.05, d_max=0.8))
    # a consistent checksum over a payload whose shapes contradict its architecture
    doc = json.loads(p.read_text())
    doc["payload"]["architecture"]["hidden"] = [12, 10]
    from workbench.ann.network import _digest

    doc["sha256"] = _digest(doc["payload"])
    p.write_text(json.dumps(doc))
    with pytest.raises(DatasetMismatch, match="layer"):
        load_weights(p)
    doc["version"] = 99
    p.write_text(json.dumps(doc))
    with pytest.raises(DatasetMismatch, match="version"):
        load_weights(p)


def test_bad_architecture():
    with pytest.raises(ParameterError, match="hidden"):
        AnnArchitecture(hidden=())
    with pytest.raises(ParameterError, match="inputs"):
        AnnArchitecture(inputs=("v_ref", "bogus"))
    with pytest.raises(ParameterError, match="duty range"):
        AnnArchitecture(d_min=0.5, d_max=0.4)


# --- training ---------------------------------------------------------------------------------

def _tiny_data(seed=0):
    from workbench.ann.train import TrainingData

    rng = np.random.default_rng(seed)

    def part(n):
        vr = rng.uniform(150, 300, n)
        vo = vr + rng.normal(0, 15, n)
        vp = rng.uniform(30, 38, n)
        y = np.clip(1 - 0.9 * np.sqrt(vp / vr) + 0.002 * (vr - vo), 0.0, 0.8)
        return np.column_stack([vr, vo, vp, vr - vo]), y

    return TrainingData(*part(1500), *part(400), *part(400))


def test_training_repeatable_and_reduces_mse(tmp_path):
    from workbench.ann.train import TrainConfig, mse, train

    data = _tiny_data()
    cfg = TrainConfig(hidden=(6, 6), epochs=12, batch_size=64, lr=1e-2, seed=7)
    a = train(data, cfg, progress=False)
    b = train(data, cfg, progress=False)
    for (W, bb), (W2, bb2) in zip(a.weights.layers, b.weights.layers):
        assert np.array_equal(W, W2) and np.array_equal(bb, bb2)
    assert a.val_mse == b.val_mse
    assert a.val_mse[-1] < 0.3 * a.val_mse[0]
    assert mse(a.weights, data.X_val, data.y_val) == pytest.approx(a.best_val_mse, rel=1e-6)
    c = train(data, TrainConfig(hidden=(6, 6), epochs=12, batch_size=64, lr=1e-2, seed=8), progress=False)
    assert not np.array_equal(a.weights.layers[0][0], c.weights.layers[0][0])


def test_training_resumes_bit_identically(tmp_path):
    from workbench.ann.train import TrainConfig, train

    data = _tiny_data(1)
    cfg = TrainConfig(hidden=(5, 5), epochs=8, batch_size=128, seed=2)
    full = train(data, cfg, progress=False)
    ck = tmp_path / "ck.npz"
    part = train(data, cfg, checkpoint=ck, progress=False, stop_after=3)
    assert len(part.val_mse) == 3 and ck.exists()
    rest = train(data, cfg, checkpoint=ck, progress=False)
    assert rest.resumed_from == 3 and rest.val_mse == full.val_mse
    assert rest.elapsed_s > part.elapsed_s  # the epochs before the interruption count
    again = train(data, cfg, checkpoint=ck, progress=False)  # finished: nothing left to run
    assert again.resumed_from == 8 and again.elapsed_s > part.elapsed_s  # the time of the checkpoint's epochs
    for (W, b), (W2, b2) in zip(full.weights.layers, rest.weights.layers):
        assert np.array_equal(W, W2) and np.array_equal(b, b2)


def test_selection_reports_test_once():
    from workbench.ann.train import TrainConfig, select_architecture

    data = _tiny_data(2)
    sel = select_architecture(data, [(3, 3), (8, 8)], TrainConfig(epochs=6, batch_size=128), progress=False)
    assert sel.chosen in ("3x3", "8x8") and set(sel.runs) == {"3x3", "8x8"}
    assert sel.test_mse > 0 and sel.val_mse == pytest.approx(sel.result.best_val_mse, rel=1e-6)


def test_a_finished_selection_reports_the_training_it_took(tmp_path):
    """Run again over its finished checkpoints, a selection reports the candidates' training time as
    it was (the report's "training ... s"), not the moment the resumption took."""
    from workbench.ann.train import TrainConfig, select_architecture

    data = _tiny_data(2)
    cfg = TrainConfig(epochs=40, batch_size=64)
    first = select_architecture(data, [(3, 3), (6, 6)], cfg, checkpoint_dir=tmp_path, progress=False)
    again = select_architecture(data, [(3, 3), (6, 6)], cfg, checkpoint_dir=tmp_path, progress=False)
    assert first.training_s == pytest.approx(sum(r.elapsed_s for r in first.runs.values()))
    assert first.training_s > 0
    assert again.training_s == pytest.approx(first.training_s, rel=0.05)


def test_selection_on_worker_processes_equals_serial(tmp_path, caplog):
    """The candidates' runs through the executor (two local worker processes): the same weights,
    histories and choice as one after the other here; a bad worker count is refused before any work."""
    from workbench.ann.train import TrainConfig, select_architecture

    data = _tiny_data(3)
    cfg = TrainConfig(epochs=5, batch_size=128, seed=4)
    serial = select_architecture(data, [(3, 3), (6, 6), (4, 4)], cfg, progress=False)
    caplog.set_level("INFO", logger="workbench")
    par = select_architecture(data, [(3, 3), (6, 6), (4, 4)], cfg, checkpoint_dir=tmp_path, workers=2)
    assert par.chosen == serial.chosen and list(par.runs) == list(serial.runs)
    for lab, r in serial.runs.items():
        q = par.runs[lab]
        assert q.val_mse == r.val_mse and q.train_mse == r.train_mse
        for (W, b), (W2, b2) in zip(r.weights.layers, q.weights.layers):
            assert np.array_equal(W, W2) and np.array_equal(b, b2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ann_3x3.ckpt.npz", "ann_4x4.ckpt.npz", "ann_6x6.ckpt.npz"]
    assert sum("best validation MSE" in m for m in caplog.messages) == 3  # one line per finished candidate
    with pytest.raises(ParameterError, match="workers"):
        select_architecture(data, [(3, 3)], cfg, progress=False, workers=0)


@pytest.mark.slow
def test_selection_on_a_dask_cluster_equals_serial(tmp_path):
    """The candidates' runs on a Dask cluster (a local one): the same weights, no checkpoints."""
    from dask import distributed

    from workbench.ann.train import TrainConfig, select_architecture

    data = _tiny_data(4)
    cfg = TrainConfig(epochs=4, batch_size=128, seed=5)
    serial = select_architecture(data, [(3, 3), (5, 5)], cfg, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        par = select_architecture(data, [(3, 3), (5, 5)], cfg, checkpoint_dir=tmp_path, progress=False,
                                  scheduler=cl.scheduler_address)
    assert par.chosen == serial.chosen and not any(tmp_path.iterdir())
    for lab, r in serial.runs.items():
        for (W, b), (W2, b2) in zip(r.weights.layers, par.runs[lab].weights.layers):
            assert np.array_equal(W, W2) and np.array_equal(b, b2)


def test_dataset_mismatch_shapes():
    from workbench.ann.train import TrainingData

    X = np.zeros((10, 4))
    with pytest.raises(DatasetMismatch, match="train"):
        TrainingData(X[:, :3], np.zeros(10), X, np.zeros(10), X, np.zeros(10))
    with pytest.raises(DatasetMismatch, match="non-finite"):
        TrainingData(X, np.full(10, np.nan), X, np.zeros(10), X, np.zeros(10))


# --- controller -------------------------------------------------------------------------------

def test_controller_interface_and_integrator(weights):
    from workbench.sim.interface import Controller

    c = AnnController(weights, d_min=0.05, d_max=0.8)
    assert isinstance(c, Controller)
    m = _measurement()
    c.reset(m, 0.0)
    assert c.step(m) == pytest.approx(FastAnn(weights)(250.0, 240.0, 36.0), abs=1e-15)
    with pytest.raises(ParameterError, match="t = 0.1"):
        c.step(_measurement(t=0.1, v_ref=math.nan))
    ci = AnnController(weights, d_min=0.05, d_max=0.8, ki=2.0, z_max=0.01, e_band=20.0)
    ci.reset(m, 0.0)
    base = FastAnn(weights)(250.0, 240.0, 36.0)
    for k in range(1, 4):
        ci.step(_measurement(t=k * 1e-3))
    assert ci.integrator == pytest.approx(0.01)  # 2 /(V s) * 10 V * 1 ms per step, clipped at z_max
    assert ci.step(_measurement(t=4e-3)) == pytest.approx(min(base + 0.01, 0.8))
    ci.reset(m, 0.0)
    ci.step(_measurement(t=1e-3, v_out=200.0))  # |e| = 50 V > e_band: no integration
    assert ci.integrator == 0.0


def test_closed_loop_smoke(plant, weights):
    import workbench.sim.switched as switched  # the package's own module: a failed import is a failure

    c = AnnController(weights, d_min=plant.converter.d_min, d_max=plant.converter.d_max)
    res = switched.simulate(plant, c, t_end=0.01, irradiance=1000.0, v_ref=250.0, record_raw=False)
    p = res.period
    assert np.all(np.isfinite(p.v_out_V)) and p.t_s.size >= 299
    assert np.all((p.duty >= plant.converter.d_min) & (p.duty <= plant.converter.d_max))
    assert np.ptp(p.duty[1:]) > 0  # the network reacts to the measurements


def test_committed_weights_controller(plant):
    from workbench.ann.controller import trained_ann
    from workbench.ann.network import DEFAULT_WEIGHTS

    assert DEFAULT_WEIGHTS.exists()
    c = trained_ann(plant)
    c.reset(_measurement(), 0.0)
    assert plant.converter.d_min <= c.step(_measurement()) <= plant.converter.d_max
    from workbench.ann.controller import improved_ann
    from workbench.ann.network import IMPROVED_WEIGHTS

    if IMPROVED_WEIGHTS.exists():
        ci = improved_ann(plant)
        assert ci.startup is not None and ci.startup.cap
        assert ci.precharge_v is not None or ci.precharge_fraction is not None
        # the same kind of network (the paper's inputs, two hidden layers), sizes chosen by the same rule
        assert ci.weights.architecture.inputs == c.weights.architecture.inputs
        assert len(ci.weights.architecture.hidden) == len(c.weights.architecture.hidden) == 2


def test_registry_names():
    from workbench.study.registry import CONTROLLERS

    assert CONTROLLERS["ann"][0] == "workbench.ann.controller:trained_ann"
    assert CONTROLLERS["ann-improved"][0] == "workbench.ann.controller:improved_ann"


# --- margins ----------------------------------------------------------------------------------

def test_ann_margins_match_static_gain_loop(plant, weights):
    import control

    from workbench.ann.analysis import ann_equilibrium, ann_margin_table, ann_sensitivities
    from workbench.model.linear import linearise
    from workbench.tuning.margins import loop_margins

    c = AnnController(weights, d_min=plant.converter.d_min, d_max=plant.converter.d_max)
    eq = ann_equilibrium(plant, c, 1000.0, 250.0)
    assert eq.exists  # the seeded test network has one at the nominal point
    # the equilibrium: the network's duty at the steady state it produces is that duty
    assert FastAnn(weights)(250.0, eq.v_out_V, eq.v_pv_V) == pytest.approx(eq.duty, abs=1e-9)
    table, skipped = ann_margin_table(plant, c, [eq])
    assert not skipped
    J = np.array(ann_sensitivities(weights)([250.0, eq.v_out_V, eq.v_pv_V])).ravel()
    dt = 1 / plant.converter.f_sw
    m = loop_margins(linearise(plant, 1000.0, eq.v_out_V), control.tf([-J[1]], [1], dt),
                     control.tf([J[2]], [1], dt), f_sw_hz=plant.converter.f_sw)
    got = table.rows[0].margins
    assert got.stable == m.stable
    assert got.spectral_radius == pytest.approx(m.spectral_radius, rel=1e-9)
    if math.isfinite(m.gm_db):
        assert got.gm_db == pytest.approx(m.gm_db, rel=1e-9)


def test_precharge_interlock_and_guard(weights):
    from workbench.controllers.pid import PVGuard

    c = AnnController(weights, d_min=0.05, d_max=0.8, precharge_v=30.0,
                      guard=PVGuard(v_pv_min_V=30.0, kp=0.01, ki=0.5, tt_s=0.1))
    c.reset(_measurement(v_out=0.0, v_pv=0.0), 0.05)
    assert c.step(_measurement(t=1e-4, v_out=0.0, v_pv=20.0)) == 0.05       # module still charging Cin
    assert c.step(_measurement(t=2e-4, v_out=20.0, v_pv=36.0)) == 0.05      # output not yet precharged
    free = FastAnn(weights)(250.0, 240.0, 36.0)
    d = c.step(_measurement(t=3e-4, v_out=240.0, v_pv=36.0))                # armed: network (capped)
    assert 0.05 <= d <= free + 1e-12
    for k in range(4, 60):                                                  # PV voltage below the floor
        d_low = c.step(_measurement(t=k * 1e-4, v_out=240.0, v_pv=20.0))
    assert d_low < d - 0.01                                                 # the guard pulls the duty down
    assert c.settings()["guard"]["v_pv_min_V"] == 30.0 and c.settings()["precharge_v"] == 30.0


def test_guard_equilibrium_at_power_limit(plant, weights):
    from workbench.ann.analysis import ann_equilibrium
    from workbench.controllers.pid import PVGuard

    c = AnnController(weights, d_min=plant.converter.d_min, d_max=plant.converter.d_max,
                      guard=PVGuard(v_pv_min_V=29.6, kp=0.01, ki=0.5))
    eq = ann_equilibrium(plant, c, 500.0, 250.0)   # power-limited: the network alone would collapse or settle low
    assert eq.exists and not eq.reference_feasible
    if eq.note.startswith("held by the PV guard"):
        assert eq.v_pv_V == 29.6 and eq.v_out_V < eq.v_out_max_V


def test_cli_train_ann_parser():
    from workbench.ann.workflow import parse_hidden
    from workbench.cli.main import build_parser

    assert parse_hidden("16x16") == (16, 16) and parse_hidden("8,4") == (8, 4)
    with pytest.raises(ParameterError, match="16x16"):
        parse_hidden("big")
    args = build_parser().parse_args(["train-ann", "--out", "w.json", "--hidden", "8x8", "16x16"])
    assert args.hidden == ["8x8", "16x16"] and args.epochs == 300
    alias = build_parser().parse_args(["train", "--dataset", "d", "--out", "w.json"])  # the spelling
    assert alias.func is args.func and alias.dataset == "d" and str(alias.out) == "w.json"


def test_factories_bad_files(plant, tmp_path, weights):
    from workbench.ann.controller import improved_ann, trained_ann

    with pytest.raises(ModelFileError, match="does not exist"):
        trained_ann(plant, weights=tmp_path / "none.json")
    p = save_weights(weights, tmp_path / "plain.json")
    with pytest.raises(DatasetMismatch, match="controller settings"):
        improved_ann(plant, weights=p)


def test_voltage_scaling_keeps_the_conversion_ratio_and_fixes_a_hot_module(plant):
    """At the design temperature the scale is 1 (the same duty bit for bit); at 68.7 degC it is
    V_mp(G, 25) / V_mp(G, T) > 1, and the case the envelope search found (steady at 287.4 V, 658 ->
    845 W/m2, 1.12x load) settles within the 0.5 % steady-state requirement with it and stays
    volts off without (the network learnt at 25 degC only)."""
    from workbench.controllers.mpp import mpp_map
    from workbench.study.cases import Case, Change
    from workbench.study.verify import verify

    mpp = mpp_map(plant.pv, plant.load.temperature_C)
    plain = make_controller("ann-improved", plant, voltage_scaling=False)
    scaled = make_controller("ann-improved", plant, voltage_scaling=True)
    m = Measurement(0.0, 250.0, 240.0, 30.0, 1.0, 1.0, 1.0, 90.0, 30.0, 240.0, 800.0, 0.5,
                    temperature_C=plant.load.temperature_C)
    assert scaled.voltage_scale(m) == 1.0
    for c in (plain, scaled):
        c.reset(m, 0.5)
    assert scaled.step(m) == plain.step(m)  # k = 1 at the design temperature: the same arithmetic
    hot = replace(m, temperature_C=68.7)
    assert scaled.voltage_scale(hot) == pytest.approx(mpp(800.0, 25.0) / mpp(800.0, 68.7), rel=1e-12)
    assert scaled.voltage_scale(hot) > 1.15
    case = Case(68.7, "steady", 658.0, 287.4, 1.12, (Change("irradiance", 845.0),))
    sse = {}
    # without the residual PD and with the integrator gain the scaling was chosen with (0.1): the
    # PD and the larger integrator of the shipped design (0.2) also shrink the plain network's error
    weak = {"kp_residual": 0.0, "kd_residual": 0.0, "ki": 0.1}
    for name, opt in (("plain", False), ("scaled", True)):
        v = verify(plant, case.scenario(plant), make_controller("ann-improved", plant, voltage_scaling=opt, **weak))
        sse[name] = v.segments[1].metrics.steady_state_error_V
    assert sse["scaled"] < 0.005 * 287.4 < 2.0 < sse["plain"]
    shipped = verify(plant, case.scenario(plant), make_controller("ann-improved", plant))
    assert shipped.segments[1].metrics.steady_state_error_V < 0.005 * 287.4
    with pytest.raises(ParameterError, match="voltage_scaling"):
        make_controller("ann-improved", plant, voltage_scaling="yes")


def test_handover_ramp_law_by_hand(plant):
    """Without charge mode or interlock the ramp starts at the first step: the network sees
    r = v_out(0) + ramp t until r reaches v_ref, then the reference as it is (a later step too)."""
    ctrl = make_controller("ann-improved", plant, startup=None, precharge_fraction=None, ki=0.0,
                           overvoltage_V=None, ramp_V_per_s=2000.0, kp_residual=0.0, kd_residual=0.0, guard=None)
    net = ctrl.net  # with nothing else on, the duty is the network's at the ramped reference
    k = ctrl.voltage_scale(Measurement(0.0, 250.0, 100.0, 30.0, 1.0, 1.0, 1.0, 90.0, 30.0, 100.0, 800.0, 0.5,
                                       temperature_C=plant.load.temperature_C))
    assert k == 1.0
    ctrl.reset(Measurement(0.0, 250.0, 100.0, 30.0, 1.0, 1.0, 1.0, 90.0, 30.0, 100.0, 800.0, 0.5,
                           temperature_C=plant.load.temperature_C), 0.0)
    duties = []
    for t in np.arange(0.0, 0.1, 1e-3):
        v_ref = 250.0 if t < 0.09 else 260.0
        duties.append(ctrl.step(Measurement(t, v_ref, 100.0 + 1000.0 * t, 30.0, 1.0, 1.0, 1.0, 90.0, 30.0, 100.0,
                                            800.0, 0.5, temperature_C=plant.load.temperature_C)))
    t = np.arange(0.0, 0.1, 1e-3)
    expect = np.where(t < 0.09, np.minimum(100.0 + 2000.0 * t, 250.0), 260.0)
    lo, hi = plant.converter.d_min, plant.converter.d_max
    want = [min(max(net(r, 100.0 + 1000.0 * tk, 30.0), lo), hi) for r, tk in zip(expect, t)]
    assert np.allclose(duties, want, rtol=0, atol=1e-12)
    assert np.ptp(duties) > 0.01  # the network saw a moving reference
    with pytest.raises(ParameterError, match="ramp_V_per_s"):
        make_controller("ann-improved", plant, ramp_V_per_s=-1.0)


def test_handover_ramp_removes_the_cold_startup_overshoot(plant):
    """The case the envelope search found (-2.9 degC, start-up to 158.6 V at 985 W/m2, 1.63x load):
    handed over 10 V below with the whole error the network overshoots beyond the 5 % limit; handed
    over 30 V below with the reference ramped at 2 kV/s it stays within it."""
    from workbench.study.cases import Case, Change
    from workbench.study.verify import verify

    case = Case(-2.9, "discharged", 985.0, 158.6, 1.63, (Change("irradiance", 662.0),))
    st = {"v_pv_set_V": 31.81, "ki": 0.25, "z_max": 0.2, "cap": True, "v_pv_fraction": 1.0}
    over = {}
    # without the residual PD and with ki 0.1 (the design the ramp was chosen in: the PD also damps it)
    for name, h, ramp in (("plain", 10.0, None), ("ramp", 30.0, 2000.0)):
        c = make_controller("ann-improved", plant, voltage_scaling=True, ramp_V_per_s=ramp,
                            startup=dict(st, handover_V=h), kp_residual=0.0, kd_residual=0.0, ki=0.1)
        over[name] = verify(plant, case.scenario(plant), c).segments[0].metrics.overshoot_V
    assert over["ramp"] < 0.05 * 158.6 < over["plain"]


def test_residual_pd_law_by_hand(plant):
    """The residual PD adds kp clip(e, +-e_band) and subtracts clip(kd dv_out/dt filtered, +-z_max):
    two controllers that differ only by it, fed the same measurements, differ by exactly that."""
    kw = {"startup": None, "precharge_fraction": None, "ki": 0.0, "overvoltage_V": None, "ramp_V_per_s": None}
    dt = 1.0 / plant.converter.f_sw
    tf = 4 * dt
    base = make_controller("ann-improved", plant, kp_residual=0.0, kd_residual=0.0, **kw)
    pd = make_controller("ann-improved", plant, kp_residual=0.004, kd_residual=2e-5, tf_residual_s=tf, **kw)
    T = plant.load.temperature_C

    def meas(t, v_out):
        return Measurement(t, 250.0, v_out, 30.0, 1.0, 1.0, 1.0, v_out - 5.0, 30.0, 100.0, 800.0, 0.5, temperature_C=T)

    v = [240.0 + 3.0 * i + 0.5 * i * i for i in range(40)]
    for c in (base, pd):
        c.reset(meas(0.0, v[0]), 0.5)
    dv, a = 0.0, dt / (tf + dt)
    for i in range(1, 40):
        m = meas(i * dt, v[i])
        ub, up = base.step(m), pd.step(m)
        dv += a * ((v[i] - v[i - 1]) / dt - dv)
        expect = ub + 0.004 * min(max(250.0 - v[i], -10.0), 10.0) - min(max(2e-5 * dv, -0.05), 0.05)
        expect = min(max(expect, plant.converter.d_min), plant.converter.d_max)
        assert up == pytest.approx(expect, abs=1e-12)
    with pytest.raises(ParameterError, match="kp_residual"):
        make_controller("ann-improved", plant, kp_residual=-1.0)
    with pytest.raises(ParameterError, match="tf_residual_s"):
        make_controller("ann-improved", plant, kd_residual=1e-5, tf_residual_s=0.0)


def test_residual_pd_removes_the_overshoot_after_an_irradiance_step_up(plant):
    """The case the envelope search found (64.7 degC, start-up to 172.7 V at 228 W/m2, power-limited,
    then 986 W/m2): without the residual PD the output overshoots 12 V, beyond the 5 % limit; with the
    shipped PD (kp 0.005 /V, kd 1e-5 s/V) it stays within it."""
    from workbench.study.cases import Case, Change
    from workbench.study.verify import verify

    case = Case(64.7, "discharged", 228.0, 172.7, 1.3, (Change("irradiance", 986.0),))
    over = {}
    for name, kp, kd in (("none", 0.0, 0.0), ("pd", 0.005, 1e-5)):
        c = make_controller("ann-improved", plant, kp_residual=kp, kd_residual=kd)
        over[name] = verify(plant, case.scenario(plant), c).segments[1].metrics.overshoot_V
    assert over["pd"] < 0.05 * 172.7 < over["none"]


def test_residual_pd_enters_the_loop_margins(plant):
    """ann_loop_channels adds kp to C_e and the filtered derivative kd (a/dt)(z-1)/(z-(1-a)): checked
    against the channel without them at two frequencies."""
    import control

    from workbench.ann.analysis import ann_loop_channels, ann_sensitivities
    from workbench.ann.network import IMPROVED_WEIGHTS, load_weights

    jac = ann_sensitivities(load_weights(IMPROVED_WEIGHTS))
    dt, tf = 1 / 30e3, 1 / 30e3
    c0, _ = ann_loop_channels(jac, 250.0, 250.0, 36.0, dt, ki=0.1)
    c1, _ = ann_loop_channels(jac, 250.0, 250.0, 36.0, dt, ki=0.1, kp=0.005, kd=1e-5, tf_s=tf)
    a = dt / (tf + dt)
    for w in (100.0, 5000.0):
        z = np.exp(1j * w * dt)
        extra = 0.005 + 1e-5 * (a / dt) * (z - 1) / (z - (1 - a))
        assert complex(control.evalfr(c1, z)) - complex(control.evalfr(c0, z)) == pytest.approx(extra, rel=1e-9)


def test_integrator_rests_while_the_output_approaches_on_its_own(weights):
    """``approach_s``: the integrator steps by ki e dt, except while e dv/dt > 0 and
    |dv/dt| approach_s > |e| + APPROACH_NOISE_V (dv/dt filtered over tf_residual_s); by hand, step by step, against the
    same controller without the rule, which integrates at every step."""
    dt, tf, ki, ta = 1e-4, 1e-4, 0.1, 0.02
    kw = dict(d_min=0.05, d_max=0.8, ki=ki, z_max=0.5, e_band=20.0, tf_residual_s=tf)
    plain = AnnController(weights, **kw)
    rule = AnnController(weights, approach_s=ta, **kw)
    # the output falls towards 250 V from 262 V at 40 V/s, stops at 250.2 V, then rises away from 250 V
    v = [262.0 - 0.004 * k for k in range(2951)] + [250.2] * 300 + [250.2 + 0.002 * k for k in range(1, 300)]
    for c in (plain, rule):
        c.reset(_measurement(v_out=v[0]), 0.3)
    z_plain, z_rule, dvf = plain.integrator, rule.integrator, 0.0
    rested = moved = 0
    for k in range(1, len(v)):
        m = _measurement(t=k * dt, v_out=v[k])
        plain.step(m)
        rule.step(m)
        dvf += dt / (tf + dt) * ((v[k] - v[k - 1]) / dt - dvf)
        e = 250.0 - v[k]
        z_plain = min(max(z_plain + ki * e * dt, -0.5), 0.5)
        if not (e * dvf > 0.0 and abs(dvf) * ta > abs(e) + APPROACH_NOISE_V):
            z_rule = min(max(z_rule + ki * e * dt, -0.5), 0.5)
            moved += 1
        else:
            rested += 1
        assert plain.integrator == pytest.approx(z_plain, abs=1e-12)
        assert rule.integrator == pytest.approx(z_rule, abs=1e-12)
    assert rested > 50 and moved > 2500  # both branches ran: within 0.7 V of 250 V at 40 V/s it rests
    assert rule.integrator > plain.integrator + 1e-4  # it wound down less while the output fell on its own
    assert rule.settings()["approach_s"] == ta
    with pytest.raises(ParameterError, match="approach_s"):
        AnnController(weights, approach_s=0.0, **kw)
