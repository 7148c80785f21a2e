"""Tolerances and sensors as data: what a built board differs by, and plant variants drawn from it.

A *tolerance file* (TOML; the shipped default is ``workbench/data/designs/tolerances.toml``) gives
each uncertain parameter of the converter and the PV module one or more *contributions*, each a
distribution of a deviation from the nominal value with its unit and its source::

    [converter]
    L1 = [
      { cause = "tolerance", distribution = "truncnorm", sigma = 3.33, low = -10, high = 10, unit = "%", source = "..." },
      { cause = "dc_bias", distribution = "uniform", low = -20, high = 0, unit = "%", source = "..." },
    ]
    diode_v_f = { distribution = "uniform", low = -0.2, high = 0.05, unit = "V", source = "..." }
    L2 = { distribution = "truncnorm", sigma = 3.33, low = -10, high = 10, unit = "%", group = "L23", source = "..." }

    [module]
    power = { distribution = "uniform", low = 0, high = 3, unit = "%", source = "..." }
    degradation = { distribution = "truncnorm", mean = 0.5, sigma = 0.3, low = 0, high = 1, unit = "%/year",
                    years = 25, source = "..." }

Rules:

* ``distribution`` is ``uniform`` (``low``, ``high``), ``normal`` (``sigma``, optional ``mean``) or
  ``truncnorm`` (``sigma``, ``low``, ``high``, optional ``mean``): a normal distribution of mean
  ``mean`` (default 0) truncated to ``[low, high]``.  A plain normal is drawn within
  ``mean +- 6 sigma`` (:data:`NORMAL_REACH`; the 2e-9 of its mass beyond is put on that bound),
  and that reach is what the plant checks judge.
* ``unit = "%"`` makes a converter contribution relative, ``value * (1 + x)``; any unit that
  converts to the parameter's SI unit (``"mH"``, ``"mohm"``, ``"V"``) makes it an absolute
  deviation, ``value + x``.  A parameter with several contributions takes their product and sum:
  ``nominal * prod(1 + x_rel) + sum(x_abs)``.  With more than one, each needs a ``cause``
  (``tolerance``, ``ageing``, ``temperature``, ...), unique within the parameter; an entry is
  named ``converter.L1.dc_bias`` (or ``converter.L1`` when it is the only one).
* The module has two parameters, both acting on its current at every voltage (the I-V curve
  scaled by a factor ``k``, its power by the same factor, its voltages unchanged):
  ``power`` (the flash-test power tolerance, in ``%`` of the rating) and ``degradation`` (a
  yearly loss rate in ``%/year`` judged after ``years`` of service: ``k *= 1 - rate * years``).
  Scaling ``I_L``, ``I_o`` and ``alpha_sc`` by ``k`` and ``R_s``, ``R_sh`` by ``1/k`` scales the
  single-diode current exactly (``k`` identical modules in parallel): flash-test sorting bins and
  the common degradation modes (encapsulant browning, cell cracks, soiling) lose current, not
  voltage.
* ``group = "NAME"``: the members of a group are drawn as one (the same quantile of each
  member's own distribution; parts from one batch, two channels through one reference).  Members
  must share one unit: parameters of the same SI unit, all relative or all absolute.

Bad input is refused with one line naming the file, table and entry: an unknown table, parameter,
channel, key or distribution; a non-positive sigma; ``low >= high``; a relative deviation at or
below -100 %; a correlated group mixing units; and, against a plant (:meth:`ToleranceSet.check`,
run by :func:`draw_variants`), a tolerance that makes a component zero or negative or pushes it
past a range the converter file's parameters are held to (:class:`~workbench.model.plant.ConverterParams`,
for example ``f_sw`` within 1 kHz-1 MHz), or the module past its own.

A *sensor file* (``workbench/data/designs/sensors.toml``) describes the measurement chain of
each channel a controller reads (:data:`CHANNELS`, the names of
:data:`workbench.sim.quantise.SIGNALS`)::

    [sensors.v_out]
    gain_error = { distribution = "uniform", low = -0.5, high = 0.5, unit = "%", source = "..." }
    offset = { distribution = "uniform", low = -0.3, high = 0.3, unit = "V", source = "..." }
    noise_rms = { value = 0.5, unit = "V", source = "..." }
    adc_bits = { value = 12, unit = "1", source = "..." }
    full_scale = { value = 400, unit = "V", source = "..." }
    low = { value = 0, unit = "V", source = "..." }
    filter_tau = { value = 10, unit = "us", source = "..." }

A built board has one gain error and one offset per channel, drawn like the parameter
tolerances (the same entry grammar, absolute deviations from 0, contributions adding up); the
noise is a fresh sample every reading.  The reading of a true value ``x`` is
``Q(F[(1 + gain) x + offset] + noise)``: ``F`` the first-order anti-alias filter of time constant
``filter_tau``, ``noise`` white with ``noise_rms`` as seen in the sampled codes (the figure a
board's steady readings show), ``Q`` the ADC of ``adc_bits`` over ``[low, low + full_scale]``.
Sensors are a file of their own, not a table of the tolerance file: they belong to the
controller's board and its measurement chain, are chosen with the commands' ``--sensors`` apart
from ``--tolerances`` (a sensor study on the nominal plant, or tolerances with ideal sensors),
and one sensor file serves every converter variant.

Variants: :func:`draw_variants` draws ``n`` plants from a tolerance set by a scrambled Sobol
sequence or a Latin hypercube (:mod:`scipy.stats.qmc`, seeded), one dimension per ungrouped entry
and per group.  Each variant records the nominal plant it varies
(:class:`~workbench.model.plant.VariantOf`), so the nominal plant's designs run on it
(:func:`workbench.model.fingerprint.check_design_plant`), and :func:`write_plant` writes it as
ordinary model files (a plant file naming its converter, module and load files) that
``workbench verify --plant FILE`` replays, the plant file's ``[meta]`` recording the nominal plant.

Examples
--------
>>> from workbench.model.plant import load_plant
>>> plant = load_plant("default")
>>> variants = draw_variants(plant, load_tolerances(), n=4, seed=1)
>>> len(variants), variants[0].variant_of.index
(4, 0)
>>> from workbench.model.fingerprint import plant_fingerprint
>>> variants[0].variant_of.nominal_fingerprint == plant_fingerprint(plant)
True
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import logging
import math
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import ModelFileError, OutputError, ParameterError
from ..core.paths import designs_dir
from ..core.validation import INTEGER, PATH, check_args
from .files import read_quantities, read_toml, to_si
from .plant import ConverterParams, Plant, VariantOf

log = logging.getLogger(__name__)

__all__ = ["Tolerance", "ToleranceSet", "SensorSpec", "SensorSet", "SensorErrors", "DISTRIBUTIONS", "METHODS",
           "NORMAL_REACH", "CONVERTER_PARAMETERS", "MODULE_PARAMETERS", "CHANNELS", "default_tolerances_path",
           "default_sensors_path", "load_tolerances", "load_sensors", "draw_deviations", "make_variant",
           "draw_variants", "draw_sensor_errors", "write_plant"]

#: The distributions a contribution may have.
DISTRIBUTIONS = ("uniform", "normal", "truncnorm")
#: The sampling designs of :func:`draw_variants`.
METHODS = ("sobol", "lhs")
#: A plain normal is drawn within mean +- NORMAL_REACH sigma (two-sided mass beyond: 2e-9).
NORMAL_REACH = 6.0
#: Converter parameters a tolerance may vary, with their SI units: every part value and
#: parasitic of :class:`~workbench.model.plant.ConverterParams`; the modulator's duty limits and
#: ``v_out_max`` are limits the design sets, not properties of a part.
CONVERTER_PARAMETERS = {k: u for k, u in ConverterParams._UNITS.items() if k not in ("d_min", "d_max", "v_out_max")}
#: Module parameters: name -> (SI unit of the factor, accepted units and their factor to a fraction).
MODULE_PARAMETERS = {"power": {"%": 0.01, "1": 1.0}, "degradation": {"%/year": 0.01, "1/year": 1.0}}
#: Measured channels: name -> (Measurement attribute, SI unit of the value, SI unit of a difference).
#: The names are those of :data:`workbench.sim.quantise.SIGNALS` (a test keeps them equal).
CHANNELS = {
    "v_out": ("v_out_V", "V", "V"), "v_pv": ("v_pv_V", "V", "V"), "i_pv": ("i_pv_A", "A", "A"),
    "i_L1": ("i_L1_A", "A", "A"), "i_L2": ("i_L2_A", "A", "A"), "i_L3": ("i_L3_A", "A", "A"),
    "v_C1": ("v_C1_V", "V", "V"), "v_Cin": ("v_Cin_V", "V", "V"), "v_Co": ("v_Co_V", "V", "V"),
    "irradiance": ("irradiance_W_m2", "W/m2", "W/m2"), "temperature": ("temperature_C", "degC", "K"),
}
_KINDS = ("relative", "absolute", "loss")
_ENTRY_KEYS = ("cause", "distribution", "low", "high", "sigma", "mean", "unit", "group", "source", "years")
_SENSOR_KEYS = ("gain_error", "offset", "noise_rms", "adc_bits", "full_scale", "low", "filter_tau")
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")


def default_tolerances_path() -> Path:
    """The shipped tolerance file (beside the requirements)."""
    return designs_dir() / "tolerances.toml"


def default_sensors_path() -> Path:
    """The shipped sensor file."""
    return designs_dir() / "sensors.toml"


def _real_or_none(name: str, value) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value):
        raise ParameterError(f"{name} must be a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Tolerance:
    """One contribution to a parameter's deviation: a distribution, its bounds and where it comes from.

    Numbers are SI deviations: fractions for ``kind = "relative"`` and ``"loss"``, the parameter's
    SI unit for ``"absolute"``; ``unit`` and ``scale`` are how the file wrote them (``scale`` SI
    per written unit), used in messages.

    Parameters
    ----------
    target : str
        ``converter.<parameter>``, ``module.power``, ``module.degradation``,
        ``sensors.<channel>.gain_error`` or ``sensors.<channel>.offset``.
    distribution : {"uniform", "normal", "truncnorm"}
    kind : {"relative", "absolute", "loss"}
        The value becomes ``nominal * (1 + x)``, ``nominal + x`` or ``nominal * (1 - x)``.
    param_unit : str
        SI unit of the parameter (``"1"`` for the module's factor and a sensor's gain).
    source : str
        Where the figure comes from (non-empty).
    low, high : float or None
        Bounds of ``uniform`` and ``truncnorm`` (None for ``normal``).
    sigma : float or None
        Standard deviation of ``normal`` and ``truncnorm`` (> 0; None for ``uniform``).
    mean : float
        Mean of ``normal`` and ``truncnorm`` (within ``[low, high]``).
    cause : str
        Name of the contribution within its parameter (may be empty when it is the only one).
    group : str or None
        Correlated group: its members are drawn as one.
    unit : str
        The unit the file wrote the numbers in.
    scale : float
        SI deviation per written unit (0.01 for ``%``; times ``years`` for a ``%/year`` rate).
    years : float or None
        Service age a ``degradation`` rate is judged after [year].
    """

    target: str
    distribution: str
    kind: str
    param_unit: str
    source: str
    low: float | None = None
    high: float | None = None
    sigma: float | None = None
    mean: float = 0.0
    cause: str = ""
    group: str | None = None
    unit: str = ""
    scale: float = 1.0
    years: float | None = None

    def __post_init__(self):
        if self.distribution not in DISTRIBUTIONS:
            raise ParameterError(f"distribution = {self.distribution!r} is unknown; allowed: {', '.join(DISTRIBUTIONS)}")
        if self.kind not in _KINDS:
            raise ParameterError(f"kind = {self.kind!r} is unknown; allowed: {', '.join(_KINDS)}")
        if not isinstance(self.source, str) or not self.source.strip():
            raise ParameterError("source is empty: say where the figure comes from")
        if not isinstance(self.scale, (int, float)) or not (math.isfinite(self.scale) and self.scale > 0):
            raise ParameterError(f"scale = {self.scale!r} must be a finite number > 0")
        for key in ("low", "high", "sigma", "mean", "years"):
            object.__setattr__(self, key, _real_or_none(key, getattr(self, key)))
        if self.mean is None:
            object.__setattr__(self, "mean", 0.0)
        needs = {"uniform": ("low", "high"), "normal": ("sigma",), "truncnorm": ("sigma", "low", "high")}[self.distribution]
        for key in ("low", "high", "sigma"):
            given = getattr(self, key) is not None
            if key in needs and not given:
                raise ParameterError(f"a {self.distribution} distribution needs {key}")
            if key not in needs and given:
                extra = " (a normal distribution with bounds is truncnorm)" if self.distribution == "normal" else ""
                raise ParameterError(f"a {self.distribution} distribution takes no {key}{extra}")
        if self.distribution == "uniform" and self.mean != 0.0:
            raise ParameterError("a uniform distribution takes no mean (its bounds place it)")
        if self.sigma is not None and self.sigma <= 0.0:
            raise ParameterError(f"sigma = {self._fmt(self.sigma)} is out of range: it must be > 0")
        if self.low is not None and not self.low < self.high:
            raise ParameterError(f"low = {self._fmt(self.low)} must be below high = {self._fmt(self.high)}")
        if self.distribution == "truncnorm" and not self.low <= self.mean <= self.high:
            raise ParameterError(f"mean = {self._fmt(self.mean)} lies outside [low, high] = "
                                 f"[{self._fmt(self.low)}, {self._fmt(self.high)}]")
        lo, hi = self.support()
        if self.kind == "relative" and lo <= -1.0:
            raise ParameterError(f"reaches {self._fmt(lo)}, which makes the value zero or negative (allowed: above -100 %)")
        if self.kind == "loss" and hi >= 1.0:
            raise ParameterError(f"reaches a loss of {hi * 100:g} %, which leaves nothing (allowed: below 100 %)")

    def _fmt(self, si_value: float) -> str:
        return f"{si_value / self.scale:g} {self.unit}".strip()

    @property
    def id(self) -> str:
        """The entry's name: ``target`` or ``target.cause``."""
        return f"{self.target}.{self.cause}" if self.cause else self.target

    def support(self) -> tuple[float, float]:
        """Lowest and highest deviation a draw can take (SI; a normal's ``mean +- 6 sigma``)."""
        if self.distribution == "normal":
            return self.mean - NORMAL_REACH * self.sigma, self.mean + NORMAL_REACH * self.sigma
        return self.low, self.high

    def frozen(self):
        """The distribution as a frozen :mod:`scipy.stats` distribution of the SI deviation."""
        from scipy import stats

        if self.distribution == "uniform":
            return stats.uniform(loc=self.low, scale=self.high - self.low)
        if self.distribution == "normal":
            return stats.norm(loc=self.mean, scale=self.sigma)
        return stats.truncnorm((self.low - self.mean) / self.sigma, (self.high - self.mean) / self.sigma,
                               loc=self.mean, scale=self.sigma)

    def ppf(self, u) -> np.ndarray:
        """Deviations (SI) at quantiles ``u`` in [0, 1] (a normal's clipped to its reach)."""
        from scipy import special

        u = np.asarray(u, dtype=float)
        if self.distribution == "uniform":
            return self.low + u * (self.high - self.low)
        if self.distribution == "normal":
            edge = special.ndtr(-NORMAL_REACH)
            return self.frozen().ppf(np.clip(u, edge, 1.0 - edge))
        return np.clip(self.frozen().ppf(u), self.low, self.high)

    def describe(self) -> str:
        """One line: the entry, its distribution in the file's unit, its source."""
        if self.distribution == "uniform":
            shape = f"uniform [{self._fmt(self.low)}, {self._fmt(self.high)}]"
        else:
            shape = f"normal mean {self._fmt(self.mean)}, sigma {self._fmt(self.sigma)}"
            if self.distribution == "truncnorm":
                shape = f"truncated {shape} in [{self._fmt(self.low)}, {self._fmt(self.high)}]"
        if self.years is not None:
            shape += f" over {self.years:g} years"
        group = f", group {self.group}" if self.group else ""
        return f"{self.id}: {shape}{group} ({self.source})"


def _check_target(target: str) -> None:
    parts = target.split(".") if isinstance(target, str) else []
    ok = ((len(parts) == 2 and parts[0] == "converter" and parts[1] in CONVERTER_PARAMETERS)
          or (len(parts) == 2 and parts[0] == "module" and parts[1] in MODULE_PARAMETERS)
          or (len(parts) == 3 and parts[0] == "sensors" and parts[1] in CHANNELS and parts[2] in ("gain_error", "offset")))
    if not ok:
        raise ParameterError(f"tolerance target {target!r} is unknown; allowed: converter.<{', '.join(CONVERTER_PARAMETERS)}>, "
                             f"module.<{', '.join(MODULE_PARAMETERS)}>, sensors.<channel>.<gain_error, offset>")


@dataclass(frozen=True)
class ToleranceSet:
    """The tolerance entries of a file, and the layout of their draw.

    Parameters
    ----------
    entries : tuple of Tolerance
        Entry ids unique; a group's members share their parameter unit and kind.
    name : str
        The set's name (the file's ``[meta] name``).
    source : str
        The file it was read from ("" when built in code).
    """

    entries: tuple = ()
    name: str = "custom"
    source: str = ""

    def __post_init__(self):
        object.__setattr__(self, "entries", tuple(self.entries))
        seen = set()
        for e in self.entries:
            if not isinstance(e, Tolerance):
                raise ParameterError(f"tolerance entries must be Tolerance objects, got {type(e).__name__}")
            _check_target(e.target)
            if e.id in seen:
                raise ParameterError(f"tolerance entry {e.id} is given twice (give each contribution its own cause)")
            seen.add(e.id)
        first: dict = {}
        for e in self.entries:
            if e.group is None:
                continue
            f = first.setdefault(e.group, e)
            if (f.param_unit, f.kind) != (e.param_unit, e.kind):
                raise ParameterError(
                    f"group '{e.group}': {f.id} is {f.kind} in {f.param_unit} and {e.id} is {e.kind} in "
                    f"{e.param_unit}; the members of a correlated group must share one unit (and be all relative "
                    "or all absolute)")

    @property
    def ids(self) -> tuple[str, ...]:
        """Entry ids, in file order."""
        return tuple(e.id for e in self.entries)

    def layout(self) -> tuple[tuple[int, ...], ...]:
        """The draw's dimensions: per dimension the entries it drives (a group's members, or one entry)."""
        dims: list[list[int]] = []
        where: dict = {}
        for i, e in enumerate(self.entries):
            if e.group is None:
                dims.append([i])
            elif e.group in where:
                dims[where[e.group]].append(i)
            else:
                where[e.group] = len(dims)
                dims.append([i])
        return tuple(tuple(d) for d in dims)

    def describe(self) -> list[str]:
        """One line per entry."""
        return [e.describe() for e in self.entries]

    def _where(self) -> str:
        return f"{self.source}: " if self.source else f"tolerance set '{self.name}': "

    def check(self, plant: Plant) -> None:
        """Refuse a tolerance that takes ``plant`` out of the ranges its parameters are held to.

        Every parameter is taken to the lowest and to the highest value its entries reach together
        (each entry at an end of its support), one parameter at a time, and the converter or module
        is built there: the checks of :class:`~workbench.model.plant.ConverterParams` and
        :class:`~workbench.model.pv.PVModule` apply.

        Raises
        ------
        ParameterError
            One line naming the parameter, its entries, the value reached and the rule.
        """
        check_args("ToleranceSet.check", plant=(plant, Plant))
        conv = plant.converter
        base = conv.to_dict()
        for param, unit in CONVERTER_PARAMETERS.items():
            entries = [e for e in self.entries if e.target == f"converter.{param}"]
            if not entries:
                continue
            nominal = base[param]
            if nominal == 0.0 and any(e.kind == "relative" for e in entries):
                log.warning("%sconverter.%s is 0 in converter '%s': its relative tolerance changes nothing (give it in %s)",
                            self._where(), param, conv.name, unit)
            for end in (0, 1):
                value = _combine(nominal, [(e, e.support()[end]) for e in entries])
                try:
                    ConverterParams(**{**base, param: value})
                except ParameterError as err:
                    ids = ", ".join(e.id for e in entries)
                    side = "lower" if end == 0 else "upper"
                    raise ParameterError(
                        f"{self._where()}converter.{param} ({ids}) reaches {value:g} {unit} at its {side} end from "
                        f"{nominal:g} {unit} in converter '{conv.name}': {err}") from None
        entries = [e for e in self.entries if e.target.startswith("module.")]
        if entries:
            for end in (0, 1):
                k = _module_factor([(e, e.support()[end]) for e in entries])
                try:
                    _scaled_module(plant.pv, k, plant.pv.name)
                except ParameterError as err:
                    ids = ", ".join(e.id for e in entries)
                    raise ParameterError(f"{self._where()}module ({ids}) scales module '{plant.pv.name}' by {k:g}: "
                                         f"{err}") from None


def _combine(nominal: float, pairs) -> float:
    """``nominal * prod(1 + x_rel) * prod(1 - x_loss) + sum(x_abs)`` of (entry, deviation) pairs."""
    factor, shift = 1.0, 0.0
    for e, x in pairs:
        if e.kind == "relative":
            factor *= 1.0 + x
        elif e.kind == "loss":
            factor *= 1.0 - x
        else:
            shift += x
    return nominal * factor + shift


def _module_factor(pairs) -> float:
    return _combine(1.0, pairs)


def _scaled_module(pv, k: float, name: str):
    """``pv`` with its current scaled by ``k`` at every voltage (see the module docstring)."""
    if k == 1.0 and name == pv.name:
        return pv

    def scaled(x):
        return None if x is None else x * k

    return dataclasses.replace(pv, name=name, i_l_ref=pv.i_l_ref * k, i_o_ref=pv.i_o_ref * k, r_s=pv.r_s / k,
                               r_sh_ref=pv.r_sh_ref / k, alpha_sc=pv.alpha_sc * k, i_sc_ref=scaled(pv.i_sc_ref),
                               i_mp_ref=scaled(pv.i_mp_ref))


# --- reading files --------------------------------------------------------------------------------

def _entry_unit(mode: str, unit: str, param_unit: str, label: str) -> tuple[str, float]:
    """(kind, scale) of a contribution written in ``unit``."""
    if mode == "component":
        if unit == "%":
            return "relative", 0.01
        try:
            si, factor = to_si(unit)
        except KeyError:
            si, factor = None, 0.0
        if si != param_unit:
            raise ModelFileError(f"{label}: unit '{unit}' is neither % nor a unit of {param_unit}")
        return "absolute", factor
    if mode in MODULE_PARAMETERS:
        allowed = MODULE_PARAMETERS[mode]
        if unit not in allowed:
            raise ModelFileError(f"{label}: unit '{unit}' is not allowed; allowed: {', '.join(allowed)}")
        return ("relative" if mode == "power" else "loss"), allowed[unit]
    try:  # a sensor error: an absolute deviation from 0 in the channel's unit
        si, factor = to_si(unit)
    except KeyError:
        si, factor = None, 0.0
    if si != param_unit:
        raise ModelFileError(f"{label}: unit '{unit}' does not convert to {param_unit}")
    return "absolute", factor


def _parse_entries(raw, where: str, target: str, param_unit: str, mode: str) -> list[Tolerance]:
    """The contributions of one parameter (an inline table or an array of them)."""
    items = raw if isinstance(raw, list) else [raw]
    if not items:
        raise ModelFileError(f"{where}: an empty list of contributions (remove the entry instead)")
    causes = [it.get("cause", "") if isinstance(it, dict) else "" for it in items]
    if len(items) > 1:
        if not all(isinstance(c, str) and c for c in causes):
            raise ModelFileError(f"{where}: with {len(items)} contributions each needs a cause (e.g. cause = \"ageing\")")
        dup = sorted({c for c in causes if causes.count(c) > 1})
        if dup:
            raise ModelFileError(f"{where}: cause '{dup[0]}' is given twice")
    out = []
    for item, cause in zip(items, causes):
        label = f"{where} ({cause})" if cause else where
        if not isinstance(item, dict):
            raise ModelFileError(f"{label}: must be a table {{ distribution = ..., unit = \"...\", source = \"...\", ... }}")
        unknown = sorted(set(item) - set(_ENTRY_KEYS))
        if unknown:
            raise ModelFileError(f"{label}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(_ENTRY_KEYS)}")
        if not isinstance(cause, str) or (cause and not _NAME.match(cause)):
            raise ModelFileError(f"{label}: cause = {cause!r} must be a word (letters, digits, _ . + -)")
        for key in ("distribution", "unit", "source"):
            if not isinstance(item.get(key), str):
                raise ModelFileError(f"{label}: {key} = {item.get(key)!r}: a string is required")
        dist = item["distribution"]
        if dist not in DISTRIBUTIONS:
            raise ModelFileError(f"{label}: distribution = '{dist}' is unknown; allowed: {', '.join(DISTRIBUTIONS)}")
        group = item.get("group")
        if group is not None and not (isinstance(group, str) and _NAME.match(group)):
            raise ModelFileError(f"{label}: group = {group!r} must be a word (letters, digits, _ . + -)")
        kind, scale = _entry_unit(mode, item["unit"], param_unit, label)
        years = item.get("years")
        if mode == "degradation":
            if years is None:
                raise ModelFileError(f"{label}: a degradation rate needs years (the service age it is judged after)")
            if isinstance(years, bool) or not isinstance(years, (int, float)) or not 0 < years <= 100:
                raise ModelFileError(f"{label}: years = {years!r} is out of range: allowed (0, 100]")
            scale *= float(years)
        elif years is not None:
            raise ModelFileError(f"{label}: years applies to module.degradation only")
        nums = {}
        for key in ("low", "high", "sigma", "mean"):
            v = item.get(key)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise ModelFileError(f"{label}: {key} must be a finite number, got {v!r}")
            nums[key] = None if v is None else float(v) * scale
        try:
            out.append(Tolerance(target=target, distribution=dist, kind=kind, param_unit=param_unit,
                                 source=item["source"], low=nums["low"], high=nums["high"], sigma=nums["sigma"],
                                 mean=nums["mean"] or 0.0, cause=cause, group=group, unit=item["unit"],
                                 scale=scale, years=None if years is None else float(years)))
        except ParameterError as err:
            raise ModelFileError(f"{label}: {err}") from err
    return out


def _display(p: Path) -> str:
    """How a file is named in results: a shipped one by its place in the package
    (``workbench/data/designs/tolerances.toml``, the same on every machine), others by their path."""
    package = Path(__file__).resolve().parent.parent
    try:
        return str(Path(package.name) / p.resolve().relative_to(package))
    except ValueError:
        return str(p)


def _read_file(path, default: Path, kind: str) -> tuple[Path, dict]:
    p = Path(default if path is None else path)
    if p.is_dir():
        raise ModelFileError(f"{kind} file {p} is a folder, not a file")
    data = read_toml(p)
    meta = data.get("meta", {})
    if not isinstance(meta, dict) or set(meta) - {"name", "description"}:
        raise ModelFileError(f"{p} [meta]: holds name and description only")
    return p, data


def load_tolerances(path=None, plant: Plant | None = None) -> ToleranceSet:
    """Read a tolerance file (default: the shipped one).

    Parameters
    ----------
    path : path-like, optional
        A tolerance TOML file (format in the module docstring).
    plant : Plant, optional
        Also check the set against this plant (:meth:`ToleranceSet.check`).

    Returns
    -------
    ToleranceSet

    Raises
    ------
    ModelFileError
        A missing or malformed file, or an entry it refuses: one line naming the file, the table
        and the entry.
    ParameterError
        With ``plant``: a tolerance that takes the plant out of its parameters' ranges.
    """
    check_args("load_tolerances", path=(path, (PATH, None)), plant=(plant, (Plant, None)))
    p, data = _read_file(path, default_tolerances_path(), "tolerance")
    unknown = sorted(set(data) - {"meta", "converter", "module"})
    if unknown:
        raise ModelFileError(f"{p}: unknown table(s) {', '.join(unknown)}; allowed: meta, converter, module")
    entries: list[Tolerance] = []
    for table, allowed in (("converter", CONVERTER_PARAMETERS), ("module", MODULE_PARAMETERS)):
        body = data.get(table, {})
        if not isinstance(body, dict):
            raise ModelFileError(f"{p}: [{table}] must be a table")
        for param, raw in body.items():
            if param not in allowed:
                raise ModelFileError(f"{p} [{table}] {param}: unknown parameter; allowed: {', '.join(allowed)}")
            mode = "component" if table == "converter" else param
            unit = CONVERTER_PARAMETERS[param] if table == "converter" else "1"
            entries += _parse_entries(raw, f"{p} [{table}] {param}", f"{table}.{param}", unit, mode)
    try:
        tol = ToleranceSet(tuple(entries), name=str(data.get("meta", {}).get("name", p.stem)), source=_display(p))
    except ParameterError as err:
        raise ModelFileError(f"{p}: {err}") from err
    if plant is not None:
        tol.check(plant)
    return tol


@dataclass(frozen=True)
class SensorSpec:
    """The measurement chain of one channel (SI units; see the module docstring for the reading).

    Parameters
    ----------
    channel : str
        A name of :data:`CHANNELS`.
    gain_error, offset : tuple of Tolerance
        Contributions to the board's gain error [-] and offset [the channel's unit] (they add).
    noise_rms : float
        Rms of the white noise on each reading [the channel's unit], >= 0.
    adc_bits : int or None
        ADC resolution, 1-24 (None: not quantised).
    full_scale : float or None
        Width of the ADC's range [the channel's unit], > 0 with ``adc_bits``.
    low : float
        Lowest value of the ADC's range [the channel's unit].
    filter_tau : float
        Time constant of the first-order anti-alias filter [s], in [0, 1] (0: none).
    sources : tuple of (str, str)
        Per key the source the file gives.
    """

    channel: str
    gain_error: tuple = ()
    offset: tuple = ()
    noise_rms: float = 0.0
    adc_bits: int | None = None
    full_scale: float | None = None
    low: float = 0.0
    filter_tau: float = 0.0
    sources: tuple = ()

    def __post_init__(self):
        if self.channel not in CHANNELS:
            raise ParameterError(f"channel '{self.channel}' is unknown; allowed: {', '.join(CHANNELS)}")
        _, _, diff = CHANNELS[self.channel]
        object.__setattr__(self, "gain_error", tuple(self.gain_error))
        object.__setattr__(self, "offset", tuple(self.offset))
        for key, unit in (("gain_error", "1"), ("offset", diff)):
            for e in getattr(self, key):
                if not isinstance(e, Tolerance) or e.target != f"sensors.{self.channel}.{key}" or e.param_unit != unit:
                    raise ParameterError(f"{self.channel} {key}: entries must be Tolerance objects of target "
                                         f"sensors.{self.channel}.{key} in {unit}")
        noise = _real_or_none("noise_rms", self.noise_rms)
        if noise < 0.0:
            raise ParameterError(f"noise_rms = {noise:g} {diff} is out of range: it must be >= 0")
        object.__setattr__(self, "noise_rms", noise)
        if self.adc_bits is None:
            if self.full_scale is not None:
                raise ParameterError("full_scale is given without adc_bits")
        else:
            if isinstance(self.adc_bits, bool) or not float(self.adc_bits).is_integer() or not 1 <= self.adc_bits <= 24:
                raise ParameterError(f"adc_bits = {self.adc_bits!r} is out of range: allowed integers [1, 24]")
            object.__setattr__(self, "adc_bits", int(self.adc_bits))
            fs = _real_or_none("full_scale", self.full_scale)
            if fs is None or fs <= 0.0:
                raise ParameterError(f"full_scale = {self.full_scale!r} must be > 0 ({diff}) with adc_bits")
            object.__setattr__(self, "full_scale", fs)
        object.__setattr__(self, "low", _real_or_none("low", self.low))
        tau = _real_or_none("filter_tau", self.filter_tau)
        if not 0.0 <= tau <= 1.0:
            raise ParameterError(f"filter_tau = {tau:g} s is out of range: allowed [0, 1] s")
        object.__setattr__(self, "filter_tau", tau)
        object.__setattr__(self, "sources", tuple((str(k), str(v)) for k, v in self.sources))

    @property
    def attribute(self) -> str:
        """The :class:`~workbench.sim.interface.Measurement` attribute the channel fills."""
        return CHANNELS[self.channel][0]

    @property
    def unit(self) -> str:
        """SI unit of the channel's value."""
        return CHANNELS[self.channel][1]

    @property
    def lsb(self) -> float | None:
        """One ADC code [the channel's unit] (None when not quantised)."""
        return None if self.adc_bits is None else self.full_scale / (1 << self.adc_bits)


@dataclass(frozen=True)
class SensorSet:
    """The sensors of a board: one :class:`SensorSpec` per measured channel.

    Parameters
    ----------
    channels : tuple of SensorSpec
        At most one per channel.
    name : str
    source : str
        The file it was read from.
    """

    channels: tuple = ()
    name: str = "custom"
    source: str = ""

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(self.channels))
        names = [s.channel for s in self.channels if isinstance(s, SensorSpec)]
        if len(names) != len(self.channels):
            raise ParameterError("sensor channels must be SensorSpec objects")
        if len(set(names)) != len(names):
            raise ParameterError(f"sensor channel {next(n for n in names if names.count(n) > 1)} is given twice")
        _ = self.tolerances  # builds the set of the gain and offset entries: a group mixing units is refused

    def channel(self, name: str) -> SensorSpec | None:
        """The sensor of channel ``name`` (None when the set has none: a perfect reading)."""
        return next((s for s in self.channels if s.channel == name), None)

    @property
    def tolerances(self) -> ToleranceSet:
        """The gain and offset entries of every channel, as one set to draw boards from."""
        return ToleranceSet(tuple(e for s in self.channels for e in (*s.gain_error, *s.offset)),
                            name=self.name, source=self.source)


def load_sensors(path=None) -> SensorSet:
    """Read a sensor file (default: the shipped one).

    Parameters
    ----------
    path : path-like, optional
        A sensor TOML file: ``[sensors.<channel>]`` tables (format in the module docstring).

    Returns
    -------
    SensorSet

    Raises
    ------
    ModelFileError
        A missing or malformed file, an unknown channel or key, a negative noise, a bad ADC or
        filter figure: one line naming the file and the channel.
    """
    check_args("load_sensors", path=(path, (PATH, None)))
    p, data = _read_file(path, default_sensors_path(), "sensor")
    unknown = sorted(set(data) - {"meta", "sensors"})
    if unknown:
        raise ModelFileError(f"{p}: unknown table(s) {', '.join(unknown)}; allowed: meta, sensors")
    body = data.get("sensors", {})
    if not isinstance(body, dict):
        raise ModelFileError(f"{p}: [sensors] must hold one table per channel")
    specs = []
    for ch, table in body.items():
        where = f"{p} [sensors.{ch}]"
        if ch not in CHANNELS:
            raise ModelFileError(f"{where}: unknown channel; allowed: {', '.join(CHANNELS)}")
        if not isinstance(table, dict):
            raise ModelFileError(f"{where}: must be a table")
        bad = sorted(set(table) - set(_SENSOR_KEYS))
        if bad:
            raise ModelFileError(f"{where}: unknown key(s) {', '.join(bad)}; allowed: {', '.join(_SENSOR_KEYS)}")
        _, value_unit, diff = CHANNELS[ch]
        errors = {key: (_parse_entries(table[key], f"{where} {key}", f"sensors.{ch}.{key}", unit, "error")
                        if key in table else [])
                  for key, unit in (("gain_error", "1"), ("offset", diff))}
        schema = {"noise_rms": diff, "adc_bits": "1", "full_scale": diff, "low": value_unit, "filter_tau": "s"}
        quantities = {k: v for k, v in table.items() if k in schema}
        nan = float("nan")
        q = read_quantities(quantities, schema, where,
                            {"noise_rms": 0.0, "adc_bits": nan, "full_scale": nan, "low": 0.0, "filter_tau": 0.0})
        vals = {k: (None if math.isnan(v.value) else v.value) for k, v in q.items()}
        sources = tuple((k, q[k].source) for k in schema if k in quantities)
        try:
            specs.append(SensorSpec(ch, tuple(errors["gain_error"]), tuple(errors["offset"]), noise_rms=vals["noise_rms"],
                                    adc_bits=vals["adc_bits"], full_scale=vals["full_scale"], low=vals["low"],
                                    filter_tau=vals["filter_tau"], sources=sources))
        except ParameterError as err:
            raise ModelFileError(f"{where}: {err}") from err
    try:
        return SensorSet(tuple(specs), name=str(data.get("meta", {}).get("name", p.stem)), source=_display(p))
    except ParameterError as err:
        raise ModelFileError(f"{p}: {err}") from err


# --- drawing --------------------------------------------------------------------------------------

def _engine_seed(cls) -> str:
    # scipy >= 1.15 names the generator argument rng, earlier versions seed
    return "rng" if "rng" in inspect.signature(cls).parameters else "seed"


def _unit_sample(d: int, n: int, seed: int, method: str) -> np.ndarray:
    """``n`` points of the unit cube of dimension ``d`` (scrambled Sobol or Latin hypercube)."""
    from scipy.stats import qmc

    if d == 0:
        return np.empty((n, 0))
    if method == "sobol":
        engine = qmc.Sobol(d, scramble=True, **{_engine_seed(qmc.Sobol): seed})
        with warnings.catch_warnings():
            # a prefix of n points that is no power of 2 is still low-discrepancy; only the exact
            # balance of every dyadic interval needs n = 2^m (scipy warns about it)
            warnings.filterwarnings("ignore", message=".*balance properties.*")
            return engine.random(n)
    return qmc.LatinHypercube(d, **{_engine_seed(qmc.LatinHypercube): seed}).random(n)


def _check_draw(func: str, n, seed, method) -> None:
    check_args(func, n=(n, INTEGER), seed=(seed, INTEGER), method=(method, str))
    if n < 1:
        raise ParameterError(f"{func}: n = {n} is out of range: draw at least 1")
    if seed < 0:
        raise ParameterError(f"{func}: seed = {seed} is out of range: it must be >= 0")
    if method not in METHODS:
        raise ParameterError(f"{func}: method = {method!r} is unknown; allowed: {', '.join(METHODS)}")


def draw_deviations(tolerances: ToleranceSet, n: int, seed: int, method: str = "sobol") -> np.ndarray:
    """Deviations of ``n`` draws, one column per entry (SI; a group's columns from one quantile).

    Parameters
    ----------
    tolerances : ToleranceSet
    n : int
        Number of draws, >= 1; a power of 2 keeps the Sobol design balanced in every marginal.
    seed : int
        Seed of the scrambling (Sobol) or permutation (Latin hypercube), >= 0.
    method : {"sobol", "lhs"}

    Returns
    -------
    ndarray (n, len(tolerances.entries))
        Each column stratified: one point in each of the ``n`` equal-probability intervals of
        its distribution when ``n`` is a power of 2 (Sobol) or always (Latin hypercube).
    """
    check_args("draw_deviations", tolerances=(tolerances, ToleranceSet))
    _check_draw("draw_deviations", n, seed, method)
    layout = tolerances.layout()
    u = _unit_sample(len(layout), int(n), int(seed), method)
    out = np.empty((int(n), len(tolerances.entries)))
    for j, members in enumerate(layout):
        for i in members:
            out[:, i] = tolerances.entries[i].ppf(u[:, j])
    return out


def make_variant(plant: Plant, tolerances: ToleranceSet, deviations, index: int | None = None) -> Plant:
    """The variant of ``plant`` at the given deviations of ``tolerances``' entries.

    Parameters
    ----------
    plant : Plant
        The nominal plant (not itself a variant).
    tolerances : ToleranceSet
    deviations : array_like (len(tolerances.entries),)
        SI deviation per entry (a row of :func:`draw_deviations`, or a point a search chose).
    index : int, optional
        The variant's number (named in its name, ``<plant>-v0003``).

    Returns
    -------
    Plant
        With :attr:`~workbench.model.plant.Plant.variant_of` recording ``plant`` (sensor entries
        of the set, if any, are ignored: they are no plant parameter).

    Raises
    ------
    ParameterError
        ``plant`` is a variant already, the deviations do not match the entries, or they take a
        parameter out of its range.
    """
    from .fingerprint import plant_description, plant_fingerprint

    check_args("make_variant", plant=(plant, Plant), tolerances=(tolerances, ToleranceSet),
               index=(index, (INTEGER, None)))
    if plant.variant_of is not None:
        raise ParameterError(f"plant '{plant.name}' is itself a variant (of {plant.variant_of.nominal_fingerprint[:8]}, "
                             f"{plant.variant_of.nominal_description}): draw variants from the nominal plant")
    dev = np.asarray(deviations, dtype=float).reshape(-1)
    if dev.size != len(tolerances.entries) or not np.all(np.isfinite(dev)):
        raise ParameterError(f"deviations must be {len(tolerances.entries)} finite numbers (one per entry of "
                             f"'{tolerances.name}'), got {dev.size}")
    tag = f"v{index:04d}" if index is not None else "variant"
    pairs = list(zip(tolerances.entries, dev.tolist()))
    conv = plant.converter
    changes = {}
    for param in CONVERTER_PARAMETERS:
        mine = [(e, x) for e, x in pairs if e.target == f"converter.{param}"]
        if mine:
            changes[param] = _combine(getattr(conv, param), mine)
    module = [(e, x) for e, x in pairs if e.target.startswith("module.")]
    try:
        if changes:
            conv = dataclasses.replace(conv, name=f"{conv.name}-{tag}", **changes)
        pv = _scaled_module(plant.pv, _module_factor(module), f"{plant.pv.name}-{tag}") if module else plant.pv
    except ParameterError as err:
        raise ParameterError(f"variant {tag} of plant '{plant.name}' ({tolerances.name}): {err}") from None
    variant = dataclasses.replace(plant, pv=pv, converter=conv, name=f"{plant.name}-{tag}", variant_of=None)
    record = VariantOf(plant_fingerprint(plant), plant_fingerprint(variant), plant_description(plant),
                       None if index is None else int(index),
                       f"{tolerances.name} ({tolerances.source})" if tolerances.source else tolerances.name,
                       tuple(zip(tolerances.ids, dev.tolist())))
    return dataclasses.replace(variant, variant_of=record)


def draw_variants(plant: Plant, tolerances: ToleranceSet, n: int, seed: int, method: str = "sobol") -> tuple[Plant, ...]:
    """``n`` variants of ``plant`` drawn from ``tolerances`` (seeded, repeatable).

    Parameters
    ----------
    plant : Plant
        The nominal plant.
    tolerances : ToleranceSet
        Checked against ``plant`` first (:meth:`ToleranceSet.check`).
    n : int
        Number of variants, >= 1 (a power of 2 balances the Sobol design).
    seed : int
        >= 0; the same seed gives the same variants.
    method : {"sobol", "lhs"}
        Scrambled Sobol sequence or Latin hypercube (:mod:`scipy.stats.qmc`), one dimension per
        ungrouped entry and per correlated group.

    Returns
    -------
    tuple of Plant
        Variant ``i`` is named ``<plant>-v<i>`` and records ``plant`` and its deviations in
        :attr:`~workbench.model.plant.Plant.variant_of`; the nominal plant's designs run on it.
    """
    check_args("draw_variants", plant=(plant, Plant), tolerances=(tolerances, ToleranceSet))
    _check_draw("draw_variants", n, seed, method)
    tolerances.check(plant)
    devs = draw_deviations(tolerances, n, seed, method)
    return tuple(make_variant(plant, tolerances, devs[i], i) for i in range(int(n)))


@dataclass(frozen=True)
class SensorErrors:
    """The gain error and offset of each channel of one drawn board.

    Parameters
    ----------
    index : int
        The board's number in its draw.
    errors : tuple of (str, float, float)
        ``(channel, gain_error [-], offset [the channel's unit])`` per channel of the set.
    """

    index: int
    errors: tuple = ()

    def of(self, channel: str) -> tuple[float, float]:
        """``(gain_error, offset)`` of ``channel`` ((0, 0) when the set has no such sensor)."""
        return next(((g, o) for c, g, o in self.errors if c == channel), (0.0, 0.0))


def draw_sensor_errors(sensors: SensorSet, n: int, seed: int, method: str = "sobol") -> tuple[SensorErrors, ...]:
    """The gain errors and offsets of ``n`` boards drawn from ``sensors`` (seeded, as :func:`draw_variants`)."""
    check_args("draw_sensor_errors", sensors=(sensors, SensorSet))
    _check_draw("draw_sensor_errors", n, seed, method)
    tol = sensors.tolerances
    devs = draw_deviations(tol, n, seed, method)
    out = []
    for i in range(int(n)):
        errs = []
        for s in sensors.channels:
            gain = sum(devs[i, tol.ids.index(e.id)] for e in s.gain_error)
            off = sum(devs[i, tol.ids.index(e.id)] for e in s.offset)
            errs.append((s.channel, float(gain), float(off)))
        out.append(SensorErrors(i, tuple(errs)))
    return tuple(out)


# --- writing model files --------------------------------------------------------------------------

def _num(x) -> str:
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return str(int(x))
    x = float(x)
    if not math.isfinite(x):
        raise ParameterError(f"cannot write the non-finite value {x} to a model file")
    return repr(x)  # the shortest text that reads back as the same double


def _q(value, unit: str, source: str) -> str:
    return f"{{ value = {_num(value)}, unit = {json.dumps(unit)}, source = {json.dumps(source, ensure_ascii=False)} }}"


def _stem(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", str(name)).lstrip(".") or "unnamed"


def _converter_text(plant: Plant) -> str:
    from .devices import DEVICE_TABLE_UNITS

    conv = plant.converter
    v = plant.variant_of
    dev = dict(v.deviations) if v is not None else {}

    def src(key):
        mine = [k for k in dev if k == f"converter.{key}" or k.startswith(f"converter.{key}.")]
        if not mine:
            return "as the nominal converter" if v is not None else "written by workbench.model.tolerances.write_plant"
        return "drawn deviations (a fraction of the nominal value for a relative entry, SI otherwise): " + ", ".join(
            f"{k} {dev[k]:+.6g}" for k in mine)

    lines = [f"# Converter of plant '{plant.name}', written by workbench.model.tolerances.write_plant (SI units).", "",
             "[meta]", f"name = {json.dumps(conv.name)}",
             f"description = {json.dumps(_description(plant, 'converter'), ensure_ascii=False)}", ""]
    for table, keys in (("components", ("L1", "L2", "L3", "Cin", "C1", "Co", "f_sw")),
                        ("parasitics", ConverterParams._NONNEG), ("limits", ("d_min", "d_max", "v_out_max"))):
        lines.append(f"[{table}]")
        lines += [f"{k} = {_q(getattr(conv, k), ConverterParams._UNITS[k], src(k))}" for k in keys]
        lines.append("")
    if plant.device_table is not None:
        lines.append("[devices]")
        lines += [f"{k} = {_q(x, DEVICE_TABLE_UNITS[k], 'as the nominal converter file')}"
                  for k, x in plant.device_table.items()]
        lines.append("")
    return "\n".join(lines)


def _description(plant: Plant, what: str) -> str:
    v = plant.variant_of
    if v is None:
        return f"{what} of plant {plant.name}"
    return f"{what} of variant {v.index} of plant {v.nominal_fingerprint[:8]} ({v.nominal_description}), tolerances {v.tolerances}"


def _module_text(plant: Plant) -> str:
    pv = plant.pv
    v = plant.variant_of
    drawn = [k for k, _ in (v.deviations if v is not None else ()) if k.startswith("module.")]
    how = ("the nominal module's current scaled by " + ", ".join(drawn)) if drawn else "the module's parameters"
    rows = [("n_s", pv.n_s, "cells"), ("i_l_ref", pv.i_l_ref, "A"), ("i_o_ref", pv.i_o_ref, "A"), ("r_s", pv.r_s, "ohm"),
            ("r_sh_ref", pv.r_sh_ref, "ohm"), ("a_ref", pv.a_ref, "V"), ("alpha_sc", pv.alpha_sc, "A/K"),
            ("beta_oc", pv.beta_oc, "V/K"), ("gamma_pmp", pv.gamma_pmp, "1/K"), ("adjust", pv.adjust, "%"),
            ("t_ref", pv.t_ref_C, "degC"), ("g_ref", pv.g_ref, "W/m2"), ("eg_ref", pv.eg_ref, "eV"),
            ("deg_dt", pv.deg_dt, "1/K")]
    rows += [(k, getattr(pv, k), "V" if k[0] == "v" else "A") for k in ("i_sc_ref", "v_oc_ref", "v_mp_ref", "i_mp_ref")
             if getattr(pv, k) is not None]
    lines = [f"# PV module of plant '{plant.name}', written by workbench.model.tolerances.write_plant: the five",
             "# single-diode parameters at reference conditions as solved or drawn (SI units).", "",
             "[meta]", f"name = {json.dumps(pv.name)}",
             f"description = {json.dumps(_description(plant, 'module') + '; ' + how, ensure_ascii=False)}",
             'kind = "single_diode"', "", "[parameters]"]
    lines += [f"{k} = {_q(x, u, how)}" for k, x, u in rows]
    return "\n".join(lines) + "\n"


def _load_text(plant: Plant) -> str:
    ld = plant.load
    rows = [("irradiance_min", ld.irradiance_min, "W/m2"), ("irradiance_max", ld.irradiance_max, "W/m2"),
            ("v_ref_min", ld.v_ref_min, "V"), ("v_ref_max", ld.v_ref_max, "V"),
            ("load_factor_min", ld.load_factor_min, "1"), ("load_factor_max", ld.load_factor_max, "1"),
            ("temperature", ld.temperature_C, "degC"), ("temperature_min", ld.temperature_min_C, "degC"),
            ("temperature_max", ld.temperature_max_C, "degC")]
    src = "as the nominal load file" if plant.variant_of is not None else "written by workbench.model.tolerances.write_plant"
    lines = [f"# Load and envelope of plant '{plant.name}', written by workbench.model.tolerances.write_plant.", "",
             "[meta]", f"name = {json.dumps(ld.name)}",
             f"description = {json.dumps(_description(plant, 'load'), ensure_ascii=False)}", "",
             "[load]", f"R_load = {_q(ld.R_load, 'ohm', src)}", "", "[envelope]"]
    lines += [f"{k} = {_q(x, u, src)}" for k, x, u in rows]
    return "\n".join(lines) + "\n"


def _plant_text(plant: Plant, files: Mapping[str, str]) -> str:
    from .fingerprint import plant_description

    v = plant.variant_of
    lines = [f"# Plant {plant_description(plant)}, written by workbench.model.tolerances.write_plant."]
    if v is not None:
        lines += [f"# Variant {v.index} of plant {v.nominal_fingerprint[:8]} ({v.nominal_description}), drawn from",
                  f"# tolerances {v.tolerances}: the nominal plant's designs run on it as long as its",
                  "# parameters are these (variant_fingerprint)."]
    lines += ["", "[plant]"] + [f"{k} = {json.dumps(f)}" for k, f in files.items()]
    lines += [f"devices = {json.dumps(plant.devices)}", "", "[meta]", f"name = {json.dumps(plant.name)}",
              f"description = {json.dumps(_description(plant, 'plant'), ensure_ascii=False)}"]
    if v is not None:
        lines += [f"nominal_fingerprint = {json.dumps(v.nominal_fingerprint)}",
                  f"variant_fingerprint = {json.dumps(v.fingerprint)}",
                  f"nominal_description = {json.dumps(v.nominal_description, ensure_ascii=False)}"]
        if v.index is not None:
            lines.append(f"variant_index = {v.index}")
        lines += [f"tolerances = {json.dumps(v.tolerances, ensure_ascii=False)}", "", "[meta.deviations]"]
        lines += [f"{json.dumps(k)} = {_num(x)}" for k, x in v.deviations]
    return "\n".join(lines) + "\n"


def write_plant(plant: Plant, folder) -> Path:
    """Write ``plant`` as model files that :func:`~workbench.model.plant.load_plant` reads back.

    ``folder/<plant>.toml`` names ``converters/<converter>.toml``, ``pv_modules/<module>.toml``
    (the single-diode parameters, kind ``single_diode``) and ``loads/<load>.toml`` beside it,
    every value in SI units as the shortest decimal that reads back as the same double, so the
    plant read back has the same fingerprint.  A variant's plant file records its nominal plant
    in ``[meta]`` (:data:`workbench.model.plant.VARIANT_META`), so ``workbench verify --plant
    FILE`` runs the nominal plant's designs on it.

    Parameters
    ----------
    plant : Plant
    folder : path-like
        Created if missing.  A file already there with other content is not overwritten.

    Returns
    -------
    Path
        The plant file.

    Raises
    ------
    OutputError
        A file of the same name with other content is in the way, or a file cannot be written.
    """
    from ..core.io import atomic_write_text

    check_args("write_plant", plant=(plant, Plant), folder=(folder, PATH))
    folder = Path(folder)
    files = {"pv_module": f"pv_modules/{_stem(plant.pv.name)}.toml",
             "converter": f"converters/{_stem(plant.converter.name)}.toml",
             "load": f"loads/{_stem(plant.load.name)}.toml"}
    texts = {files["converter"]: _converter_text(plant), files["pv_module"]: _module_text(plant),
             files["load"]: _load_text(plant)}
    texts[f"{_stem(plant.name)}.toml"] = _plant_text(plant, files)
    for rel, text in texts.items():
        target = folder / rel
        if target.exists() and (not target.is_file() or target.read_text(encoding="utf-8") != text):
            raise OutputError(f"{target} exists with other content (another plant's file of the same name): "
                              "write to another folder")
    for rel, text in texts.items():
        atomic_write_text(folder / rel, text)
    return folder / f"{_stem(plant.name)}.toml"
