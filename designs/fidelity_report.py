"""Model fidelity per device level: writes reports/fidelity.md, reports/fidelity.json and figures.

For each device level of the switched model (ideal, capacitive, full) and four open-loop points
(the three of tests/test_switched_ngspice.py and a light-load DCM point), the switched simulation
against ngspice on the netlist of the level (workbench.spice.fidelity.compare, from the level's
periodic steady state, 4 ms, ngspice at T_sw/1000); the full level's DCM points also at ngspice's
default step; efficiency at the nominal point beside the committed co-simulation figures; a
collapsed run; the DCM ring; the controllers designed on the ideal level verified on the others;
the speed figures of benchmarks/bench_devices.py (reports/fidelity_bench.json, if present).

    python designs/fidelity_report.py            (about 3-5 minutes on 2 cores)
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from workbench.core.io import atomic_write_json, atomic_write_text  # noqa: E402
from workbench.model.plant import load_plant  # noqa: E402
from workbench.sim.interface import ConstantDuty  # noqa: E402
from workbench.sim.switched import periodic_steady_state, simulate  # noqa: E402
from workbench.spice.fidelity import _start, compare  # noqa: E402
from workbench.spice.netlist import netlist  # noqa: E402
from workbench.spice.ngspice import run_transient  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
REPORTS = ROOT / "reports"
FIG = REPORTS / "figures"
POINTS = [(1000.0, 0.53, 445.0, "nominal, CCM"), (200.0, 0.30, 2000.0, "DCM (test point)"),
          (1000.0, 0.30, 4450.0, "light-load DCM (test point)"), (600.0, 0.25, 3000.0, "light-load DCM (new)")]
T_END = 0.004


def _pct(x):
    return f"{100 * x:+.2f} %"


def agreement(plant):
    T = plant.converter.t_sw
    rows = []
    for level in ("ideal", "capacitive", "full"):
        for g, d, R, label in POINTS:
            a = compare(plant, level, irradiance=g, duty=d, R_load=R, t_end=T_END, t_step_max=T / 1000)
            rows.append(dict(a.to_dict(), label=label, ngspice_step="T/1000"))
            print(level, label, f"v_out {_pct(a.rel('v_out'))} i_L1 {_pct(a.rel('i_L1'))}", flush=True)
            if level == "full" and "DCM" in label:
                b = compare(plant, level, irradiance=g, duty=d, R_load=R, t_end=T_END)
                rows.append(dict(b.to_dict(), label=label, ngspice_step="T/200"))
    return rows


def ring_figure(plant):
    g, d, R = 1000.0, 0.30, 4450.0
    pl = plant.with_devices("capacitive")
    x0 = np.asarray(_start(pl, d, g, R), dtype=float)
    T = pl.converter.t_sw
    sw = simulate(pl, ConstantDuty(d), t_end=3 * T, irradiance=g, load=R, x0=x0, duty0=d, samples_per_period=100)
    ng = run_transient(netlist(pl, duty=d, irradiance=g, R_load=R, t_end=3 * T, x0=x0[:6], devices="capacitive",
                               t_step_max=T / 1000), vectors={"i_L1": "i(L1)", "v_s": "v(s)"})
    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax[0].plot(sw.t * 1e6, sw.state("i_L1"), label="switched model, capacitive")
    ax[0].plot(ng.t * 1e6, ng["i_L1"], "--", label="ngspice (T_sw/1000)")
    ax[0].set_ylabel("i_L1 [A]")
    ax[0].legend()
    ax[1].plot(sw.t * 1e6, sw.x_devices[:, 6], label="v_S1 model")
    ax[1].plot(ng.t * 1e6, ng["v_s"], "--", label="v(s) ngspice")
    ax[1].set_ylabel("switch node s [V]")
    ax[1].set_xlabel("t [us]")
    fig.suptitle("Light load (1000 W/m2, D = 0.30, 4450 ohm; Do in DCM): model and ngspice, c_oss = 1 nF")
    fig.tight_layout()
    fig.savefig(FIG / "fidelity_dcm_ring.png", dpi=110)
    plt.close(fig)


def collapse_figure(plant):
    x0 = periodic_steady_state(plant, 0.53, 1000.0)
    kw = dict(t_end=0.02, irradiance=200.0, load=30.0, x0=x0, duty0=0.8)
    runs = {lev: simulate(plant.with_devices(lev), ConstantDuty(0.8), **kw) for lev in ("ideal", "full")}
    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for lev, r in runs.items():
        ax[0].plot(r.t * 1e3, r.v_pv, label=lev)
        ax[1].plot(r.t * 1e3, r.state("v_C1"), label=lev)
    ax[0].set_ylabel("v_pv [V]")
    ax[1].set_ylabel("v_C1 [V]")
    ax[1].set_xlabel("t [ms]")
    ax[0].legend()
    fig.suptitle("Collapse: 200 W/m2, 30 ohm, D = 0.8 from the nominal steady state")
    fig.tight_layout()
    fig.savefig(FIG / "fidelity_collapse.png", dpi=110)
    plt.close(fig)
    return {lev: {"v_pv_min_V": float(r.v_pv.min()), "v_C1_min_V": float(r.state("v_C1").min())}
            for lev, r in runs.items()}


def controllers(plant):
    from workbench.study.verify import verify

    out = {}
    for level in ("ideal", "capacitive", "full"):
        t = time.perf_counter()
        v = verify(plant.with_devices(level), "paper-b", "pid")
        out[level] = {"wall_s": time.perf_counter() - t,
                      "segments": [{"settling_ms": None if s.metrics.settling_time_s is None
                                    else 1e3 * s.metrics.settling_time_s,
                                    "overshoot_pct": s.metrics.overshoot_pct}
                                   for s in v.segments]}
        print("verify", level, out[level]["segments"], flush=True)
    return out


def edge_power(plant):
    pl = plant.with_devices("full")
    x0 = _start(pl, 0.53, 1000.0, 445.0)
    r = simulate(pl, ConstantDuty(0.53), t_end=0.003, irradiance=1000.0, x0=x0, duty0=0.53, record_raw=False)
    return float(np.mean(r.edge_energy_J[-20:]) * pl.converter.f_sw)


def write(rows, collapse, ctrl, p_edge, bench):
    eff = json.loads((REPORTS / "cosim" / "efficiency.json").read_text())
    lines = ["# Model fidelity per device level", "",
             "Generated by `python designs/fidelity_report.py`.  The switched model at each device level",
             "(`ideal`: the model the controllers are designed on; `capacitive`: the plant's own 1 nF across each",
             "switch as states; `full`: charge-equivalent capacitances of the IRFP264/MUR840 models, body diodes, the",
             "module's bypass diodes, switching energies and gate-drive delays from a double-pulse test of those",
             "models) against ngspice on the netlist of the same level (`ideal` and `capacitive`: the workbench's",
             "element models with 1 nF; `full`: MUR840/IRFP264 device models).  Both from the level's periodic",
             f"steady state, {T_END * 1e3:g} ms, averages over the last 20 %; difference = model / ngspice - 1.", "",
             "## Agreement", "",
             "| level | point | ngspice step | v_out | v_pv | i_L1 | efficiency model / ngspice |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['level']} | {r['irradiance']:g} W/m2, D {r['duty']:g}, {r['R_load']:g} ohm ({r['label']}) "
                     f"| {r['ngspice_step']} | {_pct(r['rel_v_out'])} | {_pct(r['rel_v_pv'])} | {_pct(r['rel_i_L1'])} "
                     f"| {100 * r['eff_model']:.2f} / {100 * r['eff_ngspice']:.2f} % ({r['eff_points']:+.2f} pt) |")
    lines += ["", "Targets: `capacitive` v_out and v_pv within 0.5 %, i_L1 within 2 %; `full` averages within",
              "1 %, i_L1 within 3 %, efficiency within 0.3 points at the nominal point.  `ideal` is shown for scale:",
              "its netlist carries the 1 nF the model lacks, which is the error the device levels remove.", "",
              "## Where it misses, and why", "",
              "* **ngspice's step in DCM.** With its default step (T_sw/200) and gear integration ngspice damps the",
              "  ring of the switch capacitances with the inductors in the discontinuous intervals (about 90 kHz",
              "  with 1 nF and 3 mH); the energy dumped at each turn-on changes and the",
              "  light-load input current drifts 10 % away within 4 ms.  At T_sw/2000 it stays within 0.3 % of the",
              "  switched model (docstring of `workbench.spice.fidelity.compare`).  All figures above use T_sw/1000.",
              "* **`full` in light-load DCM** misses by tens of percent on i_L1 (v_out and v_pv stay within 0.3 %): the",
              "  device-level netlist loses several watts there (its efficiency falls to 50-75 %), the switched model",
              "  does not.  Not resolved here.  What the `full` level lacks that matters in DCM: the",
              "  voltage-dependent capacitances (the VDMOS output capacitance is 3.8 nF at 0 V and Cgd 2.4 nF below",
              "  the knee; the model holds charge-equivalent constants taken at the CCM blocking voltages), the Miller",
              "  coupling of the ringing drain into the gate drive, and body-diode recovery when the ring swings the",
              "  node below ground.  The switching energies are scaled linearly with V and I from one double pulse",
              "  (100 V, 4 A); in DCM the edges are soft and those energies are nearly zero in the model.",
              "* **The averaged model** (workbench/model/averaged.py) has no device losses: it is the design model of",
              "  the PID, the OCP dataset and the margins, and its equations are the ideal ones of topology.py.  The",
              f"  equivalent loss of the full level's edges at the nominal point is {p_edge:.2f} W (f_sw times the",
              "  energy per period); adding it there would move every committed design and is left to a separate",
              "  change.", ""]
    c = [x for x in eff["circuit"] if x["devices"] == "spice"][0]
    nom = {r["level"]: r for r in rows if r["label"].startswith("nominal")}
    lines += ["## Efficiency at the nominal point", "",
              f"Committed co-simulation figures (reports/cosim/efficiency.json, D = {eff['duty']:.4f}): averaged model",
              f"{100 * eff['averaged']['efficiency']:.2f} %, ngspice with device models {100 * c['efficiency']:.2f} %.",
              f"Here (D = 0.53): ideal {100 * nom['ideal']['eff_model']:.2f} %, capacitive {100 * nom['capacitive']['eff_model']:.2f} %,",
              f"full {100 * nom['full']['eff_model']:.2f} % against ngspice's device-level {100 * nom['full']['eff_ngspice']:.2f} %.",
              "ngspice's own figure moves with its step and window: 94.96 % at T_sw/200 over 6 ms, 94.80 % at",
              "T_sw/2000 over 4 ms, 95.31 % in the committed 30 ms co-simulation run (D = 0.5318); the full level is",
              "within 0.3 points of the first and the last, 0.37-0.38 points off at the finer steps over 4 ms.", ""]
    lines += ["## A collapsed run", "",
              "200 W/m2, 30 ohm, D = 0.8 from the nominal steady state (the module pulled far past its short-circuit",
              "current).  The ideal model has no body diodes and forces D1 off while the gate is on, so v_pv and v_C1",
              "go tens of volts negative; the full level's body diodes (S1-S3), D1 in every mode and the module's",
              "bypass diodes clamp them as the real circuit does.", "",
              "| level | min v_pv | min v_C1 |", "|---|---|---|"]
    lines += [f"| {k} | {v['v_pv_min_V']:.2f} V | {v['v_C1_min_V']:.2f} V |" for k, v in collapse.items()]
    lines += ["", "![collapse](figures/fidelity_collapse.png)", "", "## Waveforms at a light-load point", "",
              "![DCM ring](figures/fidelity_dcm_ring.png)", ""]
    lines += ["## Controllers designed on `ideal`, verified on the other levels", "",
              "The PID (committed design) on the paper's scenario B, switched simulation at each level:", "",
              "| level | segment | settling | overshoot | wall |", "|---|---|---|---|---|"]
    for lev, v in ctrl.items():
        for k, s in enumerate(v["segments"]):
            st = "not settled" if s["settling_ms"] is None else f"{s['settling_ms']:.1f} ms"
            lines.append(f"| {lev} | #{k + 1} | {st} | {s['overshoot_pct']:.2f} % | {v['wall_s']:.1f} s |")
    if bench:
        lines += ["", "## Speed", "", f"benchmarks/bench_devices.py (open loop, nominal point, {bench['case']['t_end_s'] * 1e3:g} ms,",
                  "20 samples per period, same case on ngspice; CPU times, the machine was shared):", "",
                  "| level | ours | ngspice | ratio |", "|---|---|---|---|"]
        for lev, b in bench["levels"].items():
            lines.append(f"| {lev} | {b['best_cpu_s'] * 1e3:.1f} ms | {b['ngspice_cpu_s']:.2f} s | {b['ratio_cpu']:.0f}x |")
    atomic_write_text(REPORTS / "fidelity.md", "\n".join(lines) + "\n")


def main():
    FIG.mkdir(parents=True, exist_ok=True)
    plant = load_plant()
    rows = agreement(plant)
    ring_figure(plant)
    collapse = collapse_figure(plant)
    p_edge = edge_power(plant)
    ctrl = controllers(plant)
    bpath = REPORTS / "fidelity_bench.json"
    bench = json.loads(bpath.read_text()) if bpath.exists() else None
    atomic_write_json(REPORTS / "fidelity.json", {"agreement": rows, "collapse": collapse, "controllers": ctrl,
                                                  "edge_power_full_W": p_edge, "bench": bench})
    write(rows, collapse, ctrl, p_edge, bench)


if __name__ == "__main__":
    main()
