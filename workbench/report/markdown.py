"""Figures and Markdown of the full report, generated from the JSON/CSV the steps wrote.

Nothing here computes a result: every number is read from ``reports/**.json`` (our results) or
``models/paper/tables.json`` (the paper's, as printed), so the report cannot disagree with the
data it shows.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..core.io import atomic_savefig, atomic_write_text
from ..core.paths import checkout_root, paper_tables_path
from ..study.falsify import SAMPLES_PER_PERIOD

__all__ = ["write_report", "load_metrics", "paper_segments", "scenario_table", "discussion", "headline_table"]

REPO = checkout_root() or Path.cwd()
PAPER = paper_tables_path()
LABELS = {"pid": "PID (optimised, ours)", "baseline-pid": "PID (classical baseline, ours)",
          "ann": "ANN (paper's network, ours)", "ann-improved": "ANN with steady-state anchors, start-up charge, maximum-power cap (ours)", "pi": "PI (harness)"}
PAPER_TABLE = {"paper-a": "table_II", "paper-b": "table_III", "paper-c": "table_IV", "paper-d": "table_V"}


def load_metrics(out: Path, scenario: str, controller: str) -> list[dict]:
    """Segments of ``reports/scenarios/<scenario>/<controller>/metrics.json``."""
    return json.loads((out / "scenarios" / Path(scenario).stem / controller / "metrics.json").read_text())


def _waveform(out: Path, scenario: str, controller: str) -> dict[str, np.ndarray]:
    with open(out / "scenarios" / Path(scenario).stem / controller / "waveform.csv") as fh:
        rows = list(csv.reader(fh))
    head, data = rows[0], np.array(rows[1:], dtype=float)
    return {h: data[:, i] for i, h in enumerate(head)}


def paper_segments(scenario: str) -> list[dict]:
    """The paper's per-segment figures for a scenario: ``[{"ann": {...}, "pid": {...}}, ...]``.

    Empty for a scenario the paper does not have.
    """
    if scenario not in PAPER_TABLE:
        return []
    t = json.loads(PAPER.read_text())[PAPER_TABLE[scenario]]
    if scenario == "paper-a":
        return [{"ann": t["ann"], "pid": t["pid"]}]
    return [{"ann": s["ann"], "pid": s["pid"]} for s in t["segments"]]


def _f(x, scale=1.0, fmt="{:.1f}"):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return fmt.format(x * scale)


def _row(label: str, m: dict, *, ours: bool) -> str:
    if ours:
        verdict = "settled" if m["settled"] else f"**not settled** ({m['reason']})"
        if not m["feasible"]:
            verdict += f"; power-limited, reachable {m['v_reachable_V']:.1f} V"
        if m.get("pv_collapsed"):
            verdict += "; **PV voltage collapsed**"
    else:
        verdict = "settled" if m.get("settled") else "not settling"
    return (f"| {label} | {_f(m.get('rise_time_s'), 1e3)} | {_f(m.get('overshoot_pct'), 1, '{:.2f}')} "
            f"| {_f(m.get('overshoot_V'), 1, '{:.2f}')} | {_f(m.get('settling_time_s'), 1e3)} "
            f"| {_f(m.get('steady_state_error_V'), 1, '{:.2f}')} | {verdict} |")


def scenario_table(out: Path, scenario: str, controllers) -> str:
    """Markdown table of one scenario: the paper's ANN and PID beside every controller of ours."""
    ours = {c: load_metrics(out, scenario, c) for c in controllers}
    paper = paper_segments(scenario)
    lines = ["| controller | rise [ms] | overshoot [%] | overshoot [V] | settling [ms] | steady-state error [V] | verdict |",
             "|---|---:|---:|---:|---:|---:|---|"]
    first = next(iter(ours.values()))
    for k, seg in enumerate(first):
        lines.append(f"| **segment {k + 1}: {seg['v_ref_V']:g} V, {seg['irradiance_W_m2']:g} W/m2, "
                     f"t = {seg['t_start_s']:.2f}-{seg['t_end_s']:.2f} s** | | | | | | |")
        if k < len(paper):
            lines.append(_row("paper: ANN", paper[k]["ann"], ours=False))
            lines.append(_row("paper: PID", paper[k]["pid"], ours=False))
        for c in controllers:
            lines.append(_row(LABELS.get(c, c), ours[c][k], ours=True))
    return "\n".join(lines)


def _plot_scenario(out: Path, scenario: str, controllers) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2, a3) = plt.subplots(3, 1, sharex=True, figsize=(8, 8), gridspec_kw={"height_ratios": [2, 1, 1]})
    ref = None
    for c in controllers:
        w = _waveform(out, scenario, c)
        ref = w
        a1.plot(w["t_s"], w["v_out_V"], lw=1, label=LABELS.get(c, c))
        a2.plot(w["t_s"], w["duty"], lw=0.8, label=c)
        a3.plot(w["t_s"], w["v_pv_V"], lw=0.8, label=c)
    a1.plot(ref["t_s"], ref["v_ref_V"], "k--", lw=1, label="reference")
    a1.set_ylabel("v_out [V]")
    a2.set_ylabel("duty [-]")
    a3.set_ylabel("v_pv [V]")
    a3.set_xlabel("time [s]")
    ax = a1.twinx()
    ax.plot(ref["t_s"], ref["irradiance_W_m2"], color="0.6", lw=0.8, ls=":")
    ax.set_ylabel("irradiance [W/m2] (dotted)", color="0.5")
    a1.legend(fontsize=7, loc="lower right")
    a1.set_title(f"{scenario} on the switched simulation")
    for a in (a1, a2, a3):
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    path = out / "figures" / f"{Path(scenario).stem}.png"
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return path


def discussion(out: Path, scenarios, controllers) -> str:
    """Findings generated from the numbers: who settles, who is fastest, where the paper differs."""
    lines = []
    for scn in scenarios:
        ours = {c: load_metrics(out, scn, c) for c in controllers}
        paper = paper_segments(scn)
        for k, seg in enumerate(next(iter(ours.values()))):
            where = f"{scn} segment {k + 1} ({seg['v_ref_V']:g} V, {seg['irradiance_W_m2']:g} W/m2)"
            settled = {c: m[k]["settling_time_s"] for c, m in ours.items() if m[k]["settled"]}
            if not seg["feasible"]:
                lines.append(f"- {where} is **power-limited**: the module cannot supply {seg['v_ref_V']:g} V "
                             f"across the load; the highest reachable output is {seg['v_reachable_V']:.1f} V, "
                             f"so a steady-state error of at least {seg['v_ref_V'] - seg['v_reachable_V']:.1f} V "
                             "is physics, not control."
                             + (" " + ", ".join(f"{LABELS.get(c, c)} collapsed the PV voltage"
                                                for c, m in ours.items() if m[k].get("pv_collapsed")) + "."
                                if any(m[k].get("pv_collapsed") for m in ours.values()) else ""))
            if settled:
                best = min(settled, key=settled.get)
                txt = (f"- {where}: fastest to settle is {LABELS.get(best, best)} in "
                       f"{settled[best] * 1e3:.0f} ms")
                if k < len(paper) and paper[k]["ann"].get("settling_time_s") is not None:
                    p = paper[k]["ann"]["settling_time_s"]
                    txt += (f" (the paper's ANN: {p * 1e3:.0f} ms, "
                            f"{'faster' if p < settled[best] else 'slower'} than ours)")
                not_settled = [LABELS.get(c, c) for c in controllers if c not in settled]
                if not_settled:
                    txt += f"; not settled: {', '.join(not_settled)}"
                lines.append(txt + ".")
            else:
                lines.append(f"- {where}: none of our controllers settles within the segment.")
    return "\n".join(lines)


def headline_table(out: Path, scenarios, controllers) -> str:
    """One line per segment: settling time and overshoot of the paper's ANN and PID and of ours."""
    head = "| scenario, segment | paper ANN | paper PID | " + " | ".join(LABELS.get(c, c) for c in controllers) + " |"
    lines = [head, "|---|" + "---|" * (2 + len(controllers))]

    def cell(m, ours):
        if ours and not m["feasible"]:
            tag = f"power-limited ({m['v_reachable_V']:.1f} V reachable): "
        else:
            tag = ""
        if ours and m.get("pv_collapsed"):
            return tag + "PV collapse"
        if not m.get("settled"):
            return tag + "not settled"
        ov = m.get("overshoot_pct")
        return tag + f"{m['settling_time_s'] * 1e3:.0f} ms" + ("" if ov is None else f", {ov:.1f} %")

    for scn in scenarios:
        ours = {c: load_metrics(out, scn, c) for c in controllers}
        paper = paper_segments(scn)
        for k, seg in enumerate(next(iter(ours.values()))):
            p = paper[k] if k < len(paper) else None
            row = [f"{scn} #{k + 1}: {seg['v_ref_V']:g} V, {seg['irradiance_W_m2']:g} W/m2",
                   cell(p["ann"], False) if p else "–", cell(p["pid"], False) if p else "–"]
            row += [cell(ours[c][k], True) for c in controllers]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def cosim_section(out: Path) -> list[str]:
    """Switched simulation beside the ngspice co-simulation (``reports/cosim/*.json``)."""
    folder = out / "cosim"
    runs = sorted(p for p in folder.glob("*.json") if p.name != "efficiency.json") if folder.exists() else []
    lines = ["## Switched simulation beside the ngspice co-simulation", "",
             "The same controller objects in closed loop on ngspice (`workbench cosim`); `ideal` is the "
             "netlist with the workbench's element models (10 pF switch capacitance), `spice` the device "
             "level (MUR840 model, IRFP264 VDMOS model, 1 nF). Produced by "
             "`python benchmarks/bench_cosim.py scenario <scenario> <controller> <devices> - <json>`.", ""]
    if not runs:
        return lines + ["(no co-simulation results in `reports/cosim/`)", ""]
    lines += ["| run | segment | settling switched / co-sim [ms] | overshoot switched / co-sim [%] | "
              "steady-state error switched / co-sim [V] | max per-period v_out difference [V] | co-sim CPU s per simulated s |",
              "|---|---|---:|---:|---:|---:|---:|"]
    for p in runs:
        d = json.loads(p.read_text())
        run = f"{d['scenario']} / {d['controller']} / {d['devices']}"
        dv = d["period_differences"]["v_out"]["max_abs"]
        for k, seg in enumerate(d["segments"]):
            st = seg["settling_time_s"]
            ov = seg["overshoot_pct"]
            ss = seg["steady_state_error_V"]
            lines.append(f"| {run} | {k + 1}: {seg['v_ref_V']['switched']:g} V | {_f(st['switched'], 1e3)} / "
                         f"{_f(st['cosim'], 1e3)} | {_f(ov['switched'], 1, '{:.2f}')} / {_f(ov['cosim'], 1, '{:.2f}')} | "
                         f"{_f(ss['switched'], 1, '{:.3f}')} / {_f(ss['cosim'], 1, '{:.3f}')} | "
                         + (f"{dv:.3f} | {d['cosim_cpu_s_per_simulated_s']:.0f} |" if k == 0 else " | |"))
    eff = folder / "efficiency.json"
    if eff.exists():
        e = json.loads(eff.read_text())
        lines += ["", f"Efficiency at {e['irradiance_W_m2']:g} W/m2, {e['v_ref_V']:g} V (D = {e['duty']:.4f}, "
                  f"open loop, `workbench/pipeline/steps/device_efficiency.py`): averaged model {e['averaged']['efficiency'] * 100:.2f} % "
                  "(conduction losses of the model file only); "
                  + "; ".join(f"ngspice `{r['devices']}` {r['efficiency'] * 100:.2f} % (v_out {r['v_out_V']:.2f} V)"
                              for r in e["circuit"])
                  + ". The difference between the device level and the others is what the averaged and switched "
                    "models leave out: switching and capacitive losses of the real devices."]
    return lines + [""]


def robustness_section(out: Path) -> list[str]:
    """The envelope-wide search of every controller (``<out>/falsify/<controller>/summary.json``)."""
    folder = out / "falsify"
    runs = sorted(p.parent for p in folder.glob("*/summary.json")) if folder.is_dir() else []
    if not runs:
        return []
    names = ("settling", "overshoot", "steady_state_error", "pv_collapse", "power_limit_hold")
    first = json.loads((runs[0] / "summary.json").read_text())
    from ..study.requirements import Requirements

    req = Requirements(**{k: v for k, v in first["requirements"].items() if k != "source"})
    lines = ["## Robustness: closed-loop search over the whole envelope", "",
             "`workbench falsify` searches the envelope (irradiance 200-1000 W/m2, reference 150-300 V, load "
             "0.5-2x, module temperature -10 to 70 degC; discharged or steady starts followed by one or two "
             "changes of reference, irradiance (step or ramp) or load) on the switched simulation for the worst "
             "case of each requirement: a Sobol design over half the budget, then differential evolution on the "
             "worst margin. Requirements (`workbench/data/designs/requirements.toml`):", ""]
    lines += [f"* {d}" for d in req.describe()]
    lines += ["", "A margin is (limit - value) / limit: negative means violated; 'not judged' where no case "
              "reached the requirement (for example the power-limit hold where the module cannot bring the "
              "output there within the segment).", "",
              "| controller | cases | with a violation | " + " | ".join(names) + " |",
              "|---|---|---|" + "---|" * len(names)]
    for run in runs:
        s = json.loads((run / "summary.json").read_text())
        cells = []
        for n in names:
            w = s["worst"].get(n)
            cells.append("not judged" if w is None else f"{w['margin']:+.3f} ({s['violations'][n]})")
        lines.append(f"| {s['controller']} | {s['cases']} | {s['cases_with_violation']} | " + " | ".join(cells) + " |")
    lines += ["", "Each cell: the worst margin and, in brackets, the number of cases violating the requirement. "
              "The worst cases, as scenario files that `workbench verify --scenario FILE --samples-per-period "
              f"{SAMPLES_PER_PERIOD}` replays (the search's sub-steps per period), and their waveforms:", ""]
    for run in runs:
        s = json.loads((run / "summary.json").read_text())
        rel = run.relative_to(out)
        lines.append(f"* `{s['controller']}`: [{rel}/worst.md]({rel}/worst.md), counterexamples in "
                     f"`{rel}/counterexamples/`; searched in {s['elapsed_s']:.0f} s with {s['workers']} worker(s).")
        worst = min((n for n in names if s["worst"].get(n)), key=lambda n: s["worst"][n]["margin"], default=None)
        if worst is not None and (run / "figures" / f"{worst}.png").exists():
            lines.append(f"  ![{s['controller']} worst {worst}]({rel}/figures/{worst}.png)")
    return lines + [""]


def _section(out: Path, rel_path: str, title: str) -> list[str]:
    """Embed a step's own summary (its links re-rooted at the report folder)."""
    path = out / rel_path
    if not path.exists():
        return [f"## {title}", "", f"(`{rel_path}` was not produced by this run)", ""]
    text = path.read_text().strip().splitlines()
    body = [ln.replace("## ", "### ", 1) if ln.startswith("## ") else ln for ln in text if not ln.startswith("# ")]
    rel = path.parent.relative_to(out)
    fixed = [ln.replace("](", f"]({rel}/") if "](" in ln and "://" not in ln else ln for ln in body]
    return [f"## {title}", ""] + fixed + [""]


def write_report(cfg) -> Path:
    """Write ``<cfg.out>/report.md`` and its figures from the step outputs."""
    from ..model.plant import load_plant

    out = Path(cfg.out)
    study = bool(getattr(cfg, "heading", None))  # a study of the user's plant (workbench study) names its own folder
    f_sw_khz = load_plant(cfg.plant).converter.f_sw / 1e3
    parts = ["# Reproducing (and checking) the paper: PID and ANN voltage control of a PV-fed high-gain boost converter",
             "",
             f"Generated by `workbench {'study' if study else 'report'}`; every number below is read from the JSON "
             f"the pipeline wrote (`{'./' if study else 'reports/'}**`) or, for the paper's, from "
             "`workbench/data/paper/tables.json`. All runs are on the switched "
             f"(PWM-level) simulation of the converter (checked against ngspice), sampled once per {f_sw_khz:g} kHz "
             "period with a one-period computation delay.",
             "",
             "Metric definitions (`workbench/sim/metrics.py`): rise time 10-90 % of the step; overshoot beyond the "
             "segment's target in the direction of the step, in V and in % of the segment's reference; settling "
             "time: entry into the 2 % band for good (with a minimum dwell); steady-state error: mean |v_ref - v_out| "
             "over the last 10 % of the segment. Segments whose reference the module cannot supply are judged on "
             "the highest reachable voltage. The paper gives no step times; ours are 0.6 s per segment from a "
             "discharged start.",
             ""]
    if getattr(cfg, "heading", None):
        parts[1:1] = ["", cfg.heading]
    headline = headline_table(out, cfg.scenarios, cfg.controllers)
    atomic_write_text(out / "headline.md", headline + "\n")
    parts += ["## Headline: settling time (2 % band) and overshoot per segment", "", headline, ""]
    for scn in cfg.scenarios:
        fig = _plot_scenario(out, scn, cfg.controllers)
        paper_ref = f" (paper {PAPER_TABLE[scn].replace('table_', 'Table ')})" if scn in PAPER_TABLE else " (not in the paper)"
        parts += [f"## Scenario {Path(scn).stem}{paper_ref}", "",
                  scenario_table(out, scn, cfg.controllers), "", f"![{scn}]({fig.relative_to(out)})", ""]
    parts += ["## What the numbers say", "", discussion(out, cfg.scenarios, cfg.controllers), ""]
    parts += _section(out, "pid/summary.md", "PID design and margins over the envelope")
    parts += _section(out, "ann/summary.md", "ANN training and margins")
    parts += _section(out, "ann/memory.md", "ANN with one control interval of memory")
    parts += _section(out, "dataset/summary.md", "Optimal-control dataset")
    parts += _section(out, "linearisation/summary.md", "Linearisation over the envelope")
    parts += robustness_section(out)
    parts += cosim_section(out)
    parts += _section(out, "fidelity.md", "Model fidelity per device level (`python -m workbench.pipeline.steps.fidelity`)")
    parts += _section(out, "sil/README.md", "Controllers in C (`python -m workbench.pipeline.steps.sil`)")
    fr = out / "frequency_response" / "sweep.json"
    if fr.exists():
        d = json.loads(fr.read_text())
        parts += ["## Model validation: switched vs averaged frequency response", "",
                  f"At {d['irradiance_W_m2']:g} W/m2, {d['v_ref_V']:g} V (D = {d['duty']:.4f}) the switched "
                  f"model's duty -> v_out response from {d['f_hz'][0]:.0f} Hz to {d['f_hz'][-1]:.0f} Hz agrees with "
                  f"the averaged linearisation times the modulator's zero-order hold within "
                  f"{d['max_error_db']:.2f} dB and {d['max_error_deg']:.2f} deg.", "",
                  "![frequency response](frequency_response/overlay.png)", ""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(parts))
    return path
