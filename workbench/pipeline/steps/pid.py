"""PID design study: optimised PID over the envelope, its independent check, the baseline, the trade-off.

Writes ``workbench/data/designs/pid_gains.json`` (the gains the ``pid`` and ``baseline-pid`` controllers read) and
``reports/pid/``: ``margins.json`` and ``margins.md`` (independent margins at every design-grid point,
the validation grid's worst case, the guard and the baseline), ``bode_corners.png`` (loop gain at
the envelope's corner points), ``step_responses.png`` and ``steps.json`` (closed-loop reference steps
on the averaged model: the linear sampled loop and the discrete PID on the nonlinear averaged plant),
``tradeoff.json``/``tradeoff.png`` (achievable speed versus the margin spec), ``switched.json`` and
``switched_<scenario>.png`` (the paper's scenarios on the switched simulation) and ``summary.md``
(every number read from those JSON files).

Run: ``python -m workbench.pipeline.steps.pid [--spec workbench/data/designs/pid_spec.toml] [--out reports/pid] [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from workbench.controllers.pid import DiscretePID, PIDGains, designed_pid, gains_file, pid_feedback_tf
from workbench.core.io import atomic_savefig, atomic_write_json, atomic_write_text
from workbench.core.paths import designs_dir, reports_dir
from workbench.model.plant import load_plant
from workbench.pipeline.steps._command import run_command
from workbench.sim.averaged_loop import simulate_averaged
from workbench.sim.metrics import segment_metrics
from workbench.sim.profiles import Profile
from workbench.tuning.gains_file import write_gains_file
from workbench.tuning.margin_table import margin_table
from workbench.tuning.margins import MarginSpec, loop_model
from workbench.tuning.pid_design import (
    PIDSpec,
    amigo_baseline,
    design_guard,
    design_pid,
    linear_step_response,
    load_spec,
    tradeoff,
)

log = logging.getLogger(__name__)

STEP_V = 5.0  # reference step of the averaged-model responses [V]


def _info(msg: str) -> None:
    log.info("%s", msg)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def corner_points(rows):
    """Design-grid rows at the envelope's extremes: min/max of irradiance, Vref and load (feasible)."""
    pts = [r.point for r in rows]
    G = sorted({p.irradiance_W_m2 for p in pts})
    V = sorted({p.v_ref_V for p in pts})
    F = sorted({p.load_factor for p in pts})
    out = []
    for g in (G[0], G[-1]):
        for v in (V[0], V[-1]):
            for f in (F[0], F[-1]):
                out += [r for r in rows if (r.point.irradiance_W_m2, r.point.v_ref_V, r.point.load_factor) == (g, v, f)]
    nominal = [r for r in rows if (r.point.irradiance_W_m2, r.point.v_ref_V, r.point.load_factor) == (1000.0, 250.0, 1.0)]
    return nominal + out


def bode_figure(rows, gains: PIDGains, baseline: PIDGains, f_sw: float, path: Path):
    plt = _plt()
    dt = gains.periods_per_sample / f_sw
    w = np.logspace(0, np.log10(np.pi / dt), 1500)
    fig, axs = plt.subplots(2, 2, sharex=True, figsize=(12, 7.5))
    for col, (g, name) in enumerate(((gains, "optimised PID"), (baseline, "AMIGO PI baseline"))):
        c = pid_feedback_tf(g, dt)
        for r in rows:
            L = loop_model(r.point.lin, c, f_sw_hz=f_sw, periods_per_sample=g.periods_per_sample).return_ratio(w)
            axs[0, col].semilogx(w / (2 * np.pi), 20 * np.log10(np.abs(L)), lw=1, label=r.point.label)
            axs[1, col].semilogx(w / (2 * np.pi), np.degrees(np.unwrap(np.angle(L))), lw=1)
        axs[0, col].axhline(0, color="k", lw=0.6)
        axs[1, col].axhline(-180, color="k", lw=0.6)
        axs[0, col].set_title(f"loop gain L = C P (broken at the duty), {name}")
        axs[1, col].set_xlabel("frequency [Hz]")
    axs[0, 0].set_ylabel("|L| [dB]")
    axs[1, 0].set_ylabel("phase [deg]")
    axs[0, 0].legend(fontsize=7)
    for a in axs.ravel():
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


def step_study(plant, rows, gains: PIDGains, baseline: PIDGains, path_png: Path) -> list[dict]:
    """Reference steps of STEP_V at the corner points: linear sampled loop vs discrete PID on the averaged plant."""
    plt = _plt()
    c = plant.converter
    out = []
    fig, axs = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, (g, name, t_end) in zip(axs, ((gains, "optimised PID", 0.04), (baseline, "AMIGO PI baseline", 0.4))):
        g = replace(g, slew_V_per_s=None, slew_up_V_per_s=None)  # the linear design, without the reference limiter
        for r in rows:
            lin = r.point.lin
            t, y, _u = linear_step_response(lin, g, c.f_sw, step_V=STEP_V, t_end=t_end)
            pid = DiscretePID(g, f_sw_hz=c.f_sw, d_min=c.d_min, d_max=c.d_max)
            t0 = 0.002
            run = simulate_averaged(plant.with_load(r.point.load_ohm), pid, t_end=t0 + t_end + 3 * c.t_sw,
                                    irradiance=r.point.irradiance_W_m2,
                                    v_ref=Profile.steps(r.point.v_ref_V, [(t0, r.point.v_ref_V + STEP_V)]),
                                    x0=lin.op.x, duty0=lin.op.duty)
            k0 = int(round(t0 * c.f_sw))
            dv = run.v_out_V[k0:k0 + t.size] - lin.op.v_out_V
            m = segment_metrics(t, lin.op.v_out_V + dv, t_start=0.0, t_end=float(t[-1]),
                                v_ref=r.point.v_ref_V + STEP_V, min_dwell_s=min(0.005, t_end / 4),
                                band=0.02 * STEP_V / (r.point.v_ref_V + STEP_V))
            out.append({"controller": name, "point": r.point.label, "step_V": STEP_V,
                        "max_abs_diff_linear_vs_averaged_V": float(np.max(np.abs(dv - y))),
                        "settling_2pct_of_step_s": m.settling_time_s, "overshoot_pct_of_step": 100 * m.overshoot_V / STEP_V})
            line, = ax.plot(t * 1e3, dv / STEP_V, lw=1.2, label=r.point.label)
            ax.plot(t * 1e3, y / STEP_V, "--", lw=0.8, color=line.get_color())
        ax.set_title(f"{name}: {STEP_V:g} V reference step\n(solid: discrete PID on the averaged model, dashed: linear loop)",
                     fontsize=10)
        ax.set_xlabel("time [ms]")
        ax.grid(True, alpha=0.3)
    axs[0].set_ylabel("v_out deviation / step [-]")
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    atomic_savefig(fig, path_png, dpi=110)
    plt.close(fig)
    return out


def tradeoff_study(plant, spec: PIDSpec, grid, out: Path, quick: bool, workers: int = 1, scheduler=None) -> dict:
    m0 = spec.margins
    pms = [35.0, 45.0, 55.0, 65.0] if quick else [30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0, 65.0, 70.0]
    mss = [1.4, 1.7, 2.0] if quick else [1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 2.0]
    mts = [1.1, 1.3, None] if quick else [1.05, 1.1, 1.2, 1.3, 1.4, 1.5, None]
    s1 = replace(spec, derivative_filter_samples=(1.0,))
    fam = {"pid_vs_pm": (s1, [MarginSpec(p, m0.gm_min_db, m0.ms_max, m0.mt_max) for p in pms], "pm_min_deg"),
           "pid_vs_ms": (s1, [MarginSpec(m0.pm_min_deg, m0.gm_min_db, m, m0.mt_max) for m in mss], "ms_max"),
           "pid_vs_mt": (s1, [MarginSpec(m0.pm_min_deg, m0.gm_min_db, m0.ms_max, m) for m in mts], "mt_max"),
           "pi_vs_ms": (replace(spec, structure="pi"),
                        [MarginSpec(m0.pm_min_deg, m0.gm_min_db, m, m0.mt_max) for m in mss], "ms_max")}
    memo: dict = {}  # the nominal spec is in three families: designed once
    res = {k: tradeoff(plant, s, specs, grid=grid, progress=_info, memo=memo, workers=workers, scheduler=scheduler)
           for k, (s, specs, _) in fam.items()}
    atomic_write_json(out / "tradeoff.json", res)
    plt = _plt()
    fig, axs = plt.subplots(1, 3, figsize=(15, 4.5))
    panels = ((axs[0], ("pid_vs_pm",), "phase-margin spec [deg]"), (axs[1], ("pid_vs_ms", "pi_vs_ms"), "Ms spec"),
              (axs[2], ("pid_vs_mt",), "Mt spec (rightmost: none)"))
    for ax, keys, xlabel in panels:
        for key in keys:
            xkey = fam[key][2]
            rows = [r for r in res[key] if not r["infeasible"] and r["settling_time_nominal_s"] is not None]
            x = [r["spec"][xkey] if r["spec"][xkey] is not None else 1.7 for r in rows]
            name = key.split("_")[0].upper()
            ax.semilogy(x, [1e3 * r["settling_time_nominal_s"] for r in rows], "o-", label=f"{name}: 2 % settling, 1 V step")
            ax.semilogy(x, [1e3 * 4.0 / r["slowest_crossover_rad_s"] for r in rows], "s--", label=f"{name}: 4 / slowest crossover")
        ax.axhline(50.0, color="r", lw=1, label="50 ms target")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("time [ms]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Achievable speed vs margin spec (other margins at the spec values; linear sampled loop, "
                 "1000 W/m2, 250 V)")
    fig.tight_layout()
    atomic_savefig(fig, out / "tradeoff.png", dpi=110)
    plt.close(fig)
    return res


def _baseline_with_guard(plant, gains_path: Path):
    """The baseline PI with the optimised PID's PV-voltage guard: separates tuning from anti-windup."""
    from workbench.controllers.pid import PVGuard, baseline_pid, guard_mpp

    guard = PVGuard(**json.loads(Path(gains_path).read_text())["pid"]["pv_guard"])
    base = baseline_pid(plant, path=gains_path)
    c = plant.converter
    return DiscretePID(base.gains, f_sw_hz=c.f_sw, d_min=c.d_min, d_max=c.d_max, guard=guard, duty0=base.initial_duty,
                       mpp=guard_mpp(plant, guard))


def switched_study(plant, gains_path: Path, out: Path, scenarios) -> list[dict]:
    from workbench.controllers.pid import baseline_pid
    from workbench.study.verify import verify

    plt = _plt()
    rows = []
    for scn in scenarios:
        fig, axs = plt.subplots(3, 1, sharex=True, figsize=(10, 8))
        for name, ctl in (("pid", designed_pid(plant, path=gains_path)),
                          ("baseline-pid", baseline_pid(plant, path=gains_path)),
                          ("baseline-pid+guard", _baseline_with_guard(plant, gains_path))):
            v = verify(plant, scn, ctl, controller_name=name)
            p = v.result.period
            for s in v.segments:
                d = s.to_dict()
                d.update({"scenario": scn, "controller": name})
                rows.append(d)
            axs[0].plot(p.t_s, p.v_out_V, lw=1, label=name)
            axs[1].plot(p.t_s, p.duty, lw=0.8)
            axs[2].plot(p.t_s, p.v_pv_V, lw=0.8)
            _info(f"switched {scn} {name}: {v.wall_s:.1f} s")
        axs[0].plot(p.t_s, p.v_ref_V, "k:", lw=0.8, label="v_ref")
        for a, lab in zip(axs, ("v_out [V]", "duty [-]", "v_pv [V]")):
            a.set_ylabel(lab)
            a.grid(True, alpha=0.3)
        axs[0].legend(fontsize=8)
        axs[2].set_xlabel("time [s]")
        axs[0].set_title(f"scenario {scn} on the switched simulation (period averages)")
        fig.tight_layout()
        atomic_savefig(fig, out / f"switched_{scn}.png", dpi=100)
        plt.close(fig)
    atomic_write_json(out / "switched.json", rows)
    return rows


def summary_md(out: Path) -> str:
    m = json.loads((out / "margins.json").read_text())
    g = m["pid"]["gains"]
    w, wv, b = m["pid"]["worst"], m["pid"].get("validation_worst"), m["baseline"]["worst"]
    lines = ["# PID design over the envelope", "",
             "Generated by `workbench/pipeline/steps/pid.py`; every number is read from the JSON files beside this one.", "",
             f"Spec: PM >= {m['spec']['margins']['pm_min_deg']:g} deg, |GM| >= {m['spec']['margins']['gm_min_db']:g} dB, "
             f"Ms <= {m['spec']['margins']['ms_max']:g}, Mt <= {m['spec']['margins']['mt_max']} at every feasible grid "
             "point; loop broken at the duty, exact ZOH and "
             + ("one-period delay" if m["spec"].get("delay_periods", 1) == 1 else f"{m['spec']['delay_periods']:g}-period delay")
             + (f" at {m['f_sw_hz'] / 1e3:g} kHz." if m.get("f_sw_hz") else " (switching frequency not recorded)."), "",
             "## Gains", "",
             "| controller | kp [1/V] | ki [1/(V s)] | kd [s/V] | Tf [s] | b | slew down / up [V/s] |",
             "|---|---:|---:|---:|---:|---:|---:|",
             f"| optimised PID | {g['kp']:.5g} | {g['ki']:.5g} | {g['kd']:.5g} | {g['tf_s']:.3g} | {g['b']:g} | "
             f"{g['slew_V_per_s']} / {g['slew_up_V_per_s']} |",
             f"| AMIGO PI baseline | {m['baseline']['gains']['kp']:.5g} | {m['baseline']['gains']['ki']:.5g} | 0 | - | 1 | - |", "",
             (f"PV-voltage guard: floor {m['pid']['pv_guard']['v_pv_fraction']:g} x V_mp at the measured irradiance and "
              f"temperature ({m['pid']['pv_guard']['v_pv_min_V']:.2f} V at 200 W/m2, 25 degC; designed over -10, 25 "
              "and 70 degC)" if m['pid']['pv_guard'].get('v_pv_fraction') else
              f"PV-voltage guard: floor {m['pid']['pv_guard']['v_pv_min_V']:.2f} V") +
             f", kp {m['pid']['pv_guard']['kp']:.3g} /V, "
             f"ki {m['pid']['pv_guard']['ki']:.3g} /(V s); worst guard-loop margins PM {m['guard']['worst_phase_margin_deg']:.1f} deg, "
             f"GM {m['guard']['worst_gain_margin_db']:.1f} dB, Ms {m['guard']['worst_ms']:.3f}.", "",
             "## Worst case", "",
             "| controller / grid | points | worst PM [deg] (where) | worst GM [dB] (where) | worst Ms (where) | worst Mt | "
             "slowest crossover [Hz] |",
             "|---|---:|---|---|---|---:|---:|"]
    for name, x in (("PID, design grid", w), ("PID, validation grid", wv), ("baseline, design grid", b)):
        if x:
            lines.append(f"| {name} | {x['n_points']} | {x['worst_phase_margin_deg']:.2f} ({x['worst_phase_margin_at']}) | "
                         f"{x['worst_gain_margin_db']:.2f} ({x['worst_gain_margin_at']}) | {x['worst_ms']:.3f} ({x['worst_ms_at']}) | "
                         f"{x['worst_mt']:.3f} | {x['slowest_crossover_rad_s'] / (2 * np.pi):.1f} |")
    lines += ["", "Binding constraints: " + "; ".join(m["pid"]["binding"]) + ".", "",
              "The full table is `margins.md`; loop gains at the corners `bode_corners.png`; averaged-model steps "
              "`step_responses.png`; the trade-off `tradeoff.png`."]
    if (out / "switched.json").exists():
        sw = json.loads((out / "switched.json").read_text())
        lines += ["", "## Switched simulation (paper scenarios)", "",
                  "| scenario | controller | Vref [V] | G [W/m2] | feasible | settling [ms] | overshoot [%] | SSE [V] | v_pv tail [V] |",
                  "|---|---|---:|---:|:---:|---:|---:|---:|---:|"]
        for r in sw:
            ts = "-" if r["settling_time_s"] is None else f"{1e3 * r['settling_time_s']:.1f}"
            lines.append(f"| {r['scenario']} | {r['controller']} | {r['v_ref_V']:g} | {r['irradiance_W_m2']:g} | "
                         f"{'yes' if r['reason_infeasible'] is None else r['reason_infeasible']} | {ts} | "
                         f"{r['overshoot_pct']:.2f} | {r['steady_state_error_V']:.2f} | {r['v_pv_tail_V']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(designs_dir() / "pid_spec.toml"))
    ap.add_argument("--plant", default="default")
    ap.add_argument("--out", default=str(reports_dir() / "pid"))
    ap.add_argument("--gains", default=str(gains_file()))
    ap.add_argument("--quick", action="store_true", help="fewer trade-off points, no switched runs")
    ap.add_argument("--workers", type=int, default=1, help="local worker processes for the trade-off designs")
    ap.add_argument("--scheduler", default=None, help="Dask scheduler address for the trade-off designs")
    args = ap.parse_args(argv)
    out = Path(args.out)
    t0 = time.perf_counter()

    def work():
        plant = load_plant(args.plant)
        spec = load_spec(args.spec)
        _info("designing the PID over the envelope ...")
        design = design_pid(plant, spec, progress=_info)
        _info(f"... {design.elapsed_s:.1f} s; designing the PV-voltage guard ...")
        guard, guard_worst = design_guard(plant, spec)
        base, fit = amigo_baseline(plant)
        base = replace(base, anti_windup="clamping")
        kw = dict(f_sw_hz=plant.converter.f_sw, periods_per_sample=base.periods_per_sample)
        base_table = margin_table([r.point for r in design.table.rows], pid_feedback_tf(base, 1 / plant.converter.f_sw), **kw)
        summary = design.summary()
        worst = {k: v for k, v in summary.items() if k.startswith(("worst", "all_", "slowest", "n_points"))}
        gains_doc = {
            "generated_by": "workbench/pipeline/steps/pid.py", "plant": plant.name, "spec": spec.to_dict(),
            "pid": {"gains": design.gains.to_dict(), "pv_guard": guard.to_dict(), "worst": worst,
                    "validation_worst": summary.get("validation")},
            "baseline-pid": {"gains": base.to_dict(), "rule": "AMIGO PI on an FOPDT fit at 1000 W/m2, 250 V",
                             "fopdt": fit, "worst": base_table.worst()},
        }
        write_gains_file(args.gains, gains_doc, plant=plant)
        atomic_write_json(out / "margins.json", {
            "spec": spec.to_dict(), "f_sw_hz": plant.converter.f_sw,
            "pid": {"gains": design.gains.to_dict(), "pv_guard": guard.to_dict(), "worst": design.table.worst(),
                    "validation_worst": design.validation.worst() if design.validation else None,
                    "binding": [str(b) for b in design.binding], "candidates": list(design.candidates),
                    "refinements": design.refinements, "table": design.table.to_dict()["rows"]},
            "guard": guard_worst,
            "baseline": {"gains": base.to_dict(), "fopdt": fit, "worst": base_table.worst(),
                         "table": base_table.to_dict()["rows"]},
        })
        md = ["# Margins at every design-grid point", "", "## Optimised PID", "", design.table.to_markdown(spec.margins),
              "## AMIGO PI baseline (tuned at 1000 W/m2, 250 V only)", "", base_table.to_markdown(spec.margins)]
        atomic_write_text(out / "margins.md", "\n".join(md))
        corners = corner_points(design.table.rows)
        bode_figure(corners, design.gains, base, plant.converter.f_sw, out / "bode_corners.png")
        _info("step responses on the averaged model ...")
        atomic_write_json(out / "steps.json", step_study(plant, corners, design.gains, base, out / "step_responses.png"))
        _info("trade-off ...")
        tradeoff_study(plant, spec, [r.point for r in design.table.rows], out, args.quick, args.workers, args.scheduler)
        if not args.quick:
            switched_study(plant, Path(args.gains), out, ["paper-a", "paper-b", "paper-c", "paper-d"])
        atomic_write_text(out / "summary.md", summary_md(out))
        _info(f"done in {time.perf_counter() - t0:.0f} s: {args.gains}, {out}")

    return run_command("pid", work, log)


if __name__ == "__main__":
    raise SystemExit(main())
