"""The full study as one command: ``workbench report``.

Runs the pipeline on the default plant (the PID design and the dataset -> ANN chain side by side
on the two cores), reusing every step whose inputs are unchanged
(:mod:`workbench.report.cache`): the linearisation study, the PID design, the optimal-control dataset,
the ANN training, the switched-model frequency-response check, the paper's four scenarios for
every controller on the switched simulation, the figures, and ``reports/report.md`` with the
paper's tables beside ours (every number read from the JSON the steps wrote).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import WorkbenchError
from ..core.io import atomic_write_json
from ..core.paths import checkout_root, designs_dir
from .cache import StepCache, files_fingerprint, fingerprint, step_key

__all__ = ["ReportConfig", "run_report", "REPORT_CONTROLLERS", "REPORT_SCENARIOS", "REPO"]

REPO = checkout_root() or Path.cwd()
REPORT_CONTROLLERS = ("pid", "baseline-pid", "ann", "ann-improved")
REPORT_SCENARIOS = ("paper-a", "paper-b", "paper-c", "paper-d")
#: Controllers searched over the envelope, with their budgets (the paper's network, which fails
#: widely, with fewer cases: enough to show where).
FALSIFY = (("pid", 2000), ("ann-improved", 2000), ("ann", 256))
#: Seed of the searches.
FALSIFY_SEED = 0
#: The report keeps every 10th period of the waveforms (3 kHz, enough for its figures; the
#: metrics are computed on every period before thinning).
WAVEFORM_EVERY = 10


@dataclass(frozen=True)
class ReportConfig:
    """What the report runs.

    Attributes
    ----------
    out : Path
        Report folder (``reports/``).
    plant : str
        Plant name.
    controllers, scenarios : tuple of str
        Controllers (registry names) and scenarios (names or paths) to verify.
    force : bool
        Ignore the cache.
    fast : bool
        The pipeline end to end at toy size, every output under ``out`` (which must then not be
        the repository's ``reports/``): the PID on the grid of ``pid_spec``, the ``smoke``
        dataset, one 8x8 network, no ANN study.  For tests of the pipeline itself.
    pid_spec : Path, optional
        PID specification file (default ``workbench/data/designs/pid_spec.toml``).
    falsify : tuple of (str, int)
        Controllers searched over the envelope by :func:`workbench.study.falsify.falsify`, each with
        its budget of cases (the fast pipeline: the PID with 4 cases).
    """

    out: Path = REPO / "reports"
    plant: str = "default"
    controllers: tuple = REPORT_CONTROLLERS
    scenarios: tuple = REPORT_SCENARIOS
    force: bool = False
    fast: bool = False
    pid_spec: Path | None = None
    falsify: tuple = FALSIFY


@dataclass(frozen=True)
class _Script:
    name: str
    script: str
    args: tuple = ()
    inputs: tuple = ()  # extra input files (relative to the repo)
    outputs: tuple = ()  # files that must exist afterwards


def _scripts(cfg: ReportConfig) -> list[_Script]:
    spec = str(cfg.pid_spec or designs_dir() / "pid_spec.toml")
    if cfg.fast:
        w = Path(cfg.out)
        return [
            _Script("linearisation", "designs/linearisation_study.py", ("--plant", cfg.plant, "--out", str(w / "linearisation"))),
            _Script("pid", "designs/pid_design.py", ("--spec", spec, "--quick", "--out", str(w / "pid"),
                                                     "--gains", str(w / "pid_gains.json")), (spec,)),
            _Script("dataset", "designs/make_dataset.py", ("--plan", "smoke", "--out", str(w / "dataset"),
                                                           "--report", str(w / "dataset_report"), "--workers", "1")),
            _Script("ann", "designs/train_ann.py", ("--dataset", str(w / "dataset"), "--candidates", "8x8",
                                                    "--out", str(w / "ann_weights.json"), "--reports", str(w / "ann"),
                                                    "--checkpoints", str(w / "ann_checkpoints"))),
            _Script("ann-improved", "designs/ann_improved.py", ("--candidates", "8x8",
                                                                "--checkpoints", str(w / "ann_improved_checkpoints"),
                                                                "--out", str(w / "ann_improved.json"),
                                                                "--reports", str(w / "ann"),
                                                                "--dataset", str(w / "dataset"),
                                                                "--memory-candidates", "8x8",
                                                                "--memory-out", str(w / "ann_memory.json"),
                                                                "--memory-checkpoints",
                                                                str(w / "ann_memory_checkpoints"))),
        ]
    return [
        _Script("linearisation", "designs/linearisation_study.py", ("--plant", cfg.plant),
                outputs=("reports/linearisation/points.json",)),
        _Script("pid", "designs/pid_design.py", ("--spec", spec), (spec,), ("workbench/data/designs/pid_gains.json",)),
        _Script("dataset", "designs/make_dataset.py", (), ("workbench/data/designs/dataset_plan_default.toml",)),
        _Script("ann", "designs/train_ann.py", ()),
        _Script("ann-improved", "designs/ann_improved.py", (), outputs=("workbench/data/designs/ann_improved.json",
                                                                        "workbench/data/designs/ann_memory.json")),
        _Script("ann-study", "designs/ann_study.py", (), outputs=("reports/ann/study.json",)),
        _Script("frequency-response", "designs/frequency_response.py", ("--plant", cfg.plant),
                outputs=("reports/frequency_response/sweep.json",)),
    ]


def _controller_options(cfg: ReportConfig) -> dict[str, dict]:
    """Where each controller's gains or weights come from (the fast pipeline's own files)."""
    if not cfg.fast:
        return {}
    w = Path(cfg.out)
    return {"pid": {"path": w / "pid_gains.json"}, "baseline-pid": {"path": w / "pid_gains.json"},
            "ann": {"weights": w / "ann_weights.json"}, "ann-improved": {"weights": w / "ann_improved.json"}}


def _log(msg: str) -> None:
    print(f"[report {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _run_script(s: _Script, cache: StepCache, force: bool) -> dict:
    path = REPO / s.script
    if not path.exists():
        raise WorkbenchError(f"report step '{s.name}' needs {s.script}, which does not exist")
    inputs = [path] + [REPO / p for p in s.inputs if (REPO / p).exists()]
    key = step_key(s.name, {"args": list(s.args), "files": files_fingerprint(inputs)})
    done = cache.get(s.name, key)
    if done is not None and not force and all((REPO / o).exists() for o in s.outputs):
        _log(f"{s.name}: unchanged, reused ({done['elapsed_s']:.1f} s when made)")
        return done
    _log(f"{s.name}: running {s.script} ...")
    t0 = time.perf_counter()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.run([sys.executable, str(path), *s.args], cwd=REPO, env=env)
    if proc.returncode != 0:
        raise WorkbenchError(f"report step '{s.name}' failed ({s.script} exited {proc.returncode})")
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


def _run_falsification(cfg: ReportConfig, cache: StepCache) -> dict:
    """The envelope-wide search of every controller of ``cfg.falsify`` (cached; an interrupted
    search resumes from its ``cases.jsonl``; a design that changed starts afresh)."""
    import shutil

    from ..model.plant import load_plant
    from ..study.falsify import falsify, identity, identity_matches
    from ..study.registry import design_files
    from ..study.requirements import default_requirements_path, load_requirements

    plant = load_plant(cfg.plant)
    opts = _controller_options(cfg)
    items = (("pid", 4),) if cfg.fast else cfg.falsify
    done = {}
    for ctrl, budget in items:
        out = cfg.out / "falsify" / ctrl
        files = [p for p in design_files(ctrl, opts.get(ctrl)) if p.exists()] + [default_requirements_path()]
        key = step_key(f"falsify/{ctrl}", {"plant": cfg.plant, "budget": budget, "seed": FALSIFY_SEED,
                                           "files": files_fingerprint(files)})
        rec = cache.get(f"falsify/{ctrl}", key)
        if rec is not None and not cfg.force and (out / "summary.json").exists():
            _log(f"falsify {ctrl}: unchanged, reused")
            done[ctrl] = rec
            continue
        if (out / "identity.json").exists() and not identity_matches(
                out, identity(plant, ctrl, opts.get(ctrl), load_requirements())):
            shutil.rmtree(out)  # the search of an earlier design: start again
        _log(f"falsify {ctrl}: {budget} cases ...")
        t0 = time.perf_counter()
        res = falsify(plant, ctrl, out=out, budget=budget, seed=FALSIFY_SEED, workers=1 if cfg.fast else
                      max(1, min(2, os.cpu_count() or 1)), controller_options=opts.get(ctrl))
        rec = {"elapsed_s": time.perf_counter() - t0, "cases": len(res.order)}
        cache.put(f"falsify/{ctrl}", key, rec)
        _log(f"falsify {ctrl}: done in {rec['elapsed_s']:.0f} s")
        done[ctrl] = rec
    return done


def _run_scenarios(cfg: ReportConfig, cache: StepCache) -> dict:
    from ..model.plant import load_plant
    from ..study.verify import verify

    plant = load_plant(cfg.plant)
    opts = _controller_options(cfg)
    results = {}
    n = len(cfg.scenarios) * len(cfg.controllers)
    k = 0
    for scn in cfg.scenarios:
        for ctrl in cfg.controllers:
            k += 1
            out = cfg.out / "scenarios" / Path(scn).stem / ctrl
            key = step_key(f"verify/{scn}/{ctrl}", {"plant": cfg.plant, "scenario": str(scn),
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
    if cfg.fast and Path(cfg.out).resolve() == (REPO / "reports").resolve():
        raise WorkbenchError("the fast pipeline must not write into the repository's reports/: give another out")
    cache = StepCache((Path(cfg.out) / ".cache") if cfg.fast else REPO / ".cache" / "report")
    _log(f"code/model fingerprint {fingerprint()[:12]}")
    steps = {}
    scripts = {s.name: s for s in _scripts(cfg)}
    # two independent chains on the two cores: the PID design, and dataset -> ANN -> improved ANN
    chains = [[n for n in ("linearisation", "pid", "frequency-response") if n in scripts],
              [n for n in ("dataset", "ann", "ann-improved", "ann-study") if n in scripts]]

    def run_chain(names):
        return {n: _run_script(scripts[n], cache, cfg.force) for n in names}

    with ThreadPoolExecutor(max_workers=len(chains)) as pool:
        for done in pool.map(run_chain, chains):
            steps.update(done)
    _run_scenarios(cfg, cache)
    for ctrl, rec in _run_falsification(cfg, cache).items():
        steps[f"falsify-{ctrl}"] = rec
    _log("figures and report.md ...")
    path = write_report(cfg)
    if cfg.out.resolve() == (REPO / "reports").resolve():
        _update_readme(cfg.out / "headline.md")
    elapsed = time.perf_counter() - t0
    atomic_write_json(cfg.out / "report_run.json", {"elapsed_s": elapsed,
                                                    "steps": {k: v["elapsed_s"] for k, v in steps.items()}})
    _log(f"wrote {path} in {elapsed:.1f} s")
    return path
