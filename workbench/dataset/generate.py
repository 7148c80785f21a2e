"""The ANN training set: optimal duty trajectories of sampled scenarios, regenerable bit for bit.

Each scenario of a plan (:mod:`workbench.dataset.plan`) is solved by :func:`workbench.dataset.ocp.solve_ocp`
on the averaged model, re-planned at every change of the conditions so that no label anticipates
a change (:func:`solve_scenario`); every control interval of every accepted trajectory becomes
one sample.
A folder holds two files:

``dataset.npz``
    NumPy arrays (``numpy.load(path, allow_pickle=False)``; written with fixed zip timestamps, so
    the same plan and seed give the same bytes).
``manifest.json``
    Format version, the plan (name, seed, SHA-256, parsed content), the resolved plant (its
    parameters, ``plant_fingerprint`` and ``plant_description``: :mod:`workbench.model.fingerprint`;
    the fingerprint must agree with the parameters, and training refuses a dataset of another
    plant) and OCP settings, the code version (``git describe`` and package version), sizes, the SHA-256 of
    ``dataset.npz``, the rejected scenarios with their reasons, and every array's dtype, shape,
    unit and meaning.  :func:`load_dataset` checks all of it and raises
    :class:`~workbench.core.errors.DatasetMismatch` on any difference.

Per-sample arrays (``n`` samples; sample ``k`` of a trajectory is control interval ``k``, the duty
``duty`` held from ``t`` to ``t + dt``; the measurements are taken at ``t`` with the duty applied
before, ``duty_prev``):

=================  ========  =====  ==============================================================
name               shape     unit   meaning
=================  ========  =====  ==============================================================
v_ref              (n,)      V      output reference (ANN input 1)
v_out              (n,)      V      output voltage (ANN input 2)
v_pv               (n,)      V      PV terminal voltage (ANN input 3)
e                  (n,)      V      v_ref - v_out (ANN input 4)
duty               (n,)      1      optimal duty of the interval (ANN target)
duty_prev          (n,)      1      duty of the previous interval (d_prev or d_min at k = 0)
i_pv               (n,)      A      PV current
x                  (n, 6)    V, A   states v_Cin, i_L1, v_C1, i_L2, i_L3, v_Co
t                  (n,)      s      time since the start of the trajectory
step               (n,)      1      interval index k in the trajectory
irradiance         (n,)      W/m2   irradiance during the interval
R_load             (n,)      ohm    load during the interval
temperature_C      (n,)      degC   cell temperature
v_out_max          (n,)      V      highest steady output reachable at (irradiance, R_load)
power_limited      (n,)      bool   v_ref above v_out_max: the optimum is the best reachable voltage
traj               (n,)      1      scenario id of the trajectory
kind               (n,)      1      index into manifest ``kinds``
split              (n,)      1      0 train, 1 val, 2 test (whole trajectories; manifest ``splits``)
=================  ========  =====  ==============================================================

Per-trajectory arrays (``m`` accepted trajectories, in scenario-id order): ``traj_id``,
``traj_kind``, ``traj_group`` (index into manifest ``groups``), ``traj_split``, ``traj_offset``
and ``traj_length`` (its rows), ``traj_power_limited`` (any sample), ``traj_x_final`` (m, 6),
``traj_v_out_final`` [V] (both at the end of the trajectory), ``traj_iterations`` (summed over chunks), ``traj_objective``, ``traj_residual_v_out_V`` [V]
(against the independent CVODES integration, :func:`workbench.dataset.ocp.integrate_duty`) and ``traj_residual_state`` [-].

Solved trajectories are cached in ``<out>/.cache/ocp/<sha256 of their inputs>.npz`` (plant, OCP
settings, formulation version, profiles, CasADi version), so an interrupted run resumes and a
changed plan re-solves only what changed.  Scenarios whose OCP fails are rejected (listed in the
manifest), never used.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import time
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ..core.errors import DatasetMismatch, SolverFailed, WorkbenchError
from ..core.io import atomic_path, atomic_write_json
from ..core.lock import LOCK_FILE, clear_stale_lock, folder_lock
from ..core.progress import progress_bar
from ..model.averaged import averaged_model
from ..model.fingerprint import (
    DESCRIPTION_KEY,
    FINGERPRINT_KEY,
    plant_description,
    plant_fingerprint,
    record_fingerprint,
)
from ..model.operating import max_output, operating_point
from ..model.plant import Plant
from . import compiled
from .identity import identity_record, values_identity
from .ocp import OCP_FORMULATION_VERSION, OCPConfig, nlp_blocks, precharged_state, solve_ocp
from .plan import KINDS, SPLITS, Plan, PlanScenario, load_plan, sample_scenarios

log = logging.getLogger(__name__)

__all__ = ["DATASET_FORMAT", "DATASET_FORMAT_VERSION", "DATA_FILE", "MANIFEST_FILE", "ARRAYS",
           "Dataset", "GenerationStats", "generate_dataset", "load_dataset", "solve_scenario",
           "scenario_key", "code_version", "DatasetMismatch"]

DATASET_FORMAT = "hgbc-ocp-dataset"
DATASET_FORMAT_VERSION = 1
DATA_FILE, MANIFEST_FILE = "dataset.npz", "manifest.json"

# name -> (dtype, unit, meaning); shapes follow from the counts
ARRAYS = {
    "v_ref": ("float64", "V", "output reference (ANN input 1)"),
    "v_out": ("float64", "V", "output voltage at the interval start (ANN input 2)"),
    "v_pv": ("float64", "V", "PV terminal voltage (ANN input 3)"),
    "e": ("float64", "V", "v_ref - v_out (ANN input 4)"),
    "duty": ("float64", "1", "optimal duty held over the interval (ANN target)"),
    "duty_prev": ("float64", "1", "duty of the previous interval"),
    "i_pv": ("float64", "A", "PV current"),
    "x": ("float64", "V, A", "states v_Cin, i_L1, v_C1, i_L2, i_L3, v_Co"),
    "t": ("float64", "s", "time since the trajectory start"),
    "step": ("int32", "1", "interval index in the trajectory"),
    "irradiance": ("float64", "W/m2", "irradiance during the interval"),
    "R_load": ("float64", "ohm", "load during the interval"),
    "temperature_C": ("float64", "degC", "cell temperature"),
    "v_out_max": ("float64", "V", "highest steady output reachable at (irradiance, R_load)"),
    "power_limited": ("bool", "1", "v_ref above v_out_max (the optimum is the best reachable voltage)"),
    "traj": ("int32", "1", "scenario id"),
    "kind": ("int8", "1", "index into manifest kinds"),
    "split": ("int8", "1", "0 train, 1 val, 2 test"),
    "traj_id": ("int32", "1", "scenario id of each accepted trajectory"),
    "traj_kind": ("int8", "1", "index into manifest kinds"),
    "traj_group": ("int16", "1", "index into manifest groups"),
    "traj_split": ("int8", "1", "0 train, 1 val, 2 test"),
    "traj_offset": ("int64", "1", "first row of the trajectory"),
    "traj_length": ("int32", "1", "rows of the trajectory"),
    "traj_power_limited": ("bool", "1", "any sample power-limited"),
    "traj_x_final": ("float64", "V, A", "state at the end of the trajectory"),
    "traj_v_out_final": ("float64", "V", "output voltage at the end of the trajectory"),
    "traj_iterations": ("int32", "1", "IPOPT iterations, summed over the chunks"),
    "traj_objective": ("float64", "1", "optimal costs, summed over the chunks"),
    "traj_residual_v_out_V": ("float64", "V", "max |v_out(OCP) - v_out(CVODES check)|"),
    "traj_residual_state": ("float64", "1", "max scaled state difference to the CVODES check"),
}
_PER_SAMPLE = [k for k in ARRAYS if not k.startswith("traj_")]
_CACHE_KEYS = ("x", "duty", "duty_prev", "v_out", "v_pv", "i_pv", "v_out_max", "power_limited",
               "x_final", "v_out_final", "iterations", "objective", "residual_v_out_V", "residual_state")


def code_version() -> dict:
    """``git describe`` of the source tree (if available) and the package version."""
    from importlib import metadata

    root = Path(__file__).resolve().parent.parent.parent
    try:
        git = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], cwd=root,
                             capture_output=True, text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        git = None
    try:
        pkg = metadata.version("hgbc-workbench")
    except metadata.PackageNotFoundError:
        pkg = None
    return {"git_describe": git, "package_version": pkg, "casadi": ca.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


def _plant_fingerprint(plant: Plant) -> dict:
    """The plant record hashed into the OCP cache keys and stored in the manifest (unchanged on purpose:
    another record would invalidate every cached trajectory); design files' fingerprint is
    :func:`workbench.model.fingerprint.plant_fingerprint`, which hashes this record canonically."""
    return {"name": plant.name, "pv": asdict(plant.pv), "converter": plant.converter.to_dict(),
            "load": asdict(plant.load)}


def _record_fingerprint(record: dict):
    try:
        return record_fingerprint(record)
    except (KeyError, TypeError, ValueError):
        return None


def scenario_key(plant: Plant, cfg: OCPConfig, sc: PlanScenario) -> str:
    """SHA-256 of everything a scenario's optimal trajectory depends on."""
    blob = {"formulation": OCP_FORMULATION_VERSION, "casadi": ca.__version__,
            "plant": _plant_fingerprint(plant), "ocp": cfg.to_dict(), "inputs": sc.solve_inputs()}
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()


def solve_scenario(plant: Plant, cfg: OCPConfig, sc: PlanScenario) -> dict:
    """Solve one scenario chunk by chunk and derive its dataset rows (the arrays of ``_CACHE_KEYS``).

    Before ``sc.chunks[0]`` the plant rests in its initial steady state.  The OCP of chunk ``c``
    starts where chunk ``c - 1`` ended (state and duty), sees the profiles of its own intervals
    and then the last of them held for ``sc.tail`` more intervals; only its own intervals are kept.
    The rest of chunk ``c - 1``'s plan is the initial guess of chunk ``c``.

    Raises
    ------
    SolverFailed
        An OCP failed or its solution did not pass the residual check.
    """
    T, c = sc.temperature_C, plant.converter
    if sc.start == "precharged":
        x0, d_prev = precharged_state(plant, sc.irradiance0_W_m2, T, sc.load0_ohm), None
    else:
        op = operating_point(plant, sc.irradiance0_W_m2, sc.v_ref0_V, T, sc.load0_ohm)
        x0, d_prev = op.x, op.duty
    G, vr, R = (np.asarray(v, dtype=float) for v in (sc.irradiance_W_m2, sc.v_ref_V, sc.load_ohm))
    n = sc.n_intervals
    first = sc.chunks[0] if sc.chunks else n
    d_rest = c.d_min if d_prev is None else d_prev
    xs, ds = [np.tile(x0, (first, 1))], [np.full(first, d_rest)]
    x, dp, guess = np.asarray(x0, dtype=float), d_prev, None
    iters, obj, res_v, res_x = 0, 0.0, 0.0, 0.0
    bounds = list(sc.chunks) + [n]
    for a, b in zip(bounds[:-1], bounds[1:]):
        prof = [np.r_[p[a:b], np.full(sc.tail, p[b - 1])] for p in (vr, G, R)]
        res = solve_ocp(plant, x, *prof, d_prev=dp, temperature_C=T, config=cfg, guess=guess)
        xs.append(res.x[:b - a])
        ds.append(res.duty[:b - a])
        x, dp = res.x[b - a], float(res.duty[b - a - 1])
        guess = (res.x[b - a:-1], res.duty[b - a:])  # the rest of this plan warm-starts the next
        iters += res.iterations
        obj += res.objective
        res_v, res_x = max(res_v, res.residual_v_out_V), max(res_x, res.residual_state)
    X, duty = np.vstack(xs), np.concatenate(ds)
    duty_prev = np.r_[d_rest, duty[:-1]]
    am = averaged_model(plant)
    h = am.h.map(n)
    y = np.asarray(h(X.T, duty_prev[None, :], G[None, :], T, R[None, :]))
    v_max = np.empty(n)
    for cond in sorted(set(zip(G, R))):
        mx = max_output(plant, float(cond[0]), float(T), float(cond[1]))
        best = mx.v_out_V
        if mx.duty > c.d_max:  # duty-limited before power-limited
            best = operating_point(plant, float(cond[0]), mx.v_out_V, T, float(cond[1])).v_out_max_V
        v_max[(G == cond[0]) & (R == cond[1])] = best
    v_end = float(np.asarray(am.h(x, duty[-1], G[-1], T, R[-1]))[0, 0])
    return {"x": X, "duty": duty, "duty_prev": duty_prev, "v_out": y[0], "v_pv": y[1],
            "i_pv": y[2], "v_out_max": v_max, "power_limited": vr > v_max + 1e-9,
            "x_final": x, "v_out_final": np.float64(v_end), "iterations": np.int32(iters),
            "objective": np.float64(obj), "residual_v_out_V": np.float64(res_v),
            "residual_state": np.float64(res_x)}


def _worker(task):
    """Solve one scenario (a module-level function of plain data: any executor's worker can run it)."""
    plant, cfg, sc = task
    try:
        rec = solve_scenario(plant, cfg, sc)
        status = ""
    except SolverFailed as err:
        rec, status = None, str(err).splitlines()[0] or "solver failed"
    return sc.scenario_id, rec, status


def _write_cache(path: Path, rec, status: str) -> None:
    arrays = {"status": np.array(status)}
    if rec is not None:
        arrays.update({k: np.asarray(v) for k, v in rec.items()})
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def _read_cache(path: Path):
    """``(record or None, status)`` from a cache file, or ``None`` if absent or unreadable."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            status = str(z["status"])
            rec = None if status else {k: z[k].copy() for k in _CACHE_KEYS}
        return rec, status
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError):
        return None


@dataclass(frozen=True)
class GenerationStats:
    """What a generation run did (wall-clock numbers: not part of the dataset)."""

    scenarios: int
    solved: int
    cached: int
    rejected: int
    elapsed_s: float
    workers: int

    def to_dict(self) -> dict:
        return asdict(self)


class _Progress:
    """The scenarios' progress bar (:func:`workbench.core.progress.progress_bar`) and the run's start time."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self.t0, self.bar = total, enabled, time.perf_counter(), None

    def update(self, solved: int, cached: int, rejected: int) -> None:
        if self.bar is None:  # made at the first count (after the cache is read)
            self.bar = progress_bar(self.total, "dataset", enabled=self.enabled, unit="OCP", logger=log)
        bar = self.bar
        if bar.disable:
            return
        bar.set_postfix_str(f"solved {solved}, cached {cached}, rejected {rejected}", refresh=False)
        bar.update(solved + cached + rejected - bar.n)
        if bar.n >= bar.total:
            bar.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _solve_all(plan, plant, scenarios, out: Path, workers: int, use_cache: bool, progress: bool,
               scheduler: str | None = None):
    cache_dir = out / ".cache" / "ocp"
    results, todo = {}, []
    solved = cached = rejected = 0
    prog = _Progress(len(scenarios), progress)
    for sc in scenarios:
        cf = cache_dir / f"{scenario_key(plant, plan.ocp, sc)}.npz" if use_cache else None
        hit = _read_cache(cf) if cf is not None else None
        if hit is not None:
            results[sc.scenario_id] = hit
            rejected += bool(hit[1])
            cached += not hit[1]
        else:
            todo.append((plant, plan.ocp, sc, cf))
    prog.update(solved, cached, rejected)
    todo.sort(key=lambda t: (-t[2].n_intervals, t[2].scenario_id))  # longest first
    try:
        with _compiled_blocks(plant, plan.ocp, len(todo), progress):
            return _run_todo(todo, results, workers, scheduler, prog, (solved, cached, rejected), len(scenarios))
    finally:
        prog.close()


@contextlib.contextmanager
def _compiled_blocks(plant, cfg, n_todo: int, progress: bool):
    """For at least ``compiled.MIN_SCENARIOS`` OCPs: the derivative blocks compiled into a
    temporary folder named in the environment of this process and of the workers it starts
    (:mod:`workbench.dataset.compiled`; the solutions are the same, the solves faster)."""
    if n_todo < compiled.MIN_SCENARIOS or compiled.compiler() is None:
        yield
        return
    old = os.environ.get(compiled.BUILD_DIR_ENV)
    folder = Path(tempfile.mkdtemp(prefix="workbench-ocp-"))
    try:
        if compiled.compile_blocks(nlp_blocks(plant, cfg), folder, progress=progress) is not None:
            os.environ[compiled.BUILD_DIR_ENV] = str(folder)
        yield
    finally:
        if old is None:
            os.environ.pop(compiled.BUILD_DIR_ENV, None)
        else:
            os.environ[compiled.BUILD_DIR_ENV] = old
        shutil.rmtree(folder, ignore_errors=True)


def _run_todo(todo, results, workers, scheduler, prog, counts, n_scenarios):
    """Solve ``todo`` through :func:`workbench.core.executor.make_executor` (this process, local
    worker processes or a Dask cluster), caching each result as it arrives."""
    from ..core.executor import make_executor

    n = [*counts]  # solved, cached, rejected

    def on_result(k, r):
        sid, rec, status = r
        results[sid] = (rec, status)
        if todo[k][3] is not None:
            _write_cache(todo[k][3], rec, status)
        n[0] += not status
        n[2] += bool(status)
        prog.update(*n)

    ex = make_executor(max(1, min(workers, len(todo))), scheduler)
    try:
        ex.map(_worker, [t[:3] for t in todo], on_result=on_result)
    finally:
        ex.close()
    prog.update(*n)
    return results, GenerationStats(n_scenarios, n[0], n[1], n[2], time.perf_counter() - prog.t0, ex.workers)


def _assemble(plan: Plan, scenarios, results, dt: float):
    cols = {k: [] for k in _PER_SAMPLE}
    traj = {k: [] for k in ARRAYS if k.startswith("traj_")}
    groups = [g.name for g in plan.groups]
    rejected, offset = [], 0
    for sc in scenarios:
        rec, status = results[sc.scenario_id]
        if status:
            rejected.append({"scenario_id": sc.scenario_id, "group": sc.group, "reason": status})
            continue
        n = sc.n_intervals
        per = {"v_ref": np.asarray(sc.v_ref_V), "v_out": rec["v_out"], "v_pv": rec["v_pv"],
               "e": np.asarray(sc.v_ref_V) - rec["v_out"], "duty": rec["duty"], "duty_prev": rec["duty_prev"],
               "i_pv": rec["i_pv"], "x": rec["x"], "t": np.arange(n) * dt, "step": np.arange(n),
               "irradiance": np.asarray(sc.irradiance_W_m2), "R_load": np.asarray(sc.load_ohm),
               "temperature_C": np.full(n, sc.temperature_C), "v_out_max": rec["v_out_max"],
               "power_limited": rec["power_limited"], "traj": np.full(n, sc.scenario_id),
               "kind": np.full(n, KINDS.index(sc.kind)), "split": np.full(n, SPLITS.index(sc.split))}
        for k in _PER_SAMPLE:
            cols[k].append(per[k])
        row = {"traj_id": sc.scenario_id, "traj_kind": KINDS.index(sc.kind), "traj_group": groups.index(sc.group),
               "traj_split": SPLITS.index(sc.split), "traj_offset": offset, "traj_length": n,
               "traj_power_limited": bool(np.any(rec["power_limited"])), "traj_x_final": rec["x_final"],
               "traj_v_out_final": rec["v_out_final"], "traj_iterations": rec["iterations"],
               "traj_objective": rec["objective"], "traj_residual_v_out_V": rec["residual_v_out_V"],
               "traj_residual_state": rec["residual_state"]}
        for k, v in row.items():
            traj[k].append(v)
        offset += n
    if offset == 0:
        raise SolverFailed(f"every scenario of plan '{plan.name}' was rejected; first: "
                           f"{rejected[0]['reason'] if rejected else 'none'}")
    arrays = {}
    for k in _PER_SAMPLE:
        arrays[k] = np.concatenate(cols[k]).astype(ARRAYS[k][0])
    for k, v in traj.items():
        arrays[k] = np.array(v).astype(ARRAYS[k][0])
    return arrays, rejected


def _write_npz(path: Path, arrays: dict) -> None:
    """A .npz with fixed member timestamps and order: same arrays, same bytes."""
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name in ARRAYS:
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                with zf.open(info, "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, np.ascontiguousarray(arrays[name]), allow_pickle=False)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _manifest(plan, plant, scenarios, arrays, rejected, dt, data_path) -> dict:
    split = arrays["split"]
    sizes = {"samples": int(split.size), "trajectories": int(arrays["traj_id"].size),
             "rejected": len(rejected), "scenarios": len(scenarios),
             "per_split": {s: {"samples": int(np.sum(split == i)),
                               "trajectories": int(np.sum(arrays["traj_split"] == i))}
                           for i, s in enumerate(SPLITS)}}
    status = {r["scenario_id"]: r["reason"] for r in rejected}
    return {
        "format": DATASET_FORMAT, "format_version": DATASET_FORMAT_VERSION,
        "data_file": DATA_FILE, "sha256": _sha256(data_path), "size_bytes": data_path.stat().st_size,
        "identity": identity_record(arrays, ARRAYS),
        "plan": {"name": plan.name, "file": Path(plan.path).name, "sha256": plan.sha256, "seed": plan.seed,
                 "content": plan.raw},
        "plant": _plant_fingerprint(plant), FINGERPRINT_KEY: plant_fingerprint(plant),
        DESCRIPTION_KEY: plant_description(plant), "ocp": plan.ocp.to_dict(),
        "ocp_formulation_version": OCP_FORMULATION_VERSION, "control_interval_s": dt,
        "code": code_version(), "sizes": sizes,
        "kinds": list(KINDS), "splits": list(SPLITS), "groups": [g.name for g in plan.groups],
        "ann_inputs": ["v_ref", "v_out", "v_pv", "e"], "ann_target": "duty",
        "arrays": {k: {"dtype": ARRAYS[k][0], "shape": list(arrays[k].shape), "unit": ARRAYS[k][1],
                       "description": ARRAYS[k][2]} for k in ARRAYS},
        "rejected": rejected,
        "scenarios": [{"scenario_id": s.scenario_id, "group": s.group, "kind": s.kind, "split": s.split,
                       "start": s.start, "n_intervals": s.n_intervals, "chunks": list(s.chunks),
                       "sampled": dict(s.sampled),
                       "accepted": s.scenario_id not in status} for s in scenarios],
    }


def generate_dataset(plan: Plan | str, out_dir: str | os.PathLike, *, workers: int | None = None,
                     progress: bool = True, use_cache: bool = True,
                     scheduler: str | None = None) -> tuple[Dataset, GenerationStats]:
    """Solve every scenario of ``plan`` and write ``dataset.npz`` + ``manifest.json`` to ``out_dir``.

    Parameters
    ----------
    plan : Plan or str
        A plan or its name/path (:func:`workbench.dataset.plan.load_plan`).
    out_dir : path
        Output folder (created); the cache lives in ``out_dir/.cache/ocp``.
    workers : int, optional
        Local worker processes; default the number of cores.
    progress : bool
        Progress bar on stderr.
    use_cache : bool
        Read and write the per-trajectory cache.
    scheduler : str, optional
        Dask scheduler ``tcp://host:port``: the OCPs are solved on that cluster (the executor of
        the envelope search, :mod:`workbench.core.executor`).

    Returns
    -------
    (Dataset, GenerationStats)
    """
    plan = load_plan(plan) if isinstance(plan, str) else plan
    out = check_dataset_dir(out_dir)
    plant = plan.plant()
    scenarios = sample_scenarios(plan, plant)
    if not scenarios:
        raise WorkbenchError(f"plan '{plan.name}' has no scenarios (every count is 0)")
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        with folder_lock(out):
            results, stats = _solve_all(plan, plant, scenarios, out, max(1, workers), use_cache, progress, scheduler)
            dt = plan.ocp.interval_s(plant)
            arrays, rejected = _assemble(plan, scenarios, results, dt)
            data_path = out / DATA_FILE
            _write_npz(data_path, arrays)
            atomic_write_json(out / MANIFEST_FILE,
                              _manifest(plan, plant, scenarios, arrays, rejected, dt, data_path))
    except BaseException:  # the lock's file is gone already (folder_lock removes it however the block ends)
        if created:  # a run that failed before any result leaves no folder behind
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    return load_dataset(out), stats


#: What a dataset folder may hold: the files :func:`generate_dataset` writes and its cache.
DATASET_ENTRIES = {DATA_FILE: "file", MANIFEST_FILE: "file", ".cache": "folder", LOCK_FILE: "file", "README.md": "file"}


def check_dataset_dir(out_dir) -> Path:
    """Check a dataset output folder before any work: a new folder, or one that holds only a dataset.

    Raises
    ------
    OutputError
        The path is a file or another non-folder, a symbolic link, an input of the running
        command (the shipped dataset, for one) or a folder holding other files.
    """
    from ..core.targets import check_output_dir

    out = check_output_dir(out_dir, DATASET_ENTRIES)
    if out.is_dir():
        clear_stale_lock(out)  # the lock file of a run killed outright: nobody holds it
    return out


@dataclass(frozen=True, eq=False)
class Dataset:
    """A verified dataset.

    Attributes
    ----------
    arrays : dict of str to ndarray
        The arrays of :data:`ARRAYS` (see the module docstring).
    manifest : dict
    path : Path
        The folder.
    sha256 : str
        SHA-256 of ``dataset.npz`` (verified).
    """

    arrays: dict = field(repr=False)
    manifest: dict = field(repr=False)
    path: Path
    sha256: str

    @property
    def source(self) -> str:
        return str(self.path)

    @property
    def identity(self) -> str:
        """SHA-256 over the values rounded to a stated tolerance (:mod:`workbench.dataset.identity`): the
        same on every CPU, where :attr:`sha256` (the exact bytes) is the same on one machine."""
        return values_identity(self.arrays, ARRAYS)

    @property
    def n_samples(self) -> int:
        return int(self.arrays["duty"].size)

    def ann_inputs(self) -> np.ndarray:
        """(n, 4) inputs ``v_ref, v_out, v_pv, e`` [V]."""
        return np.column_stack([self.arrays[k] for k in ("v_ref", "v_out", "v_pv", "e")])

    def target_duty(self) -> np.ndarray:
        """(n,) optimal duty [-]."""
        return self.arrays["duty"]

    def split(self) -> np.ndarray:
        """(n,) split name per sample: ``"train"``, ``"val"`` or ``"test"``."""
        return np.asarray(SPLITS)[self.arrays["split"]]

    def select(self, split: str) -> dict:
        """The per-sample arrays of one split."""
        if split not in SPLITS:
            raise DatasetMismatch(f"unknown split '{split}'; known: {', '.join(SPLITS)}")
        m = self.arrays["split"] == SPLITS.index(split)
        return {k: self.arrays[k][m] for k in _PER_SAMPLE}

    def trajectory(self, scenario_id: int) -> dict:
        """The per-sample arrays of one trajectory."""
        m = self.arrays["traj"] == scenario_id
        if not np.any(m):
            raise DatasetMismatch(f"no trajectory with scenario id {scenario_id} in {self.path}")
        return {k: self.arrays[k][m] for k in _PER_SAMPLE}


def load_dataset(path: str | os.PathLike) -> Dataset:
    """Read a dataset folder (or its manifest) and verify it against the manifest.

    Raises
    ------
    DatasetMismatch
        Missing files, an incompatible format version, a SHA-256 mismatch, or arrays that differ
        from the manifest.
    """
    p = Path(path)
    folder = p.parent if p.name in (MANIFEST_FILE, DATA_FILE) else p
    mpath, dpath = folder / MANIFEST_FILE, folder / DATA_FILE
    if not mpath.exists() or not dpath.exists():
        raise DatasetMismatch(f"{folder}: no dataset here (need {MANIFEST_FILE} and {DATA_FILE}); "
                              "generate one with `workbench dataset --plan NAME --out DIR`")
    try:
        man = json.loads(mpath.read_text())
    except (OSError, ValueError) as err:
        raise DatasetMismatch(f"{mpath}: unreadable manifest ({err})") from err
    if not isinstance(man, dict) or man.get("format") != DATASET_FORMAT:
        raise DatasetMismatch(f"{mpath}: not a {DATASET_FORMAT} manifest")
    if man.get("format_version") != DATASET_FORMAT_VERSION:
        raise DatasetMismatch(f"{mpath}: incompatible dataset format version {man.get('format_version')!r}; "
                              f"this workbench reads version {DATASET_FORMAT_VERSION}: regenerate it with "
                              "`workbench dataset --plan NAME --out DIR`")
    digest = _sha256(dpath)
    if digest != man.get("sha256"):
        raise DatasetMismatch(f"{dpath}: checksum mismatch (SHA-256 {digest[:16]}..., manifest says "
                              f"{str(man.get('sha256'))[:16]}...): the file is corrupted or not the one "
                              "the manifest describes")
    try:
        with np.load(dpath, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise DatasetMismatch(f"{dpath}: unreadable ({err})") from err
    spec = man.get("arrays", {})
    if set(spec) != set(arrays):
        raise DatasetMismatch(f"{dpath}: arrays {sorted(arrays)} differ from the manifest's {sorted(spec)}")
    for k, s in spec.items():
        if str(arrays[k].dtype) != s["dtype"] or list(arrays[k].shape) != s["shape"]:
            raise DatasetMismatch(f"{dpath}: array '{k}' is {arrays[k].dtype} {arrays[k].shape}, "
                                  f"manifest says {s['dtype']} {tuple(s['shape'])}")
    if FINGERPRINT_KEY in man and (not isinstance(man.get("plant"), dict)
                                   or man[FINGERPRINT_KEY] != _record_fingerprint(man["plant"])):
        raise DatasetMismatch(f"{mpath}: {FINGERPRINT_KEY} differs from the fingerprint of the manifest's plant "
                              "record: the manifest was edited")
    ident = man.get("identity", {}).get("sha256") if isinstance(man.get("identity"), dict) else None
    if ident is not None and ident != values_identity(arrays, ARRAYS):
        raise DatasetMismatch(f"{mpath}: the identity hash of the values differs from the manifest's: the manifest "
                              "was edited or written for other data")
    return Dataset(arrays=arrays, manifest=man, path=folder, sha256=digest)
