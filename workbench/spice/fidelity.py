"""Agreement of the switched model's device levels with ngspice on the matching netlist.

:func:`compare` runs one open-loop point on both: the switched simulation at a device level and
ngspice on the netlist of that level (``capacitive`` -> the plant's ``c_oss`` circuit with the
workbench's element models, ``full`` -> MUR840/IRFP264 device models, ``ideal`` -> the ideal
netlist, which carries the plant's ``c_oss`` as ngspice needs some switch capacitance).  Both start
from the same state, the level's periodic steady state (its switch-node voltages at 0 V in the
netlist, as ngspice's initial conditions there), and run the same window; the averages are taken
over its last 20 %.  The efficiency is ``<v_out^2>/R / <v_pv i_pv>`` (ngspice: exact time averages
of the products; the switched model: products of the period averages, whose ripple terms are
below 1e-4 here).

Used by ``tests/test_devices_ngspice.py``, ``benchmarks/bench_devices.py`` and
``designs/fidelity_report.py``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from ..core.errors import InfeasibleOperatingPoint, SolverFailed
from ..model.operating import steady_state_at_duty
from ..model.plant import Plant
from ..sim.interface import ConstantDuty
from ..sim.switched import simulate
from .netlist import netlist
from .ngspice import run_transient

__all__ = ["Agreement", "compare", "NETLIST_OF_LEVEL"]

#: Netlist device level that matches each level of the switched model.
NETLIST_OF_LEVEL = {"ideal": "ideal", "capacitive": "capacitive", "full": "full"}


@dataclass(frozen=True)
class Agreement:
    """One open-loop point on both simulators (averages over the last 20 % of the window).

    Attributes are SI values: ``*_model`` from the switched simulation, ``*_ngspice`` from ngspice;
    ``wall_model_s`` and ``wall_ngspice_s`` their wall times [s].
    """

    level: str
    irradiance: float
    duty: float
    R_load: float
    t_end: float
    v_out_model: float
    v_out_ngspice: float
    v_pv_model: float
    v_pv_ngspice: float
    i_L1_model: float
    i_L1_ngspice: float
    eff_model: float
    eff_ngspice: float
    wall_model_s: float
    wall_ngspice_s: float

    def rel(self, name: str) -> float:
        """Relative difference model/ngspice - 1 of ``v_out``, ``v_pv`` or ``i_L1``."""
        return getattr(self, f"{name}_model") / getattr(self, f"{name}_ngspice") - 1.0

    @property
    def eff_points(self) -> float:
        """Efficiency difference model - ngspice [percentage points]."""
        return 100.0 * (self.eff_model - self.eff_ngspice)

    def to_dict(self) -> dict:
        return dict(asdict(self), rel_v_out=self.rel("v_out"), rel_v_pv=self.rel("v_pv"), rel_i_L1=self.rel("i_L1"),
                    eff_points=self.eff_points)


def _start(plant: Plant, duty, g, R):
    """The level's periodic steady state (9 states), else the averaged ideal one, else discharged."""
    from ..sim.device_switched import device_periodic_steady_state

    try:
        if plant.devices == "ideal":
            from ..sim.switched import periodic_steady_state

            return periodic_steady_state(plant, duty, g, R_load=R)
        return device_periodic_steady_state(plant, duty, g, R_load=R)
    except SolverFailed:
        try:
            return steady_state_at_duty(plant, duty, g, R_load=R)[0]
        except InfeasibleOperatingPoint:
            return np.zeros(6)


def compare(plant: Plant, level: str, *, irradiance: float, duty: float, R_load: float, t_end: float,
            samples_per_period: int = 20, t_step_max: float | None = None) -> Agreement:
    """Run one open-loop point on the switched model at ``level`` and on ngspice (see the module).

    ``t_step_max`` is ngspice's largest step [s] (default the netlist's ``T_sw / 200``).  In
    discontinuous conduction use ``T_sw / 1000`` or finer: with the default, ngspice's gear
    integration damps the ring of the switch capacitances with the inductors in the discontinuous
    intervals (about 90 kHz with 1 nF and 3 mH), which moves the energy taken at each turn-on
    (at 1000 W/m2, D = 0.3, 4450 ohm the input current drifts 10 % off in 4 ms; with T_sw / 2000 it
    stays within 0.3 % of the switched model's periodic steady state).
    """
    pl = plant.with_devices(level)
    x0 = np.asarray(_start(pl, duty, irradiance, R_load), dtype=float)
    t = time.perf_counter()
    sw = simulate(pl, ConstantDuty(duty), t_end=t_end, irradiance=irradiance, load=R_load, x0=x0, duty0=duty,
                  samples_per_period=samples_per_period, record_raw=False)
    wall_sw = time.perf_counter() - t
    text = netlist(pl, duty=duty, irradiance=irradiance, R_load=R_load, t_end=t_end, x0=x0[:6],
                   devices=NETLIST_OF_LEVEL[level], t_step_max=t_step_max)
    ng = run_transient(text)
    n = len(sw.period.t_s)
    last = slice(n - n // 5, n)
    p = sw.period
    eff_sw = (p.v_out[last].mean() ** 2 / R_load) / np.mean(p.v_pv[last] * p.i_pv[last])
    fine = ng.resample(pl.converter.t_sw / 400)
    w = fine.window(0.2)
    v_out, v_pv = fine["v_out"][w], fine["v_pv"][w]
    i_pv = fine["i_L1"][w] + (v_pv - fine["v_Cin"][w]) / max(pl.converter.esr_Cin, 1e-6)
    eff_ng = (np.mean(v_out ** 2) / R_load) / np.mean(v_pv * i_pv)
    return Agreement(level, float(irradiance), float(duty), float(R_load), float(t_end),
                     float(p.v_out[last].mean()), ng.mean("v_out"), float(p.v_pv[last].mean()), ng.mean("v_pv"),
                     float(p.state("i_L1")[last].mean()), ng.mean("i_L1"), float(eff_sw), float(eff_ng),
                     wall_sw, float(ng.wall_s))
