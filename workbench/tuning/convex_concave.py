"""Convex-concave loop shaping: margin requirements as linear constraints on a controller's gains.

When the return ratio is affine in the gains, ``L_ij(k) = P_ij (k . basis_i)`` at grid point ``j``
and frequency ``w_i``, each margin requirement keeps ``L`` out of a convex region of the complex
plane:

* ``Ms``: the disk of radius ``1/Ms`` around -1;
* phase margin: the circular segment ``{|L| <= 1, Re L <= -cos PM}`` (every unit-circle crossing
  closer than ``PM`` to -1 lies in it);
* ``Mt`` (optional): the disk ``|L| > Mt |1 + L|``, centre ``-Mt^2/(Mt^2-1)``, radius ``Mt/(Mt^2-1)``;
* gain margin ``g``: the disks with diameters ``[-1, -1/g]`` and ``[-g, -1]``.

"Stay out of a convex set" is concave; linearising it at the current iterate (the half-plane
through the nearest point of the set, normal towards the iterate) gives a linear inner
approximation, so every iterate meets the requirements at the grid frequencies and the objective
(maximise ``ki``, i.e. minimise the IAE of a load disturbance) improves from iterate to iterate
(Hast, Astrom, Bernhardsson & Boyd, "PID design by convex-concave optimization", ECC 2013,
doi:10.23919/ECC.2013.6669312).  Each step is a linear program in three variables, solved with
cvxpy by constraint generation.  The regions have thin corners that a sampled Nyquist curve can
cut; the frequency grid is refined wherever an iterate passes close to a region.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from ..core.errors import ParameterError, SolverFailed
from .margins import MarginSpec

__all__ = ["Binding", "LPResult", "convex_concave"]



def _unit(v):
    a = np.abs(v)
    return v / np.where(a > 0, a, 1.0)


def _support_disk(L, c, r):
    """Supporting half-planes of the disk ``|L - c| <= r`` facing ``L``: ``(q, n, distance)``.

    ``q`` is the nearest boundary point, ``n`` the outward unit normal there; the region lies in
    ``Re(conj(n) (y - q)) <= 0``.  The distance is negative inside.
    """
    n = _unit(L - c)
    n = np.where(np.abs(L - c) > 0, n, 1.0)
    return c + r * n, n, np.abs(L - c) - r


def _support_segment(L, cos_pm):
    """Supporting half-planes of ``{|L| <= 1, Re L <= -cos_pm}`` facing ``L`` (see above)."""
    c = cos_pm
    s = math.sqrt(max(1.0 - c * c, 0.0))
    sgn = np.where(L.imag >= 0, 1.0, -1.0)
    corner = -c + 1j * sgn * s
    r = np.abs(L)
    # outside: the projection is on the arc, on the chord or at a corner
    on_arc = (r > 0) & ((L / np.where(r > 0, r, 1.0)).real <= -c)
    on_chord = np.abs(L.imag) <= s
    q_out = np.where(on_arc & (r > 1.0), _unit(L), np.where(on_chord & (L.real > -c), -c + 1j * L.imag, corner))
    n_out = _unit(L - q_out)
    d_out = np.abs(L - q_out)
    # inside (or on the boundary): the nearer face
    d_chord, d_arc = L.real + c, r - 1.0  # both <= 0 inside
    use_chord = d_chord >= d_arc
    q_in = np.where(use_chord, -c + 1j * L.imag, _unit(L))
    n_in = np.where(use_chord, 1.0 + 0j, _unit(L))
    inside = (r <= 1.0) & (L.real <= -c)
    return (np.where(inside, q_in, q_out), np.where(inside, n_in, n_out),
            np.where(inside, np.maximum(d_chord, d_arc), d_out))


def _regions(spec: MarginSpec):
    """``[(name, support function)]`` of the forbidden convex regions."""
    regs = [("Ms", lambda L: _support_disk(L, -1.0, 1.0 / spec.ms_max))]
    if spec.pm_min_deg > 0:
        c = math.cos(math.radians(spec.pm_min_deg))
        regs.append(("PM", lambda L: _support_segment(L, c)))
    if spec.mt_max is not None:
        m2 = spec.mt_max ** 2
        regs.append(("Mt", lambda L: _support_disk(L, -m2 / (m2 - 1.0), spec.mt_max / (m2 - 1.0))))
    if spec.gm_min_db > 0:
        g = 10.0 ** (spec.gm_min_db / 20.0)
        regs.append(("GM", lambda L: _support_disk(L, -(1 + 1 / g) / 2, (1 - 1 / g) / 2)))
        regs.append(("GM", lambda L: _support_disk(L, -(1 + g) / 2, (g - 1) / 2)))
    return regs


@dataclass(frozen=True)
class Binding:
    """A constraint that (nearly) binds: the Nyquist curve touches a forbidden region.

    Attributes
    ----------
    constraint : str
        ``"Ms"``, ``"PM"`` or ``"GM"``.
    point : str
        The grid point.
    w_rad_s : float
        Frequency [rad/s].
    slack : float
        Distance of ``L`` from the region [-].
    """

    constraint: str
    point: str
    w_rad_s: float
    slack: float

    def __str__(self) -> str:
        return (f"{self.constraint} binds at {self.point} near {self.w_rad_s / (2 * math.pi):.4g} Hz "
                f"(slack {self.slack:.2g})")


@dataclass(frozen=True)
class LPResult:
    """Outcome of one convex-concave run.

    Attributes
    ----------
    gains : ndarray (3,)
        ``(kp [1/V], ki [1/(V s)], kd [s/V])``.
    iterations : int
    history : tuple of float
        ``ki`` after each iteration [1/(V s)].
    binding : tuple of Binding
        The most active constraint of each kind at the end.
    tf_s : float
        Derivative filter time constant used [s].
    """

    gains: np.ndarray
    iterations: int
    history: tuple
    binding: tuple
    tf_s: float


def _solve_lp(M, b, x, cons_fixed, x_start, it, tf_s, *, batch: int = 300, max_rounds: int = 50):
    """``max x[1]`` s.t. ``M x >= b`` by constraint generation (three variables, ~1e5 rows).

    Only the rows nearest to binding enter each cvxpy/HiGHS solve; violated rows are added until
    none is left, which gives the solution of the full problem.
    """
    slack = M @ x_start - b
    active = np.zeros(b.size, bool)
    # the rows to start with: the `batch` smallest slacks (a partition, not a sort: the set is
    # what counts, and sorting ~1e5 rows costs a quarter of a trade-off design's time)
    active[np.argpartition(slack, batch)[:batch] if slack.size > batch else slice(None)] = True
    box = [x <= 1e6]  # keeps a partial problem bounded; far above any useful gain
    for _ in range(max_rounds):
        prob = cp.Problem(cp.Maximize(x[1]), [M[active] @ x >= b[active]] + cons_fixed + box)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as err:
            raise SolverFailed(f"PID linear program failed at iteration {it}: {err}") from err
        if prob.status != cp.OPTIMAL or x.value is None:
            raise SolverFailed(f"PID linear program ended '{prob.status}' at iteration {it} "
                               f"(Tf = {tf_s:.3g} s)")
        xv = np.asarray(x.value, float)
        viol = b - M @ xv
        viol[active] = -np.inf
        if viol.max() <= 1e-7:
            return np.maximum(xv, 0.0)
        new = np.argpartition(-viol, batch)[:batch] if viol.size > batch else np.arange(viol.size)
        active[new[viol[new] > 1e-7]] = True
    raise SolverFailed(f"PID linear program: constraint generation did not settle at iteration {it} "
                       f"(Tf = {tf_s:.3g} s)")


def convex_concave(response, omega: np.ndarray, dt: float, spec: MarginSpec, *, tf_s: float,
                   structure: str = "pid", labels=None, max_iterations: int = 60,
                   max_hf_gain_per_V: float | None = None, tol: float = 1e-5,
                   refine_distance: float = 0.15, refine_points: int = 8) -> LPResult:
    """Maximise ``ki`` subject to the margin regions at every point and frequency.

    Parameters
    ----------
    response : callable
        ``response(omega) -> ndarray (n_points, n_freq)``, complex: the sampled plant responses
        (duty -> measured signal, signed so that ``L = C P``) at frequencies [rad/s].
    omega : ndarray (n_freq,)
        Base frequencies [rad/s], at most ``pi/dt``.
    dt : float
        Control sample time [s].
    spec : MarginSpec
    tf_s : float
        Derivative filter time constant [s].
    structure : {'pid', 'pi'}
    labels : sequence of str, optional
        Names of the points (for :class:`Binding`).
    max_iterations : int
    max_hf_gain_per_V : float, optional
        Bound on ``|C(-1)| = kp + ki dt/2 + 2 kd/(2 Tf + dt)`` [1/V].
    tol : float
        Relative change of ``ki`` that ends the iteration.
    refine_distance, refine_points : float, int
        Where the Nyquist curve of an iterate passes closer than ``refine_distance`` to a region,
        ``refine_points`` frequencies are added inside that base interval (the regions have thin
        corners that a sampled curve could otherwise cut).

    Raises
    ------
    ParameterError
        If there is no operating point.
    SolverFailed
        If a linear program is not solved to optimality.
    """
    omega = np.asarray(omega, float)
    P = np.atleast_2d(np.asarray(response(omega), complex))
    if P.size == 0:
        raise ParameterError("no operating point to design for (empty grid)")

    def basis(w):
        z = np.exp(1j * w * dt)
        return np.stack([np.ones_like(z), dt * z / (z - 1), (z - 1) / ((tf_s + dt) * z - tf_s)])

    K = float(np.median(np.abs(P[:, 0])))
    w0 = 1000.0
    S = np.array([1.0 / K, w0 / K, 1.0 / (K * w0)])  # k = S * x keeps x of order 1
    A = P[:, None, :] * basis(omega)[None] * S[:, None]  # L = x @ A  (n_points, 3, n_freq)
    w_all = omega
    x_val = np.array([0.0, 1e-4, 0.0])
    regs = _regions(spec)
    x = cp.Variable(3)
    hf = np.array([1.0, dt / 2, 2.0 / (2 * tf_s + dt)]) * S
    cons_fixed = [x >= 0]
    if structure == "pi":
        cons_fixed.append(x[2] == 0)
    if max_hf_gain_per_V is not None:
        cons_fixed.append(hf @ x <= max_hf_gain_per_V)
    history = []
    for it in range(1, max_iterations + 1):
        L = np.einsum("i,pin->pn", x_val, A)
        # refine the frequency grid where the curve comes close to a region
        near = np.zeros(w_all.size, bool)
        for _name, support in regs:
            near |= np.any(support(L)[2] < refine_distance, axis=0)
        order = np.argsort(w_all)
        ws, nr = w_all[order], near[order]
        idx = np.flatnonzero((nr[:-1] | nr[1:]) & (ws[1:] / ws[:-1] > 1.0 + 2e-3))
        added = 0
        if idx.size:
            f = np.linspace(0.0, 1.0, refine_points + 2)[1:-1]
            w_new = np.exp(np.log(ws[idx, None]) + f[None] * np.log(ws[idx + 1, None] / ws[idx, None])).ravel()
            A = np.concatenate([A, np.asarray(response(w_new), complex)[:, None, :] * basis(w_new)[None] * S[:, None]], axis=2)
            w_all = np.concatenate([w_all, w_new])
            L = np.einsum("i,pin->pn", x_val, A)
            added = w_new.size
        rows, rhs = [], []
        for _name, support in regs:
            q, nvec, _dist = support(L)
            rows.append(np.real(np.conj(nvec)[:, None, :] * A).transpose(0, 2, 1).reshape(-1, 3))
            rhs.append(np.real(np.conj(nvec) * q).ravel())
        M, b = np.vstack(rows), np.concatenate(rhs)
        x_new = _solve_lp(M, b, x, cons_fixed, x_val, it, tf_s)
        history.append(float(x_new[1] * S[1]))
        done = added == 0 and abs(x_new[1] - x_val[1]) <= tol * max(abs(x_new[1]), 1e-12)
        x_val = x_new
        if done:
            break
    L = np.einsum("i,pin->pn", x_val, A)
    labels = list(labels) if labels is not None else [f"point {j}" for j in range(P.shape[0])]
    binding = []
    for name, support in regs:
        dist = support(L)[2]
        j, i = np.unravel_index(int(np.argmin(dist)), dist.shape)
        binding.append(Binding(name, labels[j], float(w_all[i]), float(dist[j, i])))
    binding.sort(key=lambda bnd: bnd.slack)
    return LPResult(x_val * S, it, tuple(history), tuple(binding), tf_s)
