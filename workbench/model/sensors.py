"""Sensors as data: the measurement chain of each channel a controller reads, and boards drawn from it.

A *sensor file* (TOML; the shipped default is ``workbench/data/designs/sensors.toml``) has one
table per measured channel (:data:`CHANNELS`, the names of :data:`workbench.sim.quantise.SIGNALS`)::

    [sensors.v_out]
    gain_error = { distribution = "uniform", low = -0.5, high = 0.5, unit = "%", source = "..." }
    offset = { distribution = "uniform", low = -0.3, high = 0.3, unit = "V", source = "..." }
    noise_rms = { value = 0.5, unit = "V", source = "..." }
    adc_bits = { value = 12, unit = "1", source = "..." }
    full_scale = { value = 400, unit = "V", source = "..." }
    low = { value = 0, unit = "V", source = "..." }
    filter_tau = { value = 10, unit = "us", source = "..." }

``gain_error`` [-] and ``offset`` [the channel's unit; a temperature difference in K] are
tolerance entries in the grammar of :mod:`workbench.model.tolerances` (a distribution, its
bounds, unit and source; several contributions with a ``cause`` each add up; a ``group`` draws
channels through one reference as one): a built board has one gain error and one offset per
channel, drawn by :func:`draw_sensor_errors`.  The other keys are quantities in the model files'
format (:func:`workbench.model.files.read_quantities`), all optional: no noise, no ADC, no filter.

The reading of a true value ``x`` is ``Q(F[(1 + gain) x + offset] + noise)``: ``F`` the
first-order anti-alias filter of time constant ``filter_tau``; ``noise`` white, a fresh sample at
every reading, of rms ``noise_rms`` as the sampled codes show it (the figure a board's steady
readings give); ``Q`` the ADC of ``adc_bits`` over ``[low, low + full_scale]``.  A channel the
file does not name is read perfectly.

Sensors are a file of their own, not a table of the tolerance file: they belong to the
controller's board and its measurement chain, are chosen with a command's ``--sensors`` apart
from ``--tolerances`` (a sensor study on the nominal plant, or the converter's tolerances with
ideal sensors), and one sensor file serves every converter variant.

Bad input is refused with one line naming the file and the channel: an unknown channel or key,
a negative noise, an ADC of other than 1-24 bits or without a positive full scale, a negative
filter time constant, an error entry the tolerance grammar refuses, a group mixing units.

Examples
--------
>>> sensors = load_sensors()
>>> sensors.channel("v_out").noise_rms
0.5
>>> boards = draw_sensor_errors(sensors, n=4, seed=1)
>>> gain, offset = boards[0].of("v_out")
>>> abs(gain) <= 0.005 and abs(offset) <= 0.3
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import ModelFileError, ParameterError
from ..core.paths import designs_dir
from ..core.validation import PATH, check_args
from .files import read_quantities
from .tolerances import (
    Tolerance,
    ToleranceSet,
    _check_draw,
    _display,
    _parse_entries,
    _read_file,
    _real_or_none,
    draw_deviations,
)

__all__ = ["CHANNELS", "SensorSpec", "SensorSet", "SensorErrors", "default_sensors_path", "load_sensors",
           "draw_sensor_errors"]

#: Measured channels: name -> (Measurement attribute, SI unit of the value, SI unit of a difference).
#: The names are those of :data:`workbench.sim.quantise.SIGNALS` (a test keeps them equal).
CHANNELS = {
    "v_out": ("v_out_V", "V", "V"), "v_pv": ("v_pv_V", "V", "V"), "i_pv": ("i_pv_A", "A", "A"),
    "i_L1": ("i_L1_A", "A", "A"), "i_L2": ("i_L2_A", "A", "A"), "i_L3": ("i_L3_A", "A", "A"),
    "v_C1": ("v_C1_V", "V", "V"), "v_Cin": ("v_Cin_V", "V", "V"), "v_Co": ("v_Co_V", "V", "V"),
    "irradiance": ("irradiance_W_m2", "W/m2", "W/m2"), "temperature": ("temperature_C", "degC", "K"),
}
_SENSOR_KEYS = ("gain_error", "offset", "noise_rms", "adc_bits", "full_scale", "low", "filter_tau")


def default_sensors_path() -> Path:
    """The shipped sensor file (beside the requirements and the tolerances)."""
    return designs_dir() / "sensors.toml"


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
