"""Running ngspice in batch mode and reading its results.

:func:`run_transient` runs a transient netlist (for example from :func:`workbench.spice.netlist.netlist`)
with ``ngspice -b`` in a temporary directory: it appends a ``.control`` section that runs the
analysis and writes the requested vectors to a raw file, reads the file (binary by default, ASCII
on request; both formats are parsed here, without third-party readers), and checks the log and the
data.  The failures it tells apart:

* the ngspice binary is missing: :class:`~workbench.core.errors.ExternalToolMissing`;
* ngspice rejects the netlist (syntax, unknown model or node): :class:`~workbench.core.errors.ParameterError`;
* the analysis does not converge ("timestep too small", singular matrix, aborted run), stops
  before the end time, returns non-finite values, or runs past ``timeout_s``:
  :class:`~workbench.core.errors.SimulationDiverged`, with ngspice's own message.

:func:`pv_iv_sweep` and :func:`diode_iv_sweep` run DC sweeps of the netlist's PV-module and
diode subcircuits: independent checks of the SPICE translation against :mod:`workbench.model.pv` and
the workbench's piecewise-linear diode.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import ExternalToolMissing, ParameterError, SimulationDiverged, SolverFailed
from ..core.validation import check_positive, check_range
from ..model.plant import Plant
from ..model.topology import STATE_NAMES
from .netlist import STANDARD_VECTORS, diode_dc_netlist, pv_dc_netlist

__all__ = [
    "TransientResult",
    "RawData",
    "run_transient",
    "run_dc",
    "pv_iv_sweep",
    "diode_iv_sweep",
    "find_ngspice",
    "parse_raw",
    "NGSPICE_ENV",
    "INSTALL_HINT",
]

NGSPICE_ENV = "WORKBENCH_NGSPICE"  #: environment variable naming the ngspice binary to use
INSTALL_HINT = "ngspice not found: install it with `apt-get install -y ngspice`"
_RAW_FORMATS = ("binary", "ascii")

# ngspice messages of a transient that did not converge (matched case-insensitively)
_DIVERGED = ("timestep too small", "singular matrix", "simulation(s) aborted", "simulation aborted",
             "transient solution failed", "iteration limit reached", "gmin stepping failed",
             "source stepping failed", "too many iterations without convergence")
# messages of a netlist ngspice could not read
_REJECTED = ("error on line", "unknown subckt", "could not find a valid modelname",
             "unable to find definition of model", "unknown device type", "no circuit loaded",
             "there aren't any circuits loaded", "syntax error", "unknown parameter",
             "is not available", "no such vector", "undefined number", "circuit not parsed",
             "fatal error", "error: ")


def find_ngspice(binary: str | None = None) -> str:
    """Path of the ngspice binary: ``binary``, else ``$WORKBENCH_NGSPICE``, else ``ngspice`` on PATH.

    Raises
    ------
    ExternalToolMissing
        If it cannot be found.
    """
    name = binary or os.environ.get(NGSPICE_ENV) or "ngspice"
    path = shutil.which(name)
    if path is None:
        raise ExternalToolMissing(f"{INSTALL_HINT} (looked for {name!r})")
    return path


@dataclass(frozen=True)
class RawData:
    """Contents of one ngspice raw file (one plot).

    Attributes
    ----------
    plotname : str
        ``Transient Analysis``, ``DC transfer characteristic``, ...
    names : tuple of str
        Variable names as ngspice wrote them, the scale (time or sweep) first.
    data : ndarray (n_points, n_vars)
        Values, one column per name.
    """

    plotname: str
    names: tuple
    data: np.ndarray = field(repr=False)


def parse_raw(raw: bytes) -> RawData:
    """Parse an ngspice raw file (ASCII or binary, real data, one plot).

    Raises
    ------
    SolverFailed
        If the file is malformed or truncated.
    """
    for marker in (b"Binary:\n", b"Values:\n"):
        pos = raw.find(marker)
        if pos >= 0:
            break
    else:
        raise SolverFailed("ngspice raw file has neither a 'Binary:' nor a 'Values:' section")
    header = raw[:pos].decode("utf-8", errors="replace")
    body = raw[pos + len(marker):]
    fields: dict[str, str] = {}
    var_lines: list[str] = []
    in_vars = False
    for line in header.splitlines():
        if in_vars:
            if line.startswith(("\t", " ")):
                var_lines.append(line)
                continue
            in_vars = False
        key, _, value = line.partition(":")
        if key == "Variables":
            in_vars = True
        else:
            fields[key.strip()] = value.strip()
    try:
        n_vars = int(fields["No. Variables"])
        n_points = int(fields["No. Points"])
    except (KeyError, ValueError) as err:
        raise SolverFailed(f"ngspice raw file header is malformed: {fields}") from err
    if "complex" in fields.get("Flags", "").lower():
        raise SolverFailed("ngspice raw file holds complex data; only real (tran, dc) plots are read")
    names = tuple(v.split()[1] for v in var_lines)
    if len(names) != n_vars:
        raise SolverFailed(f"ngspice raw file lists {len(names)} variables, header says {n_vars}")
    if marker == b"Binary:\n":
        count = len(body) // (8 * n_vars)
        data = np.frombuffer(body[:count * 8 * n_vars], dtype="<f8").reshape(count, n_vars)
    else:
        # each point: index, then n_vars values (the scale first), all whitespace-separated
        flat = np.array(body.split(), dtype=float)
        count = flat.size // (n_vars + 1)
        data = flat[:count * (n_vars + 1)].reshape(count, n_vars + 1)[:, 1:]
    if count < n_points:
        raise SolverFailed(f"ngspice raw file is truncated: {count} of {n_points} points")
    return RawData(fields.get("Plotname", ""), names, np.array(data[:n_points], dtype=float))


@dataclass(frozen=True)
class TransientResult:
    """Waveforms of one ngspice transient run.

    Attributes
    ----------
    t_s : ndarray (n,)
        Time points [s] (ngspice's own, non-uniform: averages must be time-weighted).
    signals : dict of str -> ndarray (n,)
        Named waveforms [V or A], one per requested vector.
    expressions : dict of str -> str
        The ngspice expression of each name.
    wall_s : float
        Wall time of the ngspice process [s] (start-up, analysis and writing the raw file).
    parse_s : float
        Time spent reading the raw file [s].
    log : str
        ngspice's standard output and error.
    """

    t_s: np.ndarray = field(repr=False)
    signals: dict = field(repr=False)
    expressions: dict
    wall_s: float
    parse_s: float = 0.0
    log: str = field(default="", repr=False)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no vector {name!r}; available: {', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    @property
    def names(self) -> tuple:
        """Names of the waveforms."""
        return tuple(self.signals)

    @property
    def states(self) -> np.ndarray:
        """States ``(n, 6)`` in the order of :data:`workbench.model.topology.STATE_NAMES` (needs those vectors)."""
        missing = [s for s in STATE_NAMES if s not in self.signals]
        if missing:
            raise KeyError(f"the run did not record the state vector(s) {', '.join(missing)}")
        return np.column_stack([self.signals[s] for s in STATE_NAMES])

    def resample(self, dt: float) -> TransientResult:
        """The waveforms linearly interpolated onto the uniform grid ``k dt`` inside the run.

        On a grid of ``T_sw / n`` the peak-to-peak values leave out the nanosecond current spikes
        of the diode turn-on (the ``c_oss`` discharging into the diode while ngspice's step catches
        up, within ``reltol``), which the Co ESR turns into v_out spikes of 0.02-0.04 V at the
        nominal point: 15-30 % of the 0.12 V ripple the circuit has without them.
        """
        dt = check_positive("dt", dt, "s")
        k0, k1 = math.ceil(self.t_s[0] / dt - 1e-9), math.floor(self.t_s[-1] / dt + 1e-9)
        if k1 - k0 < 1:
            raise ParameterError(f"dt = {dt:g} s leaves fewer than two points in the run")
        t = np.arange(k0, k1 + 1) * dt
        t = np.clip(t, self.t_s[0], self.t_s[-1])
        signals = {n: np.interp(t, self.t_s, y) for n, y in self.signals.items()}
        return TransientResult(t, signals, dict(self.expressions), self.wall_s, self.parse_s, self.log)

    def window(self, last: float = 0.2) -> np.ndarray:
        """Boolean mask of the points in the last fraction ``last`` of the run."""
        check_range("last", last, 0.0, 1.0, low_inclusive=False)
        t0 = self.t_s[-1] - last * (self.t_s[-1] - self.t_s[0])
        return self.t_s >= t0

    def mean(self, name: str, last: float = 0.2) -> float:
        """Time-weighted (trapezoidal) average of ``name`` over the last fraction ``last`` of the run."""
        m = self.window(last)
        t, y = self.t_s[m], self[name][m]
        if t.size < 2:
            return float(y[-1])
        return float(np.trapezoid(y, t) / (t[-1] - t[0]))

    def ripple(self, name: str, last: float = 0.2, period: float | None = None) -> float:
        """Peak-to-peak value of ``name`` over the last fraction ``last`` of the run.

        With ``period`` [s] (the switching period) it is the mean of the peak-to-peak values of the
        whole periods in the window (counted from t = 0), which leaves out a slow drift or a
        low-frequency oscillation that the plain peak-to-peak includes.  Take it on
        :meth:`resample` ``(T_sw / 200)`` to leave out the nanosecond spikes of diode turn-on.
        """
        m = self.window(last)
        t, y = self.t_s[m], self[name][m]
        if period is None:
            return float(np.ptp(y))
        period = check_positive("period", period, "s")
        k = np.floor(t / period * (1 + 1e-12)).astype(np.int64)
        ks = np.unique(k)[1:-1]  # whole periods only
        if ks.size == 0:
            raise ParameterError(f"the window ({t[-1] - t[0]:g} s) holds no whole period of {period:g} s")
        idx = np.searchsorted(k, np.r_[ks, ks[-1] + 1])
        pp = np.maximum.reduceat(y, idx[:-1]) - np.minimum.reduceat(y, idx[:-1])
        return float(np.mean(pp[: ks.size]))


_SUFFIX = {"t": 1e12, "g": 1e9, "meg": 1e6, "k": 1e3, "mil": 25.4e-6, "m": 1e-3, "u": 1e-6,
           "n": 1e-9, "p": 1e-12, "f": 1e-15}
_NUM = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)(meg|mil|[tgkmunpf])?[a-z]*$", re.I)


def _spice_number(token: str) -> float:
    m = _NUM.match(token.strip())
    if not m:
        raise ParameterError(f"{token!r} is not a SPICE number")
    return float(m.group(1)) * _SUFFIX.get((m.group(2) or "").lower(), 1.0)


def _logical_lines(text: str) -> list[str]:
    """Netlist lines with ``+`` continuations joined and comments dropped."""
    out: list[str] = []
    for i, line in enumerate(text.splitlines()):
        s = line.strip()
        if i == 0 or not s or s.startswith("*"):
            continue
        if s.startswith("+") and out:
            out[-1] += " " + s[1:]
        else:
            out.append(s)
    return out


def _tran_stop(text: str) -> float:
    for line in _logical_lines(text):
        if line.lower().startswith(".tran"):
            tokens = [t for t in line.split()[1:] if t.lower() != "uic"]
            if len(tokens) < 2:
                raise ParameterError(f"the netlist's .tran line {line!r} has no stop time")
            return _spice_number(tokens[1])
    raise ParameterError("the netlist has no .tran line")


def _with_control(text: str, commands: Sequence[str]) -> str:
    if re.search(r"^\s*\.control\b", text, re.I | re.M):
        raise ParameterError("the netlist already has a .control section; run it with ngspice directly, "
                             "or remove the section (the workbench adds its own)")
    block = ".control\n" + "\n".join(commands) + "\nquit\n.endc\n"
    lines = text.rstrip("\n").split("\n")
    for k in range(len(lines) - 1, -1, -1):
        if lines[k].strip().lower() == ".end":
            return "\n".join(lines[:k]) + "\n" + block + ".end\n"
    return "\n".join(lines) + "\n" + block + ".end\n"


def _first_matching(log: str, patterns) -> str | None:
    for line in log.splitlines():
        low = line.lower()
        if any(p in low for p in patterns):
            return line.strip()
    return None


def _context(log: str, line: str, n: int = 4) -> str:
    lines = log.splitlines()
    try:
        k = next(i for i, s in enumerate(lines) if s.strip() == line)
    except StopIteration:
        return line
    return " | ".join(s.strip() for s in lines[k:k + n] if s.strip())


def _run(text: str, commands: Sequence[str], timeout_s: float, binary: str | None,
         raw_format: str) -> tuple[RawData | None, str, float]:
    exe = find_ngspice(binary)
    deck = _with_control(text, [f"set filetype={raw_format}", *commands])
    with tempfile.TemporaryDirectory(prefix="workbench-ngspice-") as tmp:
        cir = Path(tmp) / "circuit.cir"
        cir.write_text(deck)
        t0 = time.perf_counter()
        try:
            proc = subprocess.run([exe, "-n", "-b", cir.name], cwd=tmp, capture_output=True,
                                  timeout=timeout_s, stdin=subprocess.DEVNULL)
        except FileNotFoundError as err:
            raise ExternalToolMissing(f"{INSTALL_HINT} ({err})") from err
        except subprocess.TimeoutExpired as err:
            raise SimulationDiverged(
                f"ngspice did not finish within timeout_s = {timeout_s:g} s (a very small time step "
                "or a long window; raise timeout_s if the run is only long)") from err
        wall = time.perf_counter() - t0
        log = (proc.stdout or b"").decode("utf-8", "replace") + (proc.stderr or b"").decode("utf-8", "replace")
        raw_path = Path(tmp) / "out.raw"
        raw = parse_raw(raw_path.read_bytes()) if raw_path.exists() and raw_path.stat().st_size else None
    return raw, log, wall


def _check_log(log: str, raw: RawData | None):
    bad = _first_matching(log, _DIVERGED)
    if bad is not None:
        raise SimulationDiverged(f"ngspice did not converge: {_context(log, bad)}")
    missing = _first_matching(log, ("is not available", "no such vector"))
    if missing is not None:
        raise ParameterError(f"ngspice has no such vector ({missing}); vectors must be saved by the "
                             "netlist's .save line: pass them in netlist(..., save=...)")
    rejected = _first_matching(log, _REJECTED)
    if rejected is not None:
        raise ParameterError(f"ngspice rejected the netlist: {_context(log, rejected)}")
    if raw is None or raw.data.shape[0] == 0:
        tail = " | ".join(s.strip() for s in log.strip().splitlines()[-6:])
        raise SolverFailed(f"ngspice wrote no results; its last messages: {tail}")


def _vector_map(vectors) -> dict[str, str]:
    if isinstance(vectors, str):
        vectors = (vectors,)
    if isinstance(vectors, Mapping):
        out = {str(k): str(v) for k, v in vectors.items()}
    else:
        out = {str(v): STANDARD_VECTORS.get(str(v), str(v)) for v in vectors}
    if not out:
        raise ParameterError("vectors must name at least one vector")
    bad = [e for e in out.values() if not e or any(ch.isspace() for ch in e)]
    if bad:
        raise ParameterError(f"vector expressions must not be empty or contain spaces: {bad}")
    return out


def run_transient(netlist_text: str, *, vectors=STANDARD_VECTORS, timeout_s: float = 600.0,
                  binary: str | None = None, raw_format: str = "binary") -> TransientResult:
    """Run a transient netlist in ngspice batch mode and return the named waveforms.

    Parameters
    ----------
    netlist_text : str
        A netlist with a ``.tran`` line and no ``.control`` section (as :func:`workbench.spice.netlist.netlist`
        writes it).
    vectors : mapping or sequence of str
        What to return: a mapping ``name -> ngspice expression`` (default
        :data:`workbench.spice.netlist.STANDARD_VECTORS`: ``v_out``, ``v_pv``, ``i_L1``, ``i_L2``,
        ``i_L3``, ``v_c``, ``v_Cin``, ``v_C1``, ``v_Co``), or a sequence of standard names and/or
        expressions such as ``'v(o,r)'`` (each keyed by itself).  Expressions must not contain
        spaces, and the nodes and branches they use must be in the netlist's ``.save`` line.
    timeout_s : float
        Wall-time limit of the ngspice process [s].
    binary : str, optional
        The ngspice executable (default ``$WORKBENCH_NGSPICE`` or ``ngspice`` on PATH).
    raw_format : {"binary", "ascii"}
        Raw file format ngspice writes.  Binary is the default: for a 30 ms window of the converter
        (250 000 points) ASCII makes ngspice's writing 1.5 s slower and the file 3x larger.

    Returns
    -------
    TransientResult

    Raises
    ------
    ExternalToolMissing
        ngspice is not installed.
    ParameterError
        ngspice rejected the netlist, or the arguments are invalid.
    SimulationDiverged
        The analysis did not converge, ended early, produced non-finite values, or timed out.
    """
    if raw_format not in _RAW_FORMATS:
        raise ParameterError(f"raw_format = {raw_format!r} is unknown; allowed: {', '.join(_RAW_FORMATS)}")
    timeout_s = check_positive("timeout_s", timeout_s, "s")
    vec = _vector_map(vectors)
    t_stop = _tran_stop(netlist_text)
    raw, log, wall = _run(netlist_text, ["run", "write out.raw " + " ".join(vec.values())],
                          timeout_s, binary, raw_format)
    _check_log(log, raw)
    t1 = time.perf_counter()
    if raw.names[0].lower() != "time" or len(raw.names) != len(vec) + 1:
        raise SolverFailed(f"ngspice wrote vectors {raw.names}, expected time and {tuple(vec.values())}")
    t = raw.data[:, 0].copy()
    if t[-1] < t_stop * (1.0 - 1e-6):
        raise SimulationDiverged(f"ngspice stopped at t = {t[-1]:.6g} s before the end time {t_stop:.6g} s: "
                                 + " | ".join(s.strip() for s in log.strip().splitlines()[-4:]))
    signals = {name: raw.data[:, k + 1].copy() for k, name in enumerate(vec)}
    for name, y in signals.items():
        if not np.all(np.isfinite(y)):
            k = int(np.flatnonzero(~np.isfinite(y))[0])
            raise SimulationDiverged(f"ngspice returned a non-finite {name} at t = {t[k]:.6g} s")
    return TransientResult(t, signals, vec, wall, time.perf_counter() - t1, log)


def run_dc(netlist_text: str, vectors: Sequence[str], *, timeout_s: float = 60.0,
           binary: str | None = None) -> dict[str, np.ndarray]:
    """Run a netlist with a ``.dc`` sweep; return the sweep values (key ``"sweep"``) and ``vectors``."""
    vec = _vector_map(vectors)
    raw, log, _wall = _run(netlist_text, ["run", "write out.raw " + " ".join(vec.values())],
                           check_positive("timeout_s", timeout_s, "s"), binary, "binary")
    _check_log(log, raw)
    out = {"sweep": raw.data[:, 0].copy()}
    out.update({name: raw.data[:, k + 1].copy() for k, name in enumerate(vec)})
    return out


def pv_iv_sweep(plant: Plant, irradiance: float, temperature_C: float | None, v_values,
                *, binary: str | None = None) -> np.ndarray:
    """PV module current [A] at each voltage of ``v_values`` [V], by a DC sweep in ngspice.

    The module is the netlist's PV subcircuit (:func:`workbench.spice.netlist.pv_subcircuit`); comparing
    the result with :func:`workbench.model.pv.current` checks the SPICE translation (diode ``N`` from
    ``n_ns_vth``, no temperature scaling) and the workbench's Lambert-W solution at once.

    Parameters
    ----------
    plant : Plant
    irradiance : float
        Irradiance [W/m2], 0-1500.
    temperature_C : float or None
        Cell temperature [degC]; None for the plant's.
    v_values : array_like
        Terminal voltages [V], any order.

    Returns
    -------
    ndarray
        Currents [A] out of the module's + terminal, shaped like ``v_values``.
    """
    T = plant.load.temperature_C if temperature_C is None else temperature_C
    T = check_range("temperature_C", T, -40.0, 100.0, "degC")
    g = check_range("irradiance", irradiance, 0.0, 1500.0, "W/m2")
    v = np.asarray(v_values, dtype=float)
    text = pv_dc_netlist(plant.pv.at(g, T), T, v.ravel())
    res = run_dc(text, {"i": "i(BPV)", "v": "v(pos)"}, binary=binary)
    return res["i"][: v.size].reshape(v.shape)


def diode_iv_sweep(plant: Plant, currents, *, devices: str = "ideal", temperature_C: float | None = None,
                   binary: str | None = None) -> np.ndarray:
    """Voltage [V] across the netlist's diode at each forward current of ``currents`` [A] (DC sweep).

    ``devices="ideal"`` measures the piecewise-linear construction (compare with
    ``diode_v_f + diode_r_d * i``), ``"spice"`` the MUR840 model.
    """
    i = np.asarray(currents, dtype=float)
    text = diode_dc_netlist(plant, i.ravel(), temperature_C, devices)
    res = run_dc(text, {"v": "v(a)"}, binary=binary)
    return res["v"][: i.size].reshape(i.shape)
