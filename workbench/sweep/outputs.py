"""The sweep's comparison: ``sweep.json``, ``sweep.md`` and ``sweep.png`` from the variants' results.

:func:`write_outputs` writes ``DIR/sweep.json`` (every number: a :class:`SweepRecord` whose rows
are :class:`SweepRow`, a variant's result with its swept values), ``DIR/sweep.md`` (the
comparison table, one row per variant, every number read from the record) and ``DIR/sweep.png``
(the key metrics against the swept values).  The sweep rewrites them as each variant finishes,
so an interrupted sweep leaves the table of what it finished.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..core.io import atomic_savefig, atomic_write_json, atomic_write_text
from .metrics import NOMINAL_RUN_S, NOMINAL_WINDOW_S, PAPER_SCENARIOS
from .spec import SWEEP_FILE, CheckedSweep
from .variant import VariantResult

if TYPE_CHECKING:
    from ..model.plant import ConverterParams
    from .grid import SweepGrid, SweptValue

__all__ = ["SweepRow", "SweepRecord", "one_line", "write_outputs"]


@dataclass(frozen=True)
class SweepRow:
    """A row of ``sweep.json``: a variant's outcome with its swept values.

    Attributes
    ----------
    result : VariantResult
    values : dict
        ``{parameter: SweptValue}`` (:meth:`workbench.sweep.grid.SweepGrid.swept_values`).
    """

    result: VariantResult
    values: dict[str, SweptValue]

    def to_dict(self) -> dict:
        """The result's JSON with ``values`` and ``requirements_held`` after it."""
        return {**self.result.to_dict(), "values": {name: v.to_dict() for name, v in self.values.items()},
                "requirements_held": self.result.requirements_held}


@dataclass(frozen=True)
class SweepRecord:
    """``sweep.json``: what the sweep ran, its status and its rows.

    Attributes
    ----------
    grid : SweepGrid
    base_plant : str
        The base plant's description (:func:`workbench.model.fingerprint.plant_description`).
    base_converter_file : str
        The converter file the variants edit.
    base_converter : ConverterParams
        The base converter.
    steps : str
    fast : bool
    requirements_file : str or None
        The requirements file asked for (None: the shipped one).
    variants : tuple of str
        Every variant's name, in the grid's order.
    status : str
        ``running``, ``done``, ``interrupted`` or ``stopped by an error``.
    rows : tuple of SweepRow
        The finished variants, in the grid's order.
    pending : tuple of str or None
        The variants not finished (None: not recorded, in the record written before any runs).
    elapsed_s : float or None
        The sweep's run time [s] (None while it runs).
    """

    grid: SweepGrid
    base_plant: str
    base_converter_file: str
    base_converter: ConverterParams
    steps: str
    fast: bool
    requirements_file: str | None
    variants: tuple[str, ...]
    status: str = "running"
    rows: tuple[SweepRow, ...] = ()
    pending: tuple[str, ...] | None = None
    elapsed_s: float | None = None

    def to_dict(self) -> dict:
        """The JSON of ``sweep.json``."""
        d = {"generated_by": "workbench sweep", "grid": self.grid.to_dict(), "base_plant": self.base_plant,
             "base_converter_file": self.base_converter_file, "base_converter": self.base_converter.to_dict(),
             "steps": self.steps, "fast": self.fast, "requirements_file": self.requirements_file,
             "variants": list(self.variants)}
        if self.elapsed_s is not None:
            d["elapsed_s"] = self.elapsed_s
        d.update(status=self.status, rows=[r.to_dict() for r in self.rows])
        if self.pending is not None:
            d["pending"] = list(self.pending)
        return d


def one_line(result: VariantResult) -> str:
    """A variant's result in one line (its log line when it finishes)."""
    if not result.ok:
        return f"failed: {result.error}"
    m = result.metrics
    ts = m.scenarios.worst_settling_s
    return (f"PM {_fmt(m.pid.worst_phase_margin_deg)} deg, GM {_fmt(m.pid.worst_gain_margin_db)} dB, "
            f"Ms {_fmt(m.pid.worst_ms, 1.0, '{:.2f}')}, settling "
            + ("not settled" if ts is None else f"{ts * 1e3:.1f} ms")
            + f", efficiency {_fmt(m.nominal.efficiency_switched, 100.0, '{:.2f}')} %"
            + (", requirements held" if result.requirements_held else ", requirements NOT held"))


def _count(params) -> str:
    n = math.prod(len(p.values) for p in params)
    return f"{' x '.join(str(len(p.values)) for p in params)} = {n}" if len(params) > 1 else str(n)


def _fmt(x, scale=1.0, f="{:.1f}") -> str:
    return "–" if x is None else f.format(x * scale)


def _markdown(record: SweepRecord, chk: CheckedSweep, rows: dict[str, VariantResult]) -> str:
    grid = chk.grid
    params = grid.parameters
    base = chk.base.converter
    status = record.status
    n_ok = sum(1 for r in rows.values() if r.status == "ok")
    n_fail = sum(1 for r in rows.values() if r.status == "failed")
    steps = {"pid": "the PID designed over the envelope, the paper's scenarios with it and the nominal point",
             "full": "the whole study, then the paper's scenarios with its PID and the nominal point"}[record.steps]
    lines = ["# Converter sweep", "",
             f"Generated by `workbench sweep` from `{grid.path}` (SHA-256 {grid.sha256[:12]}): base plant "
             f"{record.base_plant}, {_count(params)} variant{'s' if len(chk.variants) > 1 else ''} of "
             f"converter `{Path(record.base_converter_file).stem}`; steps `{record.steps}`"
             f"{' (fast: toy sizes)' if record.fast else ''}: {steps}. "
             f"Every number is read from `sweep.json`, computed by the runs in `variants/`.", ""]
    if grid.description:
        lines += [grid.description, ""]
    if status != "done":
        lines += [f"**Sweep {status}**: {len(rows)} of {len(chk.variants)} variants finished; a rerun of the same command "
                  "resumes it.", ""]
    head = ["variant"] + [p.axis for p in params] + [
        "PID kp [1/V] / ki [1/(V s)]", "worst PM [deg]", "worst GM [dB]", "worst Ms", "margin spec",
        "worst settling [ms] (where)", "worst overshoot [%]", "scenario requirements",
        "efficiency, switched [%]", "v_out ripple [V]", "requirements held"]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 2) + [":---:"]) + "|"]
    for var in chk.variants:
        r = rows.get(var.name)
        vals = [f"{p.values[k]:g}" for p, k in zip(params, var.index)]
        is_base = all(math.isclose(getattr(base, n), v, rel_tol=1e-12) for n, v in var.values.items())
        name = f"`{var.name}`" + (" (base)" if is_base else "") + (" (study incomplete)" if r and r.study_error else "")
        if r is None:
            lines.append("| " + " | ".join([name] + vals + ["pending"] + [""] * (len(head) - len(vals) - 2)) + " |")
            continue
        if not r.ok:
            lines.append("| " + " | ".join([name] + vals + [f"failed: {r.error}"]
                                            + [""] * (len(head) - len(vals) - 3) + ["no"]) + " |")
            continue
        pid, scn, nom = r.metrics.pid, r.metrics.scenarios, r.metrics.nominal
        ts = scn.worst_settling_s
        sett = ("not settled" if ts is None else f"{ts * 1e3:.1f}") + f" ({scn.worst_settling_at})"
        req = "held" if scn.requirements_held else ("violated: " + ", ".join(f"{k} x{n}" for k, n in scn.violations.items())
                                                   + f" (worst {scn.worst_margin_at})")
        lines.append("| " + " | ".join([name] + vals + [
            f"{pid.gains.kp:.4g} / {pid.gains.ki:.4g}", _fmt(pid.worst_phase_margin_deg),
            _fmt(pid.worst_gain_margin_db), _fmt(pid.worst_ms, 1.0, "{:.3f}"), "met" if pid.spec_met else "NOT met",
            sett, _fmt(scn.worst_overshoot_pct, 1.0, "{:.2f}"), req,
            _fmt(nom.efficiency_switched, 100.0, "{:.2f}"), _fmt(nom.v_out_ripple_pp_V, 1.0, "{:.3f}"),
            "yes" if r.requirements_held else "no"]) + " |")
    lines += [""]
    ok = [r for r in rows.values() if r.ok]
    if ok:
        lines += _explanations(record, ok[0])
        lines += ["## Nominal point and plant", "",
                  "| variant | efficiency, averaged model [%] | efficiency, switched [%] | i_L1 ripple [A] | "
                  "resonance [Hz] (damping) | RHP zero [Hz] | slowest crossover [Hz] | time [s] |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for var in chk.variants:
            r = rows.get(var.name)
            if not r or not r.ok:
                continue
            n = r.metrics.nominal
            res = "–" if n.resonance_hz is None else f"{n.resonance_hz:.1f} ({n.resonance_damping:.3f})"
            lines.append(f"| `{var.name}` | {_fmt(n.efficiency_averaged, 100.0, '{:.2f}')} | "
                         f"{_fmt(n.efficiency_switched, 100.0, '{:.2f}')} | {_fmt(n.i_L1_ripple_pp_A, 1.0, '{:.3f}')} | "
                         f"{res} | {_fmt(n.rhp_zero_hz, 1.0, '{:.0f}')} | {_fmt(r.metrics.pid.slowest_crossover_hz)} | "
                         f"{r.elapsed_s:.0f} |")
        lines += [""]
        fals = [(var.name, rows[var.name].falsify) for var in chk.variants
                if var.name in rows and rows[var.name].falsify]
        if fals:
            lines += ["## Envelope searches of the studies", "",
                      "| variant | controller | cases | cases violating a requirement | worst margin |", "|---|---|---:|---:|---:|"]
            for name, f in fals:
                for ctrl, s in f.items():
                    lines.append(f"| `{name}` | {ctrl} | {s.cases} | {s.cases_with_violation} | "
                                 f"{_fmt(s.worst_margin, 1.0, '{:.3f}')} |")
            lines += [""]
    if n_fail:
        lines += [f"{n_fail} variant(s) failed; the reason is in the table and in `variants/NAME/sweep/result.json`; "
                  "a rerun runs them again.", ""]
    for var in chk.variants:
        err = rows[var.name].study_error if var.name in rows else None
        if err:
            lines += [f"`{var.name}`: the study stopped ({err}); its PID columns are from the study's PID design, "
                      "which had finished.", ""]
    lines += [f"{n_ok} of {len(chk.variants)} variants finished"
              + (f"; the sweep took {record.elapsed_s:.0f} s (this run)." if record.elapsed_s is not None else "."), ""]
    return "\n".join(lines)


def _explanations(record: SweepRecord, r0: VariantResult) -> list[str]:
    """What the columns are, with the first finished variant's specification, requirements and nominal point."""
    spec = r0.metrics.pid.spec
    nom = r0.metrics.nominal
    req = r0.metrics.scenarios.requirements
    return ["## What the columns are", "",
            f"* **worst PM / GM / Ms**: the smallest phase margin, the smallest gain margin (both directions) and the "
            f"largest peak sensitivity of the variant's PID over its design and validation grids "
            f"(`variants/NAME/{'pid/margins.json' if record.steps == 'full' else 'sweep/pid_margins.json'}`; "
            f"{r0.metrics.pid.n_points} points for the first variant); **margin spec**: PM >= {spec.pm_min_deg:g} deg, "
            f"GM >= {spec.gm_min_db:g} dB, Ms <= {spec.ms_max:g}"
            + (f", Mt <= {spec.mt_max:g}" if spec.mt_max is not None else "") + " and every loop stable.",
            "* **worst settling, worst overshoot**: over every feasible segment of the paper's scenarios "
            f"({', '.join(PAPER_SCENARIOS)}; the first segment is the start-up from discharged capacitors) with the "
            "variant's PID on the switched simulation.",
            "* **scenario requirements**: every segment judged on the requirements file "
            f"({req.source}: settling within max({req.settling_time_min * 1e3:g} ms, "
            f"{req.settling_time_factor:g} x the change's physical bound), overshoot < {req.overshoot_max * 100:g} %, "
            f"steady-state error < {req.steady_state_error_max * 100:g} %, no PV collapse, the power-limit hold), "
            "as `workbench falsify` judges its cases; the count of violating segments per requirement.",
            f"* **efficiency, switched**: P_out / P_pv at {nom.irradiance_W_m2:g} W/m2, {nom.v_ref_V:g} V, "
            f"{nom.load_ohm:g} ohm, {nom.temperature_C:g} degC with the PID in the loop on the switched "
            f"simulation (device level `{nom.switched.devices if nom.switched else '?'}`), from the periodic steady "
            f"state, over the last {NOMINAL_WINDOW_S * 1e3:g} ms of {NOMINAL_RUN_S * 1e3:g} ms (products of period "
            "averages); **v_out ripple**: the largest peak-to-peak output voltage within one switching period there.",
            "* **requirements held**: the margin spec met and every scenario requirement held.", ""]


def _plot(path: Path, chk: CheckedSweep, rows: dict[str, VariantResult]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    params = chk.grid.parameters
    ix = max(range(len(params)), key=lambda i: (len(params[i].values), -i))  # most values, first on ties
    px = params[ix]
    others = [i for i in range(len(params)) if i != ix]
    ok = [r for r in rows.values() if r.ok]
    spec = ok[0].metrics.pid.spec if ok else None
    req = ok[0].metrics.scenarios.requirements if ok else None
    metrics = (("worst settling [ms]", lambda m: m.scenarios.worst_settling_s, 1e3, None),
               ("worst overshoot [%]", lambda m: m.scenarios.worst_overshoot_pct, 1.0,
                100.0 * req.overshoot_max if req and req.overshoot_max else None),
               ("worst phase margin [deg]", lambda m: m.pid.worst_phase_margin_deg, 1.0, spec and spec.pm_min_deg),
               ("worst gain margin [dB]", lambda m: m.pid.worst_gain_margin_db, 1.0, spec and spec.gm_min_db),
               ("worst Ms", lambda m: m.pid.worst_ms, 1.0, spec and spec.ms_max),
               ("efficiency at the nominal point, switched [%]", lambda m: m.nominal.efficiency_switched, 100.0, None))
    fig, axs = plt.subplots(2, 3, figsize=(14, 7.5))
    groups: dict[tuple, list] = {}
    for var in chk.variants:
        groups.setdefault(tuple(var.index[i] for i in others), []).append(var)
    xs = np.array(px.values)
    logx = bool(np.all(xs > 0) and xs.max() / xs.min() > 3.0)
    for key, members in groups.items():
        label = ", ".join(params[i].label(k) for i, k in zip(others, key)) or None
        members = sorted(members, key=lambda v: v.index[ix])
        done = [(v, rows[v.name]) for v in members if v.name in rows and rows[v.name].ok]
        for ax, (_title, f, scale, _limit) in zip(axs.ravel(), metrics):
            pts = [(px.values[v.index[ix]], f(r.metrics) * scale, r.requirements_held) for v, r in done
                   if f(r.metrics) is not None]
            if not pts:
                continue
            line, = ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", lw=1.2, label=label)
            for x, y, held in pts:
                ax.plot(x, y, "o", color=line.get_color(), mfc=line.get_color() if held else "white", ms=7)
    for ax, (title, _f, _s, limit) in zip(axs.ravel(), metrics):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(px.axis)
        if logx:
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xticks(list(px.values), [f"{v:g}" for v in px.values])  # the swept values themselves
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        if limit is not None:  # the specification's or requirement's limit, in view
            ax.axhline(limit, color="r", lw=0.8, ls="--")
        lo, hi = ax.get_ylim()
        mid, span = 0.5 * (lo + hi), 0.02 * abs(0.5 * (lo + hi))
        if hi - lo < 2 * span:  # a metric the sweep hardly changes is drawn flat, not magnified
            ax.set_ylim(mid - span, mid + span)
        ax.grid(True, which="both", alpha=0.3)
    if others:
        axs[0, 0].legend(fontsize=7)
    fig.suptitle("Converter sweep: each variant with its own PID (filled: requirements held, open: not; dashed: the "
                 "limit); unsettled and failed variants are left out", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=100)
    plt.close(fig)
    return path


def write_outputs(out: Path, record: SweepRecord, chk: CheckedSweep, rows: dict[str, VariantResult], *,
                  plot: bool = True, status: str = "done") -> Path:
    """Write ``sweep.json``, ``sweep.md`` and (with ``plot``) ``sweep.png`` from the variants' results.

    Parameters
    ----------
    out : Path
        The sweep's folder.
    record : SweepRecord
        What the sweep ran (its ``status``, ``rows`` and ``pending`` are set here).
    chk : CheckedSweep
    rows : dict
        ``{variant name: VariantResult}`` of the finished variants.
    plot : bool
        Draw ``sweep.png`` (when a variant finished).
    status : str
        The sweep's status (``running``, ``done``, ``interrupted``, ``stopped by an error``).

    Returns
    -------
    Path
        ``out/sweep.md``.
    """
    ordered = tuple(SweepRow(rows[v.name], chk.grid.swept_values(v)) for v in chk.variants if v.name in rows)
    record = dataclasses.replace(record, status=status, rows=ordered,
                                 pending=tuple(v.name for v in chk.variants if v.name not in rows))
    atomic_write_json(out / SWEEP_FILE, record.to_dict())
    path = atomic_write_text(out / "sweep.md", _markdown(record, chk, rows))
    if plot and any(r.result.ok for r in ordered):
        _plot(out / "sweep.png", chk, rows)
    return path
