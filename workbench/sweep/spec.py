"""What ``workbench sweep`` is asked for (:class:`SweepSpec`) and every check of it before any work.

:func:`check_sweep` checks, before anything is written: the steps (:data:`STEPS`), the output
folder (as the study's: outside the package, ``designs/`` and ``reports/``; new, empty or an
earlier sweep's), the grid file's form (:func:`workbench.sweep.grid.load_grid`), every value as
the converter file would check it, every variant's envelope as the study checks it
(:func:`workbench.pipeline.study.check_study`, :func:`workbench.model.envelope.check_envelope`)
and the Dask scheduler if one is named.  An error is one line naming the parameter, the value
and the allowed range.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..core.errors import OutputError, ParameterError, WorkbenchError
from .grid import SweepGrid, Variant, load_grid

if TYPE_CHECKING:
    from ..model.plant import Plant
    from ..study.requirements import Requirements

__all__ = ["STEPS", "SWEEP_FILE", "SWEEP_ENTRIES", "SweepSpec", "CheckedSweep", "check_sweep", "log"]

#: The step sets a variant can run (:mod:`workbench.sweep.variant`).
STEPS = ("pid", "full")
#: The sweep's record in its folder (also what marks the folder as a sweep's).
SWEEP_FILE = "sweep.json"
#: What a sweep writes into its folder.
SWEEP_ENTRIES = {SWEEP_FILE: "file", "sweep.md": "file", "sweep.png": "file", "variants": "folder",
                 "converters": "folder"}


def log(msg: str) -> None:
    """One progress line of the sweep (an info record of ``workbench.sweep``, ``[sweep HH:MM:SS] msg``)."""
    logging.getLogger("workbench.sweep").info("[sweep %s] %s", time.strftime("%H:%M:%S"), msg)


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
class CheckedSweep:
    """A sweep whose every input was checked (:func:`check_sweep`), before anything is written.

    Attributes
    ----------
    grid : SweepGrid
    base : Plant
        The base plant (with the grid file's overrides).
    variants : tuple of Variant
        The grid's variants, in its order.
    plants : dict
        ``{variant name: its Plant}`` (the base plant with the variant's converter).
    out : Path
        The sweep's folder, resolved.
    requirements : Requirements
        What the scenarios are judged on.
    """

    grid: SweepGrid
    base: Plant
    variants: tuple[Variant, ...]
    plants: dict[str, Plant]
    out: Path
    requirements: Requirements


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


def check_sweep(spec: SweepSpec) -> CheckedSweep:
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
        log(f"checking the {len(variants)} variants (converter limits, envelope, folders) ...")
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
    return CheckedSweep(grid, base, tuple(variants), plants, out, req)
