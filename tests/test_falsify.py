"""Envelope-wide closed-loop verification: requirements, physical bounds, cases, the search, the executors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from workbench.cli.main import main
from workbench.core.errors import ModelFileError, OutputError, ParameterError
from workbench.study.bounds import charge_time_bound, discharge_time_bound, settling_bound
from workbench.study.cases import N_DIMS, Case, Change, case_margins, decode
from workbench.study.falsify import SAMPLES_PER_PERIOD, falsify
from workbench.study.requirements import Requirements, load_requirements
from workbench.study.scenarios import load_scenario, scenario_to_toml
from workbench.study.verify import verify


def _same_margins(a: dict, b: dict, rel=1e-9) -> bool:
    return a.keys() == b.keys() and all((a[k] is None and b[k] is None) or
                                        (a[k] is not None and b[k] is not None and a[k] == pytest.approx(b[k], rel=rel))
                                        for k in a)


# ---------------------------------------------------------------------------------------------
# requirements
# ---------------------------------------------------------------------------------------------


def test_shipped_requirements():
    r = load_requirements()
    assert r.settling_band == pytest.approx(0.02) and r.settling_time_min == pytest.approx(0.1)
    assert r.overshoot_max == pytest.approx(0.05) and r.power_limit_hold == pytest.approx(0.98)
    assert r.settling_limit(0.01) == pytest.approx(0.1) and r.settling_limit(0.2) == pytest.approx(0.3)


@pytest.mark.parametrize("body, match", [
    ('bogus = { value = 1, unit = "1" }', "unknown key"),
    ('settling_band = 2', "must be a table"),
    ('settling_band = { value = 2, unit = "V" }', "not convertible"),
    ('overshoot_max = { value = -5, unit = "%" }', "overshoot_max"),
    ('settling_time_min = { value = 0, unit = "ms" }', "settling_time_min"),
])
def test_bad_requirements_files(tmp_path, body, match):
    base = {"settling_band": '{ value = 2, unit = "%" }', "settling_time_min": '{ value = 100, unit = "ms" }',
            "settling_time_factor": '{ value = 1.5, unit = "1" }', "overshoot_max": '{ value = 5, unit = "%" }',
            "steady_state_error_max": '{ value = 0.5, unit = "%" }',
            "pv_collapse_fraction": '{ value = 70, unit = "%" }', "power_limit_hold": '{ value = 98, unit = "%" }'}
    key = body.split("=")[0].strip()
    lines = [f"{k} = {v}" for k, v in base.items() if k != key] + [body]
    p = tmp_path / "req.toml"
    p.write_text("[requirements]\n" + "\n".join(lines) + "\n")
    with pytest.raises(ModelFileError, match=match):
        load_requirements(p)
    with pytest.raises(ModelFileError, match="directory"):
        load_requirements(tmp_path)


# ---------------------------------------------------------------------------------------------
# physical bounds
# ---------------------------------------------------------------------------------------------


def test_charge_bound_is_the_solution_of_the_energy_balance():
    """Co v' = P / v - v / R integrated numerically reaches v2 at the closed-form time."""
    P, R, Co, v1, v2 = 150.0, 445.0, 260e-6, 20.0, 240.0
    t_bound = charge_time_bound(v1, v2, P, R, Co)

    def hit(t, y):
        return y[0] - v2
    hit.terminal = True
    sol = solve_ivp(lambda t, y: [(P / y[0] - y[0] / R) / Co], (0, 1.0), [v1], events=hit, rtol=1e-10, atol=1e-10)
    assert sol.t_events[0][0] == pytest.approx(t_bound, rel=1e-6)
    assert charge_time_bound(0, 300, 150.0, 445.0, Co) == math.inf  # 300 V needs 202 W
    assert charge_time_bound(200, 100, P, R, Co) == 0.0
    assert discharge_time_bound(250, 150, R, Co) == pytest.approx(R * Co * math.log(250 / 150))


@pytest.mark.slow
def test_settling_bound_is_a_lower_bound_of_the_optimal_start_up(plant):
    """The OCP (a second, independent computation) cannot start up faster than the energy bound,
    and the bound is not loose: it ignores only C1, Cin and the inductors."""
    from workbench.dataset.ocp import OCPConfig, precharged_state, solve_ocp

    G, v_ref, R = 1000.0, 250.0, plant.load.R_load
    cfg = OCPConfig(max_iter=1000)
    n = int(round(0.06 / cfg.interval_s(plant)))
    r = solve_ocp(plant, precharged_state(plant, G, R_load=R), v_ref, G, R, n_intervals=n, config=cfg)
    outside = np.flatnonzero(np.abs(r.v_out_V - v_ref) > 0.02 * v_ref)
    t_ocp = float(r.t_s[outside[-1] + 1])
    b = settling_bound(plant, 0.0, v_ref, G, 25.0, R)
    assert b <= t_ocp <= 1.3 * b, (b, t_ocp)
    assert settling_bound(plant, 250.0, 251.0, G, 25.0, R) == 0.0


# ---------------------------------------------------------------------------------------------
# cases
# ---------------------------------------------------------------------------------------------


def test_decode_covers_the_envelope_and_round_trips(plant, tmp_path):
    rng = np.random.default_rng(1)
    env = plant.load
    kinds = set()
    for u in rng.random((200, N_DIMS)):
        c = decode(u, plant)
        assert env.temperature_min_C <= c.temperature_C <= env.temperature_max_C
        assert env.irradiance_min <= c.irradiance_W_m2 <= env.irradiance_max
        assert env.v_ref_min <= c.v_ref_V <= env.v_ref_max
        assert 1 <= len(c.changes) <= (1 if c.start == "discharged" else 2)
        kinds |= {ch.kind for ch in c.changes}
        assert Case.from_dict(json.loads(json.dumps(c.to_dict()))) == c
        scn = c.scenario(plant)
        assert scn.t_end_s <= 0.4 + 1e-9
    assert kinds == {"reference", "irradiance", "load"}
    assert decode(np.zeros(N_DIMS), plant).temperature_C == env.temperature_min_C
    assert decode(np.ones(N_DIMS), plant).temperature_C == env.temperature_max_C
    p = tmp_path / "case.toml"
    scn = decode(rng.random(N_DIMS), plant).scenario(plant)
    p.write_text(scenario_to_toml(scn))
    assert load_scenario(str(p)).segments == scn.segments
    with pytest.raises(ParameterError, match="12 finite values"):
        decode([0.5] * 3, plant)


def test_margins_of_a_hand_checked_case(plant):
    """A steady start at 1000 W/m2 and 200 V, then a 200 -> 250 V step with the PID: every
    requirement is met, and the margins are the ones worked out from the metrics by hand."""
    req = Requirements()
    case = Case(25.0, "steady", 1000.0, 200.0, 1.0, (Change("reference", 250.0),))
    v = verify(plant, case.scenario(plant), "pid")
    r = case_margins(plant, case, v, req)
    m = v.segments[1].metrics
    b = settling_bound(plant, m.v_start_V, 250.0, 1000.0, 25.0, plant.load.R_load)
    limit = max(0.1, 1.5 * b)
    assert r["margins"]["settling"] == pytest.approx((limit - m.settling_time_s) / limit)
    assert r["margins"]["overshoot"] == pytest.approx((0.05 - m.overshoot_V / 250.0) / 0.05)
    assert r["margins"]["steady_state_error"] == pytest.approx((1.25 - m.steady_state_error_V) / 1.25)
    assert r["margins"]["power_limit_hold"] is None  # 250 V is reachable at 1000 W/m2
    assert r["worst"] > 0


# ---------------------------------------------------------------------------------------------
# the search
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def detuned(tmp_path_factory, plant):
    """A deliberately detuned PID (five times the proportional gain: the loop rings): the search must catch it."""
    out = tmp_path_factory.mktemp("falsify") / "detuned"
    from workbench.controllers.pid import _load_entry, gains_file

    kp = _load_entry(gains_file(), "pid")["gains"]["kp"]
    res = falsify(plant, "pid", out=out, budget=8, seed=3, controller_options={"kp": 5 * kp}, progress=False,
                  figures=False)
    return res, out


@pytest.mark.slow
def test_search_finds_a_planted_violation(detuned):
    res, out = detuned
    s = json.loads((out / "summary.json").read_text())
    assert s["cases"] == 8 and s["cases_with_violation"] >= 1
    assert min(w["margin"] for w in s["worst"].values() if w) < 0
    assert (out / "worst.md").read_text().startswith("# Falsification of `pid`")


@pytest.mark.slow
def test_counterexample_replays_to_the_same_metrics(detuned, plant, tmp_path):
    res, out = detuned
    s = json.loads((out / "summary.json").read_text())
    name = min((n for n, w in s["worst"].items() if w), key=lambda n: s["worst"][n]["margin"])
    path = out / s["counterexamples"][name]
    ki = res.records[s["worst"][name]["key"]]
    case = Case.from_dict(ki["case"])
    from workbench.controllers.pid import _load_entry, gains_file

    v = verify(plant, str(path), "pid", controller_options={"kp": 5 * _load_entry(gains_file(), "pid")["gains"]["kp"]},
               samples_per_period=SAMPLES_PER_PERIOD)
    again = case_margins(plant, case, v, res.requirements)
    assert again["margins"][name] == pytest.approx(s["worst"][name]["margin"], rel=1e-9, abs=1e-12)


@pytest.mark.slow
def test_search_is_seeded_and_resumes(plant, tmp_path):
    a = falsify(plant, "pi", out=tmp_path / "a", budget=4, seed=7, progress=False, figures=False)
    assert a.ran == 4
    again = falsify(plant, "pi", out=tmp_path / "a", budget=6, seed=7, progress=False, figures=False)
    assert again.ran == 2 and again.order[:4] == a.order  # the first four come from cases.jsonl
    b = falsify(plant, "pi", out=tmp_path / "b", budget=4, seed=7, progress=False, figures=False)
    assert b.order == a.order
    assert all(_same_margins(b.records[k]["margins"], a.records[k]["margins"]) for k in a.order)


@pytest.mark.slow
def test_local_workers_give_the_serial_results(plant, tmp_path):
    a = falsify(plant, "pi", out=tmp_path / "serial", budget=2, seed=5, progress=False, figures=False)
    b = falsify(plant, "pi", out=tmp_path / "pool", budget=2, seed=5, workers=2, progress=False, figures=False)
    assert sorted(a.order) == sorted(b.order)
    assert all(_same_margins(b.records[k]["margins"], a.records[k]["margins"]) for k in a.order)


def _twice(x):
    if x == "fail":
        raise ValueError("planted")
    if x == "die":
        import os

        os._exit(3)
    return 2 * x


def test_process_executor_orders_results_raises_errors_and_recovers():
    import os

    from workbench.core.executor import ProcessExecutor, WorkerLost

    ex = ProcessExecutor(2)
    try:
        seen = []
        assert ex.map(_twice, range(7), lambda k, r: seen.append((k, r))) == [2 * k for k in range(7)]
        assert sorted(seen) == [(k, 2 * k) for k in range(7)]
        pids = [w.proc.pid for w in ex._pool]
        with pytest.raises(ValueError, match="planted"):
            ex.map(_twice, [1, "fail", 2])
        assert ex._pool == [] and not any(os.path.exists(f"/proc/{pid}") for pid in pids)  # ended and reaped
        with pytest.raises(WorkerLost, match="exit status 3"):
            ex.map(_twice, [1, "die"])
        assert ex.map(_twice, [5]) == [10]  # new workers after an error
    finally:
        ex.close()
    assert ex._pool == []


def test_a_store_line_cut_short_is_dropped_and_appends_start_on_a_new_line(tmp_path):
    from workbench.study.cases import Case
    from workbench.study.falsify import _load_store

    case = Case(25.0, "discharged", 800.0, 240.0, 1.0, ())
    good = json.dumps({"key": case.key(), "case": case.to_dict(), "error": None, "margins": {}, "worst": None,
                       "detail": {}, "segments": [], "wall_s": 0.1})
    store = tmp_path / "cases.jsonl"
    store.write_text(good + "\n" + '{"key": "b", "marg')
    assert list(_load_store(store)) == [case.key()]
    assert store.read_text() == good + "\n"


@pytest.mark.slow
def test_dask_local_cluster_gives_the_serial_results(plant, tmp_path):
    from dask import distributed
    a = falsify(plant, "pi", out=tmp_path / "serial", budget=2, seed=11, progress=False, figures=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        b = falsify(plant, "pi", out=tmp_path / "dask", budget=2, seed=11, scheduler=cl.scheduler_address,
                    progress=False, figures=False)
    assert sorted(a.order) == sorted(b.order)
    assert all(_same_margins(b.records[k]["margins"], a.records[k]["margins"]) for k in a.order)


@pytest.mark.parametrize("args, match", [
    (["--budget", "0"], "--budget 0 is out of range"),
    (["--budget", "x"], "must be a whole number"),
    (["--workers", "0"], "--workers 0 is out of range"),
    (["--seed", "-1"], "--seed -1 is out of range"),
    (["--controller", "nope"], "unknown controller"),
    (["--scheduler", "tcp://127.0.0.1:9"], "scheduler tcp://127.0.0.1:9 is unreachable"),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, match):
    out = tmp_path / "out"
    argv = ["falsify", "--controller", "pid", "--out", str(out)] + args
    if "--controller" in args:
        argv = ["falsify", "--out", str(out)] + args
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]
    assert not out.exists()


def test_output_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["falsify", "--controller", "pi", "--budget", "1", "--out", str(f)]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert f.read_text() == "x"


def test_a_folder_of_another_design_is_not_resumed(plant, tmp_path, capsys):
    out = tmp_path / "f"
    falsify(plant, "pi", out=out, budget=1, seed=0, progress=False, figures=False)
    with pytest.raises(OutputError, match="another plant, controller design or requirements"):
        falsify(plant, "pi", out=out, budget=1, seed=0, progress=False, figures=False,
                requirements=Requirements(overshoot_max=0.1))
    assert main(["falsify", "--controller", "pid", "--budget", "1", "--out", str(out)]) == 2
    assert "identity.json differs" in capsys.readouterr().err


def test_worst_case_figures_replay_the_searched_design(plant, tmp_path, monkeypatch):
    """The figures of the worst cases run the design that was searched (its controller options), not the
    shipped one: a study's search of its own designs for another plant failed there."""
    import workbench.study.falsify as fz

    seen = []
    real = fz.verify

    def recording(plant_, scenario, controller, **kw):
        if isinstance(controller, str):  # by registry name (the cases run a controller object made with the options)
            seen.append(kw.get("controller_options"))
        return real(plant_, scenario, controller, **kw)

    monkeypatch.setattr(fz, "verify", recording)
    opts = {"kp": 2e-4, "ki": 0.1}
    falsify(plant, "pi", out=tmp_path / "f", budget=1, seed=1, controller_options=opts, progress=False)
    assert seen and all(o == opts for o in seen)


def test_steady_state_error_judged_only_where_the_module_can_reach_its_band():
    """Near the power limit (243 W/m2, 28.7 degC, 1.52x load: reachable 206.4 V) a target of 206.2 V
    from 194.4 V: the 2 % band's bound (0.087 s) fits a 0.19 s segment, the 0.5 % band's (0.195 s)
    does not, so settling is judged and the steady-state error is not; 30 V lower both are."""
    from types import SimpleNamespace

    from workbench.model.plant import load_plant
    from workbench.study.cases import segment_margins
    from workbench.study.requirements import load_requirements

    plant, req = load_plant(), load_requirements(None)
    R = 1.52 * plant.load.R_load

    def verdict(target):
        m = SimpleNamespace(t_start_s=0.02, t_end_s=0.21, feasible=True, v_target_V=target, v_start_V=194.45,
                            irradiance_W_m2=243.0, settled=True, settling_time_s=0.05, overshoot_V=0.0,
                            steady_state_error_V=1.4)
        return SimpleNamespace(metrics=m, v_pv_tail_V=30.8, v_mp_V=30.8, v_reachable_V=206.4)

    edge = segment_margins(plant, verdict(206.2), 205.0, req, 28.7, R)
    assert "settling" in edge and "steady_state_error" not in edge
    below = segment_margins(plant, verdict(176.2), 175.0, req, 28.7, R)
    assert "steady_state_error" in below and below["steady_state_error"][0] < 0   # 1.4 V > 0.88 V: judged, fails


def test_summary_marks_a_finished_set(plant, tmp_path, monkeypatch):
    """summary.json is written last and removed when a run starts on the folder: a rerun with a
    larger budget interrupted before its end leaves the cases (resumable) but no summary beside
    them; a stale counterexample of a requirement with no case is removed when the set is written."""
    import scipy.optimize

    out = tmp_path / "f"
    falsify(plant, "pi", out=out, budget=2, seed=7, progress=False, figures=False)
    assert (out / "summary.json").is_file()
    (out / "counterexamples" / "no_such_requirement.toml").write_text("stale")
    n = len((out / "cases.jsonl").read_text().splitlines())

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(scipy.optimize, "differential_evolution", interrupted)
    with pytest.raises(KeyboardInterrupt):
        falsify(plant, "pi", out=out, budget=8, seed=7, progress=False, figures=False)
    assert not (out / "summary.json").exists()
    assert len((out / "cases.jsonl").read_text().splitlines()) >= n
    monkeypatch.undo()
    falsify(plant, "pi", out=out, budget=8, seed=7, progress=False, figures=False)
    assert (out / "summary.json").is_file()
    assert not (out / "counterexamples" / "no_such_requirement.toml").exists()


def test_search_sub_steps_against_a_fine_integration(plant):
    """SAMPLES_PER_PERIOD (the sub-steps of the search's runs): the requirement margins of
    envelope cases (a discharged start and a steady start with two changes, PID and improved ANN)
    agree with a run at 80 sub-steps per period, the integrator's error second order in the sub-step."""
    from workbench.study.cases import case_margins, decode
    from workbench.study.requirements import load_requirements

    req = load_requirements()
    cases = [decode(np.array(u), plant) for u in ([0.3, 0.1, 0.6, 0.4, 0.5, 0.9, 0.1, 0.7, 0.0, 0.5, 0.3, 0.0],
                                                   [0.8, 0.9, 0.3, 0.7, 0.3, 0.2, 0.5, 0.2, 0.5, 0.9, 0.8, 0.5])]
    assert {c.start for c in cases} == {"discharged", "steady"}
    for case, ctrl in zip(cases, ("pid", "ann-improved")):
        scn = case.scenario(plant)
        coarse = case_margins(plant, case, verify(plant, scn, ctrl, samples_per_period=SAMPLES_PER_PERIOD), req)["margins"]
        fine = case_margins(plant, case, verify(plant, scn, ctrl, samples_per_period=80), req)["margins"]
        assert coarse.keys() == fine.keys() and any(v is not None for v in coarse.values())
        for k in coarse:
            assert (coarse[k] is None) == (fine[k] is None)
            if coarse[k] is not None:
                assert coarse[k] == pytest.approx(fine[k], abs=1e-5), (case, ctrl, k)
