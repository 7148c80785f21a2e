"""A declared graph of steps and the one scheduler that runs it.

A :class:`Step` names the steps it needs (``after``), how many cores it occupies and, for a step
that can use more (an envelope search with its worker processes), how many it may take.  The
scheduler (:func:`run_graph`) starts every step as soon as the steps it needs have succeeded,
longest remaining path first (the estimates are the steps' last measured times), while the cores
in use stay within ``capacity``; an elastic step takes the cores that are free when it starts.  A
step whose input failed is skipped (never waited for), the others go on, and the run then fails
naming the first failure.  Resumption is the steps' own: each one reuses what it made before
(:class:`workbench.pipeline.cache.StepCache`), so a run after an interruption redoes only what
had not finished.

Why not an existing engine: Dask's task graph starts a task when its inputs are computed, but its
schedulers know no cores per task nor a task that takes the cores left free (the envelope
searches run their own worker pools, local or on a Dask cluster), and the values pass through the
scheduler, where these steps exchange files; doit and make key tasks on files and timestamps with
their own database and command line, where a step's key here is its code and inputs.  What the
pipeline needs (order, a core budget, skip-on-failure, interrupt) is this module's hundred lines,
tested on their own (``tests/test_pipeline_graph.py``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

from ..core.errors import ParameterError, WorkbenchError

__all__ = ["Step", "StepOutcome", "GraphRun", "run_graph", "critical_paths"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Step:
    """One node of the graph.

    Attributes
    ----------
    name : str
        Unique name.
    run : callable
        ``run(cores) -> dict``: does the step (blocking) with ``cores`` cores and returns its record
        (at least ``elapsed_s``); raises to fail.
    after : tuple of str
        Names of the steps whose outputs it reads.
    cores : int
        Cores it occupies (at least 1).
    max_cores : int, optional
        Most cores it can use (elastic step); None: exactly ``cores``.
    estimate_s : float
        Expected duration [s], for the order in which ready steps start.
    """

    name: str
    run: Callable[[int], dict]
    after: tuple = ()
    cores: int = 1
    max_cores: int | None = None
    estimate_s: float = 1.0


@dataclass(frozen=True)
class StepOutcome:
    """What became of one step: ``status`` is ``"done"``, ``"failed"`` or ``"skipped"``."""

    name: str
    status: str
    record: dict = field(default_factory=dict)
    cores: int = 0
    started_s: float = float("nan")
    ended_s: float = float("nan")
    error: str | None = None


@dataclass(frozen=True)
class GraphRun:
    """The outcome of :func:`run_graph`: one :class:`StepOutcome` per step, in the order they ended."""

    outcomes: tuple

    def by_name(self) -> dict:
        """``{step name: StepOutcome}``."""
        return {o.name: o for o in self.outcomes}

    @property
    def failed(self) -> list:
        """The failed steps (not the skipped ones)."""
        return [o for o in self.outcomes if o.status == "failed"]


def _check(steps: Sequence[Step], capacity: int) -> dict:
    if not isinstance(capacity, int) or capacity < 1:
        raise ParameterError(f"capacity = {capacity!r} cores: allowed a whole number >= 1")
    by = {}
    for s in steps:
        if s.name in by:
            raise ParameterError(f"step '{s.name}' is declared twice")
        if s.cores < 1 or (s.max_cores is not None and s.max_cores < s.cores):
            raise ParameterError(f"step '{s.name}': cores = {s.cores}, max_cores = {s.max_cores}: allowed "
                                 "1 <= cores <= max_cores")
        by[s.name] = s
    for s in steps:
        for a in s.after:
            if a not in by:
                raise ParameterError(f"step '{s.name}' needs '{a}', which is not a step of this graph")
    critical_paths(steps)  # raises on a cycle
    return by


def critical_paths(steps: Sequence[Step]) -> dict:
    """Longest path [s] from the start of each step to the end of the graph (its own estimate included).

    Raises
    ------
    ParameterError
        The graph has a cycle.
    """
    by = {s.name: s for s in steps}
    users: dict[str, list[str]] = {s.name: [] for s in steps}
    for s in steps:
        for a in s.after:
            if a in users:
                users[a].append(s.name)
    memo: dict[str, float] = {}
    state: dict[str, int] = {}

    def visit(n: str) -> float:
        if state.get(n) == 1:
            raise ParameterError(f"the steps form a cycle through '{n}'")
        if n in memo:
            return memo[n]
        state[n] = 1
        memo[n] = by[n].estimate_s + max((visit(u) for u in users[n]), default=0.0)
        state[n] = 2
        return memo[n]

    for s in steps:
        visit(s.name)
    return memo


def run_graph(steps: Sequence[Step], capacity: int, on_interrupt: Callable[[], object] | None = None) -> GraphRun:
    """Run ``steps`` as their ``after`` allow, within ``capacity`` cores (see the module docstring).

    Parameters
    ----------
    steps : sequence of Step
    capacity : int
        Cores the running steps may occupy together.  A step that needs more than ``capacity``
        runs alone.
    on_interrupt : callable, optional
        Called when the run is interrupted (Ctrl-C, SIGTERM: a :class:`KeyboardInterrupt` in the
        calling thread): it must end the running steps' work (their processes), so the run stops
        at once; no step is started after it.

    Returns
    -------
    GraphRun

    Raises
    ------
    ParameterError
        A malformed graph (duplicate name, unknown input, a cycle, bad core counts).
    WorkbenchError
        A step failed (after every step that did not depend on it has run): the first failure's message.
    """
    by = _check(steps, capacity)
    priority = critical_paths(steps)
    pending = sorted(by, key=lambda n: (-priority[n], n))
    status: dict[str, str] = {}
    outcomes: list[StepOutcome] = []
    running: dict[Future, tuple[str, int, float]] = {}
    errors: list[BaseException] = []
    used = 0
    t0 = time.perf_counter()
    lock = threading.Lock()

    def start_ready(pool) -> None:
        nonlocal used
        for n in list(pending):
            s = by[n]
            if any(status.get(a) in ("failed", "skipped") for a in s.after):
                pending.remove(n)
                bad = next(a for a in s.after if status.get(a) in ("failed", "skipped"))
                status[n] = "skipped"
                outcomes.append(StepOutcome(n, "skipped", error=f"input '{bad}' was not made"))
                log.warning("%s: skipped (its input '%s' was not made)", n, bad)
                continue
            if not all(status.get(a) == "done" for a in s.after):
                continue
            free = capacity - used
            if s.cores > free and running:
                continue
            cores = max(s.cores, min(s.max_cores or s.cores, free))
            pending.remove(n)
            used += cores
            running[pool.submit(s.run, cores)] = (n, cores, time.perf_counter() - t0)

    pool = ThreadPoolExecutor(max_workers=max(1, len(by)))
    try:
        while True:
            with lock:
                before = len(pending) + 1
                while pending and len(pending) != before:  # skips can make further steps skippable
                    before = len(pending)
                    start_ready(pool)
            if not running:
                break
            finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in finished:
                n, cores, started = running.pop(fut)
                used -= cores
                ended = time.perf_counter() - t0
                try:
                    rec = fut.result()
                except BaseException as err:  # noqa: BLE001 - recorded, raised after the run
                    status[n] = "failed"
                    errors.append(err)
                    outcomes.append(StepOutcome(n, "failed", cores=cores, started_s=started, ended_s=ended,
                                                error=str(err)))
                    log.error("%s: failed: %s", n, err)
                else:
                    status[n] = "done"
                    outcomes.append(StepOutcome(n, "done", dict(rec or {}), cores, started, ended))
    except KeyboardInterrupt:
        pending.clear()
        if on_interrupt is not None:
            on_interrupt()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    for n in pending:  # only when every remaining step waits on a failure
        outcomes.append(StepOutcome(n, "skipped", error="an input was not made"))
    result = GraphRun(tuple(outcomes))
    if errors:
        first = errors[0]
        if isinstance(first, WorkbenchError | KeyboardInterrupt | SystemExit):
            raise first
        raise WorkbenchError(f"step '{result.failed[0].name}' failed: {first}") from first
    return result
