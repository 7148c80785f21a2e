"""Optimal duty trajectories: an optimal-control problem on the averaged model (CasADi + IPOPT).

Given an initial state ``x0`` and piecewise-constant profiles of reference ``v_ref``, irradiance
``G`` and load ``R`` over ``N`` control intervals of ``dt = control_periods / f_sw`` (duty held per
interval), :func:`solve_ocp` finds the duty sequence ``d_0 .. d_{N-1}`` that solves::

    min   1/(N+1) sum_k [((v_out,k - v_m,k) / V_s)^2                        tracking
                         + w_state |S^-1 (x_k - x_ss)|^2]                     regularisation
        + w_rate/N sum_k ((d_k - d_{k-1}) / dd_s)^2                          duty rate
        + w_term |S^-1 (x_N - x_ss)|^2                                        end near steady state
    s.t.  x_{k+1} = Phi(x_k, d_k; G_k, T, R_k)        (RK4, ``substeps`` steps of ``f``)
          d_min <= d_k <= d_max
          0 <= i_L1 <= i_L1_max,  0 <= i_L2, i_L3 <= i_L23_max   at every RK4 substep (diodes)
          v_pv >= v_pv_min,  v_out <= v_out_max                    at every node

with ``v_ref,N = v_ref,N-1``, ``S`` = :data:`STATE_SCALE` and ``x_ss`` the steady state of the final
conditions (the best reachable one when the final reference is power-limited: there the optimum
is the highest reachable output voltage).
The tracked trajectory ``v_m`` is the reference itself (``reference_tau_ms = 0``) or the output of a
first-order reference model ``tau dv_m/dt = v_ref - v_m`` started at the initial output voltage
(exact discretisation per interval).  Why a reference model: a network that sees only
``(v_ref, v_out, v_pv, e)`` can learn an optimal duty only if that duty is a function of what it
sees.  Tracking a step reference, the optimum drives the inductor currents hard for the first few
milliseconds after every change, and those duties depend on states and on the time since the
change that the network cannot see.  Following a first-order model, the optimal output moves with
``dv_out/dt ~ e / tau``: the currents, and the duty, become (nearly) functions of
``v_out, v_pv`` and ``e`` (see ``reports/ann``).
``f`` is :attr:`workbench.model.averaged.AveragedModel.f`, the one named CasADi function of the averaged
dynamics (PV current inside, explicit Lambert-W form).  Why the diode bounds matter: the averaged
CCM model conducts both ways, and without them a 250 -> 200 V down-step "takes" 4 ms by pumping
energy back into the module; with them the output can only fall as fast as Co discharges into the
load (``R Co`` = 116 ms, 26 ms from 250 to 200 V).

Start-up: fully discharged capacitors are not a valid initial state of this model.  At ``x = 0``
the averaged diode forward drop pulls ``i_L2`` negative for every duty (and ``i_L1`` at low duty),
so the diode bounds are infeasible at ``t = 0`` (the real circuit sits in discontinuous conduction
there).  Within
a few milliseconds of connecting the module, Cin, C1 and Co charge through L1-D1-L2-Do-L3 to the
idle steady state at ``d = d_min`` (about 37 V at 1000 W/m2), which :func:`precharged_state`
returns; start-ups begin there.  :func:`solve_ocp` rejects an ``x0`` from which no duty keeps the
diode currents from reversing.

Transcription: direct multiple shooting in scaled variables ``z_k = (x_k / S, d_k)``, ``k = 0..N``
(``x_0`` fixed by its bounds, ``d_N = d_{N-1}`` for the terminal term).  Each interval contributes
an identical block, so the constraint Jacobian and the Lagrangian Hessian are assembled from
per-interval SX derivatives (block diagonal plus known linear couplings): building a solver takes
a fraction of a second instead of the seconds an expanded whole-horizon graph needs.  Solvers are
cached per ``(plant, N, config)``.  IPOPT runs with its adaptive barrier update (the monotone
default needed hundreds of iterations on start-ups whose inductor-current limit is active).

Every solution is checked: the IPOPT status must be a success, and the optimal duty, applied
piecewise constant to ``f`` integrated independently by CVODES (:func:`integrate_duty`, error-controlled
BDF steps, tight tolerances, from ``x0``), must reproduce the OCP's states
(:attr:`OCPResult.residual_v_out_V`).  Otherwise :class:`~workbench.core.errors.SolverFailed` is raised.

Examples
--------
A reference step from 250 to 200 V over 80 intervals (40 ms); the output falls at the rate Co
discharges into the load and holds 200 V at the end:

>>> from workbench.dataset.ocp import solve_ocp
>>> from workbench.model.operating import operating_point
>>> from workbench.model.plant import load_plant
>>> plant = load_plant()
>>> op = operating_point(plant, 1000.0, 250.0)
>>> res = solve_ocp(plant, op.x, [200.0] * 80, [1000.0] * 80, d_prev=op.duty)
>>> res.status, round(float(res.t_s[-1]), 3), round(float(res.v_out_V[-1])), res.residual_v_out_V < 1e-3
('Solve_Succeeded', 0.04, 200, True)
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.sparse as sps

from ..core.errors import ParameterError, SolverFailed, WorkbenchError
from ..core.interrupts import raise_pending
from ..core.validation import ARRAY, BOOL, INTEGER, NUMBERS, REAL, check_args, check_array_finite, check_range
from ..model.averaged import averaged_model, matched_inductors
from ..model.operating import operating_point
from ..model.plant import Plant
from ..model.topology import N_STATES, STATE_NAMES
from .compiled import with_compiled

__all__ = ["OCPConfig", "OCPResult", "solve_ocp", "integrate_duty", "interval_function", "precharged_state", "nlp_blocks",
           "STATE_SCALE", "OCP_FORMULATION_VERSION", "reference_model"]

#: Bumped whenever the transcription or the objective changes (part of the dataset cache key).
OCP_FORMULATION_VERSION = 5
#: Scales of the states (v_Cin, i_L1, v_C1, i_L2, i_L3, v_Co) [V, A, V, A, A, V].
STATE_SCALE = np.array([40.0, 10.0, 100.0, 2.0, 2.0, 300.0])
_I_L1, _I_L2, _I_L3, _V_CO = 1, 3, 4, 5
_V_PV_SCALE, _V_OUT_SCALE = 40.0, 300.0
_NZ = N_STATES + 1
_OK_STATUS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class OCPConfig:
    """Settings of the optimal-control problem.

    Parameters
    ----------
    control_periods : int
        Switching periods per control interval (duty held) [-]; 15 at 30 kHz is 0.5 ms.
    substeps : int
        RK4 steps per control interval [-]; 3 keep ``h |lambda|`` near 1.3 for the fastest averaged pole
        (about -8000 rad/s, PV near open circuit at 1000 W/m2; RK4 is stable up to 2.8).
    v_scale_V : float
        Tracking-error scale ``V_s`` [V].
    duty_rate_scale : float
        Duty-change scale ``dd_s`` per interval [-].
    w_duty_rate : float
        Weight of the duty-rate term [-].
    w_state : float
        Weight of the stage regularisation, the scaled distance of every node to ``x_ss`` [-].
        Small; it makes the optimum unique where the tracking cost is indifferent (while Co
        discharges with the diodes blocked any duty that keeps them blocked costs the same, and the
        optimum would otherwise park the PV anywhere between open and short circuit).
    w_terminal : float
        Weight of the terminal term, the scaled distance of ``x_N`` to the steady state ``x_ss`` of
        the final conditions (the best reachable one when power-limited) [-].  Without it the
        optimum "spends" the energy stored in Cin and C1 at the end of the horizon.
    i_L1_max_A, i_L23_max_A : float
        Inductor current limits [A] (L1 a 10 A part, L2/L3 3 A parts, with saturation margin).
    v_pv_min_V : float
        Lowest admissible PV terminal voltage [V].
    reference_tau_ms : float
        Time constant of the first-order reference model the output tracks [ms], 0-1000; 0 tracks
        the reference itself.
    tol : float
        IPOPT tolerance [-].
    max_iter : int
        IPOPT iteration limit [-].
    residual_tol_V : float
        Largest admissible ``|v_out(OCP) - v_out(check)|`` at the nodes [V] (:func:`integrate_duty`).
    """

    control_periods: int = 15
    substeps: int = 3
    v_scale_V: float = 10.0
    duty_rate_scale: float = 0.01
    w_duty_rate: float = 0.01
    w_state: float = 0.02
    w_terminal: float = 10.0
    i_L1_max_A: float = 15.0
    i_L23_max_A: float = 5.0
    v_pv_min_V: float = 0.0
    reference_tau_ms: float = 0.0
    tol: float = 1e-8
    max_iter: int = 400
    residual_tol_V: float = 0.1

    def __post_init__(self):
        for name, lo, hi in (("control_periods", 1, 1000), ("substeps", 1, 50), ("max_iter", 1, 100000)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ParameterError(f"{name} must be an integer, got {v!r}")
            check_range(name, v, lo, hi)
            object.__setattr__(self, name, int(v))
        for name in ("v_scale_V", "duty_rate_scale", "i_L1_max_A", "i_L23_max_A", "tol", "residual_tol_V"):
            object.__setattr__(self, name, check_range(name, getattr(self, name), 0.0, None,
                                                       low_inclusive=False))
        for name in ("w_duty_rate", "w_state", "w_terminal", "v_pv_min_V"):
            object.__setattr__(self, name, check_range(name, getattr(self, name), 0.0, None))
        object.__setattr__(self, "reference_tau_ms",
                           check_range("reference_tau_ms", self.reference_tau_ms, 0.0, 1000.0, "ms"))

    def interval_s(self, plant: Plant) -> float:
        """Control interval [s]."""
        return self.control_periods / plant.converter.f_sw

    def to_dict(self) -> dict:
        """Plain dict of the settings."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class OCPResult:
    """An optimal duty trajectory and its checks.

    Attributes
    ----------
    t_s : ndarray (N+1,)
        Node times [s] (interval ``k`` spans ``t_s[k] .. t_s[k+1]``).
    x : ndarray (N+1, 6)
        States at the nodes (:data:`~workbench.model.topology.STATE_NAMES`) [V, A, V, A, A, V].
    duty : ndarray (N,)
        Optimal duty per interval [-].
    v_out_V, v_pv_V, i_pv_A : ndarray (N+1,)
        Outputs at the nodes with the duty of the interval they start (the last with ``duty[-1]``)
        [V, V, A].
    v_ref_V, irradiance_W_m2, load_ohm : ndarray (N,)
        The profiles per interval [V, W/m2, ohm].
    v_track_V : ndarray (N,)
        The output voltage tracked at the nodes ``0 .. N-1`` (``v_ref_V``, or the reference model's
        output when ``reference_tau_ms > 0``) [V].
    temperature_C : float
        Cell temperature [degC].
    status : str
        IPOPT return status.
    iterations : int
        IPOPT iterations.
    solve_time_s : float
        Wall time of the NLP solve [s].
    objective : float
        Optimal cost [-].
    x_check : ndarray (N+1, 6)
        States from the independent integration of the optimal duty.
    residual_v_out_V : float
        max ``|v_out - v_out(x_check)|`` over the nodes [V].
    residual_state : float
        max over nodes and states of ``|x - x_check| / STATE_SCALE`` [-].
    """

    t_s: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)
    duty: np.ndarray = field(repr=False)
    v_out_V: np.ndarray = field(repr=False)
    v_pv_V: np.ndarray = field(repr=False)
    i_pv_A: np.ndarray = field(repr=False)
    v_ref_V: np.ndarray = field(repr=False)
    irradiance_W_m2: np.ndarray = field(repr=False)
    load_ohm: np.ndarray = field(repr=False)
    v_track_V: np.ndarray = field(repr=False)
    temperature_C: float
    status: str
    iterations: int
    solve_time_s: float
    objective: float
    x_check: np.ndarray = field(repr=False)
    residual_v_out_V: float
    residual_state: float

    @property
    def n_intervals(self) -> int:
        """Number of control intervals ``N``."""
        return int(self.duty.size)

    @property
    def states(self) -> dict[str, np.ndarray]:
        """Node states by name [V or A]."""
        return {n: self.x[:, k] for k, n in enumerate(STATE_NAMES)}


@functools.lru_cache(maxsize=16)
def interval_function(plant: Plant, config: OCPConfig = OCPConfig()) -> ca.Function:
    """One control interval of the averaged model by RK4.

    Returns
    -------
    casadi.Function
        ``hgbc_interval(x, d, G, T_C, R) -> (x_next, x_sub)``: state after ``dt`` and the states
        after each RK4 substep (6 x substeps, the last equal to ``x_next``).
    """
    f = averaged_model(plant).f
    x = ca.SX.sym("x", N_STATES)
    d, G, T, R = (ca.SX.sym(n) for n in ("d", "G", "T_C", "R"))
    h = config.interval_s(plant) / config.substeps
    xs, subs = x, []
    for _ in range(config.substeps):
        k1 = f(xs, d, G, T, R)
        k2 = f(xs + h / 2 * k1, d, G, T, R)
        k3 = f(xs + h / 2 * k2, d, G, T, R)
        k4 = f(xs + h * k3, d, G, T, R)
        xs = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        subs.append(xs)
    return ca.Function("hgbc_interval", [x, d, G, T, R], [xs, ca.horzcat(*subs)],
                       ["x", "d", "G", "T_C", "R"], ["x_next", "x_sub"])


@functools.lru_cache(maxsize=8)
def nlp_blocks(plant: Plant, cfg: OCPConfig) -> dict:
    """Per-interval SX functions of the NLP and their exact derivatives (independent of ``N``).

    ``z = (x / S, d)`` (7), ``q = (G, T_C, R, v_ref)``.  Interval block: constraints ``g`` (next
    state, substep currents, v_pv, v_out; all scaled) and tracking cost ``j``; terminal block:
    ``g_t`` (v_pv, v_out) and ``j_t = w_k j + w_terminal |z_x - x_ss|^2`` with ``w_k`` the tracking
    weight of one node.
    """
    am = averaged_model(plant)
    phi = interval_function(plant, cfg)
    S = ca.DM(STATE_SCALE)
    cur = [_I_L1, _I_L2, _I_L3]
    z = ca.SX.sym("z", _NZ)
    q = ca.SX.sym("q", 4 + N_STATES)
    x, d = z[:N_STATES] * S, z[N_STATES]
    G, T, R, vr = q[0], q[1], q[2], q[3]
    x_next, x_sub = phi(x, d, G, T, R)
    y = am.h(x, d, G, T, R)
    sub = ca.vertcat(*[x_sub[cur, j] / ca.DM(STATE_SCALE[cur]) for j in range(cfg.substeps - 1)])
    nodal = ca.vertcat(y[1] / _V_PV_SCALE, y[0] / _V_OUT_SCALE)
    g = ca.vertcat(x_next / S, sub, nodal)
    xs = q[4:]  # scaled steady state of the final conditions
    dev = ca.sumsqr(z[:N_STATES] - xs)
    j = ((y[0] - vr) / cfg.v_scale_V) ** 2 + cfg.w_state * dev
    wk = ca.SX.sym("w_k")
    j_t = wk * j + cfg.w_terminal * dev
    sig = ca.SX.sym("sigma")
    lam, lam_t = ca.SX.sym("lam", g.shape[0]), ca.SX.sym("lam_t", 2)
    return {
        "ng": int(g.shape[0]), "n_sub": int(sub.shape[0]),
        "f": ca.Function("blk_f", [z, q], [j]),
        "g": ca.Function("blk_g", [z, q], [g]),
        "jg": ca.Function("blk_jg", [z, q], [g, ca.jacobian(g, z)]),
        "jf": ca.Function("blk_jf", [z, q], [j, ca.gradient(j, z)]),
        "h": ca.Function("blk_h", [z, q, sig, lam], [ca.hessian(sig * j + ca.dot(lam, g), z)[0]]),
        "tf": ca.Function("trm_f", [z, q, wk], [j_t]),
        "tg": ca.Function("trm_g", [z, q], [nodal]),
        "tjg": ca.Function("trm_jg", [z, q], [nodal, ca.jacobian(nodal, z)]),
        "tjf": ca.Function("trm_jf", [z, q, wk], [j_t, ca.gradient(j_t, z)]),
        "th": ca.Function("trm_h", [z, q, wk, sig, lam_t],
                          [ca.hessian(sig * j_t + ca.dot(lam_t, nodal), z)[0]]),
    }


class _Transcription:
    """The NLP for ``n`` intervals: solver, bound templates and the parameter layout."""

    def __init__(self, plant: Plant, n: int, cfg: OCPConfig):
        self.n, self.cfg = n, cfg
        b = with_compiled(nlp_blocks(plant, cfg))  # the derivative blocks compiled, when a library is there
        m = cfg.substeps
        cur = [_I_L1, _I_L2, _I_L3]
        self.ng = ng = b["ng"]
        self.n_sub = b["n_sub"]
        self.outputs = averaged_model(plant).h
        wk = 1.0 / (n + 1)  # tracking weight of one node

        nw = _NZ * (n + 1)
        W = ca.MX.sym("w", nw)
        P = ca.MX.sym("p", 9 + 3 * n)  # d_prev, has_d_prev, T, x_ss/S (6), v_ref(n), G(n), R(n)
        Zm = ca.reshape(W, _NZ, n + 1)
        d_prev, has_d, Tc, Xss = P[0], P[1], P[2], P[3:9]
        vref, Gp, Rp = P[9:9 + n].T, P[9 + n:9 + 2 * n].T, P[9 + 2 * n:9 + 3 * n].T
        Q = ca.vertcat(Gp, ca.repmat(Tc, 1, n), Rp, vref, ca.repmat(Xss, 1, n))
        q_t = Q[:, n - 1]
        Zi, Zt = Zm[:, :n], Zm[:, n]

        # linear parts: -x_{k+1} in the shooting rows, and the row d_N - d_{N-1}
        rows, cols, vals = [], [], []
        for k in range(n):
            for i in range(N_STATES):
                rows.append(ng * k + i), cols.append(_NZ * (k + 1) + i), vals.append(-1.0)
        last = ng * n + 2
        rows += [last, last]
        cols += [_NZ * n + N_STATES, _NZ * (n - 1) + N_STATES]
        vals += [1.0, -1.0]
        lin = sps.csc_matrix((vals, (rows, cols)), shape=(last + 1, nw))
        lin_dm = ca.DM(lin)

        def constraints(gb, gt):
            return ca.vertcat(ca.vec(gb), gt, 0) + ca.mtimes(lin_dm, W)

        g_all = constraints(b["g"].map(n)(Zi, Q), b["tg"](Zt, q_t))
        gb, jb = b["jg"].map(n)(Zi, Q)
        gt, jt = b["tjg"](Zt, q_t)
        jac_int = ca.sparsity_cast(jb, ca.diagcat(*[b["jg"].sparsity_out(1)] * n))
        jac = ca.vertcat(ca.diagcat(jac_int, jt), ca.MX(1, nw)) + lin_dm

        # duty-rate term (linear-quadratic in the duties at indices 6 + 7k)
        D = Zm[N_STATES, :n]
        c_rate = cfg.w_duty_rate / n / cfg.duty_rate_scale ** 2
        first = has_d * (D[0] - d_prev)
        steps = D[1:] - D[:-1]
        j_rate = c_rate * (first ** 2 + ca.sumsqr(steps))
        diff = sps.diags([np.ones(n - 1), -np.ones(n - 1)], [1, 0], shape=(n - 1, n))
        sel = sps.csc_matrix((np.ones(n), (np.arange(n) * _NZ + N_STATES, np.arange(n))), shape=(nw, n))
        e0 = sps.csc_matrix(([1.0], ([N_STATES], [0])), shape=(nw, 1))
        lap = ca.DM(sps.csc_matrix(sel @ (diff.T @ diff) @ sel.T))
        e00 = ca.DM(sps.csc_matrix(e0 @ e0.T))
        grad_rate = 2 * c_rate * (ca.mtimes(lap, W) + has_d * first * ca.DM(e0))

        J = wk * ca.sum2(b["f"].map(n)(Zi, Q)) + b["tf"](Zt, q_t, wk) + j_rate
        fb, gfb = b["jf"].map(n)(Zi, Q)
        ft, gft = b["tjf"](Zt, q_t, wk)
        J_again = wk * ca.sum2(fb) + ft + j_rate
        grad = ca.vertcat(wk * ca.vec(gfb), gft) + grad_rate

        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", last + 1)
        hb = b["h"].map(n)(Zi, Q, ca.repmat(wk * lam_f, 1, n), ca.reshape(lam_g[:ng * n], ng, n))
        ht = b["th"](Zt, q_t, wk, lam_f, lam_g[ng * n:ng * n + 2])
        sp_h = b["h"].sparsity_out(0)
        hess = ca.diagcat(ca.sparsity_cast(hb, ca.diagcat(*[sp_h] * n)), ht)
        hess = hess + lam_f * 2 * c_rate * (lap + has_d ** 2 * e00)

        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": cfg.tol, "ipopt.max_iter": cfg.max_iter, "ipopt.mu_strategy": "adaptive",
                "grad_f": ca.Function("grad_f", [W, P], [J_again, grad], ["x", "p"], ["f", "grad_f_x"]),
                "jac_g": ca.Function("jac_g", [W, P], [g_all, jac], ["x", "p"], ["g", "jac_g_x"]),
                "hess_lag": ca.Function("hess_lag", [W, P, lam_f, lam_g], [ca.triu(hess)],
                                        ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])}
        self.solver = ca.nlpsol("hgbc_ocp", "ipopt", {"x": W, "p": P, "f": J, "g": g_all}, opts)

        c = plant.converter
        lbz = np.r_[np.full(N_STATES, -np.inf), c.d_min]
        ubz = np.r_[np.full(N_STATES, np.inf), c.d_max]
        lbz[cur] = 0.0
        ubz[cur] = np.array([cfg.i_L1_max_A, cfg.i_L23_max_A, cfg.i_L23_max_A]) / STATE_SCALE[cur]
        self.lbx, self.ubx = np.tile(lbz, n + 1), np.tile(ubz, n + 1)
        ub_sub = np.tile(ubz[cur], m - 1)
        lb_nodal = [cfg.v_pv_min_V / _V_PV_SCALE, -np.inf]
        ub_nodal = [np.inf, c.v_out_max / _V_OUT_SCALE]
        lgk = np.r_[np.zeros(N_STATES), np.zeros(self.n_sub), lb_nodal]
        ugk = np.r_[np.zeros(N_STATES), ub_sub, ub_nodal]
        self.lbg = np.r_[np.tile(lgk, n), lb_nodal, 0.0]
        self.ubg = np.r_[np.tile(ugk, n), ub_nodal, 0.0]


@functools.lru_cache(maxsize=64)
def _transcription(plant: Plant, n: int, cfg: OCPConfig) -> _Transcription:
    return _Transcription(plant, n, cfg)


def _profile(name, values, n, lo, hi, unit) -> np.ndarray:
    arr = check_array_finite(name, values).ravel()
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.size != n:
        raise ParameterError(f"{name} must have one value per control interval ({n}), got {arr.size}")
    for k, v in enumerate(arr):
        check_range(f"{name}[{k}]", float(v), lo, hi, unit)
    return arr


def _reversed_diodes(plant: Plant, x0: np.ndarray, G: float, T: float, R: float) -> list[str]:
    """States among i_L1, i_L2, i_L3 at zero that every duty pulls negative at t = 0."""
    f = averaged_model(plant).f
    c = plant.converter
    bad = []
    for k in (_I_L1, _I_L2, _I_L3):
        if x0[k] > 1e-9:
            continue
        # affine in d with matched L2/L3 (the ends decide); with mismatched ones the ON-interval
        # current difference adds terms in d^2 and d^3 (workbench.model.averaged), so look inside too
        duties = (c.d_min, c.d_max) if matched_inductors(c) else np.linspace(c.d_min, c.d_max, 9)
        drive = [float(f(x0, dd, G, T, R)[k]) for dd in duties]
        if max(drive) < 0.0:
            bad.append(STATE_NAMES[k])
    return bad


def precharged_state(plant: Plant, irradiance: float, temperature_C: float | None = None,
                     R_load: float | None = None) -> np.ndarray:
    """Start-up state: the module connected, the converter idle at ``d_min`` (steady).

    Parameters
    ----------
    plant : Plant
    irradiance : float
        Irradiance [W/m2].
    temperature_C : float, optional
        Cell temperature [degC]; default the plant's.
    R_load : float, optional
        Load [ohm]; default the plant's.

    Returns
    -------
    ndarray (6,)
        States [V, A, V, A, A, V]; ``v_out`` is about ``V_oc`` minus the diode drops.
    """
    from ..model.operating import steady_state_at_duty

    return np.asarray(steady_state_at_duty(plant, plant.converter.d_min, irradiance, temperature_C,
                                           R_load)[0], dtype=float)


@functools.lru_cache(maxsize=64)
def _check_integrator(plant: Plant, dt: float, n: int, rtol: float, atol: float) -> ca.Function:
    """CVODES over ``n`` intervals of ``dt`` (``mapaccum`` of one interval), in the scaled states
    ``x / STATE_SCALE``; parameters per interval ``(duty, G, T, R)``."""
    f = averaged_model(plant).f
    z, q = ca.SX.sym("z", N_STATES), ca.SX.sym("q", 4)
    S = ca.DM(STATE_SCALE)
    ode = f(z * S, q[0], q[1], q[2], q[3]) / S
    one = ca.integrator("duty_check", "cvodes", {"x": z, "p": q, "ode": ode}, 0.0, float(dt),
                        {"abstol": float(atol), "reltol": float(rtol), "max_num_steps": 100000})
    return one.mapaccum("duty_check_n", int(n))


def integrate_duty(plant: Plant, x0, duty, irradiance, R_load, temperature_C: float, dt: float,
                   *, rtol: float = 1e-11, atol: float = 1e-11) -> np.ndarray:
    """States at the interval boundaries under a piecewise-constant duty, by CVODES.

    An integration of :attr:`AveragedModel.f` from ``x0`` independent of the OCP's fixed-step RK4:
    SUNDIALS CVODES (variable-order BDF, error-controlled steps) restarted at each interval
    boundary because the duty jumps there, all intervals in one compiled call.  ``atol`` applies to
    the states scaled by :data:`STATE_SCALE` (300 V of output: 3e-9 V).  Measured on an 80-interval
    random duty sequence against DOP853 at 1e-13: 2e-8 V (DOP853 at 1e-9 in Python: 4e-8 V, and
    six times the time).

    Parameters
    ----------
    plant : Plant
    x0 : array (6,)
        Initial state [V, A, V, A, A, V].
    duty, irradiance, R_load : array (N,)
        Per-interval duty [-], irradiance [W/m2] and load [ohm].
    temperature_C : float
        Cell temperature [degC].
    dt : float
        Control interval [s].
    rtol, atol : float
        CVODES tolerances (``atol`` on the scaled states).

    Returns
    -------
    ndarray (N+1, 6)

    Raises
    ------
    SolverFailed
        CVODES failed or the states are not finite.
    """
    duty = np.asarray(duty, dtype=float).ravel()
    n = duty.size
    x0 = np.asarray(x0, dtype=float).ravel()
    if n == 0:
        return x0[None, :].copy()
    q = np.vstack([duty, np.broadcast_to(np.asarray(irradiance, dtype=float).ravel(), (n,)),
                   np.full(n, float(temperature_C)), np.broadcast_to(np.asarray(R_load, dtype=float).ravel(), (n,))])
    F = _check_integrator(plant, float(dt), n, float(rtol), float(atol))
    try:
        zs = np.array(F(x0=x0 / STATE_SCALE, p=q)["xf"], dtype=float).T
    except RuntimeError as err:  # CVODES reports its failures as exceptions
        raise SolverFailed(f"the CVODES check integration failed: {str(err).splitlines()[0]}") from None
    xs = zs * STATE_SCALE
    if not np.all(np.isfinite(xs)):
        raise SolverFailed("the CVODES check integration gave non-finite states")
    return np.vstack([x0, xs])


def _pad(a: np.ndarray, n: int) -> np.ndarray:
    """First ``n`` entries of ``a`` along axis 0, the last one repeated if ``a`` is shorter."""
    if a.shape[0] == 0:
        raise ParameterError("the initial guess is empty")
    return np.concatenate([a[:n], np.repeat(a[-1:], max(0, n - a.shape[0]), axis=0)])


def reference_model(v_ref: np.ndarray, v0: float, dt: float, tau_s: float) -> np.ndarray:
    """First-order reference model ``tau dv_m/dt = v_ref - v_m`` sampled at the nodes ``0 .. N-1``.

    Parameters
    ----------
    v_ref : array (N,)
        Reference per interval (held) [V].
    v0 : float
        ``v_m`` at node 0 [V].
    dt : float
        Control interval [s].
    tau_s : float
        Time constant [s]; 0 returns ``v_ref``.

    Returns
    -------
    ndarray (N,)
    """
    v_ref = np.asarray(v_ref, dtype=float)
    if tau_s <= 0.0:
        return v_ref.copy()
    a = math.exp(-dt / tau_s)
    out = np.empty_like(v_ref)
    v = float(v0)
    for k, r in enumerate(v_ref):
        out[k] = v
        v = r + (v - r) * a
    return out


#: Largest ``h |lambda|`` of an RK4 substep the OCP accepts at its initial and terminal states
#: (RK4 is stable to 2.78 on the negative real axis and 2.83 on the imaginary one; the default
#: plant reaches 1.73 at 1500 W/m2, -10 degC, idle at d = 0).
RK4_STEP_LIMIT = 2.5


@functools.lru_cache(maxsize=16)
def _state_jacobian(plant: Plant) -> ca.Function:
    f = averaged_model(plant).f
    x = ca.SX.sym("x", N_STATES)
    d, G, T, R = (ca.SX.sym(n) for n in ("d", "G", "T_C", "R"))
    return ca.Function("hgbc_state_jacobian", [x, d, G, T, R], [ca.jacobian(f(x, d, G, T, R), x)])


def _check_rk4_step(plant: Plant, cfg: OCPConfig, points, T: float) -> None:
    """Refuse substeps too long for the plant's fastest averaged pole at ``points`` (x, d, G, R).

    The substeps were chosen for the paper's converter at 30 kHz; a slower switching frequency or
    smaller capacitors make the same substep unstable, and IPOPT then fails without saying why.
    """
    h = cfg.interval_s(plant) / cfg.substeps
    jac = _state_jacobian(plant)
    lam = max(float(np.max(np.abs(np.linalg.eigvals(np.array(jac(x, d, g, T, r), dtype=float))))) for x, d, g, r in points)
    if h * lam > RK4_STEP_LIMIT:
        need = math.ceil(cfg.interval_s(plant) * lam / 1.5)
        raise ParameterError(f"OCP substeps of {h * 1e6:.4g} us are too long for this plant: its fastest averaged pole "
                             f"is {lam:.4g} rad/s (h |lambda| = {h * lam:.3g}, RK4 needs < {RK4_STEP_LIMIT:g}); use "
                             f"OCPConfig(substeps={need}) or fewer control_periods (now {cfg.control_periods})")


def _terminal_state(plant, v_ref, G, R, T) -> tuple[np.ndarray, float]:
    """Steady state and duty of the final conditions (the best reachable ones when power-limited)."""
    try:
        op = operating_point(plant, float(G), float(v_ref), float(T), float(R))
        return np.asarray(op.x, dtype=float), float(op.duty)
    except WorkbenchError as err:
        raise SolverFailed(f"no steady state for the terminal cost at G = {G:g} W/m2, v_ref = {v_ref:g} V, "
                           f"R = {R:g} ohm: {err}") from err


def solve_ocp(plant: Plant, x0, v_ref, irradiance, R_load=None, *, d_prev: float | None = None,
              temperature_C: float | None = None, config: OCPConfig | None = None,
              n_intervals: int | None = None, guess: tuple | None = None, check: bool = True) -> OCPResult:
    """Optimal duty trajectory from ``x0`` for the given profiles (see the module docstring).

    Parameters
    ----------
    plant : Plant
    x0 : array (6,)
        Initial state [V, A, V, A, A, V]: a steady state, or :func:`precharged_state` for a start-up.
    v_ref : array (N,) or float
        Output reference per control interval [V].
    irradiance : array (N,) or float
        Irradiance per interval [W/m2], 1-1500.
    R_load : array (N,) or float, optional
        Load per interval [ohm]; default the plant's.
    d_prev : float, optional
        Duty applied before ``t = 0`` (the rate term then includes ``d_0 - d_prev``); ``None`` for a
        start from rest.
    temperature_C : float, optional
        Cell temperature [degC]; default the plant's.
    config : OCPConfig, optional
    n_intervals : int, optional
        Horizon ``N`` when every profile is a scalar.
    guess : (ndarray (M, 6), ndarray (M,)), optional
        Initial guess of states and duties (for example the rest of a previous solution);
        truncated or padded with its last entry to the horizon.  Default: ``x0`` and ``d_prev``
        held (from a steady state), else the steady state of the final conditions.
        Holding the initial steady state is never worse on the default plan's scenarios and avoids
        the poor local optima (output first pumped up, PV short-circuited) that a guess at the
        target's steady state leads some down-steps into.
    check : bool
        Run the independent integration and enforce ``config.residual_tol_V``.

    Returns
    -------
    OCPResult

    Raises
    ------
    ParameterError
        Bad profiles or initial state, or RK4 substeps too long for the plant's fastest averaged pole
        at the initial or the terminal state (``h |lambda| > RK4_STEP_LIMIT``; the message names the
        substeps needed).
    SolverFailed
        IPOPT did not succeed, or the solution's dynamics residual exceeds the tolerance.
    """
    check_args("solve_ocp", plant=(plant, Plant), x0=(x0, ARRAY), v_ref=(v_ref, NUMBERS),
               irradiance=(irradiance, NUMBERS), R_load=(R_load, (NUMBERS, None)), d_prev=(d_prev, (REAL, None)),
               temperature_C=(temperature_C, (REAL, None)), config=(config, (OCPConfig, None)),
               n_intervals=(n_intervals, (INTEGER, None)), guess=(guess, (tuple, list, None)), check=(check, BOOL))
    cfg = config or OCPConfig()
    T = plant.load.temperature_C if temperature_C is None else check_range("temperature", temperature_C, -40, 100, "degC")
    lens = [np.size(v) for v in (v_ref, irradiance, R_load) if v is not None and np.size(v) > 1]
    n = int(n_intervals) if n_intervals is not None else (lens[0] if lens else 0)
    if n < 2:
        raise ParameterError(f"the horizon needs at least 2 control intervals, got {n}")
    vr = _profile("v_ref", v_ref, n, 0.0, plant.converter.v_out_max, "V")
    G = _profile("irradiance", irradiance, n, 1.0, 1500.0, "W/m2")
    R = _profile("R_load", plant.load.R_load if R_load is None else R_load, n, 1.0, 1e6, "ohm")
    x0 = check_array_finite("x0", x0).ravel()
    if x0.size != N_STATES:
        raise ParameterError(f"x0 must have {N_STATES} states {STATE_NAMES}, got {x0.size}")
    if d_prev is not None:
        d_prev = check_range("d_prev", d_prev, 0.0, 1.0, high_inclusive=False)

    tr = _transcription(plant, n, cfg)
    lbx, ubx = tr.lbx.copy(), tr.ubx.copy()
    lbx[:N_STATES] = ubx[:N_STATES] = x0 / STATE_SCALE
    if np.any(x0[[_I_L1, _I_L2, _I_L3]] < -1e-9) or x0[_I_L1] / STATE_SCALE[_I_L1] > tr.ubx[_I_L1] + 1e-9:
        raise ParameterError(f"x0 violates the inductor-current bounds: {dict(zip(STATE_NAMES, x0))}")
    reversed_ = _reversed_diodes(plant, x0, G[0], T, R[0])
    if reversed_:
        raise ParameterError(f"x0 is not a valid initial state: every duty drives {', '.join(reversed_)} "
                             "negative at t = 0 (discharged capacitors?); start from precharged_state()")
    x_ss, d_ss = _terminal_state(plant, vr[-1], G[-1], R[-1], T)
    _check_rk4_step(plant, cfg, [(x0, plant.converter.d_min if d_prev is None else d_prev, G[0], R[0]),
                                 (x_ss, d_ss, G[-1], R[-1])], T)
    if guess is None and d_prev is not None:
        xg, dg = np.tile(x0, (n, 1)), np.full(n, d_prev)
    elif guess is None:
        xg, dg = np.tile(x_ss, (n, 1)), np.full(n, d_ss)
    else:
        xg, dg = (_pad(check_array_finite(name, v), n) for name, v in zip(("guess states", "guess duties"), guess))
        if xg.shape != (n, N_STATES) or dg.shape != (n,):
            raise ParameterError(f"guess must be states (M, {N_STATES}) and duties (M,), got {xg.shape}, {dg.shape}")
    dt = cfg.interval_s(plant)
    if cfg.reference_tau_ms > 0.0:
        d0 = plant.converter.d_min if d_prev is None else d_prev
        y0 = float(np.asarray(tr.outputs(x0, d0, G[0], T, R[0]))[0, 0])
        v_track = reference_model(vr, y0, dt, cfg.reference_tau_ms * 1e-3)
    else:
        v_track = vr.copy()
    p = np.r_[0.0 if d_prev is None else d_prev, 0.0 if d_prev is None else 1.0, T, x_ss / STATE_SCALE,
              v_track, G, R]
    w0 = np.c_[np.vstack([xg, xg[-1]]) / STATE_SCALE, np.r_[dg, dg[-1]]]
    w0[0, :N_STATES] = x0 / STATE_SCALE
    w0 = np.clip(w0.ravel(), lbx, ubx)

    t0 = time.perf_counter()
    sol = tr.solver(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=tr.lbg, ubg=tr.ubg)
    elapsed = time.perf_counter() - t0
    st = tr.solver.stats()
    status = str(st.get("return_status", "unknown"))
    # an interrupt inside IPOPT's callbacks comes back as a failed solve: raise it here
    raise_pending(default=status == "User_Requested_Stop")
    if status not in _OK_STATUS:
        raise SolverFailed(f"OCP solve failed: IPOPT status {status} after {st.get('iter_count')} iterations "
                           f"(N = {n}, v_ref {vr[0]:g}..{vr[-1]:g} V, G {G[0]:g}..{G[-1]:g} W/m2)")
    wz = np.array(sol["x"]).reshape(n + 1, _NZ)
    X = wz[:, :N_STATES] * STATE_SCALE
    X[0] = x0
    duty = np.clip(wz[:n, N_STATES], plant.converter.d_min, plant.converter.d_max)  # IPOPT relaxes bounds by ~1e-8
    d_nodes = np.r_[duty, duty[-1]]
    q_idx = np.r_[np.arange(n), n - 1]
    Y = np.array([np.asarray(tr.outputs(X[k], d_nodes[k], G[q_idx[k]], T, R[q_idx[k]])).ravel()
                  for k in range(n + 1)])
    if check:
        x_chk = integrate_duty(plant, x0, duty, G, R, T, dt)
        y_chk = np.array([float(tr.outputs(x_chk[k], d_nodes[k], G[q_idx[k]], T, R[q_idx[k]])[0])
                          for k in range(n + 1)])
        res_v = float(np.max(np.abs(y_chk - Y[:, 0])))
        res_x = float(np.max(np.abs(x_chk - X) / STATE_SCALE))
        if not math.isfinite(res_v) or res_v > cfg.residual_tol_V:
            raise SolverFailed(f"OCP solution rejected: v_out differs from the independent integration by "
                               f"{res_v:.3g} V (tolerance {cfg.residual_tol_V:g} V)")
    else:
        x_chk, res_v, res_x = np.full_like(X, np.nan), float("nan"), float("nan")
    return OCPResult(t_s=np.arange(n + 1) * dt, x=X, duty=duty, v_out_V=Y[:, 0], v_pv_V=Y[:, 1], i_pv_A=Y[:, 2],
                     v_ref_V=vr, irradiance_W_m2=G, load_ohm=R, v_track_V=v_track, temperature_C=float(T),
                     status=status, iterations=int(st.get("iter_count", -1)), solve_time_s=elapsed,
                     objective=float(sol["f"]), x_check=x_chk, residual_v_out_V=res_v,
                     residual_state=res_x)
