"""The full study as one command: ``workbench report`` (and, with its own folders, ``workbench study``).

The pipeline is a declared graph (:func:`pipeline_steps`, run by :func:`workbench.pipeline.graph.run_graph`):

* design steps, each a module of :mod:`workbench.pipeline.steps` run in a process of its own
  (:mod:`workbench.pipeline.launcher`): the linearisation study, the PID design, the optimal-control
  dataset, the paper's network, the improved network, the memory network's study, the ANN study and
  the switched-model frequency-response check;
* per controller, the paper's scenarios on the switched simulation, after the step that designs it;
* per searched controller, the envelope search (:func:`workbench.study.falsify.falsify`) after its
  scenarios, with the worker processes that are free when it starts;
* then the figures and ``report.md`` with the paper's tables beside ours (:mod:`workbench.report.markdown`).

Every step is cached on its own inputs and code (:mod:`workbench.pipeline.cache`): an unchanged step is
reused, an interrupted run resumes, and editing the report's wording reruns no design step.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import OutputError, WorkbenchError
from ..core.io import atomic_write_json
from ..core.paths import checkout_root, designs_dir, reports_dir
from .cache import StepCache, files_fingerprint, step_key
from .graph import Step, run_graph
from .launcher import Launcher

__all__ = ["ReportConfig", "DesignStep", "pipeline_steps", "run_report", "REPORT_CONTROLLERS", "REPORT_SCENARIOS",
           "FALSIFY", "FAST_FALSIFY"]

log = logging.getLogger(__name__)

REPORT_CONTROLLERS = ("pid", "baseline-pid", "ann", "ann-improved")
REPORT_SCENARIOS = ("paper-a", "paper-b", "paper-c", "paper-d")
#: Controllers searched over the envelope, with their budgets (the paper's network, which fails
#: widely, with fewer cases: enough to show where).
FALSIFY = (("pid", 2000), ("ann-improved", 2000), ("ann", 256))
#: The fast pipeline's search: a handful of cases of the PID.
FAST_FALSIFY = (("pid", 4),)
#: Seed of the searches.
FALSIFY_SEED = 0
#: The report keeps every 10th period of the waveforms (3 kHz, enough for its figures; the
#: metrics are computed on every period before thinning).
WAVEFORM_EVERY = 10
#: The step that designs each controller (its scenarios and search run after it).
DESIGNED_BY = {"pid": "pid", "baseline-pid": "pid", "ann": "ann", "ann-improved": "ann-improved",
               "ann-memory": "ann-memory"}
#: Expected step durations [s] on two cores, for the order of a first run (later runs use the
#: times the step cache recorded).
ESTIMATES = {"linearisation": 5.0, "pid": 90.0, "dataset": 55.0, "ann": 20.0, "ann-improved": 65.0,
             "ann-memory": 40.0, "ann-study": 60.0, "frequency-response": 20.0}
#: Package steps' modules.
STEPS = "workbench.pipeline.steps"


def _default_out() -> Path:
    return reports_dir()


@dataclass(frozen=True)
class ReportConfig:
    """What the pipeline runs, and where it writes.

    ``workbench report`` is this with its defaults: the default plant, the reports into the
    checkout's ``reports/`` and the design files into the shipped package data
    (``workbench/data/designs``), the step cache in the checkout's ``.cache/report``.  Any other
    ``out`` (``workbench report --out DIR`` of an installed package, ``workbench study``) is a run
    with its own designs: ``designs`` (default ``out/designs``) receives the design files, the step
    cache is ``out/.cache``, and the scenario runs and searches use that run's designs.

    Attributes
    ----------
    out : Path
        Report folder.
    plant : str
        Plant name or plant file.
    controllers, scenarios : tuple of str
        Controllers (registry names) and scenarios (names or paths) to verify.
    force : bool
        Ignore the cache.
    fast : bool
        The pipeline end to end at toy size, every output under ``out`` (which must then not be
        the repository's ``reports/``): the PID on the grid of ``pid_spec``, the ``smoke``
        dataset, one 8x8 network, no ANN study, no frequency-response sweep.  For tests of the
        pipeline itself.
    pid_spec : Path, optional
        PID specification file (default ``workbench/data/designs/pid_spec.toml``).
    falsify : tuple of (str, int), optional
        Controllers searched over the envelope, each with its budget of cases (default
        :data:`FALSIFY`; the fast pipeline: :data:`FAST_FALSIFY`).
    designs : Path, optional
        Folder the design files (gains, weights, dataset) are written to and read from.  None:
        the shipped package data when ``out`` is the checkout's ``reports/``, else ``out/designs``.
    plan : str, optional
        Dataset plan (name or file; default ``default``, the fast pipeline ``smoke``).
    workers : int, optional
        Worker processes of the dataset and the searches (default: up to 2; the fast pipeline 1).
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``): the envelope searches run
        their cases, and a study's dataset its optimal-control problems, on that cluster instead
        of local workers.
    heading : str, optional
        A paragraph put under the report's title (the study names its plant there).
    ann_study : bool
        Run the ANN study (closed-loop start-ups and margins of the PID and both networks; not in a
        fast run).  ``workbench study`` leaves it out.
    """

    out: Path = dataclasses.field(default_factory=_default_out)
    plant: str = "default"
    controllers: tuple = REPORT_CONTROLLERS
    scenarios: tuple = REPORT_SCENARIOS
    force: bool = False
    fast: bool = False
    pid_spec: Path | None = None
    falsify: tuple | None = None
    designs: Path | None = None
    plan: str | None = None
    workers: int | None = None
    scheduler: str | None = None
    heading: str | None = None
    ann_study: bool = True

    @property
    def shipped(self) -> bool:
        """True for the run that regenerates the shipped designs and the checkout's ``reports/``."""
        if self.designs is not None or self.fast:
            return False
        root = checkout_root()
        return root is not None and Path(os.path.realpath(self.out)) == Path(os.path.realpath(root / "reports"))

    @property
    def design_dir(self) -> Path:
        """Where the design files go: ``designs``, the shipped data, or ``out/designs``."""
        if self.designs is not None:
            return Path(self.designs)
        return designs_dir() if self.shipped else Path(self.out) / "designs"

    @property
    def searches(self) -> tuple:
        """The (controller, budget) pairs searched over the envelope."""
        if self.falsify is not None:
            return tuple(self.falsify)
        return FAST_FALSIFY if self.fast else FALSIFY

    @property
    def cache_folder(self) -> Path:
        """The step cache: the checkout's ``.cache/report`` for the shipped run, else ``out/.cache``."""
        return checkout_root() / ".cache" / "report" if self.shipped else Path(self.out) / ".cache"

    @property
    def checkpoints(self) -> Path:
        """Folder of the trainings' checkpoints."""
        return self.cache_folder / "checkpoints"


@dataclass(frozen=True)
class DesignStep:
    """A design step as the pipeline runs it: ``python -m <module> <args>`` in a process of its own.

    Attributes
    ----------
    name : str
    module : str
        Module of :mod:`workbench.pipeline.steps` whose ``main(argv)`` does the step.
    args : tuple of str
        Its command line.
    inputs : tuple of str
        Files it reads (their contents are part of its cache key; absent ones are skipped).
    outputs : tuple of str
        Files it writes (the step is redone when one is missing).
    after : tuple of str
        Steps whose outputs it reads.
    """

    name: str
    module: str
    args: tuple = ()
    inputs: tuple = ()
    outputs: tuple = ()
    after: tuple = ()

    @property
    def module_name(self) -> str:
        return f"{STEPS}.{self.module}"


def design_steps(cfg: ReportConfig) -> list[DesignStep]:
    """The design steps of ``cfg``, each told its plant, inputs and where to write."""
    from ..dataset.plan import find_plan

    w, d, ck = Path(cfg.out), cfg.design_dir, cfg.checkpoints
    spec = str(cfg.pid_spec or designs_dir() / "pid_spec.toml")
    plan = cfg.plan or ("smoke" if cfg.fast else "default")
    manifest = str(d / "dataset" / "manifest.json")  # records each generation: a new dataset retrains
    plant = ("--plant", cfg.plant)
    workers = ("--workers", str(cfg.workers or 1)) if cfg.fast or cfg.workers else ()
    sched = ("--scheduler", cfg.scheduler) if cfg.scheduler else ()
    ann = ("--candidates", "8x8") if cfg.fast else ()
    files = {n: str(d / f) for n, f in (("pid", "pid_gains.json"), ("ann", "ann_weights.json"),
                                        ("ann-improved", "ann_improved.json"), ("ann-memory", "ann_memory.json"))}
    steps = [
        DesignStep("linearisation", "linearisation", plant + ("--out", str(w / "linearisation")),
                   outputs=(str(w / "linearisation" / "points.json"),)),
        DesignStep("pid", "pid", ("--spec", spec) + plant + (("--quick",) if cfg.fast else ())
                   + ("--out", str(w / "pid"), "--gains", files["pid"]) + sched, (spec,),
                   (files["pid"], str(w / "pid" / "margins.json"))),
        DesignStep("dataset", "dataset", ("--plan", plan, "--out", str(d / "dataset"), "--report", str(w / "dataset"))
                   + workers + sched, (str(find_plan(plan)),), (str(d / "dataset" / "dataset.npz"),)),
        DesignStep("ann", "ann_paper", ("--dataset", str(d / "dataset")) + ann + plant
                   + ("--out", files["ann"], "--reports", str(w / "ann"), "--checkpoints", str(ck / "ann")) + sched,
                   (manifest,), (files["ann"],), ("dataset",)),
        DesignStep("ann-improved", "ann_improved", ann + plant + (
            "--checkpoints", str(ck / "ann_improved"), "--out", files["ann-improved"], "--reports", str(w / "ann"),
            "--dataset", str(d / "dataset")) + sched, (manifest,), (files["ann-improved"],), ("dataset",)),
        DesignStep("ann-memory", "ann_memory", ann + plant + (
            "--checkpoints", str(ck / "ann_memory"), "--out", files["ann-memory"], "--reports", str(w / "ann"),
            "--dataset", str(d / "dataset")) + sched, (manifest,), (files["ann-memory"],), ("dataset",)),
    ]
    if cfg.ann_study and not cfg.fast:
        # the ANN study runs start-ups of the PID and both networks
        steps.append(DesignStep("ann-study", "ann_study", plant + ("--out", str(w / "ann"), "--design", str(d)),
                                tuple(files[n] for n in ("pid", "ann", "ann-improved")),
                                (str(w / "ann" / "study.json"),), ("pid", "ann", "ann-improved")))
    if not cfg.fast:
        steps.append(DesignStep("frequency-response", "frequency_response",
                                plant + _sweep_point(cfg.plant) + ("--out", str(w / "frequency_response")),
                                outputs=(str(w / "frequency_response" / "sweep.json"),)))
    return steps


def _sweep_point(plant_name: str) -> tuple:
    """``--irradiance/--vref`` of the frequency-response check: 1000 W/m2, 250 V where the plant's
    envelope holds them, else the envelope's highest irradiance and middle reference."""
    from ..model.plant import load_plant

    e = load_plant(plant_name).load
    g = 1000.0 if e.irradiance_min <= 1000.0 <= e.irradiance_max else e.irradiance_max
    v = 250.0 if e.v_ref_min <= 250.0 <= e.v_ref_max else 0.5 * (e.v_ref_min + e.v_ref_max)
    return ("--irradiance", f"{g:g}", "--vref", f"{v:g}")


def controller_options(cfg: ReportConfig) -> dict[str, dict]:
    """Where each controller's gains or weights come from: the run's design folder."""
    d = cfg.design_dir
    return {"pid": {"path": d / "pid_gains.json"}, "baseline-pid": {"path": d / "pid_gains.json"},
            "ann": {"weights": d / "ann_weights.json"}, "ann-improved": {"weights": d / "ann_improved.json"},
            "ann-memory": {"weights": d / "ann_memory.json"}}


def _plant_key(cfg: ReportConfig) -> str:
    """The plant part of a step key: its name and the fingerprint of its model files."""
    from ..model.fingerprint import plant_fingerprint
    from ..model.plant import load_plant

    return f"{cfg.plant}@{plant_fingerprint(load_plant(cfg.plant))}"


def _controller_modules(name: str) -> list[str]:
    """The module a registered controller's factory lives in (named as a string in the registry)."""
    from ..study import registry

    entry = registry.CONTROLLERS.get(name) if hasattr(registry.CONTROLLERS, "get") else None
    target = getattr(entry, "factory", None) or (entry[0] if isinstance(entry, tuple) else "")
    return [target.partition(":")[0]] if target else []


#: Starts the steps' processes (from a warm fork server, :mod:`workbench.pipeline.launcher`).
LAUNCHER = Launcher()


def _cached(cfg: ReportConfig, name: str, inputs: dict, modules, outputs, make) -> dict:
    """``make()`` unless the step cache holds ``name`` made with the same key and its outputs exist."""
    cache = StepCache(cfg.cache_folder)
    key = step_key(name, inputs, modules)
    done = cache.get(name, key)
    if done is not None and not cfg.force and all(Path(o).exists() for o in outputs):
        log.info("%s: unchanged, reused (%.1f s when made)", name, done.get("elapsed_s", float("nan")))
        return done
    t0 = time.perf_counter()
    rec = dict(make() or {})
    rec["elapsed_s"] = time.perf_counter() - t0
    cache.put(name, key, rec)
    log.info("%s: done in %.1f s", name, rec["elapsed_s"])
    return rec


def step_main(module: str, args) -> int:
    """Entry of a design step's process: ``main(args)`` of ``module``."""
    import importlib

    from ..core.progress import configure_logging

    configure_logging()
    return importlib.import_module(module).main(list(args))


def _remove_written(outputs, since_ns: int) -> list[Path]:
    """Remove the files of ``outputs`` written at or after ``since_ns`` (a failed step's half-made
    design must not be taken for a design); returns those removed."""
    removed = []
    for o in map(Path, outputs):
        try:
            if o.is_file() and o.stat().st_mtime_ns >= since_ns:
                o.unlink()
                removed.append(o)
        except OSError:  # pragma: no cover - a file removed meanwhile
            pass
    return removed


def _run_design(cfg: ReportConfig, s: DesignStep) -> dict:
    def make():
        log.info("%s: running %s ...", s.name, s.module_name)
        since = time.time_ns() - 1_000_000  # file systems keep mtimes coarser than the clock
        try:
            code = LAUNCHER.run_function(step_main, (s.module_name, [str(a) for a in s.args]))
        except BaseException:
            _remove_written(s.outputs, since)
            raise
        if code != 0:
            removed = _remove_written(s.outputs, since)
            gone = f"; removed what it wrote of {', '.join(p.name for p in removed)}" if removed else ""
            raise WorkbenchError(f"report step '{s.name}' failed ({s.module_name} exited {code}){gone}")
        return {"module": s.module_name}

    inputs = {"args": list(s.args), "files": files_fingerprint([p for p in s.inputs if Path(p).exists()]),
              "plant": _plant_key(cfg)}
    return _cached(cfg, s.name, inputs, [s.module_name], s.outputs, make)


def _search_workers(cfg: ReportConfig) -> int:
    return cfg.workers or (1 if cfg.fast else max(1, min(2, os.cpu_count() or 1)))


def _design_inputs(cfg: ReportConfig, ctrl: str) -> list[Path]:
    from ..study.registry import design_files

    return [p for p in design_files(ctrl, controller_options(cfg).get(ctrl)) if p.exists()]


def _search(cfg: ReportConfig, ctrl: str, budget: int, workers: int) -> dict:
    """The envelope-wide search of ``ctrl`` (cached; an interrupted search resumes from its
    ``cases.jsonl``; a design that changed starts afresh)."""
    import shutil

    from ..model.plant import load_plant
    from ..study.falsify import falsify, identity, identity_matches
    from ..study.requirements import default_requirements_path, load_requirements

    plant = load_plant(cfg.plant)
    opts = controller_options(cfg).get(ctrl)
    out = Path(cfg.out) / "falsify" / ctrl

    def make():
        if (out / "identity.json").exists() and not identity_matches(
                out, identity(plant, ctrl, opts, load_requirements())):
            shutil.rmtree(out)  # the search of an earlier design: start again
        log.info("falsify %s: %d cases, %d worker(s) ...", ctrl, budget, workers)
        res = falsify(plant, ctrl, out=out, budget=budget, seed=FALSIFY_SEED, workers=workers,
                      scheduler=cfg.scheduler, controller_options=opts)
        return {"cases": len(res.order), "workers": workers}

    inputs = {"plant": _plant_key(cfg), "budget": budget, "seed": FALSIFY_SEED,
              "files": files_fingerprint(_design_inputs(cfg, ctrl) + [default_requirements_path()])}
    return _cached(cfg, f"falsify/{ctrl}", inputs, ["workbench.study.falsify", *_controller_modules(ctrl)],
                   [out / "summary.json"], make)


def _run_scenarios(cfg: ReportConfig, controllers=None) -> dict:
    """The paper's scenarios for ``controllers`` (default all of ``cfg.controllers``), each cached."""
    from ..model.files import find_model_file
    from ..model.plant import load_plant
    from ..study.verify import verify

    plant = load_plant(cfg.plant)
    opts = controller_options(cfg)
    names = cfg.controllers if controllers is None else tuple(c for c in cfg.controllers if c in controllers)
    results = {}
    for scn in cfg.scenarios:
        for ctrl in names:
            out = Path(cfg.out) / "scenarios" / Path(scn).stem / ctrl
            files = _design_inputs(cfg, ctrl) + [Path(find_model_file("scenarios", scn))]
            inputs = {"plant": _plant_key(cfg), "scenario": str(scn), "files": files_fingerprint(files)}

            def make(scn=scn, ctrl=ctrl, out=out):
                v = verify(plant, scn, ctrl, controller_options=opts.get(ctrl, {}))
                v.write(out, every=WAVEFORM_EVERY)
                return {"sim_wall_s": v.wall_s}

            results[(scn, ctrl)] = _cached(cfg, f"verify/{scn}/{ctrl}", inputs,
                                           ["workbench.study.verify", *_controller_modules(ctrl)],
                                           [out / "metrics.json"], make)
    return results


_PATH_FIELDS = ("out", "pid_spec", "designs")


def _config_json(cfg: ReportConfig) -> str:
    """``cfg`` as JSON (for a child process; no pickle)."""
    d = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    return json.dumps({k: (str(v) if k in _PATH_FIELDS and v is not None else v) for k, v in d.items()})


def _config_from_json(text: str) -> ReportConfig:
    d = json.loads(text)
    for k in _PATH_FIELDS:
        if d[k] is not None:
            d[k] = Path(d[k])
    d["controllers"], d["scenarios"] = tuple(d["controllers"]), tuple(d["scenarios"])
    if d["falsify"] is not None:
        d["falsify"] = tuple(tuple(x) for x in d["falsify"])
    return ReportConfig(**d)


def search_child_main(argv) -> int:
    """Entry of a search's process: ``argv = [config JSON, controller, budget, workers]``."""
    from ..core.progress import configure_logging

    configure_logging()
    _search(_config_from_json(argv[0]), argv[1], int(argv[2]), int(argv[3]))
    return 0


def scenarios_child_main(argv) -> int:
    """Entry of a scenario step's process: ``argv = [config JSON, controller]``."""
    from ..core.progress import configure_logging

    configure_logging()
    _run_scenarios(_config_from_json(argv[0]), (argv[1],))
    return 0


def pipeline_steps(cfg: ReportConfig) -> list[Step]:
    """The graph of ``cfg``: design steps, per controller its scenarios, per searched controller its search."""
    cache = StepCache(cfg.cache_folder)
    est = {n: cache.last_elapsed(n) or e for n, e in ESTIMATES.items()}
    steps = []
    designs = {s.name: s for s in design_steps(cfg)}
    for s in designs.values():
        steps.append(Step(s.name, lambda _cores, s=s: _run_design(cfg, s), s.after, estimate_s=est.get(s.name, 30.0)))
    text = _config_json(cfg)
    for ctrl in cfg.controllers:
        after = (DESIGNED_BY[ctrl],) if DESIGNED_BY.get(ctrl) in designs else ()

        def scenarios(_cores, ctrl=ctrl):
            t0 = time.perf_counter()
            code = LAUNCHER.run_function(scenarios_child_main, ([text, ctrl],))
            if code != 0:
                raise WorkbenchError(f"report step 'scenarios/{ctrl}' failed (its process exited {code})")
            return {"elapsed_s": time.perf_counter() - t0}

        steps.append(Step(f"scenarios/{ctrl}", scenarios, after,
                          estimate_s=5.0 * len(cfg.scenarios)))
    workers = _search_workers(cfg)
    for ctrl, budget in cfg.searches:
        after = (f"scenarios/{ctrl}",) if ctrl in cfg.controllers else ()

        def search(cores, ctrl=ctrl, budget=budget):
            t0 = time.perf_counter()
            code = LAUNCHER.run_function(search_child_main, ([text, ctrl, str(budget), str(cores)],))
            if code != 0:
                raise WorkbenchError(f"report step 'falsify {ctrl}' failed (its process exited {code})")
            return {"elapsed_s": time.perf_counter() - t0, "workers": cores}

        prior = cache.last_elapsed(f"falsify/{ctrl}")
        steps.append(Step(f"falsify/{ctrl}", search, after, cores=1, max_cores=workers,
                          estimate_s=prior if prior is not None else 0.07 * budget))
    return steps


def capacity(cfg: ReportConfig) -> int:
    """Cores the steps may occupy together: the workers, and one more for a process that waits on
    files or on its children (design steps beside a search share the cores well)."""
    return _search_workers(cfg) + 1


def check_report_config(cfg: ReportConfig) -> None:
    """Refuse a run that would write where it must not (one line naming the option)."""
    if not cfg.shipped:
        from .places import check_outside_repository

        check_outside_repository(cfg.out, "out")
        check_outside_repository(cfg.design_dir, "designs")
    elif cfg.plant != "default":
        raise OutputError(f"--plant {cfg.plant}: the checkout's reports/ hold the default plant's study; "
                          "study another plant with workbench study --plant FILE --out DIR")


def run_report(cfg: ReportConfig | None = None) -> Path:
    """Run the whole study and write ``<out>/report.md``; returns its path."""
    from ..report.markdown import write_report

    cfg = cfg or ReportConfig()
    t0 = time.perf_counter()
    check_report_config(cfg)
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    graph = run_graph(pipeline_steps(cfg), capacity(cfg), on_interrupt=LAUNCHER.stop_all)
    steps = {o.name: o.record.get("elapsed_s", o.ended_s - o.started_s) for o in graph.outcomes}
    log.info("figures and report.md ...")
    t_step = time.perf_counter()
    path = write_report(cfg)
    steps["figures-and-report"] = time.perf_counter() - t_step
    elapsed = time.perf_counter() - t0
    atomic_write_json(Path(cfg.out) / "report_run.json", {"elapsed_s": elapsed, "steps": steps})
    log.info("wrote %s in %.1f s", path, elapsed)
    return path
