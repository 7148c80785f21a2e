"""CLI sub-commands of the switched simulation: ``simulate``, ``netlist`` and ``verify``."""

from __future__ import annotations

from . import options
from .main import check_run_args, design_from_args, emit, plant_from_args

__all__ = ["register", "NETLIST_MAX_PERIODS"]

#: Longest netlist transient, in switching periods (ngspice needs minutes per 10^4 periods).
NETLIST_MAX_PERIODS = 100_000


def _start_state(args, plant, duty):
    if args.start == "pss":
        return "pss"
    if args.start == "steady":
        from ..model.operating import steady_state_at_duty

        return steady_state_at_duty(plant, duty, args.irradiance, args.temperature, args.load)[0]
    return None


def _with_devices(args, plant):
    """The plant at the ``--devices`` level (default: the plant file's), checked to be buildable."""
    level = getattr(args, "devices", None)
    if level is not None:
        plant = plant.with_devices(level)
    plant.device_model()  # a level the converter file cannot express fails here (exit 2)
    return plant


def cmd_simulate(args) -> None:
    from ..core.targets import check_output_file
    from ..core.validation import check_duty
    from ..sim.interface import ConstantDuty
    from ..sim.switched import simulate

    plant = _with_devices(args, plant_from_args(args))
    check_run_args(args, plant)
    check_output_file(args.out)
    duty = check_duty("duty", args.duty)
    res = simulate(plant, ConstantDuty(duty), t_end=args.t_end, irradiance=args.irradiance,
                   temperature_C=args.temperature, load=args.load, x0=_start_state(args, plant, duty),
                   duty0=duty, samples_per_period=args.samples_per_period,
                   thin_raw_before=args.thin_before)
    res.to_csv(args.out, kind="raw", fmt=args.format)
    p = res.period
    n = max(1, len(p.t_s) // 5)
    data = {"out": str(args.out), "devices": plant.devices, "periods": len(p.t_s), "samples": len(res.t_s),
            "v_out_mean_last20pct_V": float(p.v_out_V[-n:].mean()),
            "v_pv_mean_last20pct_V": float(p.v_pv_V[-n:].mean()),
            "i_L1_mean_last20pct_A": float(p.state("i_L1")[-n:].mean())}
    text = (f"wrote {args.out}: {len(res.t_s)} samples, {len(p.t_s)} periods\n"
            f"  last 20 %: v_out = {data['v_out_mean_last20pct_V']:.3f} V, v_pv = {data['v_pv_mean_last20pct_V']:.3f} V, "
            f"i_L1 = {data['i_L1_mean_last20pct_A']:.4f} A")
    emit(args, data, text)


def cmd_netlist(args) -> None:
    from ..core.io import atomic_write_text
    from ..core.targets import check_output_file
    from ..core.validation import check_duty, check_range
    from ..spice.netlist import netlist

    plant = plant_from_args(args)
    if args.devices is not None:  # the netlist checks its level itself (``full`` needs no [devices] table)
        plant = plant.with_devices(args.devices)
    check_run_args(args, plant)
    check_range("t_end", args.t_end, 0.0, NETLIST_MAX_PERIODS * plant.converter.t_sw, "s", low_inclusive=False)
    if args.out:
        check_output_file(args.out)
    duty = check_duty("duty", args.duty)
    devices = plant.devices
    x0 = _start_state(args, plant, duty)  # "pss": the periodic steady state of this level (spice.netlist)
    text = netlist(plant, duty=duty, irradiance=args.irradiance, temperature_C=args.temperature,
                   R_load=args.load, t_end=args.t_end, x0=x0, devices=devices)
    if args.out:
        atomic_write_text(args.out, text)
        emit(args, {"out": str(args.out), "devices": devices}, f"wrote {args.out}")
    else:
        print(text, end="")


def cmd_verify(args) -> None:
    from ..study.verify import VERIFY_FILES, verify
    from .outputs import verify_inputs, write_folder

    plant = _with_devices(args, plant_from_args(args))
    design = design_from_args(args)
    scn = verify_inputs(args, plant, VERIFY_FILES)
    quant = None
    if args.adc or args.pwm_timer_hz is not None:
        from ..sim.quantise import Quantisation, parse_adc

        quant = Quantisation(adc=dict(parse_adc(a) for a in args.adc), timer_hz=args.pwm_timer_hz)
    v = verify(plant, scn, args.controller, control_every=args.control_every, quantisation=quant,
               controller_options=design, samples_per_period=args.samples_per_period)
    wf, mj = write_folder(args.out, VERIFY_FILES, v.write)[:2]
    lines = [f"{v.scenario.name} with {v.controller} ({plant.devices} devices): {len(v.segments)} segments, "
             f"simulated in {v.wall_s:.2f} s",
             f"  wrote {wf} and {mj}"]
    lines += [s.summary_line(2) for s in v.segments]
    emit(args, v.to_dict(), "\n".join(lines))


def register(sub, common) -> None:
    """Add ``simulate``, ``netlist`` and ``verify`` to the ``workbench`` parser."""
    for name, func, hlp in (("simulate", cmd_simulate, "open-loop switched simulation to CSV"),
                            ("netlist", cmd_netlist, "the circuit as a SPICE netlist (open loop)")):
        sp = sub.add_parser(name, help=hlp)
        common(sp, op=True)
        sp.add_argument("--duty", type=float, required=True, help="duty ratio in the converter's [d_min, d_max]")
        sp.add_argument("--load", type=float, default=None,
                        help="load resistance [ohm], any positive value whose steady output stays within v_out_max "
                             "(outside the plant's load envelope a warning)")
        sp.add_argument("--t-end", type=float, required=True, help="simulated time [s]")
        sp.add_argument("--start", choices=("discharged", "steady", "pss"), default="discharged",
                        help="initial state: discharged capacitors, the averaged steady state, or the periodic "
                             "steady state (of the --devices level)")
        if func is cmd_simulate:
            options.add_out(sp, "file", "waveform file to write")
            sp.add_argument("--format", choices=("csv", "parquet", "npz"), default=None,
                            help="waveform format (default: from the --out suffix, else csv); same columns in each")
            sp.add_argument("--samples-per-period", type=int, default=20)
            sp.add_argument("--thin-before", type=float, default=None,
                            help="before this time [s] keep one sample per period")
            options.add_devices(sp)
        else:
            options.add_out(sp, "file", "file to write (default: stdout)", required=False)
            options.add_devices(sp, "device level of the netlist (the circuit cosim runs at that level)")
        sp.set_defaults(func=func)

    sp = sub.add_parser("verify", help="closed-loop scenario on the switched simulation, with metrics")
    common(sp)
    options.add_input(sp, "--scenario", "model", "scenario name (models/scenarios) or file", models="scenarios",
                      required=True, metavar=None)
    sp.add_argument("--controller", required=True, help="controller name (see the registry), or c:DIR (an export-c folder)")
    options.add_out(sp, "folder", "output folder (new, empty, or an earlier verify output, which is replaced)")
    sp.add_argument("--control-every", type=int, default=1, help="controller sampled every N periods")
    sp.add_argument("--samples-per-period", type=int, default=20,
                    help="integrator sub-steps per switching period, 1-1000 (the envelope search runs at 10)")
    options.add_devices(sp)
    sp.add_argument("--adc", action="append", default=[], metavar="SIGNAL=BITS:FULL_SCALE[:LOW]",
                    help="quantise a measured signal (v_out, v_pv, irradiance, ...), e.g. v_out=12:400; repeatable")
    sp.add_argument("--pwm-timer-hz", type=float, default=None,
                    help="PWM timer clock [Hz]: the duty is rounded to round(clock / f_sw) counts per period")
    options.add_design(sp)
    sp.set_defaults(func=cmd_verify)
