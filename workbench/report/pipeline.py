"""The full study as one command: ``workbench report``.

Runs the pipeline on the default plant (the PID design and the dataset -> ANN chain side by side
on the two cores, each chain followed by its controllers' scenario runs and envelope searches: the
PID's beside the ANN chain once the PID's chain is done; the memory network's study and the
study of the shipped ANN designs run beside them from the moment their inputs are made), reusing
every step whose inputs are unchanged (:mod:`workbench.report.cache`): the linearisation study,
the PID design, the optimal-control dataset, the ANN training, the switched-model
frequency-response check, the paper's four scenarios for every controller on the switched
simulation, the figures, and ``reports/report.md`` with the paper's tables beside ours (every
number read from the JSON the steps wrote).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import WorkbenchError
from ..core.io import atomic_write_json
from ..core.paths import checkout_root, designs_dir
from .cache import StepCache, files_fingerprint, fingerprint, step_key
from .launcher import Launcher

__all__ = ["ReportConfig", "run_report", "REPORT_CONTROLLERS", "REPORT_SCENARIOS", "REPO", "FALSIFY", "FAST_FALSIFY"]

REPO = checkout_root() or Path.cwd()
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


@dataclass(frozen=True)
class ReportConfig:
    """What the report runs, and where it writes.

    ``workbench report`` is this with its defaults: the default plant, the design files into the
    shipped package data (``workbench/data/designs``), the reports into the repository's
    ``reports/``, the step cache in ``.cache/report``, each design script with the outputs it
    writes by default.  ``workbench study`` (:mod:`workbench.report.study`) is the same pipeline with
    ``designs`` set: every script is given its outputs under ``out`` and ``designs``, the step cache
    is ``out/.cache``, and the scenario runs and searches use the designs of the run.

    Attributes
    ----------
    out : Path
        Report folder (``reports/``).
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
        Controllers searched over the envelope by :func:`workbench.study.falsify.falsify`, each with
        its budget of cases (default :data:`FALSIFY`; the fast pipeline: :data:`FAST_FALSIFY`).
    designs : Path, optional
        Folder the design files (gains, weights, dataset) are written to and read from.  None: the
        shipped package data (``workbench report``), or ``out/designs`` in the fast pipeline.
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
    """

    out: Path = REPO / "reports"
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

    @property
    def design_dir(self) -> Path | None:
        """Where the design files go: ``designs``, else ``out/designs`` (fast), else None (the shipped data)."""
        if self.designs is not None:
            return Path(self.designs)
        return Path(self.out) / "designs" if self.fast else None

    @property
    def searches(self) -> tuple:
        """The (controller, budget) pairs searched over the envelope."""
        if self.falsify is not None:
            return tuple(self.falsify)
        return FAST_FALSIFY if self.fast else FALSIFY

    @property
    def cache_folder(self) -> Path:
        """The step cache: ``out/.cache`` for a run with its own designs, else the checkout's ``.cache/report``."""
        return Path(self.out) / ".cache" if self.design_dir is not None else REPO / ".cache" / "report"


@dataclass(frozen=True)
class _Script:
    name: str
    script: str
    args: tuple = ()
    inputs: tuple = ()  # extra input files (relative to the repo)
    outputs: tuple = ()  # files that must exist afterwards


def _scripts(cfg: ReportConfig) -> list[_Script]:
    """The design steps.  With the shipped designs (``workbench report``) each script writes its
    default outputs; with ``cfg.design_dir`` set each is told where to write, inside ``out`` and
    ``design_dir``, and which plant to design for."""
    spec = str(cfg.pid_spec or designs_dir() / "pid_spec.toml")
    d = cfg.design_dir
    # a step's inputs are part of its cache key: a network is trained again when its dataset was
    # made again (the manifest records each generation), the ANN study run again on new designs
    manifest = "workbench/data/designs/dataset/manifest.json" if d is None else str(d / "dataset" / "manifest.json")
    if d is None:
        return [
            _Script("linearisation", "designs/linearisation_study.py", ("--plant", cfg.plant),
                    outputs=("reports/linearisation/points.json",)),
            _Script("pid", "designs/pid_design.py", ("--spec", spec), (spec,), ("workbench/data/designs/pid_gains.json",)),
            _Script("dataset", "designs/make_dataset.py", (), ("workbench/data/designs/dataset_plan_default.toml",)),
            _Script("ann", "designs/train_ann.py", (), (manifest,)),
            _Script("ann-improved", "designs/ann_improved.py", (), (manifest,),
                    outputs=("workbench/data/designs/ann_improved.json",)),
            _Script("ann-memory", "designs/ann_memory.py", (), (manifest,),
                    outputs=("workbench/data/designs/ann_memory.json",)),
            _Script("ann-study", "designs/ann_study.py", (), tuple(f"workbench/data/designs/{f}" for f in (
                "pid_gains.json", "ann_weights.json", "ann_improved.json")), outputs=("reports/ann/study.json",)),
            _Script("frequency-response", "designs/frequency_response.py", ("--plant", cfg.plant),
                    outputs=("reports/frequency_response/sweep.json",)),
        ]
    w, ck = Path(cfg.out), Path(cfg.out) / ".cache"
    from ..dataset.plan import find_plan

    plan = cfg.plan or ("smoke" if cfg.fast else "default")
    plant = ("--plant", cfg.plant)
    workers = ("--workers", str(cfg.workers or 1)) if cfg.fast or cfg.workers else ()
    # the trade-off designs, the OCPs and the trainings on the search's cluster
    sched = ("--scheduler", cfg.scheduler) if cfg.scheduler else ()
    ann = ("--candidates", "8x8") if cfg.fast else ()
    steps = [
        _Script("linearisation", "designs/linearisation_study.py", plant + ("--out", str(w / "linearisation")),
                outputs=(str(w / "linearisation" / "points.json"),)),
        _Script("pid", "designs/pid_design.py", ("--spec", spec) + plant + (("--quick",) if cfg.fast else ())
                + ("--out", str(w / "pid"), "--gains", str(d / "pid_gains.json")) + sched, (spec,),
                (str(d / "pid_gains.json"), str(w / "pid" / "margins.json"))),
        _Script("dataset", "designs/make_dataset.py", ("--plan", plan, "--out", str(d / "dataset"),
                                                       "--report", str(w / "dataset")) + workers + sched,
                (str(find_plan(plan)),), (str(d / "dataset" / "dataset.npz"),)),
        _Script("ann", "designs/train_ann.py", ("--dataset", str(d / "dataset")) + ann + plant
                + ("--out", str(d / "ann_weights.json"), "--reports", str(w / "ann"),
                   "--checkpoints", str(ck / "ann_checkpoints")) + sched, (manifest,), (str(d / "ann_weights.json"),)),
        _Script("ann-improved", "designs/ann_improved.py", ann + plant + (
            "--checkpoints", str(ck / "ann_improved_checkpoints"), "--out", str(d / "ann_improved.json"),
            "--reports", str(w / "ann"), "--dataset", str(d / "dataset")) + sched, (manifest,),
            (str(d / "ann_improved.json"),)),
        _Script("ann-memory", "designs/ann_memory.py", ann + plant + (
            "--checkpoints", str(ck / "ann_memory_checkpoints"), "--out", str(d / "ann_memory.json"),
            "--reports", str(w / "ann"), "--dataset", str(d / "dataset")) + sched, (manifest,),
            (str(d / "ann_memory.json"),)),
    ]
    # designs/ann_study.py evaluates the shipped designs only: it runs with them (workbench report)
    if not cfg.fast:
        steps.append(_Script("frequency-response", "designs/frequency_response.py",
                             plant + _sweep_point(cfg.plant) + ("--out", str(w / "frequency_response")),
                             outputs=(str(w / "frequency_response" / "sweep.json"),)))
    return steps


def _sweep_point(plant_name: str) -> tuple:
    """``--irradiance/--vref`` of the frequency-response check: the report's 1000 W/m2, 250 V where the
    plant's envelope holds them, else the envelope's highest irradiance and middle reference."""
    from ..model.plant import load_plant

    e = load_plant(plant_name).load
    g = 1000.0 if e.irradiance_min <= 1000.0 <= e.irradiance_max else e.irradiance_max
    v = 250.0 if e.v_ref_min <= 250.0 <= e.v_ref_max else 0.5 * (e.v_ref_min + e.v_ref_max)
    return ("--irradiance", f"{g:g}", "--vref", f"{v:g}")


def _controller_options(cfg: ReportConfig) -> dict[str, dict]:
    """Where each controller's gains or weights come from (the run's own files, unless shipped)."""
    d = cfg.design_dir
    if d is None:
        return {}
    return {"pid": {"path": d / "pid_gains.json"}, "baseline-pid": {"path": d / "pid_gains.json"},
            "ann": {"weights": d / "ann_weights.json"}, "ann-improved": {"weights": d / "ann_improved.json"}}


def _plant_key(cfg: ReportConfig) -> str:
    """The plant part of a step key: its name, and its fingerprint for a plant file of a study."""
    if cfg.design_dir is None:
        return cfg.plant
    from ..model.fingerprint import plant_fingerprint
    from ..model.plant import load_plant

    return f"{cfg.plant}@{plant_fingerprint(load_plant(cfg.plant))}"


def _log(msg: str) -> None:
    print(f"[report {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


#: Starts the steps' processes (from a warm fork server, :mod:`workbench.report.launcher`).
LAUNCHER = Launcher()


def _run_script(s: _Script, cache: StepCache, force: bool, plant_key: str) -> dict:
    path = REPO / s.script
    if not path.exists():
        raise WorkbenchError(f"report step '{s.name}' needs {s.script}, which does not exist")
    inputs = [path] + [REPO / p for p in s.inputs if (REPO / p).exists()]
    key = step_key(s.name, {"args": list(s.args), "files": files_fingerprint(inputs), "plant": plant_key})
    done = cache.get(s.name, key)
    if done is not None and not force and all((REPO / o).exists() for o in s.outputs):
        _log(f"{s.name}: unchanged, reused ({done['elapsed_s']:.1f} s when made)")
        return done
    _log(f"{s.name}: running {s.script} ...")
    t0 = time.perf_counter()
    code = LAUNCHER.run_script(path, s.args, REPO)
    if code != 0:
        raise WorkbenchError(f"report step '{s.name}' failed ({s.script} exited {code})")
    rec = {"elapsed_s": time.perf_counter() - t0, "script": s.script}
    cache.put(s.name, key, rec)
    _log(f"{s.name}: done in {rec['elapsed_s']:.1f} s")
    return rec


def _controller_inputs(name: str, options: dict) -> list[Path]:
    """Files a controller's behaviour depends on (its gains or weights)."""
    given = [Path(p) for p in options.values() if isinstance(p, Path) and Path(p).exists()]
    if given:
        return given
    cands = {"pid": ["workbench/data/designs/pid_gains.json"], "baseline-pid": ["workbench/data/designs/pid_gains.json"],
             "ann": ["workbench/data/designs/ann_weights.json"], "ann-improved": ["workbench/data/designs/ann_improved.json"]}
    return [REPO / p for p in cands.get(name, []) if (REPO / p).exists()]


def _search_workers(cfg: ReportConfig) -> int:
    return cfg.workers or (1 if cfg.fast else max(1, min(2, os.cpu_count() or 1)))


def _search_key(cfg: ReportConfig, ctrl: str, budget: int) -> str:
    from ..study.registry import design_files
    from ..study.requirements import default_requirements_path

    opts = _controller_options(cfg)
    files = [p for p in design_files(ctrl, opts.get(ctrl)) if p.exists()] + [default_requirements_path()]
    return step_key(f"falsify/{ctrl}", {"plant": _plant_key(cfg), "budget": budget, "seed": FALSIFY_SEED,
                                        "files": files_fingerprint(files)})


def _search(cfg: ReportConfig, ctrl: str, budget: int, workers: int) -> dict:
    """The envelope-wide search of ``ctrl`` (cached; an interrupted search resumes from its
    ``cases.jsonl``; a design that changed starts afresh)."""
    import shutil

    from ..model.plant import load_plant
    from ..study.falsify import falsify, identity, identity_matches
    from ..study.requirements import load_requirements

    cache = StepCache(cfg.cache_folder)
    plant = load_plant(cfg.plant)
    opts = _controller_options(cfg)
    out = cfg.out / "falsify" / ctrl
    key = _search_key(cfg, ctrl, budget)
    rec = cache.get(f"falsify/{ctrl}", key)
    if rec is not None and not cfg.force and (out / "summary.json").exists():
        _log(f"falsify {ctrl}: unchanged, reused")
        return rec
    if (out / "identity.json").exists() and not identity_matches(
            out, identity(plant, ctrl, opts.get(ctrl), load_requirements())):
        shutil.rmtree(out)  # the search of an earlier design: start again
    _log(f"falsify {ctrl}: {budget} cases, {workers} worker(s) ...")
    t0 = time.perf_counter()
    res = falsify(plant, ctrl, out=out, budget=budget, seed=FALSIFY_SEED, workers=workers,
                  scheduler=cfg.scheduler, controller_options=opts.get(ctrl))
    rec = {"elapsed_s": time.perf_counter() - t0, "cases": len(res.order)}
    cache.put(f"falsify/{ctrl}", key, rec)
    _log(f"falsify {ctrl}: done in {rec['elapsed_s']:.0f} s")
    return rec


_PATH_FIELDS = ("out", "pid_spec", "designs")


def _config_json(cfg: ReportConfig) -> str:
    """``cfg`` as JSON (for a child process; no pickle)."""
    d = dataclasses.asdict(cfg)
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
    """Entry of :func:`_search_in_child`'s process: ``argv = [config JSON, controller, budget, workers]``."""
    cfg = _config_from_json(argv[0])
    _search(cfg, argv[1], int(argv[2]), int(argv[3]))
    return 0


def _search_in_child(cfg: ReportConfig, ctrl: str, budget: int, workers: int) -> dict:
    """:func:`_search` in a process of its own (forked from the launcher's single-threaded fork
    server: this thread must not fork the run's process), for a search that runs beside the other
    chain of design steps; its record comes back through the step cache."""
    code = LAUNCHER.run_function(search_child_main, ([_config_json(cfg), ctrl, str(budget), str(workers)],))
    if code != 0:
        raise WorkbenchError(f"report step 'falsify {ctrl}' failed (its process exited {code})")
    rec = StepCache(cfg.cache_folder).get(f"falsify/{ctrl}", _search_key(cfg, ctrl, budget))
    if rec is None:
        raise WorkbenchError(f"report step 'falsify {ctrl}' left no record in {cfg.cache_folder}")
    return rec


def _run_falsification(cfg: ReportConfig, cache: StepCache, skip=()) -> dict:
    """The searches of ``cfg.searches`` not in ``skip``, one after the other, with every worker."""
    return {ctrl: _search(cfg, ctrl, budget, _search_workers(cfg)) for ctrl, budget in cfg.searches
            if ctrl not in skip}


def _run_scenarios(cfg: ReportConfig, cache: StepCache, controllers=None) -> dict:
    """The paper's scenarios for ``controllers`` (default all of ``cfg.controllers``), cached."""
    from ..model.plant import load_plant
    from ..study.verify import verify

    plant = load_plant(cfg.plant)
    opts = _controller_options(cfg)
    results = {}
    names = cfg.controllers if controllers is None else tuple(c for c in cfg.controllers if c in controllers)
    n = len(cfg.scenarios) * len(names)
    k = 0
    for scn in cfg.scenarios:
        for ctrl in names:
            k += 1
            out = cfg.out / "scenarios" / Path(scn).stem / ctrl
            key = step_key(f"verify/{scn}/{ctrl}", {"plant": _plant_key(cfg), "scenario": str(scn),
                                                     "files": files_fingerprint(_controller_inputs(ctrl, opts.get(ctrl, {})))})
            done = cache.get(f"verify/{scn}/{ctrl}", key)
            if done is not None and not cfg.force and (out / "metrics.json").exists():
                _log(f"[{k}/{n}] {scn} / {ctrl}: unchanged, reused")
            else:
                t0 = time.perf_counter()
                v = verify(plant, scn, ctrl, controller_options=opts.get(ctrl, {}))
                v.write(out, every=WAVEFORM_EVERY)
                done = {"elapsed_s": time.perf_counter() - t0, "sim_wall_s": v.wall_s}
                cache.put(f"verify/{scn}/{ctrl}", key, done)
                _log(f"[{k}/{n}] {scn} / {ctrl}: simulated in {v.wall_s:.1f} s")
            results[(scn, ctrl)] = done
    return results


def _update_readme(headline: Path) -> None:
    """Copy the generated headline table into README.md between its markers."""
    readme = REPO / "README.md"
    text = readme.read_text()
    start, end = "<!-- headline:start -->", "<!-- headline:end -->"
    if start not in text or end not in text:
        return
    a, rest = text.split(start, 1)
    _, b = rest.split(end, 1)
    from ..core.io import atomic_write_text

    atomic_write_text(readme, a + start + "\n" + headline.read_text() + end + b)


def run_report(cfg: ReportConfig = ReportConfig()) -> Path:
    """Run the whole study and write ``<out>/report.md``; returns its path."""
    from .markdown import write_report

    t0 = time.perf_counter()
    if cfg.design_dir is not None:  # a run with its own designs writes under its folders only
        from .places import check_outside_repository

        check_outside_repository(cfg.out, "out")
        check_outside_repository(cfg.design_dir, "designs")
    cache = StepCache(cfg.cache_folder)
    plant_key = _plant_key(cfg)
    _log(f"code/model fingerprint {fingerprint()[:12]}")
    steps = {}
    scripts = {s.name: s for s in _scripts(cfg)}
    # two independent chains on the two cores: the PID design, and dataset -> ANN -> improved ANN,
    # each followed by the scenario runs of its controllers and their searches as soon as it is done.
    # The PID's search runs with one worker beside the other chain's design steps (every worker
    # when that chain is done); the ANN chain's searches, the last work of a run, take every worker
    # (beside a running PID search the processes share the cores for a while, no work is lost).
    # Steps that no chain waits for run on tracks of their own from the moment their inputs are made:
    # the memory network's study once the dataset is written, the study of the shipped ANN designs
    # once the PID and both networks are (it runs start-ups of all three).  Beside the chains the
    # processes share the cores; at the end of a chain they ran alone on one core (the memory study
    # for a quarter of its time) or lengthened the ANN chain, the run's longest (the ANN study).
    chains = [([n for n in ("linearisation", "pid", "frequency-response") if n in scripts], ("pid", "baseline-pid")),
              ([n for n in ("dataset", "ann", "ann-improved") if n in scripts], ("ann", "ann-improved"))]
    side = [(n, deps) for n, deps in (("ann-memory", ("dataset",)), ("ann-study", ("pid", "ann", "ann-improved")))
            if n in scripts]
    in_chains = {c for _names, ctrls in chains for c in ctrls}
    early = {ctrl: budget for ctrl, budget in cfg.searches if ctrl in in_chains}
    running = [len(chains)]
    lock = threading.Lock()
    made = {n: threading.Event() for n in scripts}  # set when the step has ended, made or failed
    good = set()  # the steps that were made

    def run_chain(i):
        names, ctrls = chains[i]
        done = {}
        try:
            for n in names:
                done[n] = _run_script(scripts[n], cache, cfg.force, plant_key)
                good.add(n)
                made[n].set()
        finally:
            for n in names:
                made[n].set()  # also when a step failed: no track may wait for it forever
        t_step = time.perf_counter()
        _run_scenarios(cfg, cache, ctrls)
        done[f"scenarios-{i + 1}"] = {"elapsed_s": time.perf_counter() - t_step}
        with lock:
            running[0] -= 1
            alone = running[0] == 0  # the other chain's design steps are done
        for ctrl, budget in early.items():
            if ctrl in ctrls:
                workers = _search_workers(cfg) if alone or i > 0 else 1
                done[f"falsify-{ctrl}"] = _search_in_child(cfg, ctrl, budget, workers)
        return done

    def run_side(name, deps):
        deps = [d for d in deps if d in scripts]  # a step not in this run is there already
        for d in deps:
            made[d].wait()
        if not all(d in good for d in deps):
            return {}
        return {name: _run_script(scripts[name], cache, cfg.force, plant_key)}

    with ThreadPoolExecutor(max_workers=len(chains) + len(side)) as pool:
        jobs = [pool.submit(run_chain, i) for i in range(len(chains))] + [pool.submit(run_side, *s) for s in side]
        for job in jobs:
            steps.update(job.result())
    t_step = time.perf_counter()
    _run_scenarios(cfg, cache)  # the rest of cfg.controllers (the chains' are reused)
    steps["scenarios"] = {"elapsed_s": time.perf_counter() - t_step}
    for ctrl, rec in _run_falsification(cfg, cache, skip=early).items():
        steps[f"falsify-{ctrl}"] = rec
    _log("figures and report.md ...")
    t_step = time.perf_counter()
    path = write_report(cfg)
    steps["figures-and-report"] = {"elapsed_s": time.perf_counter() - t_step}
    if cfg.out.resolve() == (REPO / "reports").resolve():
        _update_readme(cfg.out / "headline.md")
    elapsed = time.perf_counter() - t0
    atomic_write_json(cfg.out / "report_run.json", {"elapsed_s": elapsed,
                                                    "steps": {k: v["elapsed_s"] for k, v in steps.items()}})
    _log(f"wrote {path} in {elapsed:.1f} s")
    return path
