"""The pipeline's scheduler and its cache keys: order, capacity, failure of an input, resumption,
and keys that follow each step's own code.

The scheduler is checked on steps that only record when they start and end (no work); the code
keys against the import graph read independently from the source.
"""

from __future__ import annotations

import threading
import time

import pytest

from workbench.core.errors import ParameterError, WorkbenchError
from workbench.pipeline.cache import StepCache, code_fingerprint, module_closure, step_key
from workbench.pipeline.graph import Step, critical_paths, run_graph


class Recorder:
    """Step bodies that sleep, record (start, end, cores) and fail on demand."""

    def __init__(self):
        self.lock = threading.Lock()
        self.events = []
        self.active = 0
        self.peak = 0

    def step(self, name, after=(), sleep=0.05, fail=False, **kw):
        def run(cores):
            with self.lock:
                self.events.append(("start", name, cores))
                self.active += cores
                self.peak = max(self.peak, self.active)
            time.sleep(sleep)
            with self.lock:
                self.active -= cores
                self.events.append(("end", name, cores))
            if fail:
                raise WorkbenchError(f"step {name} broke")
            return {"elapsed_s": sleep}

        return Step(name, run, tuple(after), estimate_s=sleep, **kw)

    def index(self, kind, name):
        return next(i for i, e in enumerate(self.events) if e[0] == kind and e[1] == name)


def test_each_step_starts_after_its_inputs_and_within_capacity():
    r = Recorder()
    steps = [r.step("a"), r.step("b"), r.step("c", after=("a",)), r.step("d", after=("a", "b")),
             r.step("e", after=("c", "d")), r.step("f")]
    run = run_graph(steps, capacity=2)
    assert {o.name for o in run.outcomes if o.status == "done"} == set("abcdef")
    for s in steps:
        for a in s.after:
            assert r.index("start", s.name) > r.index("end", a), (s.name, a)
    assert r.peak <= 2


def test_longest_remaining_path_starts_first():
    """With one core, the step heading the longest chain goes first (estimates: the last measured times)."""
    r = Recorder()
    steps = [r.step("short", sleep=0.01), r.step("head", sleep=0.01), r.step("tail", after=("head",), sleep=0.2)]
    assert critical_paths(steps)["head"] == pytest.approx(0.21)
    run_graph(steps, capacity=1)
    assert r.events[0][1] == "head"


def test_an_elastic_step_takes_the_free_cores():
    r = Recorder()
    steps = [r.step("design", sleep=0.2), r.step("search", cores=1, max_cores=3, sleep=0.05)]
    run_graph(steps, capacity=3)
    cores = {e[1]: e[2] for e in r.events if e[0] == "start"}
    assert cores == {"design": 1, "search": 2}
    r = Recorder()
    run_graph([r.step("search", cores=1, max_cores=3)], capacity=3)
    assert r.events[0][2] == 3


def test_a_step_bigger_than_the_capacity_runs_alone():
    r = Recorder()
    run_graph([r.step("big", cores=4), r.step("small")], capacity=2)
    assert {e[1] for e in r.events} == {"big", "small"}
    assert r.peak == 4  # alone: never beside the other


def test_a_failed_input_skips_its_users_and_nothing_waits_for_it():
    r = Recorder()
    steps = [r.step("a", fail=True), r.step("b", after=("a",)), r.step("c", after=("b",)), r.step("d", sleep=0.2)]
    t0 = time.perf_counter()
    with pytest.raises(WorkbenchError, match="step a broke"):
        run_graph(steps, capacity=2)
    assert time.perf_counter() - t0 < 5
    started = {e[1] for e in r.events if e[0] == "start"}
    assert started == {"a", "d"}  # b and c skipped, d (independent) ran to its end
    assert ("end", "d", 1) in r.events


def test_malformed_graphs_are_refused_before_any_step_runs():
    r = Recorder()
    with pytest.raises(ParameterError, match="'x' needs 'nope'"):
        run_graph([r.step("x", after=("nope",))], capacity=1)
    with pytest.raises(ParameterError, match="cycle"):
        run_graph([r.step("x", after=("y",)), r.step("y", after=("x",))], capacity=1)
    with pytest.raises(ParameterError, match="declared twice"):
        run_graph([r.step("x"), r.step("x")], capacity=1)
    with pytest.raises(ParameterError, match="capacity"):
        run_graph([r.step("x")], capacity=0)
    assert r.events == []


def test_an_interrupted_run_resumes_from_the_finished_steps(tmp_path):
    """Steps that cache their result (as the pipeline's do) are not redone by the next run; the one
    that failed is, and its users run then."""
    cache = StepCache(tmp_path)
    made = []
    broken = {"b"}

    def cached(name, after=()):
        def run(_cores):
            key = step_key(name, {"v": 1}, modules=["workbench.pipeline.graph"])
            if cache.get(name, key) is not None:
                return {"elapsed_s": 0.0}
            if name in broken:
                raise WorkbenchError(f"{name} interrupted")
            made.append(name)
            cache.put(name, key, {"elapsed_s": 0.01})
            return {"elapsed_s": 0.01}

        return Step(name, run, tuple(after))

    graph = [cached("a"), cached("b", ("a",)), cached("c", ("b",)), cached("d")]
    with pytest.raises(WorkbenchError, match="b interrupted"):
        run_graph(graph, capacity=2)
    assert sorted(made) == ["a", "d"]
    broken.clear()
    run_graph(graph, capacity=2)
    assert sorted(made) == ["a", "b", "c", "d"]  # a and d were not made again


def _independent_closure(module: str) -> set[str]:
    """The import closure read with importlib's own finder: the modules a fresh interpreter loads."""
    import json
    import subprocess
    import sys

    code = (f"import sys, json; import {module}; "
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] == 'workbench')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return set(json.loads(out))


def _as_modules(paths) -> set[str]:
    from pathlib import Path

    import workbench

    root = Path(workbench.__file__).resolve().parent.parent
    mods = set()
    for p in paths:
        parts = list(p.relative_to(root).with_suffix("").parts)
        mods.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return mods


@pytest.mark.parametrize("module", ["workbench.pipeline.steps.dataset", "workbench.study.verify"])
def test_a_steps_code_key_holds_every_module_it_loads(module):
    """Every workbench module that importing the step loads is in its key (the static closure also
    holds the lazy imports inside functions, so it may hold more)."""
    static = _as_modules(module_closure([module]))
    assert _independent_closure(module) <= static


def test_editing_the_report_wording_reruns_no_design_step():
    """The Markdown renderer is in no design step's code; the PV model is in the dataset's."""
    from workbench.pipeline.run import STEPS, ReportConfig, design_steps

    for s in design_steps(ReportConfig()):
        files = {str(p) for p in module_closure([f"{STEPS}.{s.module}"])}
        assert not any(f.endswith("workbench/report/markdown.py") for f in files), s.name
        assert not any(f.endswith("workbench/pipeline/run.py") for f in files), s.name
    dataset = {str(p) for p in module_closure([f"{STEPS}.dataset"])}
    assert any(f.endswith("workbench/model/pv.py") for f in dataset)
    assert code_fingerprint(["workbench.pipeline.steps.dataset"]) != code_fingerprint(["workbench.pipeline.steps.pid"])


@pytest.mark.parametrize("name", ["linearisation", "pid", "dataset", "ann_paper", "ann_improved", "ann_memory",
                                  "ann_study", "frequency_response", "fidelity", "sil", "ocp_weights",
                                  "stamp_plant"])
def test_every_step_module_runs_as_a_command(name):
    """``python -m workbench.pipeline.steps.NAME --help`` answers (the step's command line) from any folder."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", f"workbench.pipeline.steps.{name}", "--help"], capture_output=True,
                       text=True, timeout=120, cwd="/")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage:" in r.stdout


def test_an_interrupt_stops_the_run_at_once_and_starts_nothing_more():
    """Ctrl-C (a KeyboardInterrupt in the scheduling thread) calls the hook that ends the running
    steps' processes and starts no further step."""
    import _thread

    stop = threading.Event()
    started = []

    def long_step(_cores):
        started.append("long")
        stop.wait(30)
        return {"elapsed_s": 0.0}

    def interrupter(_cores):
        started.append("interrupter")
        time.sleep(0.1)
        _thread.interrupt_main()
        return {"elapsed_s": 0.0}

    def later(_cores):
        started.append("later")
        return {"elapsed_s": 0.0}

    steps = [Step("long", long_step, estimate_s=10), Step("interrupter", interrupter, estimate_s=5),
             Step("later", later, ("interrupter",))]
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        run_graph(steps, capacity=2, on_interrupt=stop.set)
    assert time.perf_counter() - t0 < 5
    assert stop.is_set() and "later" not in started


def test_a_failed_design_step_leaves_no_design(tmp_path, monkeypatch):
    """A step that wrote its design file and then failed leaves none behind (a later verify must not
    take it for a design); a file from before the attempt is not touched."""
    import os

    from workbench.pipeline import run as pipeline

    cfg = pipeline.ReportConfig(out=tmp_path / "rep", designs=tmp_path / "d")
    made, older = tmp_path / "d" / "pid_gains.json", tmp_path / "rep" / "pid" / "margins.json"
    older.parent.mkdir(parents=True)
    older.write_text("{}")
    os.utime(older, ns=(1_000_000_000, 1_000_000_000))
    step = pipeline.DesignStep("pid", "pid", outputs=(str(made), str(older)))

    class Fails:
        def run_function(self, fn, args):
            made.parent.mkdir(parents=True, exist_ok=True)
            made.write_text("{half}")
            return 2

    monkeypatch.setattr(pipeline, "LAUNCHER", Fails())
    with pytest.raises(WorkbenchError, match=r"'pid' failed .*removed what it wrote of pid_gains.json"):
        pipeline._run_design(cfg, step)
    assert not made.exists() and older.exists()


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "group"), [("SIGTERM", False), ("SIGINT", False), ("SIGINT", True)])
def test_a_signalled_study_stops_within_seconds_with_its_steps(sig, group, tmp_path):
    """SIGTERM or SIGINT to ``workbench study`` (its own PID, or Ctrl-C: SIGINT to its process group)
    while its steps run: it ends within a few seconds with one line and no traceback, and every step
    process it started has ended with it."""
    import os
    import signal
    import subprocess
    import sys

    import psutil

    proc = subprocess.Popen([sys.executable, "-m", "workbench", "study", "--out", str(tmp_path / "s"), "--fast"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=group)
    me = psutil.Process(proc.pid)
    deadline = time.monotonic() + 120
    steps = []
    while time.monotonic() < deadline and proc.poll() is None:
        steps = [c for c in me.children(recursive=True) if c.is_running()]
        if len(steps) >= 3:  # the fork server and at least two steps
            break
        time.sleep(0.2)
    assert proc.poll() is None and len(steps) >= 3, "the study ended or started no steps"
    time.sleep(1.0)
    steps = me.children(recursive=True)
    t0 = time.monotonic()
    if group:
        os.killpg(proc.pid, getattr(signal, sig))
    else:
        proc.send_signal(getattr(signal, sig))
    _out, err = proc.communicate(timeout=60)
    assert "Traceback" not in err, err[-3000:]
    assert time.monotonic() - t0 < 10
    assert proc.returncode == (143 if sig == "SIGTERM" else 130), err[-2000:]
    lines = [ln for ln in err.splitlines() if ln.startswith("workbench: ")]
    assert lines[-1] in ("workbench: terminated", "workbench: interrupted"), err[-2000:]
    assert sum(ln in ("workbench: terminated", "workbench: interrupted") for ln in err.splitlines()) == 1, err[-2000:]
    _gone, alive = psutil.wait_procs(steps, timeout=5)
    assert not alive, [p.cmdline() for p in alive]


def test_report_of_another_plant_points_to_study(tmp_path, capsys):
    """The checkout's reports/ hold the default plant's study: another plant is refused at once with
    one line that names ``workbench study``, and nothing is written."""
    from workbench.cli.main import main
    from workbench.core.paths import checkout_root, models_dir

    if checkout_root() is None:
        pytest.skip("an installed package: its report writes under --out only")
    other = tmp_path / "other.toml"
    other.write_text((models_dir() / "plants" / "default.toml").read_text())
    before = sorted(p.stat().st_mtime_ns for p in (checkout_root() / "reports").rglob("*.json"))
    rc = main(["report", "--plant", str(other)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "workbench study" in err, err
    assert sorted(p.stat().st_mtime_ns for p in (checkout_root() / "reports").rglob("*.json")) == before
