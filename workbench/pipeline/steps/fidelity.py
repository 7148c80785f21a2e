"""Model fidelity per device level: writes reports/fidelity.md, reports/fidelity.json and figures.

For each device level of the switched model (ideal, capacitive, full) and four open-loop points
(the three of tests/test_switched_ngspice.py and a light-load DCM point), the switched simulation
against ngspice on the netlist of the level (workbench.spice.fidelity.compare), each from its own
periodic steady state (ngspice's by shooting), 4 ms, ngspice at T_sw/1000; the full level also
from the model's steady state (both simulators from the same state, the comparison earlier
versions of this report made), and ngspice's steady state at T_sw/200 and T_sw/3000 at the
lightest point.  Then the power budget per device at that point (ngspice from both starts, the
model), the full netlist with its device capacitances made linear (what their voltage dependence
does), a collapsed run, the DCM waveforms, the controllers designed on the ideal level verified on
the others, and the speed figures of benchmarks/bench_devices.py (reports/fidelity_bench.json, if
present; regenerate it first with ``python benchmarks/bench_devices.py --json reports/fidelity_bench.json``).

    python -m workbench.pipeline.steps.fidelity              (about 4 minutes on 2 shared cores)
    python -m workbench.pipeline.steps.fidelity --from-json  (the markdown again from reports/fidelity.json)
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from workbench.core.io import atomic_write_json, atomic_write_text  # noqa: E402
from workbench.core.paths import reports_dir
from workbench.core.progress import configure_logging  # noqa: E402
from workbench.model.plant import load_plant  # noqa: E402
from workbench.report.tables import markdown_table  # noqa: E402
from workbench.sim.interface import ConstantDuty  # noqa: E402
from workbench.sim.switched import periodic_steady_state, simulate  # noqa: E402
from workbench.spice.fidelity import (  # noqa: E402
    FIDELITY_POINTS,
    compare,
    linear_capacitance_netlist,
    model_power_budget,
    model_start,
    ngspice_periodic_steady_state,
    power_budget,
)
from workbench.spice.netlist import netlist  # noqa: E402
from workbench.spice.ngspice import run_transient  # noqa: E402

log = logging.getLogger(__name__)

REPORTS = reports_dir()
FIG = REPORTS / "figures"
POINTS = list(FIDELITY_POINTS)
BUDGET_POINT = (1000.0, 0.30, 4450.0)
T_END = 0.004
LEVELS = ("ideal", "capacitive", "full")
TARGETS = {"capacitive": dict(v=0.005, i_L1=0.02), "full": dict(v=0.01, i_L1=0.03, eff_pt=0.3)}
#: The full level's ``[devices]`` values of the previous version of this report, for the before/after
#: rows: charge equivalents that left out the IRFP264's gate-drain charge below its knee, no
#: output-capacitance energy law, the converter's 1-8 A diode line, no diode reverse current.
PREVIOUS_FULL = dict(c_oss_S1=0.76e-9, c_oss_S2=0.55e-9, c_oss_S3=0.55e-9, c_j_D1=100e-12, c_j_Do=64e-12,
                     t_d_off=58e-9)
PREVIOUS_DROPPED = ("e_oss", "e_oss_exp", "rect_v_f", "rect_r_d", "rect_i_r")
PREVIOUS = "full, previous"


def previous_full(plant):
    """The plant at the full level with the previous ``[devices]`` values (:data:`PREVIOUS_FULL`)."""
    table = {k: v for k, v in plant.device_table.items() if k not in PREVIOUS_DROPPED}
    table.update(PREVIOUS_FULL)
    return dataclasses.replace(plant, device_table=table).with_devices("full")


def _pct(x):
    return f"{100 * x:+.2f} %"


def _row(a, label, step, pss=None):
    return dict(a.to_dict(), label=label, ngspice_step=step, pss_drift=None if pss is None else pss.drift.tolist())


def agreement(plant):
    T = plant.converter.t_sw
    rows, pss_of = [], {}
    for level in LEVELS:
        for g, d, R, label in POINTS:
            pss = ngspice_periodic_steady_state(plant, level, irradiance=g, duty=d, R_load=R, t_step_max=T / 1000)
            pss_of[(level, g, d, R)] = pss
            a = compare(plant, level, irradiance=g, duty=d, R_load=R, t_end=T_END, t_step_max=T / 1000, pss=pss)
            rows.append(_row(a, label, "T/1000", pss))
            log.info(f"{level} {label} v_out {_pct(a.rel('v_out'))} i_L1 {_pct(a.rel('i_L1'))} eff {a.eff_points:+.2f} pt "
                     f"({pss.iterations} ngspice runs)")
            if level == "full":
                b = compare(plant, level, irradiance=g, duty=d, R_load=R, t_end=T_END, t_step_max=T / 1000,
                            start="model")
                rows.append(_row(b, label, "T/1000"))
                prev = previous_full(plant)
                for start in ("pss", "model"):
                    c = compare(prev, level, irradiance=g, duty=d, R_load=R, t_end=T_END, t_step_max=T / 1000,
                                start=start, pss=pss)
                    rows.append(dict(_row(c, label, "T/1000"), level=PREVIOUS))
                log.info(f"{PREVIOUS} {label} v_out {_pct(rows[-2]['rel_v_out'])} i_L1 {_pct(rows[-2]['rel_i_L1'])}")
    g, d, R = BUDGET_POINT
    label = [p[3] for p in POINTS if p[:3] == BUDGET_POINT][0]
    for step, div in (("T/200", 200), ("T/3000", 3000)):
        pss = ngspice_periodic_steady_state(plant, "full", irradiance=g, duty=d, R_load=R, t_step_max=T / div)
        a = compare(plant, "full", irradiance=g, duty=d, R_load=R, t_end=T_END, t_step_max=T / div, pss=pss)
        rows.append(_row(a, label, step, pss))
        log.info(f"full {label} {step} v_out {_pct(a.rel('v_out'))} i_L1 {_pct(a.rel('i_L1'))}")
    return rows, pss_of


def budgets(plant, pss_of):
    g, d, R = BUDGET_POINT
    pl = plant.with_devices("full")
    own = power_budget(pl, irradiance=g, duty=d, R_load=R, x0=pss_of[("full", g, d, R)].x)
    start = power_budget(pl, irradiance=g, duty=d, R_load=R, x0=model_start(pl, d, g, R), t_end=T_END)
    model = model_power_budget(pl, irradiance=g, duty=d, R_load=R)
    prev = previous_full(plant)
    start_prev = power_budget(pl, irradiance=g, duty=d, R_load=R, x0=model_start(prev, d, g, R), t_end=T_END)
    model_prev = model_power_budget(prev, irradiance=g, duty=d, R_load=R)
    return {"ngspice_from_previous_pss": start_prev.to_dict(), "previous_model": model_prev.to_dict(),
            "ngspice_from_model_pss": start.to_dict(), "ngspice_own_pss": own.to_dict(), "model": model.to_dict()}


def linear_capacitances(plant, pss_of):
    """Each DCM point: ngspice on the full netlist, ngspice with linear device capacitances (the full
    level's constants), the full level, and the full level without its output-capacitance energy law."""
    pl = plant.with_devices("full")
    plain = dataclasses.replace(pl, device_table=dict(pl.device_table, e_oss=0.0))
    out = []
    for g, d, R, label in POINTS[1:]:
        lin = ngspice_periodic_steady_state(pl, "full", irradiance=g, duty=d, R_load=R,
                                            transform=lambda t: linear_capacitance_netlist(t, pl))
        ng = pss_of[("full", g, d, R)]
        xm, xp = model_start(pl, d, g, R), model_start(plain, d, g, R)
        out.append({"label": label, "irradiance_W_m2": g, "duty": d, "load_ohm": R,
                    "v_C1_V": {"ngspice": ng.x[2], "ngspice_linear": lin.x[2], "full": xm[2], "full_no_e_oss": xp[2]},
                    "v_Co_V": {"ngspice": ng.x[5], "ngspice_linear": lin.x[5], "full": xm[5], "full_no_e_oss": xp[5]}})
        log.info(f"linear capacitances {label} {({k: round(v, 3) for k, v in out[-1]['v_Co_V'].items()})}")
    return out


def ring_figure(plant):
    g, d, R = 1000.0, 0.30, 4450.0
    pl = plant.with_devices("capacitive")
    x0 = np.asarray(model_start(pl, d, g, R), dtype=float)
    T = pl.converter.t_sw
    sw = simulate(pl, ConstantDuty(d), t_end=3 * T, irradiance=g, load=R, x0=x0, duty0=d, samples_per_period=100)
    ng = run_transient(netlist(pl, duty=d, irradiance=g, R_load=R, t_end=3 * T, x0=x0[:6], devices="capacitive",
                               t_step_max=T / 1000), vectors={"i_L1": "i(L1)", "v_s": "v(s)"})
    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax[0].plot(sw.t_s * 1e6, sw.state("i_L1"), label="switched model, capacitive")
    ax[0].plot(ng.t_s * 1e6, ng["i_L1"], "--", label="ngspice (T_sw/1000)")
    ax[0].set_ylabel("i_L1 [A]")
    ax[0].legend()
    ax[1].plot(sw.t_s * 1e6, sw.x_devices[:, 6], label="v_S1 model")
    ax[1].plot(ng.t_s * 1e6, ng["v_s"], "--", label="v(s) ngspice")
    ax[1].set_ylabel("switch node s [V]")
    ax[1].set_xlabel("t [us]")
    fig.suptitle("Light load (1000 W/m2, D = 0.30, 4450 ohm; Do in DCM): model and ngspice, c_oss = 1 nF")
    fig.tight_layout()
    fig.savefig(FIG / "fidelity_dcm_ring.png", dpi=110)
    plt.close(fig)


def full_dcm_figure(plant, pss_of):
    """One period of the full level and of the device-model netlist at the lightest point, each in its
    own periodic steady state, with the full level before its output-capacitance corrections."""
    g, d, R = BUDGET_POINT
    pl = plant.with_devices("full")
    T = pl.converter.t_sw
    ng = run_transient(netlist(pl, duty=d, irradiance=g, R_load=R, t_end=3 * T, x0=pss_of[("full", g, d, R)].x,
                               devices="full", t_step_max=T / 2000, save=("v(a)", "v(s)", "i(L2)")),
                       vectors={"v_a": "v(a)", "v_s": "v(s)", "i_L2": "i(L2)"})
    runs = {}
    for name, p in (("full level", pl),
                    ("full level, linear capacitances only", dataclasses.replace(pl, device_table=dict(
                        pl.device_table, e_oss=0.0)))):
        x0 = model_start(p, d, g, R)
        runs[name] = simulate(p, ConstantDuty(d), t_end=T, irradiance=g, load=R, x0=x0, duty0=d,
                              samples_per_period=1000)
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    m = ng.t_s >= 2 * T
    tn = (ng.t_s[m] - 2 * T) * 1e6
    ax[0].plot(tn, ng["v_s"][m], "k--", label="ngspice, device models")
    ax[1].plot(tn, ng["v_a"][m], "k--")
    ax[2].plot(tn, ng["i_L2"][m], "k--")
    for name, r in runs.items():
        ax[0].plot(r.t_s * 1e6, r.x_devices[:, 6], label=name)
        ax[1].plot(r.t_s * 1e6, r.x_devices[:, 7])
        ax[2].plot(r.t_s * 1e6, r.state("i_L2"))
    ax[0].set_ylabel("v_S1 [V]")
    ax[1].set_ylabel("v_S2 [V]")
    ax[2].set_ylabel("i_L2 [A]")
    ax[2].set_xlabel("t in the period [us]")
    ax[0].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(f"{g:g} W/m2, D = {d:g}, {R:g} ohm: each in its own periodic steady state")
    fig.tight_layout()
    fig.savefig(FIG / "fidelity_dcm_full.png", dpi=110)
    plt.close(fig)


def collapse_figure(plant):
    x0 = periodic_steady_state(plant, 0.53, 1000.0)
    kw = dict(t_end=0.02, irradiance=200.0, load=30.0, x0=x0, duty0=0.8)
    runs = {lev: simulate(plant.with_devices(lev), ConstantDuty(0.8), **kw) for lev in ("ideal", "full")}
    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for lev, r in runs.items():
        ax[0].plot(r.t_s * 1e3, r.v_pv_V, label=lev)
        ax[1].plot(r.t_s * 1e3, r.state("v_C1"), label=lev)
    ax[0].set_ylabel("v_pv [V]")
    ax[1].set_ylabel("v_C1 [V]")
    ax[1].set_xlabel("t [ms]")
    ax[0].legend()
    fig.suptitle("Collapse: 200 W/m2, 30 ohm, D = 0.8 from the nominal steady state")
    fig.tight_layout()
    fig.savefig(FIG / "fidelity_collapse.png", dpi=110)
    plt.close(fig)
    return {lev: {"v_pv_min_V": float(r.v_pv_V.min()), "v_C1_min_V": float(r.state("v_C1").min())}
            for lev, r in runs.items()}


def controllers(plant):
    from workbench.study.verify import verify

    out = {}
    for level in LEVELS:
        t = time.perf_counter()
        v = verify(plant.with_devices(level), "paper-b", "pid")
        out[level] = {"wall_s": time.perf_counter() - t,
                      "segments": [{"settling_time_s": s.metrics.settling_time_s,
                                    "overshoot_pct": s.metrics.overshoot_pct}
                                   for s in v.segments]}
        log.info(f"verify {level} {out[level]['segments']}")
    return out


def edge_power(plant):
    pl = plant.with_devices("full")
    x0 = model_start(pl, 0.53, 1000.0, 445.0)
    r = simulate(pl, ConstantDuty(0.53), t_end=0.003, irradiance=1000.0, x0=x0, duty0=0.53, record_raw=False)
    return float(np.mean(r.edge_energy_J[-20:]) * pl.converter.f_sw)


def device_curves(plant):
    """Figures of the netlist's device models the text quotes (measured, workbench.spice.characterise)."""
    from workbench.spice.characterise import diode_line, output_charge
    from workbench.spice.ngspice import diode_iv_sweep

    mos = output_charge("IRFP264")
    c = plant.converter
    v01 = float(diode_iv_sweep(plant, np.array([0.1]), devices="full")[0])
    return {"c_oss_0v5_F": mos.capacitance(0.5), "c_oss_95_F": mos.capacitance(95.0),
            "converter_line_error_0A1_V": c.diode_v_f + 0.1 * c.diode_r_d - v01, "mur840_line": diode_line(),
            "f_L1C1_hz": 1.0 / (2 * np.pi * np.sqrt(c.L1 * c.C1)),
            "RCo_s": [p[2] * c.Co for p in POINTS[1:]]}


def _find(rows, level, label, start="pss", step="T/1000"):
    return [r for r in rows if r["level"] == level and r["label"] == label and r["start"] == start
            and r["ngspice_step"] == step][0]


def _misses(rows):
    """Per level, the points and quantities outside the targets (pss rows at T/1000)."""
    out = {}
    for level, t in TARGETS.items():
        bad = []
        for _g, _d, _R, label in POINTS:
            r = _find(rows, level, label)
            for q in ("v_out", "v_pv"):
                if abs(r[f"rel_{q}"]) > t["v"]:
                    bad.append(f"{q} {_pct(r[f'rel_{q}'])} at {label}")
            if abs(r["rel_i_L1"]) > t["i_L1"]:
                bad.append(f"i_L1 {_pct(r['rel_i_L1'])} at {label}")
            if "eff_pt" in t and label.startswith("nominal") and abs(r["eff_points"]) > t["eff_pt"]:
                bad.append(f"efficiency {r['eff_points']:+.2f} pt at {label}")
        out[level] = bad
    return out


#: ngspice's and the full level's sinks of each semiconductor (keys of the power budgets' ``sinks``).
DEVICE_SINKS = {"S1": (("S1_drain", "S1_gate"), ("S1_channel", "S1_body", "S1_cap_dump")),
                "S2 + S3": (("S2_drain", "S2_gate", "S3_drain", "S3_gate"),
                            ("S2_channel", "S2_body", "S3_channel", "S3_body", "S2S3_cap_dump")),
                "D1": (("D1",), ("D1",)), "Do": (("Do",), ("Do",))}
#: The sink rows of the power budget's table: label, ngspice's sinks, the model's sinks (none: "-").
BUDGET_ROWS = (
    ("S1: drain + gate port (ngspice) / channel + turn-on dump (model)", *DEVICE_SINKS["S1"]),
    ("S2 + S3: drain + gate ports / channels + turn-on dump", *DEVICE_SINKS["S2 + S3"]),
    ("switching energies of the edges (model: e_on, e_off, q_rr, E_oss correction)", (), ("edges",)),
    ("gate resistors (4.7 ohm, from the drivers)", ("R_gate1", "R_gate2", "R_gate3"), ()),
    ("D1", *DEVICE_SINKS["D1"]),
    ("Do", *DEVICE_SINKS["Do"]),
    ("ESR of Cin, C1, Co", ("esr_Cin", "esr_C1", "esr_Co"), ("esr_Cin", "esr_C1", "esr_Co")),
    ("winding resistances r_L1..3", ("r_L1", "r_L2", "r_L3"), ("r_L1", "r_L2", "r_L3")),
    ("module bypass diodes (not in the netlist)", (), ("bypass",)),
    ("netlist DC paths R_float (10 Mohm x 5, not in the model)", ("R_float",), ()),
    ("stored in C1", ("stored_C1",), ("stored_C1",)),
    ("stored in Co", ("stored_Co",), ("stored_Co",)),
    ("stored in Cin, L1, L2, L3", ("stored_Cin", "stored_L1", "stored_L2", "stored_L3"),
     ("stored_Cin", "stored_L1", "stored_L2", "stored_L3")),
)
DRIVERS = ("driver1", "driver2", "driver3")


def _sinks(budget: dict, keys) -> float:
    return sum(budget["sinks_W"].get(k, 0.0) for k in keys)


def _budget_table(b) -> list[str]:
    # each column: a budget and whether ngspice ("ng") or the model ("m") made it (their sinks differ)
    cols = [(b["ngspice_from_previous_pss"], "ng"), (b["previous_model"], "m"), (b["ngspice_from_model_pss"], "ng"),
            (b["ngspice_own_pss"], "ng"), (b["model"], "m")]

    def mw(x):
        return f"{1e3 * x:.1f}"

    def group(d, who, ng_keys, m_keys):
        keys = ng_keys if who == "ng" else m_keys
        return mw(_sinks(d, keys)) if keys else "-"

    rows = [["module output (source)"] + [mw(d["sources_W"]["pv"]) for d, _ in cols],
            ["gate drivers (source)"] + [mw(sum(d["sources_W"][k] for k in DRIVERS)) if w == "ng" else "-"
                                         for d, w in cols],
            ["load"] + [mw(d["sinks_W"]["load"]) for d, _ in cols]]
    rows += [[name] + [group(d, w, ng_keys, m_keys) for d, w in cols] for name, ng_keys, m_keys in BUDGET_ROWS]
    rows += [["residual (sources - sinks)"] + [mw(d["residual_W"]) for d, _ in cols],
             ["efficiency load / module"] + [f"{100 * d['efficiency']:.2f} %" for d, _ in cols]]
    return markdown_table(["mW", "ngspice from the previous full level's steady state", "previous full level",
                           "ngspice from the full level's steady state", "ngspice, its own steady state", "full level"],
                          rows)


def _point(r) -> str:
    return f"{r['irradiance_W_m2']:g} W/m2, D {r['duty']:g}, {r['load_ohm']:g} ohm"


def _eff(r, points: bool = True) -> str:
    text = f"{100 * r['eff_model']:.2f} / {100 * r['eff_ngspice']:.2f} %"
    return text + (f" ({r['eff_points']:+.2f} pt)" if points else "")


def _intro(wall_s: float) -> list[str]:
    return ["# Model fidelity per device level", "",
            "Generated by `python -m workbench.pipeline.steps.fidelity` "
            f"({wall_s / 60:.1f} min here).  The switched model at each device level",
            "(`ideal`: the model the controllers are designed on; `capacitive`: the plant's own 1 nF across each",
            "switch as states; `full`: charge-equivalent capacitances of the IRFP264/MUR840 models with the",
            "energy law of the IRFP264's nonlinear output capacitance, body diodes, the module's bypass diodes,",
            "switching energies and gate-drive delays from a double-pulse test, a MUR840 line for light load and",
            "its reverse current) against ngspice on the netlist of the same level (`ideal` and `capacitive`:",
            "the workbench's element models with 1 nF; `full`: MUR840/IRFP264 device models).", "",
            "Each simulator runs from its own periodic steady state (ngspice's found by quasi-Newton shooting on",
            "30-period ngspice runs, `workbench.spice.fidelity.ngspice_periodic_steady_state`), "
            f"{T_END * 1e3:g} ms at T_sw/1000,",
            "averages over the last 20 %; difference = model / ngspice - 1.", ""]


def _agreement(rows) -> list[str]:
    order = {lev: k for k, lev in enumerate(LEVELS + (PREVIOUS,))}
    table = [[r["level"], f"{_point(r)} ({r['label']})", _pct(r["rel_v_out"]), _pct(r["rel_v_pv"]),
              _pct(r["rel_v_C1"]), _pct(r["rel_i_L1"]), _eff(r), r["pss_iterations"]]
             for r in sorted(rows, key=lambda r: order[r["level"]])
             if r["start"] == "pss" and r["ngspice_step"] == "T/1000"]
    misses = _misses(rows)
    verdicts = " ".join(f"`{lev}`: " + ("all met." if not b else "missed: " + "; ".join(b) + ".")
                        for lev, b in misses.items())
    return (["## Agreement", ""]
            + markdown_table(["level", "point", "v_out", "v_pv", "v_C1", "i_L1", "efficiency model / ngspice",
                              "ngspice runs to its steady state"], table)
            + ["", f"`{PREVIOUS}`: the full level with the `[devices]` values of the previous version of this report",
               "(charge equivalents without the IRFP264's gate-drain charge below its knee, no output-capacitance",
               "energy law, the converter's 1-8 A diode line, no diode reverse current), against the same ngspice",
               "steady states.", "",
               "Targets: `capacitive` v_out and v_pv within 0.5 %, i_L1 within 2 %; `full` averages within",
               "1 %, i_L1 within 3 %, efficiency within 0.3 points at the nominal point.  " + verdicts,
               "`ideal` is shown for scale: its netlist carries the 1 nF the model lacks, which is the error the",
               "device levels remove.", ""])


def _ngspice_step(rows) -> list[str]:
    lab = [p[3] for p in POINTS if p[:3] == BUDGET_POINT][0]
    steps = {s: _find(rows, "full", lab, step=s) for s in ("T/200", "T/1000", "T/3000")}
    table = [[s, f"{r['v_out_ngspice_V']:.3f} V", f"{1e3 * r['i_L1_ngspice_A']:.2f} mA", _pct(r["rel_v_out"]),
              _pct(r["rel_i_L1"]), _eff(r, points=False)] for s, r in steps.items()]
    return (["### ngspice's step", "",
             f"The full level's lightest point ({BUDGET_POINT[0]:g} W/m2, D {BUDGET_POINT[1]:g}, {BUDGET_POINT[2]:g} ohm), "
             "ngspice's steady state and window at three steps:", ""]
            + markdown_table(["ngspice step", "v_out ngspice", "i_L1 ngspice", "v_out", "i_L1",
                              "efficiency model / ngspice"], table))


def _from_model_start(rows, curves) -> list[str]:
    table = [[lev, f"{g:g} W/m2, D {d:g}, {R:g} ohm", _pct(r["rel_v_out"]), _pct(r["rel_i_L1"]), _eff(r)]
             for lev in (PREVIOUS, "full") for g, d, R, label in POINTS
             for r in (_find(rows, lev, label, start="model"),)]
    return (["", "## From the model's steady state (the comparison of earlier versions)", "",
             "Both simulators from the full level's periodic steady state (ngspice's switch nodes at 0 V), the",
             "same window: where the two steady states differ, ngspice spends the window in a transient (at",
             f"light load R_load Co = {min(curves['RCo_s']):.2f}-{max(curves['RCo_s']):.2f} s and L1-C1 rings at "
             f"{curves['f_L1C1_hz']:.0f} Hz), and the window's i_L1 and efficiency",
             "measure that transient.", ""]
            + markdown_table(["level", "point", "v_out", "i_L1", "efficiency model / ngspice"], table))


def _budget(bud) -> list[str]:
    s, o, m = bud["ngspice_from_model_pss"], bud["ngspice_own_pss"], bud["model"]
    sp, mp = bud["ngspice_from_previous_pss"], bud["previous_model"]
    ng_loss = o["sources_W"]["pv"] - o["sinks_W"]["load"]
    sp_stored = {k: sp["sinks_W"][f"stored_{k}"] for k in ("C1", "Co")}
    drivers = sum(o["sources_W"][k] for k in DRIVERS)
    return (["", f"## Power budget at {BUDGET_POINT[0]:g} W/m2, D {BUDGET_POINT[1]:g}, {BUDGET_POINT[2]:g} ohm", "",
             "Period-averaged instantaneous powers over whole periods of the last 20 % of the window: ngspice on the",
             "full netlist with 0 V sources in series with each MOSFET drain and diode anode (`power_budget`:",
             "drain port v_DS i_D plus gate port v_GS i_G per MOSFET, each resistor, each diode v_AK i_A, the change",
             "of each capacitor's and inductor's energy), the full level from its branch currents",
             "(`model_power_budget`; the turn-on dump of the switch-node capacitances and the edge energies",
             "taken at the edges).  The netlist's module has no bypass diodes.", ""]
            + _budget_table(bud)
            + ["", f"From the previous full level's steady state ngspice took {1e3 * sp['sources_W']['pv']:.0f} mW from the "
               f"module, {1e3 * (sp['sources_W']['pv'] - o['sources_W']['pv']):+.0f} mW more than in its own",
               f"steady state, and of the difference to the model's {1e3 * mp['sources_W']['pv']:.0f} mW it stored "
               f"{1e3 * sp_stored['C1']:.0f} mW in C1 and {1e3 * sp_stored['Co']:.0f} mW in Co "
               f"({1e3 * sp['stored_W']:.0f} mW in all capacitors and inductors):",
               f"the window's efficiency {100 * sp['efficiency']:.2f} % measured ngspice's transient.  In its own steady "
               f"state it stores {1e3 * o['stored_W']:+.1f} mW and loses {1e3 * ng_loss:.0f} mW of the",
               f"module's power (gate drivers {1e3 * drivers:.0f} mW "
               f"besides); the full level {1e3 * m['losses_W']:.0f} mW, the previous full level {1e3 * mp['losses_W']:.0f} mW "
               f"(at its own, lower v_out).  From the",
               f"full level's steady state, now close to ngspice's, ngspice stores {1e3 * s['stored_W']:+.0f} mW.", ""])


def _capacitances(lin) -> list[str]:
    table = [[_point(x), f"{x['v_Co_V']['ngspice']:.2f} V", f"{x['v_Co_V']['ngspice_linear']:.2f} V",
              f"{x['v_Co_V']['full']:.2f} V", f"{x['v_Co_V']['full_no_e_oss']:.2f} V",
              f"{x['v_C1_V']['ngspice']:.3f} V", f"{x['v_C1_V']['ngspice_linear']:.3f} V",
              f"{x['v_C1_V']['full']:.3f} V", f"{x['v_C1_V']['full_no_e_oss']:.3f} V"] for x in lin]
    lin_dev = max(abs(x["v_Co_V"]["full_no_e_oss"] / x["v_Co_V"]["ngspice_linear"] - 1) for x in lin)
    nl_dev = max(abs(x["v_Co_V"]["ngspice"] / x["v_Co_V"]["ngspice_linear"] - 1) for x in lin)
    return (["## The voltage dependence of the device capacitances", "",
             "Steady states of ngspice on the full netlist, of ngspice with the device capacitances made the full",
             "level's constants (`linear_capacitance_netlist`: each MOSFET a constant junction of c_oss_S* with a",
             "constant 60 pF gate-drain, each diode's junction its c_j; the device I-V curves, gate drive and",
             "recovery stay), of the full level, and of the full level without its output-capacitance energy law",
             "(e_oss = 0: linear capacitances only).", ""]
            + markdown_table(["point", "v_Co ngspice", "ngspice, linear capacitances", "full level",
                              "full, linear capacitances only", "v_C1 ngspice", "linear", "full", "full, linear only"],
                             table)
            + ["", f"With linear capacitances on both sides the model is within {100 * lin_dev:.2f} % of ngspice on v_Co; "
               f"the netlist's own nonlinear capacitances move its v_Co by up to {100 * nl_dev:.2f} %.", "",
               "![full level at light load](figures/fidelity_dcm_full.png)", ""])


def _nominal(rows) -> dict:
    """The pss rows at T/1000 of the nominal point, by level."""
    return {r["level"]: r for r in rows if r["label"].startswith("nominal") and r["start"] == "pss"
            and r["ngspice_step"] == "T/1000"}


def _device_differences(bud) -> str:
    """Per semiconductor at the budget's point: the full level's dissipation minus ngspice's [mW]."""
    o, m = bud["ngspice_own_pss"], bud["model"]
    return ", ".join(f"{name} {1e3 * (_sinks(m, mk) - _sinks(o, nk)):+.1f} mW"
                     for name, (nk, mk) in DEVICE_SINKS.items())


def _where_it_misses(rows, bud, curves, dev, p_edge) -> list[str]:
    o, m, mp = bud["ngspice_own_pss"], bud["model"], bud["previous_model"]
    worst = {q: max((_find(rows, "full", lb) for *_, lb in POINTS[1:]), key=lambda r: abs(r[f"rel_{q}"]))
             for q in ("v_out", "i_L1")}
    prev_v = [_find(rows, PREVIOUS, lb)["rel_v_out"] for *_, lb in POINTS[1:]]
    pe = [100 * _find(rows, PREVIOUS, lb, start="model")["eff_ngspice"] for *_, lb in POINTS[1:]]
    prev_eff = (min(pe), max(pe))
    nom = _nominal(rows)
    return ["## Where it misses, and why", "",
            "* **The watts ngspice lost at light load were not losses.**  Earlier versions of this report ran both",
            "  simulators from the model's steady state and found the device-level netlist's efficiency at",
            f"  {prev_eff[0]:.0f}-{prev_eff[1]:.0f} % in light-load DCM (the table above, `{PREVIOUS}`).  The budget: "
            "from that start ngspice stores the difference in C1",
            "  and Co while it moves towards its own steady state; in its own steady state its efficiency is",
            f"  {100 * o['efficiency']:.2f} % against the full level's {100 * m['efficiency']:.2f} % "
            f"(the previous full level's {100 * mp['efficiency']:.2f} %).  ngspice's step does "
            "not matter (the table above).",
            "* **What differed was the conversion ratio in DCM** (the previous full level's v_out "
            + "/".join(_pct(v) for v in prev_v) + " at the three DCM points), through the voltage dependence of the",
            "  capacitances (the table above): the IRFP264 model's output capacitance is "
            f"{curves['c_oss_0v5_F'] * 1e9:.1f} nF at 0.5 V and {curves['c_oss_95_F'] * 1e9:.2f} nF at",
            "  95 V (Cgd 2.4 nF below its knee, the body junction ~V^-1/2), so at light load the switch nodes rise",
            "  slower at low voltage than any constant capacitance that takes the same charge, and the",
            "  inductors see the difference as volt-seconds: the boost stage's v_C1 and, through the peak current",
            "  of L2/L3 in DCM, v_out.  The full level now takes that co-energy at each turn-off from the power law",
            f"  E_oss(V) = {dev.e_oss * 1e6:.2f} uJ (V / {dev.v_sw_ref:g} V)^{dev.e_oss_exp:g} of the IRFP264 model "
            "(`workbench.sim.device_kernel.edge_flux`) and corrects",
            "  each turn-on dump from c V^2/2 to E_oss(V) at the voltage the switch turns on from (in DCM wherever",
            "  the ring left it); its constants are the measured charge equivalents at the nominal blocking voltages",
            "  (the earlier ones left out Cgd's charge below the knee: 0.76 and 0.55 nF instead of "
            f"{dev.c_oss_S1 * 1e9:.3f} and",
            f"  {dev.c_oss_S2 * 1e9:.3f} nF).  The MUR840 line of the full level goes through 0.1 A and 4 A "
            f"({dev.rect_v_f:.3f} V + {dev.rect_r_d * 1e3:.1f} mohm; the converter's 1-8 A fit",
            f"  is {curves['converter_line_error_0A1_V']:.2f} V high at 0.1 A), and the MUR840 model's "
            f"{dev.rect_i_r * 1e6:.0f} uA reverse current is",
            "  drawn while the switches conduct (the public model's IS; the part's datasheet gives 10 uA).",
            f"* **What is left**: in DCM v_out at most {_pct(worst['v_out']['rel_v_out'])} ({worst['v_out']['label']}), "
            f"i_L1 at most {_pct(worst['i_L1']['rel_i_L1'])} ({worst['i_L1']['label']});",
            "  per device at the budget's point the full level is " + _device_differences(bud)
            + " from ngspice (edges "
            f"{1e3 * m['sinks_W']['edges']:.1f} mW besides).  Not modelled: the",
            "  ring's own anharmonicity after Do turns off (the ring runs on the constant capacitances; the",
            "  corrections act at the edges), the diodes' reverse current in the off interval (a constant current",
            "  at a node that has just stopped conducting would hold it at the threshold), the Miller coupling of",
            "  the ringing drains into the gates (ngspice's gate ports and gate resistors, from the drivers), and",
            f"  the netlist's DC-path resistors ({1e3 * o['sinks_W']['R_float']:.1f} mW here).  At the nominal point the full",
            f"  level's efficiency is {nom['full']['eff_points']:+.2f} points from ngspice's.",
            "* **The averaged model** (workbench/model/averaged.py) has no device losses: it is the design model of",
            "  the PID, the OCP dataset and the margins, and its equations are the ideal ones of topology.py.  The",
            f"  equivalent loss of the full level's edges at the nominal point is {p_edge:.2f} W (f_sw times the",
            "  energy per period); adding it there would move every committed design and is left to a separate",
            "  change.", ""]


def _efficiency(eff, rows) -> list[str]:
    c = [x for x in eff["circuit"] if x["devices"] == "spice"][0]
    nom = _nominal(rows)
    return ["## Efficiency at the nominal point", "",
            f"Committed co-simulation figures (reports/cosim/efficiency.json, D = {eff['duty']:.4f}): averaged model",
            f"{100 * eff['averaged']['efficiency']:.2f} %, ngspice with device models {100 * c['efficiency']:.2f} %.",
            f"Here (D = 0.53, each in its own steady state): ideal {100 * nom['ideal']['eff_model']:.2f} %, "
            f"capacitive {100 * nom['capacitive']['eff_model']:.2f} %,",
            f"full {100 * nom['full']['eff_model']:.2f} % against ngspice's device-level {100 * nom['full']['eff_ngspice']:.2f} %.",
            ""]


def _collapse(collapse) -> list[str]:
    return (["## A collapsed run", "",
             "200 W/m2, 30 ohm, D = 0.8 from the nominal steady state (the module pulled far past its short-circuit",
             "current).  The ideal model has no body diodes and forces D1 off while the gate is on, so v_pv and v_C1",
             "go tens of volts negative; the full level's body diodes (S1-S3), D1 in every mode and the module's",
             "bypass diodes clamp them as the real circuit does.", ""]
            + markdown_table(["level", "min v_pv", "min v_C1"],
                             [[k, f"{v['v_pv_min_V']:.2f} V", f"{v['v_C1_min_V']:.2f} V"] for k, v in collapse.items()])
            + ["", "![collapse](figures/fidelity_collapse.png)", "", "## Waveforms at a light-load point", "",
               "The capacitive level and its netlist from the same state:", "",
               "![DCM ring](figures/fidelity_dcm_ring.png)", ""])


def _controllers(ctrl) -> list[str]:
    table = [[lev, f"#{k + 1}", "not settled" if s["settling_time_s"] is None else f"{1e3 * s['settling_time_s']:.1f} ms",
              f"{s['overshoot_pct']:.2f} %", f"{v['wall_s']:.1f} s"]
             for lev, v in ctrl.items() for k, s in enumerate(v["segments"])]
    return (["## Controllers designed on `ideal`, verified on the other levels", "",
             "The PID (committed design) on the paper's scenario B, switched simulation at each level:", ""]
            + markdown_table(["level", "segment", "settling", "overshoot", "wall"], table))


def _speed(bench) -> list[str]:
    if not bench:
        return []
    table = [[lev, f"{b['best_cpu_s'] * 1e3:.1f} ms", f"{b['ngspice_cpu_s']:.2f} s", f"{b['ratio_cpu']:.0f}x"]
             for lev, b in bench["levels"].items()]
    return (["", "## Speed", "", f"benchmarks/bench_devices.py (open loop, nominal point, {bench['case']['t_end_s'] * 1e3:g} ms,",
             "20 samples per period, same case on ngspice; CPU times, the machine was shared):", ""]
            + markdown_table(["level", "ours", "ngspice", "ratio"], table))


def markdown(data: dict, efficiency: dict, plant) -> str:
    """The text of ``reports/fidelity.md``.

    Parameters
    ----------
    data : dict
        The results, as in ``reports/fidelity.json``: ``agreement``, ``budget``,
        ``linear_capacitances``, ``collapse``, ``controllers``, ``edge_power_full_W``, ``bench``
        (or None), ``wall_s``, ``device_curves``.
    efficiency : dict
        The committed co-simulation figures, ``reports/cosim/efficiency.json``.
    plant : Plant
        The plant whose full level's device constants the text quotes.
    """
    rows, bud, curves = data["agreement"], data["budget"], data["device_curves"]
    dev = plant.with_devices("full").device_model()
    lines = (_intro(data["wall_s"]) + _agreement(rows) + _ngspice_step(rows) + _from_model_start(rows, curves)
             + _budget(bud) + _capacitances(data["linear_capacitances"])
             + _where_it_misses(rows, bud, curves, dev, data["edge_power_full_W"]) + _efficiency(efficiency, rows)
             + _collapse(data["collapse"]) + _controllers(data["controllers"]) + _speed(data["bench"]))
    return "\n".join(lines) + "\n"


def write(data: dict) -> None:
    """Write ``reports/fidelity.md`` from the results (see :func:`markdown`)."""
    eff = json.loads((REPORTS / "cosim" / "efficiency.json").read_text())
    atomic_write_text(REPORTS / "fidelity.md", markdown(data, eff, load_plant()))


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from-json", action="store_true",
                    help="rewrite reports/fidelity.md from reports/fidelity.json without running anything")
    args = ap.parse_args(argv)
    configure_logging()
    if args.from_json:
        write(json.loads((REPORTS / "fidelity.json").read_text()))
        return
    t0 = time.perf_counter()
    FIG.mkdir(parents=True, exist_ok=True)
    plant = load_plant()
    rows, pss_of = agreement(plant)
    bud = budgets(plant, pss_of)
    lin = linear_capacitances(plant, pss_of)
    ring_figure(plant)
    full_dcm_figure(plant, pss_of)
    collapse = collapse_figure(plant)
    p_edge = edge_power(plant)
    ctrl = controllers(plant)
    curves = device_curves(plant)
    bpath = REPORTS / "fidelity_bench.json"
    bench = json.loads(bpath.read_text()) if bpath.exists() else None
    wall = time.perf_counter() - t0
    data = {"agreement": rows, "budget": bud, "linear_capacitances": lin, "collapse": collapse, "controllers": ctrl,
            "edge_power_full_W": p_edge, "bench": bench, "wall_s": wall, "device_curves": curves}
    atomic_write_json(REPORTS / "fidelity.json", data)
    write(data)


if __name__ == "__main__":
    main()
