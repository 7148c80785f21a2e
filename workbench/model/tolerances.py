"""Tolerances as data: what a built board's parts differ by, and plant variants drawn from them.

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

Bad input is refused with one line naming the file, table and entry: an unknown table,
parameter, key or distribution; a non-positive sigma; ``low >= high``; a relative deviation at
or below -100 %; a correlated group mixing units; and, against a plant
(:meth:`ToleranceSet.check`, run by :func:`draw_variants`), a tolerance that makes a component
zero or negative or pushes it past a range the converter file's parameters are held to
(:class:`~workbench.model.plant.ConverterParams`, for example ``f_sw`` within 1 kHz-1 MHz), or
the module past its own.

The sensors of the board (gain errors, offsets, noise, ADC, anti-alias filter) are a file of
their own with the same entry grammar (:mod:`workbench.model.sensors`).

Variants: :func:`draw_variants` draws ``n`` plants from a tolerance set by a scrambled Sobol
sequence or a Latin hypercube (:mod:`scipy.stats.qmc`, seeded), one dimension per ungrouped
entry and per group.  Each variant records the nominal plant it varies
(:class:`~workbench.model.plant.VariantOf`), so the nominal plant's designs run on it
(:func:`workbench.model.fingerprint.check_design_plant`), and
:func:`workbench.model.writer.write_plant` writes it as ordinary model files (a plant file
naming its converter, module and load files) that ``workbench verify --plant FILE`` replays,
the plant file's ``[meta]`` recording the nominal plant.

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
import logging
import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import ModelFileError, ParameterError
from ..core.paths import designs_dir
from ..core.validation import INTEGER, PATH, check_args
from .files import read_toml, to_si
from .plant import ConverterParams, Plant, VariantOf

log = logging.getLogger(__name__)

__all__ = ["Tolerance", "ToleranceSet", "DISTRIBUTIONS", "METHODS", "NORMAL_REACH", "CONVERTER_PARAMETERS",
           "MODULE_PARAMETERS", "default_tolerances_path", "load_tolerances", "draw_deviations", "make_variant",
           "draw_variants"]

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
_KINDS = ("relative", "absolute", "loss")
_ENTRY_KEYS = ("cause", "distribution", "low", "high", "sigma", "mean", "unit", "group", "source", "years")
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")


def default_tolerances_path() -> Path:
    """The shipped tolerance file (beside the requirements)."""
    return designs_dir() / "tolerances.toml"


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
    # a sensor's channel is checked by its SensorSpec (workbench.model.sensors), which imports this module
    parts = target.split(".") if isinstance(target, str) else []
    ok = ((len(parts) == 2 and parts[0] == "converter" and parts[1] in CONVERTER_PARAMETERS)
          or (len(parts) == 2 and parts[0] == "module" and parts[1] in MODULE_PARAMETERS)
          or (len(parts) == 3 and parts[0] == "sensors" and parts[1] and parts[2] in ("gain_error", "offset")))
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
                    side = "lower" if end == 0 else "upper"
                    raise ParameterError(
                        f"{self._where()}{_named(f'converter.{param}', entries)} reaches {value:g} {unit} at its {side} "
                        f"end from {nominal:g} {unit} in converter '{conv.name}': {err}") from None
        entries = [e for e in self.entries if e.target.startswith("module.")]
        if entries:
            for end in (0, 1):
                k = _module_factor([(e, e.support()[end]) for e in entries])
                try:
                    _scaled_module(plant.pv, k, plant.pv.name)
                except ParameterError as err:
                    raise ParameterError(f"{self._where()}{_named('module', entries)} scales module '{plant.pv.name}' "
                                         f"by {k:g}: {err}") from None


def _named(what: str, entries) -> str:
    """``what`` and, when they are not simply ``what``, the ids of its entries."""
    ids = [e.id for e in entries]
    return what if ids == [what] else f"{what} ({', '.join(ids)})"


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
