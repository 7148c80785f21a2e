"""Steady-state anchors: the value and slope terms, their effect on training, bad input."""

import numpy as np
import pytest
import torch

from workbench.ann.anchors import Anchors, input_matrix, steady_anchors
from workbench.ann.network import AnnArchitecture, FastAnn, random_weights
from workbench.core.errors import ParameterError

SIGNALS = ("v_ref", "v_out", "v_pv")


def _anchors(n=40, seed=0, **kw):
    rng = np.random.default_rng(seed)
    vr = rng.uniform(150, 300, n)
    S = np.column_stack([vr, vr + rng.normal(0, 0.5, n), rng.uniform(30, 38, n)])
    d = np.clip(1 - 0.9 * np.sqrt(S[:, 2] / vr), 0.05, 0.8)
    return Anchors(SIGNALS, S, d, {"v_out": -0.002, "v_pv": 0.0}, **kw)


def test_input_matrix_forms_the_error():
    M = input_matrix(("v_ref", "v_out", "v_pv", "e"), SIGNALS)
    np.testing.assert_array_equal(M, [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, -1, 0]])


def test_terms_against_numpy_and_casadi():
    """The value term is the MSE of the numpy forward pass; the slopes are CasADi's Jacobian."""
    from workbench.ann.analysis import ann_sensitivities
    from workbench.ann.train import torch_module

    w = random_weights(AnnArchitecture(hidden=(6, 5), d_min=0.05, d_max=0.8), seed=4,
                       input_mean=[220.0, 220.0, 34.0, 0.0], input_scale=[45.0, 45.0, 3.0, 5.0], gain=3.0)
    a = _anchors(w_slope=1.0, slope_scale=1e-3)
    net = torch_module(w)
    value, slope = a.torch_terms(net, w.architecture.inputs, torch.float64)
    fast = FastAnn(w)
    pred = np.array([fast(*s) for s in a.S])
    value, slope = value.detach(), slope.detach()
    assert float(value) == pytest.approx(np.mean((pred - a.duty) ** 2), rel=1e-12)
    jac = ann_sensitivities(w)
    J = np.array([np.array(jac(s)).ravel() for s in a.S])
    expect = np.mean(((J[:, [1, 2]] - np.array([-0.002, 0.0])) / 1e-3) ** 2)
    assert float(slope) == pytest.approx(expect, rel=1e-10)


def _slope_errors(weights, a):
    from workbench.ann.analysis import ann_sensitivities

    jac = ann_sensitivities(weights)
    J = np.array([np.array(jac(s)).ravel() for s in a.S])
    return J[:, 1:] - np.array([a.slopes["v_out"], a.slopes["v_pv"]])


def test_anchors_pull_the_trained_slopes_to_the_law():
    from test_ann import _tiny_data  # the same synthetic data as the training tests

    from workbench.ann.train import TrainConfig, _run_key, train

    data = _tiny_data()
    a = _anchors(n=60, w_value=1.0, w_slope=0.1, slope_scale=1e-3)
    cfg = TrainConfig(hidden=(6, 6), epochs=15, batch_size=64, lr=1e-2, seed=3)
    plain = train(data, cfg, progress=False)
    anchored = train(data, cfg, progress=False, anchors=a)
    rms = lambda w: float(np.sqrt(np.mean(_slope_errors(w, a) ** 2)))  # noqa: E731
    assert rms(anchored.weights) < 0.5 * rms(plain.weights)
    meta = anchored.weights.meta["anchors"]
    assert meta["n"] == 60 and meta["sha256"] == a.sha256()
    assert meta["slope_rms"] == pytest.approx(rms(anchored.weights), rel=1e-6)
    # the anchors are part of a run's identity (a plain run's checkpoint is not resumed)
    assert _run_key(data, cfg, a) != _run_key(data, cfg)


def test_steady_anchors_are_operating_points(plant):
    from workbench.model.operating import operating_point

    a = steady_anchors(plant, kp=0.0015, v_pv_slope=0.0, irradiances=[600.0, 1000.0], v_refs=[200.0, 250.0],
                       load_factors=(1.0,))
    assert a.n == 4 and a.slopes == {"v_out": -0.0015, "v_pv": 0.0}
    op = operating_point(plant, 1000.0, 250.0)
    k = int(np.flatnonzero((a.S[:, 0] == 250.0) & np.isclose(a.S[:, 2], op.v_pv_V))[0])
    assert a.S[k, 1] == pytest.approx(op.v_out_V) and a.duty[k] == pytest.approx(op.duty)
    free = steady_anchors(plant, kp=0.001, irradiances=[1000.0], v_refs=[250.0], load_factors=(1.0,))
    assert free.slopes == {"v_out": -0.001}


@pytest.mark.parametrize("kwargs, match", [
    ({"slopes": {"i_L1": 0.0}}, "not among the signals"),
    ({"S": np.zeros((3, 2))}, "do not match"),
    ({"duty": np.array([0.5, np.nan, 0.5])}, "finite"),
    ({"slope_scale": 0.0}, "slope_scale"),
    ({"per_batch": 0}, "per_batch"),
    ({"w_slope": -1.0}, "w_slope"),
])
def test_bad_anchors(kwargs, match):
    base = {"signals": SIGNALS, "S": np.full((3, 3), 200.0), "duty": np.full(3, 0.5), "slopes": {"v_out": -0.001}}
    base.update(kwargs)
    with pytest.raises(ParameterError, match=match):
        Anchors(**base)
    with pytest.raises(ParameterError, match="kp"):
        steady_anchors(None, kp=-1.0)


def _design_script():
    import workbench.ann.improved_design as mod

    return mod


def test_integrator_rule_needs_margins_and_the_power_limit_check(monkeypatch):
    d = _design_script()

    def row(ki, unstable=0, violations=0, no_eq=0):
        return {"ki": ki, "n_unstable": unstable, "n_violations": violations, "no_equilibrium_reachable": no_eq,
                "worst": {}}

    sweep = [row(0.0, violations=2), row(0.05), row(0.1, violations=3), row(0.2, unstable=1), row(0.5, no_eq=1)]
    assert d.choose_ki(sweep) == 0.05            # 0.1 adds violations, 0.2 is unstable, 0.5 loses an equilibrium
    monkeypatch.setattr(d, "power_limit_check", lambda plant, ctrl: [{"ok": ctrl != 0.05}])
    assert d.choose_ki(sweep, plant=None, make=lambda ki: ki) == 0.0   # vetoed by the power-limit check
    assert sweep[1]["power_limit_check"] == [{"ok": False}]
    assert d.choose_ki([row(0.0)]) == 0.0
    # with the spec, the phase-margin reserve: 0.2 (PM 58.9) passes, 0.5 (PM 53.8) does not (45 + 10 deg)
    from workbench.tuning.margins import MarginSpec

    spec = MarginSpec(pm_min_deg=45.0, gm_min_db=6.0, ms_max=1.7)
    pm = [row(0.0), row(0.2), row(0.5)]
    for r, p in zip(pm, (62.4, 58.9, 53.8)):
        r["worst"] = {"worst_phase_margin_deg": p}
    assert d.choose_ki(pm) == 0.5 and d.choose_ki(pm, spec=spec) == 0.2
    # no gain with the reserve (the 4 mH / 330 uF converter's 50.6 deg at 0.05, 46 at 0.1): the largest
    # within the spec alone, still subject to the power-limit check
    low = [row(0.0), row(0.05), row(0.1), row(0.2, violations=3)]
    for r, p in zip(low, (52.5, 50.6, 46.0, 40.0)):
        r["worst"] = {"worst_phase_margin_deg": p}
    assert d.choose_ki(low, spec=spec) == 0.1
    monkeypatch.setattr(d, "power_limit_check", lambda plant, ctrl: [{"ok": ctrl != 0.1}])
    assert d.choose_ki(low, plant=None, make=lambda ki: ki, spec=spec) == 0.05
    pm[1]["worst"]["worst_phase_margin_deg"] = 56.0  # with the reserve available it is preferred
    assert d.choose_ki(pm, spec=spec) == 0.2


@pytest.mark.slow
def test_integrator_authority_covers_the_network_error():
    """The shipped design keeps 0.05 (its network's largest steady duty error is 0.025); the shipped
    network on a lossier converter than it was trained for gets 1.5 times its larger error, with
    which the integrator holds every reachable reference of the grid (equilibrium v_out = v_ref)."""
    from dataclasses import replace

    from workbench.ann.analysis import ann_envelope
    from workbench.ann.controller import improved_ann
    from workbench.model.plant import load_plant

    d = _design_script()
    plant = load_plant()
    z, info = d.integrator_authority(plant, improved_ann(plant))
    assert z == d.INTEGRATOR_AUTHORITY and abs(info["max_error"]) * d.AUTHORITY_FACTOR < z  # the shipped design
    # 1 ohm inductors and a 0.3 ohm switch: the steady duty the losses ask for is off the network's
    other = replace(plant, converter=replace(plant.converter, r_L1=1.0, r_L2=1.0, r_L3=1.0, r_ds_on=0.3))
    z, info = d.integrator_authority(other, improved_ann(other))
    assert info["n_points"] > 0 and d.INTEGRATOR_AUTHORITY < z < d.AUTHORITY_MAX
    assert z == pytest.approx(d.AUTHORITY_FACTOR * abs(info["max_error"]), rel=1e-12)
    held = {}
    for zm in (d.INTEGRATOR_AUTHORITY, z):
        eqs = ann_envelope(other, improved_ann(other, ki=0.1, z_max=zm))
        reachable = [e for e in eqs if e.reference_feasible]
        held[zm] = sum(e.exists and abs(e.error_V) < 1e-6 for e in reachable)
    assert held[z] == len(reachable) > 0  # at 25 degC 0.05 holds them too: the largest error is at -10 degC
    assert held[d.INTEGRATOR_AUTHORITY] <= held[z]


def test_anchored_training_resumes_bit_identically(tmp_path):
    """Anchors drawn per minibatch from a per-epoch seed: an interrupted run ends identically."""
    from test_ann import _tiny_data

    from workbench.ann.train import TrainConfig, train

    data = _tiny_data(1)
    a = _anchors(n=50, w_value=1.0, w_slope=0.1, per_batch=16)
    cfg = TrainConfig(hidden=(5, 5), epochs=6, batch_size=128, seed=2)
    full = train(data, cfg, progress=False, anchors=a)
    ck = tmp_path / "ck.npz"
    part = train(data, cfg, checkpoint=ck, progress=False, stop_after=2, anchors=a)
    assert len(part.val_mse) == 2
    plain = train(data, cfg, checkpoint=ck, progress=False, stop_after=1)   # other key: starts afresh
    assert plain.resumed_from == 0
    part = train(data, cfg, checkpoint=ck, progress=False, stop_after=2, anchors=a)
    rest = train(data, cfg, checkpoint=ck, progress=False, anchors=a)
    assert rest.resumed_from == 2 and rest.val_mse == full.val_mse and rest.best_epoch == full.best_epoch
    for (W, b), (W2, b2) in zip(full.weights.layers, rest.weights.layers):
        assert np.array_equal(W, W2) and np.array_equal(b, b2)


def test_charge_rule_falls_back_to_the_fewest_violations(monkeypatch, caplog):
    """On a plant where no trim gain meets the spec the stable gain with the fewest violations is
    taken (said on stderr) instead of stopping the study; no stable gain at all is an error."""
    from workbench.core.errors import WorkbenchError
    from workbench.model.plant import load_plant
    from workbench.tuning.margins import MarginSpec

    d = _design_script()
    plan = {0.25: (True, 3, 40.0), 0.5: (True, 1, 38.0), 1.0: (True, 1, 41.0), 2.0: (False, 0, 10.0)}

    class T:
        def __init__(self, ki):
            self.ki = ki

        def worst(self):
            stable, _, pm = plan[self.ki]
            return {"all_stable": stable, "worst_phase_margin_deg": pm}

        def violations(self, spec):
            return ["x"] * plan[self.ki][1]

    monkeypatch.setattr(d, "charge_margin_table", lambda plant, st, temperatures: (T(st.ki), []))
    spec = MarginSpec(pm_min_deg=45.0, gm_min_db=6.0, ms_max=1.7)
    st, rows, table = d.choose_charge(load_plant(), spec)
    assert st.ki == 1.0 and table.ki == 1.0        # 1 violation, PM 41 beats 0.5's 38; 2.0 is unstable
    assert any(r.levelname == "WARNING" and "no start-up trim gain" in r.getMessage() for r in caplog.records)
    assert all("_st" not in r and "_table" not in r for r in rows)
    plan.update({k: (False, 0, 0.0) for k in plan})
    with pytest.raises(WorkbenchError, match="stable"):
        d.choose_charge(load_plant(), spec)
