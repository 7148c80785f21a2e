"""One executor for independent closed-loop runs: in this process, local worker processes, or Dask.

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

import multiprocessing
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from ..core.errors import ExternalToolMissing, ParameterError
from ..core.validation import check_range

__all__ = ["make_executor", "SerialExecutor", "ProcessExecutor", "DaskExecutor"]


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


class ProcessExecutor:
    """A pool of local worker processes.

    Parameters
    ----------
    workers : int
        Number of processes, >= 2.
    """

    kind = "processes"

    def __init__(self, workers: int):
        self.workers = int(workers)
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("fork"))

    def map(self, fn, items, on_result=None) -> list:
        items = list(items)
        out = [None] * len(items)
        pending = {self._pool.submit(fn, item): k for k, item in enumerate(items)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    k = pending.pop(f)
                    out[k] = f.result()
                    if on_result is not None:
                        on_result(k, out[k])
        except BaseException as err:
            for f in pending:
                f.cancel()
            if isinstance(err, (KeyboardInterrupt, SystemExit)):
                self.terminate()  # an interrupt stops the cases that are running, not only the queued ones
            raise
        return out

    def terminate(self) -> None:
        """Stop the worker processes now (their running cases are lost; the store keeps the finished ones).

        ``shutdown(cancel_futures=True)`` cancels only the queued items, and the interpreter's exit
        then waits for the running ones: seconds per case after Ctrl-C or SIGTERM.
        """
        for proc in list((getattr(self._pool, "_processes", None) or {}).values()):
            if proc.is_alive():
                proc.terminate()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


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
