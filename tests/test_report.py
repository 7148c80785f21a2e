"""Report generation: tables carry the paper's numbers and ours, read from the step outputs; the cache."""

import json

import pytest

from workbench.pipeline.cache import StepCache, step_key
from workbench.pipeline.run import ReportConfig, _run_scenarios
from workbench.report.markdown import headline_table, paper_segments, write_report


@pytest.fixture(scope="module")
def small_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep")
    cfg = ReportConfig(out=out, controllers=("pi",), scenarios=("paper-a", "paper-c"))
    _run_scenarios(cfg)
    return cfg, write_report(cfg)


def test_paper_numbers_from_the_data_file():
    b = paper_segments("paper-b")
    assert [s["ann"]["overshoot_pct"] for s in b] == [1.53, 15.48, 0.0]
    assert b[1]["pid"]["overshoot_V"] == 78.5
    assert paper_segments("paper-a")[0]["ann"]["rise_time_s"] == pytest.approx(0.10962)


def test_report_tables_show_ours_and_the_papers(small_report):
    cfg, path = small_report
    text = path.read_text()
    assert "| paper: ANN | 109.6 | 1.53 | 3.83 | 390.0 |" in text
    m = json.loads((cfg.out / "scenarios" / "paper-a" / "pi" / "metrics.json").read_text())[0]
    assert f"{m['settling_time_s'] * 1e3:.1f}" in text
    assert "power-limited" in text and "243.1 V" in text  # paper-c's 500 W/m2 segment
    assert (cfg.out / "figures" / "paper-c.png").exists()
    head = headline_table(cfg.out, cfg.scenarios, cfg.controllers)
    assert head.count("\n") == 1 + 1 + 3  # header, rule, 1 + 3 segments


def test_cached_scenarios_are_reused(small_report, caplog):
    cfg, _ = small_report
    with caplog.at_level("INFO", logger="workbench"):
        _run_scenarios(cfg)
    assert sum("unchanged, reused" in r.getMessage() for r in caplog.records) == 2


def test_step_cache_key_mismatch(tmp_path):
    c = StepCache(tmp_path)
    k1, k2 = step_key("x", {"a": 1}), step_key("x", {"a": 2})
    assert k1 != k2
    c.put("x", k1, {"v": 3})
    assert c.get("x", k1) == {"v": 3} and c.get("x", k2) is None
    (tmp_path / "x.json").write_text("{truncated")
    assert c.get("x", k1) is None


def test_committed_report_is_what_the_code_makes_of_the_committed_json():
    """Every table of reports/report.md (and the README's headline) regenerates from reports/**.json."""
    from workbench.core.paths import checkout_root
    from workbench.pipeline.run import REPORT_CONTROLLERS, REPORT_SCENARIOS
    from workbench.report.markdown import scenario_table

    REPO = checkout_root()
    if REPO is None:
        pytest.skip("an installed package without its source checkout (reports/): run the tests from a clone")
    out = REPO / "reports"
    text = (out / "report.md").read_text()
    for scn in REPORT_SCENARIOS:
        assert scenario_table(out, scn, REPORT_CONTROLLERS) in text, scn
    head = headline_table(out, REPORT_SCENARIOS, REPORT_CONTROLLERS)
    assert head in text
    assert head in (REPO / "README.md").read_text()


@pytest.mark.slow
def test_fast_pipeline_end_to_end(tmp_path):
    """The whole pipeline at toy size (toy PID grid, smoke dataset, one 8x8 network, paper-a),
    every output under tmp_path: design steps, scenarios for all four controllers, report.md."""
    from pathlib import Path

    from workbench.core.paths import reports_dir
    from workbench.pipeline.run import ReportConfig, run_report

    cfg = ReportConfig(out=tmp_path / "rep", fast=True, scenarios=("paper-a",),
                       pid_spec=Path(__file__).parent / "data" / "pid_spec_fast.toml")
    path = run_report(cfg)
    text = path.read_text()
    for c in ("pid", "baseline-pid", "ann", "ann-improved"):
        m = json.loads((cfg.out / "scenarios" / "paper-a" / c / "metrics.json").read_text())
        assert len(m) == 1 and m[0]["v_ref_V"] == 250.0
    assert "| paper: ANN | 109.6 | 1.53 | 3.83 | 390.0 |" in text
    for f in ("pid_gains.json", "ann_weights.json", "ann_improved.json", "dataset/dataset.npz"):
        assert (cfg.out / "designs" / f).exists(), f
    assert json.loads((cfg.out / "report_run.json").read_text())["elapsed_s"] > 0
    assert not (reports_dir() / "rep").exists()


def test_config_goes_to_the_search_process_and_back_unchanged(tmp_path):
    """The PID's search runs in its own process beside the ANN chain; its configuration travels as
    JSON (no pickle) and comes back equal, paths, tuples and the search budgets included."""
    from workbench.pipeline.run import ReportConfig, _config_from_json, _config_json

    cfg = ReportConfig(out=tmp_path / "r", plant="x.toml", controllers=("pid",), scenarios=("paper-a", "s.toml"),
                       force=True, fast=True, pid_spec=tmp_path / "spec.toml", falsify=(("pid", 8), ("ann", 2)),
                       designs=tmp_path / "d", plan="smoke", workers=2, scheduler="tcp://h:1", heading="h")
    back = _config_from_json(_config_json(cfg))
    assert back == cfg and isinstance(back.out, type(cfg.out))
    assert _config_from_json(_config_json(ReportConfig())) == ReportConfig()


def test_step_processes_run_one_thread_per_library(monkeypatch):
    """The report's step processes get one thread per numerical library unless the user set a
    number (their chains and the search workers already occupy the cores)."""
    from workbench.pipeline.launcher import THREAD_VARIABLES, step_environment

    for name in THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")
    env = step_environment()
    assert env["OPENBLAS_NUM_THREADS"] == "3" and env["PYTHONUNBUFFERED"] == "1"
    assert all(env[n] == "1" for n in THREAD_VARIABLES if n != "OPENBLAS_NUM_THREADS")


def _launched(code):  # a module-level function: the launcher's processes import it by name
    import os
    import sys

    sys.stdout.write(f"{os.environ.get('OMP_NUM_THREADS')} {'torch' in sys.modules}\n")
    sys.stdout.flush()
    return code


def test_launcher_runs_scripts_and_functions_in_warm_processes(tmp_path, capfd):
    """Steps start from the fork server with the step environment, its libraries already loaded,
    and report their exit codes: a script's ``SystemExit``, an exception, a function's return."""
    from workbench.pipeline.launcher import Launcher

    script = tmp_path / "step.py"
    script.write_text("import os, sys\n"
                      "print(os.getcwd(), sys.argv[1:], os.environ['OMP_NUM_THREADS'], 'control' in sys.modules, flush=True)\n"
                      "if sys.argv[1] == 'boom':\n    raise RuntimeError('boom')\n"
                      "raise SystemExit(int(sys.argv[1]))\n")
    run = Launcher()
    assert run.run_script(script, ["0"], tmp_path) == 0
    assert run.run_script(script, ["3"], tmp_path) == 3
    assert run.run_script(script, ["boom"], tmp_path) == 1
    out = capfd.readouterr()
    assert f"{tmp_path} ['0'] 1 True" in out.out and f"{tmp_path} ['3'] 1 True" in out.out
    assert "RuntimeError: boom" in out.err
    assert run.run_function(_launched, (0,)) == 0
    assert run.run_function(_launched, (5,)) == 5
    assert capfd.readouterr().out.count("1 True") == 2


def _fake_steps(monkeypatch, fail=()):
    """run_report with every step replaced by a recorder (no work): the order of the steps."""
    import threading
    import time

    import workbench.report.markdown as markdown
    from workbench.core.errors import WorkbenchError
    from workbench.pipeline import run as pipeline

    log, lock = [], threading.Lock()

    def run_design(cfg, s):
        with lock:
            log.append(("start", s.name))
        time.sleep(0.3 if s.name == "pid" else 0.02)  # the PID design ends after the ANN designs
        if s.name in fail:
            raise WorkbenchError(f"report step '{s.name}' failed")
        with lock:
            log.append(("end", s.name))
        return {"elapsed_s": 0.0}

    class Launcher:
        def stop_all(self):
            return 0

        def run_function(self, fn, args):
            name = f"{fn.__name__}:{args[0][1]}"
            with lock:
                log.append(("start", name))
                log.append(("end", name))
            return 0

    monkeypatch.setattr(pipeline, "_run_design", run_design)
    monkeypatch.setattr(pipeline, "LAUNCHER", Launcher())
    monkeypatch.setattr(markdown, "write_report", lambda cfg: cfg.out / "report.md")
    return log


def test_steps_wait_for_their_inputs_and_only_for_them(tmp_path, monkeypatch):
    """The memory network's study starts once the dataset is made, the ANN study once the PID and
    both networks are; each controller's scenarios after its design, its search after its
    scenarios; a failed input skips the steps that need it (they are not waited for), the others
    run, and the run fails with the step's error."""
    from workbench.core.errors import WorkbenchError
    from workbench.pipeline.run import ReportConfig, design_steps, run_report

    cfg = ReportConfig(out=tmp_path / "rep", designs=tmp_path / "d")
    log = _fake_steps(monkeypatch)
    run_report(cfg)
    at = {e: log.index(e) for e in log}
    assert at[("start", "ann-memory")] > at[("end", "dataset")]
    assert at[("start", "ann-study")] > max(at[("end", "pid")], at[("end", "ann-improved")], at[("end", "ann")])
    assert at[("start", "scenarios_child_main:pid")] > at[("end", "pid")]
    assert at[("start", "search_child_main:pid")] > at[("end", "scenarios_child_main:pid")]
    assert at[("start", "search_child_main:ann-improved")] > at[("end", "ann-improved")]
    assert {n for _, n in log if ":" not in n} == {s.name for s in design_steps(cfg)}

    log = _fake_steps(monkeypatch, fail=("pid",))
    with pytest.raises(WorkbenchError, match="'pid' failed"):
        run_report(ReportConfig(out=tmp_path / "rep2", designs=tmp_path / "d2"))
    started = {n for e, n in log if e == "start"}
    assert "ann-study" not in started and "scenarios_child_main:pid" not in started
    assert ("end", "ann-memory") in log and ("end", "search_child_main:ann-improved") in log


def test_steps_key_on_the_files_they_read(tmp_path):
    """A network is trained again when its dataset was made again, the ANN study run again on new
    designs: the files are part of each step's cache key."""
    from workbench.core.paths import designs_dir
    from workbench.pipeline.run import ReportConfig, design_steps

    by = {s.name: s for s in design_steps(ReportConfig())}
    for n in ("ann", "ann-improved", "ann-memory"):
        assert str(designs_dir() / "dataset" / "manifest.json") in by[n].inputs, n
    assert {str(designs_dir() / f) for f in ("pid_gains.json", "ann_weights.json", "ann_improved.json")} \
        <= set(by["ann-study"].inputs)
    d = tmp_path / "designs"
    by = {s.name: s for s in design_steps(ReportConfig(out=tmp_path / "study", designs=d))}
    for n in ("ann", "ann-improved", "ann-memory"):
        assert str(d / "dataset" / "manifest.json") in by[n].inputs, n
