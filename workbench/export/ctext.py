"""C text shared by the controller emitters: precision, literals, helpers, time base, the V_mp table.

Every exported controller is one ``.c`` and one ``.h`` file written from a Python template: the
controller's step is mirrored statement by statement from its Python class, with the parameters
(gains, weights, limits, the ``V_mp(G, T)`` table) read from the design at export time and written
as constants.  The pieces every controller shares are here:

* the precision: ``double`` (bit-for-bit the Python controller's arithmetic) or ``float``
  (single-precision constants with an ``f`` suffix and the ``f`` math functions only);
* :func:`literal`: a constant as a C literal that parses back to the same double (Python's
  shortest round-trip ``repr``) or to the nearest float;
* ``wb_min``/``wb_max`` with Python's ``min``/``max`` semantics (the first argument wins a tie, so
  even the sign of a zero is the same);
* the time base: in double precision the controller reads the measurement's time ``t_s`` [s] and
  forms its time steps as the Python controller does (``t - t_prev``); in float precision it
  counts calls (one call per switching period, as a timer interrupt is) and forms
  ``dt = (k - k_prev) T_sw``, because a float time of 1 s has a resolution of 0.06 us, 0.2 % of
  a period;
* ``wb_ideal_duty``: :func:`workbench.model.operating.ideal_duty`, whose ``(2 g + 1) ** 2`` is the C
  library's ``pow`` (kept as a call in double precision);
* :func:`mpp_table`: the :class:`~workbench.controllers.mpp.MppMap` grid and table and its
  bilinear interpolation, as the Python class computes it.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import ParameterError

__all__ = ["PRECISIONS", "literal", "array", "prelude", "mpp_table", "check_known"]

PRECISIONS = ("double", "float")


def literal(x: float, precision: str) -> str:
    """``x`` as a C literal of ``precision`` (``double``: the exact double; ``float``: the nearest float)."""
    x = float(x)
    if not math.isfinite(x):
        raise ParameterError(f"cannot export the non-finite constant {x}")
    if precision == "double":
        s = repr(x)
        return s if ("." in s or "e" in s) else s + ".0"
    f = float(np.float32(x))
    s = f"{f:.9e}"
    return s + "f"


def array(name: str, values, precision: str, ctype: str, per_line: int = 4) -> str:
    """A ``static const`` C array of the values (flattened)."""
    vals = [literal(v, precision) for v in np.asarray(values, dtype=float).ravel()]
    lines = [", ".join(vals[i:i + per_line]) for i in range(0, len(vals), per_line)]
    return f"static const {ctype} {name}[{len(vals)}] = {{\n    " + ",\n    ".join(lines) + "\n};\n"


def prelude(p: str, precision: str, f_sw_hz: float, ideal: bool = False) -> str:
    """Precision macros, Python-like min/max and the time base of the controller with prefix ``p``
    (and ``wb_ideal_duty`` with ``ideal``)."""
    if precision not in PRECISIONS:
        raise ParameterError(f"precision = {precision!r} is unknown; allowed: {', '.join(PRECISIONS)}")
    f = "f" if precision == "float" else ""
    # Python's (2 g + 1) ** 2 calls the C library's pow(), which differs from a * a in about one
    # square of 1200 by an ulp; gcc folds pow(a, 2.0) into a * a, so the double build reads the
    # exponent from a volatile to keep the call.  The float build squares (no bit-equality asked).
    square = "WB_POW(a, wb_two)" if precision == "double" else "a * a"
    ts = literal(1.0 / f_sw_hz, precision)
    if precision == "double":
        time = ("/* time base: the measurement's t_s [s], time steps t - t_prev as in the Python controller */\n"
                "#define WB_TICKS 0\n"
                "#define WB_NOW(st, m) ((m)->t_s)\n#define WB_DT(now, mark) ((now) - (mark))\n")
    else:
        time = ("/* time base: calls counted (one per switching period), dt = (k - k_prev) T_sw */\n"
                "#define WB_TICKS 1\n"
                "#define WB_NOW(st, m) ((st)->tick)\n#define WB_DT(now, mark) ((wb_real)((now) - (mark)) * WB_TS)\n")
    return f"""#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include "{p}.h"

typedef {p}_real_t wb_real;
typedef {p}_time_t wb_time_t;
#define WB_TANH tanh{f}
#define WB_SQRT sqrt{f}
#define WB_POW pow{f}
#define WB_FABS fabs{f}
#define WB_TS {ts}
{time}
/* Python's max(a, b) and min(a, b): the first argument unless the second is strictly beyond it */
static wb_real wb_max(wb_real a, wb_real b) {{ return (b > a) ? b : a; }}
static wb_real wb_min(wb_real a, wb_real b) {{ return (b < a) ? b : a; }}
static int wb_finite(wb_real x) {{ return isfinite(x) ? 1 : 0; }}
#define WB_IDEAL {int(ideal)}
#if WB_IDEAL
{"static const volatile wb_real wb_two = 2.0; /* not folded: pow(a, 2.0) as Python calls it */" if precision == "double" else ""}
/* workbench.model.operating.ideal_duty: the duty of the ideal gain (1 + d) / (1 - d)^2 */
static wb_real wb_ideal_duty(wb_real gain)
{{
    wb_real a;
    if (gain <= {literal(1.0, precision)}) {{
        return {literal(0.0, precision)};
    }}
    a = {literal(2.0, precision)} * gain + {literal(1.0, precision)};
    return (a - WB_SQRT({square} - {literal(4.0, precision)} * gain
                        * (gain - {literal(1.0, precision)}))) / ({literal(2.0, precision)} * gain);
}}
#endif
"""


def mpp_table(mpp, precision: str) -> str:
    """The ``V_mp(G, T)`` grid, table and ``wb_vmp(G, T)`` of an :class:`~workbench.controllers.mpp.MppMap`."""
    lit = lambda x: literal(x, precision)  # noqa: E731
    g, t, tab = np.asarray(mpp._g), np.asarray(mpp._t), np.asarray(mpp._tab)
    ng, nt = g.size, t.size
    return (array("wb_mpp_g", g, precision, "wb_real") + array("wb_mpp_t", t, precision, "wb_real")
            + array("wb_mpp_tab", tab, precision, "wb_real") + f"""
/* workbench.controllers.mpp.MppMap._locate: grid cell and fraction of x (clipped to the grid) */
static void wb_locate(const wb_real *grid, int n, wb_real x, int *lo_out, wb_real *a_out)
{{
    int lo = 0, hi = n - 1, mid;
    if (x <= grid[0]) {{
        *lo_out = 0;
        *a_out = {lit(0.0)};
        return;
    }}
    if (x >= grid[n - 1]) {{
        *lo_out = n - 2;
        *a_out = {lit(1.0)};
        return;
    }}
    while (hi - lo > 1) {{
        mid = (lo + hi) / 2;
        if (grid[mid] <= x) {{
            lo = mid;
        }} else {{
            hi = mid;
        }}
    }}
    *lo_out = lo;
    *a_out = (x - grid[lo]) / (grid[lo + 1] - grid[lo]);
}}

/* workbench.controllers.mpp.MppMap.__call__: V_mp [V] at irradiance g [W/m2] and temperature t [degC] */
static wb_real wb_vmp(wb_real g, wb_real t)
{{
    int i, j;
    wb_real a, b;
    const wb_real *r0, *r1;
    if (!wb_finite(t)) {{
        t = {lit(mpp.t_default_C)};
    }}
    if (!wb_finite(g)) {{
        g = wb_mpp_g[{ng - 1}];
    }}
    wb_locate(wb_mpp_g, {ng}, g, &i, &a);
    wb_locate(wb_mpp_t, {nt}, t, &j, &b);
    r0 = &wb_mpp_tab[i * {nt}];
    r1 = &wb_mpp_tab[(i + 1) * {nt}];
    return (({lit(1.0)} - a) * (({lit(1.0)} - b) * r0[j] + b * r0[j + 1])
            + a * (({lit(1.0)} - b) * r1[j] + b * r1[j + 1]));
}}
""")


def check_known(what: str, obj, known: set) -> None:
    """Refuse to export a parameter set with fields the C mirror does not know.

    A field added to a controller's parameters (a new mode, a new limit) changes its step; the
    emitter must learn it before it can claim to mirror the step, so an unknown field is an error
    rather than silently left out.
    """
    import dataclasses

    names = set(obj) if isinstance(obj, dict) else {f.name for f in dataclasses.fields(obj)}
    unknown = names - known
    if unknown:
        raise ParameterError(f"the C emitter does not know the {what} field(s) {', '.join(sorted(unknown))}; "
                             "update workbench/export to mirror them")
