"""The ANN controller's law and its fast network evaluator as compiled functions (numba, cached).

The only implementation of the per-sample law of :class:`workbench.ann.controller.AnnController`
(its docstrings say what each part does and why) and of :class:`workbench.ann.network.FastAnn`'s
evaluation: the classes pack their settings and weights into a parameter vector (:func:`pack`,
:func:`pack_network`), keep their state in a state vector and call :func:`ann_reset` and
:func:`ann_step`; the switched simulator runs an ``AnnController``'s closed loop in compiled code
with :func:`run_loop`, which calls the same :func:`ann_step` on the same state (see
:mod:`workbench.sim.closed_loop`).  The start-up charge mode is
:mod:`workbench.controllers.startup_law`, on a slice of the same state vector.

The values that come from the module's ``V_mp(G, T)`` table are inputs (the caller evaluates them
from the measured irradiance and temperature): the charge mode's set point, the interlock's
threshold and the network's voltage scale.

Network block (from offset ``P_NET`` of the parameter vector): the number of signals, of hidden
layers, the output's ``d_min`` and half span, each hidden layer's rows and columns (inputs + 1),
then each hidden matrix row-major with its bias as the last column and the output row with its
bias last, as :class:`~workbench.ann.network.FastAnn` folds them (every sigmoid written with
``tanh``).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..controllers import startup_law as SL
from ..sim import closed_loop as CL
from ..sim import kernel as K

__all__ = ["pack", "pack_network", "network_width", "new_state", "net_eval", "ann_reset", "ann_step", "run_loop",
           "SIG_SOURCES", "APPROACH_NOISE_V"]

#: The approach test of ``approach_s`` asks the output to cover this much more than the error within
#: ``approach_s`` [V]: a resting output's sampled noise and float32 rounding (one ulp of 250 V,
#: 15 uV, is 0.46 V/s of derivative at 30 kHz, 9 mV over 20 ms) stay far below it, so the test
#: does not flip on them in steady state (without it the float C export drifted 4.8e-5 of duty
#: from the Python over paper-d).
APPROACH_NOISE_V = 0.1

#: The signal names a network may read, in the code order of the parameter vector's source map.
SIG_SOURCES = ("v_ref", "v_out", "v_pv", "d_prev", "v_out_prev", "v_pv_prev")

(P_DMIN, P_DMAX, P_KI, P_ZMAX, P_EBAND, P_GUARD, P_GKP, P_GKI, P_GTT, P_GVMIN, P_INTERLOCK, P_HAS_OV, P_OV,
 P_HAS_RAMP, P_RAMP, P_KPR, P_KDR, P_TFR, P_HAS_APP, P_APP, P_APP_NOISE, P_EVERY, P_CHARGE, P_CHARGE_CAP,
 P_TWO, P_MEMNET, P_NSIG) = range(27)
P_SRC = 27  # source codes of the network's signals (up to 6)
P_Q = P_SRC + 6  # the charge mode's parameter vector (startup_law.pack)
P_NET = P_Q + SL.N_PARAMS  # the network block
(S_Z, S_T, S_R, S_RAMPED, S_U, S_DV, S_VPREV, S_ARMED, S_CALLS, S_CAPPED, S_IG, S_UG, S_MEM_D, S_MEM_VO,
 S_MEM_VP) = range(15)
S_CHARGE = 15  # the charge mode's state (startup_law), 3 entries
S_SIG = S_CHARGE + SL.N_STATE  # signal vector (6)
S_WORK = S_SIG + 6  # network scratch

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
_JIT_BORROW = dict(_JIT, _nrt=False)  # per-sample functions: no reference counting (see workbench.sim.kernel)


def pack_network(fast) -> np.ndarray:
    """The network block of a :class:`~workbench.ann.network.FastAnn`'s folded matrices."""
    head = [float(fast._n), float(len(fast._layers)), fast._lo, fast._half_span]
    mats = []
    for W, _view, _buf in fast._layers:
        head += [float(W.shape[0]), float(W.shape[1])]
        mats.append(W.ravel())
    return np.concatenate([np.array(head)] + mats + [fast._w_out])


def network_width(fast) -> int:
    """Scratch entries :func:`net_eval` needs: two buffers of the widest layer plus one."""
    widths = [fast._n] + [W.shape[0] for W, _v, _b in fast._layers]
    return 2 * (max(widths) + 1)


def pack(ctrl, net_block: np.ndarray) -> np.ndarray:
    """Parameter vector of an :class:`~workbench.ann.controller.AnnController`."""
    p = np.zeros(P_NET)
    p[[P_DMIN, P_DMAX, P_KI, P_ZMAX, P_EBAND]] = ctrl.d_min, ctrl.d_max, ctrl.ki, ctrl.z_max, ctrl.e_band
    if ctrl.guard is not None:
        g = ctrl.guard
        p[[P_GUARD, P_GKP, P_GKI, P_GTT, P_GVMIN]] = 1.0, g.kp, g.ki, g.tt_s, g.v_pv_min_V
    p[P_INTERLOCK] = ctrl.precharge_v is not None or ctrl.precharge_fraction is not None
    p[P_HAS_OV], p[P_OV] = ctrl.overvoltage_V is not None, ctrl.overvoltage_V or 0.0
    p[P_HAS_RAMP], p[P_RAMP] = ctrl.ramp_V_per_s is not None, ctrl.ramp_V_per_s or 0.0
    p[[P_KPR, P_KDR, P_TFR]] = ctrl.kp_residual, ctrl.kd_residual, ctrl.tf_residual_s
    p[P_HAS_APP], p[P_APP], p[P_APP_NOISE] = ctrl.approach_s is not None, ctrl.approach_s or 0.0, APPROACH_NOISE_V
    p[P_EVERY] = ctrl.update_every
    p[P_CHARGE] = ctrl.startup is not None
    p[P_CHARGE_CAP] = ctrl.startup is not None and ctrl.startup.cap
    p[P_TWO] = 2.0
    p[P_MEMNET] = bool(ctrl.net.memory)
    signals = ctrl.net.signals
    p[P_NSIG] = len(signals)
    p[P_SRC:P_SRC + len(signals)] = [SIG_SOURCES.index(s) for s in signals]
    if ctrl.startup is not None:
        p[P_Q:P_Q + SL.N_PARAMS] = SL.pack(ctrl.startup, ctrl.d_min, ctrl.d_max)
    return np.concatenate([p, net_block])


def new_state(width: int) -> np.ndarray:
    """State vector of a controller (``width``: :func:`network_width`)."""
    s = np.zeros(S_WORK + width)
    s[S_T] = s[S_R] = np.nan
    s[S_CHARGE:S_CHARGE + SL.N_STATE] = SL.new_state()
    return s


@nb.njit(**_JIT_BORROW)
def net_eval(p, off, sig, work):
    """The network's duty [-] for the signal vector ``sig`` (block at ``p[off:]``; scratch ``work``)."""
    n_sig = int(p[off])
    nh = int(p[off + 1])
    lo, half = p[off + 2], p[off + 3]
    mat = off + 4 + 2 * nh
    half_w = work.shape[0] // 2
    cur = 0
    for i in range(n_sig):
        work[i] = sig[i]
    work[n_sig] = 1.0
    width = n_sig
    for layer in range(nh):
        rows = int(p[off + 4 + 2 * layer])
        cols = int(p[off + 5 + 2 * layer])
        nxt = half_w - cur
        # eight rows at a time, each summed left to right with the bias (times 1) last, as one row
        # alone (the same sums, bit for bit): independent chains of additions instead of one
        i = 0
        while i + 8 <= rows:
            b0 = mat + i * cols
            b1, b2, b3 = b0 + cols, b0 + 2 * cols, b0 + 3 * cols
            b4, b5, b6, b7 = b0 + 4 * cols, b0 + 5 * cols, b0 + 6 * cols, b0 + 7 * cols
            w = work[cur]
            a0, a1, a2, a3 = p[b0] * w, p[b1] * w, p[b2] * w, p[b3] * w
            a4, a5, a6, a7 = p[b4] * w, p[b5] * w, p[b6] * w, p[b7] * w
            for j in range(1, cols):
                w = work[cur + j]
                a0 = a0 + p[b0 + j] * w
                a1 = a1 + p[b1 + j] * w
                a2 = a2 + p[b2 + j] * w
                a3 = a3 + p[b3 + j] * w
                a4 = a4 + p[b4 + j] * w
                a5 = a5 + p[b5 + j] * w
                a6 = a6 + p[b6 + j] * w
                a7 = a7 + p[b7 + j] * w
            work[nxt + i] = math.tanh(a0)
            work[nxt + i + 1] = math.tanh(a1)
            work[nxt + i + 2] = math.tanh(a2)
            work[nxt + i + 3] = math.tanh(a3)
            work[nxt + i + 4] = math.tanh(a4)
            work[nxt + i + 5] = math.tanh(a5)
            work[nxt + i + 6] = math.tanh(a6)
            work[nxt + i + 7] = math.tanh(a7)
            i += 8
        while i < rows:
            base = mat + i * cols
            acc = p[base] * work[cur]
            for j in range(1, cols):
                acc = acc + p[base + j] * work[cur + j]
            work[nxt + i] = math.tanh(acc)
            i += 1
        work[nxt + rows] = 1.0
        mat += rows * cols
        cur = nxt
        width = rows
    acc = p[mat] * work[cur]
    for j in range(1, width + 1):
        acc = acc + p[mat + j] * work[cur + j]
    return lo + half * (1.0 + math.tanh(acc))


@nb.njit(**_JIT_BORROW)
def _network(p, s, v_ref, v_out, v_pv, k):
    """The network's duty at the signals (the first three scaled by ``k``) and the memory in ``s``."""
    n_sig = int(p[P_NSIG])
    sig = s[S_SIG:S_SIG + 6]
    for i in range(n_sig):
        src = int(p[P_SRC + i])
        if src == 0:
            sig[i] = k * v_ref
        elif src == 1:
            sig[i] = k * v_out
        elif src == 2:
            sig[i] = k * v_pv
        else:
            sig[i] = s[S_MEM_D + src - 3]
    return net_eval(p, P_NET, sig, s[S_WORK:])


@nb.njit(**_JIT_BORROW)
def _remember(s, duty, v_out, v_pv):
    s[S_MEM_D] = duty
    s[S_MEM_VO] = v_out
    s[S_MEM_VP] = v_pv
    s[S_VPREV] = v_out  # the residual derivative's previous sample


@nb.njit(**_JIT_BORROW)
def _track_guard(p, s, duty, v_pv):
    """Set the guard's integrator so that its cap equals ``duty`` at ``v_pv`` (bumpless)."""
    if p[P_GUARD] != 0.0:
        s[S_IG] = duty - p[P_GKP] * (v_pv - p[P_GVMIN])
        s[S_UG] = duty


@nb.njit(**_JIT_BORROW)
def ann_reset(p, s, t, v_ref, v_out, v_pv, duty0, k):
    """Start a run at time ``t`` [s] with ``duty0`` applied (``k``: the network's voltage scale)."""
    d_min, d_max = p[P_DMIN], p[P_DMAX]
    s[S_Z] = 0.0
    s[S_T] = t
    s[S_R] = math.nan
    s[S_RAMPED] = 0.0
    u = min(max(duty0, d_min), d_max)
    s[S_U] = u
    s[S_DV] = 0.0
    if (p[P_KI] > 0.0 and u > d_min and p[P_EVERY] == 1.0 and p[P_MEMNET] == 0.0
            and abs(v_ref - v_out) <= p[P_EBAND]):
        net = _network(p, s, v_ref, v_out, v_pv, k)
        s[S_Z] = min(max(u - net, -p[P_ZMAX]), p[P_ZMAX])
    s[S_ARMED] = 0.0 if p[P_INTERLOCK] != 0.0 else 1.0
    s[S_CALLS] = 0.0
    s[S_CAPPED] = 0.0
    if p[P_CHARGE] != 0.0:
        SL.charge_reset(s[S_CHARGE:S_CHARGE + SL.N_STATE], t)
    _remember(s, u, v_out, v_pv)
    _track_guard(p, s, u, v_pv)


@nb.njit(**_JIT_BORROW)
def ann_step(p, s, t, v_ref, v_out, v_pv, v_set, threshold, k):
    """Duty [-] for the next period from the measurement at ``t`` [s] (``v_set``: the charge mode's
    set point, ``threshold``: the interlock's, ``k``: the network's voltage scale)."""
    calls = s[S_CALLS]
    s[S_CALLS] = calls + 1.0
    if calls % p[P_EVERY] != 0.0:
        return s[S_U]
    d_min, d_max, z_max, e_band = p[P_DMIN], p[P_DMAX], p[P_ZMAX], p[P_EBAND]
    cs = s[S_CHARGE:S_CHARGE + SL.N_STATE]
    q = p[P_Q:P_Q + SL.N_PARAMS]
    u = _network(p, s, v_ref, v_out, v_pv, k)
    dt = 0.0 if math.isnan(s[S_T]) else t - s[S_T]
    s[S_T] = t
    if s[S_ARMED] == 0.0:
        if v_pv >= threshold and v_out >= 0.9 * v_pv:
            s[S_ARMED] = 1.0
        else:
            s[S_U] = d_min
            if p[P_CHARGE] != 0.0:
                cs[SL.C_T] = t  # ChargeLoop.hold
            _remember(s, d_min, v_out, v_pv)
            return d_min
    if p[P_CHARGE] != 0.0 and cs[SL.C_ACTIVE] != 0.0:
        d = SL.charge_step(q, cs, t, v_ref, v_out, v_pv, v_set)
        if not math.isnan(d):
            s[S_U] = d
            _track_guard(p, s, d, v_pv)  # the guard's cap meets the applied duty at the hand-over
            _remember(s, d, v_out, v_pv)
            return d
    r = v_ref
    if p[P_HAS_RAMP] != 0.0 and s[S_RAMPED] == 0.0:
        # the hand-over ramp: starts at the output at the first step the network is in control
        if math.isnan(s[S_R]):
            s[S_R] = min(v_out, v_ref)
        else:
            s[S_R] = min(v_ref, s[S_R] + p[P_RAMP] * dt)
        if s[S_R] >= v_ref:
            s[S_RAMPED] = 1.0
        else:
            r = s[S_R]
            u = _network(p, s, r, v_out, v_pv, k)
    cap = d_max
    floor = d_min
    if p[P_HAS_OV] != 0.0 and v_pv > 0.0 and abs(v_out - v_ref) > p[P_OV]:
        if v_out > v_ref:
            cap = min(cap, SL.ideal_duty(v_ref / v_pv, p[P_TWO]))
        else:
            floor = SL.ideal_duty(v_ref / v_pv, p[P_TWO])
    if p[P_CHARGE_CAP] != 0.0:
        cap = min(cap, SL.charge_cap(q, cs, t, v_out, v_pv, s[S_CAPPED] != 0.0, v_set))
    if p[P_GUARD] != 0.0:
        eg = v_pv - p[P_GVMIN]
        track = (dt / max(p[P_GTT], dt) if dt > 0 else 0.0) * (s[S_U] - s[S_UG])
        s[S_IG] += p[P_GKI] * dt * eg + track
        s[S_UG] = p[P_GKP] * eg + s[S_IG]
        cap = min(cap, s[S_UG])
    if (p[P_KDR] > 0.0 or p[P_HAS_APP] != 0.0) and dt > 0.0:
        # filtered derivative of the measured output, first order (tf_residual_s)
        a = dt / (p[P_TFR] + dt)
        s[S_DV] += a * ((v_out - s[S_VPREV]) / dt - s[S_DV])
        if p[P_KDR] > 0.0:
            u -= min(max(p[P_KDR] * s[S_DV], -z_max), z_max)
    if p[P_KPR] > 0.0:
        u += p[P_KPR] * min(max(r - v_out, -e_band), e_band)
    held = False  # the integrator held by the cap: the cap is what limits the duty
    if p[P_KI] > 0.0:
        e = r - v_out
        dv = s[S_DV]
        approaching = (p[P_HAS_APP] != 0.0 and e * dv > 0.0
                       and abs(dv) * p[P_APP] > abs(e) + p[P_APP_NOISE])
        if abs(e) <= e_band and not approaching:
            z = min(max(s[S_Z] + p[P_KI] * e * dt, -z_max), z_max)
            d = u + z
            held = d > cap and e > 0.0
            if not (held or (d < d_min and e < 0.0)):
                s[S_Z] = z
        u += s[S_Z]
    u = max(u, min(floor, cap))  # the governor's floor, never above the caps
    s[S_CAPPED] = 1.0 if (u >= cap or held) else 0.0
    ua = min(max(min(u, cap), d_min), d_max)
    s[S_U] = ua
    _remember(s, ua, v_out, v_pv)
    return ua


@nb.njit(**_JIT)
def run_loop(k_stop, n, pos, pend_k, pend_d, p, s, v_ref, aux, average, every, delay, d_lo, d_hi, t0, T, n_grid,
             duty, set_idx, set_lo, sets, proj, pvp, carry, full_from, rec_raw, raw_f, raw_i, cnt, per, status):
    """The closed loop with :func:`ann_step` (a driver of :mod:`workbench.sim.closed_loop`, whose
    docstring lists the arguments); ``aux[k]`` holds the charge mode's set point and the
    interlock's threshold [V] and the network's voltage scale [-] at period ``k``."""
    k = int(pos[CL.L_K])
    status[0] = K.ST_OK
    scratch = K.new_scratch()
    while k < k_stop:
        if pos[CL.L_PHASE] == 0.0:
            d = 0.0
            sampled = k % every == 0
            if sampled:
                y, v_pv = CL.sample_inputs(k, average, per, carry)
                d = ann_step(p, s, t0 + k * T, v_ref[k], y, v_pv, aux[k, 0], aux[k, 1], aux[k, 2])
                if not math.isfinite(d):
                    CL.controller_failed(status, t0 + k * T, d)
                    break
            CL.schedule(k, sampled, d, n, pos, pend_k, pend_d, every, delay, d_lo, d_hi, duty)
        k = CL.advance_span(k, k_stop, pos, t0, T, n_grid, duty, set_idx, set_lo, sets, proj, pvp, carry,
                            full_from, rec_raw, raw_f, raw_i, cnt, per, status, scratch)
        if status[0] != K.ST_OK:
            break
    pos[CL.L_K] = k
