"""Software-in-the-loop results and the quantisation study of the exported controllers.

For each exportable controller (pid, baseline-pid, ann, ann-improved) and each paper scenario:

* **double, lockstep**: the Python controller and the double-precision C (compiled by the host gcc,
  loaded by ctypes) fed the same measurements every period; the duty sequences compared bit for
  bit (the ANN controllers' network is evaluated in the same fixed order in both: ``FastAnn``'s
  compiled evaluator and the C);
* **float, closed loop**: the float C in the loop on its own against the Python controller's run:
  the largest duty difference and every segment's settling-time difference;
* **quantised, closed loop**: the Python controller with a 12-bit ADC on v_out (0-400 V), v_pv
  (0-50 V), the irradiance (0-1500 W/m2) and the temperature (-50-100 degC), and a 100 MHz PWM
  timer at 30 kHz (3333 counts per period): settling, overshoot, steady-state error against the
  unquantised run, and the limit cycle in the last 10 % of each segment (peak-to-peak of the
  period-averaged output and of the duty in timer counts).

Writes ``reports/sil/sil.json``, ``reports/sil/quantisation.json`` and ``reports/sil/README.md``
(and the Cortex-M4F sizes).  Run: ``python -m workbench.pipeline.steps.sil [--out reports/sil] [--scenarios paper-a,...]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from workbench.core.io import atomic_write_text
from workbench.core.progress import configure_logging  # noqa: E402
from workbench.export.build import cross_compile
from workbench.export.emit import EXPORTABLE, build_exportable, export_c
from workbench.export.sil import CController, Float32Measurements, Lockstep
from workbench.model.plant import load_plant
from workbench.sim.metrics import tail_window
from workbench.sim.quantise import Adc, Quantisation
from workbench.study.verify import verify

log = logging.getLogger(__name__)

SCENARIOS = ("paper-a", "paper-b", "paper-c", "paper-d")
QUANT = Quantisation(adc={"v_out": Adc(12, 400.0), "v_pv": Adc(12, 50.0), "irradiance": Adc(12, 1500.0),
                          "temperature": Adc(12, 150.0, -50.0)}, timer_hz=100e6)


def _settling(v):
    return [s.metrics.settling_time_s for s in v.segments]


def _dsettle(a, b):
    out = []
    for x, y in zip(a, b):
        out.append(None if (x is None) != (y is None) else (0.0 if x is None else abs(x - y)))
    return out


def _tail_cycles(v, counts: int) -> list[dict]:
    p = v.result.period
    out = []
    for s in v.segments:
        m = s.metrics
        # per-period averages stamped at the period's start: the one on t_end is the next segment's
        sel = tail_window(p.t_s, m.t_start_s, m.t_end_s, include_end=False)
        out.append({"v_out_pp_V": float(np.ptp(p.v_out_V[sel])),
                    "duty_pp_counts": float(np.ptp(p.duty[sel]) * counts)})
    return out


def sil(plant, name: str, scenarios, work: Path) -> dict:
    dd, df = work / f"{name}-double", work / f"{name}-float"
    export_c(name, plant, dd, precision="double")
    export_c(name, plant, df, precision="float")
    rows = []
    for scn in scenarios:
        row = {"scenario": scn}
        lock = Lockstep(build_exportable(name, plant), CController(dd, plant))
        ref = verify(plant, scn, lock, controller_name=name)
        a, b = np.array(lock.duties_a), np.array(lock.duties_b)
        row["steps"] = int(a.size)
        row["double_identical"] = bool(np.array_equal(a.view(np.int64), b.view(np.int64)))
        row["double_max_abs_diff"] = float(np.max(np.abs(a - b)))
        vf = verify(plant, scn, CController(df, plant), controller_name=f"c:{name}-float")
        row["float_max_abs_duty_diff"] = float(np.max(np.abs(vf.result.period.duty - ref.result.period.duty)))
        # the floor of any float build: the Python controller itself on float32-rounded measurements
        v32 = verify(plant, scn, Float32Measurements(build_exportable(name, plant)), controller_name=f"{name}-f32-inputs")
        row["float32_inputs_max_abs_duty_diff"] = float(np.max(np.abs(v32.result.period.duty - ref.result.period.duty)))
        row["float32_inputs_settling_abs_diff_s"] = _dsettle(_settling(ref), _settling(v32))
        row["settling_python_s"] = _settling(ref)
        row["settling_float_s"] = _settling(vf)
        row["float_settling_abs_diff_s"] = _dsettle(_settling(ref), _settling(vf))
        rows.append(row)
        log.info(f"  {name} {scn}: double identical {row['double_identical']}, float max |dd| "
              f"{row['float_max_abs_duty_diff']:.2e}")
    return {"controller": name, "runs": rows}


def quantisation(plant, name: str, scenarios) -> dict:
    counts = QUANT.counts(plant.converter.f_sw)
    rows = []
    for scn in scenarios:
        base = verify(plant, scn, name)
        q = verify(plant, scn, name, quantisation=QUANT)
        segs = []
        for s0, s1, c0, c1 in zip(base.segments, q.segments, _tail_cycles(base, counts), _tail_cycles(q, counts)):
            m0, m1 = s0.metrics, s1.metrics
            segs.append({"v_ref_V": m0.v_ref_V, "irradiance_W_m2": m0.irradiance_W_m2, "feasible": m0.feasible,
                         "settling_s": [m0.settling_time_s, m1.settling_time_s],
                         "overshoot_pct": [m0.overshoot_pct, m1.overshoot_pct],
                         "steady_state_error_V": [m0.steady_state_error_V, m1.steady_state_error_V],
                         "tail_v_out_pp_V": [c0["v_out_pp_V"], c1["v_out_pp_V"]],
                         "tail_duty_pp_counts": [c0["duty_pp_counts"], c1["duty_pp_counts"]],
                         "settled": [m0.settled, m1.settled]})
        rows.append({"scenario": scn, "segments": segs})
        log.info(f"  quantised {name} {scn}: done")
    return {"controller": name, "runs": rows}


def _fmt(x, f="{:.1f}", scale=1.0):
    return "-" if x is None else f.format(x * scale)


def _derivative_note(plant) -> list[str]:
    """What one ADC code of v_out does to each PID's duty through its derivative term (computed)."""
    lsb, n = QUANT.adc["v_out"].lsb, QUANT.counts(plant.converter.f_sw)
    out = []
    for name in ("pid", "baseline-pid"):
        c = build_exportable(name, plant)
        g = c.gains
        kd = g.kd / (g.tf_s + c.dt)
        out.append(f"* {name}: one v_out code ({lsb * 1e3:.0f} mV) moves the duty by {g.kp * lsb:.2e} through kp and "
                   f"by {kd * lsb:.2e} ({kd * lsb * n:.0f} counts) through the filtered derivative "
                   f"(kd / (tf + dt) = {kd:.3g} per V).")
    a = build_exportable("ann-improved", plant)
    if getattr(a, "kd_residual", 0.0) > 0.0 or getattr(a, "kp_residual", 0.0) > 0.0:
        dt = 1.0 / plant.converter.f_sw
        kd = a.kd_residual / (a.tf_residual_s + dt)
        out.append(f"* ann-improved (its residual PD): one v_out code moves the duty by {a.kp_residual * lsb:.2e} "
                   f"through kp_residual and by {kd * lsb:.2e} ({kd * lsb * n:.0f} counts) through the filtered "
                   f"derivative (kd / (tf + dt) = {kd:.3g} per V), beside the network's own slope.")
    return out + ["", "A controller whose duty toggles between ADC codes shows it as the tail duty p-p below.", ""]


def _floor_note(sil_rows, off, plant) -> list[str]:
    """Why the rows beyond the bounds are: measured against the float32-measurement floor (computed)."""
    runs = {(c["controller"], r["scenario"]): r for c in sil_rows for r in c["runs"]}
    floored = [(c, s) for c, s in off if (runs[c, s].get("float32_inputs_max_abs_duty_diff") or 0.0) > 1e-5]
    rest = [(c, s) for c, s in off if (c, s) not in floored]
    out = []
    if floored:
        names = sorted({c for c, _ in floored})
        gains = []
        for name in names:
            ctl = build_exportable(name, plant)
            g = getattr(ctl, "gains", None)
            if g is not None and g.kd > 0.0:
                ulp = float(np.spacing(np.float32(250.0)))
                k = g.kd / (g.tf_s + ctl.dt)
                gains.append(f"{name}'s derivative, kd / (tf + dt) = {k:.3g} per V, turns one float32 ulp of a 250 V "
                             f"output ({ulp:.2g} V) into {k * ulp:.1e} of duty, and through its filter's pole "
                             f"tf / (tf + dt) a run of such roundings into up to kd ulp / dt = "
                             f"{g.kd * ulp / ctl.dt:.1e}")
        out += ["", "On " + ", ".join(f"{c} on {s}" for c, s in floored) + " the Python controller alone, fed its "
                "measurements rounded to float32, already moves that far from itself (last column: "
                + ", ".join(f"{runs[c, s]['float32_inputs_max_abs_duty_diff']:.2e}" for c, s in floored)
                + "), so no float build of that design can meet the bound: the rounding of the measurement, not the "
                "C's arithmetic, sets it" + ("; " + "; ".join(gains) if gains else "") + "."]
        far = [(c, s) for c, s in floored if runs[c, s]["float_max_abs_duty_diff"] > 1e-3]
        if far:
            out += ["", "On " + ", ".join(f"{c} on {s}" for c, s in far) + " the float run is far above that floor: "
                    "the closed loops have drifted apart at a mode decision (a hand-over between loops) that the "
                    "rounding decides differently; the double C, like the Python, decides it identically."]
        t_sw = 1.0 / plant.converter.f_sw
        for c, sc in floored:
            fc = [x for x in runs[c, sc]["float_settling_abs_diff_s"] if x is not None]
            fp = [x for x in runs[c, sc].get("float32_inputs_settling_abs_diff_s", []) if x is not None]
            worst_c, worst_p = max(fc, default=0.0), max(fp, default=0.0)
            verdict = "within" if worst_c <= t_sw else "beyond"
            out += ["", f"{c} on {sc}: the largest settling difference is {worst_c * 1e6:.1f} us for the float C and "
                    f"{worst_p * 1e6:.1f} us for the Python controller on float32 measurements, {verdict} one switching "
                    f"period ({t_sw * 1e6:.1f} us)."]
    if rest:
        out += ["", "On " + ", ".join(f"{c} on {s}" for c, s in rest) + " the float32 measurements alone stay within "
                "1e-5 (last column): the excess is the float arithmetic of the controller itself."]
    return out


def markdown(sil_rows, quant_rows, sizes, plant) -> str:
    n = QUANT.counts(plant.converter.f_sw)
    L = ["# Controllers in C: software in the loop, float32, Cortex-M4F, quantisation", "",
         "Generated by `python -m workbench.pipeline.steps.sil`. Exports by `workbench export-c`; the C compiled by "
         "the host gcc with `-std=c99 -O2 -Wall -Wextra -Werror -pedantic -ffp-contract=off -fno-fast-math` and run "
         "through ctypes in the switched simulation.", "",
         "## Double precision: the duty sequence against the Python controller (lockstep, same measurements)", "",
         "| controller | scenario | steps | bit-identical | max abs diff |",
         "|---|---|---|---|---|"]
    for c in sil_rows:
        for r in c["runs"]:
            L.append(f"| {c['controller']} | {r['scenario']} | {r['steps']} | {'yes' if r['double_identical'] else 'no'} "
                     f"| {r['double_max_abs_diff']:.2e} |")
    L += ["", "The ANN controllers' Python network (`FastAnn`, the compiled `workbench.ann.law.net_eval`) sums each "
          "neuron's products left to right with the bias last and calls the C library's `tanh`, as the C does, so "
          "the whole controller (interlock, charge mode, caps, governor, integrator) is bit-identical too.", "",
          "## Float precision: the float C alone in the loop against the Python controller", "",
          "The last column is the Python controller itself with its measurements rounded to float32 (as a float "
          "export's measurement struct holds them), against the same controller on the unrounded ones: what the "
          "rounding of the measurement alone does to the duty in closed loop, a floor under any float build's "
          "difference whatever its arithmetic.", "",
          "| controller | scenario | max abs duty diff | largest settling difference | Python on float32 measurements |",
          "|---|---|---|---|---|"]
    for c in sil_rows:
        for r in c["runs"]:
            ds = [x for x in r["float_settling_abs_diff_s"] if x is not None]
            mismatch = any(x is None for x in r["float_settling_abs_diff_s"])
            floor = r.get("float32_inputs_max_abs_duty_diff")
            L.append(f"| {c['controller']} | {r['scenario']} | {r['float_max_abs_duty_diff']:.2e} | "
                     f"{(max(ds) * 1e6 if ds else 0):.1f} us{' (settled in one run only)' if mismatch else ''} | "
                     f"{'-' if floor is None else f'{floor:.2e}'} |")
    t_sw = 1.0 / plant.converter.f_sw
    off = [(c["controller"], r["scenario"]) for c in sil_rows for r in c["runs"]
           if r["float_max_abs_duty_diff"] > 1e-5 or any(x is None or x > t_sw for x in r["float_settling_abs_diff_s"])]
    L += ["", f"One switching period is {1e6 * t_sw:.1f} us. The float PID keeps its integrators and its rate-limited "
          "reference as compensated sums (TwoSum: in a plain float state of about 0.5, resolution 6e-8, much of the PI's "
          "increment ki dt e, 1.8e-6 per volt of error, would be lost every period)."]
    if off:
        L += ["", "Beyond 1e-5 or one period: " + ", ".join(f"{c} on {s}" for c, s in off) + "."] + _floor_note(sil_rows, off, plant)
    L += ["",
          "## Cortex-M4F build (`arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2`)", "",
          "| controller | precision | text [B] | data [B] | bss [B] | external symbols |", "|---|---|---|---|---|---|"]
    for s in sizes:
        L.append(f"| {s['controller']} | {s['precision']} | {s['text_bytes']} | {s['data_bytes']} | {s['bss_bytes']} "
                 f"| {', '.join(s['undefined']) or '-'} |")
    L += ["", "A double export on the M4F calls the software double routines (`__aeabi_d*`); the float export needs "
          "only `tanhf`/`sqrtf` (the FPU does the rest).", "",
          f"## Quantisation: 12-bit ADC, 100 MHz PWM timer at {plant.converter.f_sw / 1e3:g} kHz ({n} counts)", "",
          "ADC ranges: v_out 0-400 V (98 mV per code), v_pv 0-50 V (12 mV), irradiance 0-1500 W/m2, temperature "
          "-50-100 degC. Each cell: unquantised / quantised. Limit cycle: peak-to-peak of the period-averaged output "
          "and of the duty in timer counts over the last 10 % of the segment.", "",
          ] + _derivative_note(plant) + [
          "| controller | scenario, segment | settling [ms] | overshoot [%] | steady-state error [V] | tail v_out p-p [V] "
          "| tail duty p-p [counts] |", "|---|---|---|---|---|---|---|"]
    for c in quant_rows:
        for r in c["runs"]:
            for k, s in enumerate(r["segments"]):
                st = " / ".join(_fmt(x, "{:.1f}", 1e3) for x in s["settling_s"])
                L.append(f"| {c['controller']} | {r['scenario']} #{k + 1}: {s['v_ref_V']:g} V, {s['irradiance_W_m2']:g} W/m2 "
                         f"| {st} | {s['overshoot_pct'][0]:.2f} / {s['overshoot_pct'][1]:.2f} "
                         f"| {s['steady_state_error_V'][0]:.3f} / {s['steady_state_error_V'][1]:.3f} "
                         f"| {s['tail_v_out_pp_V'][0]:.3f} / {s['tail_v_out_pp_V'][1]:.3f} "
                         f"| {s['tail_duty_pp_counts'][0]:.1f} / {s['tail_duty_pp_counts'][1]:.1f} |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("reports/sil"))
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--controllers", default=",".join(EXPORTABLE))
    ap.add_argument("--render", action="store_true", help="only rewrite README.md from the JSON files in --out")
    args = ap.parse_args(argv)
    configure_logging()
    plant = load_plant()
    if args.render:
        sj = json.loads((args.out / "sil.json").read_text())
        qj = json.loads((args.out / "quantisation.json").read_text())
        atomic_write_text(args.out / "README.md", markdown(sj["controllers"], qj["controllers"], sj["cortex_m4f"], plant))
        return 0
    scenarios = args.scenarios.split(",")
    names = args.controllers.split(",")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="wb-sil-study-") as tmp:
        work = Path(tmp)
        sil_rows = [sil(plant, n, scenarios, work) for n in names]
        sizes = []
        for n in names:
            for prec in ("double", "float"):
                d = export_c(n, plant, work / f"m4-{n}-{prec}", precision=prec)
                s = cross_compile(d, work / f"{n}-{prec}.o")
                sizes.append({"controller": n, "precision": prec, **{k: s[k] for k in
                              ("text_bytes", "data_bytes", "bss_bytes", "undefined")}})
    quant_rows = [quantisation(plant, n, scenarios) for n in names]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    meta = {"generated_by": "workbench/pipeline/steps/sil.py", "wall_s": round(time.perf_counter() - t0, 1)}
    atomic_write_text(out / "sil.json", json.dumps({**meta, "controllers": sil_rows, "cortex_m4f": sizes}, indent=1) + "\n")
    atomic_write_text(out / "quantisation.json", json.dumps({**meta, "quantisation": QUANT.to_dict(),
                                                              "controllers": quant_rows}, indent=1) + "\n")
    atomic_write_text(out / "README.md", markdown(sil_rows, quant_rows, sizes, plant))
    log.info(f"wrote {out} in {meta['wall_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
