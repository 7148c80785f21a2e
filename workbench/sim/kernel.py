"""Compiled inner loop of the switched simulator (numba, nopython, cached).

Nothing here knows the circuit: every mode arrives as numbers, the affine matrices that
:mod:`workbench.sim.switched` extracts from the CasADi mode functions of :mod:`workbench.model.topology`.
One *mode record* (a row of ``sets[s, m, :]``) holds, flat and row-major:

========== ====  ==============================================================================
offset     size  content
========== ====  ==============================================================================
O_A        36    ``A``: ``d xdot / d x``
O_B        6     ``b``: ``d xdot / d i_pv``
O_C        6     ``c``: ``xdot(x=0, i_pv=0)``
O_CY       36    output rows ``d y / d x`` for ``y = (v_pv, v_out, i_d1, i_do, drive_d1, drive_do)``
O_DY       6     ``d y / d i_pv``
O_EY       6     ``y(x=0, i_pv=0)``
O_PHI      36    ``exp(A h)`` for the grid step ``h = T / n_grid``
O_JPHI     36    ``int_0^h exp(A s) ds``
O_GC..O_JR 6x6   responses over ``h`` from ``x = 0`` to the input ``c`` (GC), to a constant unit PV
                 current (GB) and to a unit PV-current ramp ``s / h`` (GR), and their integrals
O_NORM     1     infinity norm of ``A``
========== ====  ==============================================================================

Between switching instants and diode events the state obeys ``x' = A x + b i_pv(t) + c``.  Over a
sub-step the PV current is taken linear in time between its end values (predictor-corrector on
the single-diode equation); for that input the solution is exact and evaluated by a Taylor series
on vectors (order chosen from ``||A|| s`` for a truncation error below 1e-16 relative, interval
subdivided when ``||A|| s > 0.5``), which also covers the defective matrices of the blocked modes.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

N_X = 6
N_Y = 6
N_MODES = 5
# mode indices (order of topology.MODES)
M_ON, M_OFF, M_OFF_D1B, M_OFF_DOB, M_OFF_BB = 0, 1, 2, 3, 4
# output rows
Y_VPV, Y_VOUT, Y_ID1, Y_IDO, Y_DRV_D1, Y_DRV_DO = 0, 1, 2, 3, 4, 5
# state indices of the inductor currents (checked against topology at import of switched.py)
X_IL1, X_IL2, X_IL3 = 1, 3, 4

O_A, O_B, O_C, O_CY, O_DY, O_EY = 0, 36, 42, 48, 84, 90
N_AFFINE = 96
O_PHI, O_JPHI = 96, 132
O_GC, O_GB, O_GR, O_JC, O_JB, O_JR = 168, 174, 180, 186, 192, 198
O_NORM = 204
MODE_SIZE = 205

# raw record columns (float buffer)
R_T, R_X, R_VOUT, R_VPV, R_IPV = 0, 1, 7, 8, 9
N_RAW = 10
# per-period record columns: average of x (6), v_out, v_pv, i_pv; then x, v_out, v_pv, i_pv at
# the period start (left limit, before the gate edge)
N_AVG = 9
N_PER = 18
# carry vector: x (6), i_pv, mode, v_out, v_pv (left limit at the end of the last period)
C_U, C_MODE, C_VOUT, C_VPV = 6, 7, 8, 9
N_CARRY = 10
# status codes
ST_OK, ST_BUFFER, ST_DIVERGED, ST_PV_FAILED, ST_ZENO = 0, 1, 2, 3, 4
N_STATUS = 4  # code, time, index, value

X_LIMIT = 1e7  # |state| beyond this is divergence [V, A]
TAYLOR_TOL = 1e-16
THETA_MAX = 0.5
MAX_EVENTS_PER_PERIOD = 200
N_CORRECT = 1  # corrector passes (PV solves after the predictor's) per sub-step

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
#: The per-sub-step functions: no reference counting (numba's ``_nrt=False``).  They never allocate
#: (numba refuses to compile an allocation without the runtime) and only borrow the arrays and views
#: their callers hold; with the runtime, the atomic reference counts of those views and arguments
#: cost 27 % of a switching period (5.8 against 4.2 us per period at 10 sub-steps; the results are
#: the same bit for bit).
_JIT_BORROW = dict(_JIT, _nrt=False)

# scratch rows (:func:`new_scratch`): the work vectors of :func:`_advance` and :func:`taylor` (0-16),
# the state, its projection, the period's accumulators (9) and the PV current and event count
SCR_WORK, SCR_X, SCR_XT, SCR_ACC, SCR_MISC = 0, 17, 18, 19, 20
N_SCRATCH, SCRATCH_WIDTH = 21, 10


@nb.njit(**_JIT_BORROW)
def _matvec(md, off, x, out):
    for i in range(N_X):
        acc = 0.0
        base = off + N_X * i
        for j in range(N_X):
            acc += md[base + j] * x[j]
        out[i] = acc


@nb.njit(**_JIT_BORROW)
def _dot(md, off, x):
    acc = 0.0
    for j in range(N_X):
        acc += md[off + j] * x[j]
    return acc


@nb.njit(**_JIT_BORROW)
def _y(md, row, x, u):
    """Output row ``row`` at state ``x`` and PV current ``u``."""
    return _dot(md, O_CY + N_X * row, x) + md[O_DY + row] * u + md[O_EY + row]


@nb.njit(**_JIT_BORROW)
def _taylor_order(theta, tol):
    term = 1.0
    k = 0
    while True:
        k += 1
        term *= theta / k
        if term * theta / (k + 1) < tol or k >= 40:
            return k


@nb.njit(**_JIT_BORROW)
def _taylor_piece(md, x0, r0, r1, s, xo, io, w, aw, order):
    """Exact solution of ``x' = A x + r0 + r1 tau`` over ``[0, s]`` from ``x0`` and its integral."""
    for i in range(N_X):
        w[i] = x0[i]
        xo[i] = x0[i]
        io[i] = x0[i] * s
    for k in range(1, order + 1):
        _matvec(md, O_A, w, aw)
        f = s / k
        if k == 1:
            for i in range(N_X):
                w[i] = f * (aw[i] + r0[i])
        elif k == 2:
            for i in range(N_X):
                w[i] = f * (aw[i] + r1[i] * s)
        else:
            for i in range(N_X):
                w[i] = f * aw[i]
        g = s / (k + 1)
        for i in range(N_X):
            xo[i] += w[i]
            io[i] += w[i] * g


@nb.njit(**_JIT_BORROW)
def taylor(md, x0, r0, r1, s, xo, io, work, tol):
    """``x(s)`` and ``int_0^s x`` for ``x' = A x + r0 + r1 tau``, ``x(0) = x0`` (subdivided if needed)."""
    theta = s * md[O_NORM]
    n_sub = 1
    if theta > THETA_MAX:
        n_sub = int(math.ceil(theta / THETA_MAX))
    if n_sub == 1:
        order = _taylor_order(theta, tol)
        _taylor_piece(md, x0, r0, r1, s, xo, io, work[0], work[1], order)
        return
    hs = s / n_sub
    order = _taylor_order(hs * md[O_NORM], tol)
    xc = work[2]
    rr = work[3]
    xe = work[4]
    ie = work[5]
    for i in range(N_X):
        xc[i] = x0[i]
        io[i] = 0.0
    for p in range(n_sub):
        tau0 = p * hs
        for i in range(N_X):
            rr[i] = r0[i] + r1[i] * tau0
        _taylor_piece(md, xc, rr, r1, hs, xe, ie, work[0], work[1], order)
        for i in range(N_X):
            xc[i] = xe[i]
            io[i] += ie[i]
    for i in range(N_X):
        xo[i] = xc[i]


@nb.njit(**_JIT_BORROW)
def _matvec2(md, off, x1, out1, x2, out2):
    """:func:`_matvec` of two vectors in one pass over the matrix (each sum in the same order)."""
    for i in range(N_X):
        acc1 = 0.0
        acc2 = 0.0
        base = off + N_X * i
        for j in range(N_X):
            a = md[base + j]
            acc1 += a * x1[j]
            acc2 += a * x2[j]
        out1[i] = acc1
        out2[i] = acc2


@nb.njit(**_JIT_BORROW)
def _taylor_piece2(md, xa, ra0, ra1, xb, rb0, rb1, s, xoa, ioa, xob, iob, wa, awa, wb, awb, order):
    """Two :func:`_taylor_piece` series of the same matrix, step and order side by side."""
    for i in range(N_X):
        wa[i] = xa[i]
        xoa[i] = xa[i]
        ioa[i] = xa[i] * s
        wb[i] = xb[i]
        xob[i] = xb[i]
        iob[i] = xb[i] * s
    for k in range(1, order + 1):
        _matvec2(md, O_A, wa, awa, wb, awb)
        f = s / k
        if k == 1:
            for i in range(N_X):
                wa[i] = f * (awa[i] + ra0[i])
                wb[i] = f * (awb[i] + rb0[i])
        elif k == 2:
            for i in range(N_X):
                wa[i] = f * (awa[i] + ra1[i] * s)
                wb[i] = f * (awb[i] + rb1[i] * s)
        else:
            for i in range(N_X):
                wa[i] = f * awa[i]
                wb[i] = f * awb[i]
        g = s / (k + 1)
        for i in range(N_X):
            xoa[i] += wa[i]
            ioa[i] += wa[i] * g
            xob[i] += wb[i]
            iob[i] += wb[i] * g


@nb.njit(**_JIT_BORROW)
def taylor_pair(md, xa, ra0, ra1, xb, rb0, rb1, s, xoa, ioa, xob, iob, work, tol):
    """Two :func:`taylor` solutions over the same ``[0, s]`` in mode ``md`` (the same numbers as two
    calls; one pass over ``A`` per term for both when the interval needs no subdivision)."""
    theta = s * md[O_NORM]
    if theta > THETA_MAX:
        taylor(md, xa, ra0, ra1, s, xoa, ioa, work, tol)
        taylor(md, xb, rb0, rb1, s, xob, iob, work, tol)
        return
    order = _taylor_order(theta, tol)
    _taylor_piece2(md, xa, ra0, ra1, xb, rb0, rb1, s, xoa, ioa, xob, iob, work[0], work[1], work[2], work[3],
                   order)


@nb.njit(**_JIT)
def prepare_sets(affine, h):
    """Mode records (n_sets, 5, MODE_SIZE) from affine data (n_sets, 5, N_AFFINE) for grid step ``h``."""
    n = affine.shape[0]
    sets = np.zeros((n, N_MODES, MODE_SIZE))
    work = np.zeros((6, N_X))
    vec = np.zeros((3, N_X))  # x0, r0, r1
    xo = np.zeros(N_X)
    io = np.zeros(N_X)
    for s in range(n):
        for m in range(N_MODES):
            md = sets[s, m]
            for i in range(N_AFFINE):
                md[i] = affine[s, m, i]
            nrm = 0.0
            for i in range(N_X):
                row = 0.0
                for j in range(N_X):
                    row += abs(md[O_A + N_X * i + j])
                nrm = max(nrm, row)
            md[O_NORM] = nrm
            # columns 0-5: unit initial states -> PHI, JPHI; 6: c; 7: b; 8: ramp b s/h
            for col in range(N_X + 3):
                for i in range(N_X):
                    vec[0, i] = 0.0
                    vec[1, i] = 0.0
                    vec[2, i] = 0.0
                if col < N_X:
                    vec[0, col] = 1.0
                elif col == N_X:
                    for i in range(N_X):
                        vec[1, i] = md[O_C + i]
                elif col == N_X + 1:
                    for i in range(N_X):
                        vec[1, i] = md[O_B + i]
                else:
                    for i in range(N_X):
                        vec[2, i] = md[O_B + i] / h
                taylor(md, vec[0], vec[1], vec[2], h, xo, io, work, 1e-18)
                for i in range(N_X):
                    if col < N_X:
                        md[O_PHI + N_X * i + col] = xo[i]
                        md[O_JPHI + N_X * i + col] = io[i]
                    elif col == N_X:
                        md[O_GC + i] = xo[i]
                        md[O_JC + i] = io[i]
                    elif col == N_X + 1:
                        md[O_GB + i] = xo[i]
                        md[O_JB + i] = io[i]
                    else:
                        md[O_GR + i] = xo[i]
                        md[O_JR + i] = io[i]
    return sets


@nb.njit(**_JIT_BORROW)
def pv_solve(v, r_s, i_l, i_o, g_sh, a, guess):
    """PV current [A] at the voltage ``v`` behind the series resistance ``r_s`` (Newton).

    Root of the single-diode residual ``i_l - i_o expm1((v + i r_s)/a) - (v + i r_s) g_sh - i``;
    the residual is concave and decreasing in ``i``, so Newton converges monotonically after its
    first step.  Returns NaN if it does not converge.
    """
    i = guess
    if not math.isfinite(i):
        i = i_l
    for _ in range(100):
        arg = (v + i * r_s) / a
        if arg > 700.0:
            arg = 700.0
        ex = math.exp(arg)
        f = i_l - i_o * (ex - 1.0) - (v + i * r_s) * g_sh - i
        df = -i_o * ex * r_s / a - r_s * g_sh - 1.0
        di = -f / df
        i += di
        # quadratic convergence: the error after a step of 1e-9 is far below 1e-14
        if abs(di) <= 1e-9 * (1.0 + abs(i)):
            return i
    return math.nan


@nb.njit(**_JIT_BORROW)
def pv_at(md, x, pvrow, guess):
    """PV current at state ``x`` in the mode ``md`` (Cin ESR folded into the series resistance)."""
    v = _dot(md, O_CY + N_X * Y_VPV, x) + md[O_EY + Y_VPV]
    return pv_solve(v, pvrow[2] + md[O_DY + Y_VPV], pvrow[0], pvrow[1], pvrow[3], pvrow[4], guess)


@nb.njit(**_JIT_BORROW)
def mode_of(d1, do):
    if d1 and do:
        return M_OFF
    if do:
        return M_OFF_D1B
    if d1:
        return M_OFF_DOB
    return M_OFF_BB


@nb.njit(**_JIT_BORROW)
def select_off_mode(sd, x, u):
    """OFF sub-mode for state ``x``: a diode conducts if its current is > 0 or, at zero current,
    if its drive is positive.  Non-positive currents of blocked diodes are set to 0."""
    d1 = _y(sd[M_OFF], Y_ID1, x, u) > 0.0
    do = _y(sd[M_OFF], Y_IDO, x, u) > 0.0
    if not d1:
        x[X_IL1] = 0.0
    if not do:
        x[X_IL2] = 0.0
        x[X_IL3] = 0.0
    for _ in range(2):
        m = mode_of(d1, do)
        if not d1 and _y(sd[m], Y_DRV_D1, x, u) > 0.0:
            d1 = True
            continue
        if not do and _y(sd[m], Y_DRV_DO, x, u) > 0.0:
            do = True
            continue
        break
    return mode_of(d1, do)


@nb.njit(**_JIT_BORROW)
def _record(raw_f, raw_i, cnt, t, x, md, u, mode, period):
    n = cnt[0]
    raw_f[n, R_T] = t
    for i in range(N_X):
        raw_f[n, R_X + i] = x[i]
    raw_f[n, R_VOUT] = _y(md, Y_VOUT, x, u)
    raw_f[n, R_VPV] = _y(md, Y_VPV, x, u)
    raw_f[n, R_IPV] = u
    raw_i[n, 0] = mode
    raw_i[n, 1] = period
    cnt[0] = n + 1


@nb.njit(**_JIT_BORROW)
def _accumulate(md, ix, iu, s, acc):
    for i in range(N_X):
        acc[i] += ix[i]
    acc[6] += _dot(md, O_CY + N_X * Y_VOUT, ix) + md[O_DY + Y_VOUT] * iu + md[O_EY + Y_VOUT] * s
    acc[7] += _dot(md, O_CY + N_X * Y_VPV, ix) + md[O_DY + Y_VPV] * iu + md[O_EY + Y_VPV] * s
    acc[8] += iu


@nb.njit(**_JIT_BORROW)
def _guard_value(md, row, x0, r0, r1, tau, u0, du_ds, work, xs, xi, der):
    """Guard row at ``tau`` along the exact solution, and its time derivative."""
    taylor(md, x0, r0, r1, tau, xs, xi, work, TAYLOR_TOL)
    u = u0 + du_ds * tau
    g = _y(md, row, xs, u)
    _matvec(md, O_A, xs, der)
    gd = 0.0
    for i in range(N_X):
        gd += md[O_CY + N_X * row + i] * (der[i] + md[O_B + i] * u + md[O_C + i])
    gd += md[O_DY + row] * du_ds
    return g, gd


@nb.njit(**_JIT_BORROW)
def _find_root(md, row, direction, x0, r0, r1, s, u0, du_ds, g0, g1, work, xs, xi, der):
    """Time in ``[0, s]`` where guard ``row`` crosses 0 (safeguarded Newton on the exact solution).

    ``direction`` is +1 for a turn-on (guard rising through 0), -1 for a turn-off.
    """
    lo, hi = 0.0, s
    if direction * g0 > 0.0:  # already on the far side at the start
        return 0.0
    if g0 == 0.0:
        # a diode that has just turned on (zero current): find a point on the near side first
        lo = 0.5 * s
        found = False
        for _ in range(60):
            g0, _gd = _guard_value(md, row, x0, r0, r1, lo, u0, du_ds, work, xs, xi, der)
            if direction * g0 < 0.0:
                found = True
                break
            lo *= 0.5
        if not found:
            return 0.0
    glo = g0
    tau = lo + (hi - lo) * g0 / (g0 - g1)
    if not (lo < tau < hi):
        tau = 0.5 * (lo + hi)
    for _ in range(100):
        g, gd = _guard_value(md, row, x0, r0, r1, tau, u0, du_ds, work, xs, xi, der)
        if g == 0.0:
            return tau
        if (g > 0.0) == (glo > 0.0):
            lo = tau
            glo = g
        else:
            hi = tau
        tn = tau - g / gd if gd != 0.0 else 0.5 * (lo + hi)
        if not (lo < tn < hi):
            tn = 0.5 * (lo + hi)
        if abs(tn - tau) <= 1e-15 * s or hi - lo <= 1e-15 * s:
            return tn
        tau = tn
    return tau


@nb.njit(**_JIT_BORROW)
def _advance(sd, mode, x, uv, a, b, use_cache, pvrow, acc, rec, raw_f, raw_i, cnt, t_k, period,
             work, status, n_ev):
    """Integrate from offset ``a`` to ``b`` of the period in ``mode`` with diode events.

    Updates ``x`` and ``uv[0]`` (PV current) in place; returns the mode at ``b`` (or -1 on error).
    """
    xp = work[6]
    ip = work[7]
    gr = work[8]
    jr = work[9]
    x1 = work[10]
    r0 = work[11]
    r1 = work[12]
    xs = work[13]
    xi = work[14]
    der = work[15]
    zero = work[16]
    for i in range(N_X):
        zero[i] = 0.0
    pos = a
    first = True
    while b - pos > 0.0:
        s = b - pos
        md = sd[mode]
        u0 = uv[0]
        cached = use_cache and first
        first = False
        if cached:
            _matvec(md, O_PHI, x, xp)
            _matvec(md, O_JPHI, x, ip)
            for i in range(N_X):
                xp[i] += md[O_GC + i] + u0 * md[O_GB + i]
                ip[i] += md[O_JC + i] + u0 * md[O_JB + i]
                gr[i] = md[O_GR + i]
                jr[i] = md[O_JR + i]
        else:
            for i in range(N_X):
                r0[i] = md[O_B + i] * u0 + md[O_C + i]
                r1[i] = md[O_B + i] / s
            # from x under the constant input, and from 0 under the unit PV-current ramp
            taylor_pair(md, x, r0, zero, zero, zero, r1, s, xp, ip, gr, jr, work, TAYLOR_TOL)
        # predictor-corrector on the PV current (linear in time over the sub-step): predict with
        # i_pv(start), correct with the ramp to i_pv(predicted end) N_CORRECT times, then move
        # the ramp's end to i_pv at the corrected end state (no further solve)
        u1 = pv_at(md, xp, pvrow, u0)
        for _ in range(N_CORRECT):
            for i in range(N_X):
                x1[i] = xp[i] + (u1 - u0) * gr[i]
            u1 = pv_at(md, x1, pvrow, u1)
        for i in range(N_X):
            x1[i] = xp[i] + (u1 - u0) * gr[i]
        if not math.isfinite(u1):
            status[0] = ST_PV_FAILED
            status[1] = t_k + pos
            return -1
        # diode events (OFF sub-modes only)
        ev_tau = s + 1.0
        ev_row = -1
        ev_dir = 0
        if mode != M_ON:
            du_ds = (u1 - u0) / s
            for i in range(N_X):
                r0[i] = md[O_B + i] * u0 + md[O_C + i]
                r1[i] = md[O_B + i] * du_ds
            d1_on = mode == M_OFF or mode == M_OFF_DOB
            do_on = mode == M_OFF or mode == M_OFF_D1B
            for q in range(2):
                if q == 0:
                    row = Y_ID1 if d1_on else Y_DRV_D1
                    direction = -1 if d1_on else 1
                else:
                    row = Y_IDO if do_on else Y_DRV_DO
                    direction = -1 if do_on else 1
                g1 = _y(md, row, x1, u1)
                if direction * g1 > 0.0:
                    g0 = _y(md, row, x, u0)
                    tau = _find_root(md, row, direction, x, r0, r1, s, u0, du_ds, g0, g1,
                                     work, xs, xi, der)
                    if tau < ev_tau:
                        ev_tau = tau
                        ev_row = row
                        ev_dir = direction
        if ev_row < 0:
            for i in range(N_X):
                ip[i] += (u1 - u0) * jr[i]
                x[i] = x1[i]
            _accumulate(md, ip, 0.5 * (u0 + u1) * s, s, acc)
            uv[0] = u1
            pos = b
        else:
            taylor(md, x, r0, r1, ev_tau, xs, xi, work, TAYLOR_TOL)
            u_ev = u0 + (u1 - u0) * ev_tau / s
            _accumulate(md, xi, 0.5 * (u0 + u_ev) * ev_tau, ev_tau, acc)
            for i in range(N_X):
                x[i] = xs[i]
            if ev_row == Y_ID1:
                x[X_IL1] = 0.0
            elif ev_row == Y_IDO:
                x[X_IL2] = 0.0
                x[X_IL3] = 0.0
            d1_on = mode == M_OFF or mode == M_OFF_DOB
            do_on = mode == M_OFF or mode == M_OFF_D1B
            if ev_row == Y_ID1 or ev_row == Y_DRV_D1:
                d1_on = ev_dir > 0
            else:
                do_on = ev_dir > 0
            mode = mode_of(d1_on, do_on)
            uv[0] = pv_at(sd[mode], x, pvrow, u_ev)
            pos = pos + ev_tau
            if pos > b:
                pos = b
            n_ev[0] += 1
            if n_ev[0] > MAX_EVENTS_PER_PERIOD:
                status[0] = ST_ZENO
                status[1] = t_k + pos
                return -1
            if rec:
                _record(raw_f, raw_i, cnt, t_k + pos, x, sd[mode], uv[0], mode, period)
    return mode


@nb.njit(**_JIT_BORROW)
def _switch_off(proj, x, xt):
    """Gate edge ON -> OFF: L2 and L3 come in series (off_entry_projection)."""
    _matvec(proj, 0, x, xt)
    for i in range(N_X):
        x[i] = xt[i]


@nb.njit(**_JIT_BORROW)
def _diverged(x, t, status):
    for i in range(N_X):
        if not (abs(x[i]) < X_LIMIT):  # also catches NaN
            status[0] = ST_DIVERGED
            status[1] = t
            status[2] = i
            status[3] = x[i]
            return True
    return False


@nb.njit(**_JIT)
def new_scratch():
    """Work space of :func:`run_periods_in` (rows ``SCR_*``), allocated once per run by its callers."""
    return np.zeros((N_SCRATCH, SCRATCH_WIDTH))


@nb.njit(**_JIT)
def run_periods(k0, n_per, t0, T, n_grid, duty, set_idx, sets, proj, pvp, carry, full_from,
                rec_raw, raw_f, raw_i, cnt, per, status):
    """Simulate ``n_per`` switching periods starting with period index ``k0``.

    Parameters
    ----------
    k0 : int            index of the first period (its start time is ``t0 + k0 T``)
    n_per : int         number of periods
    t0, T : float       time origin and switching period [s]
    n_grid : int        sub-steps (and raw samples) per period
    duty : (n_per,)     duty of each period
    set_idx : (n_per,)  mode-record set (load resistance) of each period
    sets : (n_sets, 5, MODE_SIZE) mode records
    proj : (36,)        ON -> OFF projection matrix (off_entry_projection), row-major
    pvp : (n_per, 5)    PV parameters (i_l, i_o, r_s, 1/r_sh, n_ns_vth) of each period
    carry : (N_CARRY,)  in/out: state, PV current, mode, v_out, v_pv at the chunk boundary
    full_from : int     periods with index >= full_from record every sub-step; earlier ones only
                        their start
    rec_raw : bool      record raw samples at all
    raw_f, raw_i : raw buffers (cap, N_RAW) and (cap, 2) (mode, period); cnt[0] is the fill level
    per : (n_per, N_PER) per-period output: averages and the start sample
    status : (N_STATUS,) out: code, time, index, value

    Returns
    -------
    int : number of periods completed (less than ``n_per`` on error or full raw buffer)
    """
    return run_periods_in(k0, n_per, t0, T, n_grid, duty, set_idx, sets, proj, pvp, carry, full_from, rec_raw,
                          raw_f, raw_i, cnt, per, status, new_scratch())


@nb.njit(**_JIT_BORROW)
def run_periods_in(k0, n_per, t0, T, n_grid, duty, set_idx, sets, proj, pvp, carry, full_from,
                   rec_raw, raw_f, raw_i, cnt, per, status, scratch):
    """:func:`run_periods` in the work space ``scratch`` (:func:`new_scratch`): no allocation, no
    reference counting (the closed-loop drivers call it once per control period)."""
    work = scratch[SCR_WORK:SCR_X]
    x = scratch[SCR_X]
    xt = scratch[SCR_XT]
    acc = scratch[SCR_ACC]
    uv = scratch[SCR_MISC, 0:1]
    n_ev = scratch[SCR_MISC, 1:2]
    for i in range(N_X):
        x[i] = carry[i]
    uv[0] = carry[C_U]
    mode = int(carry[C_MODE])
    h = T / n_grid
    cap = raw_f.shape[0]
    status[0] = ST_OK
    done = 0
    for p in range(n_per):
        k = k0 + p
        full = rec_raw and k >= full_from
        if rec_raw:
            need = (n_grid + 2 + MAX_EVENTS_PER_PERIOD) if full else 1
            if cnt[0] + need + 1 > cap:
                status[0] = ST_BUFFER
                break
        t_k = t0 + k * T
        sd = sets[set_idx[p]]
        pvrow = pvp[p]
        # start sample: the left limit at the gate edge (the carry), as the controller sees it
        for i in range(N_X):
            per[p, N_AVG + i] = x[i]
        per[p, N_AVG + 6] = carry[C_VOUT]
        per[p, N_AVG + 7] = carry[C_VPV]
        per[p, N_AVG + 8] = carry[C_U]
        tol = 1e-12 * T
        t_on = duty[p] * T
        if t_on > tol:
            mode = M_ON
        else:
            t_on = 0.0
            if mode == M_ON:
                _switch_off(proj, x, xt)
            mode = select_off_mode(sd, x, uv[0])
        # PV current for this period's irradiance in the mode after the edge
        uv[0] = pv_at(sd[mode], x, pvrow, uv[0])
        if not math.isfinite(uv[0]):
            status[0] = ST_PV_FAILED
            status[1] = t_k
            break
        if rec_raw:
            _record(raw_f, raw_i, cnt, t_k, x, sd[mode], uv[0], mode, k)
        for i in range(N_AVG):
            acc[i] = 0.0
        n_ev[0] = 0
        ok = True
        pos = 0.0
        j = 0
        while j < n_grid:
            a = j * h
            b = T if j == n_grid - 1 else (j + 1) * h
            end = b
            sw = mode == M_ON and t_on <= b + tol  # the gate turns off within (pos, b]
            if sw and t_on < b - tol:
                end = t_on
            if end > pos:
                mode = _advance(sd, mode, x, uv, pos, end, pos == a and end == b, pvrow, acc, full,
                                raw_f, raw_i, cnt, t_k, k, work, status, n_ev)
                if mode < 0 or _diverged(x, t_k + end, status):
                    ok = False
                    break
            pos = end
            if sw:
                _switch_off(proj, x, xt)
                mode = select_off_mode(sd, x, uv[0])
                uv[0] = pv_at(sd[mode], x, pvrow, uv[0])
                if full and end < b:
                    _record(raw_f, raw_i, cnt, t_k + pos, x, sd[mode], uv[0], mode, k)
            if end == b:
                j += 1
                if full and j < n_grid:
                    _record(raw_f, raw_i, cnt, t_k + b, x, sd[mode], uv[0], mode, k)
        if not ok:
            break
        for i in range(N_AVG):
            per[p, i] = acc[i] / T
        for i in range(N_X):
            carry[i] = x[i]
        carry[C_U] = uv[0]
        carry[C_MODE] = mode
        carry[C_VOUT] = _y(sd[mode], Y_VOUT, x, uv[0])
        carry[C_VPV] = _y(sd[mode], Y_VPV, x, uv[0])
        done = p + 1
    return done


@nb.njit(**_JIT)
def initial_carry(sd, x0, pvrow, carry):
    """Carry for a start from ``x0``: the OFF sub-mode the state is in before the first edge."""
    x = x0.copy()
    u = pv_solve(_dot(sd[M_OFF], O_CY + N_X * Y_VPV, x) + sd[M_OFF, O_EY + Y_VPV],
                 pvrow[2] + sd[M_OFF, O_DY + Y_VPV], pvrow[0], pvrow[1], pvrow[3], pvrow[4], pvrow[0])
    mode = select_off_mode(sd, x, u)
    u = pv_at(sd[mode], x, pvrow, u)
    for i in range(N_X):
        carry[i] = x[i]
    carry[C_U] = u
    carry[C_MODE] = mode
    carry[C_VOUT] = _y(sd[mode], Y_VOUT, x, u)
    carry[C_VPV] = _y(sd[mode], Y_VPV, x, u)
