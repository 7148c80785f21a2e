"""Converter efficiency at the nominal point: the device-level circuit against the averaged model.

Runs the open-loop converter at the duty of the nominal operating point (1000 W/m2, 250 V) in
ngspice with the ideal device level (the workbench's element models) and with the device level
(MUR840 diode model, IRFP264 VDMOS model with its capacitances, 1 nF), from the averaged steady
state, and compares output power / PV power over the last 20 ms with the averaged model's
(whose losses are the conduction terms of the model file: R_DS(on), diode V_F and R_D, DCR, ESR).
Writes ``reports/cosim/efficiency.json``.
"""

from __future__ import annotations

import logging

import numpy as np

from workbench.core.io import atomic_write_json
from workbench.core.paths import reports_dir
from workbench.model.operating import operating_point
from workbench.model.plant import load_plant
from workbench.model.pv import current
from workbench.pipeline.steps._command import run_command
from workbench.spice.netlist import netlist
from workbench.spice.ngspice import run_transient

log = logging.getLogger(__name__)

OUT = reports_dir() / "cosim" / "efficiency.json"


def measure(plant, op, devices: str, t_end: float = 0.06, last_s: float = 0.02) -> dict:
    res = run_transient(netlist(plant, duty=op.duty, irradiance=op.irradiance_W_m2, R_load=op.load_ohm,
                                t_end=t_end, x0=op.x, devices=devices))
    fine = res.resample(plant.converter.t_sw / 200)
    m = fine.t_s >= t_end - last_s
    v_out, v_pv = fine["v_out"][m], fine["v_pv"][m]
    p_out = float(np.mean(v_out ** 2) / op.load_ohm)
    p_pv = float(np.mean(v_pv * current(v_pv, plant.pv.at(op.irradiance_W_m2, op.temperature_C))))
    return {"devices": devices, "c_oss_F": plant.converter.c_oss, "v_out_V": float(v_out.mean()),
            "v_pv_V": float(v_pv.mean()), "p_out_W": p_out, "p_pv_W": p_pv, "efficiency": p_out / p_pv,
            "ngspice_wall_s": res.wall_s}


def run() -> dict:
    """Measure the efficiency at the nominal point and write :data:`OUT`; returns what it wrote."""
    plant = load_plant()
    op = operating_point(plant, 1000.0, 250.0)
    rows = [measure(plant.with_converter(c_oss=10e-12), op, "ideal"), measure(plant, op, "spice")]
    data = {"irradiance_W_m2": op.irradiance_W_m2, "v_ref_V": op.v_ref_V, "duty": op.duty,
            "averaged": {"v_out_V": op.v_out_V, "v_pv_V": op.v_pv_V, "p_out_W": op.p_out_W,
                         "p_pv_W": op.p_pv_W, "efficiency": op.efficiency},
            "circuit": rows}
    atomic_write_json(OUT, data)
    for r in rows:
        log.info(f"{r['devices']:>5}: v_out {r['v_out_V']:.2f} V, efficiency {r['efficiency']:.4f} "
                 f"(averaged model {op.efficiency:.4f})")
    return data


def main(argv=None) -> int:
    import argparse

    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    return run_command("device-efficiency", run, log)


if __name__ == "__main__":
    raise SystemExit(main())
