"""ngspice reference run of the open-loop converter: its wall time and its waveforms.

The switched simulator's benchmark imports :func:`time_ngspice_open_loop` for the speed bar and the
reference waveforms (averages and ripple over the last 20 % of the window).  Run it directly to
print the figures::

    python benchmarks/bench_ngspice_ref.py [t_end] [duty] [irradiance]

The netlist is the ``ideal`` device level of :func:`workbench.spice.netlist.netlist` (the workbench's
PWL diodes and resistive switches) with the switch output capacitance lowered to
:data:`C_OSS_REFERENCE` = 10 pF.  The plant file's 1 nF (needed by the MUR840/VDMOS level, not by
this one) is not in the switched model and biases the comparison: at the nominal point it raises
the average v_out by 0.45 % and i_L1 by 1.6 % (0.3 s, steady) and changes the v_out ripple.

Ripple: ngspice's raw points include nanosecond current spikes when a diode turns on (the switch
capacitance discharging into it while the time step catches up, within reltol 1e-3), which the Co
ESR turns into v_out spikes of 0.02-0.04 V.  Measure peak-to-peak values on
``result.resample(T_sw / 200)``: at the nominal point that gives 0.118 V for v_out, the value the
circuit has without the spikes (0.117 V by hand), where the raw points give 0.15 V.
"""

from __future__ import annotations

import sys

import numpy as np

from workbench.core.errors import InfeasibleOperatingPoint
from workbench.model.operating import steady_state_at_duty
from workbench.model.plant import Plant, load_plant
from workbench.spice.netlist import netlist
from workbench.spice.ngspice import TransientResult, run_transient

__all__ = ["time_ngspice_open_loop", "initial_state", "C_OSS_REFERENCE"]

C_OSS_REFERENCE = 10e-12  #: switch output capacitance of the reference runs [F]


def initial_state(plant: Plant, duty: float, irradiance: float, R_load: float | None = None,
                  temperature_C: float | None = None) -> np.ndarray:
    """Start state of the reference runs: the averaged steady state at ``duty``, else zeros.

    Zeros (discharged capacitors) when the duty has no steady state on the stable branch.
    """
    try:
        return steady_state_at_duty(plant, duty, irradiance, temperature_C, R_load)[0]
    except InfeasibleOperatingPoint:
        return np.zeros(6)


def time_ngspice_open_loop(t_end: float = 0.3, duty: float = 0.53, irradiance: float = 1000.0, *,
                           plant: Plant | None = None, R_load: float | None = None,
                           temperature_C: float | None = None, x0=None,
                           c_oss: float | None = C_OSS_REFERENCE, t_step_max: float | None = None,
                           timeout_s: float = 1800.0) -> tuple[float, TransientResult]:
    """Run the open-loop converter in ngspice; return the process wall time [s] and the waveforms.

    Parameters
    ----------
    t_end : float
        Simulated time [s].
    duty, irradiance : float
        Duty ratio [-] and irradiance [W/m2].
    plant : Plant, optional
        Default :func:`workbench.model.plant.load_plant`.
    R_load, temperature_C : float, optional
        Load [ohm] and cell temperature [degC]; default the plant's.
    x0 : array_like (6,), optional
        Initial states; default :func:`initial_state`.
    c_oss : float or None
        Switch output capacitance [F]; None keeps the plant's value.
    t_step_max : float, optional
        Largest time step [s]; default ``T_sw / 200``.
    timeout_s : float
        Wall-time limit of ngspice [s].

    Returns
    -------
    wall_s : float
        Wall time of the ngspice process (start, analysis, writing the raw file) [s].
    result : workbench.spice.ngspice.TransientResult
        Waveforms ``v_out, v_pv, i_L1, i_L2, i_L3, v_c, v_Cin, v_C1, v_Co``.
    """
    plant = load_plant() if plant is None else plant
    if c_oss is not None:
        plant = plant.with_converter(c_oss=c_oss)
    if x0 is None:
        x0 = initial_state(plant, duty, irradiance, R_load, temperature_C)
    text = netlist(plant, duty=duty, irradiance=irradiance, temperature_C=temperature_C,
                   R_load=R_load, t_end=t_end, x0=x0, t_step_max=t_step_max)
    result = run_transient(text, timeout_s=timeout_s)
    return result.wall_s, result


def main(argv: list[str] | None = None) -> int:
    args = [float(a) for a in (sys.argv[1:] if argv is None else argv)]
    t_end, duty, irradiance = (args + [0.3, 0.53, 1000.0][len(args):])[:3]
    plant = load_plant()
    wall, res = time_ngspice_open_loop(t_end, duty, irradiance, plant=plant)
    t_sw = plant.converter.t_sw
    print(f"ngspice open loop: t_end = {t_end:g} s, D = {duty:g}, G = {irradiance:g} W/m2, "
          f"c_oss = {C_OSS_REFERENCE:g} F")
    print(f"  wall time {wall:.2f} s ({wall / t_end:.1f} s per simulated second), "
          f"{res.t_s.size} time points, raw file read in {res.parse_s:.2f} s")
    grid = res.resample(t_sw / 200)  # leaves out the ns spikes of diode turn-on
    print("  last 20 %:  mean          p-p (window)  p-p (per period, on a T_sw/200 grid)")
    for name in ("v_out", "v_pv", "i_L1", "i_L2", "v_C1", "v_Cin", "v_Co"):
        print(f"  {name:6s} {res.mean(name):12.5f} {grid.ripple(name):12.5f} {grid.ripple(name, period=t_sw):12.5f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
