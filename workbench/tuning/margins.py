"""Sampled duty loops and their stability margins, for any linear(ised) controller.

The loop model is exact for a digital controller that samples the averaged plant every ``N``
switching periods at the start of a period and applies its duty, held by the PWM (a zero-order
hold), ``delay_periods`` periods later (the simulator of :mod:`workbench.sim.switched` has ``N = 1``
and a one-period computation delay).  With ``Tc = N T_sw`` and the delay ``tau = q Tc + r``
(``0 <= r < Tc``) the averaged linearisation ``x' = A x + B d``, ``y = C x + D d`` becomes the
modified-ZOH discrete system (Franklin, Powell & Workman, *Digital Control of Dynamic Systems*,
3rd ed., sec. 4.3.4)::

    x[k+1] = Phi x[k] + Gamma1 d[k-q-1] + Gamma0 d[k-q]
    Phi = e^{A Tc},  Gamma0 = int_0^{Tc-r} e^{A s} ds B,  Gamma1 = e^{A (Tc-r)} int_0^r e^{A s} ds B

with the past duties as extra states; for ``N = 1`` and one period of delay it is the
ZOH-discretised plant times ``z^-1`` (``control.c2d(..., 'zoh')``), no Pade approximation.

The loop is broken at the duty input.  A controller is given as a discrete transfer function
``C_e`` from the error ``e = v_ref - v_out`` [V] to the duty, optionally with a second channel
``C_pv`` from the PV-voltage deviation [V]: ``d = C_e e + C_pv v_pv``.  The return ratio is then
``L = C_e P_vout - C_pv P_vpv`` (negative-feedback convention, ``1 + L`` the return difference), so
a PID, an ANN linearised at an operating point (its sensitivities to ``v_out`` and ``v_pv``) or any
other linear controller are analysed by the same functions.
"""

from __future__ import annotations

import cmath
import functools
import math
from dataclasses import dataclass, field

import control
import numpy as np
from scipy import linalg, optimize

from ..core.errors import ParameterError
from ..core.validation import check_positive, check_range
from ..model.linear import Linearisation

__all__ = [
    "MarginSpec",
    "SampledPlant",
    "sampled_plant",
    "LoopModel",
    "loop_model",
    "Margins",
    "margins",
    "loop_margins",
    "frequency_grid",
]


@dataclass(frozen=True)
class MarginSpec:
    """Robustness requirement of a loop.

    Parameters
    ----------
    pm_min_deg : float
        Smallest admissible phase margin [deg], in [0, 90).
    gm_min_db : float
        Smallest admissible gain margin [dB], >= 0; it holds in both directions
        (``|gm_db| >= gm_min_db``, see :attr:`Margins.gm_db`).
    ms_max : float
        Largest admissible peak sensitivity ``max |1/(1+L)|`` [-], > 1.
    mt_max : float or None
        Largest admissible peak complementary sensitivity ``max |L/(1+L)|`` [-], > 1 (limits the
        resonance peak of the reference response); None: no requirement.
    """

    pm_min_deg: float = 45.0
    gm_min_db: float = 6.0
    ms_max: float = 1.7
    mt_max: float | None = None

    def __post_init__(self):
        check_range("pm_min_deg", self.pm_min_deg, 0.0, 90.0, "deg", high_inclusive=False)
        check_range("gm_min_db", self.gm_min_db, 0.0, None, "dB")
        check_range("ms_max", self.ms_max, 1.0, None, low_inclusive=False)
        if self.mt_max is not None:
            check_range("mt_max", self.mt_max, 1.0, None, low_inclusive=False)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"pm_min_deg": self.pm_min_deg, "gm_min_db": self.gm_min_db, "ms_max": self.ms_max,
                "mt_max": self.mt_max}


# ---------------------------------------------------------------------------------------------
# sampled plant


@dataclass(frozen=True)
class SampledPlant:
    """The averaged plant seen by a digital controller (exact sampling, ZOH and delay).

    Attributes
    ----------
    ss : control.StateSpace
        Discrete system, sample time ``dt`` [s], input the duty [-], outputs ``v_out`` and
        ``v_pv`` [V] (deviations from the operating point).
    lin : Linearisation
        The averaged linearisation it was built from.
    f_sw_hz : float
        Switching frequency [Hz].
    periods_per_sample : int
        Switching periods per control sample ``N``.
    delay_periods : int
        Computation delay [switching periods].
    """

    ss: control.StateSpace = field(repr=False)
    lin: Linearisation = field(repr=False)
    f_sw_hz: float
    periods_per_sample: int
    delay_periods: int

    @property
    def dt(self) -> float:
        """Control sample time [s]."""
        return self.periods_per_sample / self.f_sw_hz

    def frequency_response(self, omega) -> np.ndarray:
        """Complex responses ``(2, n)`` of ``v_out`` and ``v_pv`` at ``omega`` [rad/s]."""
        return _ss_response(self.ss, np.exp(1j * np.asarray(omega, float) * self.dt))[:, 0, :]


def _int_expm(A: np.ndarray, B: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A t}, int_0^t e^{A s} ds B)`` by one augmented matrix exponential."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * t, B * t
    E = linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def _int_param(name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ParameterError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def sampled_plant(lin: Linearisation, f_sw_hz: float, *, periods_per_sample: int = 1,
                  delay_periods: int = 1) -> SampledPlant:
    """Discretise the duty channels of a linearisation exactly (ZOH, fractional delay).

    Parameters
    ----------
    lin : Linearisation
        Averaged small-signal model (:func:`workbench.model.linear.linearise`).
    f_sw_hz : float
        Switching frequency [Hz]; the control sample time is ``periods_per_sample / f_sw_hz``.
    periods_per_sample : int, optional
        Switching periods per control sample (default 1).
    delay_periods : int, optional
        Switching periods between the sampling instant and the first period with the new duty
        (default 1, the simulator's computation delay).

    Returns
    -------
    SampledPlant

    Examples
    --------
    >>> import control
    >>> from workbench.model.linear import linearise
    >>> from workbench.model.plant import load_plant
    >>> sp = sampled_plant(linearise(load_plant(), 1000.0, 250.0), 30e3)
    >>> sp.ss.dt == 1 / 30e3, sp.ss.nstates   # six plant states and one of the delay
    (True, 7)
    >>> [round(float(g)) for g in control.dcgain(sp.ss).ravel()]   # v_out, v_pv [V per unit duty]
    [1073, -19]
    """
    f_sw = check_positive("f_sw_hz", f_sw_hz, "Hz")
    N = _int_param("periods_per_sample", periods_per_sample, 1)
    delay = _int_param("delay_periods", delay_periods, 0)
    key = (id(lin), f_sw, N, delay)
    hit = _SAMPLED.get(key)
    if hit is not None and hit[0] is lin:  # the same linearisation object: its discretisation again
        return hit[1]
    sp = _sampled_plant(lin, f_sw, N, delay)
    if len(_SAMPLED) >= _SAMPLED_MAX:
        _SAMPLED.clear()
    _SAMPLED[key] = (lin, sp)  # the entry holds `lin`, so its id is not reused while it is cached
    return sp


_SAMPLED: dict = {}
_SAMPLED_MAX = 4096
"""Discretisations by linearisation object: a design sweep (the margin table, the convex-concave
responses, the step responses and every trade-off design on the same grid) discretises each
grid point once."""


def _sampled_plant(lin: Linearisation, f_sw: float, N: int, delay: int) -> SampledPlant:
    Tc, T = N / f_sw, 1.0 / f_sw
    q, r_per = divmod(delay, N)
    r = r_per * T
    A, B = lin.A, lin.B[:, [0]]
    C, D = lin.C[:2, :], lin.D[:2, [0]]
    n = A.shape[0]
    Phi, G_full = _int_expm(A, B, Tc)
    if r > 0.0:
        E_rest, G0 = _int_expm(A, B, Tc - r)
        _, Gr = _int_expm(A, B, r)
        G1 = E_rest @ Gr
        taps = {q: G0, q + 1: G1}  # x[k+1] += taps[j] d[k-j]
        d_now = q + 1  # duty in effect at the sampling instant: d[k-q-1]
    else:
        taps = {q: G_full}
        d_now = q
    n_mem = max(taps)  # past duties d[k-1] .. d[k-n_mem] kept as states
    na = n + n_mem
    Ad = np.zeros((na, na))
    Bd = np.zeros((na, 1))
    Cd = np.zeros((2, na))
    Dd = np.zeros((2, 1))
    Ad[:n, :n] = Phi
    Cd[:, :n] = C
    for j, G in taps.items():
        if j == 0:
            Bd[:n] += G
        else:
            Ad[:n, n + j - 1:n + j] += G
    if n_mem:
        Bd[n, 0] = 1.0
        for i in range(1, n_mem):
            Ad[n + i, n + i - 1] = 1.0
    if d_now == 0:
        Dd += D
    else:
        Cd[:, n + d_now - 1:n + d_now] += D
    ss = control.ss(Ad, Bd, Cd, Dd, Tc, inputs=["duty"], outputs=["v_out", "v_pv"])
    return SampledPlant(ss, lin, f_sw, N, delay)


def _ss_response(sys: control.StateSpace, z: np.ndarray) -> np.ndarray:
    """``C (zI - A)^-1 B + D`` at complex points ``z``: shape ``(n_out, n_in, n_z)``."""
    A, B, C, D = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    if A.shape[0] == 0:
        return np.repeat(D[:, :, None].astype(complex), z.size, axis=2)
    M = z[:, None, None] * np.eye(A.shape[0])[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B, (z.size,) + B.shape))
    H = np.einsum("oi,ziu->zou", C, X) + D[None]
    return np.moveaxis(H, 0, 2)


def _as_discrete(name: str, sys, dt: float) -> control.StateSpace:
    if not isinstance(sys, control.LTI):
        raise ParameterError(f"{name} must be a python-control LTI system (TransferFunction or "
                             f"StateSpace), got {type(sys).__name__}")
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ParameterError(f"{name} must be SISO, got {sys.noutputs}x{sys.ninputs}")
    if not sys.isdtime(strict=True) or not math.isclose(float(sys.dt), dt, rel_tol=1e-9):
        raise ParameterError(f"{name} must be discrete-time with dt = {dt:.6g} s (the control "
                             f"sample time), got dt = {sys.dt}")
    ss = control.ss(sys)
    return control.ss(ss.A, ss.B, ss.C, ss.D, dt)


# ---------------------------------------------------------------------------------------------
# loop


@dataclass(frozen=True)
class LoopModel:
    """The duty loop of one operating point, broken at the duty input.

    Attributes
    ----------
    plant : SampledPlant
    c_e : control.StateSpace
        Controller channel from ``e = v_ref - v_out`` [V] to the duty [-].
    c_pv : control.StateSpace or None
        Controller channel from the PV-voltage deviation [V] to the duty [-].
    """

    plant: SampledPlant
    c_e: control.StateSpace = field(repr=False)
    c_pv: control.StateSpace | None = field(default=None, repr=False)

    @property
    def dt(self) -> float:
        """Control sample time [s]."""
        return self.plant.dt

    @functools.cached_property
    def realisation(self) -> tuple:
        """``(A, B, C, D)`` of the return ratio ``L = C_e P_vout - C_pv P_vpv`` as one SISO system
        (the plant's states, then each channel's; ``B`` and ``C`` as 1-D arrays, ``D`` a float)."""
        P = self.plant.ss
        Ap, Bp, Cp, Dp = (np.asarray(m, float) for m in (P.A, P.B, P.C, P.D))
        chans = [(self.c_e, 1.0, 0)] + ([(self.c_pv, -1.0, 1)] if self.c_pv is not None else [])
        n = Ap.shape[0] + sum(c.nstates for c, _, _ in chans)
        A, B, C = np.zeros((n, n)), np.zeros(n), np.zeros(n)
        np_ = Ap.shape[0]
        A[:np_, :np_], B[:np_] = Ap, Bp[:, 0]
        D = 0.0
        i = np_
        for c, sign, row in chans:  # channel input: plant output `row`; its output adds with `sign`
            Ac, Bc, Cc, Dc = (np.asarray(m, float) for m in (c.A, c.B, c.C, c.D))
            k = Ac.shape[0]
            A[i:i + k, i:i + k] = Ac
            A[i:i + k, :np_] = np.outer(Bc[:, 0], Cp[row])
            B[i:i + k] = Bc[:, 0] * Dp[row, 0]
            C[:np_] += sign * Dc[0, 0] * Cp[row]
            C[i:i + k] = sign * Cc[0]
            D += sign * Dc[0, 0] * Dp[row, 0]
            i += k
        return A, B, C, float(D)

    def return_ratio(self, omega) -> np.ndarray:
        """``L(e^{j omega dt}) = C_e P_vout - C_pv P_vpv`` at ``omega`` [rad/s] (:attr:`realisation`)."""
        A, B, C, D = self.realisation
        z = np.exp(1j * np.asarray(omega, float) * self.dt)
        if A.shape[0] == 0:
            return np.full(z.shape, complex(D))
        M = z[:, None, None] * np.eye(A.shape[0])[None] - A[None]
        X = np.linalg.solve(M, np.broadcast_to(B[:, None], (z.size, B.size, 1)))[..., 0]
        return X @ C + D

    def return_ratio_at(self, omega: float) -> complex:
        """:meth:`return_ratio` at one frequency [rad/s] (the scalar path of the root finders)."""
        A, B, C, D = self.realisation
        if A.shape[0] == 0:
            return complex(D)
        z = cmath.exp(1j * float(omega) * self.dt)
        return complex(C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D)

    @property
    def return_ratio_ss(self) -> control.StateSpace:
        """The return ratio as a discrete python-control system (for independent checks)."""
        P = self.plant.ss
        L = control.series(P[0, 0], self.c_e)
        if self.c_pv is not None:
            L = control.parallel(L, -control.series(P[1, 0], self.c_pv))
        return L

    def closed_loop_poles(self) -> np.ndarray:
        """Poles of the closed loop ``d = -C_e v_out + C_pv v_pv`` (z-plane), largest modulus first."""
        parts = [(self.c_e, -1.0, 0)] + ([(self.c_pv, 1.0, 1)] if self.c_pv is not None else [])
        nk = sum(c.nstates for c, _, _ in parts)
        Ak, Bk = np.zeros((nk, nk)), np.zeros((nk, 2))
        Ck, Dk = np.zeros((1, nk)), np.zeros((1, 2))
        i = 0
        for c, sign, col in parts:
            n = c.nstates
            Ak[i:i + n, i:i + n] = c.A
            Bk[i:i + n, [col]] = c.B
            Ck[:, i:i + n] = sign * np.asarray(c.C)
            Dk[0, col] = sign * float(np.asarray(c.D)[0, 0])
            i += n
        K = control.ss(Ak, Bk, Ck, Dk, self.dt)
        cl = control.feedback(self.plant.ss, K, sign=+1)
        p = np.linalg.eigvals(np.asarray(cl.A, float)) if cl.nstates else np.zeros(0, complex)
        return p[np.argsort(-np.abs(p))]


def loop_model(lin: Linearisation, c_e, c_pv=None, *, f_sw_hz: float, periods_per_sample: int = 1,
               delay_periods: int = 1) -> LoopModel:
    """Build the sampled duty loop of ``lin`` closed by a linear controller.

    Parameters
    ----------
    lin : Linearisation
        Averaged model at the operating point.
    c_e : control.LTI
        Discrete controller (``dt = periods_per_sample / f_sw_hz``) from ``v_ref - v_out`` [V] to
        the duty deviation [-]; or an object with ``loop_transfer_functions()`` returning
        ``(c_e, c_pv)`` (for example :class:`workbench.controllers.pid.DiscretePID`), then ``c_pv`` must be
        omitted.
    c_pv : control.LTI, optional
        Discrete controller from the PV-voltage deviation [V] to the duty [-].
    f_sw_hz : float
        Switching frequency [Hz].
    periods_per_sample, delay_periods : int, optional
        See :func:`sampled_plant`.
    """
    if hasattr(c_e, "loop_transfer_functions"):
        if c_pv is not None:
            raise ParameterError("give either a controller object or transfer functions, not both")
        c_e, c_pv = c_e.loop_transfer_functions()
    plant = sampled_plant(lin, f_sw_hz, periods_per_sample=periods_per_sample, delay_periods=delay_periods)
    ce = _as_discrete("c_e", c_e, plant.dt)
    cpv = None if c_pv is None else _as_discrete("c_pv", c_pv, plant.dt)
    return LoopModel(plant, ce, cpv)


# ---------------------------------------------------------------------------------------------
# margins


@dataclass(frozen=True)
class Margins:
    """Stability margins of one loop.

    Attributes
    ----------
    gm_db : float
        Gain margin [dB] at the phase crossover (``L`` real and negative) whose ``|log|L||`` is
        smallest, ``20 log10(1/|L|)``: positive when the gain may rise by that much, negative for a
        lower margin (``|L| > 1`` at the crossing); ``inf`` without a phase crossover.
        python-control's convention.
    w_pc_rad_s : float
        Its phase-crossover frequency [rad/s] (NaN if none).
    pm_deg : float
        Smallest phase margin over the gain crossovers [deg], the angle between ``L`` and -1 on
        the unit circle, ``180 - |arg L|`` with ``arg L`` in (-180, 180] (``|PM|`` of
        python-control's convention); ``inf`` without a gain crossover.
    w_gc_rad_s : float
        Its gain-crossover frequency [rad/s] (NaN if none).
    ms : float
        Peak sensitivity ``max |1/(1+L)|`` over ``(0, pi/dt]`` [-]; ``1/ms`` is the modulus margin.
    w_ms_rad_s : float
        Where the peak is [rad/s].
    mt : float
        Peak complementary sensitivity ``max |L/(1+L)|`` over the sweep [-].
    w_mt_rad_s : float
        Where it is [rad/s].
    delay_margin_s : float
        Smallest extra loop delay that brings a gain crossover onto -1: ``min lag/w_gc`` over the
        gain crossovers, ``lag = (arg L + 180) mod 360`` the phase lag that takes ``L`` to -1 [s]
        (``inf`` without a crossover).
    delay_margin_periods : float
        The same in switching periods [-].
    stable : bool
        All closed-loop poles strictly inside the unit circle.
    spectral_radius : float
        Largest closed-loop pole modulus [-].
    closed_loop_poles : ndarray
        Closed-loop poles in the z-plane.
    gain_crossovers_rad_s, phase_crossovers_rad_s : tuple of float
        Every crossover found [rad/s].
    dt_s : float
        Control sample time [s].
    """

    gm_db: float
    w_pc_rad_s: float
    pm_deg: float
    w_gc_rad_s: float
    ms: float
    w_ms_rad_s: float
    mt: float
    w_mt_rad_s: float
    delay_margin_s: float
    delay_margin_periods: float
    stable: bool
    spectral_radius: float
    closed_loop_poles: np.ndarray = field(repr=False)
    gain_crossovers_rad_s: tuple = ()
    phase_crossovers_rad_s: tuple = ()
    dt_s: float = float("nan")

    @property
    def w_gc_low_rad_s(self) -> float:
        """Lowest gain-crossover frequency [rad/s] (NaN without one): the loop's bandwidth."""
        return min(self.gain_crossovers_rad_s) if self.gain_crossovers_rad_s else math.nan

    @property
    def modulus_margin(self) -> float:
        """Shortest distance of the Nyquist curve to -1, ``1/ms`` [-]."""
        return 1.0 / self.ms

    def pole_summary(self) -> dict:
        """The closed-loop poles as continuous equivalents ``s = ln(z) / dt_s``.

        Returns
        -------
        dict
            ``slowest_tau_s``: time constant ``-1/Re(s)`` of the largest-modulus pole [s] (``inf``
            if it is on or outside the unit circle); ``least_damping``: the smallest damping ratio
            ``-Re(s)/|s|`` among the oscillatory poles [-], and ``least_damping_hz`` its natural
            frequency ``|s|/(2 pi)`` [Hz] (NaN without oscillatory poles).  Poles at the origin
            (pure delays) have no continuous equivalent and are left out.
        """
        nan = math.nan
        z = np.asarray(self.closed_loop_poles, dtype=complex).ravel()
        z = z[np.abs(z) > 1e-9]
        if z.size == 0 or not (math.isfinite(self.dt_s) and self.dt_s > 0):
            return {"slowest_tau_s": nan, "least_damping": nan, "least_damping_hz": nan}
        s = np.log(z) / self.dt_s
        slow = s[int(np.argmax(np.abs(z)))]
        tau = -1.0 / float(slow.real) if slow.real < 0 else math.inf
        osc = s[np.abs(s.imag) > 1e-9 * np.abs(s)]
        if osc.size == 0:
            return {"slowest_tau_s": tau, "least_damping": nan, "least_damping_hz": nan}
        zeta = -osc.real / np.abs(osc)
        k = int(np.argmin(zeta))
        return {"slowest_tau_s": tau, "least_damping": float(zeta[k]),
                "least_damping_hz": float(np.abs(osc[k]) / (2 * math.pi))}

    def violations(self, spec: MarginSpec, *, tol: float = 1e-6) -> list[str]:
        """Which requirements of ``spec`` fail, as readable phrases (empty list: all met)."""
        out = []
        if not self.stable:
            out.append(f"closed loop unstable (pole modulus {self.spectral_radius:.4f})")
        if self.pm_deg < spec.pm_min_deg - tol:
            out.append(f"phase margin {self.pm_deg:.2f} deg < {spec.pm_min_deg:g} deg at "
                       f"{self.w_gc_rad_s:.4g} rad/s")
        if abs(self.gm_db) < spec.gm_min_db - tol:
            out.append(f"gain margin {self.gm_db:.2f} dB, |.| < {spec.gm_min_db:g} dB at "
                       f"{self.w_pc_rad_s:.4g} rad/s")
        if self.ms > spec.ms_max + tol:
            out.append(f"peak sensitivity {self.ms:.3f} > {spec.ms_max:g} at {self.w_ms_rad_s:.4g} rad/s")
        if spec.mt_max is not None and self.mt > spec.mt_max + tol:
            out.append(f"peak complementary sensitivity {self.mt:.3f} > {spec.mt_max:g} at "
                       f"{self.w_mt_rad_s:.4g} rad/s")
        return out

    def to_dict(self) -> dict:
        """JSON-ready dict (infinities become null through :func:`workbench.core.io.to_jsonable`)."""
        return {
            "gm_db": self.gm_db, "w_pc_rad_s": self.w_pc_rad_s, "pm_deg": self.pm_deg,
            "w_gc_rad_s": self.w_gc_rad_s, "w_gc_low_rad_s": self.w_gc_low_rad_s, "ms": self.ms, "modulus_margin": self.modulus_margin,
            "w_ms_rad_s": self.w_ms_rad_s, "mt": self.mt, "w_mt_rad_s": self.w_mt_rad_s,
            "delay_margin_s": self.delay_margin_s,
            "delay_margin_periods": self.delay_margin_periods, "stable": bool(self.stable),
            "spectral_radius": self.spectral_radius,
            "gain_crossovers_rad_s": list(self.gain_crossovers_rad_s),
            "phase_crossovers_rad_s": list(self.phase_crossovers_rad_s),
            "closed_loop_poles": [[float(p.real), float(p.imag)] for p in self.closed_loop_poles],
            **self.pole_summary(),
        }


def frequency_grid(dt: float, n: int = 3000, w_min: float = 0.1) -> np.ndarray:
    """Log-spaced frequencies [rad/s] from ``w_min`` up to and including the Nyquist ``pi/dt``."""
    check_positive("dt", dt, "s")
    w_max = math.pi / dt
    check_range("w_min", w_min, 0.0, w_max, "rad/s", low_inclusive=False, high_inclusive=False)
    if n < 10:
        raise ParameterError(f"n must be >= 10 frequencies, got {n}")
    return np.logspace(math.log10(w_min), math.log10(w_max), n)


def margins(loop: LoopModel, omega=None) -> Margins:
    """Margins of a loop: a dense frequency sweep refined by root finding, and exact poles.

    Parameters
    ----------
    loop : LoopModel
    omega : array_like, optional
        Sweep frequencies [rad/s] in ``(0, pi/dt]``, increasing; default
        :func:`frequency_grid` with 3000 points.  Crossovers are bracketed on it and refined
        with Brent's method; the peak sensitivity is refined by a bounded scalar search.

    Returns
    -------
    Margins
    """
    dt = loop.dt
    w = frequency_grid(dt) if omega is None else np.asarray(omega, float)
    if w.ndim != 1 or w.size < 10 or np.any(np.diff(w) <= 0) or w[0] <= 0 or w[-1] > math.pi / dt * (1 + 1e-12):
        raise ParameterError("omega must be >= 10 increasing frequencies in (0, pi/dt] rad/s")
    L = loop.return_ratio(w)
    Lf = loop.return_ratio_at

    # gain crossovers |L| = 1
    lm = np.log(np.abs(L))
    wgc = [optimize.brentq(lambda x: math.log(abs(Lf(x))), w[i], w[i + 1], xtol=1e-12 * w[i])
           for i in np.flatnonzero(np.sign(lm[:-1]) * np.sign(lm[1:]) < 0)]
    # phase crossovers: Im L changes sign with Re L < 0 (and the Nyquist end, where L is real)
    im = L.imag
    wpc = []
    for i in np.flatnonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0):
        x = optimize.brentq(lambda x: Lf(x).imag, w[i], w[i + 1], xtol=1e-12 * w[i])
        if Lf(x).real < 0:
            wpc.append(x)
    if math.isclose(w[-1], math.pi / dt, rel_tol=1e-9) and L[-1].real < 0 and abs(L[-1].imag) <= 1e-9 * abs(L[-1]):
        wpc.append(float(w[-1]))

    ang = [math.degrees(np.angle(Lf(x))) for x in wgc]  # in (-180, 180]
    pm_all = [180.0 - abs(a) for a in ang]
    if pm_all:
        k = int(np.argmin(pm_all))
        pm, w_gc = pm_all[k], wgc[k]
        dm = min(math.radians((a + 180.0) % 360.0) / x for a, x in zip(ang, wgc))
    else:
        pm, w_gc, dm = math.inf, math.nan, math.inf
    if wpc:
        gms = [-20.0 * math.log10(abs(Lf(x))) for x in wpc]
        k = int(np.argmin(np.abs(gms)))
        gm, w_pc = gms[k], wpc[k]
    else:
        gm, w_pc = math.inf, math.nan

    s = np.abs(1.0 + L)
    i = int(np.argmin(s))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    res = optimize.minimize_scalar(lambda x: abs(1.0 + Lf(x)), bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-10 * hi})
    if res.fun < s[i]:
        smin, w_ms = float(res.fun), float(res.x)
    else:
        smin, w_ms = float(s[i]), float(w[i])

    tt = np.abs(L / (1.0 + L))
    j = int(np.argmax(tt))
    lo, hi = w[max(j - 1, 0)], w[min(j + 1, w.size - 1)]
    res = optimize.minimize_scalar(lambda x: -abs(Lf(x) / (1.0 + Lf(x))), bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-10 * hi})
    mt, w_mt = (float(-res.fun), float(res.x)) if -res.fun > tt[j] else (float(tt[j]), float(w[j]))

    poles = loop.closed_loop_poles()
    rho = float(np.max(np.abs(poles))) if poles.size else 0.0
    f_sw = loop.plant.f_sw_hz
    return Margins(
        gm_db=float(gm), w_pc_rad_s=float(w_pc), pm_deg=float(pm), w_gc_rad_s=float(w_gc),
        ms=1.0 / smin if smin > 0 else math.inf, w_ms_rad_s=w_ms, mt=mt, w_mt_rad_s=w_mt, delay_margin_s=float(dm),
        delay_margin_periods=float(dm * f_sw), stable=bool(rho < 1.0), spectral_radius=rho,
        closed_loop_poles=poles, gain_crossovers_rad_s=tuple(float(x) for x in wgc),
        phase_crossovers_rad_s=tuple(float(x) for x in wpc), dt_s=dt,
    )


def loop_margins(lin: Linearisation, c_e, c_pv=None, *, f_sw_hz: float, periods_per_sample: int = 1,
                 delay_periods: int = 1, omega=None) -> Margins:
    """Margins of the duty loop of ``lin`` closed by a linear controller.

    Shorthand for ``margins(loop_model(...), omega)``; see :func:`loop_model` for the arguments.

    Examples
    --------
    >>> import control
    >>> from workbench.model.linear import linearise
    >>> from workbench.model.plant import load_plant
    >>> lin = linearise(load_plant(), 1000.0, 250.0)
    >>> c = control.tf([1e-3, -1e-3 + 0.1 / 30e3], [1, -1], 1 / 30e3)   # PI, kp = 1e-3, ki = 0.1
    >>> m = loop_margins(lin, c, f_sw_hz=30e3)
    >>> m.stable, round(m.pm_deg), round(m.gm_db)
    (True, 61, 25)
    """
    loop = loop_model(lin, c_e, c_pv, f_sw_hz=f_sw_hz, periods_per_sample=periods_per_sample,
                      delay_periods=delay_periods)
    return margins(loop, omega)
