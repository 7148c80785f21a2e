"""Plant data: converter parts and parasitics, load and envelope, and the plant bundle.

The values come from the TOML files in ``models/`` (see :mod:`workbench.model.files`); the
dataclasses here are frozen and validated on construction, all values in SI units.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import ModelFileError, ParameterError
from ..core.validation import NAME_OR_PATH, check_args, check_positive, check_range
from .files import find_model_file, read_quantities, read_toml

__all__ = ["ConverterParams", "LoadParams", "Plant", "VariantOf", "load_converter", "load_load", "load_plant"]


@dataclass(frozen=True)
class ConverterParams:
    """Components, parasitics and limits of the high-gain boost converter (SI units).

    Parameters
    ----------
    L1, L2, L3 : float
        Inductances [H].
    Cin, C1, Co : float
        Capacitances [F].
    f_sw : float
        Switching frequency [Hz].
    r_ds_on : float
        MOSFET on-resistance [ohm] (all three switches).
    c_oss : float
        MOSFET output capacitance [F] (used by the SPICE netlist only).
    diode_v_f, diode_r_d : float
        Diode piecewise-linear forward model: threshold [V] and slope resistance [ohm].
    r_L1, r_L2, r_L3 : float
        Inductor DC resistances [ohm].
    esr_Cin, esr_C1, esr_Co : float
        Capacitor equivalent series resistances [ohm].
    d_min, d_max : float
        Duty-ratio limits of the modulator [-].
    v_out_max : float
        Highest admissible output voltage [V].
    name : str
        Name of the model file.
    """

    L1: float
    L2: float
    L3: float
    Cin: float
    C1: float
    Co: float
    f_sw: float
    r_ds_on: float = 0.0
    c_oss: float = 0.0
    diode_v_f: float = 0.0
    diode_r_d: float = 0.0
    r_L1: float = 0.0
    r_L2: float = 0.0
    r_L3: float = 0.0
    esr_Cin: float = 0.0
    esr_C1: float = 0.0
    esr_Co: float = 0.0
    d_min: float = 0.0
    d_max: float = 0.8
    v_out_max: float = 400.0
    name: str = "custom"

    _POSITIVE = ("L1", "L2", "L3", "Cin", "C1", "Co", "f_sw", "v_out_max")
    _NONNEG = ("r_ds_on", "c_oss", "diode_v_f", "diode_r_d", "r_L1", "r_L2", "r_L3",
               "esr_Cin", "esr_C1", "esr_Co")
    _UNITS = {"L1": "H", "L2": "H", "L3": "H", "Cin": "F", "C1": "F", "Co": "F", "f_sw": "Hz",
              "r_ds_on": "ohm", "c_oss": "F", "diode_v_f": "V", "diode_r_d": "ohm",
              "r_L1": "ohm", "r_L2": "ohm", "r_L3": "ohm", "esr_Cin": "ohm", "esr_C1": "ohm",
              "esr_Co": "ohm", "d_min": "1", "d_max": "1", "v_out_max": "V"}

    #: Switching frequencies the models are meant for [Hz] (the co-simulation's cost grows with f_sw).
    F_SW_RANGE = (1e3, 1e6)

    def __post_init__(self):
        for f in self._POSITIVE:
            object.__setattr__(self, f, check_positive(f, getattr(self, f), self._UNITS[f]))
        check_range("f_sw", self.f_sw, *self.F_SW_RANGE, "Hz")
        for f in self._NONNEG:
            object.__setattr__(self, f, check_range(f, getattr(self, f), 0.0, None, self._UNITS[f]))
        check_range("d_min", self.d_min, 0.0, 1.0, high_inclusive=False)
        check_range("d_max", self.d_max, self.d_min, 1.0, low_inclusive=False, high_inclusive=False)

    @property
    def t_sw(self) -> float:
        """Switching period [s]."""
        return 1.0 / self.f_sw

    def ideal(self) -> ConverterParams:
        """The same converter without any parasitic (for closed-form checks)."""
        zero = {f: 0.0 for f in self._NONNEG}
        return dataclasses.replace(self, **zero)

    def to_dict(self) -> dict:
        """Plain dict of the parameters (SI units)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass(frozen=True)
class LoadParams:
    """Load and design envelope.

    Parameters
    ----------
    R_load : float
        Load resistance across Co [ohm].
    irradiance_min, irradiance_max : float
        Irradiance range of the design envelope [W/m2].
    v_ref_min, v_ref_max : float
        Output-voltage reference range of the envelope [V].
    load_factor_min, load_factor_max : float
        Load-resistance range of the envelope as multiples of ``R_load`` [-].
    temperature_C : float
        Cell temperature used by default [degC].
    temperature_min_C, temperature_max_C : float
        Cell-temperature range of the envelope [degC] (default -10 to 70: a cold clear morning to a
        module in full sun, whose cells run 20-45 K above the air).
    """

    R_load: float
    irradiance_min: float = 200.0
    irradiance_max: float = 1000.0
    v_ref_min: float = 150.0
    v_ref_max: float = 300.0
    load_factor_min: float = 0.5
    load_factor_max: float = 2.0
    temperature_C: float = 25.0
    temperature_min_C: float = -10.0
    temperature_max_C: float = 70.0
    name: str = "custom"

    def __post_init__(self):
        check_positive("R_load", self.R_load, "ohm")
        check_range("irradiance_min", self.irradiance_min, 0.0, None, "W/m2")
        check_range("irradiance_max", self.irradiance_max, self.irradiance_min, 1500.0, "W/m2")
        check_positive("v_ref_min", self.v_ref_min, "V")
        check_range("v_ref_max", self.v_ref_max, self.v_ref_min, None, "V")
        check_positive("load_factor_min", self.load_factor_min)
        check_range("load_factor_max", self.load_factor_max, self.load_factor_min, None)
        check_range("temperature_C", self.temperature_C, -40.0, 100.0, "degC")
        check_range("temperature_min_C", self.temperature_min_C, -40.0, 100.0, "degC")
        check_range("temperature_max_C", self.temperature_max_C, self.temperature_min_C, 100.0, "degC")


_HEX = frozenset("0123456789abcdef")


def _is_fingerprint(value) -> bool:
    return isinstance(value, str) and len(value) == 64 and set(value) <= _HEX


@dataclass(frozen=True)
class VariantOf:
    """What a plant variant varies: its nominal plant and its own parameters when it was drawn.

    A variant (:func:`workbench.model.tolerances.draw_variants`) runs the designs made for its
    nominal plant (:func:`workbench.model.fingerprint.check_design_plant`) as long as its
    parameters are the ones drawn: ``fingerprint`` is the variant's own plant fingerprint at
    drawing, so a variant edited afterwards (another converter value, another load) is another
    plant again.

    Parameters
    ----------
    nominal_fingerprint : str
        Plant fingerprint (64 hex digits) of the nominal plant.
    fingerprint : str
        Plant fingerprint of the variant as drawn.
    nominal_description : str
        The nominal plant's description (:func:`workbench.model.fingerprint.plant_description`).
    index : int or None
        Index of the variant in its draw.
    tolerances : str
        The tolerance set it was drawn from (its name and file).
    deviations : tuple of (str, float)
        Per tolerance entry (:attr:`workbench.model.tolerances.Tolerance.id`) the drawn deviation
        (SI units; a fraction for a relative entry).
    """

    nominal_fingerprint: str
    fingerprint: str
    nominal_description: str = ""
    index: int | None = None
    tolerances: str = ""
    deviations: tuple = ()

    def __post_init__(self):
        for key in ("nominal_fingerprint", "fingerprint"):
            if not _is_fingerprint(getattr(self, key)):
                raise ParameterError(f"{key} = {getattr(self, key)!r} is not a plant fingerprint "
                                     "(64 lower-case hexadecimal digits)")
        if self.index is not None and (isinstance(self.index, bool) or not isinstance(self.index, int)
                                       or self.index < 0):
            raise ParameterError(f"variant index = {self.index!r} must be an integer >= 0 or None")
        object.__setattr__(self, "deviations", tuple((str(k), float(v)) for k, v in self.deviations))


@dataclass(frozen=True)
class Plant:
    """A PV module, a converter and a load: what every analysis takes.

    Parameters
    ----------
    pv : workbench.model.pv.PVModule
        The PV module.
    converter : ConverterParams
        The converter.
    load : LoadParams
        The load and the design envelope.
    name : str
        Name of the plant file.
    devices : {"ideal", "capacitive", "full"}
        Device level of the switched simulation (:mod:`workbench.model.devices`); ``ideal`` is the
        model the controllers are designed on.
    device_table : dict, optional
        The converter file's ``[devices]`` table (SI values), needed by the ``full`` level.
    variant_of : VariantOf, optional
        Set on a variant drawn from a tolerance set (:mod:`workbench.model.tolerances`): the
        nominal plant it varies.  Not a parameter: it takes no part in comparisons, hashes or the
        fingerprint.
    """

    pv: object
    converter: ConverterParams
    load: LoadParams
    name: str = "custom"
    devices: str = "ideal"
    device_table: dict | None = dataclasses.field(default=None, compare=False, hash=False, repr=False)
    variant_of: VariantOf | None = dataclasses.field(default=None, compare=False, hash=False, repr=False)

    def __post_init__(self):
        from .devices import check_level

        check_level(self.devices)
        if self.variant_of is not None and not isinstance(self.variant_of, VariantOf):
            raise ParameterError(f"variant_of must be a VariantOf or None, got {type(self.variant_of).__name__}")
        if self.device_table is not None:  # frozen: a read-only copy that hashes like the file
            object.__setattr__(self, "device_table", _Frozen(self.device_table))

    def device_model(self):
        """Device data of this plant's level (:class:`~workbench.model.devices.DeviceParams`, None if ideal)."""
        from .devices import device_params

        return device_params(self.converter, self.devices, self.device_table)

    def with_devices(self, level: str) -> Plant:
        """The same plant at another device level (``ideal``, ``capacitive``, ``full``)."""
        return dataclasses.replace(self, devices=level)

    def with_load(self, R_load: float) -> Plant:
        """The same plant with another load resistance [ohm]."""
        return dataclasses.replace(self, load=dataclasses.replace(self.load, R_load=R_load))

    def with_converter(self, **changes) -> Plant:
        """The same plant with converter parameters replaced."""
        return dataclasses.replace(self, converter=dataclasses.replace(self.converter, **changes))


_CONV_SCHEMA = {
    "components": {k: ConverterParams._UNITS[k] for k in ("L1", "L2", "L3", "Cin", "C1", "Co", "f_sw")},
    "parasitics": {k: ConverterParams._UNITS[k] for k in ConverterParams._NONNEG},
    "limits": {k: ConverterParams._UNITS[k] for k in ("d_min", "d_max", "v_out_max")},
}
_LOAD_SCHEMA = {
    "load": {"R_load": "ohm"},
    "envelope": {"irradiance_min": "W/m2", "irradiance_max": "W/m2", "v_ref_min": "V",
                 "v_ref_max": "V", "load_factor_min": "1", "load_factor_max": "1",
                 "temperature": "degC", "temperature_min": "degC", "temperature_max": "degC"},
}
#: Keys of a table that may be left out, with their SI defaults.
_LOAD_OPTIONAL = {"envelope": {"temperature_min": -10.0, "temperature_max": 70.0}}


class _Frozen(dict):
    """A read-only dict that hashes by its items (the ``[devices]`` table inside a frozen plant)."""

    def __hash__(self):
        return hash(tuple(sorted(self.items())))

    def __reduce__(self):  # pickled for worker processes: rebuilt from a plain dict
        return (_Frozen, (dict(self),))

    def _ro(self, *a, **k):
        raise TypeError("the device table of a plant is read-only")

    __setitem__ = __delitem__ = update = pop = clear = setdefault = _ro


def _read_tables(path: Path, schema: dict, optional_tables: tuple = (), optional_keys: dict | None = None,
                 extra_tables: tuple = ()) -> dict:
    data = read_toml(path)
    allowed = set(schema) | {"meta"} | set(extra_tables)
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ModelFileError(f"{path}: unknown table(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
    values = {}
    for table, sch in schema.items():
        if table not in data:
            if table in optional_tables:
                continue
            raise ModelFileError(f"{path}: missing table [{table}]")
        q = read_quantities(data[table], sch, f"{path} [{table}]", (optional_keys or {}).get(table))
        values.update({k: v.value for k, v in q.items()})
    return values


def _construct(cls, path: Path, **kw):
    try:
        return cls(**kw)
    except ParameterError as err:
        raise ModelFileError(f"{path}: {err}") from err


def load_converter(name: str = "hgbc_paper") -> ConverterParams:
    """Load a converter model file from ``models/converters`` (or a path)."""
    path = find_model_file("converters", name)
    values = _read_tables(path, _CONV_SCHEMA, extra_tables=("devices",))
    return _construct(ConverterParams, path, name=path.stem, **values)


def load_load(name: str = "paper_default") -> LoadParams:
    """Load a load/envelope file from ``models/loads`` (or a path)."""
    path = find_model_file("loads", name)
    values = _read_tables(path, _LOAD_SCHEMA, optional_tables=("envelope",), optional_keys=_LOAD_OPTIONAL)
    for key in ("temperature", "temperature_min", "temperature_max"):
        if key in values:
            values[f"{key}_C"] = values.pop(key)
    return _construct(LoadParams, path, name=path.stem, **values)


def load_plant(name: str = "default", *, pv_module: str | None = None,
               converter: str | None = None, load: str | None = None) -> Plant:
    """Load a plant description from ``models/plants`` and the files it names.

    Parameters
    ----------
    name : str
        Plant file name (``default``) or path.
    pv_module, converter, load : str, optional
        Override the module, converter or load named in the plant file.

    Notes
    -----
    The plant file's ``[plant]`` table names its module, converter and load files: bundled models
    by name, files of one's own by path, a relative path from the plant file's folder (else from
    the working folder).  A plant file written for a variant
    (:func:`workbench.model.writer.write_plant`) records in ``[meta]`` its nominal plant
    (``nominal_fingerprint``, ``nominal_description``), its own fingerprint as drawn
    (``variant_fingerprint``), ``variant_index``, ``tolerances`` and the drawn ``deviations``; the
    plant then carries them as :attr:`Plant.variant_of`.
    """
    check_args("load_plant", name=(name, NAME_OR_PATH), pv_module=(pv_module, (NAME_OR_PATH, None)),
               converter=(converter, (NAME_OR_PATH, None)), load=(load, (NAME_OR_PATH, None)))
    from .devices import DEVICE_LEVELS, read_device_table
    from .pv import load_pv_module

    path = find_model_file("plants", name)
    data = read_toml(path)
    allowed = {"pv_module", "converter", "load", "devices"}
    table = data.get("plant")
    if not isinstance(table, dict) or set(data) - {"plant", "meta"}:
        raise ModelFileError(f"{path}: expected a single [plant] table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ModelFileError(f"{path} [plant]: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
    missing = sorted(allowed - set(table) - {"devices"})
    if missing:
        raise ModelFileError(f"{path} [plant]: missing key(s) {', '.join(missing)}")
    level = table.get("devices", "ideal")
    if level not in DEVICE_LEVELS:
        raise ModelFileError(f"{path} [plant]: devices = {level!r} is unknown; allowed: {', '.join(DEVICE_LEVELS)}")
    conv_name = converter or _beside(path, table["converter"])
    conv = load_converter(conv_name)
    return Plant(
        pv=load_pv_module(pv_module or _beside(path, table["pv_module"])),
        converter=conv,
        load=load_load(load or _beside(path, table["load"])),
        name=path.stem,
        devices=level,
        device_table=read_device_table(find_model_file("converters", conv_name)),
        variant_of=_read_variant_of(path, data.get("meta")),
    )


def _beside(plant_file: Path, name):
    """A file the plant file names: a relative path is taken from the plant file's folder when the
    file is there (a written variant names its own files so), else as given (from the working
    folder); a bare name is a bundled model's."""
    if isinstance(name, str) and (Path(name).suffix or Path(name).name != name) and not Path(name).is_absolute():
        here = plant_file.parent / name
        if here.is_file():
            return str(here)
    return name


def _read_variant_of(path: Path, meta) -> VariantOf | None:
    """The :class:`VariantOf` a plant file's ``[meta]`` records (None when it records none)."""
    if not isinstance(meta, dict) or not {"nominal_fingerprint", "variant_fingerprint"} & set(meta):
        return None
    missing = [k for k in ("nominal_fingerprint", "variant_fingerprint") if k not in meta]
    if missing:
        raise ModelFileError(f"{path} [meta]: a variant records nominal_fingerprint and variant_fingerprint; "
                             f"{missing[0]} is missing")
    dev = meta.get("deviations", {})
    if not isinstance(dev, dict) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in dev.values()):
        raise ModelFileError(f"{path} [meta] deviations: must be a table of numbers (tolerance entry = SI deviation)")
    try:
        return VariantOf(meta["nominal_fingerprint"], meta["variant_fingerprint"],
                         str(meta.get("nominal_description", "")), meta.get("variant_index"),
                         str(meta.get("tolerances", "")), tuple(dev.items()))
    except ParameterError as err:
        raise ModelFileError(f"{path} [meta]: {err}") from err
