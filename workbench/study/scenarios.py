"""Test scenarios: piecewise profiles of irradiance, output reference and load, from TOML files.

A scenario file (``models/scenarios/<name>.toml``) has a ``[scenario]`` table (``t_end_s``,
``start`` = ``"discharged"`` or ``"steady"``, ``temperature_C``) and an array of ``[[segments]]``,
each with ``t_start_s``, ``v_ref_V``, ``irradiance_W_m2`` and optionally ``load_ohm`` (default: the
plant's load) and ``ramp_s`` (the change from the previous segment's values is a linear ramp of
that length instead of a step).  The first segment starts at 0.  Users write their own files in
the same format and pass their path instead of a name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import ModelFileError, ParameterError
from ..core.paths import models_dir
from ..core.validation import NAME_OR_PATH, check_args
from ..model.files import find_model_file, read_toml

__all__ = ["scenario_to_toml", "Segment", "Scenario", "ScenarioStart", "scenario_start", "load_scenario",
           "known_scenarios"]

_SEG_KEYS = {"t_start_s", "v_ref_V", "irradiance_W_m2", "load_ohm", "ramp_s"}
_SCN_KEYS = {"t_end_s", "start", "temperature_C"}


@dataclass(frozen=True)
class Segment:
    """One segment of a scenario.

    Attributes
    ----------
    t_start_s : float
        Start time [s].
    v_ref_V : float
        Output reference [V].
    irradiance_W_m2 : float
        Irradiance [W/m2].
    load_ohm : float or None
        Load resistance [ohm]; None keeps the plant's.
    ramp_s : float
        Length of the ramp from the previous segment's values [s]; 0 is a step.
    """

    t_start_s: float
    v_ref_V: float
    irradiance_W_m2: float
    load_ohm: float | None = None
    ramp_s: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """A closed-loop test: segments of reference, irradiance and load over ``[0, t_end_s]``."""

    name: str
    description: str
    t_end_s: float
    segments: tuple
    start: str = "discharged"
    temperature_C: float = 25.0

    def __post_init__(self):
        where = f"scenario '{self.name}'"
        if not (isinstance(self.t_end_s, (int, float)) and math.isfinite(self.t_end_s) and self.t_end_s > 0):
            raise ParameterError(f"{where}: t_end_s = {self.t_end_s} must be > 0 s")
        if self.start not in ("discharged", "steady"):
            raise ParameterError(f"{where}: start = {self.start!r}; allowed: 'discharged', 'steady'")
        if not (-40.0 <= self.temperature_C <= 100.0):
            raise ParameterError(f"{where}: temperature_C = {self.temperature_C} is out of range: allowed [-40, 100] degC")
        if not self.segments:
            raise ParameterError(f"{where}: needs at least one segment")
        if self.segments[0].t_start_s != 0.0:
            raise ParameterError(f"{where}: the first segment must start at t_start_s = 0, got {self.segments[0].t_start_s}")
        for k in range(1, len(self.segments)):
            if not self.segments[k].t_start_s > self.segments[k - 1].t_start_s:
                raise ParameterError(f"{where}: segments[{k}].t_start_s = {self.segments[k].t_start_s} s is out "
                                     f"of order (previous segment starts at {self.segments[k - 1].t_start_s} s)")
        for k, s in enumerate(self.segments):
            for name, v, lo, hi in (("v_ref_V", s.v_ref_V, 0.0, 1000.0),
                                    ("irradiance_W_m2", s.irradiance_W_m2, 0.0, 1500.0),
                                    ("ramp_s", s.ramp_s, 0.0, None)):
                if not (math.isfinite(v) and v >= lo and (hi is None or v <= hi)) or (name == "v_ref_V" and v <= 0):
                    rng = f"(0, {hi:g}]" if name == "v_ref_V" else f"[{lo:g}, {'inf' if hi is None else f'{hi:g}'}]"
                    raise ParameterError(f"{where}: segments[{k}].{name} = {v} is out of range: allowed {rng}")
            if s.load_ohm is not None and not (math.isfinite(s.load_ohm) and s.load_ohm > 0):
                raise ParameterError(f"{where}: segments[{k}].load_ohm = {s.load_ohm} must be > 0 ohm")
            end = self.segments[k + 1].t_start_s if k + 1 < len(self.segments) else self.t_end_s
            if s.t_start_s + s.ramp_s >= end:
                raise ParameterError(f"{where}: segments[{k}] (t_start_s = {s.t_start_s}, ramp_s = {s.ramp_s}) "
                                     f"does not end before {end} s")

    def check_plant(self, plant) -> None:
        """Refuse a scenario outside ``plant``'s physical limits, before any run.

        Every segment's reference must be at most the converter's ``v_out_max``, its irradiance at
        least 1 W/m2 (a run at 0 W/m2 has no operating point to judge) and its load within the
        plant's load envelope.

        Raises
        ------
        ParameterError
            Naming the segment, the value and the allowed range.
        """
        from ..model.limits import check_plant_load, check_plant_v_ref, check_run_irradiance

        where = f"scenario '{self.name}'"
        for k, s in enumerate(self.segments):
            try:
                check_plant_v_ref(plant, s.v_ref_V, f"segments[{k}].v_ref_V")
                check_run_irradiance(s.irradiance_W_m2, f"segments[{k}].irradiance_W_m2")
                if s.load_ohm is not None:
                    check_plant_load(plant, s.load_ohm, f"segments[{k}].load_ohm")
            except ParameterError as err:
                raise ParameterError(f"{where}: {err}") from err

    def breakpoints(self, key: str, default: float | None = None) -> tuple[list[float], list[float]]:
        """Breakpoints (times [s], values) of one signal: ``v_ref_V``, ``irradiance_W_m2`` or ``load_ohm``.

        Steps are a repeated time; ramps two breakpoints ``ramp_s`` apart.
        """
        times, values = [], []
        for k, s in enumerate(self.segments):
            v = getattr(s, key)
            v = default if v is None else v
            if v is None:
                raise ParameterError(f"scenario '{self.name}': no value for {key} in segments[{k}] and no default")
            if k == 0:
                times.append(0.0)
            else:
                times += [s.t_start_s, s.t_start_s + s.ramp_s]  # equal times: a step
                values.append(values[-1])
            values.append(float(v))
        times.append(self.t_end_s)
        values.append(values[-1])
        return times, values

    def profiles(self, plant) -> dict:
        """Profiles ``irradiance``, ``v_ref`` and ``load`` for the simulator."""
        from ..sim.profiles import Profile

        return {
            "irradiance": Profile(*self.breakpoints("irradiance_W_m2")),
            "v_ref": Profile(*self.breakpoints("v_ref_V")),
            "load": Profile(*self.breakpoints("load_ohm", plant.load.R_load)),
        }

    def segment_bounds(self) -> list[tuple[float, float]]:
        """(start, end) [s] of every segment, measured from the end of its ramp."""
        ends = [s.t_start_s for s in self.segments[1:]] + [self.t_end_s]
        return [(s.t_start_s + s.ramp_s, e) for s, e in zip(self.segments, ends)]


@dataclass(frozen=True)
class ScenarioStart:
    """The initial condition of a scenario's closed-loop run: one meaning for every engine.

    The switched simulation (:func:`workbench.study.verify.verify`, and with it an exported C
    controller in the loop), the averaged loop (:func:`workbench.study.verify.averaged_scenario`)
    and the co-simulation on ngspice (:func:`workbench.study.cosim.cosim_scenario`) all start a
    scenario from :func:`scenario_start`, so one scenario file means one initial condition.

    Attributes
    ----------
    start : str
        The scenario's ``start``: ``"discharged"`` or ``"steady"``.
    x0 : None or str
        None: discharged (every capacitor voltage and inductor current 0); ``"pss"``: the engine's
        steady state at ``duty0`` and the first segment's irradiance, load and the scenario's
        temperature (the switched periodic steady state in the switched simulation and the
        co-simulation, the averaged equilibrium in the averaged loop).
    duty0 : float or None
        Duty in force before the controller's first output takes effect, and the duty the
        controller is reset with [-]; None: the controller's own ``initial_duty`` (a discharged
        start).
    """

    start: str
    x0: str | None
    duty0: float | None


def scenario_start(plant, scenario: Scenario) -> ScenarioStart:
    """The initial condition of ``scenario`` on ``plant`` (see :class:`ScenarioStart`).

    A ``start = "steady"`` scenario starts at the averaged steady state of its first segment
    (irradiance, reference, load, the scenario's temperature:
    :func:`~workbench.model.operating.operating_point`); for a reference the module cannot
    supply, at the duty of the highest reachable output.  The duty is kept within the
    converter's ``[d_min, d_max]``, and every controller's ``reset(measurement, duty0)`` starts
    bumplessly there (see :class:`~workbench.controllers.pid.DiscretePID` and
    :class:`~workbench.ann.controller.AnnController`).  A ``"discharged"`` scenario starts from
    zero state with the controller's own initial duty.

    Examples
    --------
    >>> from workbench.model.plant import load_plant
    >>> scenario_start(load_plant(), load_scenario("paper-a"))
    ScenarioStart(start='discharged', x0=None, duty0=None)
    """
    if scenario.start == "discharged":
        return ScenarioStart("discharged", None, None)
    from ..model.operating import operating_point

    seg = scenario.segments[0]
    R0 = plant.load.R_load if seg.load_ohm is None else seg.load_ohm
    op = operating_point(plant, seg.irradiance_W_m2, seg.v_ref_V, temperature_C=scenario.temperature_C, R_load=R0)
    c = plant.converter
    return ScenarioStart("steady", "pss", float(min(max(op.duty, c.d_min), c.d_max)))


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario as a scenario file (TOML) that :func:`load_scenario` reads back to the same scenario.

    Values are written with 17 significant digits (``repr``), so they read back exactly.
    """
    def q(text: str) -> str:
        return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines = ["[meta]", f"name = {q(scenario.name)}", f"description = {q(scenario.description)}", "",
             "[scenario]", f"t_end_s = {float(scenario.t_end_s)!r}", f"start = {q(scenario.start)}",
             f"temperature_C = {float(scenario.temperature_C)!r}"]
    for s in scenario.segments:
        lines += ["", "[[segments]]", f"t_start_s = {float(s.t_start_s)!r}", f"v_ref_V = {float(s.v_ref_V)!r}",
                  f"irradiance_W_m2 = {float(s.irradiance_W_m2)!r}"]
        if s.load_ohm is not None:
            lines.append(f"load_ohm = {float(s.load_ohm)!r}")
        if s.ramp_s:
            lines.append(f"ramp_s = {float(s.ramp_s)!r}")
    return "\n".join(lines) + "\n"


def _number(where: str, key: str, value) -> float:
    """A TOML number (integer or float, not a boolean or a string) as a float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelFileError(f"{where}: {key} = {value!r} must be a number, not {type(value).__name__}")
    return float(value)


def known_scenarios() -> list[str]:
    """Names of the bundled scenarios."""
    return sorted(p.stem for p in (models_dir() / "scenarios").glob("*.toml"))


def load_scenario(name: str) -> Scenario:
    """Load a bundled scenario by name (``paper-a`` ...) or a scenario file by path."""
    check_args("load_scenario", name=(name, NAME_OR_PATH))
    try:
        path = find_model_file("scenarios", name)
    except ModelFileError as err:
        if "file" in str(err):  # a path that is missing or not a regular file, an empty name
            raise
        raise ModelFileError(f"unknown scenario '{name}'; known: {', '.join(known_scenarios())}") from err
    data = read_toml(Path(path))
    unknown = sorted(set(data) - {"meta", "scenario", "segments"})
    if unknown:
        raise ModelFileError(f"{path}: unknown table(s) {', '.join(unknown)}; allowed: meta, scenario, segments")
    scn = data.get("scenario", {})
    if not isinstance(scn, dict):
        raise ModelFileError(f"{path}: scenario = {scn!r} must be a table [scenario]")
    bad = sorted(set(scn) - _SCN_KEYS)
    if bad:
        raise ModelFileError(f"{path} [scenario]: unknown key(s) {', '.join(bad)}; allowed: {', '.join(sorted(_SCN_KEYS))}")
    if "t_end_s" not in scn:
        raise ModelFileError(f"{path} [scenario]: missing key t_end_s")
    segs = data.get("segments")
    if not isinstance(segs, list) or not segs:
        raise ModelFileError(f"{path}: needs at least one [[segments]] entry")
    segments = []
    for k, s in enumerate(segs):
        if not isinstance(s, dict):
            raise ModelFileError(f"{path}: segments[{k}] = {s!r} must be a table [[segments]]")
        bad = sorted(set(s) - _SEG_KEYS)
        if bad:
            raise ModelFileError(f"{path} segments[{k}]: unknown key(s) {', '.join(bad)}; allowed: {', '.join(sorted(_SEG_KEYS))}")
        missing = sorted({"t_start_s", "v_ref_V", "irradiance_W_m2"} - set(s))
        if missing:
            raise ModelFileError(f"{path} segments[{k}]: missing key(s) {', '.join(missing)}")
        where = f"{path} segments[{k}]"
        segments.append(Segment(_number(where, "t_start_s", s["t_start_s"]), _number(where, "v_ref_V", s["v_ref_V"]),
                                _number(where, "irradiance_W_m2", s["irradiance_W_m2"]),
                                None if s.get("load_ohm") is None else _number(where, "load_ohm", s["load_ohm"]),
                                _number(where, "ramp_s", s.get("ramp_s", 0.0))))
    meta = data.get("meta", {})
    if not isinstance(meta, dict):
        raise ModelFileError(f"{path}: meta = {meta!r} must be a table [meta]")
    start = scn.get("start", "discharged")
    if not isinstance(start, str):
        raise ModelFileError(f"{path} [scenario]: start = {start!r} must be a string: 'discharged' or 'steady'")
    where = f"{path} [scenario]"
    try:
        return Scenario(name=str(meta.get("name", Path(path).stem)), description=str(meta.get("description", "")),
                        t_end_s=_number(where, "t_end_s", scn["t_end_s"]), segments=tuple(segments), start=start,
                        temperature_C=_number(where, "temperature_C", scn.get("temperature_C", 25.0)))
    except ParameterError as err:
        raise ModelFileError(f"{path}: {err}") from err
