"""One variant of a sweep, run in its study folder (:func:`run_variant`).

Each variant is the base converter with the grid's values, a study folder ``DIR/variants/NAME/``
(:mod:`workbench.pipeline.study`).  The steps (:data:`workbench.sweep.spec.STEPS`):

``pid``
    The PID designed over the plant's envelope (:func:`workbench.tuning.pid_design.design_pid`
    on the study's specification, with its PV-voltage guard), its independent margins on the
    design and validation grids (:func:`design_variant_pid`), then
    :func:`workbench.sweep.metrics.variant_metrics`.  A few minutes per variant at full size (the
    full design grid: about 90 s), about 15 s with ``fast`` (the fast study's 2 x 2 grid).
``full``
    The whole study (:func:`workbench.pipeline.run.run_report`: designs, dataset, networks,
    scenarios, envelope searches and the study's report in the variant's folder; an hour per
    variant, a few minutes with ``fast``), then :func:`workbench.sweep.metrics.variant_metrics` on
    the study's PID and the searches' summaries.

A variant's outcome is a :class:`VariantResult` (its :class:`~workbench.sweep.results.VariantMetrics`
when it finished, the error when it failed), recorded in ``DIR/variants/NAME/sweep/result.json``
(:meth:`VariantResult.to_dict`); a rerun reads it back (:func:`earlier_result`).
"""

from __future__ import annotations

import json
import os
import re
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ..core.errors import WorkbenchError
from ..core.io import atomic_write_json
from ..pipeline.cache import files_fingerprint, step_key
from .metrics import falsify_summaries, variant_metrics
from .results import FalsifySummary, VariantMetrics
from .spec import log

__all__ = ["RanOn", "VariantResult", "VariantTask", "design_variant_pid", "run_variant", "earlier_result"]


@dataclass(frozen=True)
class RanOn:
    """Where a variant ran: ``host`` (its name) and ``process`` (its id), a cluster's worker or this one."""

    host: str
    process: int

    def to_dict(self) -> dict:
        """``{"host": ..., "process": ...}``."""
        return {"host": self.host, "process": self.process}

    @classmethod
    def from_dict(cls, d: dict) -> RanOn:
        """The inverse of :meth:`to_dict`."""
        return cls(d["host"], d["process"])


@dataclass(frozen=True)
class VariantResult:
    """One variant's outcome, as ``variants/NAME/sweep/result.json`` records it.

    Attributes
    ----------
    variant : str
        The variant's name.
    steps : str
        The steps it ran (:data:`workbench.sweep.spec.STEPS`).
    fast : bool
        Toy sizes.
    key : str
        The key of everything it depends on (a rerun reuses a finished variant of the same key).
    ran_on : RanOn
    status : {"ok", "failed"}
        ``ok``: ``metrics`` hold its numbers; ``failed``: ``error`` says why.
    error : str or None
        The first line of the error that stopped it.
    elapsed_s : float
        Its run time [s].
    metrics : VariantMetrics or None
        None when it failed.
    study_error : str or None
        Steps ``full``: the error that stopped the study after its PID design (the PID is still compared).
    falsify : dict or None
        Steps ``full``: ``{controller: FalsifySummary}`` of the study's envelope searches.
    """

    variant: str
    steps: str
    fast: bool
    key: str
    ran_on: RanOn
    status: Literal["ok", "failed"]
    error: str | None
    elapsed_s: float
    metrics: VariantMetrics | None = None
    study_error: str | None = None
    falsify: dict[str, FalsifySummary] | None = None

    @property
    def ok(self) -> bool:
        """The variant finished (``status == "ok"``)."""
        return self.status == "ok"

    @property
    def requirements_held(self) -> bool:
        """It finished, its PID meets the margin spec and every scenario requirement held."""
        return bool(self.ok and self.metrics is not None and self.metrics.pid.spec_met
                    and self.metrics.scenarios.requirements_held)

    def to_dict(self) -> dict:
        """The JSON of ``result.json``."""
        d = {"variant": self.variant, "steps": self.steps, "fast": self.fast, "key": self.key,
             "ran_on": self.ran_on.to_dict()}
        if self.study_error is not None:
            d["study_error"] = self.study_error
        if self.metrics is not None:
            d.update(self.metrics.to_dict())
        if self.falsify is not None:
            d["falsify"] = {name: s.to_dict() for name, s in self.falsify.items()}
        d.update(status=self.status, error=self.error, elapsed_s=self.elapsed_s)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> VariantResult:
        """The inverse of :meth:`to_dict` (a ``sweep.json`` row's extra entries are ignored)."""
        return cls(d["variant"], d["steps"], d["fast"], d["key"], RanOn.from_dict(d["ran_on"]), d["status"],
                   d["error"], d["elapsed_s"], metrics=VariantMetrics.from_dict(d) if "pid" in d else None,
                   study_error=d.get("study_error"),
                   falsify=None if d.get("falsify") is None else {
                       name: FalsifySummary.from_dict(s) for name, s in d["falsify"].items()})


@dataclass(frozen=True)
class VariantTask:
    """What a worker needs to run one variant (plain data: it is pickled for worker processes).

    Attributes
    ----------
    name : str
        The variant's name.
    folder : str
        Its study folder.
    plant_file : str
        Its plant file there.
    pid_spec : str
        Its PID specification there.
    steps : str
        ``pid`` or ``full``.
    fast : bool
        Toy sizes.
    requirements : str or None
        The requirements file (None: the shipped one).
    key : str
        The key its result is recorded with.
    force : bool
        Ignore the cached PID design.
    report : ReportConfig or None
        The study's configuration (steps ``full``).
    """

    name: str
    folder: str
    plant_file: str
    pid_spec: str
    steps: str
    fast: bool
    requirements: str | None
    key: str
    force: bool
    report: object = None


def design_variant_pid(plant, spec_path: Path, folder: Path, force: bool) -> tuple[Path, Path]:
    """The PID over the plant's envelope with its guard, cached in the variant's step cache.

    Parameters
    ----------
    plant : Plant
    spec_path : Path
        The PID specification (the study's ``designs/pid_spec.toml``).
    folder : Path
        The variant's folder.
    force : bool
        Design again even if the cache holds the same design.

    Returns
    -------
    (Path, Path)
        ``sweep/pid_gains.json`` and ``sweep/pid_margins.json`` (the latter with the keys of the
        study's ``pid/margins.json`` the metrics read).
    """
    from ..model.fingerprint import plant_fingerprint
    from ..pipeline.cache import StepCache
    from ..tuning.gains_file import write_gains_file
    from ..tuning.pid_design import design_guard, design_pid, load_spec

    gains, margins = folder / "sweep" / "pid_gains.json", folder / "sweep" / "pid_margins.json"
    cache = StepCache(folder / ".cache")
    key = step_key("sweep-pid", {"plant": plant_fingerprint(plant), "spec": files_fingerprint([spec_path])})
    done = cache.get("sweep-pid", key)
    if done is not None and not force and gains.exists() and margins.exists():
        log(f"{folder.name}: PID design unchanged, reused ({done['elapsed_s']:.1f} s when made)")
        return gains, margins
    log(f"{folder.name}: designing the PID over the envelope ...")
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
    log(f"{folder.name}: PID designed in {rec['elapsed_s']:.1f} s")
    return gains, margins


def _first_line(err: BaseException) -> str:
    return str(err).splitlines()[0] if str(err) else type(err).__name__


def run_variant(task: VariantTask) -> VariantResult:
    """Run one variant's steps in its study folder; its result is also written to ``sweep/result.json``.

    A :class:`~workbench.core.errors.WorkbenchError` of a step (a specification no gains meet, say)
    is recorded in the result (``status = "failed"``) instead of stopping the sweep.
    """
    from ..model.plant import load_plant
    from ..study.requirements import load_requirements

    folder = Path(task.folder)
    t0 = time.perf_counter()
    ran_on = RanOn(socket.gethostname(), os.getpid())  # a cluster's worker, or this one
    study_error = metrics = falsify = None
    log(f"{task.name}: {task.steps} steps{' (fast)' if task.fast else ''} in {folder} ...")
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
                study_error = _first_line(err)
                log(f"{task.name}: the study stopped ({study_error}); its PID design is compared")
        else:
            gains, margins = design_variant_pid(plant, Path(task.pid_spec), folder, task.force)
        log(f"{task.name}: paper scenarios and the nominal point with its PID ...")
        metrics = variant_metrics(plant, gains, margins, load_requirements(task.requirements))
        if task.steps == "full":
            falsify = falsify_summaries(folder)
        status, error = "ok", None
    except WorkbenchError as err:
        status, error = "failed", _first_line(err)
        log(f"{task.name}: failed: {error}")
    result = VariantResult(task.name, task.steps, task.fast, task.key, ran_on, status, error,
                           time.perf_counter() - t0, metrics=metrics, study_error=study_error, falsify=falsify)
    atomic_write_json(folder / "sweep" / "result.json", result.to_dict())
    return result


def earlier_result(folder: Path, key: str) -> VariantResult | None:
    """The variant's finished result in ``folder`` if it was made with ``key``, else None.

    A failed variant runs again (its steps' caches keep what it finished), and so does one whose
    ``result.json`` does not read back.
    """
    try:
        d = json.loads((folder / "sweep" / "result.json").read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(d, dict) and d.get("key") == key and d.get("status") == "ok"):
        return None
    try:
        return VariantResult.from_dict(d)
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
