"""The switched simulator's closed loop in compiled code: the sampling, delay and kernel steps.

:func:`workbench.sim.switched.simulate` samples a controller from Python once per switching
period: for the few microseconds of a PID's arithmetic that costs the measurement object, the
call and the kernel's entry, three quarters of a closed-loop run.  A controller that offers a
:class:`~workbench.sim.interface.CompiledLaw` brings a compiled *driver*, a short loop written in
its own module (numba cannot cache a function that takes another as an argument, so the law
cannot be handed to a loop here): per period it calls :func:`sample_inputs`, its law,
:func:`schedule` and :func:`advance_span` of this module, which are the Python loop
(``_closed_loop`` of :mod:`workbench.sim.switched`) step by step: the same sampling, computation
delay and saturation, and the same kernel calls (:func:`workbench.sim.kernel.run_periods` over the
same spans of periods), so with the same law on the same state the duty sequence and the
waveforms are those of the Python loop (the tests compare both).  The drivers:
:func:`workbench.controllers.pid_law.run_loop` (the discrete PID) and
:func:`workbench.ann.law.run_loop` (the ANN controller).

A driver takes ``(k_stop, n, pos, pend_k, pend_d, p, s, v_ref, aux, average, every, delay, d_lo,
d_hi, t0, T, n_grid, duty, set_idx, set_lo, sets, proj, pvp, carry, full_from, rec_raw, raw_f,
raw_i, cnt, per, status)``: run up to period ``k_stop`` of ``n``; ``pos``, ``pend_k``, ``pend_d``
are the :class:`LoopState` arrays; ``p``, ``s`` the law's parameter and state vectors; ``v_ref``
(n,) the reference [V]; ``aux`` (n, m) the law's per-period inputs
(:attr:`~workbench.sim.interface.CompiledLaw.aux`); ``average``: the law sees the previous
period's averages (else the period-start values); ``every``, ``delay``: the control period and
computation delay [periods]; ``d_lo``, ``d_hi``: the duty limits; ``set_idx`` is indexed from
period ``set_lo``; the rest are the arguments of :func:`workbench.sim.kernel.run_periods` over the
whole run.  It returns to Python when a kernel call
stops (the raw buffer is full, or an error), when the law returns a non-finite duty
(``ST_CONTROLLER``) and at ``k_stop`` (the end of the current block of mode-record sets); its
position (period, duty in force, pending duties) is kept in the arrays of :class:`LoopState`, so
the caller handles the stop and calls it again where it left off.

Interrupts: Python runs a signal's handler only in the main thread and only between bytecodes,
so a compiled call would delay Ctrl-C or SIGTERM until it returns.  The caller therefore ends each
call after a slice of periods (:class:`Slices`, about :data:`SLICE_S` of wall time), and runs each
slice in a helper thread while the main thread waits (:func:`call_released`: the compiled code
releases the GIL), so the handler runs at once and the interrupt unwinds the main thread; the
abandoned slice ends in the background.  The state carries over exactly between slices, so they
change no result.
"""

from __future__ import annotations

import threading
import time

import numba as nb
import numpy as np

from . import kernel as K

__all__ = ["LoopState", "Slices", "SLICE_S", "call_released", "sample_inputs", "schedule", "advance_span", "controller_failed",
           "ST_CONTROLLER"]

# position vector: next period, duty in force, phase (0: sample period k next, 1: its span is set),
# end of the span, pending queue head and count
L_K, L_CURRENT, L_PHASE, L_NEXT, L_HEAD, L_COUNT = range(6)
N_LOOP = 6
ST_CONTROLLER = 16  # status code: the law returned a non-finite duty

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
_JIT_BORROW = K._JIT_BORROW  # per-period functions: no reference counting (see workbench.sim.kernel)


class LoopState:
    """Position of a compiled closed loop between driver calls.

    Parameters
    ----------
    duty0 : float
        Duty in force before the first output takes effect [-].
    every, delay : int
        Control period [switching periods] and computation delay [switching periods].
    """

    def __init__(self, duty0: float, every: int, delay: int):
        self.pos = np.zeros(N_LOOP)
        self.pos[L_CURRENT] = duty0
        size = delay // every + 2  # duties computed and not yet applied, at most
        self.pend_k = np.zeros(size, dtype=np.int64)
        self.pend_d = np.zeros(size)

    @property
    def k(self) -> int:
        """Next period to simulate."""
        return int(self.pos[L_K])


#: Wall time a compiled call runs before it returns to Python [s]: an interrupt waits at most this long.
SLICE_S = 0.05


class Slices:
    """How many periods the next compiled call may run, so that each call takes about :data:`SLICE_S`.

    The first call runs ``first`` periods; each later one is sized from the measured time per
    period of the one before (within [1, ``most``]), so a converter whose periods cost a thousand
    times more (a nanohenry inductor's many events) still returns to Python as often.  A slice at
    most doubles the one before: the cost of a period can rise by orders of magnitude within a
    run (a start-up entering discontinuous conduction), and a slice sized on the cheap periods
    before would then run for a minute.

    Parameters
    ----------
    first : int
        Periods of the first call.
    most : int
        Largest slice [periods].
    """

    def __init__(self, first: int = 16, most: int = 1 << 20):
        self.n, self.most = int(first), int(most)
        self._t = 0.0

    def stop(self, k: int, hi: int) -> int:
        """End of the next call from period ``k``: at most ``hi``, about :data:`SLICE_S` of work."""
        self._t = time.perf_counter()
        return min(int(hi), int(k) + self.n)

    def ran(self, periods: int) -> None:
        """Record that the call started by :meth:`stop` simulated ``periods`` periods."""
        dt = time.perf_counter() - self._t
        if periods > 0:
            per = dt / periods
            fit = SLICE_S / per if per > 0 else self.most
            self.n = int(min(self.most, 2 * periods, max(1, fit)))


def call_released(fn, *args):
    """``fn(*args)`` with the main thread free to take a signal: in a helper thread the main thread
    waits for.

    For a call into compiled code that releases the GIL (the kernel and the drivers are compiled
    with ``nogil``).  An interrupt (the handler's exception, :class:`KeyboardInterrupt`) is raised
    in the main thread at once; the helper finishes its call in the background, on arrays the
    unwound run no longer reads (a daemon thread: the process does not wait for it).  Outside the
    main thread (no signal is delivered there) ``fn`` runs directly.

    Returns
    -------
    What ``fn`` returns; what it raises is raised here.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn(*args)
    box: list = []

    def target():
        try:
            box.append((True, fn(*args)))
        except BaseException as err:  # noqa: BLE001 - handed to the waiting thread, which raises it
            box.append((False, err))

    helper = threading.Thread(target=target, name="workbench-compiled", daemon=True)
    helper.start()
    helper.join()  # a signal interrupts the wait: its handler's exception propagates from here
    ok, value = box[0]
    if not ok:
        raise value
    return value


@nb.njit(**_JIT_BORROW)
def sample_inputs(k, average, per, carry):
    """``(v_out, v_pv)`` [V] the law sees at period ``k``: the previous period's averages or the
    values at the period start."""
    if average and k > 0:
        return per[k - 1, 6], per[k - 1, 7]
    return carry[K.C_VOUT], carry[K.C_VPV]


@nb.njit(**_JIT_BORROW)
def controller_failed(status, t, d):
    """Record a non-finite duty ``d`` of the law at time ``t`` [s] in ``status``."""
    status[0] = ST_CONTROLLER
    status[1] = t
    status[3] = d


@nb.njit(**_JIT_BORROW)
def schedule(k, sampled, d, n, pos, pend_k, pend_d, every, delay, d_lo, d_hi, duty):
    """After period ``k``'s sample (``sampled``: the law ran and returned ``d``): queue its duty for
    period ``k + delay``, take the duties due, and set the duty of the span up to the next sample
    or the next duty due (its end in ``pos[L_NEXT]``)."""
    size = pend_k.shape[0]
    head, count = int(pos[L_HEAD]), int(pos[L_COUNT])
    if sampled:
        slot = (head + count) % size
        pend_k[slot] = k + delay
        pend_d[slot] = min(max(d, d_lo), d_hi)
        count += 1
    while count > 0 and pend_k[head] <= k:
        pos[L_CURRENT] = pend_d[head]
        head = (head + 1) % size
        count -= 1
    nxt = min(n, (k // every + 1) * every)
    if count > 0:
        nxt = min(nxt, pend_k[head])
    for j in range(k, nxt):
        duty[j] = pos[L_CURRENT]
    pos[L_HEAD], pos[L_COUNT], pos[L_NEXT], pos[L_PHASE] = head, count, nxt, 1.0


@nb.njit(**_JIT_BORROW)
def advance_span(k, k_stop, pos, t0, T, n_grid, duty, set_idx, set_lo, sets, proj, pvp, carry, full_from, rec_raw,
                 raw_f, raw_i, cnt, per, status, scratch):
    """Simulate from period ``k`` to the end of the span (or ``k_stop``) in the kernel's work space
    ``scratch`` (:func:`workbench.sim.kernel.new_scratch`, one per driver call); returns the next period."""
    end = min(int(pos[L_NEXT]), k_stop)
    done = K.run_periods_in(k, end - k, t0, T, n_grid, duty[k:end], set_idx[k - set_lo:end - set_lo], sets, proj,
                            pvp[k:end], carry, full_from, rec_raw, raw_f, raw_i, cnt, per[k:end], status, scratch)
    k += done
    if k == int(pos[L_NEXT]):
        pos[L_PHASE] = 0.0
    return k
