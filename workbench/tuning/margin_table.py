"""Margins of one controller over a grid of operating points of the envelope.

:func:`envelope_grid` linearises the averaged plant over an irradiance x Vref x load grid (keeping
the feasible points); :func:`margin_table` computes :func:`workbench.tuning.margins.loop_margins` at every
point for a fixed controller, or for a controller whose linearisation depends on the operating
point (an ANN), and :class:`MarginTable` gives the worst case, where it is, and a Markdown table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np

from ..core.errors import ParameterError
from ..model.linear import Linearisation, linearise
from ..model.plant import Plant
from .margins import Margins, MarginSpec, loop_margins

__all__ = ["EnvelopePoint", "envelope_grid", "MarginRow", "MarginTable", "margin_table"]


@dataclass(frozen=True)
class EnvelopePoint:
    """One operating point of the envelope grid.

    Attributes
    ----------
    irradiance_W_m2, v_ref_V : float
        [W/m2], [V].
    load_factor : float
        Load resistance over the plant's nominal load [-].
    load_ohm : float
        Load resistance [ohm].
    lin : Linearisation
        The averaged linearisation there.
    """

    irradiance_W_m2: float
    v_ref_V: float
    load_factor: float
    load_ohm: float
    lin: Linearisation = field(repr=False)

    @property
    def feasible(self) -> bool:
        """Whether ``v_ref`` is reachable there."""
        return bool(self.lin.op.feasible)

    @property
    def label(self) -> str:
        """Short human-readable name."""
        return f"{self.irradiance_W_m2:g} W/m2, {self.v_ref_V:g} V, {self.load_factor:g}x load"

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"irradiance_W_m2": self.irradiance_W_m2, "v_ref_V": self.v_ref_V,
                "load_factor": self.load_factor, "load_ohm": self.load_ohm,
                "feasible": self.feasible, "reason": self.lin.op.reason, "duty": self.lin.op.duty,
                "v_pv_V": self.lin.op.v_pv_V, "dc_gain_V_per_duty": self.lin.dc_gain()}


def _axis(name: str, values, default, unit: str) -> tuple[float, ...]:
    vals = default if values is None else values
    arr = np.atleast_1d(np.asarray(vals, dtype=float))
    if arr.size == 0:
        raise ParameterError(f"the envelope grid is empty: no {name} values given")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ParameterError(f"{name} values must be finite and > 0 ({unit}), got {list(arr)}")
    return tuple(float(v) for v in arr)


def envelope_grid(plant: Plant, irradiances=None, v_refs=None, load_factors=None, *,
                  feasible_only: bool = True) -> tuple[EnvelopePoint, ...]:
    """Linearisations over an irradiance x Vref x load grid.

    Parameters
    ----------
    plant : Plant
    irradiances : array_like, optional
        [W/m2]; default 5 values over the plant's envelope (200-1000 W/m2).
    v_refs : array_like, optional
        [V]; default 4 values over the envelope (150-300 V).
    load_factors : array_like, optional
        Load resistance over nominal [-]; default ``(min, 1, max)`` of the envelope (0.5, 1, 2).
    feasible_only : bool, optional
        Keep only points whose reference is reachable (default True).

    Raises
    ------
    ParameterError
        If an axis is empty or no point of the grid is feasible.
    """
    env = plant.load
    G = _axis("irradiance", irradiances, np.linspace(env.irradiance_min, env.irradiance_max, 5), "W/m2")
    V = _axis("v_ref", v_refs, np.linspace(env.v_ref_min, env.v_ref_max, 4), "V")
    F = _axis("load_factor", load_factors,
              sorted({env.load_factor_min, 1.0, env.load_factor_max}), "1")
    pts, n = [], 0
    for g in G:
        for v in V:
            for f in F:
                n += 1
                R = env.R_load * f
                lin = linearise(plant, g, v, R_load=R)
                if lin.op.feasible or not feasible_only:
                    pts.append(EnvelopePoint(g, v, f, R, lin))
    if not pts:
        raise ParameterError(
            f"the envelope grid has no feasible operating point: all {n} points (irradiance "
            f"{list(G)} W/m2, v_ref {list(V)} V, load factors {list(F)}) are power- or duty-limited")
    return tuple(pts)


@dataclass(frozen=True)
class MarginRow:
    """Margins at one grid point."""

    point: EnvelopePoint
    margins: Margins

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        d = self.point.to_dict()
        d.update({k: v for k, v in self.margins.to_dict().items() if k != "closed_loop_poles"})
        return d


@dataclass(frozen=True)
class MarginTable:
    """Margins of one controller over an envelope grid."""

    rows: tuple

    def worst(self) -> dict:
        """Worst phase margin, gain margin, peak sensitivity and delay margin, and where."""
        pm = min(self.rows, key=lambda r: r.margins.pm_deg)
        gm = min(self.rows, key=lambda r: abs(r.margins.gm_db))
        ms = max(self.rows, key=lambda r: r.margins.ms)
        dm = min(self.rows, key=lambda r: r.margins.delay_margin_s)
        mt = max(self.rows, key=lambda r: r.margins.mt)
        return {
            "worst_phase_margin_deg": pm.margins.pm_deg, "worst_phase_margin_at": pm.point.label,
            "worst_gain_margin_db": gm.margins.gm_db, "worst_gain_margin_at": gm.point.label,
            "worst_ms": ms.margins.ms, "worst_ms_at": ms.point.label,
            "worst_mt": mt.margins.mt, "worst_mt_at": mt.point.label,
            "worst_delay_margin_s": dm.margins.delay_margin_s, "worst_delay_margin_at": dm.point.label,
            "all_stable": all(r.margins.stable for r in self.rows),
            "slowest_crossover_rad_s": min(r.margins.w_gc_low_rad_s for r in self.rows),
            "n_points": len(self.rows),
        }

    def violations(self, spec: MarginSpec) -> list[str]:
        """Every failed requirement, prefixed by the grid point."""
        return [f"{r.point.label}: {v}" for r in self.rows for v in r.margins.violations(spec)]

    def to_dict(self) -> dict:
        """JSON-ready dict: the rows and the worst case."""
        return {"worst": self.worst(), "rows": [r.to_dict() for r in self.rows]}

    def to_markdown(self, spec: MarginSpec | None = None) -> str:
        """The table as Markdown (one line per grid point)."""
        head = ("| G [W/m2] | Vref [V] | load [x] | DC gain [V/duty] | PM [deg] | f_gc [Hz] | "
                "GM [dB] | f_pc [Hz] | Ms | Mt | delay margin [periods] | slowest CL pole tau [ms] | "
                "least-damped CL pole zeta @ f [Hz] | stable |" + (" spec |" if spec else ""))
        lines = [head, "|" + "|".join(["---:"] * (14 + (1 if spec else 0))) + "|"]
        f = lambda x, p=2: "inf" if math.isinf(x) else ("-" if math.isnan(x) else f"{x:.{p}f}")  # noqa: E731
        for r in self.rows:
            m, pt = r.margins, r.point
            poles = m.pole_summary()
            damp = ("-" if math.isnan(poles["least_damping"]) else
                    f"{poles['least_damping']:.3f} @ {poles['least_damping_hz']:.0f}")
            cells = [f"{pt.irradiance_W_m2:g}", f"{pt.v_ref_V:g}", f"{pt.load_factor:g}",
                     f"{pt.lin.dc_gain():.0f}", f(m.pm_deg, 1), f(m.w_gc_rad_s / (2 * math.pi), 1),
                     f(m.gm_db, 1), f(m.w_pc_rad_s / (2 * math.pi), 0), f(m.ms, 3), f(m.mt, 3),
                     f(m.delay_margin_periods, 1), f(poles["slowest_tau_s"] * 1e3, 2), damp,
                     "yes" if m.stable else "**no**"]
            if spec:
                cells.append("ok" if not m.violations(spec) else "**fails**")
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"


def margin_table(grid, controller, *, f_sw_hz: float, periods_per_sample: int = 1,
                 delay_periods: int = 1, omega=None) -> MarginTable:
    """Margins of a controller at every point of an envelope grid.

    Parameters
    ----------
    grid : sequence of EnvelopePoint
        From :func:`envelope_grid`.
    controller : control.LTI, tuple, object or callable
        The same controller at every point: an LTI ``c_e``, a tuple ``(c_e, c_pv)`` or an object
        with ``loop_transfer_functions()``; or a callable ``controller(point) -> (c_e, c_pv)`` for
        a controller whose linearisation depends on the operating point (an ANN).
    f_sw_hz, periods_per_sample, delay_periods, omega
        See :func:`loop_margins`.
    """
    grid = tuple(grid)
    if not grid:
        raise ParameterError("the envelope grid is empty")
    rows = []
    for pt in grid:
        c = controller(pt) if (callable(controller) and not isinstance(controller, control.LTI)
                               and not hasattr(controller, "loop_transfer_functions")) else controller
        c_e, c_pv = (c if isinstance(c, tuple) else (c, None))
        m = loop_margins(pt.lin, c_e, c_pv, f_sw_hz=f_sw_hz, periods_per_sample=periods_per_sample,
                         delay_periods=delay_periods, omega=omega)
        rows.append(MarginRow(pt, m))
    return MarginTable(tuple(rows))
