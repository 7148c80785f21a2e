"""Optimal-control problem on the averaged model: reaches references, respects the diode and
duty bounds, matches an independent integration, labels power-limited targets, fails loudly."""

import numpy as np
import pytest

from workbench.core.errors import ParameterError, SolverFailed
from workbench.dataset.ocp import STATE_SCALE, OCPConfig, integrate_duty, precharged_state, reference_model, solve_ocp
from workbench.model.operating import operating_point

I_L1, I_L2, I_L3, V_CO = 1, 3, 4, 5


@pytest.fixture(scope="module")
def down_step(plant):
    """1000 W/m2, 250 V steady state -> 200 V, 45 ms."""
    op = operating_point(plant, 1000.0, 250.0)
    return op, solve_ocp(plant, op.x, 200.0, 1000.0, n_intervals=90, d_prev=op.duty)


def test_down_step_reaches_reference(down_step):
    _, res = down_step
    assert res.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    k40 = int(round(0.040 / (res.t_s[1] - res.t_s[0])))
    assert abs(res.v_out_V[k40] - 200.0) < 1.0
    assert abs(res.v_out_V[-1] - 200.0) < 1.0


def test_down_step_limited_by_co_discharging_into_load(plant, down_step):
    """With i_L1, i_L2 >= 0 the output cannot fall faster than Co discharging into R (no 4 ms step)."""
    _, res = down_step
    c = plant.converter
    k_out = plant.load.R_load / (plant.load.R_load + c.esr_Co)
    tau = plant.load.R_load * c.Co / k_out
    bound = res.x[0, V_CO] * np.exp(-res.t_s / tau)
    assert np.all(res.x[:, V_CO] >= bound - 0.05)
    t_reach = res.t_s[np.argmax(res.v_out_V <= 201.0)]
    assert t_reach >= tau * np.log(250.0 / 201.0) - 1e-3  # about 25 ms, not 4 ms
    # the diode bounds are what holds it: both currents sit at zero during the discharge
    during = (res.t_s > 0.005) & (res.t_s < 0.02)
    assert np.max(res.x[during, I_L1]) < 0.05 and np.max(res.x[during, I_L2]) < 0.2


def test_bounds_respected(plant, down_step):
    _, res = down_step
    c, cfg = plant.converter, OCPConfig()
    tol = 1e-6
    assert np.all(res.duty >= c.d_min - tol) and np.all(res.duty <= c.d_max + tol)
    assert np.all(res.x[:, [I_L1, I_L2, I_L3]] >= -tol)
    assert np.all(res.x[:, I_L1] <= cfg.i_L1_max_A + tol)
    assert np.all(res.x[:, [I_L2, I_L3]] <= cfg.i_L23_max_A + tol)
    assert np.all(res.v_pv_V >= cfg.v_pv_min_V - tol) and np.all(res.v_out_V <= c.v_out_max + tol)


def test_dynamics_residual_against_the_check_integration(plant, down_step):
    _, res = down_step
    assert res.residual_v_out_V < 0.01
    assert res.residual_state < 1e-3
    # and once more, by hand, with a looser integration
    dt = res.t_s[1] - res.t_s[0]
    x = integrate_duty(plant, res.x[0], res.duty, res.irradiance_W_m2, res.load_ohm, res.temperature_C, dt,
                       rtol=1e-7, atol=1e-7)
    assert np.max(np.abs(x - res.x) / STATE_SCALE) < 1e-3


def test_check_integration_against_solve_ivp(plant):
    """The CVODES check (integrate_duty) against a second solver: scipy's DOP853 at 1e-12 on the same
    averaged model, a random duty sequence from the idle precharged state, irradiance and load steps."""
    from scipy.integrate import solve_ivp

    from workbench.model.averaged import averaged_model

    rng = np.random.default_rng(3)
    n, dt, T = 40, 6e-4, 25.0
    duty = 0.35 + 0.3 * rng.random(n)
    G = np.where(np.arange(n) < 20, 900.0, 500.0)
    R = np.where(np.arange(n) < 30, plant.load.R_load, 0.6 * plant.load.R_load)
    x0 = precharged_state(plant, 900.0, T, plant.load.R_load)
    got = integrate_duty(plant, x0, duty, G, R, T, dt)
    f = averaged_model(plant).f
    x, ref = np.array(x0, dtype=float), [np.array(x0, dtype=float)]
    for k in range(n):
        sol = solve_ivp(lambda _t, y, k=k: np.asarray(f(y, duty[k], G[k], T, R[k])).ravel(), (0.0, dt), x,
                        method="DOP853", rtol=1e-12, atol=1e-12 * STATE_SCALE)
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    assert got.shape == (n + 1, 6)
    assert np.max(np.abs(got - ref) / STATE_SCALE) < 1e-7
    assert np.max(np.abs(got[:, 5] - ref[:, 5])) < 1e-5  # V
    assert integrate_duty(plant, x0, [], [], [], T, dt).shape == (1, 6)


def test_startup_from_precharged_state_with_active_current_limit(plant):
    x0 = precharged_state(plant, 1000.0)
    assert 30.0 < x0[V_CO] < 40.0 and np.all(x0[[I_L1, I_L2]] > 0)
    cfg = OCPConfig(i_L23_max_A=3.0)
    res = solve_ocp(plant, x0, 200.0, 1000.0, n_intervals=80, config=cfg)
    assert np.max(res.x[:, I_L2]) <= 3.0 + 1e-6
    assert np.max(res.x[:, I_L2]) > 2.95  # the limit is active during the charge
    assert abs(res.v_out_V[60] - 200.0) < 2.0  # 30 ms
    assert res.residual_v_out_V < 0.05


def test_power_limited_target_gives_best_reachable_voltage(plant):
    R = 0.5 * plant.load.R_load
    op0 = operating_point(plant, 1000.0, 235.0, R_load=R)
    target = operating_point(plant, 1000.0, 280.0, R_load=R)
    assert op0.feasible and not target.feasible and target.reason == "power_limit"
    res = solve_ocp(plant, op0.x, 280.0, 1000.0, R, n_intervals=100, d_prev=op0.duty)
    k_keep = 70  # 35 ms; the last 15 ms are the horizon's tail
    assert abs(res.v_out_V[k_keep] / target.v_out_max_V - 1.0) < 0.01
    assert np.all(res.v_out_V[:k_keep] < target.v_out_max_V * 1.005)


def test_discharged_start_is_rejected_with_a_hint(plant):
    with pytest.raises(ParameterError, match="precharged_state"):
        solve_ocp(plant, np.zeros(6), 200.0, 1000.0, n_intervals=10)


@pytest.mark.parametrize("kwargs, match", [
    ({"v_ref": [200.0] * 5, "irradiance": [1000.0] * 6}, "one value per control interval"),
    ({"v_ref": 200.0, "irradiance": 2000.0, "n_intervals": 6}, "irradiance"),
    ({"v_ref": 200.0, "irradiance": 1000.0, "n_intervals": 1}, "at least 2"),
    ({"v_ref": np.nan, "irradiance": 1000.0, "n_intervals": 6}, "finite"),
])
def test_bad_profiles(plant, kwargs, match):
    op = operating_point(plant, 1000.0, 250.0)
    with pytest.raises(ParameterError, match=match):
        solve_ocp(plant, op.x, **kwargs)


@pytest.mark.parametrize("field, value", [("substeps", 0), ("control_periods", 1.5), ("w_duty_rate", -1.0),
                                          ("tol", 0.0), ("reference_tau_ms", -1.0), ("reference_tau_ms", 2000.0)])
def test_bad_config(field, value):
    with pytest.raises(ParameterError, match=field):
        OCPConfig(**{field: value})


def test_solver_failure_is_an_error(plant):
    op = operating_point(plant, 1000.0, 250.0)
    with pytest.raises(SolverFailed, match="IPOPT status"):
        solve_ocp(plant, op.x, 200.0, 1000.0, n_intervals=12, d_prev=op.duty, config=OCPConfig(max_iter=1))


def test_residual_check_rejects(plant):
    op = operating_point(plant, 1000.0, 250.0)
    with pytest.raises(SolverFailed, match="independent integration"):
        solve_ocp(plant, op.x, 230.0, 1000.0, n_intervals=12, d_prev=op.duty,
                  config=OCPConfig(residual_tol_V=1e-12))


def test_down_step_at_half_irradiance_discharges_monotonically(plant):
    """Regression: a guess at the target's steady state led IPOPT to a poor local optimum that
    first pumped the output up and short-circuited the module; holding the initial state does not."""
    op = operating_point(plant, 545.0, 187.3)
    res = solve_ocp(plant, op.x, 150.0, 545.0, n_intervals=105, d_prev=op.duty)
    assert np.max(res.v_out_V) < 187.3 + 0.5
    assert np.min(res.v_pv_V[:75]) > 30.0
    assert abs(res.v_out_V[75] - 150.0) < 1.5  # 37.5 ms: the natural discharge takes about 26 ms


def test_reference_model_is_the_exact_first_order_response():
    dt, tau = 5e-4, 8e-3
    vr = np.r_[np.full(10, 220.0), np.full(10, 180.0)]
    v = reference_model(vr, 200.0, dt, tau)
    k = np.arange(10)
    np.testing.assert_allclose(v[:10], 220.0 - 20.0 * np.exp(-k * dt / tau), rtol=0, atol=1e-12)
    v10 = 220.0 - 20.0 * np.exp(-10 * dt / tau)
    np.testing.assert_allclose(v[10:], 180.0 + (v10 - 180.0) * np.exp(-k * dt / tau), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(reference_model(vr, 200.0, dt, 0.0), vr)


def test_reference_model_tracking_follows_the_model(plant):
    """With reference_tau_ms the optimum follows the first-order model from the initial output,
    not the step: closer to the model, and slower, than the step-tracking optimum."""
    op = operating_point(plant, 1000.0, 200.0)
    cfg = OCPConfig(reference_tau_ms=8.0)
    r = solve_ocp(plant, op.x, 220.0, 1000.0, n_intervals=90, d_prev=op.duty, config=cfg)
    step = solve_ocp(plant, op.x, 220.0, 1000.0, n_intervals=90, d_prev=op.duty)
    expect = reference_model(np.full(90, 220.0), float(r.v_out_V[0]), cfg.interval_s(plant), 8e-3)
    np.testing.assert_allclose(r.v_track_V, expect, atol=0.01)  # v_out[0] is taken with d_0, the model starts with d_prev
    np.testing.assert_array_equal(step.v_track_V, step.v_ref_V)
    dev = np.max(np.abs(r.v_out_V[:90] - r.v_track_V))
    assert dev < 2.0
    assert dev < 0.5 * np.max(np.abs(step.v_out_V[:90] - r.v_track_V))
    assert abs(r.v_out_V[-1] - 220.0) < 0.5 and r.residual_v_out_V < 0.01


def test_compiled_blocks_give_the_same_solution(plant, tmp_path, monkeypatch):
    """The derivative blocks compiled to C (workbench.dataset.compiled) against CasADi's virtual
    machine: the same OCP solution (the same operations in the same order), and a library is only
    taken for the blocks whose source it was compiled from."""
    from workbench.dataset import compiled, ocp

    if compiled.compiler() is None:
        pytest.skip("no C compiler (apt-get install -y gcc; .ci/run installs it)")
    op = operating_point(plant, 1000.0, 250.0)
    cfg = OCPConfig()
    ocp._transcription.cache_clear()
    ref = solve_ocp(plant, op.x, 230.0, 1000.0, n_intervals=12, d_prev=op.duty)
    lib = compiled.compile_blocks(ocp.nlp_blocks(plant, cfg), tmp_path, progress=False)
    assert lib is not None and lib.is_file()
    monkeypatch.setenv(compiled.BUILD_DIR_ENV, str(tmp_path))
    blocks = compiled.with_compiled(ocp.nlp_blocks(plant, cfg))
    assert {blocks[k].class_name() for k in compiled.DERIVATIVE_BLOCKS} == {"External"}
    assert blocks["g"].class_name() == "SXFunction"
    other = OCPConfig(v_scale_V=2 * cfg.v_scale_V)  # a cost of the blocks: another source
    assert compiled.with_compiled(ocp.nlp_blocks(plant, other))["h"].class_name() == "SXFunction"
    try:
        ocp._transcription.cache_clear()
        got = solve_ocp(plant, op.x, 230.0, 1000.0, n_intervals=12, d_prev=op.duty)
    finally:
        ocp._transcription.cache_clear()
    assert got.iterations == ref.iterations
    np.testing.assert_allclose(got.duty, ref.duty, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(got.x, ref.x, rtol=1e-12, atol=1e-12)
