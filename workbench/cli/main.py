"""Command-line interface: a thin layer over the library functions.

Every sub-command prints a human-readable summary, or one JSON object with ``--json``.  The
library's log records (progress, warnings) go to stderr in the format of
:func:`workbench.core.progress.configure_logging`; ``--quiet`` keeps only the warnings and errors,
``--verbose`` adds the debug records (either before or after the sub-command's name).  Errors the
user can fix (``WorkbenchError``, a closed output pipe) print one line and exit with status 2;
Ctrl-C prints one line and exits with 130, SIGTERM with 143 (:mod:`workbench.cli.signals`); bugs keep
their traceback.  Every input a command reads is recorded and no output may replace it, nor
anything in the shipped package data (:mod:`workbench.core.targets`).  An option has one type,
range and meaning on every command (:mod:`workbench.cli.options`), checked while parsing.

The open-loop commands (``operating-point``, ``linearise``, ``simulate``, ``netlist``) take any
positive ``--load``: the load envelope of the plant file bounds what designs are made and verified
for, so a load outside it is a warning.  What has no physical meaning is refused before the run:
a load at which the converter has no operating point within its duty range (the module is pulled
past its maximum power point at every duty, as a 1e-6 ohm short does), and, for a given duty, a
periodic steady state whose output exceeds the converter's ``v_out_max`` (1e12 ohm at duty 0.5
would charge the output to hundreds of kV).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys

from ..core.errors import InfeasibleOperatingPoint, ParameterError, SolverFailed, WorkbenchError
from ..core.io import to_jsonable
from . import options, signals

# named, not __name__: ``python -m workbench.cli.main`` runs this file as ``__main__``
log = logging.getLogger("workbench.cli")

__all__ = ["main", "build_parser", "plant_from_args", "emit", "add_design_option", "design_from_args",
           "check_run_args"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def emit(args, data: dict, text: str) -> None:
    """Print ``data`` as one JSON object with --json, else ``text``."""
    if getattr(args, "json", False):
        print(json.dumps(to_jsonable(data), allow_nan=False))
    else:
        print(text)


def plant_from_args(args):
    """The plant named by the common --plant/--module/--converter options."""
    from ..model.plant import load_plant

    for opt in ("plant", "module", "converter"):
        value = getattr(args, opt, None)
        if value is not None and not str(value).strip():
            raise ParameterError(f"--{opt} {value!r} is empty: give a name (see models/) or a path to a TOML file")
    load_file = getattr(args, "load_file", None)  # ``study --load-file`` (--load is a resistance [ohm])
    if load_file is not None and not str(load_file).strip():
        raise ParameterError(f"--load-file {load_file!r} is empty: give a name (see models/loads) or a path to a TOML file")
    plant = load_plant(args.plant, pv_module=getattr(args, "module", None), converter=getattr(args, "converter", None),
                       load=load_file)
    return plant


def add_design_option(sp) -> None:
    """Add ``--design DIR`` (:func:`workbench.cli.options.add_design`)."""
    options.add_design(sp)


def design_from_args(args) -> dict | None:
    """The controller options of ``--design DIR`` (checked before any work), or None without it.

    Raises
    ------
    ParameterError
        ``DIR`` is empty, not an existing folder, or holds no design file of ``--controller``.
    """
    folder = getattr(args, "design", None)
    if folder is None:
        return None
    if not str(folder).strip():
        raise ParameterError("--design '' is empty: give the folder holding the design file")
    from ..study.registry import design_options

    design_options(args.controller, folder)
    return {"design": folder}


# Options that name an input file or folder: recorded before the work, so no output replaces them.
# (``train-ann --dataset`` may name an empty folder to generate into: cli/ann.py records it itself.)
_INPUT_OPTIONS = ("plant", "module", "converter", "load_file", "scenario", "plan", "spec", "requirements", "design",
                  "converter_grid")
# Commands whose outputs may go into the shipped package data (they regenerate it on purpose).
_WRITES_PACKAGE_DATA = {"report"}


def check_run_args(args, plant) -> None:
    """The plant's physical limits on the options of an open-loop command, before any work.

    Checks ``--irradiance`` (a run needs [1, 1500] W/m2), ``--vref`` (at most the converter's
    ``v_out_max``), ``--duty`` (the converter's ``[d_min, d_max]``) and ``--load`` (any positive
    resistance; outside the load envelope a warning, and there the physical checks of
    :func:`check_open_loop_load`), whichever the command has.
    """
    from ..model.limits import check_plant_duty, check_plant_v_ref, check_run_irradiance

    if getattr(args, "irradiance", None) is not None:
        check_run_irradiance(args.irradiance)
    if getattr(args, "vref", None) is not None:
        check_plant_v_ref(plant, args.vref)
    if getattr(args, "duty", None) is not None:
        check_plant_duty(plant, args.duty)
    if getattr(args, "load", None) is not None:
        check_open_loop_load(plant, args.load, args.irradiance, getattr(args, "temperature", None),
                             getattr(args, "duty", None))


def check_open_loop_load(plant, R, irradiance: float, temperature_C: float | None = None,
                         duty: float | None = None) -> float:
    """A load resistance [ohm] an open-loop run can have (see the module docstring).

    Inside the plant's load envelope any positive value; outside it a warning (logger
    ``workbench.cli``), and the load is refused when the averaged model has no steady state at
    ``d_min`` on the branch where the output rises with the duty (no operating point within the
    duty range), or, with ``duty``, when the switched model's periodic steady state at the ideal
    level holds the output above ``v_out_max`` or does not exist.

    Raises
    ------
    ParameterError
        One line naming the load, the condition and why.
    """
    from ..core.validation import check_positive
    from ..model.limits import load_range

    R = check_positive("load", R, "ohm")
    lo, hi = load_range(plant)
    if lo * (1 - 1e-9) <= R <= hi * (1 + 1e-9):
        return R
    from ..model.operating import steady_state_at_duty

    ld, c = plant.load, plant.converter
    where = f"load = {R:g} ohm at {irradiance:g} W/m2"
    allowed = f"allowed a load with one, e.g. within the load envelope [{lo:g}, {hi:g}] ohm"
    past_mpp = "the module is pulled past its maximum power point at every duty"
    try:
        _x, v_pv, _v_out = steady_state_at_duty(plant, c.d_min, irradiance, temperature_C, R)
    except (InfeasibleOperatingPoint, SolverFailed) as err:
        why = past_mpp if isinstance(err, InfeasibleOperatingPoint) else "the averaged steady state does not exist"
        raise ParameterError(f"{where}: no operating point within the duty range [{c.d_min:g}, {c.d_max:g}] of "
                             f"converter {c.name} ({why}); {allowed}") from None
    if irradiance > 0:
        from ..model.pv import characteristic

        T = ld.temperature_C if temperature_C is None else temperature_C
        if v_pv < characteristic(plant.pv, irradiance, T).v_mp_V:  # left of the maximum already at d_min
            raise ParameterError(f"{where}: no operating point within the duty range [{c.d_min:g}, {c.d_max:g}] "
                                 f"of converter {c.name} ({past_mpp}: {v_pv:.3g} V at duty {c.d_min:g}); {allowed}")
    if duty is not None:
        _check_steady_output(plant, R, irradiance, temperature_C, duty, f"{where}, duty {duty:g}", allowed)
    log.warning("load = %g ohm is outside the load envelope of %s ([%g, %g] ohm: %g-%g x %g ohm), which the designs "
                "are made and verified for", R, ld.name, lo, hi, ld.load_factor_min, ld.load_factor_max, ld.R_load)
    return R


def _check_steady_output(plant, R: float, irradiance: float, temperature_C, duty: float, where: str,
                         allowed: str) -> None:
    """The ideal level's periodic steady state at ``duty``: it exists and holds the output within ``v_out_max``
    (at light load the converter runs discontinuously and the output rises far above the averaged model's)."""
    from ..sim.switched import periodic_steady_state

    c = plant.converter
    try:
        x = periodic_steady_state(plant.with_devices("ideal"), duty, irradiance, temperature_C, R)
    except SolverFailed:
        raise ParameterError(f"{where}: the switched model has no periodic steady state (shooting does not "
                             f"converge); {allowed}") from None
    v_out = float(x[5])  # v_Co at the period start
    if v_out > c.v_out_max:
        raise ParameterError(f"{where}: the steady output would be {v_out:.4g} V (the periodic steady state), above "
                             f"v_out_max = {c.v_out_max:g} V of converter {c.name}; allowed a load whose steady "
                             "output stays within it")


def _temperature(args, plant):
    return plant.load.temperature_C if args.temperature is None else args.temperature


def cmd_pv(args) -> None:
    from ..core.validation import check_range
    from ..model.pv import G_MAX, characteristic

    plant = plant_from_args(args)
    check_range("irradiance", args.irradiance, 0.0, G_MAX, "W/m2")
    ch = characteristic(plant.pv, args.irradiance, _temperature(args, plant))
    data = {"module": plant.pv.name, "irradiance_W_m2": args.irradiance,
            "temperature_C": _temperature(args, plant), "i_sc_A": ch.i_sc_A, "v_oc_V": ch.v_oc_V,
            "p_mp_W": ch.p_mp_W, "v_mp_V": ch.v_mp_V, "i_mp_A": ch.i_mp_A}
    text = (f"{plant.pv.name} at {args.irradiance:g} W/m2, {data['temperature_C']:g} degC:\n"
            f"  Isc = {ch.i_sc_A:.4f} A   Voc = {ch.v_oc_V:.4f} V\n"
            f"  Pmp = {ch.p_mp_W:.3f} W at Vmp = {ch.v_mp_V:.4f} V, Imp = {ch.i_mp_A:.4f} A")
    emit(args, data, text)


def cmd_operating_point(args) -> None:
    from ..model.operating import operating_point

    plant = plant_from_args(args)
    check_run_args(args, plant)
    op = operating_point(plant, args.irradiance, args.vref, args.temperature, args.load)
    d = op.to_dict()
    verdict = "feasible" if op.feasible else f"NOT feasible ({op.reason})"
    text = (f"operating point at {op.irradiance_W_m2:g} W/m2, {op.temperature_C:g} degC, "
            f"R = {op.load_ohm:g} ohm, Vref = {op.v_ref_V:g} V: {verdict}\n"
            f"  duty = {op.duty:.5f}   v_out = {op.v_out_V:.3f} V   v_pv = {op.v_pv_V:.3f} V   "
            f"i_pv = {op.i_pv_A:.4f} A   p_pv = {op.p_pv_W:.2f} W   efficiency = {op.efficiency:.4f}\n"
            f"  highest reachable v_out = {op.v_out_max_V:.2f} V at duty {op.duty_at_v_out_max:.4f}\n"
            + "  states: " + ", ".join(f"{k} = {v:.4g}" for k, v in op.states.items()))
    emit(args, d, text)


def cmd_linearise(args) -> None:
    from ..core.targets import check_output_file
    from ..model.linear import bode_plot, linearise

    plant = plant_from_args(args)
    check_run_args(args, plant)
    if args.plot is not None:
        check_output_file(args.plot)
    lin = linearise(plant, args.irradiance, args.vref, args.temperature, args.load)
    d = lin.to_dict()
    if args.plot:
        bode_plot([lin.duty_to_vout], ["duty -> v_out"], args.plot,
                  title=f"{args.irradiance:g} W/m2, {args.vref:g} V, R = {lin.op.load_ohm:g} ohm")
        d["plot"] = str(args.plot)
    fmt = lambda z: ", ".join(f"{v.real:.4g}{v.imag:+.4g}j" for v in z)  # noqa: E731
    note = "" if lin.op.feasible else f"  (NOT feasible: {lin.op.reason}; linearised at the best reachable point)\n"
    text = (f"duty -> v_out at {args.irradiance:g} W/m2, {args.vref:g} V, duty {lin.op.duty:.4f}\n{note}"
            f"  poles [rad/s]: {fmt(lin.poles)}\n  zeros [rad/s]: {fmt(lin.zeros())}\n"
            f"  DC gain: {lin.dc_gain():.4g} V per unit duty")
    emit(args, d, text)


def cmd_model(args) -> None:
    import dataclasses

    plant = plant_from_args(args)
    c = plant.converter.to_dict()
    pv = plant.pv
    data = dict(c)
    data.update({"R_load": plant.load.R_load, "temperature_C": plant.load.temperature_C,
                 "pv_module": pv.name, "i_l_ref": pv.i_l_ref, "i_o_ref": pv.i_o_ref, "r_s": pv.r_s,
                 "r_sh_ref": pv.r_sh_ref, "a_ref": pv.a_ref, "n_s": pv.n_s, "alpha_sc": pv.alpha_sc,
                 "beta_oc": pv.beta_oc, "gamma_pmp": pv.gamma_pmp, "adjust": pv.adjust,
                 "t_ref_C": pv.t_ref_C, "envelope": dataclasses.asdict(plant.load)})
    lines = [f"plant {plant.name}: module {pv.name}, converter {c['name']}, load {plant.load.R_load:g} ohm"]
    lines += [f"  {k} = {v}" for k, v in data.items() if k != "envelope"]
    emit(args, data, "\n".join(lines))


def _add_log_options(parser, default) -> None:
    """``--quiet`` / ``--verbose`` (one or the other) on ``parser``."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--quiet", action="store_true", default=default,
                   help="print only warnings and errors on stderr (no progress, no info lines)")
    g.add_argument("--verbose", action="store_true", default=default, help="also print the debug records on stderr")


def log_level(args) -> int:
    """The lowest level printed on stderr: WARNING with ``--quiet``, DEBUG with ``--verbose``, else INFO."""
    if getattr(args, "quiet", False):
        return logging.WARNING
    if getattr(args, "verbose", False):
        return logging.DEBUG
    return logging.INFO


def build_parser() -> argparse.ArgumentParser:
    """The ``workbench`` argument parser."""
    p = _Parser(prog="workbench", description="Model-based control design of a PV-fed high-gain boost converter")
    p.add_argument("--follow-symlinks", action="store_true",
                   help="an output that is a symbolic link writes the link's target (default: refused)")
    _add_log_options(p, False)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def common(sp, *, op=False, parts=True):
        options.add_input(sp, "--plant", "model", "plant file in models/plants or a path", models="plants",
                          default="default", metavar=None)
        if parts:
            options.add_input(sp, "--module", "model", "PV module (models/pv_modules), overrides the plant's",
                              models="pv_modules", default=None, metavar=None)
            options.add_input(sp, "--converter", "model", "converter (models/converters), overrides the plant's",
                              models="converters", default=None, metavar=None)
        sp.add_argument("--json", action="store_true", help="print one JSON object")
        if op:
            sp.add_argument("--irradiance", type=float, required=True, help="irradiance [W/m2]")
            sp.add_argument("--temperature", type=float, default=None, help="cell temperature [degC]")

    sp = sub.add_parser("pv", help="PV module characteristic points")
    common(sp, op=True)
    sp.set_defaults(func=cmd_pv)

    for name, func in (("operating-point", cmd_operating_point), ("linearise", cmd_linearise)):
        sp = sub.add_parser(name, help="steady operating point" if func is cmd_operating_point else "linearised plant")
        common(sp, op=True)
        sp.add_argument("--vref", type=float, required=True, help="output reference [V]")
        sp.add_argument("--load", type=float, default=None,
                        help="load resistance [ohm], any positive value (outside the plant's load envelope a warning)")
        if func is cmd_linearise:
            sp.add_argument("--plot", default=None, help="write a Bode plot of duty -> v_out to this PNG")
        sp.set_defaults(func=func)

    sp = sub.add_parser("model", help="the resolved parameter set (SI units)")
    common(sp)
    sp.set_defaults(func=cmd_model)

    import importlib

    for mod in _EXTENSIONS:
        importlib.import_module(mod).register(sub, common)
    # every sub-command takes --quiet / --verbose after its name too; SUPPRESS leaves the value
    # given before the name in place when they are not repeated after it
    for sp in {id(sp): sp for sp in sub.choices.values()}.values():
        _add_log_options(sp, argparse.SUPPRESS)
    return p


# Feature modules that add sub-commands: each has ``register(subparsers, common)`` where
# ``common(sp, op=False, parts=True)`` adds the shared --plant/--module/--converter/--json (without
# --module/--converter for ``parts=False``; with ``op=True`` also --irradiance/--temperature) options; handlers are ``set_defaults(func=...)``
# taking the parsed args and raising WorkbenchError for user errors.  --quiet / --verbose are
# added to every sub-command by build_parser (a sub-command must not define them).
_EXTENSIONS: list[str] = ["workbench.cli.sim", "workbench.cli.falsify", "workbench.cli.ann", "workbench.cli.report", "workbench.cli.dataset", "workbench.cli.cosim", "workbench.cli.pid", "workbench.cli.export", "workbench.cli.study", "workbench.cli.sweep"]


def _error(msg: str) -> int:
    sys.stderr.write(f"workbench: error: {msg}\n")
    return 2


def _version() -> str:
    from .. import __version__

    return __version__


def _run(args) -> None:
    from ..core.paths import DATA_DIR
    from ..core.targets import follow_symlinks, guard_inputs, note_input

    follow_symlinks(getattr(args, "follow_symlinks", False))
    protected = () if args.command in _WRITES_PACKAGE_DATA else (DATA_DIR,)
    try:
        with guard_inputs(protected):
            for opt in _INPUT_OPTIONS:
                value = getattr(args, opt, None)
                if isinstance(value, str) and value.strip() and os.path.exists(value):
                    note_input(value)
                    log.debug("--%s %s: an input, no output may replace it", opt.replace("_file", ""), value)
            log.debug("workbench %s: %s", _version(), args.command)
            args.func(args)
            sys.stdout.flush()  # a closed pipe shows here, inside the handler, not at interpreter exit
    finally:
        follow_symlinks(False)


def _swallowed_interrupt() -> KeyboardInterrupt | None:
    """The interrupt noted while a library turned it into another error (CasADi's callbacks raise
    ``RuntimeError: KeyboardInterrupt``, IPOPT reports a failed solve), or None."""
    from ..core.interrupts import Terminated, pending

    signum = pending()
    if signum is None:
        return None
    import signal

    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def _interrupted(err: KeyboardInterrupt) -> int:
    import signal

    signum = signal.SIGTERM if isinstance(err, signals.Terminated) else signal.SIGINT
    sys.stderr.write(signals.message(signum))
    return signals.exit_status(signum)


def main(argv=None) -> int:
    """Entry point of the ``workbench`` command."""
    return signals.leave(_main(argv))


def _parse(argv):
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quiet and args.verbose:  # one before the sub-command's name, the other after it
        parser.error("argument --verbose: not allowed with argument --quiet")
    return args


def _main(argv) -> int:
    from ..core.progress import logging_configured

    prev = signals.install()
    try:
        try:
            args = _parse(argv)
            with logging_configured(log_level(args)):
                _run(args)
        except WorkbenchError as err:
            stop = _swallowed_interrupt()
            if stop is not None:
                return _interrupted(stop)
            return _error(str(err).splitlines()[0] if str(err) else type(err).__name__)
        except BrokenPipeError:
            try:  # no second error when the interpreter flushes stdout at exit
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            except (OSError, ValueError):
                pass
            return _error("the output pipe was closed before everything was written (broken pipe)")
        except KeyboardInterrupt as err:  # outputs are atomic: nothing half-written is left behind
            return _interrupted(err)
        except ImportError as err:  # an interrupt inside a compiled module's initialisation (scipy's
            stop = signals.interrupt_cause(err) or _swallowed_interrupt()  # pybind11 modules) surfaces as an
            if stop is None:  # ImportError caused by it
                raise
            return _interrupted(stop)
        except Exception:
            stop = _swallowed_interrupt()
            if stop is None:
                raise
            return _interrupted(stop)
        return 0
    finally:
        signals.restore(prev)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
