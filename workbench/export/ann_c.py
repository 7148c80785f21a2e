"""C mirror of :class:`workbench.ann.controller.AnnController` (registry entries ``ann`` and ``ann-improved``).

:func:`ann_source` writes the whole step of ``AnnController`` in C, statement by statement: the
network (the folded weights of :class:`~workbench.ann.network.FastAnn`), the start-up interlock
(fixed or following ``V_mp(G, T)``), the start-up charge mode and the maximum-power cap of
:class:`~workbench.controllers.startup.ChargeLoop`, the conversion-ratio governor
(``overvoltage_V``), the PV-voltage guard, the bounded residual integrator with its clamping, the
duty limits, the bumpless steady start, ``update_every``.  When the law (:mod:`workbench.ann.law`)
changes, this is the one place to change.

The network's arithmetic: :class:`FastAnn` evaluates the folded weights with the compiled
:func:`workbench.ann.law.net_eval`, in a fixed order (each neuron's products summed left to right,
the bias last, the C library's ``tanh``), and the C does the same, so in double precision the C
equals the Python controller bit for bit on every machine.  :class:`ScalarAnn` is that order in
plain Python, an independent check of the compiled evaluator (the tests compare all three).

The float build is written for the Cortex-M4F's budget (:mod:`workbench.export.m4count` counts it)
and is not bit-equal to anything, only within the SIL bound of the Python duty: each neuron starts
from its bias and adds its products with ``fmaf`` (one rounding; a ``vfma.f32`` on the M4F, the
C library's exact ``fmaf`` on a host without FMA, so both builds give the same sums); the outputs of
a layer are accumulated :data:`BLOCK` at a time, one input after the other, so the accumulators stay
in the FPU's registers and each weight is one load and one multiply-add; the last hidden layer feeds
the output neuron as each of its outputs is ready; and tanh is ``wb_tanh``, a table of cubics
(:func:`tanh_table`) within :data:`TANH_ERROR_BOUND` of tanh, 20 instructions where newlib's
``tanhf`` takes about 100.  The step evaluates the network once, where its duty is used: the Python
law's first evaluation is discarded by the start-up interlock, the charge mode and the hand-over
ramp (the ramp evaluates it again at its own reference), so the C makes only its input check there.
"""

from __future__ import annotations

import math

import numpy as np

from ..ann.controller import APPROACH_NOISE_V
from ..ann.network import INPUT_SIGNALS
from ..core.errors import ParameterError
from .ctext import array, check_known, literal, mpp_table, prelude

__all__ = ["ann_source", "ScalarAnn", "folded_layers", "tanh_table", "TANH_ERROR_BOUND",
           "TANH_XMAX", "TANH_PER_UNIT", "TANH_SEGMENTS", "BLOCK"]


def folded_layers(net) -> tuple[list, np.ndarray, float, float]:
    """The folded matrices of a :class:`~workbench.ann.network.FastAnn` (bias as the last column),
    its output row, and its output offset and half span [-]."""
    return [np.array(W) for W, _view, _buf in net._layers], np.array(net._w_out), net._lo, net._half_span


class ScalarAnn:
    """A :class:`~workbench.ann.network.FastAnn`'s network evaluated in the exported C's order.

    Each neuron is ``tanh(W[0] x[0] + W[1] x[1] + ... + W[n] 1)``, summed left to right, with
    :func:`math.tanh` (the C library's); the output ``lo + half_span (1 + tanh(w . h))``.

    Parameters
    ----------
    net : FastAnn
    """

    def __init__(self, net):
        self.signals, self.memory = net.signals, net.memory
        mats, w_out, self._lo, self._half = folded_layers(net)
        self._cols = [[np.ascontiguousarray(W[:, j]) for j in range(W.shape[1])] for W in mats]
        self._w_out = w_out.tolist()
        self._n = len(net.signals)

    def __call__(self, *signals: float) -> float:
        if len(signals) != self._n:
            raise ParameterError(f"ScalarAnn takes {self._n} signals, got {len(signals)}")
        if not math.isfinite(sum(signals)):
            raise ParameterError(f"ANN inputs must be finite: {dict(zip(self.signals, signals))}")
        x = [float(s) for s in signals] + [1.0]
        for cols in self._cols:
            # every row summed left to right: elementwise IEEE products and sums, one column at a time
            acc = cols[0] * x[0]
            for j in range(1, len(cols)):
                acc = acc + cols[j] * x[j]
            x = [math.tanh(a) for a in acc.tolist()] + [1.0]
        w = self._w_out
        acc = w[0] * x[0]
        for j in range(1, len(w)):
            acc = acc + w[j] * x[j]
        return self._lo + self._half * (1.0 + math.tanh(acc))


def _normalised_inputs_c(net, precision: str) -> tuple[str, np.ndarray, int]:
    """Float builds: the first layer on the normalised inputs ``(M s - mean) / scale``.

    The folded first layer sums ``a_ref v_ref + a_out v_out + ...`` of terms some 250 V times its
    weights that cancel to the small pre-activation of ``e = v_ref - v_out``: in float32 that
    loses the digits the duty needs (about 2e-7 of duty per period, systematic, which the closed
    loop integrates at a power limit into 1e-5).  Forming each input first (``v_ref - v_out`` is
    exact in floating point within a factor of two, then the mean and the scale) keeps them.
    Returns the C statements filling ``x0``, the first matrix ``0.5 [W1, b1]`` and its input count.
    """
    w = net.weights
    lit = lambda x: literal(x, precision)  # noqa: E731
    arch = w.architecture
    names = {"v_ref": "v_ref", "v_out": "v_out", "v_pv": "v_pv"}
    lines = []
    for i, name in enumerate(arch.inputs):
        terms = INPUT_SIGNALS[name]
        if any(t not in names for t in terms):
            raise ParameterError(f"input {name!r} is not a combination of v_ref, v_out and v_pv")
        expr = ""
        for sig, coef in terms.items():
            if coef not in (1.0, -1.0):
                raise ParameterError(f"input {name!r}: only sums and differences of signals are exported")
            expr += (" - " if coef < 0 else (" + " if expr else "")) + names[sig]
        lines.append(f"    x0[{i}] = (({expr.strip()}) - {lit(float(w.input_mean[i]))}) / {lit(float(w.input_scale[i]))};")
    n = len(arch.inputs)
    lines.append(f"    x0[{n}] = {lit(1.0)};")
    W1, b1 = w.layers[0]
    return "\n".join(lines) + "\n", 0.5 * np.column_stack([W1, b1]), n


#: The float build's tanh: a cubic in each of ``TANH_SEGMENTS`` segments of width ``1 / TANH_PER_UNIT``
#: over ``[0, TANH_XMAX)``, odd, and +-1 beyond.  The width is a power of two, so the segment index
#: and the local coordinate are exact in float; 1 - tanh(9) = 3.0e-8, about half an ulp of 1.
TANH_PER_UNIT = 16
TANH_XMAX = 9.0
TANH_SEGMENTS = int(TANH_XMAX * TANH_PER_UNIT)
#: Bound on the float build's absolute error of tanh [-]: 6.6e-8 at most over every float in
#: [0, 9.5] (scanned; the function is odd), as the C library's tanhf (one ulp, 6e-8).
TANH_ERROR_BOUND = 7.0e-8
#: Outputs of a layer accumulated at once in the float build (in the FPU's registers).
BLOCK = 16


def tanh_table() -> np.ndarray:
    """Coefficients ``c0..c3`` of the float build's tanh in each segment, as float32 ``(TANH_SEGMENTS, 4)``.

    Segment ``i`` covers ``x = (i + t) / TANH_PER_UNIT``, ``t`` in [0, 1): the least-squares cubic
    in ``t`` at 64 Chebyshev points of the segment (within 2e-9 of tanh, below the float rounding),
    rounded to float.  The first segment has ``c0 = 0``, so small arguments keep their relative
    accuracy (the function is odd).
    """
    t = 0.5 + 0.5 * np.cos(np.pi * (np.arange(64) + 0.5) / 64)
    rows = []
    for i in range(TANH_SEGMENTS):
        y = np.tanh((i + t) / TANH_PER_UNIT)
        if i == 0:
            c = np.concatenate([[0.0], np.linalg.lstsq(np.vander(t, 4, increasing=True)[:, 1:], y, rcond=None)[0]])
        else:
            c = np.linalg.lstsq(np.vander(t, 4, increasing=True), y, rcond=None)[0]
        rows.append(c)
    return np.array(rows, dtype=np.float32)


def _tanh_c() -> str:
    """The float build's ``wb_tanh`` (:func:`tanh_table`) as C."""
    lit = lambda x: literal(x, "float")  # noqa: E731
    return "#define WB_FMA fmaf /* C99: a * b + c rounded once (vfma.f32 on a Cortex-M4F) */\n" + array(
        "WB_TANH_C", tanh_table(), "float", "wb_real") + f"""
/* tanh in float: a cubic per 1/{TANH_PER_UNIT} segment of [0, {TANH_XMAX:g}) (workbench.export.ann_c.tanh_table),
   odd, +-1 beyond; within {TANH_ERROR_BOUND:.0e} of tanh (the C library's tanhf: one ulp, 6e-8) in
   about 20 instructions (newlib's tanhf: about 100) */
static inline wb_real wb_tanh(wb_real x)
{{
    wb_real a = WB_FABS(x), s, t, y;
    const wb_real *c;
    int i;
    if (!(a < {lit(TANH_XMAX)})) {{
        return (a >= {lit(TANH_XMAX)}) ? ((x < {lit(0.0)}) ? {lit(-1.0)} : {lit(1.0)}) : x; /* NaN stays NaN */
    }}
    s = a * {lit(float(TANH_PER_UNIT))};
    i = (int)s;
    t = s - (wb_real)i;
    c = &WB_TANH_C[4 * i];
    y = WB_FMA(WB_FMA(WB_FMA(c[3], t, c[2]), t, c[1]), t, c[0]);
    return (x < {lit(0.0)}) ? -y : y;
}}
"""


def _block_c(k: int, b: int, n: int, n_in: int, n_out: int, src: str, dst: str | None) -> str:
    """Outputs ``b .. b + n - 1`` of float layer ``k``: ``n`` accumulators from the biases, one input
    at a time (its weights of the ``n`` outputs are consecutive in ``WT{k}``), then tanh into
    ``dst`` or, for the last hidden layer (``dst`` None), into the output neuron's sum."""
    acc = "".join(f"    a{q} = B{k}[{b + q}];\n" for q in range(n))
    fma = "".join(f"            a{q} = WB_FMA(w[{q}], x, a{q});\n" for q in range(n))
    keep = "".join(f"    a[{q}] = a{q};\n" for q in range(n))
    if dst is None:
        use = f"        y = WB_FMA(W_OUT[{b} + i], wb_tanh(a[i]), y);\n"
    else:
        use = f"        {dst}[{b} + i] = wb_tanh(a[i]);\n"
    return f"""{acc}    {{
        const wb_real *w = &WT{k}[{b}];
        for (j = 0; j < {n_in}; j++, w += {n_out}) {{
            const wb_real x = {src}[j];
{fma}        }}
    }}
{keep}    for (i = 0; i < {n}; i++) {{
{use}    }}
"""


def _network_float_c(net) -> str:
    """The float build's network: every layer from its biases, fused multiply-adds (``fmaf``, one
    rounding, the same on every machine), outputs in blocks of :data:`BLOCK` accumulated one input
    at a time, the last hidden layer fused into the output neuron, :func:`_tanh_c`'s tanh."""
    mats, w_out, lo, half = folded_layers(net)
    lit = lambda x: literal(x, "float")  # noqa: E731
    fill, mats[0], n_in0 = _normalised_inputs_c(net, "float")
    out = [_tanh_c()]
    for k, W in enumerate(mats):
        out.append(array(f"WT{k}", np.ascontiguousarray(W[:, :-1].T), "float", "wb_real"))
        out.append(array(f"B{k}", W[:, -1], "float", "wb_real"))
    out.append(array("W_OUT", w_out, "float", "wb_real"))
    widths = [n_in0] + [W.shape[0] for W in mats]
    bufs = "".join(f"    wb_real x{k}[{widths[k] + 1}];\n" for k in range(len(mats)))
    width = min(BLOCK, max(widths[1:]))
    regs = ", ".join(f"a{q}" for q in range(width))
    body = ""
    for k, W in enumerate(mats):
        n_out, n_in = W.shape[0], W.shape[1] - 1
        last = k == len(mats) - 1
        for b in range(0, n_out, BLOCK):
            body += _block_c(k, b, min(BLOCK, n_out - b), n_in, n_out, f"x{k}", None if last else f"x{k + 1}")
    out.append(f"""
/* FastAnn.__call__ in float: the first layer on the normalised inputs (_normalised_inputs_c), each
   neuron from its bias through fmaf over its inputs in order, wb_tanh; 0 on non-finite inputs */
static int network(wb_real v_ref, wb_real v_out, wb_real v_pv, wb_real *duty)
{{
    int i, j;
    wb_real y, {regs}, a[{width}];
{bufs}    if (!wb_finite(v_ref + v_out + v_pv)) {{
        return 0;
    }}
{fill}    y = W_OUT[{w_out.size - 1}];
{body}    *duty = {lit(lo)} + {lit(half)} * ({lit(1.0)} + wb_tanh(y));
    return 1;
}}
""")
    return "".join(out)


def _network_c(net, precision: str) -> str:
    if precision == "float":
        return _network_float_c(net)
    mats, w_out, lo, half = folded_layers(net)
    lit = lambda x: literal(x, precision)  # noqa: E731
    n_in0 = len(net.signals)
    fill = "".join(f"    x0[{k}] = {s};\n" for k, s in enumerate(net.signals)) + f"    x0[{n_in0}] = {lit(1.0)};\n"
    out = []
    for k, W in enumerate(mats):
        out.append(array(f"W{k}", W, precision, "wb_real"))
    out.append(array("W_OUT", w_out, precision, "wb_real"))
    widths = [n_in0] + [W.shape[0] for W in mats]
    bufs = "".join(f"    wb_real x{k}[{w + 1}];\n" for k, w in enumerate(widths))
    loop = ""
    for k, W in enumerate(mats):
        n_in = W.shape[1]
        loop += f"""    for (i = 0; i < {W.shape[0]}; i++) {{
        const wb_real *row = &W{k}[i * {n_in}];
        acc = row[0] * x{k}[0];
        for (j = 1; j < {n_in}; j++) {{
            acc = acc + row[j] * x{k}[j];
        }}
        x{k + 1}[i] = WB_TANH(acc);
    }}
    x{k + 1}[{W.shape[0]}] = {lit(1.0)};
"""
    last = len(mats)
    out.append(f"""
/* FastAnn.__call__ in a fixed order (see workbench.export.ann_c.ScalarAnn); 0 on non-finite inputs */
static int network(wb_real v_ref, wb_real v_out, wb_real v_pv, wb_real *duty)
{{
    int i, j;
    wb_real acc;
{bufs}    if (!wb_finite(v_ref + v_out + v_pv)) {{
        return 0;
    }}
{fill}{loop}    acc = W_OUT[0] * x{last}[0];
    for (j = 1; j < {w_out.size}; j++) {{
        acc = acc + W_OUT[j] * x{last}[j];
    }}
    *duty = {lit(lo)} + {lit(half)} * ({lit(1.0)} + WB_TANH(acc));
    return 1;
}}
""")
    return "".join(out)


def ann_source(ctrl, p: str, precision: str, f_sw_hz: float) -> tuple[str, dict, list]:
    """C source of an :class:`~workbench.ann.controller.AnnController` with prefix ``p``.

    Returns the ``.c`` text, the header's constants (name -> (value, unit, meaning)) and the
    members of the state struct.
    """
    from ..ann.controller import AnnController

    if not isinstance(ctrl, AnnController):
        raise ParameterError(f"ann_source needs an AnnController, got {type(ctrl).__name__}")
    if ctrl._mem_names or tuple(ctrl.net.signals) != ("v_ref", "v_out", "v_pv"):
        raise ParameterError("export-c supports networks on v_ref, v_out, v_pv only (no memory inputs)")
    lit = lambda x: literal(x, precision)  # noqa: E731
    st, gd = ctrl.startup, ctrl.guard
    check_known("AnnController settings", ctrl.settings(), {"e_band", "guard", "ki", "overvoltage_V", "precharge_fraction",
                                                            "precharge_v", "startup", "update_every", "z_max",
                                                            "voltage_scaling", "ramp_V_per_s",
                                                            "kp_residual", "kd_residual", "tf_residual_s", "approach_s"})
    if st is not None:
        check_known("StartupCharge", st, {"cap", "handover_V", "ki", "v_pv_fraction", "v_pv_set_V", "z_max"})
    if gd is not None:
        check_known("PVGuard", gd, {"band_V", "headroom", "ki", "kp", "tt_s", "v_pv_fraction", "v_pv_min_V"})
    follow_ilk = ctrl.precharge_fraction is not None
    follow_set = st is not None and st.v_pv_fraction is not None
    scaling = bool(getattr(ctrl, "voltage_scaling", False))
    need_mpp = follow_ilk or follow_set or scaling
    defs = [f"#define D_MIN {lit(ctrl.d_min)}", f"#define D_MAX {lit(ctrl.d_max)}",
            f"#define UPDATE_EVERY {ctrl.update_every}u", f"#define KI {lit(ctrl.ki)}",
            f"#define HAS_KI {int(ctrl.ki > 0.0)}", f"#define Z_MAX {lit(ctrl.z_max)}",
            f"#define NEG_Z_MAX {lit(-ctrl.z_max)}", f"#define E_BAND {lit(ctrl.e_band)}",
            f"#define HAS_INTERLOCK {int(ctrl.precharge_v is not None or follow_ilk)}",
            f"#define FOLLOW_ILK {int(follow_ilk)}", f"#define HAS_CHARGE {int(st is not None)}",
            f"#define HAS_CAP {int(st is not None and st.cap)}", f"#define FOLLOW_SET {int(follow_set)}",
            f"#define HAS_OV {int(ctrl.overvoltage_V is not None)}", f"#define HAS_GUARD {int(gd is not None)}",
            f"#define HAS_SCALING {int(scaling)}",
            f"#define HAS_RAMP {int(getattr(ctrl, 'ramp_V_per_s', None) is not None)}"]
    if getattr(ctrl, "ramp_V_per_s", None) is not None:
        defs.append(f"#define RAMP {lit(ctrl.ramp_V_per_s)}")
    kp_r, kd_r = float(getattr(ctrl, "kp_residual", 0.0)), float(getattr(ctrl, "kd_residual", 0.0))
    approach = getattr(ctrl, "approach_s", None)
    has_dv = kd_r > 0.0 or approach is not None
    defs += [f"#define HAS_KP {int(kp_r > 0.0)}", f"#define HAS_KD {int(kd_r > 0.0)}",
             f"#define HAS_APPROACH {int(approach is not None)}", f"#define HAS_DV {int(has_dv)}"]
    if kp_r > 0.0:
        defs += [f"#define KP_R {lit(kp_r)}", f"#define NEG_E_BAND {lit(-ctrl.e_band)}"]
    if kd_r > 0.0:
        defs.append(f"#define KD_R {lit(kd_r)}")
    if has_dv:
        defs.append(f"#define TF_R {lit(ctrl.tf_residual_s)}")
    if approach is not None:
        defs += [f"#define APPROACH_S {lit(approach)}", f"#define APPROACH_NOISE {lit(APPROACH_NOISE_V)}"]
    if scaling:
        defs.append(f"#define T_DESIGN {lit(ctrl.mpp.t_default_C)}")
    if ctrl.precharge_v is not None:
        defs.append(f"#define ILK_V {lit(ctrl.precharge_v)}")
    if follow_ilk:
        defs.append(f"#define ILK_FRACTION {lit(ctrl.precharge_fraction)}")
    if ctrl.overvoltage_V is not None:
        defs.append(f"#define OV_V {lit(ctrl.overvoltage_V)}")
    if st is not None:
        defs += [f"#define C_SET {lit(st.v_pv_set_V)}", f"#define C_KI {lit(st.ki)}",
                 f"#define C_HANDOVER {lit(st.handover_V)}", f"#define C_ZMAX {lit(st.z_max)}",
                 f"#define C_NEG_ZMAX {lit(-st.z_max)}"]
        if follow_set:
            defs.append(f"#define C_FRACTION {lit(st.v_pv_fraction)}")
    if gd is not None:
        defs += [f"#define G_KP {lit(gd.kp)}", f"#define G_KI {lit(gd.ki)}", f"#define G_TT {lit(gd.tt_s)}",
                 f"#define G_VMIN {lit(gd.v_pv_min_V)}"]
    z = lit(0.0)
    body = f"""
{chr(10).join(defs)}

#if HAS_CHARGE
/* ChargeLoop.set_point */
static wb_real c_set_point(wb_real g, wb_real t)
{{
#if FOLLOW_SET
    return C_FRACTION * wb_vmp(g, t);
#else
    (void)g;
    (void)t;
    return C_SET;
#endif
}}

/* StartupCharge.feedforward */
static wb_real c_feedforward(wb_real v_out, wb_real v_set)
{{
    return wb_ideal_duty(wb_max(v_out, {z}) / v_set);
}}

/* ChargeLoop._tick */
static wb_real c_tick({p}_state_t *st, wb_time_t now)
{{
    wb_real dt = WB_DT(now, st->c_t);
    dt = wb_max(dt, {z});
    st->c_t = now;
    return dt;
}}

/* ChargeLoop._trimmed */
static wb_real c_trimmed(const {p}_state_t *st, wb_real e, wb_real dt)
{{
    return wb_min(wb_max(st->c_z + C_KI * e * dt, C_NEG_ZMAX), C_ZMAX);
}}

/* ChargeLoop.step: 1 and the duty while the mode is in control, 0 once it has handed over */
static int c_step({p}_state_t *st, wb_time_t now, wb_real v_ref, wb_real v_out, wb_real v_pv, wb_real g,
                  wb_real t, wb_real *duty)
{{
    wb_real dt, v_set, e, ff, zz, d;
    if (!st->c_active) {{
        return 0;
    }}
    if (v_ref - v_out <= C_HANDOVER) {{
        st->c_active = 0;
        return 0;
    }}
    dt = c_tick(st, now);
    v_set = c_set_point(g, t);
    e = v_pv - v_set;
    ff = c_feedforward(v_out, v_set);
    zz = c_trimmed(st, e, dt);
    d = ff + zz;
    if (!((d > D_MAX && e > {z}) || (d < D_MIN && e < {z}))) {{
        st->c_z = zz;
    }}
    *duty = wb_min(wb_max(ff + st->c_z, D_MIN), D_MAX);
    return 1;
}}

#if HAS_CAP
/* ChargeLoop.cap: the maximum-power cap after the hand-over */
static wb_real c_cap({p}_state_t *st, wb_time_t now, wb_real v_out, wb_real v_pv, int binding, wb_real g, wb_real t)
{{
    wb_real dt = c_tick(st, now);
    wb_real v_set = c_set_point(g, t);
    if (binding) {{
        st->c_z = c_trimmed(st, v_pv - v_set, dt);
    }}
    return c_feedforward(v_out, v_set) + st->c_z;
}}
#endif
#endif

/* AnnController._track_guard */
static void track_guard({p}_state_t *st, wb_real duty, wb_real v_pv)
{{
#if HAS_GUARD
    st->ig = duty - G_KP * (v_pv - G_VMIN);
    st->ug = duty;
#else
    (void)st;
    (void)duty;
    (void)v_pv;
#endif
}}

/* AnnController.voltage_scale: the factor k of voltage_scaling; WB_SCALED(k, v) is k v (v without the scaling) */
#if HAS_SCALING
#define WB_SCALED(k, v) ((k) * (v))
static wb_real voltage_scale(const {p}_measurement_t *m)
{{
    return wb_vmp(m->irradiance_W_m2, T_DESIGN) / wb_vmp(m->irradiance_W_m2, m->temperature_C);
}}
#else
#define WB_SCALED(k, v) (v)
static wb_real voltage_scale(const {p}_measurement_t *m)
{{
    (void)m;
    return {lit(1.0)};
}}
#endif

#if HAS_KI /* the steady start's network call in the reset */
/* AnnController._network: the network at the measured voltages and the reference v_ref, scaled by voltage_scale */
static int scaled_network(const {p}_measurement_t *m, wb_real v_ref, wb_real *out)
{{
    wb_real k = voltage_scale(m);
    (void)k;
    return network(WB_SCALED(k, v_ref), WB_SCALED(k, m->v_out_V), WB_SCALED(k, m->v_pv_V), out);
}}
#endif

void {p}_reset({p}_state_t *st, const {p}_measurement_t *m, {p}_real_t duty0)
{{
    wb_real net;
    st->fault = 0u;
    st->tick = 0u;
    st->z = {z};
    st->t = WB_NOW(st, m);
    st->u = wb_min(wb_max(duty0, D_MIN), D_MAX);
    if (!wb_finite(duty0)) {{
        st->fault = 1u;
    }}
#if HAS_KI
    if (st->u > D_MIN && UPDATE_EVERY == 1u && WB_FABS(m->v_ref_V - m->v_out_V) <= E_BAND) {{
        if (!scaled_network(m, m->v_ref_V, &net)) {{
            st->fault = 1u;
            return;
        }}
        st->z = wb_min(wb_max(st->u - net, NEG_Z_MAX), Z_MAX);
    }}
#else
    (void)net;
#endif
#if HAS_INTERLOCK
    st->armed = 0;
#else
    st->armed = 1;
#endif
    st->calls = 0u;
    st->capped = 0;
#if HAS_RAMP
    st->r = {z};
    st->r_valid = 0;
    st->ramped = 0;
#endif
#if HAS_DV
    st->dv = {z};
    st->vprev = m->v_out_V;
#endif
#if HAS_CHARGE
    st->c_active = 1;
    st->c_z = {z};
    st->c_t = WB_NOW(st, m);
#endif
    track_guard(st, st->u, m->v_pv_V);
    st->started = 1;
}}

{p}_real_t {p}_step({p}_state_t *st, const {p}_measurement_t *m)
{{
    uint32_t k;
    wb_time_t now;
    wb_real v_ref, v_out, v_pv, u, dt, g_meas, t_meas, cap, floor, r, k_net;
    int held;
#if HAS_INTERLOCK
    wb_real threshold;
#endif
#if HAS_CHARGE
    wb_real dc;
#endif
#if HAS_GUARD
    wb_real eg;
#endif
#if HAS_KI
    wb_real e, zz, d;
#endif
#if HAS_DV
    wb_real a;
#endif
    if (!st->started) {{
        {p}_reset(st, m, D_MIN);
    }}
    now = WB_NOW(st, m);
#if WB_TICKS
    st->tick++;
#endif
    k = st->calls;
    st->calls = k + 1u;
    if (k % UPDATE_EVERY) {{
        return st->u;
    }}
    v_ref = m->v_ref_V;
    v_out = m->v_out_V;
    v_pv = m->v_pv_V;
    /* The Python law evaluates the network here; its duty is used only after the interlock and the
       charge mode, at the ramp's reference, so the C evaluates it once, there (a pure function:
       the same duty), and here makes the network's own input check, so a fault stops the step at
       the same point with the same state. */
    k_net = voltage_scale(m);
    (void)k_net;
    if (!wb_finite(WB_SCALED(k_net, v_ref) + WB_SCALED(k_net, v_out) + WB_SCALED(k_net, v_pv))) {{
        st->fault = 1u;
        return st->u;
    }}
    (void)v_out; /* used only by some of the optional parts */
    (void)v_pv;
    dt = WB_DT(now, st->t);
    st->t = now;
    g_meas = m->irradiance_W_m2;
    t_meas = m->temperature_C;
    (void)g_meas;
    (void)t_meas;
#if HAS_INTERLOCK
    if (!st->armed) {{
#if FOLLOW_ILK
        threshold = ILK_FRACTION * wb_vmp(g_meas, t_meas);
#else
        threshold = ILK_V;
#endif
        if (v_pv >= threshold && v_out >= {lit(0.9)} * v_pv) {{
            st->armed = 1;
        }} else {{
            st->u = D_MIN;
#if HAS_CHARGE
            st->c_t = now; /* ChargeLoop.hold */
#endif
#if HAS_DV
            st->vprev = v_out;
#endif
            return st->u;
        }}
    }}
#endif
#if HAS_CHARGE
    if (st->c_active) {{
        if (c_step(st, now, v_ref, v_out, v_pv, g_meas, t_meas, &dc)) {{
            st->u = dc;
            track_guard(st, dc, v_pv); /* the guard's cap meets the applied duty at the hand-over */
#if HAS_DV
            st->vprev = v_out;
#endif
            return st->u;
        }}
    }}
#endif
    r = v_ref;
#if HAS_RAMP /* the hand-over ramp */
    if (!st->ramped) {{
        if (!st->r_valid) {{
            st->r = wb_min(v_out, v_ref);
            st->r_valid = 1;
        }} else {{
            st->r = wb_min(v_ref, st->r + RAMP * dt);
        }}
        if (st->r >= v_ref) {{
            st->ramped = 1;
        }} else {{
            r = st->r;
        }}
    }}
#endif
    if (!network(WB_SCALED(k_net, r), WB_SCALED(k_net, v_out), WB_SCALED(k_net, v_pv), &u)) {{
        st->fault = 1u;
        return st->u;
    }}
    cap = D_MAX;
    floor = D_MIN;
#if HAS_OV /* the conversion-ratio governor */
    if (v_pv > {z} && WB_FABS(v_out - v_ref) > OV_V) {{
        if (v_out > v_ref) {{
            cap = wb_min(cap, wb_ideal_duty(v_ref / v_pv));
        }} else {{
            floor = wb_ideal_duty(v_ref / v_pv);
        }}
    }}
#endif
#if HAS_CAP
    cap = wb_min(cap, c_cap(st, now, v_out, v_pv, st->capped, g_meas, t_meas));
#endif
#if HAS_GUARD
    eg = v_pv - G_VMIN;
    st->ig += G_KI * dt * eg + (dt > {z} ? dt / wb_max(G_TT, dt) : {z}) * (st->u - st->ug);
    st->ug = G_KP * eg + st->ig;
    cap = wb_min(cap, st->ug);
#endif
#if HAS_DV /* the filtered derivative of the measured output: the residual derivative, the approach test */
    if (dt > {z}) {{
        a = dt / (TF_R + dt);
        st->dv += a * ((v_out - st->vprev) / dt - st->dv);
#if HAS_KD
        u -= wb_min(wb_max(KD_R * st->dv, NEG_Z_MAX), Z_MAX);
#endif
    }}
    st->vprev = v_out;
#endif
#if HAS_KP /* the residual proportional term */
    u += KP_R * wb_min(wb_max(r - v_out, NEG_E_BAND), E_BAND);
#endif
    held = 0; /* the integrator held by the cap */
#if HAS_KI
    e = r - v_out;
    if (WB_FABS(e) <= E_BAND
#if HAS_APPROACH /* resting while the output approaches the reference on its own */
        && !(e * st->dv > {z} && WB_FABS(st->dv) * APPROACH_S > WB_FABS(e) + APPROACH_NOISE)
#endif
        ) {{
        zz = wb_min(wb_max(st->z + KI * e * dt, NEG_Z_MAX), Z_MAX);
        d = u + zz;
        held = (d > cap && e > {z}) ? 1 : 0;
        if (!(held || (d < D_MIN && e < {z}))) {{
            st->z = zz;
        }}
    }}
    u += st->z;
#else
    (void)dt;
#endif
    u = wb_max(u, wb_min(floor, cap)); /* the governor's floor, never above the caps */
    st->capped = (u >= cap || held) ? 1 : 0;
    st->u = wb_min(wb_max(wb_min(u, cap), D_MIN), D_MAX);
    return st->u;
}}
"""
    src = (prelude(p, precision, f_sw_hz, st is not None or ctrl.overvoltage_V is not None) + (mpp_table(ctrl.mpp, precision) if need_mpp else "")
           + _network_c(ctrl.net, precision) + body)
    state = ["wb_time_t t;", "uint32_t tick;", "uint32_t calls;", "int started;", "unsigned fault;",
             "int armed;", "int capped;", "wb_real_t z;", "wb_real_t u;"]
    if st is not None:
        state += ["int c_active;", "wb_real_t c_z;", "wb_time_t c_t;"]
    if getattr(ctrl, "ramp_V_per_s", None) is not None:
        state += ["wb_real_t r;", "int r_valid;", "int ramped;"]
    if has_dv:
        state += ["wb_real_t dv;", "wb_real_t vprev;"]
    if gd is not None:
        state += ["wb_real_t ig;", "wb_real_t ug;"]
    limits = {"D_MIN": (ctrl.d_min, "-", "lowest duty"), "D_MAX": (ctrl.d_max, "-", "highest duty"),
              "INITIAL_DUTY": (ctrl.initial_duty, "-", "duty before the first output"),
              "KI": (ctrl.ki, "1/(V s)", "residual integrator gain"), "Z_MAX": (ctrl.z_max, "-", "integrator authority"),
              "E_BAND": (ctrl.e_band, "V", "error band of the integrator")}
    if getattr(ctrl, "ramp_V_per_s", None) is not None:
        limits["RAMP_V_PER_S"] = (ctrl.ramp_V_per_s, "V/s", "rate of the reference the network sees after the hand-over")
    if kp_r > 0.0:
        limits["KP_RESIDUAL"] = (kp_r, "1/V", "residual proportional gain")
    if kd_r > 0.0:
        limits["KD_RESIDUAL"] = (kd_r, "s/V", "residual derivative gain on the output")
        limits["TF_RESIDUAL_S"] = (ctrl.tf_residual_s, "s", "filter time constant of the residual derivative")
    if approach is not None:
        limits["APPROACH_S"] = (approach, "s", "the integrator rests while the output approaches faster than |e| / this")
    if ctrl.overvoltage_V is not None:
        limits["OVERVOLTAGE_V"] = (ctrl.overvoltage_V, "V", "distance from the reference beyond which the governor acts")
    if st is not None:
        limits["HANDOVER_V"] = (st.handover_V, "V", "charge mode hands over this far below the reference")
    return src, limits, state
