"""``workbench sweep``: a small grid of converter values, each run as an independent study, and their comparison.

The first step towards choosing components with the controller in the loop: every variant of
the converter gets its own PID design over the plant's envelope, and the variants are compared on
what the designed loop achieves (margins over the envelope, settling on the paper's scenarios,
efficiency at the nominal point), not on the open-loop plant alone.

The grid file (TOML) names the base plant and a few converter parameters (the keys of a converter
file: ``L1``, ``Co``, ``f_sw``, ``r_L1``, ``esr_Co``, ``d_max``, ...), each with its values and a unit::

    [sweep]                          # optional
    plant = "default"                # base plant: a name in models/plants or a path
    converter = "hgbc_paper"         # optional: the converter the grid edits (else the plant's)

    [grid]
    L1 = { values = [1.5, 3.0], unit = "mH" }
    Co_uF = [130.0, 260.0, 520.0]    # shorthand: the unit after the last underscore

``[sweep]`` may also name ``module`` and ``load`` (overrides of the plant's, as ``workbench study``
takes them); a relative path there is taken from the grid file's folder.  The grid is full
factorial (here 2 x 3 = 6 variants) and bounded (:data:`MAX_VARIANTS`).  Before anything is
written (:func:`check_sweep`) every value is checked as the converter file would check it, every
variant's envelope as the study checks it (:func:`workbench.model.envelope.check_envelope`), and
the output folder as the study's; an error is one line naming the parameter, the value and the
allowed range.

Each variant is the base converter with the grid's values: its converter file is written to
``DIR/converters/NAME.toml`` and it runs as an independent study whose folder is
``DIR/variants/NAME/`` (:mod:`workbench.pipeline.study`: ``study.json``, ``plant/`` with the
converter file, ``designs/pid_spec.toml`` mapped onto the plant's envelope).  The variants go
through the executor (:func:`workbench.core.executor.make_executor`: in this process,
``workers`` local processes, or the workers of a Dask cluster at ``scheduler``, which must see
``DIR`` at the same path); a finished variant records its result in
``DIR/variants/NAME/sweep/result.json`` with the key of everything it depends on (plant, steps,
requirements, code), and a rerun skips it.  The steps (:data:`STEPS`):

``pid``
    The PID designed over the plant's envelope (:func:`workbench.tuning.pid_design.design_pid`
    on the study's specification, with its PV-voltage guard), its independent margins on the
    design and validation grids, then :func:`variant_metrics`.  A few minutes per variant at full
    size (the full design grid: about 90 s), about 15 s with ``fast`` (the fast study's 2 x 2 grid).
``full``
    The whole study (:func:`workbench.pipeline.run.run_report`: designs, dataset, networks,
    scenarios, envelope searches and the study's report in the variant's folder; an hour per
    variant, a few minutes with ``fast``), then :func:`variant_metrics` on the study's PID.

Then ``DIR/sweep.json`` (every number), ``DIR/sweep.md`` (the comparison table, one row per
variant) and ``DIR/sweep.png`` (the key metrics against the swept values) are written
(:func:`write_outputs`); the table is rewritten as each variant finishes, so an interrupted sweep
leaves the table of what it finished.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import ModelFileError, OutputError, ParameterError, WorkbenchError
from ..core.io import atomic_savefig, atomic_write_json, atomic_write_text
from ..model.plant import ConverterParams
from ..pipeline.cache import files_fingerprint, step_key

__all__ = ["MAX_VARIANTS", "STEPS", "PAPER_SCENARIOS", "GridParameter", "Variant", "SweepGrid", "SweepSpec",
           "load_grid", "check_sweep", "converter_text", "run_sweep", "run_variant", "variant_metrics",
           "nominal_point", "write_outputs"]

#: Most variants a grid may have (three parameters at three values each).
MAX_VARIANTS = 27
#: The step sets a variant can run (see the module docstring).
STEPS = ("pid", "full")
#: The scenarios every variant's PID runs on the switched simulation.
PAPER_SCENARIOS = ("paper-a", "paper-b", "paper-c", "paper-d")
#: The sweep's record in its folder (also what marks the folder as a sweep's).
SWEEP_FILE = "sweep.json"
#: What a sweep writes into its folder.
SWEEP_ENTRIES = {SWEEP_FILE: "file", "sweep.md": "file", "sweep.png": "file", "variants": "folder",
                 "converters": "folder"}
#: The closed loop at the nominal point: run length and the tail the efficiency is measured over [s].
NOMINAL_RUN_S, NOMINAL_WINDOW_S = 0.05, 0.02
#: Relative tolerance of the margin-spec verdict (the design holds its constraints to ~1e-9).
SPEC_TOLERANCE = 1e-6

_UNITS = ConverterParams._UNITS  # parameter -> SI unit, the keys of a converter file


def _log(msg: str) -> None:
    print(f"[sweep {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------
# the grid
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class GridParameter:
    """One swept converter parameter.

    Attributes
    ----------
    name : str
        The converter file's key (``L1``, ``Co``, ...).
    unit : str
        The unit the grid file gave (``mH``).
    values : tuple of float
        The values in that unit.
    si : tuple of float
        The same in SI units (as the converter file's loader converts them).
    """

    name: str
    unit: str
    values: tuple
    si: tuple

    def label(self, k: int) -> str:
        """``name = value unit`` of the ``k``-th value."""
        return f"{self.name} = {self.values[k]:g}{'' if self.unit == '1' else ' ' + self.unit}"

    @property
    def axis(self) -> str:
        """``name [unit]``, for tables and plots."""
        return f"{self.name} [{self.unit}]" if self.unit != "1" else self.name


@dataclass(frozen=True)
class Variant:
    """One point of the grid.

    Attributes
    ----------
    name : str
        Folder name (``L1-1.5mH_Co-130uF``).
    index : tuple of int
        Index of each parameter's value.
    values : dict
        ``{parameter: SI value}``.
    """

    name: str
    index: tuple
    values: dict


@dataclass(frozen=True)
class SweepGrid:
    """A parsed grid file.

    Attributes
    ----------
    path : Path
        The grid file.
    plant : str
        The base plant (a name or a resolved path).
    module, converter, load : str or None
        Overrides of the plant's module, converter and load (names or resolved paths).
    parameters : tuple of GridParameter
    description : str
    sha256 : str
        SHA-256 of the grid file's bytes.
    """

    path: Path
    plant: str
    module: str | None
    converter: str | None
    load: str | None
    parameters: tuple
    description: str
    sha256: str

    def variants(self) -> list[Variant]:
        """The full-factorial variants, in the order of the file's parameters and values."""
        out = []
        for idx in itertools.product(*(range(len(p.values)) for p in self.parameters)):
            name = "_".join(_safe(f"{p.name}-{p.values[k]:.10g}{'' if p.unit == '1' else p.unit}")
                            for p, k in zip(self.parameters, idx))
            out.append(Variant(name, tuple(idx), {p.name: p.si[k] for p, k in zip(self.parameters, idx)}))
        return out

    def to_dict(self) -> dict:
        return {"file": str(self.path), "sha256": self.sha256, "description": self.description,
                "plant": self.plant, "module": self.module, "converter": self.converter, "load": self.load,
                "parameters": [{"name": p.name, "unit": p.unit, "values": list(p.values), "si": list(p.si),
                                "si_unit": _UNITS[p.name]} for p in self.parameters]}


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]", "_", text.replace("µ", "u"))


def _resolve(value, key: str, where: str, folder: Path) -> str | None:
    """A ``[sweep]`` name or path: a path with a folder part or a suffix is taken from the grid file's folder."""
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise ModelFileError(f"{where} [sweep] {key} = {value!r}: give a name (see models/) or a path to a TOML file")
    p = Path(value)
    if (p.suffix or os.sep in value) and not p.is_absolute():
        return str((folder / p).resolve())
    return value


def _parameter(key: str, raw, where: str) -> GridParameter:
    from ..model.files import to_si

    allowed = ", ".join(_UNITS)
    if key in _UNITS:
        name = key
        if isinstance(raw, dict):
            extra = sorted(set(raw) - {"values", "unit", "source"})
            if extra or "values" not in raw or "unit" not in raw:
                raise ModelFileError(f"{where} [grid] {key}: expected {{ values = [...], unit = \"...\" }}"
                                     + (f", unknown field(s) {', '.join(extra)}" if extra else ""))
            values, unit = raw["values"], raw["unit"]
        elif _UNITS[key] == "1":
            values, unit = raw, "1"
        else:
            raise ModelFileError(f"{where} [grid] {key}: give the unit: {key} = {{ values = [...], unit = "
                                 f"\"{_UNITS[key]}\" }} or {key}_{_UNITS[key]} = [...]")
    else:
        name = unit = None
        for i in [m.start() for m in re.finditer("_", key)][::-1]:
            if key[:i] in _UNITS:
                name, unit = key[:i], key[i + 1:]
                break
        if name is None:
            raise ModelFileError(f"{where} [grid]: unknown parameter '{key}'; allowed: {allowed} "
                                 "(with the unit in a table or after an underscore: L1_mH)")
        values = raw
    if not isinstance(unit, str):
        raise ModelFileError(f"{where} [grid] {key}: the unit must be a string, got {unit!r}")
    try:
        si_unit, factor = to_si(unit)
    except KeyError:
        raise ModelFileError(f"{where} [grid] {key}: unknown unit '{unit}'; {name} is in {_UNITS[name]}") from None
    if si_unit != _UNITS[name]:
        raise ModelFileError(f"{where} [grid] {key}: unit '{unit}' is not convertible to '{_UNITS[name]}' ({name})")
    if not isinstance(values, list) or not values:
        raise ModelFileError(f"{where} [grid] {key}: expected a non-empty list of values, got {values!r}")
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ModelFileError(f"{where} [grid] {key}: value {v!r} is not a finite number")
    si = tuple(float(v) * factor for v in values)  # as the converter file's loader converts them
    if len(set(si)) != len(si) or len({f"{float(v):.10g}" for v in values}) != len(values):
        raise ModelFileError(f"{where} [grid] {key}: the values {values} repeat one; allowed distinct values "
                             "(differing within 10 significant digits)")
    return GridParameter(name, unit, tuple(float(v) for v in values), si)


def load_grid(path) -> SweepGrid:
    """Read and check a grid file's format (the values' ranges are checked by :func:`check_sweep`).

    Parameters
    ----------
    path : path-like
        The grid file (TOML).

    Returns
    -------
    SweepGrid

    Raises
    ------
    ModelFileError
        A missing or malformed file, an unknown table, key or parameter, a unit that does not
        convert, a value that is not a finite number, a repeated value, or more than
        :data:`MAX_VARIANTS` variants (one line naming the file and the key).
    """
    from ..model.files import read_toml

    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"grid file not found: {path}" if not p.exists() else f"grid file {path} is not a regular file")
    data = read_toml(p)
    where = str(path)
    unknown = sorted(set(data) - {"meta", "sweep", "grid"})
    if unknown:
        raise ModelFileError(f"{where}: unknown table(s) {', '.join(unknown)}; allowed: meta, sweep, grid")
    sweep = data.get("sweep", {})
    if not isinstance(sweep, dict):
        raise ModelFileError(f"{where}: [sweep] must be a table")
    bad = sorted(set(sweep) - {"plant", "module", "converter", "load"})
    if bad:
        raise ModelFileError(f"{where} [sweep]: unknown key(s) {', '.join(bad)}; allowed: plant, module, converter, load")
    grid = data.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise ModelFileError(f"{where}: missing table [grid] (the swept parameters, e.g. L1 = {{ values = [1.5, 3.0], "
                             "unit = \"mH\" }})")
    params = [_parameter(k, v, where) for k, v in grid.items()]
    names = [q.name for q in params]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ModelFileError(f"{where} [grid]: parameter(s) {', '.join(twice)} given twice")
    n = math.prod(len(q.values) for q in params)
    if n > MAX_VARIANTS:
        raise ParameterError(f"{where} [grid]: {' x '.join(str(len(q.values)) for q in params)} = {n} variants is "
                             f"too many: allowed at most {MAX_VARIANTS} (each variant is a study of its own)")
    folder = p.resolve().parent
    meta = data.get("meta", {}) if isinstance(data.get("meta"), dict) else {}
    return SweepGrid(path=p, plant=_resolve(sweep.get("plant", "default"), "plant", where, folder),
                     module=_resolve(sweep.get("module"), "module", where, folder),
                     converter=_resolve(sweep.get("converter"), "converter", where, folder),
                     load=_resolve(sweep.get("load"), "load", where, folder),
                     parameters=tuple(params), description=str(meta.get("description", "")),
                     sha256=hashlib.sha256(p.read_bytes()).hexdigest())


# ---------------------------------------------------------------------------------------------
# the checks, before anything is written
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepSpec:
    """What ``workbench sweep`` was asked for.

    Attributes
    ----------
    grid : Path
        The grid file.
    out : Path
        The sweep's folder ``DIR``.
    steps : str
        One of :data:`STEPS`.
    fast : bool
        Toy sizes: the fast study's 2 x 2 PID grid (``pid``), the study's ``--fast`` (``full``).
    workers : int, optional
        Variants run at once in local worker processes (default 1: one after the other here).
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``): the variants run on that
        cluster's workers (as many at once as it has threads) instead of local processes.  The
        workers must see the sweep's folder at the same path (a shared file system) and have the
        workbench installed.
    requirements : str, optional
        Requirements file the scenarios are judged on (default the shipped one).
    force : bool
        Ignore the finished variants and cached steps.
    """

    grid: Path
    out: Path
    steps: str = "pid"
    fast: bool = False
    workers: int | None = None
    scheduler: str | None = None
    requirements: str | None = None
    force: bool = False


@dataclass(frozen=True)
class _Checked:
    grid: SweepGrid
    base: object  # the base Plant
    variants: list
    plants: dict  # variant name -> Plant
    out: Path
    requirements: object


def _check_folder(out: Path) -> Path:
    from ..core.targets import check_output_dir
    from ..pipeline.places import check_outside_repository

    real = check_outside_repository(out)
    entries = {}
    if real.is_dir() and any(real.iterdir()):
        try:
            rec = json.loads((real / SWEEP_FILE).read_text(encoding="utf-8"))
            ok = rec.get("generated_by") == "workbench sweep"
        except (OSError, ValueError, AttributeError):
            ok = False
        if not ok:
            raise OutputError(f"--out {out} exists and is not the folder of an earlier sweep (no readable {SWEEP_FILE}): "
                              "allowed a new folder, an empty one or the folder of an earlier sweep")
        entries = {e.name: ("folder" if e.is_dir() else "file") for e in os.scandir(real)}  # as the study's
    check_output_dir(out, {**entries, **SWEEP_ENTRIES})
    return real


def _prefixed(err: WorkbenchError, where: str) -> WorkbenchError:
    """The same error (its class, where it takes a message alone) with ``where`` before its first line."""
    msg = f"{where}: {str(err).splitlines()[0] if str(err) else type(err).__name__}"
    try:
        return type(err)(msg)
    except TypeError:
        return WorkbenchError(msg)


def check_sweep(spec: SweepSpec) -> _Checked:
    """Every check of a sweep before any work or output (see the module docstring).

    Raises
    ------
    workbench.core.errors.WorkbenchError
        One line: the grid file's key, value and allowed range; the variant and its envelope; or
        the output folder.
    """
    from ..model.plant import load_plant
    from ..pipeline.study import StudySpec, check_study
    from ..study.requirements import load_requirements

    if spec.steps not in STEPS:
        raise ParameterError(f"--steps {spec.steps!r} is unknown; allowed: {', '.join(STEPS)}")
    out = _check_folder(Path(spec.out))
    grid = load_grid(spec.grid)
    try:
        base = load_plant(grid.plant, pv_module=grid.module, converter=grid.converter, load=grid.load)
    except WorkbenchError as err:
        raise _prefixed(err, f"{spec.grid} [sweep]") from None
    req = load_requirements(spec.requirements)
    where = f"{spec.grid} [grid]"
    conv = base.converter
    for p in grid.parameters:  # each value alone, as the converter file would take it
        for v, si in zip(p.values, p.si):
            try:
                dataclasses.replace(conv, **{p.name: si})
            except ParameterError as err:
                raise ParameterError(f"{where} {p.name} = {v:g}{'' if p.unit == '1' else ' ' + p.unit}: {err}") from None
    variants = grid.variants()
    plants = {}
    if len(variants) > 3:
        _log(f"checking the {len(variants)} variants (converter limits, envelope, folders) ...")
    for var in variants:
        try:
            c = dataclasses.replace(conv, name=var.name, **var.values)
        except ParameterError as err:
            raise ParameterError(f"{where} variant {var.name}: {err}") from None
        plant = dataclasses.replace(base, converter=c)
        try:
            check_study(StudySpec(out=out / "variants" / var.name), plant)
        except WorkbenchError as err:
            raise _prefixed(err, f"{where} variant {var.name}") from None
        plants[var.name] = plant
    from ..core.executor import check_scheduler

    check_scheduler(spec.scheduler)
    return _Checked(grid, base, variants, plants, out, req)


# ---------------------------------------------------------------------------------------------
# one variant
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Task:
    """What a worker needs to run one variant (plain data: it is pickled for worker processes)."""

    name: str
    folder: str
    plant_file: str
    pid_spec: str
    steps: str
    fast: bool
    requirements: str | None
    key: str
    force: bool
    report: object = None  # the study's ReportConfig (steps "full")


def converter_text(base_file: Path, variant: Variant, grid: SweepGrid) -> str:
    """The variant's converter file: the base file with the grid's values (in the grid's units).

    Parameters
    ----------
    base_file : Path
        The base converter file.
    variant : Variant
    grid : SweepGrid

    Returns
    -------
    str
        TOML text (:func:`workbench.core.tomlwrite.dumps`).
    """
    from ..core.tomlwrite import dumps
    from ..model.files import read_toml

    doc = read_toml(base_file)
    by_name = {p.name: p for p in grid.parameters}
    for table in ("components", "parasitics", "limits"):
        for key in list(doc.get(table, {})):
            if key in variant.values:
                p = by_name[key]
                old = doc[table][key]
                doc[table][key] = {"value": p.values[variant.index[grid.parameters.index(p)]], "unit": p.unit,
                                   "source": f"workbench sweep {grid.path.name} (base {base_file.stem}: "
                                             f"{old.get('value')} {old.get('unit')})"}
    missing = [k for k in variant.values if not any(k in doc.get(t, {}) for t in ("components", "parasitics", "limits"))]
    for key in missing:  # an optional key the base file leaves out
        p = by_name[key]
        table = "components" if key in ("L1", "L2", "L3", "Cin", "C1", "Co", "f_sw") else (
            "limits" if key in ("d_min", "d_max", "v_out_max") else "parasitics")
        doc.setdefault(table, {})[key] = {"value": p.values[variant.index[grid.parameters.index(p)]], "unit": p.unit,
                                          "source": f"workbench sweep {grid.path.name}"}
    meta = dict(doc.get("meta", {}))
    meta["name"] = variant.name
    meta["description"] = (f"{base_file.stem} with " + ", ".join(p.label(k) for p, k in zip(grid.parameters, variant.index))
                           + " (workbench sweep)")
    doc = {"meta": meta, **{k: v for k, v in doc.items() if k != "meta"}}
    return dumps(doc, header=f"Variant {variant.name} of the sweep {grid.path.name}: converter {base_file.stem} "
                             "with the grid's values.")


def _design(plant, spec_path: Path, folder: Path, force: bool) -> tuple[Path, Path]:
    """The PID over the plant's envelope with its guard: ``sweep/pid_gains.json`` and ``sweep/pid_margins.json``
    (the keys of the study's ``pid/margins.json`` the metrics read), cached in the variant's step cache."""
    from ..model.fingerprint import plant_fingerprint
    from ..pipeline.cache import StepCache
    from ..tuning.gains_file import write_gains_file
    from ..tuning.pid_design import design_guard, design_pid, load_spec

    gains, margins = folder / "sweep" / "pid_gains.json", folder / "sweep" / "pid_margins.json"
    cache = StepCache(folder / ".cache")
    key = step_key("sweep-pid", {"plant": plant_fingerprint(plant), "spec": files_fingerprint([spec_path])})
    done = cache.get("sweep-pid", key)
    if done is not None and not force and gains.exists() and margins.exists():
        _log(f"{folder.name}: PID design unchanged, reused ({done['elapsed_s']:.1f} s when made)")
        return gains, margins
    _log(f"{folder.name}: designing the PID over the envelope ...")
    t0 = time.perf_counter()
    spec = load_spec(spec_path)
    design = design_pid(plant, spec)
    guard, guard_worst = design_guard(plant, spec)
    summary = design.summary()
    worst = {k: v for k, v in summary.items() if k.startswith(("worst", "all_", "slowest", "n_points"))}
    write_gains_file(gains, {"generated_by": "workbench sweep", "plant": plant.name, "spec": spec.to_dict(),
                             "pid": {"gains": design.gains.to_dict(), "pv_guard": guard.to_dict(), "worst": worst,
                                     "validation_worst": summary.get("validation")}}, plant=plant)
    atomic_write_json(margins, {
        "spec": spec.to_dict(),
        "pid": {"gains": design.gains.to_dict(), "pv_guard": guard.to_dict(), "worst": design.table.worst(),
                "validation_worst": design.validation.worst() if design.validation else None,
                "binding": [str(b) for b in design.binding], "refinements": design.refinements,
                "table": design.table.to_dict()["rows"]},
        "guard": guard_worst})
    rec = {"elapsed_s": time.perf_counter() - t0}
    cache.put("sweep-pid", key, rec)
    _log(f"{folder.name}: PID designed in {rec['elapsed_s']:.1f} s")
    return gains, margins


def _margins_summary(margins_file: Path) -> dict:
    """Worst margins over the design and validation grids, and the spec's verdict (a margin written as
    null, an infinite one, counts as met)."""
    m = json.loads(Path(margins_file).read_text())
    spec = m["spec"]["margins"]
    grids = [w for w in (m["pid"]["worst"], m["pid"].get("validation_worst")) if w]
    out = {"gains": m["pid"]["gains"], "spec": spec, "n_points": sum(int(w["n_points"]) for w in grids),
           "all_stable": all(bool(w["all_stable"]) for w in grids)}
    cross = [float(w["slowest_crossover_rad_s"]) for w in grids if w.get("slowest_crossover_rad_s") is not None]
    out["slowest_crossover_hz"] = min(cross) / (2 * math.pi) if cross else None
    for k, f in (("worst_phase_margin_deg", min), ("worst_gain_margin_db", min), ("worst_ms", max), ("worst_mt", max)):
        have = [w for w in grids if w.get(k) is not None]
        w = f(have, key=lambda g: float(g[k])) if have else None
        out[k], out[k + "_at"] = (float(w[k]), w.get(k + "_at")) if w else (None, None)
    tol = 1 + SPEC_TOLERANCE
    pm, gm, ms, mt = (out[k] for k in ("worst_phase_margin_deg", "worst_gain_margin_db", "worst_ms", "worst_mt"))
    out["spec_met"] = bool(out["all_stable"] and (pm is None or pm * tol >= spec["pm_min_deg"])
                           and (gm is None or gm * tol >= spec["gm_min_db"])
                           and ms is not None and ms <= spec["ms_max"] * tol
                           and (spec.get("mt_max") is None or (mt is not None and mt <= spec["mt_max"] * tol)))
    return out


def nominal_point(plant) -> tuple[float, float]:
    """The nominal point ``(irradiance [W/m2], reference [V])``: 1000 W/m2 and 250 V (the paper's) where the
    plant's envelope holds them, else the envelope's highest irradiance and middle reference (as the study's
    frequency-response check)."""
    e = plant.load
    g = 1000.0 if e.irradiance_min <= 1000.0 <= e.irradiance_max else e.irradiance_max
    v = 250.0 if e.v_ref_min <= 250.0 <= e.v_ref_max else 0.5 * (e.v_ref_min + e.v_ref_max)
    return g, v


def _scenarios(plant, gains: Path, req) -> dict:
    """The paper's scenarios with the variant's PID on the switched simulation, judged on the requirements."""
    from ..study.cases import segment_margins
    from ..study.verify import verify

    per, settling, overshoot, violations, worst = {}, [], [], {}, None
    for scn in PAPER_SCENARIOS:
        v = verify(plant, scn, "pid", controller_options={"path": gains})
        p = v.result.period
        t = p.t_s + 0.5 * v.result.t_sw
        segs = []
        for k, verdict in enumerate(v.segments):
            m = verdict.metrics
            where = f"{scn} #{k + 1}"
            d = {"segment": k + 1, "v_ref_V": m.v_ref_V, "irradiance_W_m2": m.irradiance_W_m2, "feasible": m.feasible,
                 "settling_time_s": m.settling_time_s, "settled": m.settled, "overshoot_pct": m.overshoot_pct,
                 "steady_state_error_V": m.steady_state_error_V}
            if m.feasible:  # a power-limited segment has no settling time to compare (judged on its hold)
                settling.append((m.settling_time_s if m.settled else None, where))
                overshoot.append((m.overshoot_pct, where))
            if not (v.scenario.start == "steady" and k == 0):  # a steady lead-in is the initial condition
                tail = (t >= m.t_end_s - 0.1 * (m.t_end_s - m.t_start_s)) & (t <= m.t_end_s)
                R = v.scenario.segments[k].load_ohm or plant.load.R_load
                sm = segment_margins(plant, verdict, float(np.mean(p.v_out[tail])), req, v.scenario.temperature_C, R)
                d["margins"] = {name: float(val) for name, (val, _info) in sm.items()}
                for name, (val, _info) in sm.items():
                    val = float(val) if math.isfinite(val) else -1e3
                    if val < 0:
                        violations[name] = violations.get(name, 0) + 1
                    if worst is None or val < worst[0]:
                        worst = (val, name, where)
            segs.append(d)
        per[scn] = {"wall_s": v.wall_s, "segments": segs}
        _log(f"{plant.converter.name}: {scn} in {v.wall_s:.1f} s on the switched simulation")
    unsettled = [w for ts, w in settling if ts is None]
    if unsettled:
        ts = (None, unsettled[0])
    else:
        ts = max(settling, default=(None, None))
    ov = max(overshoot, default=(None, None))
    return {"worst_settling_s": ts[0], "worst_settling_at": ts[1], "all_settled": not unsettled,
            "unsettled": unsettled, "worst_overshoot_pct": ov[0], "worst_overshoot_at": ov[1],
            "requirements_held": not violations, "violations": violations,
            "worst_margin": worst[0] if worst else None, "worst_requirement": worst[1] if worst else None,
            "worst_margin_at": worst[2] if worst else None, "requirements": req.to_dict(), "scenarios": per}


def _nominal(plant, gains: Path) -> dict:
    """Efficiency and ripple at the nominal point with the PID in the loop (switched simulation), and the
    averaged plant's linearisation there."""
    from ..model.linear import linearise
    from ..sim.switched import simulate
    from ..study.registry import make_controller

    G, V = nominal_point(plant)
    lin = linearise(plant, G, V)
    op = lin.op
    poles = [complex(z) for z in lin.poles]
    cplx = [z for z in poles if z.imag > 1.0]
    res_pole = min(cplx, key=lambda z: -z.real / abs(z)) if cplx else None
    rhp = [complex(z) for z in lin.zeros() if z.real > 0]
    out = {"irradiance_W_m2": G, "v_ref_V": V, "R_load_ohm": plant.load.R_load, "temperature_C": plant.load.temperature_C,
           "feasible": op.feasible, "reason": op.reason, "duty_averaged": op.duty,
           "efficiency_averaged": op.efficiency if op.feasible else None,
           "resonance_hz": abs(res_pole) / (2 * math.pi) if res_pole else None,
           "resonance_damping": -res_pole.real / abs(res_pole) if res_pole else None,
           "rhp_zero_hz": min(abs(z) for z in rhp) / (2 * math.pi) if rhp else None}
    if not op.feasible:
        out.update({"efficiency_switched": None, "note": f"the nominal point is not feasible ({op.reason})"})
        return out
    c = plant.converter
    duty0 = min(max(op.duty, c.d_min), c.d_max)
    ctrl = make_controller("pid", plant, path=gains)
    res = simulate(plant, ctrl, t_end=NOMINAL_RUN_S, irradiance=G, v_ref=V, x0="pss", duty0=duty0,
                   thin_raw_before=NOMINAL_RUN_S - NOMINAL_WINDOW_S)
    per = res.period
    k = per.t_s >= res.t_end_s - NOMINAL_WINDOW_S - 1e-12
    p_out = float(np.mean(per.v_out[k] ** 2 / per.load_ohm[k]))
    p_pv = float(np.mean(per.v_pv[k] * per.i_pv[k]))
    raw = res.t >= per.t_s[k][0]
    starts = per.t_s[k]
    cut = np.searchsorted(res.t[raw], starts[1:])
    v_pp = [float(np.ptp(s)) for s in np.split(res.v_out[raw], cut) if s.size > 1]
    i_pp = [float(np.ptp(s)) for s in np.split(res.state("i_L1")[raw], cut) if s.size > 1]
    out.update({"efficiency_switched": p_out / p_pv, "p_out_W": p_out, "p_pv_W": p_pv,
                "v_out_mean_V": float(np.mean(per.v_out[k])), "duty_mean": float(np.mean(per.duty[k])),
                "v_out_ripple_pp_V": max(v_pp), "i_L1_ripple_pp_A": max(i_pp),
                "window_s": NOMINAL_WINDOW_S, "run_s": NOMINAL_RUN_S, "devices": plant.devices})
    return out


def variant_metrics(plant, gains: Path, margins: Path, requirements) -> dict:
    """What the sweep compares for one variant, every number computed here or read from the design's files.

    Parameters
    ----------
    plant : Plant
        The variant's plant (loaded from its study folder).
    gains : Path
        Its PID gains file.
    margins : Path
        Its margins file (the study's ``pid/margins.json`` or the sweep's ``sweep/pid_margins.json``).
    requirements : Requirements
        What the scenarios are judged on.

    Returns
    -------
    dict
        ``pid``: the gains, the worst phase margin, gain margin, Ms and Mt over the design and
        validation grids and whether they meet the specification; ``scenarios``: the worst settling
        time and overshoot over the paper's scenarios (the switched simulation) and the
        requirements' verdict; ``nominal``: the efficiency at the nominal point from the switched
        simulation with the PID in the loop (products of period averages over the last
        :data:`NOMINAL_WINDOW_S`), the output-voltage and ``L1``-current ripple there, and the
        resonance and right-half-plane zero of the averaged plant's linearisation.
    """
    return {"pid": _margins_summary(margins), "scenarios": _scenarios(plant, gains, requirements),
            "nominal": _nominal(plant, gains)}


def _falsify_summaries(folder: Path) -> dict:
    out = {}
    for p in sorted((folder / "falsify").glob("*/summary.json")):
        s = json.loads(p.read_text())
        worst = [w["margin"] for w in (s.get("worst") or {}).values() if isinstance(w, dict) and w.get("margin") is not None]
        out[p.parent.name] = {"cases": s.get("cases"), "cases_with_violation": s.get("cases_with_violation"),
                              "worst_margin": min(worst) if worst else None}
    return out


def run_variant(task: _Task) -> dict:
    """Run one variant's steps in its study folder and return its row (also written to ``sweep/result.json``).

    A :class:`~workbench.core.errors.WorkbenchError` of a step (a specification no gains meet, say)
    is recorded in the row (``status = "failed"``) instead of stopping the sweep.
    """
    from ..model.plant import load_plant
    from ..study.requirements import load_requirements

    folder = Path(task.folder)
    t0 = time.perf_counter()
    row = {"variant": task.name, "steps": task.steps, "fast": task.fast, "key": task.key,
           "ran_on": {"host": socket.gethostname(), "process": os.getpid()}}  # a cluster's worker, or this one
    _log(f"{task.name}: {task.steps} steps{' (fast)' if task.fast else ''} in {folder} ...")
    try:
        plant = load_plant(task.plant_file)
        if task.steps == "full":
            from ..pipeline.run import run_report

            gains, margins = folder / "designs" / "pid_gains.json", folder / "pid" / "margins.json"
            try:
                run_report(task.report)
            except WorkbenchError as err:  # a step after the PID's (the networks, say): the PID is still compared
                step = re.match(r"report step '([^']+)' failed", str(err))
                if (step and step.group(1) in ("linearisation", "pid")) or not (gains.exists() and margins.exists()):
                    raise
                row["study_error"] = str(err).splitlines()[0] if str(err) else type(err).__name__
                _log(f"{task.name}: the study stopped ({row['study_error']}); its PID design is compared")
        else:
            gains, margins = _design(plant, Path(task.pid_spec), folder, task.force)
        _log(f"{task.name}: paper scenarios and the nominal point with its PID ...")
        row.update(variant_metrics(plant, gains, margins, load_requirements(task.requirements)))
        if task.steps == "full":
            row["falsify"] = _falsify_summaries(folder)
        row["status"], row["error"] = "ok", None
    except WorkbenchError as err:
        row["status"], row["error"] = "failed", str(err).splitlines()[0] if str(err) else type(err).__name__
        _log(f"{task.name}: failed: {row['error']}")
    row["elapsed_s"] = time.perf_counter() - t0
    atomic_write_json(folder / "sweep" / "result.json", row)
    return row


# ---------------------------------------------------------------------------------------------
# the sweep
# ---------------------------------------------------------------------------------------------

def _variant_key(plant, spec: SweepSpec, req) -> str:
    from ..model.fingerprint import plant_fingerprint

    return step_key("sweep-variant", {"plant": plant_fingerprint(plant), "steps": spec.steps, "fast": spec.fast,
                                      "requirements": req.to_dict(), "scenarios": list(PAPER_SCENARIOS),
                                      "nominal": [NOMINAL_RUN_S, NOMINAL_WINDOW_S]})


def _earlier(folder: Path, key: str) -> dict | None:
    try:
        row = json.loads((folder / "sweep" / "result.json").read_text())
    except (OSError, ValueError):
        return None
    # a failed variant runs again (its steps' caches keep what it finished)
    return row if isinstance(row, dict) and row.get("key") == key and row.get("status") == "ok" else None


def run_sweep(spec: SweepSpec) -> Path:
    """Check, prepare and run a sweep (see the module docstring); returns ``DIR/sweep.md``.

    Parameters
    ----------
    spec : SweepSpec

    Returns
    -------
    Path
        ``DIR/sweep.md``; ``DIR/sweep.json`` and ``DIR/sweep.png`` beside it.
    """
    from ..core.executor import make_executor
    from ..model.files import find_model_file
    from ..model.fingerprint import plant_description

    t0 = time.perf_counter()
    chk = check_sweep(spec)  # every check before anything is written
    out, grid = chk.out, chk.grid
    base_conv_file = find_model_file("converters", grid.converter or _plant_table(grid.plant)["converter"])
    record = {"generated_by": "workbench sweep", "grid": grid.to_dict(), "base_plant": plant_description(chk.base),
              "base_converter_file": str(base_conv_file), "base_converter": chk.base.converter.to_dict(),
              "steps": spec.steps, "fast": spec.fast, "requirements_file": spec.requirements,
              "variants": [v.name for v in chk.variants]}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / SWEEP_FILE, {**record, "status": "running", "rows": []})
    rows: dict[str, dict] = {}
    workers = max(1, min(int(spec.workers or 1), len(chk.variants)))
    inner = 1 if (workers > 1 or spec.scheduler) else None  # the variants run side by side: each one serially

    def finished(k, row):
        rows[row["variant"]] = row
        _log(f"[{len(rows)}/{len(chk.variants)}] {row['variant']}: {_one_line(row)} ({row['elapsed_s']:.0f} s)")
        write_outputs(out, record, chk, rows, plot=False, status="running")

    status = "interrupted"
    try:
        tasks = _prepare(spec, chk, base_conv_file, rows, inner)
        where = f"on the Dask cluster at {spec.scheduler}" if spec.scheduler else f"{workers} at a time"
        _log(f"{len(chk.variants)} variant(s): {len(rows)} finished earlier, {len(tasks)} to run "
             f"({spec.steps} steps{', fast' if spec.fast else ''}, {where})")
        if tasks:
            ex = make_executor(workers, spec.scheduler)
            try:
                ex.map(run_variant, tasks, on_result=finished)
            finally:
                ex.close()
        status = "done"
    except BaseException as err:
        status = "interrupted" if isinstance(err, KeyboardInterrupt) else "stopped by an error"
        raise
    finally:
        record["elapsed_s"] = time.perf_counter() - t0
        path = write_outputs(out, record, chk, rows, plot=status == "done", status=status)
    _log(f"wrote {path} in {record['elapsed_s']:.1f} s")
    return path


def _prepare(spec: SweepSpec, chk: _Checked, base_conv_file: Path, rows: dict, inner: int | None) -> list:
    """Each variant's converter file and study folder; the finished variants' rows go to ``rows``."""
    from ..pipeline.study import StudySpec, prepare_study

    out, grid = chk.out, chk.grid
    tasks = []
    for var in chk.variants:
        plant = chk.plants[var.name]
        folder = out / "variants" / var.name
        key = _variant_key(plant, spec, chk.requirements)
        done = None if spec.force else _earlier(folder, key)
        if done is not None:
            _log(f"{var.name}: finished earlier ({done.get('status')}), reused")
            rows[var.name] = done
            continue
        conv_file = out / "converters" / f"{var.name}.toml"
        text = converter_text(base_conv_file, var, grid)
        if not conv_file.exists() or conv_file.read_text(encoding="utf-8") != text:
            atomic_write_text(conv_file, text)
        cfg = prepare_study(StudySpec(out=folder, plant=grid.plant, module=grid.module, converter=str(conv_file),
                                      load=grid.load, fast=spec.fast, workers=inner,
                                      force=spec.force), plant)
        tasks.append(_Task(var.name, str(folder), str(cfg.plant), str(cfg.pid_spec), spec.steps, spec.fast,
                           spec.requirements, key, spec.force, cfg if spec.steps == "full" else None))
    return tasks


def _plant_table(plant: str) -> dict:
    from ..model.files import find_model_file, read_toml

    return read_toml(find_model_file("plants", plant))["plant"]


# ---------------------------------------------------------------------------------------------
# the comparison
# ---------------------------------------------------------------------------------------------

def _get(row: dict, *keys):
    for k in keys:
        if not isinstance(row, dict):
            return None
        row = row.get(k)
    return row


def _one_line(row: dict) -> str:
    if row.get("status") != "ok":
        return f"failed: {row.get('error')}"
    ts = _get(row, "scenarios", "worst_settling_s")
    return (f"PM {_fmt(_get(row, 'pid', 'worst_phase_margin_deg'))} deg, GM {_fmt(_get(row, 'pid', 'worst_gain_margin_db'))} dB, "
            f"Ms {_fmt(_get(row, 'pid', 'worst_ms'), 1.0, '{:.2f}')}, settling "
            + ("not settled" if ts is None else f"{ts * 1e3:.1f} ms")
            + f", efficiency {_fmt(_get(row, 'nominal', 'efficiency_switched'), 100.0, '{:.2f}')} %"
            + (", requirements held" if _held(row) else ", requirements NOT held"))


def _held(row: dict) -> bool:
    return bool(row.get("status") == "ok" and _get(row, "pid", "spec_met") and _get(row, "scenarios", "requirements_held"))


def _count(params) -> str:
    n = math.prod(len(p.values) for p in params)
    return f"{' x '.join(str(len(p.values)) for p in params)} = {n}" if len(params) > 1 else str(n)


def _fmt(x, scale=1.0, f="{:.1f}") -> str:
    return "–" if x is None else f.format(x * scale)


def _markdown(record: dict, chk: _Checked, rows: dict, status: str) -> str:
    grid = chk.grid
    params = grid.parameters
    base = chk.base.converter
    n_ok = sum(1 for r in rows.values() if r.get("status") == "ok")
    n_fail = sum(1 for r in rows.values() if r.get("status") == "failed")
    steps = {"pid": "the PID designed over the envelope, the paper's scenarios with it and the nominal point",
             "full": "the whole study, then the paper's scenarios with its PID and the nominal point"}[record["steps"]]
    lines = ["# Converter sweep", "",
             f"Generated by `workbench sweep` from `{grid.path}` (SHA-256 {grid.sha256[:12]}): base plant "
             f"{record['base_plant']}, {_count(params)} variant{'s' if len(chk.variants) > 1 else ''} of "
             f"converter `{Path(record['base_converter_file']).stem}`; steps `{record['steps']}`"
             f"{' (fast: toy sizes)' if record['fast'] else ''}: {steps}. "
             f"Every number is read from `sweep.json`, computed by the runs in `variants/`.", ""]
    if grid.description:
        lines += [grid.description, ""]
    if status != "done":
        lines += [f"**Sweep {status}**: {len(rows)} of {len(chk.variants)} variants finished; a rerun of the same command "
                  "resumes it.", ""]
    head = ["variant"] + [p.axis for p in params] + [
        "PID kp [1/V] / ki [1/(V s)]", "worst PM [deg]", "worst GM [dB]", "worst Ms", "margin spec",
        "worst settling [ms] (where)", "worst overshoot [%]", "scenario requirements",
        "efficiency, switched [%]", "v_out ripple [V]", "requirements held"]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 2) + [":---:"]) + "|"]
    for var in chk.variants:
        r = rows.get(var.name)
        vals = [f"{p.values[k]:g}" for p, k in zip(params, var.index)]
        is_base = all(math.isclose(getattr(base, n), v, rel_tol=1e-12) for n, v in var.values.items())
        name = f"`{var.name}`" + (" (base)" if is_base else "") + (" (study incomplete)" if r and r.get("study_error") else "")
        if r is None:
            lines.append("| " + " | ".join([name] + vals + ["pending"] + [""] * (len(head) - len(vals) - 2)) + " |")
            continue
        if r.get("status") != "ok":
            lines.append("| " + " | ".join([name] + vals + [f"failed: {r.get('error')}"]
                                            + [""] * (len(head) - len(vals) - 3) + ["no"]) + " |")
            continue
        pid, scn, nom = r["pid"], r["scenarios"], r["nominal"]
        ts = scn["worst_settling_s"]
        sett = ("not settled" if ts is None else f"{ts * 1e3:.1f}") + f" ({scn['worst_settling_at']})"
        req = "held" if scn["requirements_held"] else ("violated: " + ", ".join(f"{k} x{n}" for k, n in scn["violations"].items())
                                                      + f" (worst {scn['worst_margin_at']})")
        lines.append("| " + " | ".join([name] + vals + [
            f"{pid['gains']['kp']:.4g} / {pid['gains']['ki']:.4g}", _fmt(pid["worst_phase_margin_deg"]),
            _fmt(pid["worst_gain_margin_db"]), _fmt(pid["worst_ms"], 1.0, "{:.3f}"), "met" if pid["spec_met"] else "NOT met",
            sett, _fmt(scn["worst_overshoot_pct"], 1.0, "{:.2f}"), req,
            _fmt(nom.get("efficiency_switched"), 100.0, "{:.2f}"), _fmt(nom.get("v_out_ripple_pp_V"), 1.0, "{:.3f}"),
            "yes" if _held(r) else "no"]) + " |")
    lines += [""]
    ok = [r for r in rows.values() if r.get("status") == "ok"]
    if ok:
        r0 = ok[0]
        spec = r0["pid"]["spec"]
        nom = r0["nominal"]
        req = r0["scenarios"]["requirements"]
        lines += ["## What the columns are", "",
                  f"* **worst PM / GM / Ms**: the smallest phase margin, the smallest gain margin (both directions) and the "
                  f"largest peak sensitivity of the variant's PID over its design and validation grids "
                  f"(`variants/NAME/{'pid/margins.json' if record['steps'] == 'full' else 'sweep/pid_margins.json'}`; "
                  f"{r0['pid']['n_points']} points for the first variant); **margin spec**: PM >= {spec['pm_min_deg']:g} deg, "
                  f"GM >= {spec['gm_min_db']:g} dB, Ms <= {spec['ms_max']:g}"
                  + (f", Mt <= {spec['mt_max']:g}" if spec.get("mt_max") is not None else "") + " and every loop stable.",
                  "* **worst settling, worst overshoot**: over every feasible segment of the paper's scenarios "
                  f"({', '.join(PAPER_SCENARIOS)}; the first segment is the start-up from discharged capacitors) with the "
                  "variant's PID on the switched simulation.",
                  "* **scenario requirements**: every segment judged on the requirements file "
                  f"({req.get('source')}: settling within max({req['settling_time_min'] * 1e3:g} ms, "
                  f"{req['settling_time_factor']:g} x the change's physical bound), overshoot < {req['overshoot_max'] * 100:g} %, "
                  f"steady-state error < {req['steady_state_error_max'] * 100:g} %, no PV collapse, the power-limit hold), "
                  "as `workbench falsify` judges its cases; the count of violating segments per requirement.",
                  f"* **efficiency, switched**: P_out / P_pv at {nom['irradiance_W_m2']:g} W/m2, {nom['v_ref_V']:g} V, "
                  f"{nom['R_load_ohm']:g} ohm, {nom['temperature_C']:g} degC with the PID in the loop on the switched "
                  f"simulation (device level `{nom.get('devices', '?')}`), from the periodic steady state, over the last "
                  f"{NOMINAL_WINDOW_S * 1e3:g} ms of {NOMINAL_RUN_S * 1e3:g} ms (products of period averages); "
                  "**v_out ripple**: the largest peak-to-peak output voltage within one switching period there.",
                  "* **requirements held**: the margin spec met and every scenario requirement held.", ""]
        lines += ["## Nominal point and plant", "",
                  "| variant | efficiency, averaged model [%] | efficiency, switched [%] | i_L1 ripple [A] | "
                  "resonance [Hz] (damping) | RHP zero [Hz] | slowest crossover [Hz] | time [s] |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for var in chk.variants:
            r = rows.get(var.name)
            if not r or r.get("status") != "ok":
                continue
            n = r["nominal"]
            res = "–" if n["resonance_hz"] is None else f"{n['resonance_hz']:.1f} ({n['resonance_damping']:.3f})"
            lines.append(f"| `{var.name}` | {_fmt(n['efficiency_averaged'], 100.0, '{:.2f}')} | "
                         f"{_fmt(n.get('efficiency_switched'), 100.0, '{:.2f}')} | {_fmt(n.get('i_L1_ripple_pp_A'), 1.0, '{:.3f}')} | "
                         f"{res} | {_fmt(n['rhp_zero_hz'], 1.0, '{:.0f}')} | {_fmt(r['pid']['slowest_crossover_hz'])} | "
                         f"{r['elapsed_s']:.0f} |")
        lines += [""]
        fals = [(var.name, rows[var.name]["falsify"]) for var in chk.variants
                if rows.get(var.name, {}).get("falsify")]
        if fals:
            lines += ["## Envelope searches of the studies", "",
                      "| variant | controller | cases | cases violating a requirement | worst margin |", "|---|---|---:|---:|---:|"]
            for name, f in fals:
                for ctrl, s in f.items():
                    lines.append(f"| `{name}` | {ctrl} | {s['cases']} | {s['cases_with_violation']} | "
                                 f"{_fmt(s['worst_margin'], 1.0, '{:.3f}')} |")
            lines += [""]
    if n_fail:
        lines += [f"{n_fail} variant(s) failed; the reason is in the table and in `variants/NAME/sweep/result.json`; "
                  "a rerun runs them again.", ""]
    for var in chk.variants:
        err = rows.get(var.name, {}).get("study_error")
        if err:
            lines += [f"`{var.name}`: the study stopped ({err}); its PID columns are from the study's PID design, "
                      "which had finished.", ""]
    lines += [f"{n_ok} of {len(chk.variants)} variants finished"
              + (f"; the sweep took {record['elapsed_s']:.0f} s (this run)." if "elapsed_s" in record else "."), ""]
    return "\n".join(lines)


def _plot(path: Path, chk: _Checked, rows: dict) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    params = chk.grid.parameters
    ix = max(range(len(params)), key=lambda i: (len(params[i].values), -i))  # most values, first on ties
    px = params[ix]
    others = [i for i in range(len(params)) if i != ix]
    ok = [r for r in rows.values() if r.get("status") == "ok"]
    spec = ok[0]["pid"]["spec"] if ok else {}
    req = ok[0]["scenarios"]["requirements"] if ok else {}
    metrics = (("worst settling [ms]", lambda r: _get(r, "scenarios", "worst_settling_s"), 1e3, None),
               ("worst overshoot [%]", lambda r: _get(r, "scenarios", "worst_overshoot_pct"), 1.0,
                100.0 * req["overshoot_max"] if req.get("overshoot_max") else None),
               ("worst phase margin [deg]", lambda r: _get(r, "pid", "worst_phase_margin_deg"), 1.0, spec.get("pm_min_deg")),
               ("worst gain margin [dB]", lambda r: _get(r, "pid", "worst_gain_margin_db"), 1.0, spec.get("gm_min_db")),
               ("worst Ms", lambda r: _get(r, "pid", "worst_ms"), 1.0, spec.get("ms_max")),
               ("efficiency at the nominal point, switched [%]", lambda r: _get(r, "nominal", "efficiency_switched"), 100.0,
                None))
    fig, axs = plt.subplots(2, 3, figsize=(14, 7.5))
    groups: dict[tuple, list] = {}
    for var in chk.variants:
        groups.setdefault(tuple(var.index[i] for i in others), []).append(var)
    xs = np.array(px.values)
    logx = bool(np.all(xs > 0) and xs.max() / xs.min() > 3.0)
    for key, members in groups.items():
        label = ", ".join(params[i].label(k) for i, k in zip(others, key)) or None
        members = sorted(members, key=lambda v: v.index[ix])
        for ax, (_title, f, scale, _limit) in zip(axs.ravel(), metrics):
            pts = [(px.values[v.index[ix]], f(rows[v.name]) * scale, _held(rows[v.name])) for v in members
                   if rows.get(v.name, {}).get("status") == "ok" and f(rows[v.name]) is not None]
            if not pts:
                continue
            line, = ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", lw=1.2, label=label)
            for x, y, held in pts:
                ax.plot(x, y, "o", color=line.get_color(), mfc=line.get_color() if held else "white", ms=7)
    for ax, (title, _f, _s, limit) in zip(axs.ravel(), metrics):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(px.axis)
        if logx:
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xticks(list(px.values), [f"{v:g}" for v in px.values])  # the swept values themselves
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        if limit is not None:  # the specification's or requirement's limit, in view
            ax.axhline(limit, color="r", lw=0.8, ls="--")
        lo, hi = ax.get_ylim()
        mid, span = 0.5 * (lo + hi), 0.02 * abs(0.5 * (lo + hi))
        if hi - lo < 2 * span:  # a metric the sweep hardly changes is drawn flat, not magnified
            ax.set_ylim(mid - span, mid + span)
        ax.grid(True, which="both", alpha=0.3)
    if others:
        axs[0, 0].legend(fontsize=7)
    fig.suptitle("Converter sweep: each variant with its own PID (filled: requirements held, open: not; dashed: the "
                 "limit); unsettled and failed variants are left out", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=100)
    plt.close(fig)
    return path


def write_outputs(out: Path, record: dict, chk: _Checked, rows: dict, *, plot: bool = True,
                  status: str = "done") -> Path:
    """Write ``sweep.json``, ``sweep.md`` and (with ``plot``) ``sweep.png`` from the variants' rows.

    Returns
    -------
    Path
        ``out/sweep.md``.
    """
    ordered = [rows[v.name] for v in chk.variants if v.name in rows]
    values = {v.name: {p.name: {"value": p.values[k], "unit": p.unit, "si": p.si[k]}
                       for p, k in zip(chk.grid.parameters, v.index)} for v in chk.variants}
    for r in ordered:
        r["values"] = values[r["variant"]]
        r["requirements_held"] = _held(r)
    atomic_write_json(out / SWEEP_FILE, {**record, "status": status, "rows": ordered,
                                        "pending": [v.name for v in chk.variants if v.name not in rows]})
    path = atomic_write_text(out / "sweep.md", _markdown(record, chk, rows, status))
    if plot and any(r.get("status") == "ok" for r in ordered):
        _plot(out / "sweep.png", chk, rows)
    return path
