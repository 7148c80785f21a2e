"""Device levels of the converter: switch-node capacitance, body diodes, switching energies.

Three levels (:data:`DEVICE_LEVELS`):

* ``ideal`` -- today's model (:mod:`workbench.model.topology`): resistive switches, PWL diodes, no
  capacitance at the switch nodes.  The controllers are designed on it; it stays the default.
* ``capacitive`` -- the same elements plus the plant's own ``c_oss`` across each MOSFET and an
  optional junction capacitance across each diode, as states (:mod:`workbench.model.device_topology`).
  The circuit the converter file describes with its ``[parasitics]`` alone.
* ``full`` -- the ``[devices]`` table of the converter file: charge-equivalent output and junction
  capacitances of the real parts, the MOSFET body diodes (forward drop and resistance), the
  switching energies (MOSFET turn-on/turn-off energy, diode reverse-recovery charge) and the
  energy of the nonlinear output capacitance at the voltage each MOSFET turns on from, taken per
  edge by the switched model (:mod:`workbench.sim.device_switched`); optionally its own line for
  the diodes (the device model's forward voltage over a wider current range than the converter's)
  and their reverse current while blocked.

:class:`DeviceParams` holds the numbers of one level (SI units, frozen, validated); :func:`device_params`
builds it from a converter and the optional ``[devices]`` table (:func:`read_device_table`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..core.errors import ModelFileError, ParameterError
from ..core.validation import check_positive, check_range
from .files import read_quantities, read_toml

__all__ = ["DEVICE_LEVELS", "DeviceParams", "DEVICE_TABLE_UNITS", "DEVICE_TABLE_OPTIONAL", "check_level",
           "device_params", "read_device_table"]

DEVICE_LEVELS = ("ideal", "capacitive", "full")

#: Keys of a converter file's optional ``[devices]`` table and their SI units.
DEVICE_TABLE_UNITS = {
    "c_oss_S1": "F", "c_oss_S2": "F", "c_oss_S3": "F", "c_j_D1": "F", "c_j_Do": "F",
    "body_v_f": "V", "body_r_d": "ohm",
    "e_on": "J", "e_off": "J", "v_sw_ref": "V", "i_sw_ref": "A", "q_rr": "C", "i_rr_ref": "A",
    "t_d_on": "s", "t_d_off": "s", "bypass_v_f": "V", "bypass_r_d": "ohm",
    "e_oss": "J", "e_oss_exp": "1", "rect_v_f": "V", "rect_r_d": "ohm", "rect_i_r": "A",
}
#: Keys of the ``[devices]`` table that may be left out: no output-capacitance energy correction, the
#: converter's own diode line, no diode reverse current.
DEVICE_TABLE_OPTIONAL = ("e_oss", "e_oss_exp", "rect_v_f", "rect_r_d", "rect_i_r")


def check_level(level) -> str:
    """The device level ``level`` if known, else a :class:`ParameterError` naming the allowed ones."""
    if level not in DEVICE_LEVELS:
        raise ParameterError(f"devices = {level!r} is unknown; allowed: {', '.join(DEVICE_LEVELS)}")
    return level


@dataclass(frozen=True)
class DeviceParams:
    """Device data of one level beyond the ideal model (SI units).

    Parameters
    ----------
    level : {"capacitive", "full"}
        The level these numbers belong to.
    c_oss_S1, c_oss_S2, c_oss_S3 : float
        Capacitance across each MOSFET [F] (> 0: the switch nodes are states).
    c_j_D1, c_j_Do : float
        Junction capacitance across each diode [F] (>= 0).
    body_v_f, body_r_d : float
        Body diode of each MOSFET: threshold [V] and slope resistance [ohm]; ``body_r_d = 0``
        means no body diodes.
    e_on, e_off : float
        MOSFET turn-on and turn-off energy [J] at ``v_sw_ref`` and ``i_sw_ref``; an edge at voltage
        ``V`` and current ``I`` costs ``e (V / v_sw_ref) (I / i_sw_ref)``.
    v_sw_ref, i_sw_ref : float
        Reference voltage [V] and current [A] of the switching energies.
    q_rr : float
        Diode reverse-recovery charge [C] at the forward current ``i_rr_ref`` [A]; a diode forced
        off from a forward current ``I`` against a reverse voltage ``V`` costs ``q_rr (I / i_rr_ref) V``.
    t_d_on, t_d_off : float
        Gate-drive delays [s]: the channel turns on ``t_d_on`` after the gate command and off
        ``t_d_off`` after it (beyond what the capacitances already delay), each < 1 us.
    bypass_v_f, bypass_r_d : float
        The PV module's bypass diodes as seen at the converter input (all in series when the whole
        module is reverse biased): threshold [V] and slope resistance [ohm]; modelled with the body
        diodes (``body_r_d > 0``) when ``bypass_r_d > 0``.  They keep a collapsed run's ``v_pv``
        above about ``-bypass_v_f``, as the module's junction box does.
    e_oss, e_oss_exp : float
        Energy [J] of a MOSFET's nonlinear output capacitance charged to ``v_sw_ref`` and the
        exponent of its power law ``E_oss(V) = e_oss (V / v_sw_ref)^e_oss_exp`` (1.5 for a junction
        capacitance ~ V^-1/2; in (1, 2]).  The linear ``c_oss_S*`` of the states dump ``c V^2 / 2`` into the
        channel at each turn-on; with ``e_oss > 0`` the switched model corrects that to
        ``E_oss(V)`` at the voltage the switch turns on from (its blocking voltage in continuous
        conduction, wherever the ring left it in discontinuous conduction), and at each turn-off it
        gives the inductor the flux of the nonlinear capacitance's slower rise
        (:func:`workbench.sim.device_kernel.edge_flux`).  0: neither correction.
    rect_v_f, rect_r_d : float or None
        The level's own line ``v_f + r_d i`` for the rectifier diodes D1 and Do [V, ohm]; None takes
        the converter's ``diode_v_f``/``diode_r_d``.
    rect_i_r : float
        Reverse current [A] of D1 and Do while they block with the switches on (independent of the
        voltage, as a SPICE diode's ``-IS`` beyond a few thermal voltages); it dissipates
        ``i_r V_R``, taken from the capacitors that hold ``V_R`` (:mod:`workbench.model.device_topology`).
    """

    level: str
    c_oss_S1: float
    c_oss_S2: float
    c_oss_S3: float
    c_j_D1: float = 0.0
    c_j_Do: float = 0.0
    body_v_f: float = 0.0
    body_r_d: float = 0.0
    e_on: float = 0.0
    e_off: float = 0.0
    v_sw_ref: float = 1.0
    i_sw_ref: float = 1.0
    q_rr: float = 0.0
    i_rr_ref: float = 1.0
    t_d_on: float = 0.0
    t_d_off: float = 0.0
    bypass_v_f: float = 0.0
    bypass_r_d: float = 0.0
    e_oss: float = 0.0
    e_oss_exp: float = 1.5
    rect_v_f: float | None = None
    rect_r_d: float | None = None
    rect_i_r: float = 0.0

    def __post_init__(self):
        if self.level not in DEVICE_LEVELS[1:]:
            raise ParameterError(f"DeviceParams level = {self.level!r} is unknown; allowed: capacitive, full")
        for f in ("c_oss_S1", "c_oss_S2", "c_oss_S3"):
            object.__setattr__(self, f, check_positive(f, getattr(self, f), "F"))
        for f in ("t_d_on", "t_d_off"):
            object.__setattr__(self, f, check_range(f, getattr(self, f), 0.0, 1e-6, "s"))
        for f in ("c_j_D1", "c_j_Do", "body_v_f", "body_r_d", "e_on", "e_off", "q_rr", "bypass_v_f", "bypass_r_d"):
            object.__setattr__(self, f, check_range(f, getattr(self, f), 0.0, None, DEVICE_TABLE_UNITS[f]))
        for f in ("v_sw_ref", "i_sw_ref", "i_rr_ref"):
            object.__setattr__(self, f, check_positive(f, getattr(self, f), DEVICE_TABLE_UNITS[f]))
        object.__setattr__(self, "e_oss", check_range("e_oss", self.e_oss, 0.0, None, "J"))
        object.__setattr__(self, "e_oss_exp", check_range("e_oss_exp", self.e_oss_exp, 1.0, 2.0, "1",
                                                                 low_inclusive=False))
        object.__setattr__(self, "rect_i_r", check_range("rect_i_r", self.rect_i_r, 0.0, 0.1, "A"))
        if (self.rect_v_f is None) != (self.rect_r_d is None):
            raise ParameterError("rect_v_f and rect_r_d come together (the level's diode line) or not at all")
        if self.rect_v_f is not None:
            object.__setattr__(self, "rect_v_f", check_range("rect_v_f", self.rect_v_f, 0.0, None, "V"))
            object.__setattr__(self, "rect_r_d", check_positive("rect_r_d", self.rect_r_d, "ohm"))

    @property
    def body_diodes(self) -> bool:
        """Whether the MOSFET body diodes are modelled."""
        return self.body_r_d > 0.0

    @property
    def switching_energies(self) -> bool:
        """Whether any switching energy is taken per edge."""
        return self.e_on > 0.0 or self.e_off > 0.0 or self.q_rr > 0.0 or self.e_oss > 0.0

    def diode(self, converter) -> tuple[float, float]:
        """``(v_f, r_d)`` of D1 and Do at this level: its own line, else the converter's."""
        if self.rect_v_f is None:
            return converter.diode_v_f, converter.diode_r_d
        return self.rect_v_f, self.rect_r_d

    def e_oss_at(self, v: float) -> float:
        """``E_oss(v)`` [J] of one MOSFET's output capacitance (0 for ``v <= 0`` or without ``e_oss``)."""
        if self.e_oss <= 0.0 or v <= 0.0:
            return 0.0
        return self.e_oss * (v / self.v_sw_ref) ** self.e_oss_exp


def read_device_table(path: Path) -> dict | None:
    """The ``[devices]`` table of a converter file as SI values (None if the file has none).

    Every key of :data:`DEVICE_TABLE_UNITS` but those of :data:`DEVICE_TABLE_OPTIONAL` is required
    once the table is there, each with its unit and source like the other tables.
    """
    data = read_toml(Path(path))
    if "devices" not in data:
        return None
    table = data["devices"]
    q = read_quantities(table, DEVICE_TABLE_UNITS, f"{path} [devices]",
                        {k: 0.0 for k in DEVICE_TABLE_OPTIONAL})
    values = {k: v.value for k, v in q.items() if k in table or k not in DEVICE_TABLE_OPTIONAL}
    try:
        DeviceParams("full", **values)
    except ParameterError as err:
        raise ModelFileError(f"{path} [devices]: {err}") from err
    return values


def device_params(converter, level: str, table: dict | None = None) -> DeviceParams | None:
    """Device data of ``level`` for ``converter`` (None for ``ideal``).

    ``capacitive`` puts the converter's ``c_oss`` across each MOSFET (no junction capacitance, no
    body diodes, no switching energies: the ``[parasitics]`` circuit); ``full`` takes the converter
    file's ``[devices]`` table.

    Raises
    ------
    ParameterError
        Unknown level, ``full`` without a ``[devices]`` table, or a converter the level cannot
        express (``c_oss`` or the diode slope resistance zero: the switch nodes would have no
        dynamics of their own).
    """
    check_level(level)
    if level == "ideal":
        return None
    if converter.diode_r_d <= 0.0:
        raise ParameterError(f"devices = {level!r} needs diode_r_d > 0 (the conducting diode is a resistance "
                             f"across its capacitance); converter '{converter.name}' has 0")
    if converter.r_ds_on <= 0.0:
        raise ParameterError(f"devices = {level!r} needs r_ds_on > 0; converter '{converter.name}' has 0")
    if level == "capacitive":
        if converter.c_oss <= 0.0:
            raise ParameterError(f"devices = 'capacitive' needs c_oss > 0; converter '{converter.name}' has 0")
        c = converter.c_oss
        return DeviceParams("capacitive", c, c, c)
    if table is None:
        raise ParameterError(f"devices = 'full' needs a [devices] table in the converter file; "
                             f"converter '{converter.name}' has none")
    try:
        return DeviceParams("full", **table)
    except TypeError as err:
        raise ModelFileError(f"converter '{converter.name}' [devices]: {err}") from err
