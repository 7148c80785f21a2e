"""One executor for independent runs (closed-loop cases, optimal-control problems, sweep variants):
in this process, local worker processes, or Dask.

:func:`make_executor` gives an object with ``map(fn, items, on_result=None)`` that returns the
results in the order of ``items`` and calls ``on_result(index, result)`` as each one arrives (for
progress and for storing results as they come, so an interrupted search keeps what it ran):

* ``workers = 1`` and no scheduler: in this process, one after the other (no start-up cost);
* ``workers = K > 1``: a pool of ``K`` local worker processes (``fork``: the workers inherit the
  loaded modules and the numba kernel's on-disk cache);
* ``scheduler = "tcp://host:port"``: a Dask distributed cluster (``pip install -e ".[dask]"``),
  whose workers must have the workbench installed.  The address is checked when the executor
  is made, before any work or output, and an unreachable scheduler raises
  :class:`~workbench.core.errors.ParameterError` naming it.

``fn`` and the items must be picklable for the last two (a module-level function and plain data).
"""

from __future__ import annotations

import collections
import contextlib
import multiprocessing
import multiprocessing.connection as mp_connection
import os
import signal
import sys
import time
import traceback

from .errors import ExternalToolMissing, ParameterError, WorkbenchError
from .validation import check_range

__all__ = ["make_executor", "check_scheduler", "SerialExecutor", "ProcessExecutor", "DaskExecutor", "WorkerLost"]


class SerialExecutor:
    """Runs the items one after the other in this process."""

    workers = 1
    kind = "serial"

    def map(self, fn, items, on_result=None) -> list:
        out = []
        for k, item in enumerate(items):
            r = fn(item)
            out.append(r)
            if on_result is not None:
                on_result(k, r)
        return out

    def close(self) -> None:
        return None


class WorkerLost(WorkbenchError, RuntimeError):
    """A worker process ended while it ran an item (killed from outside, out of memory, a crash)."""


#: Signals a worker process must not see before it has set its own handlers.
_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _worker_main(conn, inherited) -> None:
    """Loop of a worker process: receive ``(fn, item)``, send back ``("ok", result)`` or ``("err", error, text)``.

    Started with SIGINT and SIGTERM blocked (see :meth:`ProcessExecutor._start`): the handlers the
    fork copied from the command (which turn them into exceptions) are replaced first.  SIGTERM
    keeps its default action, so the parent's :meth:`~ProcessExecutor.terminate` ends the worker at
    once, even inside compiled code; SIGINT is ignored (a Ctrl-C at the terminal reaches the whole
    process group; the parent handles it and ends its workers).  The worker also ends when the
    parent dies (Linux: ``PR_SET_PDEATHSIG``; elsewhere when its pipe closes).
    """
    parent = os.getppid()
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the death signal was armed
        os._exit(1)
    for c in inherited:  # the parent's ends of the pipes (this worker's and the older workers'): EOF works
        c.close()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        fn, item = msg
        try:
            reply = ("ok", fn(item))
        except BaseException as err:  # noqa: BLE001 - handed to the parent, which raises it
            reply = ("err", err, traceback.format_exc())
        try:
            conn.send(reply)
        except (EOFError, OSError):
            return
        except Exception as err:  # noqa: BLE001 - a result or error that does not pickle
            conn.send(("err", RuntimeError(f"the worker could not send back its result: {type(err).__name__}: {err}"),
                       traceback.format_exc()))


class _Worker:
    def __init__(self, proc, conn):
        self.proc, self.conn = proc, conn
        self.item: int | None = None  # index of the item it runs


class ProcessExecutor:
    """A pool of local worker processes, each given one item at a time.

    The workers are forked at the first :meth:`map` (they inherit the loaded modules) and serve
    the following ones.  An interrupt (:class:`KeyboardInterrupt`, which the command's SIGTERM
    handler raises too) or any error inside :meth:`map` ends the workers at once
    (:meth:`terminate`): the item each was running is lost, the results already handed to
    ``on_result`` are kept, and a later :meth:`map` starts new workers.  (Not
    :class:`concurrent.futures.ProcessPoolExecutor`: its workers keep the command's signal
    handlers, so a SIGTERM becomes an exception inside an item that the pool catches and sends
    back, the workers live on, and the exit joins them: an interrupted command would wait for the
    running and queued items, or for ever.  The interrupt tests: ``tests/test_falsify.py``,
    ``tests/test_reliability_signals.py``.)

    Parameters
    ----------
    workers : int
        Number of processes, >= 2.
    """

    kind = "processes"

    def __init__(self, workers: int):
        self.workers = int(workers)
        self._context = multiprocessing.get_context("fork")
        self._pool: list[_Worker] = []

    def _start(self) -> None:
        if self._pool:
            return
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)  # a signal now waits until the workers are set up
        try:
            ends = []
            for _ in range(self.workers):
                mine, theirs = self._context.Pipe(duplex=True)
                ends.append(mine)
                proc = self._context.Process(target=_worker_main, args=(theirs, list(ends)), daemon=True,
                                             name="workbench-worker")
                proc.start()
                theirs.close()
                self._pool.append(_Worker(proc, mine))
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)

    def map(self, fn, items, on_result=None) -> list:
        items = list(items)
        out = [None] * len(items)
        if not items:
            return out
        todo = collections.deque(range(len(items)))
        try:
            self._start()
            while True:
                for w in self._pool:
                    if w.item is None and todo:
                        w.item = todo.popleft()
                        w.conn.send((fn, items[w.item]))
                busy = [w for w in self._pool if w.item is not None]
                if not busy:
                    return out
                ready = set(mp_connection.wait([w.conn for w in busy] + [w.proc.sentinel for w in busy]))
                for w in busy:
                    if w.conn in ready:
                        try:
                            reply = w.conn.recv()
                        except (EOFError, OSError):
                            reply = None
                    elif w.proc.sentinel in ready:
                        reply = None
                    else:
                        continue
                    if reply is None:
                        w.proc.join(1.0)
                        raise WorkerLost(f"worker process {w.proc.pid} ended while running a case "
                                         f"(exit status {w.proc.exitcode})")
                    k, w.item = w.item, None
                    if reply[0] == "err":
                        err = reply[1]
                        with contextlib.suppress(Exception):
                            err.add_note(f"raised in worker process {w.proc.pid}:\n{reply[2]}")
                        raise err
                    out[k] = reply[1]
                    if on_result is not None:
                        on_result(k, out[k])
        except BaseException:
            self.terminate()  # an interrupt stops the running items too; the workers' state is unknown
            raise

    def terminate(self) -> None:
        """End the worker processes now (SIGTERM, their default action; SIGKILL after 1 s); their running items are lost."""
        pool, self._pool = self._pool, []
        for w in pool:
            with contextlib.suppress(OSError):
                w.proc.terminate()
        for w in pool:
            w.proc.join(1.0)
            if w.proc.exitcode is None:
                w.proc.kill()
                w.proc.join()
            w.conn.close()

    def close(self) -> None:
        """Let the idle workers leave (ending any that has not within 2 s, and any still running an item)."""
        pool = self._pool
        for w in pool:
            if w.item is None:
                with contextlib.suppress(OSError):
                    w.conn.send(None)
        deadline = time.monotonic() + 2.0
        for w in pool:
            if w.item is None:
                w.proc.join(max(0.0, deadline - time.monotonic()))
        self.terminate()  # the stragglers; the others have left already


class DaskExecutor:
    """Runs the items on a Dask distributed cluster.

    Parameters
    ----------
    address : str
        The scheduler's address, ``tcp://host:port``.
    timeout_s : float
        How long to wait for the scheduler [s].
    """

    kind = "dask"

    def __init__(self, address: str, timeout_s: float = 5.0):
        try:
            from dask.distributed import Client
        except ImportError as err:
            raise ExternalToolMissing("a Dask scheduler needs dask.distributed: pip install -e \".[dask]\"") from err
        if not isinstance(address, str) or "://" not in address:
            raise ParameterError(f"--scheduler {address!r}: expected an address such as tcp://127.0.0.1:8786")
        self.address = address
        try:
            self._client = Client(address, timeout=f"{float(timeout_s)}s")
        except (OSError, TimeoutError, ValueError) as err:
            raise ParameterError(f"scheduler {address} is unreachable ({type(err).__name__}: "
                                 f"{str(err).splitlines()[0] if str(err) else 'no answer'})") from None
        info = self._client.scheduler_info()
        self.workers = max(1, sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()))

    def map(self, fn, items, on_result=None) -> list:
        from dask.distributed import as_completed

        items = list(items)
        futures = self._client.map(fn, items, pure=False)
        index = {f.key: k for k, f in enumerate(futures)}
        out = [None] * len(items)
        try:
            for f in as_completed(futures):
                k = index[f.key]
                out[k] = f.result()
                if on_result is not None:
                    on_result(k, out[k])
        except BaseException:
            self._client.cancel(futures)
            raise
        return out

    def close(self) -> None:
        self._client.close()


def check_scheduler(address: str | None) -> None:
    """Connect to the Dask scheduler at ``address`` and leave (None: nothing to check).

    A command that hands its runs to a cluster calls this before it writes anything, so an
    unreachable address (or a missing ``dask.distributed``) stops it with one line and nothing
    written.

    Raises
    ------
    ParameterError
        The address is malformed or the scheduler does not answer.
    ExternalToolMissing
        ``dask.distributed`` is not installed.
    """
    if address is None:
        return
    DaskExecutor(address).close()


def make_executor(workers: int = 1, scheduler: str | None = None):
    """The executor for ``workers`` local processes, or for a Dask ``scheduler`` address.

    Parameters
    ----------
    workers : int
        Local worker processes, 1-64 (1: in this process); ignored with a scheduler.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``).

    Returns
    -------
    SerialExecutor, ProcessExecutor or DaskExecutor
    """
    if scheduler:
        return DaskExecutor(scheduler)
    if isinstance(workers, bool) or not isinstance(workers, int):
        raise ParameterError(f"workers = {workers!r} must be a whole number in [1, 64]")
    check_range("workers", workers, 1, 64)
    return SerialExecutor() if workers == 1 else ProcessExecutor(workers)
