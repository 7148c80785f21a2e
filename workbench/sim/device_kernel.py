"""Compiled inner loop of the device-level switched simulator (numba, nopython, cached).

Like :mod:`workbench.sim.kernel` it knows no circuit: every mode arrives as the propagators of an
augmented linear system, built by :mod:`workbench.sim.device_switched` from the CasADi equations of
:mod:`workbench.model.device_topology`.  The augmented state is::

    z = (x (9), i_pv, d i_pv/dt, 1, int x (9), int i_pv, int v_out, int v_pv)     (NZ = 24)

so that ``z' = M z`` holds exactly for a PV current linear in time, and the integrals for the
period averages come with the state.  For each mode ``E[m, j] = exp(M h / 2^j)`` for ``j = 0..K``
(``h = T / n_grid``): any interval that is a whole number of quanta ``q = h / 2^K`` is integrated
exactly by the binary digits of its length, and an event (a guard changing sign) is located to one
quantum by bisection on those digits.  With ``K = 30`` and 40 sub-steps of a 33 us period,
``q = 8e-16 s``.  The stiff modes (the switch capacitance against ``r_ds_on`` or a diode's ``r_d``:
time constants of 50 ps) are no harder than the slow ones.

Guards (one per piecewise-linear element) are output rows; an element conducts where its guard is
positive, so a mode is consistent with the state when every guard's sign matches its flag.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .kernel import pv_solve

NXD = 9
IU, IDU, IONE, IINT = 9, 10, 11, 12
I_IU, I_IVOUT, I_IVPV = 21, 22, 23
NZ = 24
NS = 12  # state part (x, i_pv, d i_pv/dt, 1); the integrals follow
# output rows
R_VPV, R_VOUT, R_ID1, R_IDO, R_G0 = 0, 1, 2, 3, 4
# per-period record: averages x (9), v_out, v_pv, i_pv; start x (9), v_out, v_pv, i_pv; energy
P_AVG, P_START, P_ENERGY = 0, 12, 24
N_PER = 25
# raw record: t, x (9), v_out, v_pv, i_pv
N_RAW = 13
# parameters of the switching energies (full level)
(E_ON, E_OFF, V_REF, I_REF, Q_RR, I_RR, C_C1, C_CO, V_F, T_D_ON, T_D_OFF, E_OSS, E_OSS_EXP, C_S1, C_S2, C_S3,
 L_1, L_2, L_3, T_SW) = range(20)
N_EPAR = 20
ST_OK, ST_BUFFER, ST_DIVERGED, ST_PV_FAILED, ST_ZENO = 0, 1, 2, 3, 4
X_LIMIT = 1e7
MAX_EVENTS_PER_PERIOD = 400

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")


@nb.njit(**_JIT)
def _mvs(E, z, out):
    """``out = Phi z`` on the first NS entries (the state part of ``E = [[Phi, 0], [J, I]]``)."""
    for i in range(NS):
        acc = 0.0
        for j in range(NS):
            acc += E[i, j] * z[j]
        out[i] = acc


@nb.njit(**_JIT)
def _mv(E, z, out):
    """``out = E z`` for the block structure ``[[Phi, 0], [J, I]]``."""
    for i in range(NS):
        acc = 0.0
        for j in range(NS):
            acc += E[i, j] * z[j]
        out[i] = acc
    for i in range(NS, NZ):
        acc = z[i]
        for j in range(NS):
            acc += E[i, j] * z[j]
        out[i] = acc


@nb.njit(**_JIT)
def _row(rows, m, r, z):
    acc = 0.0
    for j in range(IINT):
        acc += rows[m, r, j] * z[j]
    return acc


@nb.njit(**_JIT)
def consistent(rows, m, n_el, z):
    """Whether every guard's sign matches the conduction flag of mode ``m``."""
    for e in range(n_el):
        g = _row(rows, m, R_G0 + e, z)
        on = (m >> (e + 1)) & 1
        if on == 1 and g < 0.0:
            return False
        if on == 0 and g > 0.0:
            return False
    return True


@nb.njit(**_JIT)
def select_mode(rows, gate, m_prev, n_el, z):
    """Mode with gate ``gate`` consistent with ``z`` (fixed point from the previous flags)."""
    m = (m_prev & ~1) | gate
    for _ in range(4 * n_el + 4):
        flip = -1
        for e in range(n_el):
            g = _row(rows, m, R_G0 + e, z)
            on = (m >> (e + 1)) & 1
            if (on == 1 and g < 0.0) or (on == 0 and g > 0.0):
                flip = e
                break
        if flip < 0:
            return m
        m ^= 1 << (flip + 1)
    return m


@nb.njit(**_JIT)
def propagate(E, m, K, z, n, tmp):
    """Advance ``z`` in place by ``n`` quanta (``0 <= n <= 2^K``) in mode ``m``."""
    for j in range(K + 1):
        if (n >> (K - j)) & 1:
            _mv(E[m, j], z, tmp)
            for i in range(NZ):
                z[i] = tmp[i]


@nb.njit(**_JIT)
def propagate_state(E, m, K, z, n, tmp):
    """Like :func:`propagate` on the state part only (the integrals are left stale)."""
    for j in range(K + 1):
        if (n >> (K - j)) & 1:
            _mvs(E[m, j], z, tmp)
            for i in range(NS):
                z[i] = tmp[i]


@nb.njit(**_JIT)
def _pv(rows, m, z, pvrow, guess):
    v = 0.0
    for j in range(NXD):
        v += rows[m, R_VPV, j] * z[j]
    v += rows[m, R_VPV, IONE]
    return pv_solve(v, pvrow[2] + rows[m, R_VPV, IU], pvrow[0], pvrow[1], pvrow[3], pvrow[4], guess)


@nb.njit(**_JIT)
def _take(z, k, cap, energy):
    """Take ``energy`` [J] from the capacitor state ``z[k]`` of capacitance ``cap`` [F]."""
    v = z[k]
    e = 0.5 * cap * v * v - energy
    z[k] = math.copysign(math.sqrt(e / (0.5 * cap)), v) if e > 0.0 else 0.0


@nb.njit(**_JIT)
def edge_energy(rows, m, z, gate_on, ep):
    """Switching energies of a gate edge taken from C1 (S1, D1) and Co (S2, S3, Do) [J, J].

    ``m`` is the mode just before the edge.  MOSFETs: ``e (V / v_ref)(I / i_ref)`` with the voltage
    the switch blocks and the inductor current it takes or gives up; diodes forced off by the
    turn-on: ``q_rr (I_F / i_rr) V_R``.
    """
    v_c1, v_co = z[2], z[5]
    i1, i2, i3 = z[1], z[3], z[4]
    e1 = 0.0
    eo = 0.0
    if gate_on:
        e1 += ep[E_ON] * max(z[6], 0.0) / ep[V_REF] * max(i1, 0.0) / ep[I_REF]
        eo += ep[E_ON] * (max(z[7], 0.0) * max(i2, 0.0) + max(z[8], 0.0) * max(i3, 0.0)) / (ep[V_REF] * ep[I_REF])
        i_d1 = _row(rows, m, R_ID1, z)
        i_do = _row(rows, m, R_IDO, z)
        e1 += ep[Q_RR] * max(i_d1, 0.0) / ep[I_RR] * v_c1
        eo += ep[Q_RR] * max(i_do, 0.0) / ep[I_RR] * (v_c1 + v_co)
        if ep[E_OSS] > 0.0:
            for k in range(3):
                v = z[6 + k]
                if v > 0.0:
                    de = ep[E_OSS] * (v / ep[V_REF]) ** ep[E_OSS_EXP] - 0.5 * ep[C_S1 + k] * v * v
                    if k == 0:
                        e1 += de
                    else:
                        eo += de
    else:
        e1 += ep[E_OFF] * (v_c1 + ep[V_F]) / ep[V_REF] * max(i1, 0.0) / ep[I_REF]
        half = 0.5 * (v_c1 + v_co + ep[V_F])
        eo += ep[E_OFF] * half * (max(i2, 0.0) + max(i3, 0.0)) / (ep[V_REF] * ep[I_REF])
    return e1, eo


@nb.njit(**_JIT)
def edge_flux(z, ep):
    """Flux the turn-off edges give the inductors through a nonlinear output capacitance [J, J].

    A MOSFET turned off with its inductor current ``I`` rises to ``V`` as ``I`` charges its output
    capacitance; the inductor sees ``V - v(t)`` less than the full voltage for the co-energy
    ``V Q(V) - E(V)`` divided by ``I`` volt-seconds.  The linear state capacitance ``c`` has a
    co-energy ``c V^2 / 2``; the power law ``E(V) = e_oss (V / v_ref)^k`` has ``E / (k - 1)``
    (``Q = k E / ((k - 1) V)``).  The difference, over ``I``, is added to the inductor's flux
    (``di = dCoE / (I L)``) and its energy taken from C1 (S1, rising to ``v_C1 + v_f``) or Co (S2,
    S3, each rising to half of ``v_C1 + v_Co + v_f``), so the edge stays lossless.  The correction
    holds while the edge (``Q / I``) is short against the period; it is faded out as
    ``1 / (1 + (Q / (I 0.1 T))^2)``.  Returns the energies moved from C1 and from Co.
    """
    e1 = 0.0
    eo = 0.0
    if ep[E_OSS] <= 0.0:
        return e1, eo
    k = ep[E_OSS_EXP]
    for s in range(3):
        if s == 0:
            V = z[2] + ep[V_F]
            j = 1
        else:
            V = 0.5 * (z[2] + z[5] + ep[V_F])
            j = 2 + s
        cur = z[j]
        if V <= 0.0 or cur <= 0.0:
            continue
        E = ep[E_OSS] * (V / ep[V_REF]) ** k
        Q = k * E / ((k - 1.0) * V)
        fade = Q / (cur * 0.1 * ep[T_SW])
        dcoe = (E / (k - 1.0) - 0.5 * ep[C_S1 + s] * V * V) / (1.0 + fade * fade)
        L = ep[L_1 + s]
        di = dcoe / (cur * L)
        de = 0.5 * L * ((cur + di) * (cur + di) - cur * cur)
        z[j] = cur + di
        if s == 0:
            e1 += de
        else:
            eo += de
    return e1, eo


@nb.njit(**_JIT)
def _record(raw, raw_m, cnt, t, z, rows, m, period):
    n = cnt[0]
    raw[n, 0] = t
    for i in range(NXD):
        raw[n, 1 + i] = z[i]
    raw[n, 10] = _row(rows, m, R_VOUT, z)
    raw[n, 11] = _row(rows, m, R_VPV, z)
    raw[n, 12] = z[IU]
    raw_m[n, 0] = m
    raw_m[n, 1] = period
    cnt[0] = n + 1


@nb.njit(**_JIT)
def _segment(E, rows, K, n_el, z, m, L, pvrow, h, work, st):
    """Integrate ``L`` quanta from ``z`` (predictor-corrector on i_pv), stopping at the first event.

    Returns the quanta done (``L`` or the event's) and sets ``st[0]`` to the mode after them.
    """
    z0 = work[0]
    zp = work[1]
    tmp = work[2]
    zl = work[3]
    st[1] = 0.0
    u0 = z[IU]
    for i in range(NZ):
        z0[i] = z[i]
    z0[IDU] = 0.0
    s = L * h / (1 << K)
    if L == (1 << K):
        # a whole sub-step: one propagation, the ramp's response is the column of d i_pv/dt
        # (predictor: i_pv held; corrector: the ramp to the predicted end; the ramp's end then moves
        # to i_pv at the corrected end, as in the ideal kernel: two module solves per sub-step)
        E0 = E[m, 0]
        _mv(E0, z0, zp)
        u1 = _pv(rows, m, zp, pvrow, u0)
        du = (u1 - u0) / s
        for i in range(NS):
            tmp[i] = zp[i] + du * E0[i, IDU]
        u1 = _pv(rows, m, tmp, pvrow, u1)
        if not math.isfinite(u1):
            st[1] = -1.0
            return 0
        du = (u1 - u0) / s
        for i in range(NZ):
            zp[i] += du * E0[i, IDU]
        z0[IDU] = du
        st[2] = du
    else:
        # a piece up to an edge or the period end: the PV current's ramp continues the last sub-step's
        # slope (st[2]) and its end moves to the module's current at the end state (one solve)
        z0[IDU] = st[2]
        for i in range(NZ):
            zp[i] = z0[i]
        propagate(E, m, K, zp, L, tmp)
        u1 = _pv(rows, m, zp, pvrow, zp[IU])
        if not math.isfinite(u1):
            st[1] = -1.0
            return 0
        zp[IU] = u1
    if consistent(rows, m, n_el, zp):
        for i in range(NZ):
            z[i] = zp[i]
        z[IDU] = 0.0
        st[0] = m
        return L
    return _bisect(E, rows, K, n_el, z, z0, m, L, pvrow, zl, tmp, st)


@nb.njit(**_JIT)
def _bisect(E, rows, K, n_el, z, z0, m, L, pvrow, zl, tmp, st):
    """First quantum in ``(0, L]`` where mode ``m`` is inconsistent (bisection on the binary digits)."""
    for i in range(NZ):
        zl[i] = z0[i]
    # most events follow an edge within picoseconds: search upwards from one quantum for the first
    # inconsistent power of two, then bisect below it
    top = K
    while top > 0 and (1 << (K - top + 1)) < L:
        _mvs(E[m, top - 1], zl, tmp)
        if not consistent(rows, m, n_el, tmp):
            break
        top -= 1
    lo = 0
    for j in range(top, K + 1):
        step = 1 << (K - j)
        if lo + step < L:
            _mvs(E[m, j], zl, tmp)
            if consistent(rows, m, n_el, tmp):
                lo += step
                _mv(E[m, j], zl, tmp)
                for i in range(NZ):
                    zl[i] = tmp[i]
    _mv(E[m, K], zl, tmp)
    for i in range(NZ):
        z[i] = tmp[i]
    z[IDU] = 0.0
    m2 = select_mode(rows, m & 1, m, n_el, z)
    z[IU] = _pv(rows, m2, z, pvrow, z[IU])
    st[0] = m2
    return lo + 1


@nb.njit(**_JIT)
def run_periods(k0, n_per, t0, T, n_grid, K, n_el, duty, set_idx, Es, rowss, pvp, ep, use_energy,
                zc, mode_c, full_from, rec_raw, raw, raw_m, cnt, per, status):
    """Simulate ``n_per`` periods from period ``k0``; ``zc`` (augmented state) and ``mode_c[0]`` carry.

    Raw samples (``raw``: t, x (9), v_out, v_pv, i_pv; ``raw_m``: mode, period) at every sub-step,
    edge and event of the periods from ``full_from`` on, and at the start of the earlier ones.

    Returns the number of periods completed (fewer on error: ``status`` = code, time, index, value).
    """
    N = n_grid * (1 << K)
    h = T / n_grid
    q = h / (1 << K)
    work = np.zeros((4, NZ))
    st = np.zeros(3)
    z = np.empty(NZ)
    for i in range(NZ):
        z[i] = zc[i]
    m = mode_c[0]
    status[0] = ST_OK
    done = 0
    cap = raw.shape[0]
    for p in range(n_per):
        k = k0 + p
        t_k = t0 + k * T
        E = Es[set_idx[p]]
        rows = rowss[set_idx[p]]
        pvrow = pvp[p]
        rec = rec_raw and k >= full_from
        if rec_raw and cnt[0] + n_grid + 2 * MAX_EVENTS_PER_PERIOD + 4 > cap:
            status[0] = ST_BUFFER
            break
        for i in range(NXD):
            per[p, P_START + i] = z[i]
        per[p, P_START + 9] = _row(rows, m, R_VOUT, z)
        per[p, P_START + 10] = _row(rows, m, R_VPV, z)
        per[p, P_START + 11] = z[IU]
        for i in range(IINT, NZ):
            z[i] = 0.0
        energy = 0.0
        n_on = int(round(duty[p] * N))
        if n_on >= N:
            n_on = N - 1
        # gate-drive delays (full level): the channel turns on n_d_on quanta after the period start
        # and off n_d_off after the duty instant
        n_start = 0
        if n_on > 0:
            n_start = min(int(round(ep[T_D_ON] / q)), N - 2)
            n_on = min(n_on + int(round(ep[T_D_OFF] / q)), N - 1)
            if n_on <= n_start:
                n_on = n_start + 1
        gate = 1 if n_on > 0 and n_start == 0 else 0
        if gate == 1 and use_energy:
            e1, eo = edge_energy(rows, m, z, True, ep)
            _take(z, 2, ep[C_C1], e1)
            _take(z, 5, ep[C_CO], eo)
            energy += e1 + eo
        m = select_mode(rows, gate, m, n_el, z)
        z[IU] = _pv(rows, m, z, pvrow, z[IU])
        if not math.isfinite(z[IU]):
            status[0] = ST_PV_FAILED
            status[1] = t_k
            break
        if rec_raw:
            _record(raw, raw_m, cnt, t_k, z, rows, m, k)
        pos = 0
        n_ev = 0
        ok = True
        while pos < N:
            # whole sub-steps from the last edge or event (the fast path), cut at the gate edge and
            # at the period end
            nxt = min(pos + (1 << K), N)
            if gate == 1 and pos < n_on < nxt:
                nxt = n_on
            if gate == 0 and pos < n_start < nxt:
                nxt = n_start
            d = _segment(E, rows, K, n_el, z, m, nxt - pos, pvrow, h, work, st)
            if st[1] < 0.0 or not math.isfinite(z[IU]):
                status[0] = ST_PV_FAILED
                status[1] = t_k + pos * q
                ok = False
                break
            m = int(st[0])
            if d < nxt - pos:
                n_ev += 1
            pos += d
            for i in range(NXD):
                if not (abs(z[i]) < X_LIMIT):
                    status[0] = ST_DIVERGED
                    status[1] = t_k + pos * q
                    status[2] = i
                    status[3] = z[i]
                    ok = False
            if not ok:
                break
            if n_ev > MAX_EVENTS_PER_PERIOD:
                status[0] = ST_ZENO
                status[1] = t_k + pos * q
                ok = False
                break
            if gate == 0 and n_start > 0 and pos == n_start:
                gate = 1
                if use_energy:
                    e1, eo = edge_energy(rows, m, z, True, ep)
                    _take(z, 2, ep[C_C1], e1)
                    _take(z, 5, ep[C_CO], eo)
                    energy += e1 + eo
                m = select_mode(rows, 1, m, n_el, z)
                z[IU] = _pv(rows, m, z, pvrow, z[IU])
            elif gate == 1 and pos == n_on:
                gate = 0
                if use_energy:
                    e1, eo = edge_energy(rows, m, z, False, ep)
                    _take(z, 2, ep[C_C1], e1)
                    _take(z, 5, ep[C_CO], eo)
                    energy += e1 + eo
                    e1, eo = edge_flux(z, ep)
                    _take(z, 2, ep[C_C1], e1)
                    _take(z, 5, ep[C_CO], eo)
                m = select_mode(rows, 0, m, n_el, z)
                z[IU] = _pv(rows, m, z, pvrow, z[IU])
            if rec and pos < N:
                _record(raw, raw_m, cnt, t_k + pos * q, z, rows, m, k)
        if not ok:
            break
        for i in range(NXD):
            per[p, P_AVG + i] = z[IINT + i] / T
        per[p, P_AVG + 9] = z[I_IVOUT] / T
        per[p, P_AVG + 10] = z[I_IVPV] / T
        per[p, P_AVG + 11] = z[I_IU] / T
        per[p, P_ENERGY] = energy
        done = p + 1
    for i in range(NZ):
        zc[i] = z[i]
    mode_c[0] = m
    return done
