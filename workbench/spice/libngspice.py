"""ngspice's shared library (``libngspice``, Debian package ``libngspice0``) through ctypes.

A small binding of the documented C API (``sharedspice.h`` of ngspice 39): the simulator runs in
the calling thread (``ngSpice_Command("run")``), and calls back into Python

* for every accepted time point (``SendData``): a :class:`Client`'s ``on_point(t)`` reads the
  values it needs through :meth:`NgSpiceShared.value`, which costs one memory read (the library
  reuses one ``vecvalues`` struct per vector for the whole run, so their addresses are taken once);
* for the value of every ``external`` source at every Newton iteration (``GetVSRCData``,
  ``GetISRCData`` of ``ngSpice_Init_Sync``): ``Client.vsrc(name, t)`` / ``Client.isrc(name, t)``.

What works with the Debian build of ngspice 39 and what does not (measured here):

* an external source must be written ``V1 n+ n- external`` (or ``I1 ...``).  The form of the
  ngspice manual's example, ``V1 n+ n- dc 0 external``, crashes the library (segmentation fault
  inside the transient set-up, before the first callback); ``external dc 0`` is rejected.
* callbacks from ngspice's background thread (``bg_run``) cost about 20 us each, because every
  call into Python from a foreign thread creates and destroys a thread state; in the calling
  thread they cost about 1 us.  :meth:`NgSpiceShared.run` therefore runs in the foreground.
* the library has process-wide state: there is one instance per process (:func:`shared`), the
  callbacks dispatch to the current :class:`Client`, and each run starts by removing the previous
  circuit and plots.
* ``ngSpice_SetBkpt`` adds a breakpoint of the running transient (the time step lands on it); a
  Python exception cannot cross the C stack, so a client that fails sets a flag and the source
  values turn NaN, which ends the transient within a few rejected steps.

Examples
--------
A voltage ramp set from Python across a 1 kohm resistor.  It needs ``libngspice``, so it is not
run as a doctest; it takes about 0.2 s and ``client.points`` ends at ``(1e-05, 1.0)`` after 61
accepted points:

.. code-block:: python

    from workbench.spice.libngspice import Client, shared

    class Ramp(Client):
        def on_init(self, names):
            self.i_v1, self.points = ng.index("v(1)"), []

        def on_point(self, t):
            self.points.append((t, ng.value(self.i_v1)))

        def vsrc(self, name, t):
            return 1e5 * t  # V1: 0.1 V per microsecond

    ng = shared()
    ng.load("* rc\\nV1 1 0 external\\nR1 1 0 1k\\n.tran 1u 10u uic\\n.end\\n")
    client = Ramp()
    ng.run(client)
"""

from __future__ import annotations

import ctypes as C
import ctypes.util
import math
import os
import re
import threading

import numpy as np

from ..core.errors import ExternalToolMissing, ParameterError, SimulationDiverged, SolverFailed

__all__ = ["NgSpiceShared", "Client", "shared", "find_libngspice", "LIB_ENV", "INSTALL_HINT"]

LIB_ENV = "WORKBENCH_LIBNGSPICE"  #: environment variable naming the shared library to load
INSTALL_HINT = "libngspice not found: install it with `apt-get install -y libngspice0`"
_DEFAULT_NAMES = ("libngspice.so.0", "libngspice.so")

# ngspice messages of a transient that did not converge (matched case-insensitively)
_DIVERGED = ("timestep too small", "singular matrix", "iteration limit reached", "gmin stepping failed",
             "source stepping failed", "transient solution failed", "simulation(s) aborted",
             "too many iterations without convergence")
_REJECTED = ("error on line", "unknown subckt", "could not find a valid modelname",
             "unable to find definition of model", "unknown device type", "syntax error",
             "unknown parameter", "undefined number", "circuit not parsed", "fatal error",
             "there aren't any circuits loaded", "no circuit loaded")


class _VecValues(C.Structure):
    _fields_ = [("name", C.c_char_p), ("creal", C.c_double), ("cimag", C.c_double),
                ("is_scale", C.c_bool), ("is_complex", C.c_bool)]


class _VecValuesAll(C.Structure):
    _fields_ = [("veccount", C.c_int), ("vecindex", C.c_int),
                ("vecsa", C.POINTER(C.POINTER(_VecValues)))]


class _VecInfo(C.Structure):
    _fields_ = [("number", C.c_int), ("vecname", C.c_char_p), ("is_real", C.c_bool),
                ("pdvec", C.c_void_p), ("pdvecscale", C.c_void_p)]


class _VecInfoAll(C.Structure):
    _fields_ = [("name", C.c_char_p), ("title", C.c_char_p), ("date", C.c_char_p),
                ("type", C.c_char_p), ("veccount", C.c_int), ("vecs", C.POINTER(C.POINTER(_VecInfo)))]


class _VectorInfo(C.Structure):
    _fields_ = [("v_name", C.c_char_p), ("v_type", C.c_int), ("v_flags", C.c_short),
                ("v_realdata", C.POINTER(C.c_double)), ("v_compdata", C.c_void_p),
                ("v_length", C.c_int)]


# the callback prototypes of sharedspice.h (NG_BOOL is C99 bool)
_SendChar = C.CFUNCTYPE(C.c_int, C.c_char_p, C.c_int, C.c_void_p)
_SendStat = C.CFUNCTYPE(C.c_int, C.c_char_p, C.c_int, C.c_void_p)
_ControlledExit = C.CFUNCTYPE(C.c_int, C.c_int, C.c_bool, C.c_bool, C.c_int, C.c_void_p)
# SendData and the source callbacks run at every time point / Newton iteration: their pointers are
# plain addresses (c_void_p converts to an int, cheaper than a ctypes pointer object)
_SendData = C.CFUNCTYPE(C.c_int, C.c_void_p, C.c_int, C.c_int, C.c_void_p)
_SendInitData = C.CFUNCTYPE(C.c_int, C.POINTER(_VecInfoAll), C.c_int, C.c_void_p)
_BGThreadRunning = C.CFUNCTYPE(C.c_int, C.c_bool, C.c_int, C.c_void_p)
_GetSRCData = C.CFUNCTYPE(C.c_int, C.c_void_p, C.c_double, C.c_void_p, C.c_int, C.c_void_p)
_GetSyncData = C.CFUNCTYPE(C.c_int, C.c_double, C.POINTER(C.c_double), C.c_double, C.c_int, C.c_int,
                           C.c_int, C.c_void_p)


class Client:
    """What a run asks of its caller; subclass and override what you use.

    Exceptions raised here cannot cross ngspice's C stack: :class:`NgSpiceShared` stores the first
    one, makes every external source return NaN (which ends the transient) and re-raises it from
    :meth:`NgSpiceShared.run`.
    """

    def on_init(self, names: tuple) -> None:
        """The plot's vector names (lower case, ngspice's spelling), before the first point."""

    def on_point(self, t: float) -> None:
        """An accepted time point ``t`` [s]; read values with :meth:`NgSpiceShared.value`."""

    def vsrc(self, name: str, t: float) -> float:
        """Value [V] of the external voltage source ``name`` (lower case) at time ``t`` [s]."""
        raise ParameterError(f"no value for the external voltage source {name!r}")

    def isrc(self, name: str, t: float) -> float:
        """Value [A] of the external current source ``name`` at time ``t`` [s]."""
        raise ParameterError(f"no value for the external current source {name!r}")


def find_libngspice(path: str | None = None) -> str:
    """Name or path of the ngspice shared library: ``path``, ``$WORKBENCH_LIBNGSPICE``, or the system's.

    Raises
    ------
    ExternalToolMissing
        If no library is given and none is installed.
    """
    name = path or os.environ.get(LIB_ENV)
    if name:
        return name
    found = ctypes.util.find_library("ngspice")
    if found:
        return found
    for cand in _DEFAULT_NAMES:
        try:
            C.CDLL(cand)
            return cand
        except OSError:
            continue
    raise ExternalToolMissing(INSTALL_HINT)


class NgSpiceShared:
    """The ngspice shared library of this process (use :func:`shared`).

    Parameters
    ----------
    path : str, optional
        Library to load (default :func:`find_libngspice`).

    Raises
    ------
    ExternalToolMissing
        If the library cannot be loaded (the message says how to install it).
    """

    def __init__(self, path: str | None = None):
        name = find_libngspice(path)
        try:
            lib = C.CDLL(name)
        except OSError as err:
            raise ExternalToolMissing(f"{INSTALL_HINT} (could not load {name!r}: {err})") from err
        missing = [f for f in ("ngSpice_Init", "ngSpice_Init_Sync", "ngSpice_Command", "ngSpice_Circ",
                               "ngGet_Vec_Info", "ngSpice_SetBkpt") if not hasattr(lib, f)]
        if missing:
            raise ExternalToolMissing(f"{name} is not ngspice's shared library (no {', '.join(missing)}); "
                                      + INSTALL_HINT)
        lib.ngSpice_Init.argtypes = [_SendChar, _SendStat, _ControlledExit, _SendData, _SendInitData,
                                     _BGThreadRunning, C.c_void_p]
        lib.ngSpice_Init_Sync.argtypes = [_GetSRCData, _GetSRCData, _GetSyncData, C.POINTER(C.c_int),
                                          C.c_void_p]
        lib.ngSpice_Command.argtypes = [C.c_char_p]
        lib.ngSpice_Circ.argtypes = [C.POINTER(C.c_char_p)]
        lib.ngGet_Vec_Info.argtypes = [C.c_char_p]
        lib.ngGet_Vec_Info.restype = C.POINTER(_VectorInfo)
        lib.ngSpice_SetBkpt.argtypes = [C.c_double]
        lib.ngSpice_SetBkpt.restype = C.c_bool
        self.path = name
        self._lib = lib
        self._lock = threading.Lock()
        self._log: list[str] = []
        self._client: Client | None = None
        self._error: BaseException | None = None
        self._exited = False
        self._names: tuple = ()
        self._slots: list = []
        self._tslot = None
        self._src_names: dict[int, str] = {}
        self._out_slots: dict[int, C.c_double] = {}
        self._on_point = self._vsrc = self._isrc = None
        self._idle()
        # the callback objects live as long as this instance (the library keeps their addresses)
        self._cb = (_SendChar(self._send_char), _SendStat(self._send_stat),
                    _ControlledExit(self._controlled_exit), _SendData(self._send_data),
                    _SendInitData(self._send_init), _BGThreadRunning(self._bg_running))
        self._cb_sync = (_GetSRCData(self._get_vsrc), _GetSRCData(self._get_isrc))
        self._ident = C.c_int(0)
        lib.ngSpice_Init(*self._cb, None)
        lib.ngSpice_Init_Sync(self._cb_sync[0], self._cb_sync[1], C.cast(None, _GetSyncData),
                              C.byref(self._ident), None)
        self.version = next((m.group(1) for line in self._log
                             if (m := re.search(r"ngspice-(\S+) shared library", line))), "?")

    # ---------------------------------------------------------------- callbacks (C -> Python)
    def _send_char(self, text, ident, user):
        self._log.append(text.decode("utf-8", "replace") if text else "")
        return 0

    def _send_stat(self, text, ident, user):
        return 0

    def _controlled_exit(self, status, immediate, quit_, ident, user):
        if not quit_:
            self._exited = True
        return 0

    def _bg_running(self, running, ident, user):
        return 0

    def _send_init(self, info, ident, user):
        try:
            v = info.contents
            self._names = tuple(v.vecs[i].contents.vecname.decode().lower() for i in range(v.veccount))
            self._slots, self._tslot = [], None
            if self._client is not None and self._error is None:
                self._client.on_init(self._names)
        except BaseException as err:  # noqa: BLE001 - stored and re-raised by run()
            self._fail(err)
        return 0

    def _send_data(self, data, count, ident, user):
        try:
            if self._tslot is None:
                self._take_slots(data)
            self._on_point(self._tslot.value)
        except BaseException as err:  # noqa: BLE001
            self._fail(err)
        return 0

    def _take_slots(self, data: int) -> None:
        # ngspice fills the same vecvalues structs at every point: take their addresses once
        vall = _VecValuesAll.from_address(data)
        self._slots = [C.c_double.from_address(C.addressof(vall.vecsa[i].contents) + _VecValues.creal.offset)
                       for i in range(vall.veccount)]
        self._tslot = self._slots[self._names.index("time")]

    def _get_vsrc(self, out, t, name, ident, user):
        try:
            v = self._vsrc(self._src_names.get(name) or self._source_name(name), t)
        except BaseException as err:  # noqa: BLE001
            self._fail(err)
            v = math.nan
        slot = self._out_slots.get(out)
        if slot is None:
            slot = self._out_slots[out] = C.c_double.from_address(out)
        slot.value = v
        return 0

    def _get_isrc(self, out, t, name, ident, user):
        try:
            v = self._isrc(self._src_names.get(name) or self._source_name(name), t)
        except BaseException as err:  # noqa: BLE001
            self._fail(err)
            v = math.nan
        C.c_double.from_address(out).value = v
        return 0

    def _source_name(self, address: int) -> str:
        name = self._src_names[address] = C.string_at(address).decode().lower()
        return name

    def _fail(self, err: BaseException) -> None:
        if self._error is None:
            self._error = err
        self._idle()

    def _idle(self) -> None:
        """No client (or a failed one): ignore points, sources return NaN (ends a transient)."""
        self._on_point = _ignore
        self._vsrc = self._isrc = _nan_source

    def _attach(self, client: Client) -> None:
        self._on_point, self._vsrc, self._isrc = client.on_point, client.vsrc, client.isrc

    # ---------------------------------------------------------------- API
    def value(self, index: int) -> float:
        """Value of vector ``index`` (position in the plot's names) at the current point."""
        return self._slots[index].value

    def index(self, name: str) -> int:
        """Position of vector ``name`` among the plot's names (valid from ``on_init``)."""
        try:
            return self._names.index(name.lower())
        except ValueError:
            raise ParameterError(f"ngspice has no vector {name!r}; the plot has: {', '.join(self._names)}") from None

    def command(self, cmd: str) -> list[str]:
        """Run one ngspice command; return the lines it printed."""
        n = len(self._log)
        self._lib.ngSpice_Command(cmd.encode())
        return self._log[n:]

    def load(self, netlist_text: str) -> None:
        """Remove the previous circuit and plots, then load ``netlist_text`` (must end with ``.end``).

        Raises
        ------
        ParameterError
            If ngspice rejects the netlist.
        """
        self._check_alive()
        self.clear()
        del self._log[:-200]
        n = len(self._log)
        lines = [ln for ln in netlist_text.splitlines()]
        arr = (C.c_char_p * (len(lines) + 1))(*[ln.encode() for ln in lines], None)
        rc = self._lib.ngSpice_Circ(arr)
        out = self._log[n:]
        bad = _first(out, _REJECTED)
        if rc != 0 or bad is not None or self._exited:
            raise ParameterError(f"ngspice rejected the netlist: {bad or ' | '.join(out[-4:])}")

    def clear(self) -> None:
        """Remove the loaded circuit and every plot (frees the stored vectors)."""
        self.command("destroy all")
        self.command("remcirc")

    def set_breakpoint(self, t: float) -> bool:
        """Add a breakpoint at ``t`` [s] (before or during a transient); False if ngspice refused it."""
        return bool(self._lib.ngSpice_SetBkpt(float(t)))

    def run(self, client: Client | None = None) -> list[str]:
        """Run the loaded circuit's analysis in this thread, calling back ``client``.

        Returns
        -------
        list of str
            What ngspice printed during the run.

        Raises
        ------
        BaseException
            The first exception a client callback raised (the run stopped there).
        SimulationDiverged
            ngspice did not converge (its message, with the time and node it names).
        SolverFailed
            ngspice asked to be detached (an unrecoverable error).
        """
        self._check_alive()
        with self._lock:
            self._client, self._error, self._slots, self._tslot, self._names = client, None, [], None, ()
            self._out_slots.clear()
            self._attach(client if client is not None else Client())
            n = len(self._log)
            try:
                self._lib.ngSpice_Command(b"run")
            finally:
                self._client = None
                self._idle()
            out = self._log[n:]
            err, self._error = self._error, None
        if err is not None:
            raise err
        if _first(out, ("interrupted",)) is not None:
            raise KeyboardInterrupt("ngspice run interrupted")
        if self._exited:
            raise SolverFailed("ngspice stopped with an unrecoverable error: " + " | ".join(out[-6:]))
        bad = _first(out, _DIVERGED)
        if bad is not None:
            raise SimulationDiverged(f"ngspice did not converge: {_context(out, bad)}")
        bad = _first(out, _REJECTED)
        if bad is not None:
            raise ParameterError(f"ngspice rejected the netlist: {_context(out, bad)}")
        return out

    def vector(self, name: str) -> np.ndarray:
        """A copy of the real vector ``name`` of the current plot (``time``, ``v(o)``, ``l1#branch``)."""
        p = self._lib.ngGet_Vec_Info(name.encode())
        if not p:
            raise ParameterError(f"ngspice has no vector {name!r}")
        v = p.contents
        if not v.v_realdata or v.v_length <= 0:
            return np.empty(0)
        return np.ctypeslib.as_array(v.v_realdata, shape=(v.v_length,)).copy()

    @property
    def log(self) -> list[str]:
        """Everything ngspice printed so far (``stdout ...`` / ``stderr ...`` lines)."""
        return list(self._log)

    def _check_alive(self) -> None:
        if self._exited:
            raise SolverFailed("the ngspice library stopped after an unrecoverable error; start a new process")


def _first(lines, patterns) -> str | None:
    for line in lines:
        low = line.lower()
        if any(p in low for p in patterns):
            return line.strip()
    return None


def _context(lines, line: str, n: int = 4) -> str:
    try:
        k = next(i for i, s in enumerate(lines) if s.strip() == line)
    except StopIteration:
        return line
    return " | ".join(s.replace("stderr ", "").replace("stdout ", "").strip()
                      for s in lines[k:k + n] if s.strip() not in ("", "stderr", "stdout"))


def _ignore(t: float) -> None:
    return None


def _nan_source(name: str, t: float) -> float:
    return math.nan


_SHARED: NgSpiceShared | None = None
_SHARED_LOCK = threading.Lock()


def shared(path: str | None = None) -> NgSpiceShared:
    """The process's :class:`NgSpiceShared` (loaded on first use).

    Raises
    ------
    ExternalToolMissing
        If libngspice is not installed (or ``path`` / ``$WORKBENCH_LIBNGSPICE`` cannot be loaded).
    """
    global _SHARED
    with _SHARED_LOCK:
        if _SHARED is None:
            _SHARED = NgSpiceShared(path)
        elif path is not None and path != _SHARED.path:
            raise ParameterError(f"libngspice {_SHARED.path!r} is already loaded in this process; "
                                 f"cannot load {path!r} as well")
        return _SHARED
