"""The discrete PID's control law as compiled functions on flat arrays (numba, nopython, cached).

This is the only implementation of the law of :class:`workbench.controllers.pid.DiscretePID`
(read its module docstring for what it does and why): the class packs its gains into a parameter
vector (:func:`pack`), keeps its state in a state vector and calls :func:`pid_reset` and
:func:`pid_step`; the switched simulator runs a :class:`~workbench.controllers.pid.DiscretePID`'s closed loop in
compiled code with :func:`run_loop`, which calls the same :func:`pid_step` on the same state (see
:mod:`workbench.sim.closed_loop`), so a closed-loop run does not return to Python once per
switching period.  The C export
(:mod:`workbench.export.pid_c`) is a mirror of this law, checked against it.

The PV-voltage floor of the guard (fixed, or a fraction of ``V_mp(G, T)`` from the module's
table) is an input of every call: the caller evaluates it from the measured irradiance and
temperature.

Parameter vector (``P_*`` offsets), all floats: the gains, the derived tracking times, the rate
limits per sample, flags (1.0 / 0.0) for the optional elements and the duty limits.  State vector
(``S_*`` offsets): the rate-limited reference, the integrator, the filtered derivative, the last
output voltage, the unclamped and the applied duty, the guard's cap and integrator, the guard and
discharge-mode flags, the discharge offset, the output's lowest value and stall count in the
discharge mode, the next sample time and the started flag.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..sim import closed_loop as CL
from ..sim import kernel as K
from .startup_law import ideal_duty

__all__ = ["pack", "new_state", "pid_reset", "pid_step", "run_loop", "N_PARAMS", "N_STATE"]

(P_KP, P_KI, P_KD, P_TF, P_B, P_TT, P_CLAMP, P_DOWN, P_UP, P_SLEW, P_HAS_LEAD, P_LEAD, P_HAS_DIS, P_DIS,
 P_GUARD, P_GKP, P_GKI, P_GHEAD, P_GBAND, P_TTG, P_DT, P_DMIN, P_DMAX, P_STALL, P_DINIT, P_TWO) = range(26)
N_PARAMS = 26
(S_R, S_I, S_D, S_Y, S_U, S_UA, S_UG, S_IG, S_GACT, S_DIS, S_DELTA, S_YLOW, S_NSTALL, S_TNEXT,
 S_STARTED) = range(15)
N_STATE = 15

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
_JIT_BORROW = dict(_JIT, _nrt=False)  # per-sample functions: no reference counting (see workbench.sim.kernel)


def pack(gains, guard, *, dt: float, tt: float, tt_g: float, stall_n: int, d_min: float, d_max: float,
         duty0: float) -> np.ndarray:
    """Parameter vector of a :class:`~workbench.controllers.pid.PIDGains` and optional ``PVGuard``.

    ``dt`` is the sample time [s], ``tt`` and ``tt_g`` the tracking times of the loop and the guard
    [s], ``stall_n`` the discharge mode's stall count [samples], ``d_min``/``d_max`` the duty limits
    and ``duty0`` the duty before the first output [-].
    """
    p = np.zeros(N_PARAMS)
    down = math.inf if gains.slew_V_per_s is None else gains.slew_V_per_s * dt
    up = down if gains.slew_up_V_per_s is None else gains.slew_up_V_per_s * dt
    p[[P_KP, P_KI, P_KD, P_TF, P_B, P_TT]] = gains.kp, gains.ki, gains.kd, gains.tf_s, gains.b, tt
    p[P_CLAMP] = gains.anti_windup == "clamping"
    p[[P_DOWN, P_UP]] = down, up
    p[P_SLEW] = gains.slew_V_per_s is not None or gains.slew_up_V_per_s is not None
    p[P_HAS_LEAD], p[P_LEAD] = gains.lead_V is not None, gains.lead_V or 0.0
    p[P_HAS_DIS], p[P_DIS] = gains.discharge_V is not None, gains.discharge_V or 0.0
    if guard is not None:
        p[[P_GUARD, P_GKP, P_GKI, P_GHEAD, P_GBAND, P_TTG]] = 1.0, guard.kp, guard.ki, guard.headroom, guard.band_V, tt_g
    p[[P_DT, P_DMIN, P_DMAX, P_STALL, P_DINIT, P_TWO]] = dt, d_min, d_max, stall_n, duty0, 2.0
    return p


def new_state() -> np.ndarray:
    """A state vector of a controller that has not started (the first step resets it)."""
    return np.zeros(N_STATE)


@nb.njit(**_JIT_BORROW)
def _headroom(p, eg):
    return p[P_GHEAD] * min(max(eg / p[P_GBAND], 0.0), 1.0)


@nb.njit(**_JIT_BORROW)
def pid_reset(p, s, t, y, r, v_pv, floor, duty0):
    """Start at time ``t`` [s] with output ``y``, reference ``r``, PV voltage ``v_pv`` [V], guard floor
    ``floor`` [V] and ``duty0`` applied (bumpless)."""
    d0 = min(max(duty0, p[P_DMIN]), p[P_DMAX])
    r0 = y if p[P_SLEW] != 0.0 else r
    s[S_R] = r0
    s[S_I] = d0 - p[P_KP] * (p[P_B] * r0 - y)
    s[S_D] = 0.0
    s[S_Y] = y
    s[S_U] = d0
    s[S_UA] = d0
    if p[P_GUARD] != 0.0:
        s[S_UG] = d0 + _headroom(p, v_pv - floor)
        s[S_IG] = s[S_UG] - p[P_GKP] * (v_pv - floor)
        s[S_GACT] = 0.0
    s[S_DIS] = 0.0
    s[S_DELTA] = 0.0
    s[S_YLOW] = y
    s[S_NSTALL] = 0.0
    s[S_TNEXT] = t
    s[S_STARTED] = 1.0


@nb.njit(**_JIT_BORROW)
def _guard_step(p, s, v_pv, floor):
    dt = p[P_DT]
    eg = v_pv - floor
    s[S_IG] += p[P_GKI] * dt * eg
    target = s[S_UA] + _headroom(p, eg)
    if s[S_GACT] == 0.0:
        s[S_IG] += (dt / p[P_TTG]) * (target - s[S_UG])
        if p[P_GKP] * eg + s[S_IG] < target:  # the cap never lags below its target while out of control
            s[S_IG] = target - p[P_GKP] * eg
    else:
        w = min(max(2.0 * eg / p[P_GBAND] - 1.0, 0.0), 1.0)  # release: 0 within half the band, 1 at the band
        if w > 0.0:
            s[S_IG] += w * (dt / p[P_TTG]) * (target - s[S_UG])
    s[S_UG] = p[P_GKP] * eg + s[S_IG]
    return s[S_UG]


@nb.njit(**_JIT_BORROW)
def _discharge_mode(p, s, y, r, v_pv):
    """Enter or leave the discharge mode; True while in it."""
    if s[S_DIS] == 0.0:
        if y > r + p[P_DIS] and v_pv > 0.0:
            s[S_DIS] = 1.0
            s[S_DELTA] = min(max(s[S_UA] - ideal_duty(y / v_pv, p[P_TWO]), -0.05), 0.1)
            s[S_YLOW] = y
            s[S_NSTALL] = 0.0
        return s[S_DIS] != 0.0
    if y < s[S_YLOW]:
        s[S_YLOW] = y
        s[S_NSTALL] = 0.0
    else:
        s[S_NSTALL] += 1.0
    exit_V = max(p[P_LEAD] if p[P_HAS_LEAD] != 0.0 else 0.0, 0.01 * r)
    if y <= r + exit_V or v_pv <= 0.0 or s[S_NSTALL] > p[P_STALL]:
        s[S_DIS] = 0.0
        s[S_R] = r
    return s[S_DIS] != 0.0


@nb.njit(**_JIT_BORROW)
def _discharge_step(p, s, y, r, v_pv, floor):
    dt = p[P_DT]
    s[S_R] = r
    u = ideal_duty(r / v_pv, p[P_TWO]) + s[S_DELTA]
    cap = p[P_DMAX]
    if p[P_GUARD] != 0.0:
        cap = min(cap, _guard_step(p, s, v_pv, floor))
    u = min(max(u, p[P_DMIN]), cap)
    s[S_D] = (p[P_TF] * s[S_D] - p[P_KD] * (y - s[S_Y])) / (p[P_TF] + dt)
    s[S_Y] = y
    s[S_I] = u - p[P_KP] * (p[P_B] * r - y) - s[S_D]  # the integrator tracks the feedforward duty
    s[S_U] = u
    s[S_UA] = u
    if p[P_GUARD] != 0.0:
        s[S_GACT] = 1.0 if s[S_UG] < u else 0.0
    return u


@nb.njit(**_JIT_BORROW)
def pid_step(p, s, t, y, r, v_pv, floor):
    """Duty [-] for the next period from the measurement at time ``t`` [s]: output ``y``, reference
    ``r``, PV voltage ``v_pv`` [V] and the guard's floor ``floor`` [V] (held between samples)."""
    if s[S_STARTED] == 0.0:
        pid_reset(p, s, t, y, r, v_pv, floor, p[P_DINIT])
    dt = p[P_DT]
    if t < s[S_TNEXT] - 1e-3 * dt:
        return s[S_UA]
    s[S_TNEXT] = t + dt
    if p[P_HAS_DIS] != 0.0 and _discharge_mode(p, s, y, r, v_pv):
        return _discharge_step(p, s, y, r, v_pv, floor)
    kp, ki, b = p[P_KP], p[P_KI], p[P_B]
    down, up = p[P_DOWN], p[P_UP]
    has_lead, lead = p[P_HAS_LEAD] != 0.0, p[P_LEAD]
    guard = p[P_GUARD] != 0.0
    rr = s[S_R]
    if (r - rr) * (y - rr) > 0.0:  # the output is ahead of the ramp: catch up with it
        r_new = min(max(y, min(rr, r)), max(rr, r))
        if r > rr:  # rising on its own: the loop restarts from the output, as at reset
            s[S_I] = s[S_UA] - kp * (b * r_new - y)
        rr = r_new
    r = rr + min(max(r - rr, -down), up)
    if has_lead and r < rr and r < y - lead:  # a falling ramp waits for the output
        r = min(y - lead, rr)
    r_free = r  # the reference before the power-limit clamp, for the guard's in-control test
    if has_lead and guard and s[S_GACT] != 0.0 and r > y + lead:
        r = y + lead  # at the power limit the reference the loop sees stays near the output
    s[S_R] = r
    e = r - y
    prev_sat = s[S_UA]
    if p[P_CLAMP] == 0.0:
        track = (dt / p[P_TT]) * (prev_sat - s[S_U]) if math.isfinite(p[P_TT]) else 0.0
        i_new = s[S_I] + ki * dt * e + track
    else:
        i_new = s[S_I] + ki * dt * e
    s[S_D] = (p[P_TF] * s[S_D] - p[P_KD] * (y - s[S_Y])) / (p[P_TF] + dt)
    s[S_Y] = y
    pp = kp * (b * r - y)
    d_min, d_max = p[P_DMIN], p[P_DMAX]
    if e > 0.0 and s[S_UA] <= d_min:  # leaving the lower limit: from the limit, not below it
        i_new = max(i_new, d_min - pp)
    u = pp + i_new + s[S_D]
    u_ask = u  # the loop's demand before the clamping
    if p[P_CLAMP] != 0.0:  # integrate only up to the limit, never further into it
        cap = min(d_max, s[S_UG]) if guard else d_max
        if u > cap and e > 0.0:
            i_new = max(s[S_I], cap - pp - s[S_D])
        elif u < d_min and e < 0.0:
            i_new = min(s[S_I], d_min - pp - s[S_D])
        u = pp + i_new + s[S_D]
    s[S_I] = i_new
    s[S_U] = u
    cap = d_max
    if guard:
        cap = min(cap, _guard_step(p, s, v_pv, floor))
        # in control: the cap is below the demand the loop would make without either clamp
        s[S_GACT] = 1.0 if s[S_UG] < u_ask + (kp * b + ki * dt) * (r_free - r) else 0.0
    ua = min(max(min(u, cap), d_min), d_max)
    s[S_UA] = ua
    return ua


@nb.njit(**_JIT)
def run_loop(k_stop, n, pos, pend_k, pend_d, p, s, v_ref, aux, average, every, delay, d_lo, d_hi, t0, T, n_grid,
             duty, set_idx, set_lo, sets, proj, pvp, carry, full_from, rec_raw, raw_f, raw_i, cnt, per, status):
    """The closed loop with :func:`pid_step` (a driver of :mod:`workbench.sim.closed_loop`, whose
    docstring lists the arguments); ``aux[k, 0]`` is the guard's floor at period ``k`` [V]."""
    k = int(pos[CL.L_K])
    status[0] = K.ST_OK
    scratch = K.new_scratch()
    while k < k_stop:
        if pos[CL.L_PHASE] == 0.0:
            d = 0.0
            sampled = k % every == 0
            if sampled:
                y, v_pv = CL.sample_inputs(k, average, per, carry)
                d = pid_step(p, s, t0 + k * T, y, v_ref[k], v_pv, aux[k, 0])
                if not math.isfinite(d):
                    CL.controller_failed(status, t0 + k * T, d)
                    break
            CL.schedule(k, sampled, d, n, pos, pend_k, pend_d, every, delay, d_lo, d_hi, duty)
        k = CL.advance_span(k, k_stop, pos, t0, T, n_grid, duty, set_idx, set_lo, sets, proj, pvp, carry,
                            full_from, rec_raw, raw_f, raw_i, cnt, per, status, scratch)
        if status[0] != K.ST_OK:
            break
    pos[CL.L_K] = k
