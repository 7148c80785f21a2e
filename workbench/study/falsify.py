"""Falsification: search the operating envelope for the cases where a controller misses its requirements.

The search runs closed-loop cases (:mod:`workbench.study.cases`) on the switched simulation and
drives the worst requirement margin down:

1. a space-filling start: a scrambled Sobol sequence (``scipy.stats.qmc``) over the case cube,
   half the budget (rounded down to a power of two, the size at which a Sobol design is balanced);
2. then differential evolution (``scipy.optimize.differential_evolution``) from the worst cases
   found, on the worst margin of each case, for the rest of the budget.  Differential evolution
   because the space mixes discrete choices (start, kind of change) with continuous values, the
   margin is not smooth in them (a case that stops settling jumps), and it needs no gradient,
   takes an initial population, evaluates a whole generation at once (so the generation runs in
   parallel on the executor) and is in scipy; CMA-ES would assume a smoother landscape and need
   another package.

Everything is seeded: the same seed, budget and controller give the same cases.  Each case's
result is appended to ``<out>/cases.jsonl`` as it arrives; a rerun (after an interruption, or
with a larger budget) reads it and runs only the cases it does not hold.

Outputs under ``<out>``: ``summary.json`` (runs, violations, the worst margin per requirement),
``worst.md`` (the worst case per requirement), ``counterexamples/<requirement>.toml`` (the worst
case per requirement as a scenario file; ``workbench verify --scenario FILE --samples-per-period 10``
replays it to the same metrics, see :data:`SAMPLES_PER_PERIOD`) and ``figures/<requirement>.png`` (its waveforms).  ``summary.json`` is written last and
removed when a run starts on the folder, so a folder with it holds one finished, consistent set; without
it, only the resumable state (``identity.json``, ``cases.jsonl``) counts.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import OutputError, ParameterError
from ..core.executor import make_executor
from ..core.io import atomic_savefig, atomic_write_json, atomic_write_text
from ..core.progress import progress_bar
from ..model.plant import Plant
from .cases import N_DIMS, Case, case_margins, decode
from .registry import design_files, make_controller
from .requirements import REQUIREMENT_NAMES, Requirements, load_requirements
from .scenarios import scenario_to_toml
from .verify import verify

log = logging.getLogger(__name__)

__all__ = ["FalsificationResult", "falsify", "run_case", "check_output_folder", "identity", "identity_matches", "MAX_BUDGET",
           "SAMPLES_PER_PERIOD"]

#: Largest budget accepted (a guard against typos: 10^6 cases would run for days).
MAX_BUDGET = 200_000
#: Population of the differential evolution.
POPULATION = 24
#: Sub-steps per switching period of the search's runs and their replays (``simulate(
#: samples_per_period=)``; a run records no raw samples, so they only set the PV-current
#: interpolation of the integrator, whose error is second order in the sub-step).  Measured on 40
#: cases of the PID's search against 100 sub-steps: requirement margins within 6.3e-7 at 10 (1.5e-7
#: at 20, the simulator's default; 2.5e-6 at 5), the simulation 30 % faster than at 20.  The
#: scenario runs of the report keep 20: on paper-d the PID's guard held at the power limit makes
#: period-to-period decisions that a perturbation of 1e-5 V can flip (a float32-rounded
#: measurement at 10 sub-steps moves its duty by 0.026 for a few milliseconds), and the export's
#: floating-point check compares runs there.
SAMPLES_PER_PERIOD = 10


@dataclass(frozen=True)
class _Task:
    plant: Plant
    controller: str
    options: dict
    case: dict
    requirements: Requirements


def run_case(task: _Task) -> dict:
    """Run and judge one case (a module-level function, so worker processes can take it)."""
    case = Case.from_dict(task.case)
    t0 = time.perf_counter()
    ctrl = make_controller(task.controller, task.plant, **task.options)
    try:
        v = verify(task.plant, case.scenario(task.plant), ctrl, controller_name=task.controller,
                   samples_per_period=SAMPLES_PER_PERIOD)
    except Exception as err:  # a run that fails (diverges, a controller error) violates everything
        return {"key": case.key(), "case": task.case, "error": f"{type(err).__name__}: {err}",
                "margins": {k: -1e3 for k in REQUIREMENT_NAMES}, "worst": -1e3, "detail": {}, "segments": [],
                "wall_s": time.perf_counter() - t0}
    r = case_margins(task.plant, case, v, task.requirements)
    r.update({"key": case.key(), "case": task.case, "error": None, "wall_s": time.perf_counter() - t0})
    return r


@dataclass
class FalsificationResult:
    """What a falsification run found.

    Attributes
    ----------
    controller : str
    requirements : Requirements
    budget, seed : int
    records : dict
        Case key -> result record (margins per requirement, the case, wall time).
    order : list of str
        Case keys in the order the search asked for them (first occurrence).
    elapsed_s : float
        Wall time of this call [s].
    ran : int
        Cases simulated in this call (the others came from ``cases.jsonl``).
    """

    controller: str
    requirements: Requirements
    budget: int
    seed: int
    records: dict = field(default_factory=dict)
    order: list = field(default_factory=list)
    elapsed_s: float = 0.0
    ran: int = 0
    workers: int = 1

    def worst(self) -> dict:
        """Per requirement: the worst margin and the key of its case (None where never judged)."""
        out = {}
        for name in REQUIREMENT_NAMES:
            best = None
            for k in self.order:
                m = self.records[k]["margins"].get(name)
                if m is not None and (best is None or m < best[0]):
                    best = (m, k)
            out[name] = None if best is None else {"margin": best[0], "key": best[1]}
        return out

    def violations(self) -> dict:
        """Per requirement, the number of cases that violate it (margin < 0)."""
        return {name: sum(1 for k in self.order if (self.records[k]["margins"].get(name) or 0.0) < 0.0)
                for name in REQUIREMENT_NAMES}

    def summary(self) -> dict:
        """JSON-ready summary."""
        worst = self.worst()
        n_viol = sum(1 for k in self.order if (self.records[k]["worst"] is not None and self.records[k]["worst"] < 0))
        sim_s = sum(self.records[k]["wall_s"] for k in self.order)
        return {"controller": self.controller, "requirements": self.requirements.to_dict(), "budget": self.budget,
                "seed": self.seed, "cases": len(self.order), "cases_with_violation": n_viol,
                "violations": self.violations(), "errors": sum(1 for k in self.order if self.records[k]["error"]),
                "worst": {n: (None if w is None else dict(w, case=self.records[w["key"]]["case"],
                                                          detail=self.records[w["key"]]["detail"].get(n)))
                          for n, w in worst.items()},
                "elapsed_s": self.elapsed_s, "ran_in_this_call": self.ran, "workers": self.workers,
                "case_wall_s_total": sim_s}


def check_output_folder(out) -> Path:
    """``out`` as a folder that can be written: an existing folder or a new one; refuses a file."""
    out = Path(out)
    if str(out) == "":
        raise OutputError("--out is empty: give a folder")
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} exists and is not a folder")
    parent = out if out.exists() else out.parent
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK):
        raise OutputError(f"--out {out}: {parent} is not writable")
    return out


def _load_store(path: Path) -> dict:
    """The records of ``path``; a last line cut short (a full disk) is removed, so appends start on a new line."""
    records = {}
    if not path.exists():
        return records
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as fh:
            fh.truncate(data.rfind(b"\n") + 1)
        data = data[:data.rfind(b"\n") + 1]
    for line in data.decode(errors="replace").splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:  # a damaged line: run that case again
            continue
        if _well_formed(r):  # a record of another shape is damaged too: run that case again
            records[r["key"]] = r
    return records


def _finite_or_none(v) -> bool:
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v))


def _well_formed(r) -> bool:
    """Whether ``r`` is a case record as :func:`run_case` writes it: the key of its case, a finite
    margin or None per requirement and for the worst, the detail and the segments, a wall time and
    an error text or None."""
    if not isinstance(r, dict) or not isinstance(r.get("key"), str) or not isinstance(r.get("case"), dict):
        return False
    margins, wall = r.get("margins"), r.get("wall_s")
    if not (isinstance(margins, dict) and set(margins) <= set(REQUIREMENT_NAMES)
            and all(_finite_or_none(v) for v in margins.values()) and _finite_or_none(r.get("worst"))):
        return False
    if not (isinstance(r.get("detail"), dict) and all(isinstance(v, dict) for v in r["detail"].values())
            and isinstance(r.get("segments"), list) and isinstance(r.get("error"), (str, type(None)))
            and wall is not None and _finite_or_none(wall)):
        return False
    try:
        return Case.from_dict(r["case"]).key() == r["key"]
    except (KeyError, TypeError, ValueError, AttributeError):
        return False


class _Search:
    def __init__(self, plant, controller, options, req, budget, executor, store_path, progress):
        self.plant, self.controller, self.options, self.req = plant, controller, options, req
        self.budget, self.executor, self.store_path = budget, executor, store_path
        self.bar = progress_bar(budget, f"falsify {controller}", enabled=progress, unit="case", logger=log)
        self.stored = _load_store(store_path)
        self.records: dict = {}
        self.order: list = []
        self.ran = 0
        self.t0 = time.perf_counter()

    def _report(self):
        if self.bar.disable:
            return
        worst = min((self.records[k]["worst"] for k in self.order if self.records[k]["worst"] is not None),
                    default=None)
        rate = self.ran / max(time.perf_counter() - self.t0, 1e-9) * 60.0
        w = "-" if worst is None else f"{worst:+.3f}"
        self.bar.set_postfix_str(f"worst margin {w}, {rate:.0f} run/min", refresh=False)
        self.bar.update(len(self.order) - self.bar.n)

    def evaluate(self, points) -> list[float]:
        """Worst margin of each point (cases beyond the budget are not run: +inf)."""
        cases = [decode(u, self.plant) for u in points]
        keys = [c.key() for c in cases]
        todo, seen = [], set()
        for c, k in zip(cases, keys):
            if k in self.records or k in seen:
                continue
            if k in self.stored:
                self._add(k, self.stored[k], ran=False)
                continue
            if len(self.order) + len(todo) >= self.budget:
                continue
            seen.add(k)
            todo.append(c)
        if todo:
            tasks = [_Task(self.plant, self.controller, self.options, c.to_dict(), self.req) for c in todo]
            fd = os.open(self.store_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
            try:
                def on_result(_, r):  # one write per record: an interrupt keeps it whole or leaves it out
                    line = (json.dumps(r) + "\n").encode()
                    if os.write(fd, line) != len(line):
                        raise OutputError(f"{self.store_path}: short write (disk full?)")
                    self._add(r["key"], r, ran=True)
                self.executor.map(run_case, tasks, on_result)
            finally:
                os.close(fd)
        out = []
        for k in keys:
            r = self.records.get(k)
            out.append(math.inf if r is None or r["worst"] is None else float(r["worst"]))
        return out

    def _add(self, key, record, ran: bool):
        if key not in self.records:
            self.records[key] = record
            self.order.append(key)
            self.ran += int(ran)
            self._report()

    @property
    def exhausted(self) -> bool:
        return len(self.order) >= self.budget


class _BudgetSpent(Exception):
    pass


def identity(plant: Plant, controller: str, options: dict | None, req: Requirements) -> dict:
    """What the stored case results of a search depend on: the workbench's code, the plant, the
    controller and its design files (by SHA-256; for a C export ``c:DIR`` its manifest and C
    files), its options and the requirements.  A folder holding another identity is not resumed."""
    import dataclasses
    import hashlib

    if controller.startswith("c:"):  # a C export: its C and manifest (a re-export into the folder is another design)
        from ..export.build import export_fingerprint

        files = export_fingerprint(controller[2:])
    else:
        files = {str(p.name): hashlib.sha256(p.read_bytes()).hexdigest() for p in design_files(controller, options)
                 if p.exists()}
    code = hashlib.sha256()
    package = Path(__file__).resolve().parent.parent
    for src in sorted(package.rglob("*.py")):
        code.update(str(src.relative_to(package)).encode())
        code.update(src.read_bytes())
    return {"controller": controller, "code_sha256": code.hexdigest(),
            "options": {k: str(v) for k, v in sorted((options or {}).items())},
            "design_files": files, "requirements": {k: v for k, v in req.to_dict().items() if k != "source"},
            "plant": {"pv": plant.pv.name, "converter": dataclasses.asdict(plant.converter),
                      "load": dataclasses.asdict(plant.load)}}


def identity_matches(out, ident: dict) -> bool:
    """Whether the search in folder ``out`` was made with ``ident`` (:func:`identity`)."""
    try:
        old = json.loads((Path(out) / "identity.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return old == json.loads(json.dumps(ident))


def _check_identity(out: Path, ident: dict) -> None:
    if not (out / "identity.json").exists():
        if (out / "cases.jsonl").exists():
            raise OutputError(f"--out {out} holds cases.jsonl without identity.json: give another folder")
        return
    if not identity_matches(out, ident):
        raise OutputError(f"--out {out} holds a search of another plant, controller design or requirements "
                          "(identity.json differs): give another folder, or remove it to start again")


def falsify(plant: Plant, controller: str, *, out, requirements: Requirements | str | None = None,
            budget: int = 2000, workers: int = 1, seed: int = 0, scheduler: str | None = None,
            controller_options: dict | None = None, progress: bool = True, figures: bool = True
            ) -> FalsificationResult:
    """Search ``plant``'s envelope for the worst closed-loop cases of ``controller``.

    Parameters
    ----------
    plant : Plant
        The plant; its envelope (irradiance, reference, load factor, temperature) is searched.
    controller : str
        A registered controller name.
    out : path-like
        Output folder (created; an existing one is resumed from its ``cases.jsonl``).
    requirements : Requirements or path, optional
        The requirements (default: the shipped file).
    budget : int
        Number of distinct cases to run, 1 to :data:`MAX_BUDGET`.
    workers : int
        Local worker processes (1: in this process).
    seed : int
        Seed of the Sobol scrambling and of the differential evolution, >= 0.
    scheduler : str, optional
        A Dask scheduler address instead of local workers.
    controller_options : dict, optional
        Passed to the controller's factory.
    progress : bool
        Show progress on stderr.
    figures : bool
        Draw the worst cases' waveforms.

    Returns
    -------
    FalsificationResult
    """
    from scipy.optimize import differential_evolution
    from scipy.stats import qmc

    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or not 1 <= budget <= MAX_BUDGET:
        raise ParameterError(f"budget = {budget!r} must be a whole number in [1, {MAX_BUDGET}]")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"seed = {seed!r} must be a whole number >= 0")
    req = requirements if isinstance(requirements, Requirements) else load_requirements(requirements)
    make_controller(controller, plant, **(controller_options or {}))  # fails now on an unknown name or file
    out = check_output_folder(out)
    ident = identity(plant, controller, controller_options, req)
    _check_identity(out, ident)
    executor = make_executor(workers, scheduler)  # an unreachable scheduler fails here, before any output
    t0 = time.perf_counter()
    search = None
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not (out / "identity.json").exists():
            atomic_write_json(out / "identity.json", ident)
        # summary.json marks a finished set of results (written last): a run that resumes or extends
        # this folder removes it first, so an interrupted run never leaves an old summary beside
        # newer cases, counterexamples or figures
        (out / "summary.json").unlink(missing_ok=True)
        search = _Search(plant, controller, dict(controller_options or {}), req, int(budget), executor,
                         out / "cases.jsonl", progress)
        n0 = 1 << max(0, int(math.floor(math.log2(max(1, budget // 2)))))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            start = qmc.Sobol(N_DIMS, scramble=True, seed=int(seed)).random(n0)
        values = search.evaluate(start)
        if not search.exhausted:
            ranked = sorted(range(len(start)), key=lambda i: values[i])
            pop = POPULATION if len(start) >= POPULATION else max(5, len(start))
            init = np.array([start[i] for i in ranked[:pop]])
            if len(init) < 5:
                init = np.vstack([init, np.random.default_rng(seed).random((5 - len(init), N_DIMS))])

            def batch(func, xs):
                values = search.evaluate(list(xs))
                if search.exhausted:
                    raise _BudgetSpent
                return values

            def objective(u):  # used by scipy's bookkeeping only; the batches go through ``batch``
                return search.evaluate([u])[0]

            remaining = budget - len(search.order)
            try:
                differential_evolution(objective, [(0.0, 1.0)] * N_DIMS, init=init, seed=int(seed),
                                       maxiter=max(1, 4 * remaining // len(init)), tol=0.0, atol=0.0,
                                       polish=False, updating="deferred", workers=batch, mutation=(0.5, 1.0),
                                       recombination=0.7)
            except _BudgetSpent:
                pass
    finally:
        executor.close()
        if search is not None:
            search.bar.close()
    res = FalsificationResult(controller, req, int(budget), int(seed), search.records, search.order,
                              time.perf_counter() - t0, search.ran, getattr(executor, "workers", workers))
    _write_outputs(plant, res, out, figures, controller_options)
    return res


def _write_outputs(plant: Plant, res: FalsificationResult, out: Path, figures: bool, options: dict | None = None) -> None:
    worst = res.worst()
    files = {}
    for name, w in worst.items():
        if w is None:
            continue
        case = Case.from_dict(res.records[w["key"]]["case"])
        scn = case.scenario(plant, name=f"worst-{name}-{res.controller}")
        path = out / "counterexamples" / f"{name}.toml"
        atomic_write_text(path, scenario_to_toml(scn))
        files[name] = path
    for sub, ext in (("counterexamples", "toml"), ("figures", "png")):
        for stale in ((out / sub).glob(f"*.{ext}") if (out / sub).is_dir() else ()):
            if stale.stem not in files:  # a requirement with no case any more
                stale.unlink()
    summary = res.summary()
    summary["counterexamples"] = {n: f"counterexamples/{p.name}" for n, p in files.items()}
    atomic_write_text(out / "worst.md", _markdown(res, summary))
    if figures:
        for name, path in files.items():
            _figure(plant, res, name, path, out / "figures" / f"{name}.png", options)
    atomic_write_json(out / "summary.json", summary)  # last: the set is complete


def _markdown(res: FalsificationResult, summary: dict) -> str:
    lines = [f"# Falsification of `{res.controller}`", "",
             f"{summary['cases']} cases searched (budget {res.budget}, seed {res.seed}); "
             f"{summary['cases_with_violation']} violate at least one requirement; "
             f"{summary['errors']} runs failed.", "", "Requirements:", ""]
    lines += [f"* {d}" for d in res.requirements.describe()]
    lines += ["", "| requirement | cases violating | worst margin | worst case | values |", "|---|---|---|---|---|"]
    for name in REQUIREMENT_NAMES:
        w = summary["worst"][name]
        if w is None:
            lines.append(f"| {name} | 0 | not judged | - | - |")
            continue
        vals = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                         for k, v in (w.get("detail") or {}).items() if v is not None)
        lines.append(f"| {name} | {summary['violations'][name]} | {w['margin']:+.3f} | "
                     f"{Case.from_dict(w['case']).describe()} | {vals} |")
    lines += ["", "A margin is (limit - value) / limit: negative means violated. Each worst case is a scenario "
              f"file in `counterexamples/` that `workbench verify --scenario FILE --samples-per-period {SAMPLES_PER_PERIOD}` "
              "replays to these figures."]
    return "\n".join(lines) + "\n"


def _figure(plant, res: FalsificationResult, name: str, scenario_path: Path, png: Path,
            options: dict | None = None) -> None:
    """Replay a worst case with the searched design (``options``: its controller options) and plot it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v = verify(plant, str(scenario_path), res.controller, controller_options=options or {},
               samples_per_period=SAMPLES_PER_PERIOD)
    p = v.result.period
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(p.t_s * 1e3, p.v_out_V, label="v_out")
    ax[0].plot(p.t_s * 1e3, p.v_ref_V, "--", label="v_ref")
    ax[0].set_ylabel("V")
    ax[0].legend()
    ax[1].plot(p.t_s * 1e3, p.v_pv_V, label="v_pv")
    ax[1].set_ylabel("V")
    ax[1].legend()
    ax[2].plot(p.t_s * 1e3, p.duty, label="duty")
    ax[2].set_ylabel("duty")
    ax[2].set_xlabel("t [ms]")
    ax[0].set_title(f"{res.controller}: worst {name}\n{v.scenario.description}", fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, png, dpi=90)
    plt.close(fig)
