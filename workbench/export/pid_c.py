"""C mirror of :class:`workbench.controllers.pid.DiscretePID` (registry entries ``pid`` and ``baseline-pid``).

:func:`pid_source` writes the step of ``DiscretePID`` statement by statement in C: the reference
slew limits and the reference governor (``lead_V``), the set-point weight, the filtered
derivative, the clamping or back-calculation anti-windup, the PV-voltage guard (override loop
with its headroom tracking, the floor fixed or following ``V_mp(G, T)``), the duty limits, the
discharge mode of a large downward step (``discharge_V``: conversion-ratio feedforward), the
bumpless reset.  Parameters come from the controller object (built by the registry's factory from
the committed design); every constant the Python code forms from them (``ki dt``, ``tf + dt``,
``dt / Tt``) is computed here in Python, once, so the C uses the identical double.  When the
law (:mod:`workbench.controllers.pid_law`) changes, this is the one place to change.

In float precision the integrator is kept as a compensated sum (Knuth's TwoSum: the state ``i`` and
the rounding error ``i_lo`` of its last update, added to the next increment).  A float integrator of
about 0.5 has a resolution of 6e-8, while the PI's increment ``ki dt e`` is 1.8e-6 per volt of
error: plain float summation loses a sizeable part of every small increment (a dead band of
0.02 V of error) and the closed loop's duty then wanders by some 1e-5 from the double one.  With
the compensation the sum is exact to about 1e-15.  The guard's integrator and the rate-limited reference are kept the same way
(a ramp of 0.1 V per period on 250 V loses up to 8e-6 V per period in float).  The double build
sums as the Python does.
"""

from __future__ import annotations

import math

from ..core.errors import ParameterError
from .ctext import check_known, literal, mpp_table, prelude

__all__ = ["pid_source"]


def pid_source(ctrl, p: str, precision: str) -> tuple[str, dict, str]:
    """C source of a :class:`~workbench.controllers.pid.DiscretePID` with prefix ``p``.

    Returns
    -------
    source : str
        The ``.c`` file.
    limits : dict
        Constants the header lists (name -> (value, unit, meaning)).
    state : str
        The members of the state struct (C declarations).
    """
    from ..controllers.pid import DiscretePID

    if not isinstance(ctrl, DiscretePID):
        raise ParameterError(f"pid_source needs a DiscretePID, got {type(ctrl).__name__}")
    g, gd, dt = ctrl.gains, ctrl.guard, ctrl.dt
    check_known("PIDGains", g, {"anti_windup", "b", "discharge_V", "kd", "ki", "kp", "lead_V", "periods_per_sample",
                                "slew_V_per_s", "slew_up_V_per_s", "tf_s", "tt_s"})
    if gd is not None:
        check_known("PVGuard", gd, {"band_V", "headroom", "ki", "kp", "tt_s", "v_pv_fraction", "v_pv_min_V"})
    lit = lambda x: literal(x, precision)  # noqa: E731
    tracking = g.anti_windup == "back-calculation" and math.isfinite(ctrl._tt)
    slew = g.slew_V_per_s is not None or g.slew_up_V_per_s is not None
    down = math.inf if g.slew_V_per_s is None else g.slew_V_per_s * dt
    up = down if g.slew_up_V_per_s is None else g.slew_up_V_per_s * dt
    follow = gd is not None and gd.v_pv_fraction is not None
    discharge = getattr(g, "discharge_V", None)
    defs = [f"#define N_PER {g.periods_per_sample}", f"#define DT {lit(dt)}", f"#define T_TOL {lit(1e-3 * dt)}",
            f"#define D_MIN {lit(ctrl.d_min)}", f"#define D_MAX {lit(ctrl.d_max)}", f"#define KP {lit(g.kp)}",
            f"#define B {lit(g.b)}", f"#define KI_DT {lit(g.ki * dt)}", f"#define KD {lit(g.kd)}",
            f"#define TF {lit(g.tf_s)}", f"#define TF_DT {lit(g.tf_s + dt)}",
            f"#define HAS_SLEW {int(slew)}", f"#define HAS_DOWN {int(math.isfinite(down))}",
            f"#define HAS_UP {int(math.isfinite(up))}", f"#define HAS_LEAD {int(g.lead_V is not None)}",
            f"#define CLAMPING {int(g.anti_windup == 'clamping')}", f"#define TRACKING {int(tracking)}",
            f"#define HAS_GUARD {int(gd is not None)}", f"#define FOLLOW_VMP {int(follow)}",
            f"#define HAS_DISCHARGE {int(discharge is not None)}"]
    if discharge is not None:
        defs += [f"#define DISCHARGE {lit(discharge)}", f"#define LEAD_OR_0 {lit(0.0 if g.lead_V is None else g.lead_V)}",
                 f"#define STALL_N {ctrl._stall_n}u"]
    if math.isfinite(down):
        defs.append(f"#define NEG_DOWN {lit(-down)}")
    if math.isfinite(up):
        defs.append(f"#define UP {lit(up)}")
    if g.lead_V is not None:
        defs.append(f"#define LEAD {lit(g.lead_V)}")
    if tracking:
        defs.append(f"#define DT_TT {lit(dt / ctrl._tt)}")
    if gd is not None:
        defs += [f"#define G_KP {lit(gd.kp)}", f"#define G_KI_DT {lit(gd.ki * dt)}",
                 f"#define G_HEADROOM {lit(gd.headroom)}", f"#define G_BAND {lit(gd.band_V)}",
                 f"#define G_DT_TT {lit(dt / ctrl._tt_g)}", f"#define G_VMIN {lit(gd.v_pv_min_V)}"]
        if follow:
            defs.append(f"#define G_FRACTION {lit(gd.v_pv_fraction)}")
    z, one = lit(0.0), lit(1.0)
    body = f"""
{chr(10).join(defs)}

#if HAS_GUARD
static wb_real headroom(wb_real eg)
{{
    return G_HEADROOM * wb_min(wb_max(eg / G_BAND, {z}), {one});
}}

/* DiscretePID.floor_V */
static wb_real floor_v(const {p}_measurement_t *m)
{{
#if FOLLOW_VMP
    return G_FRACTION * wb_vmp(m->irradiance_W_m2, m->temperature_C);
#else
    (void)m;
    return G_VMIN;
#endif
}}
#endif

#if WB_TICKS
/* Knuth's TwoSum: s = fl(a + b) and the rounding error *err = (a + b) - s exactly */
static wb_real two_sum(wb_real a, wb_real b, wb_real *err)
{{
    wb_real s = a + b, bp = s - a, ap = s - bp;
    *err = (a - ap) + (b - bp);
    return s;
}}
#endif

/* DiscretePID._read: a finite reference and output, else a fault (the Python raises ParameterError) */
static int read_ok({p}_state_t *st, const {p}_measurement_t *m)
{{
    if (!(wb_finite(m->v_out_V) && wb_finite(m->v_ref_V))) {{
        st->fault = 1u;
        return 0;
    }}
    return 1;
}}

void {p}_reset({p}_state_t *st, const {p}_measurement_t *m, {p}_real_t duty0)
{{
    wb_real d0 = wb_min(wb_max(duty0, D_MIN), D_MAX), y, r;
#if HAS_GUARD
    wb_real floor;
#endif
    st->fault = 0u;
    st->tick = 0u;
    if (!wb_finite(duty0)) {{
        st->fault = 1u;
    }}
    if (!read_ok(st, m)) {{
        return;
    }}
    y = m->v_out_V;
    r = m->v_ref_V;
#if HAS_SLEW
    st->r = y;
#else
    st->r = r;
#endif
    r = st->r;
    st->i = d0 - KP * (B * r - y);
    st->i_lo = {z};
    st->r_lo = {z};
    st->d = {z};
    st->y = y;
    st->u = d0;
    st->u_applied = d0;
#if HAS_GUARD
    floor = floor_v(m);
    st->ug = d0 + headroom(m->v_pv_V - floor);
    st->ig = st->ug - G_KP * (m->v_pv_V - floor);
    st->ig_lo = {z};
    st->guard_active = 0;
#endif
    st->discharging = 0;
    st->delta = {z};
    st->y_low = y;
    st->n_stall = 0;
    st->t_next = WB_NOW(st, m);
    st->started = 1;
}}

#if HAS_GUARD
/* DiscretePID._guard_step */
static wb_real guard_step({p}_state_t *st, wb_real v_pv, wb_real floor)
{{
    wb_real eg, target, w;
    if (!wb_finite(v_pv)) {{
        st->fault = 1u;
    }}
    eg = v_pv - floor;
#if WB_TICKS /* float: the guard's integrator as a compensated sum too */
    st->ig = two_sum(st->ig, G_KI_DT * eg + st->ig_lo, &st->ig_lo);
#else
    st->ig += G_KI_DT * eg;
#endif
    target = st->u_applied + headroom(eg);
    if (!st->guard_active) {{
#if WB_TICKS
        st->ig = two_sum(st->ig, G_DT_TT * (target - st->ug) + st->ig_lo, &st->ig_lo);
#else
        st->ig += G_DT_TT * (target - st->ug);
#endif
        if (G_KP * eg + st->ig < target) {{ /* the cap never lags below its target while out of control */
            st->ig = target - G_KP * eg;
            st->ig_lo = {z};
        }}
    }} else {{
        /* release: 0 within half the band above the floor, 1 at the band */
        w = wb_min(wb_max({lit(2.0)} * eg / G_BAND - {one}, {z}), {one});
        if (w > {z}) {{
#if WB_TICKS
            st->ig = two_sum(st->ig, (w * G_DT_TT) * (target - st->ug) + st->ig_lo, &st->ig_lo);
#else
            st->ig += (w * G_DT_TT) * (target - st->ug);
#endif
        }}
    }}
    st->ug = G_KP * eg + st->ig;
    return st->ug;
}}
#endif

#if HAS_DISCHARGE
/* DiscretePID._discharge_mode: enter or leave the discharge mode of a large downward step */
static int discharge_mode({p}_state_t *st, wb_real y, wb_real r, wb_real v_pv)
{{
    wb_real exit_v;
    if (!st->discharging) {{
        if (y > r + DISCHARGE && v_pv > {z}) {{
            st->discharging = 1;
            st->delta = wb_min(wb_max(st->u_applied - wb_ideal_duty(y / v_pv), {lit(-0.05)}), {lit(0.1)});
            st->y_low = y;
            st->n_stall = 0;
        }}
        return st->discharging;
    }}
    if (y < st->y_low) {{
        st->y_low = y;
        st->n_stall = 0;
    }} else {{
        st->n_stall++;
    }}
    exit_v = wb_max(LEAD_OR_0, {lit(0.01)} * r);
    if (y <= r + exit_v || v_pv <= {z} || st->n_stall > STALL_N) {{
        st->discharging = 0; /* reached, or stopped falling above it: the loop sees the reference unlimited */
        st->r = r;
        st->r_lo = {z};
    }}
    return st->discharging;
}}

/* DiscretePID._discharge_step: the conversion-ratio feedforward, the integrator tracking it */
static wb_real discharge_step({p}_state_t *st, const {p}_measurement_t *m, wb_real y, wb_real r)
{{
    wb_real u, cap;
    st->r = r;
    st->r_lo = {z};
    u = wb_ideal_duty(r / m->v_pv_V) + st->delta;
    cap = D_MAX;
#if HAS_GUARD
    cap = wb_min(cap, guard_step(st, m->v_pv_V, floor_v(m)));
#endif
    u = wb_min(wb_max(u, D_MIN), cap);
    st->d = (TF * st->d - KD * (y - st->y)) / TF_DT;
    st->y = y;
    st->i = u - KP * (B * r - y) - st->d; /* the integrator tracks the feedforward duty */
    st->i_lo = {z};
    st->u = u;
    st->u_applied = u;
#if HAS_GUARD
    st->guard_active = (st->ug < u) ? 1 : 0;
#endif
    return u;
}}
#endif

{p}_real_t {p}_step({p}_state_t *st, const {p}_measurement_t *m)
{{
    wb_time_t now;
    wb_real y, r, r_free, e, prev_sat, i_new, pr, u, u_ask, cap, ua, i_lo = {z};
    if (!st->started) {{
        {p}_reset(st, m, {p.upper()}_INITIAL_DUTY);
    }}
    now = WB_NOW(st, m);
#if WB_TICKS
    st->tick++;
    if (now < st->t_next) {{
        return st->u_applied;
    }}
    st->t_next = now + N_PER;
#else
    if (now < st->t_next - T_TOL) {{
        return st->u_applied;
    }}
    st->t_next = now + DT;
#endif
    if (!read_ok(st, m)) {{
        return st->u_applied;
    }}
    y = m->v_out_V;
    r = m->v_ref_V;
#if HAS_DISCHARGE
    if (discharge_mode(st, y, r, m->v_pv_V)) {{
        return discharge_step(st, m, y, r);
    }}
#endif
    if ((r - st->r) * (y - st->r) > {z}) {{ /* the output is ahead of the ramp: catch up with it */
        wb_real r_new = wb_min(wb_max(y, wb_min(st->r, r)), wb_max(st->r, r));
        if (r > st->r) {{ /* rising on its own: the loop restarts from the output, as at reset */
            st->i = st->u_applied - KP * (B * r_new - y);
            st->i_lo = {z};
        }}
        st->r = r_new;
        st->r_lo = {z};
    }}
#if WB_TICKS && HAS_SLEW /* float: the ramp as a compensated sum (r, r_lo); a step within the limits lands on r */
    {{
        wb_real step = r - st->r;
#if HAS_DOWN
        step = wb_max(step, NEG_DOWN);
#endif
#if HAS_UP
        step = wb_min(step, UP);
#endif
        if (step == r - st->r) {{
            st->r_lo = {z};
        }} else {{
            r = two_sum(st->r, step + st->r_lo, &st->r_lo);
        }}
    }}
#elif HAS_DOWN && HAS_UP
    r = st->r + wb_min(wb_max(r - st->r, NEG_DOWN), UP);
#elif HAS_UP
    r = st->r + wb_min(r - st->r, UP);
#elif HAS_DOWN
    r = st->r + wb_max(r - st->r, NEG_DOWN);
#else
    r = st->r + (r - st->r);
#endif
#if HAS_LEAD
    if (r < st->r && r < y - LEAD) {{ /* a falling ramp waits for the output */
        r = wb_min(y - LEAD, st->r);
        st->r_lo = {z};
    }}
#endif
    r_free = r; /* the reference before the power-limit clamp, for the guard's in-control test */
#if HAS_LEAD && HAS_GUARD
    if (st->guard_active && r > y + LEAD) {{ /* at the power limit the reference stays near the output */
        r = y + LEAD;
        st->r_lo = {z};
    }}
#endif
    st->r = r;
    e = r - y;
    prev_sat = st->u_applied;
#if WB_TICKS /* float: the integrator as a compensated sum (i, i_lo), see the module notes */
#if TRACKING
    i_new = two_sum(st->i, KI_DT * e + DT_TT * (prev_sat - st->u) + st->i_lo, &i_lo);
#else
    i_new = two_sum(st->i, KI_DT * e + st->i_lo, &i_lo);
    (void)prev_sat;
#endif
#elif TRACKING
    i_new = st->i + KI_DT * e + DT_TT * (prev_sat - st->u);
#elif CLAMPING
    i_new = st->i + KI_DT * e;
    (void)prev_sat;
#else
    i_new = st->i + KI_DT * e + {z};
    (void)prev_sat;
#endif
    st->d = (TF * st->d - KD * (y - st->y)) / TF_DT;
    st->y = y;
    pr = KP * (B * r - y);
    if (e > {z} && st->u_applied <= D_MIN && i_new < D_MIN - pr) {{ /* leaving the lower limit: from the limit */
        i_new = D_MIN - pr;
        i_lo = {z};
    }}
    u = pr + i_new + st->d;
    u_ask = u;
#if CLAMPING /* integrate only up to the limit, never further into it */
#if HAS_GUARD
    cap = wb_min(D_MAX, st->ug);
#else
    cap = D_MAX;
#endif
    if (u > cap && e > {z}) {{
        i_new = wb_max(st->i, cap - pr - st->d);
        i_lo = (i_new == st->i) ? st->i_lo : {z};
    }} else if (u < D_MIN && e < {z}) {{
        i_new = wb_min(st->i, D_MIN - pr - st->d);
        i_lo = (i_new == st->i) ? st->i_lo : {z};
    }}
    u = pr + i_new + st->d;
#endif
    st->i = i_new;
    st->i_lo = i_lo;
    st->u = u;
    cap = D_MAX;
#if HAS_GUARD
    cap = wb_min(cap, guard_step(st, m->v_pv_V, floor_v(m)));
    /* in control when the cap is below the loop's demand before the clamping and the reference clamp */
    st->guard_active = (st->ug < u_ask + (KP * B + KI_DT) * (r_free - r)) ? 1 : 0;
#else
    (void)u_ask;
    (void)r_free;
#endif
    ua = wb_min(wb_max(wb_min(u, cap), D_MIN), D_MAX);
    st->u_applied = ua;
    return ua;
}}
"""
    src = prelude(p, precision, ctrl.f_sw_hz, discharge is not None) + (mpp_table(ctrl.mpp, precision) if follow else "") + body
    state = ["wb_time_t t_next;", "uint32_t tick;", "int started;", "unsigned fault;",
             "wb_real_t r;", "wb_real_t r_lo;", "wb_real_t i;", "wb_real_t i_lo;", "wb_real_t d;", "wb_real_t y;", "wb_real_t u;", "wb_real_t u_applied;",
             "int discharging;", "wb_real_t delta;", "wb_real_t y_low;", "uint32_t n_stall;"]
    if gd is not None:
        state += ["wb_real_t ug;", "wb_real_t ig;", "wb_real_t ig_lo;", "int guard_active;"]
    limits = {"D_MIN": (ctrl.d_min, "-", "lowest duty"), "D_MAX": (ctrl.d_max, "-", "highest duty"),
              "INITIAL_DUTY": (ctrl.initial_duty, "-", "duty before the first output"),
              "KP": (g.kp, "1/V", "proportional gain"), "KI": (g.ki, "1/(V s)", "integral gain"),
              "KD": (g.kd, "s/V", "derivative gain"), "SAMPLE_S": (dt, "s", "sample time")}
    if gd is not None:
        limits["GUARD_V_PV_MIN_V"] = (gd.v_pv_min_V, "V", "PV-voltage floor at the design condition")
    return src, limits, state
