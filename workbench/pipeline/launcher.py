"""Step processes of a report run, started from a warm interpreter.

Every step of :mod:`workbench.pipeline.run` runs in its own process (a design step's
``main(argv)``, a controller's scenarios, an envelope search).  A fresh interpreter spends 2-4.5 s
of one core importing numpy, scipy, CasADi, python-control, cvxpy, matplotlib and torch before it
computes anything, a dozen times per run.  A :class:`Launcher` starts one *fork server*
(:mod:`multiprocessing`'s ``forkserver``: a single-threaded process that imports those libraries
once) and forks each step from it: the step starts with its libraries loaded, as a process of its
own (its own memory, its exit code, its output on the run's terminal).

The fork server is started with the step environment (:func:`step_environment`: one thread per
numerical library, unbuffered output), since the libraries read it when they load.  Where the
platform has no fork server, :meth:`Launcher.run_script` runs ``python SCRIPT`` in a fresh process.
"""

from __future__ import annotations

import multiprocessing
import os
import runpy
import signal
import sys
import threading
import time
from pathlib import Path

__all__ = ["Launcher", "PRELOAD", "THREAD_VARIABLES", "step_environment"]

#: Thread pools of the numerical libraries in each step's process (unless set by the user): one.
#: The steps running side by side and the searches' workers already occupy the cores; a step that
#: also threads its linear algebra only competes with them (slower, with the same results: see
#: CHANGELOG.md).
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

#: Modules the fork server imports once (each step imports what it needs of them at no cost).
PRELOAD = ("numpy", "scipy.optimize", "scipy.signal", "scipy.stats", "casadi", "control", "cvxpy", "numba",
           "matplotlib", "matplotlib.pyplot", "torch", "workbench.study.falsify", "workbench.study.verify",
           "workbench.tuning.pid_design", "workbench.ann.train", "workbench.dataset.generate")


def step_environment() -> dict:
    """Environment of a step's process: unbuffered output, one thread per numerical library."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    for name in THREAD_VARIABLES:
        env.setdefault(name, "1")
    return env


class _StdStreams:
    """The parent's standard output and error *now*, for a process of the fork server (which
    otherwise writes where the server's were when it started): sent as file descriptors when the
    process is started, put in place of the child's 1 and 2 before its work."""

    def __reduce__(self):
        from multiprocessing import reduction

        return (_attach_streams, (reduction.DupFd(1), reduction.DupFd(2)))


def _attach_streams(out, err) -> bool:
    for fd, wrapped in ((1, out), (2, err)):
        new = wrapped.detach()
        if new != fd:
            os.dup2(new, fd)
            os.close(new)
    return True


def _leave_interrupts_to_the_run() -> None:
    """A step's process ignores SIGINT: Ctrl-C reaches the whole process group, and the run that
    started the step ends it (:meth:`Launcher.stop_all`) and prints the one line."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_path(path: str, args: list, cwd: str, env: dict, _streams=None) -> None:
    """A script as ``python path args`` would run it, in a process forked from the server."""
    _leave_interrupts_to_the_run()
    os.chdir(cwd)
    os.environ.clear()
    os.environ.update(env)
    sys.argv = [path, *args]
    sys.path[0] = os.path.dirname(os.path.abspath(path))
    runpy.run_path(path, run_name="__main__")


def _call(fn, args: tuple, env: dict, _streams=None) -> None:
    _leave_interrupts_to_the_run()
    os.environ.clear()
    os.environ.update(env)
    code = fn(*args)
    if code:
        raise SystemExit(code)


class Launcher:
    """Starts step processes from a warm fork server (see the module docstring).

    The server is started at the first step (under a lock: the chains of a run start steps from
    their threads) and stops with the process that made it.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._ctx = None
        self._live: set = set()

    def _context(self):
        with self._lock:
            if self._ctx is None:
                if "forkserver" not in multiprocessing.get_all_start_methods():
                    self._ctx = False
                else:
                    ctx = multiprocessing.get_context("forkserver")
                    ctx.set_forkserver_preload(list(PRELOAD))
                    from multiprocessing import forkserver

                    saved = dict(os.environ)
                    os.environ.update(step_environment())  # the server loads the libraries with it
                    try:
                        forkserver.ensure_running()
                    finally:
                        os.environ.clear()
                        os.environ.update(saved)
                    self._ctx = ctx
            return self._ctx

    def _start(self, target, args) -> int:
        ctx = self._context()
        proc = ctx.Process(target=target, args=(*args, _StdStreams()), daemon=False)
        with self._lock:
            proc.start()
            self._live.add(proc)
        try:
            proc.join()
        finally:
            with self._lock:
                self._live.discard(proc)
        return int(proc.exitcode if proc.exitcode is not None else 1)

    def stop_all(self, grace_s: float = 1.0) -> int:
        """End every step process still running: SIGTERM, then SIGKILL after ``grace_s`` [s].

        Returns
        -------
        int
            How many processes were running.
        """
        with self._lock:
            procs = list(self._live)
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
        deadline = time.monotonic() + grace_s
        for proc in procs:
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(1.0)
        return len(procs)

    def run_script(self, path: Path, args, cwd: Path) -> int:
        """Exit code of ``python path args`` run in ``cwd`` with :func:`step_environment`."""
        env = step_environment()
        if not self._context():
            import subprocess

            return subprocess.run([sys.executable, str(path), *args], cwd=cwd, env=env).returncode
        return self._start(_run_path, (str(path), [str(a) for a in args], str(cwd), env))

    def run_function(self, fn, args: tuple) -> int:
        """Exit code of a process that runs ``fn(*args)`` (a module-level function; a non-zero
        return value is the exit code) with :func:`step_environment`."""
        env = step_environment()
        if not self._context():
            ctx = multiprocessing.get_context("spawn")
            proc = ctx.Process(target=_call, args=(fn, args, env))
            proc.start()
            proc.join()
            return int(proc.exitcode if proc.exitcode is not None else 1)
        return self._start(_call, (fn, args, env))
