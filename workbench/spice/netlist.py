"""The converter as a SPICE netlist: the same circuit as :mod:`workbench.model.topology`, for ngspice.

:func:`netlist` writes an open-loop transient netlist of the PV module, the high-gain boost
converter and its load (``docs/design.md``, "The converter"), with the node names of the topology::

    PV -> node p;  Cin p-g
    boost stage:   L1 p-s;   S1 s-g;   D1 s(anode)-c;   C1 c-g
    ASL stage:     L2 c-a;   S2 a-g;   S3 c(drain)-r(source);   L3 r-g
    output:        Do a(anode)-o;   Co o-r;   R o-r      (ground g is SPICE node 0)

Internal nodes carry the parasitics where the workbench puts them: ``xcin``, ``xc1``, ``xco`` lie
between each capacitor and its ESR (so ``v(xcin)``, ``v(xc1)``, ``v(xco,r)`` are the capacitor
states); ``xl1``, ``xl2``, ``xl3`` lie between each inductor and its DC resistance (inductor
currents ``i(L1)`` p->s, ``i(L2)`` c->a, ``i(L3)`` r->g, the directions of the states).

Two device levels:

* ``devices="ideal"`` reproduces the workbench's element models: switches are voltage-controlled
  switches with ``RON = r_ds_on`` and ``c_oss`` across them (ngspice needs the capacitance to
  commutate L2/L3, see ``docs/design.md``); diodes are the piecewise-linear diode ``v_f + r_d i`` built from
  a very sharp junction (``N = 0.01``, 0.26 mV per e-fold of current) in series with a voltage
  source and ``r_d``; :data:`SHARP_DIODE_N` and :func:`pwl_diode_offset` document the construction
  and its I-V error (about +-0.7 mV over 0.05-10 A, see ``tests/test_netlist.py``).
* ``devices="capacitive"`` is the circuit of the switched model's ``capacitive`` level
  (:mod:`workbench.model.devices`): the same elements with each switch's capacitance and, where the
  level has them, the diodes' junction capacitances.  With the plant file's ``c_oss`` and no
  junction capacitance it is the ``ideal`` netlist itself.
* ``devices="full"`` (formerly ``"spice"``, still accepted) uses device models: the public MUR840
  diode model and an IRFP264 VDMOS model built from datasheet values (:data:`IRFP264_MODEL`), each
  MOSFET driven through a gate resistor by an isolated driver referenced to its source (S3 is a
  high-side switch); the switched model's ``full`` level takes its numbers from these models.

A netlist started at ``x0="pss"`` starts from the periodic steady state of the switched model at
the netlist's own device level (:func:`level_periodic_state`: the ``full`` netlist from the ``full``
level's, as ``workbench simulate --start pss --devices full`` starts).

The PV module is its single-diode model at the requested condition (:meth:`PVModule.at`): a
photocurrent source in parallel with a diode (``IS = i_o``, ``N = n_ns_vth / V_t(T)`` for the
whole string) and ``r_sh``, then ``r_s`` to the terminal; ``.options TNOM = TEMP =`` the cell
temperature so that SPICE applies no temperature scaling of its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import ParameterError
from ..core.validation import check_array_finite, check_duty, check_positive, check_range
from ..model.plant import Plant
from ..model.topology import N_STATES, STATE_NAMES

__all__ = [
    "netlist",
    "level_periodic_state",
    "pv_subcircuit",
    "pwl_diode_subcircuit",
    "pwl_diode_offset",
    "pv_dc_netlist",
    "diode_dc_netlist",
    "spice_vt",
    "SPICE_BOLTZMANN",
    "SPICE_CHARGE",
    "DEVICE_LEVELS",
    "GATE_KINDS",
    "STANDARD_VECTORS",
    "SAVE_DEFAULT",
    "SHARP_DIODE_N",
    "GATE_HIGH_V",
    "GATE_EDGE_S",
    "R_FLOAT",
    "R_OFF",
    "MUR840_MODEL",
    "IRFP264_MODEL",
    "IRFP264_NOTES",
]

DEVICE_LEVELS = ("ideal", "capacitive", "full", "spice")  #: "spice" is the former name of "full"
GATE_KINDS = ("pulse", "external")  #: gate sources :func:`netlist` writes

#: Standard result vectors: name -> ngspice expression.  ``v_Cin``, ``v_C1``, ``v_Co`` are the
#: capacitor voltages behind the ESR (the states of :data:`workbench.model.topology.STATE_NAMES`);
#: ``v_c`` is the terminal voltage of C1 (node c, including the ESR drop).
STANDARD_VECTORS = {
    "v_out": "v(o,r)",
    "v_pv": "v(p)",
    "i_L1": "i(L1)",
    "i_L2": "i(L2)",
    "i_L3": "i(L3)",
    "v_c": "v(c)",
    "v_Cin": "v(xcin)",
    "v_C1": "v(xc1)",
    "v_Co": "v(xco,r)",
}

#: What the netlist's ``.save`` keeps by default: every vector of :data:`STANDARD_VECTORS`.
SAVE_DEFAULT = ("v(p)", "v(s)", "v(c)", "v(a)", "v(r)", "v(o)", "v(xcin)", "v(xc1)", "v(xco)",
                "i(L1)", "i(L2)", "i(L3)")

SHARP_DIODE_N = 0.01  #: emission coefficient of the sharp junction of the PWL diode [-]
SHARP_DIODE_IS = 1e-12  #: saturation current of that junction [A]
GATE_HIGH_V = 10.0  #: gate drive high level [V] (IRFP264 R_DS(on) is specified at 10 V)
GATE_EDGE_S = 10e-9  #: gate rise and fall time [s]
R_FLOAT = 10e6  #: resistance from otherwise floating nodes to ground [ohm] (DC path, docs/design.md)
R_OFF = 1e8  #: off-resistance of the ideal switches [ohm]
R_MIN = 1e-6  #: resistances given as 0 are written as this [ohm] (SPICE needs R > 0)
R_GATE = 4.7  #: external gate resistor of the 'spice' device level [ohm]
_PWL_I_RANGE = (0.05, 10.0)  # [A] current range the PWL diode construction is centred on

#: MUR840 ultrafast rectifier, public SPICE model (docs/design.md, "Device data").
MUR840_MODEL = ".model MUR840 D(IS=664u RS=22m N=4.52 BV=400 IBV=10u CJO=330p VJ=0.75 M=0.333 TT=79.2n)"

#: How :data:`IRFP264_MODEL` was built (also written into the netlist).  No public model of this part
#: was found, so the VDMOS parameters are fitted to typical datasheet values (Vishay/IR IRFP264:
#: 250 V, 38 A, R_DS(on) 0.075 ohm max at V_GS = 10 V).  Measured on the model in ngspice 39:
#: R_DS(on) 62.1 mohm at 10 A, Coss 850 pF and Crss 180 pF at 25 V, Coss 476 pF at 80 V and
#: 315 pF at 200 V, body diode 1.30 V at 38 A.
IRFP264_NOTES = (
    "IRFP264 as a VDMOS model built from datasheet values (no public model found):",
    "V_GS(th) 2-4 V -> Vto 3.5 V; g_fs 20 S at 23 A -> Kp = g_fs^2/(2 I_D) = 8.7 A/V^2;",
    "R_DS(on) 62 mohm at V_GS 10 V = channel 1/(Kp (10 - Vto)) 17.7 mohm + Rd 39 + Rs 5 mohm;",
    "Ciss 5.2 nF, Coss 860 pF, Crss 170 pF at V_DS 25 V -> Cgs 5 nF, Cgd 2.4 nF..60 pF,",
    "body junction Cjo 3.8 nF (Vj 0.8 V, m 0.5); body diode V_SD 1.3 V at 38 A, TT 100 ns; BV 250 V.",
)
IRFP264_MODEL = (
    ".model IRFP264 VDMOS(nchan Vto=3.5 Kp=8.7 Lambda=0.003 Rd=39m Rs=5m Rg=1 Rds=1e8\n"
    "+ Cgdmax=2.4n Cgdmin=60p a=0.3 Cgs=5n Cjo=3.8n Vj=0.8 m=0.5\n"
    "+ Is=40p N=1.3 Rb=10m TT=100n BV=250 IBV=250u)"
)


#: Boltzmann constant [J/K] and elementary charge [C] of ngspice's simulator core (const.h,
#: CODATA 2014; measured: a diode at 25 degC gives V_t = 25.69257040 mV).  The CODATA 2018 values
#: differ by 4e-7 relative, which moves the module current near V_oc by about 1e-4 of I_sc.
SPICE_BOLTZMANN = 1.38064852e-23
SPICE_CHARGE = 1.6021766208e-19


def spice_vt(temperature_C: float) -> float:
    """Thermal voltage kT/q [V] at ``temperature_C`` [degC] as ngspice computes it (its own constants)."""
    return SPICE_BOLTZMANN / SPICE_CHARGE * (float(temperature_C) + 273.15)


def _r(value: float) -> float:
    return max(float(value), R_MIN)


def _g(x: float) -> str:
    """A number for the netlist: 12 significant digits, no SPICE scale suffix ambiguity."""
    return f"{float(x):.12g}"


def pwl_diode_offset(v_f: float, temperature_C: float) -> float:
    """Voltage [V] of the source in series with the sharp junction of the PWL diode.

    The junction drops ``N V_t ln(1 + i / IS)``; the source makes the construction's voltage equal
    to ``v_f + r_d i`` at the geometric mean of the range 0.05-10 A, so the error is at most
    ``N V_t ln(200) / 2`` (0.68 mV at 25 degC) over that range.
    """
    i_mid = math.sqrt(_PWL_I_RANGE[0] * _PWL_I_RANGE[1])
    v_j = SHARP_DIODE_N * spice_vt(temperature_C) * math.log1p(i_mid / SHARP_DIODE_IS)
    return float(v_f) - v_j


def pwl_diode_subcircuit(v_f: float, r_d: float, temperature_C: float, name: str = "DPWL") -> str:
    """Subcircuit ``name a k`` of the piecewise-linear diode ``v = v_f + r_d i`` (i > 0).

    Parameters
    ----------
    v_f : float
        Threshold voltage [V].
    r_d : float
        Slope resistance [ohm].
    temperature_C : float
        Simulation temperature [degC] (the sharp junction's drop depends on it).
    """
    v_off = pwl_diode_offset(v_f, temperature_C)
    return "\n".join([
        f"* Piecewise-linear diode v = {v_f:g} V + {r_d:g} ohm * i (the workbench's diode model):",
        f"* a sharp junction (N = {SHARP_DIODE_N:g}: {SHARP_DIODE_N * spice_vt(temperature_C) * 1e3:.3f} mV "
        "per e-fold of current), a source for the threshold and the slope resistance.",
        f".subckt {name} a k",
        "DJ a j DSHARP",
        f"VF j m DC {_g(v_off)}",
        f"RD m k {_g(_r(r_d))}",
        f".model DSHARP D(IS={_g(SHARP_DIODE_IS)} N={_g(SHARP_DIODE_N)})",
        f".ends {name}",
    ])


def pv_subcircuit(params, temperature_C: float, name: str = "PVMOD") -> str:
    """Subcircuit ``name pos neg`` of the single-diode PV module at one condition.

    Parameters
    ----------
    params : workbench.model.pv.DiodeParams
        ``(i_l, i_o, r_s, r_sh, n_ns_vth)`` at the condition [A, A, ohm, ohm, V].
    temperature_C : float
        Cell temperature [degC]; the netlist must run at ``TEMP = TNOM =`` this value.
    """
    i_l, i_o, r_s, r_sh, a = (float(v) for v in params)
    n = a / spice_vt(temperature_C)
    lines = [
        f"* PV module, single-diode model: I_L = {i_l:.6g} A, I_o = {i_o:.6g} A, R_s = {r_s:.6g} ohm,",
        f"* R_sh = {r_sh:.6g} ohm, nNsVth = {a:.6g} V (N = nNsVth / V_t({temperature_C:g} degC) for the whole string).",
        f".subckt {name} pos neg",
        f"IL neg j DC {_g(i_l)}",
        "DJ j neg DPV",
    ]
    if math.isfinite(r_sh):
        lines.append(f"RSH j neg {_g(r_sh)}")
    lines += [
        f"RS j pos {_g(_r(r_s))}",
        f".model DPV D(IS={_g(i_o)} N={_g(n)})",
        f".ends {name}",
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class _Condition:
    irradiance: float
    temperature_C: float
    R_load: float


def _condition(plant: Plant, irradiance, temperature_C, R_load) -> _Condition:
    g = check_range("irradiance", irradiance, 0.0, 1500.0, "W/m2")
    t = plant.load.temperature_C if temperature_C is None else temperature_C
    t = check_range("temperature_C", t, -40.0, 100.0, "degC")
    r = plant.load.R_load if R_load is None else R_load
    r = check_positive("R_load", r, "ohm")
    return _Condition(g, t, r)


def _gate_source(name: str, plus: str, minus: str, duty: float, t_sw: float) -> str:
    """PULSE source starting high, falling through mid-level at ``duty*t_sw``, rising again at ``t_sw``.

    With edges of ``GATE_EDGE_S`` the mid-level crossings (where the ideal switches toggle) are
    exactly at ``k t_sw`` (on) and ``(k + duty) t_sw`` (off).
    """
    te = GATE_EDGE_S
    if duty == 0.0:
        return f"{name} {plus} {minus} DC 0"
    td = duty * t_sw - te / 2.0
    pw = (1.0 - duty) * t_sw - te
    return (f"{name} {plus} {minus} PULSE({_g(GATE_HIGH_V)} 0 {_g(td)} {_g(te)} {_g(te)} "
            f"{_g(pw)} {_g(t_sw)})")


def level_periodic_state(plant: Plant, devices: str, duty: float, irradiance: float,
                         temperature_C: float | None = None, R_load: float | None = None) -> np.ndarray:
    """The switched model's periodic steady state at device level ``devices``: the netlist's six states.

    Parameters
    ----------
    plant : Plant
    devices : {"ideal", "capacitive", "full", "spice"}
        The netlist's level (``spice`` is ``full``).
    duty : float
        Duty ratio [-].
    irradiance : float
        [W/m2].
    temperature_C, R_load : float, optional
        Cell temperature [degC] and load [ohm]; default the plant's.

    Returns
    -------
    ndarray (6,)
        ``(v_Cin, i_L1, v_C1, i_L2, i_L3, v_Co)`` at the period start [V, A]; the device levels'
        switch-node voltages are left out (the netlist's switch capacitances start uncharged).

    Raises
    ------
    ParameterError
        Unknown level, or one the converter file cannot express.
    SolverFailed
        No periodic steady state found.
    """
    if devices not in DEVICE_LEVELS:
        raise ParameterError(f"devices = {devices!r} is unknown; allowed: {', '.join(DEVICE_LEVELS)}")
    level = "full" if devices == "spice" else devices
    if level == "ideal":
        from ..sim.switched import periodic_steady_state

        return np.asarray(periodic_steady_state(plant.with_devices("ideal"), duty, irradiance, temperature_C, R_load),
                          dtype=float)
    from ..sim.device_switched import device_periodic_steady_state

    x = device_periodic_steady_state(plant.with_devices(level), duty, irradiance, temperature_C, R_load)
    return np.asarray(x[:N_STATES], dtype=float)


def netlist(plant: Plant, *, duty: float, irradiance: float, temperature_C: float | None = None,
            R_load: float | None = None, t_end: float, x0=None, t_step_max: float | None = None,
            devices: str = "ideal", save=SAVE_DEFAULT, gate: str = "pulse", irradiance_pwl=None,
            load_pwl=None, sense: bool = False) -> str:
    """Open-loop transient netlist of the PV-fed converter at a fixed duty.

    Parameters
    ----------
    plant : Plant
        Module, converter and load.
    duty : float
        Duty ratio [-] in [0, 1); the three switches share one gate.  0 keeps them off; otherwise
        ``duty * T_sw`` and ``(1 - duty) * T_sw`` must exceed the 10 ns gate edges.
    irradiance : float
        Irradiance [W/m2], 0-1500.
    temperature_C : float, optional
        Cell temperature [degC]; default the plant's.  SPICE runs at ``TEMP = TNOM =`` this value.
    R_load : float, optional
        Load resistance [ohm]; default the plant's.
    t_end : float
        Simulated time [s].
    x0 : array_like (6,) or "pss", optional
        Initial states ``(v_Cin, i_L1, v_C1, i_L2, i_L3, v_Co)`` [V, A, V, A, A, V] (capacitor
        voltages behind their ESR, inductor currents); default all zero; ``"pss"``: the periodic
        steady state of ``duty`` at this netlist's device level (:func:`level_periodic_state`).
    t_step_max : float, optional
        Largest time step [s]; default ``T_sw / 200``.
    devices : {"ideal", "capacitive", "full", "spice"}
        Element models: the workbench's (PWL diodes, resistive switches; ``capacitive`` adds the
        level's junction capacitances) or device models (``full`` = ``spice``: MUR840, IRFP264
        VDMOS with gate drive).
    save : sequence of str
        Vectors for the ``.save`` line (node voltages ``v(node)`` and branch currents ``i(L1)``);
        an empty sequence saves everything.
    gate : {"pulse", "external"}
        ``"pulse"``: the fixed-duty PWM source(s) above.  ``"external"``: one source
        ``VGATE gate 0 external`` whose value the caller of ngspice's shared library supplies at
        every time point (:mod:`workbench.study.cosim`); the ``spice`` level drives its three isolated
        gate drivers from node ``gate`` through unity-gain VCVS.  ``duty`` is then only validated.
    irradiance_pwl : (times, values), optional
        Irradiance breakpoints [s, W/m2] (times strictly increasing, linear in between, the last
        value held).  The module's photocurrent and shunt conductance become PWL sources following
        them (both are linear in the irradiance, so the module is exact at every instant);
        ``irradiance`` is then only the condition named in the header.
    load_pwl : (times, values), optional
        Load resistance breakpoints [s, ohm]: the load becomes a behavioural current source
        ``v(o,r) * g(t)`` with the conductance ``g`` a PWL source through the inverse values.
    sense : bool
        ``full`` level only: a 0 V source in series with each MOSFET's drain (``VSM1``-``VSM3``,
        nodes ``m1d``-``m3d``) and each diode's anode (``VSD1``, ``VSDO``), so that ``i(VSM1)`` etc.
        are the device currents a power budget needs (:func:`workbench.spice.fidelity.power_budget`).

    Notes
    -----
    The plant's switch output capacitance (1 nF for the paper's converter) is not in the
    workbench's switched model and delays every commutation by about 100 ns: at the nominal point
    it raises the average v_out by 0.45 % and i_L1 by 1.6 %.  For comparisons with
    :mod:`workbench.sim.switched` use ``plant.with_converter(c_oss=10e-12)``, which converges here as
    well (also 1 pF did, from discharged capacitors and in discontinuous conduction) and agrees
    with the averaged steady state to 0.02 %.

    Returns
    -------
    str
        The netlist, commented, ending with ``.end`` and without a ``.control`` section, so that it
        runs in any SPICE that knows the element types used (the VDMOS and the ``SW`` switch are
        ngspice/LTspice elements).

    Examples
    --------
    >>> from workbench.model.plant import load_plant
    >>> text = netlist(load_plant(), duty=0.53, irradiance=1000.0, t_end=0.02)
    >>> print(text.splitlines()[0])
    * HGBC open loop: plant 'default' (module 'jkm275pp60_paper', converter 'hgbc_paper')
    >>> "RLOAD o r 445" in text.splitlines(), text.rstrip().endswith(".end"), ".control" in text
    (True, True, False)
    """
    if devices not in DEVICE_LEVELS:
        raise ParameterError(f"devices = {devices!r} is unknown; allowed: {', '.join(DEVICE_LEVELS)}")
    if devices == "capacitive":
        from ..model.devices import device_params

        device_params(plant.converter, "capacitive")  # raises if the level cannot be built
    if gate not in GATE_KINDS:
        raise ParameterError(f"gate = {gate!r} is unknown; allowed: {', '.join(GATE_KINDS)}")
    if sense and devices not in ("full", "spice"):
        raise ParameterError(f"sense = True needs devices = 'full' (the device models), got {devices!r}")
    c = plant.converter
    cond = _condition(plant, irradiance, temperature_C, R_load)
    duty = check_duty("duty", duty)
    t_sw = c.t_sw
    if duty > 0.0 and (duty * t_sw < GATE_EDGE_S or (1.0 - duty) * t_sw < GATE_EDGE_S):
        raise ParameterError(
            f"duty = {duty:g} is out of range for {GATE_EDGE_S * 1e9:g} ns gate edges at "
            f"f_sw = {c.f_sw:g} Hz: allowed 0 or [{GATE_EDGE_S / t_sw:.3g}, {1 - GATE_EDGE_S / t_sw:.6g}]")
    t_end = check_positive("t_end", t_end, "s")
    t_max = t_sw / 200.0 if t_step_max is None else check_positive("t_step_max", t_step_max, "s")
    if x0 is None:
        x0 = np.zeros(N_STATES)
    elif isinstance(x0, str):
        if x0 != "pss":
            raise ParameterError(f"x0 = {x0!r} is unknown: give a state vector ({N_STATES},), None or 'pss'")
        x0 = level_periodic_state(plant, devices, duty, cond.irradiance, cond.temperature_C, cond.R_load)
    x0 = check_array_finite("x0", x0).ravel()
    if x0.size != N_STATES:
        raise ParameterError(f"x0 must have {N_STATES} entries {STATE_NAMES}, got {x0.size}")
    if isinstance(save, str):
        save = (save,)
    v_cin, i1, v_c1, i2, i3, v_co = (float(v) for v in x0)
    pvp = plant.pv.at(cond.irradiance, cond.temperature_C)
    T = cond.temperature_C

    out = [
        f"* HGBC {'open loop' if gate == 'pulse' else 'with an external gate'}: plant '{plant.name}' "
        f"(module '{getattr(plant.pv, 'name', '?')}', "
        f"converter '{c.name}')",
        "*",
        "* Written by workbench.spice.netlist; the same circuit and element values as workbench/topology.py.",
        f"* Operating point: duty D = {duty:.6g}, f_sw = {c.f_sw:g} Hz, irradiance {cond.irradiance:g} W/m2,",
        f"* cell temperature {T:g} degC, load R = {cond.R_load:g} ohm; simulated time {t_end:g} s.",
        f"* Device level '{devices}'.  Initial states (behind ESR / inductor currents): v_Cin = {v_cin:.6g} V,",
        f"* i_L1 = {i1:.6g} A, v_C1 = {v_c1:.6g} V, i_L2 = {i2:.6g} A, i_L3 = {i3:.6g} A, v_Co = {v_co:.6g} V.",
        "*",
        "* Nodes: p PV+ | s boost switch node | c C1+ | a ASL switch node | r load- (floating) |",
        "*        o output+ | 0 ground = PV-.  xcin/xc1/xco: capacitor behind its ESR; xl1/xl2/xl3:",
        "*        between inductor and its DC resistance.  Output voltage v(o,r); PV voltage v(p).",
        "",
        ".options TEMP=" + _g(T) + " TNOM=" + _g(T),
        "* converged on this circuit (docs/design.md, ngspice recipe): gear integration, reltol 1e-3, UIC",
        ".options method=gear reltol=1e-3",
        "",
        "* ---- PV module (single-diode model at this irradiance and temperature)",
        pv_subcircuit(pvp, T) if irradiance_pwl is None else _pv_subcircuit_pwl(plant, irradiance_pwl, T),
        "XPV p 0 PVMOD",
        "",
        "* ---- input capacitor Cin p-0 with ESR",
        f"RCIN p xcin {_g(_r(c.esr_Cin))}",
        f"CIN xcin 0 {_g(c.Cin)} IC={_g(v_cin)}",
        "",
        "* ---- boost stage: L1 p-s (with DCR), S1 s-0, D1 s->c, C1 c-0 (with ESR)",
        f"L1 p xl1 {_g(c.L1)} IC={_g(i1)}",
        f"RL1 xl1 s {_g(_r(c.r_L1))}",
        f"RC1 c xc1 {_g(_r(c.esr_C1))}",
        f"C1 xc1 0 {_g(c.C1)} IC={_g(v_c1)}",
        "",
        "* ---- active switched-inductor stage: L2 c-a, S2 a-0, S3 c(drain)-r(source), L3 r-0",
        f"L2 c xl2 {_g(c.L2)} IC={_g(i2)}",
        f"RL2 xl2 a {_g(_r(c.r_L2))}",
        f"L3 r xl3 {_g(c.L3)} IC={_g(i3)}",
        f"RL3 xl3 0 {_g(_r(c.r_L3))}",
        "",
        "* ---- output: Do a->o, Co o-r (with ESR), load R o-r",
        f"RCO o xco {_g(_r(c.esr_Co))}",
        f"CO xco r {_g(c.Co)} IC={_g(v_co)}",
        *(_load_lines(cond.R_load) if load_pwl is None else _load_lines_pwl(load_pwl)),
        "",
        f"* ---- DC paths to ground for nodes that float when the switches are off ({R_FLOAT:g} ohm)",
    ]
    out += [f"RF{n.upper()} {n} 0 {_g(R_FLOAT)}" for n in ("s", "c", "a", "r", "o")]
    out.append("")
    out += _switches_and_diodes(plant, duty, T, devices, gate, sense)
    out += [
        "",
        f"* ---- transient: print step = max step = {t_max:g} s (T_sw / {t_sw / t_max:.4g}), UIC",
        f".tran {_g(t_max)} {_g(t_end)} 0 {_g(t_max)} UIC",
    ]
    if save:
        out.append(".save " + " ".join(save))
    out.append(".end")
    return "\n".join(out) + "\n"


def _pwl_points(name: str, times, values) -> tuple[np.ndarray, np.ndarray]:
    t = check_array_finite(f"{name} times", times).ravel()
    v = check_array_finite(f"{name} values", values).ravel()
    if t.size == 0 or t.size != v.size:
        raise ParameterError(f"{name} needs as many times as values (at least one), got {t.size} and {v.size}")
    if t[0] < 0.0 or np.any(np.diff(t) <= 0.0):
        raise ParameterError(f"{name} times must be >= 0 and strictly increasing")
    return t, v


def _pwl_source(name: str, plus: str, minus: str, times, values) -> str:
    pairs = [f"{_g(a)} {_g(b)}" for a, b in zip(times, values)]
    rows = [" ".join(pairs[k:k + 6]) for k in range(0, len(pairs), 6)]
    return f"{name} {plus} {minus} PWL(" + "\n+ ".join(rows) + ")"


def _pv_subcircuit_pwl(plant: Plant, irradiance_pwl, temperature_C: float, name: str = "PVMOD") -> str:
    """PV subcircuit whose photocurrent and shunt conductance follow irradiance breakpoints."""
    times, g = _pwl_points("irradiance_pwl", *irradiance_pwl)
    if np.any(g < 0.0) or np.any(g > 1500.0):
        raise ParameterError("irradiance_pwl values must lie in [0, 1500] W/m2")
    p = plant.pv.at(g, temperature_C)
    i_l = np.broadcast_to(np.asarray(p.i_l, dtype=float), g.shape)
    r_sh = np.broadcast_to(np.asarray(p.r_sh, dtype=float), g.shape)
    with np.errstate(divide="ignore"):
        g_sh = np.where(np.isfinite(r_sh), 1.0 / r_sh, 0.0)
    for label, x in (("i_o", p.i_o), ("r_s", p.r_s), ("n_ns_vth", p.n_ns_vth)):
        x = np.ravel(np.asarray(x, dtype=float))
        if np.ptp(x) > 1e-12 * np.max(np.abs(x)):
            raise ParameterError(f"the PV model's {label} depends on the irradiance: irradiance_pwl only "
                                 "handles modules whose photocurrent and shunt conductance alone do")
    i_o, r_s, a = (float(np.ravel(x)[0]) for x in (p.i_o, p.r_s, p.n_ns_vth))
    n = a / spice_vt(temperature_C)
    return "\n".join([
        f"* PV module, single-diode model following {g.size} irradiance breakpoints "
        f"({g.min():g}-{g.max():g} W/m2): I_o = {i_o:.6g} A, R_s = {r_s:.6g} ohm,",
        f"* nNsVth = {a:.6g} V; photocurrent IL and shunt conductance (node gsh, 1 V = 1 S) are PWL.",
        f".subckt {name} pos neg",
        _pwl_source("IL", "neg", "j", times, i_l),
        "DJ j neg DPV",
        _pwl_source("VGSH", "gsh", "0", times, g_sh),
        "BSH j neg I = v(j,neg) * v(gsh)",
        f"RS j pos {_g(_r(r_s))}",
        f".model DPV D(IS={_g(i_o)} N={_g(n)})",
        f".ends {name}",
    ])


def _load_lines(R: float) -> list[str]:
    return [f"RLOAD o r {_g(R)}"]


def _load_lines_pwl(load_pwl) -> list[str]:
    times, r = _pwl_points("load_pwl", *load_pwl)
    if np.any(r <= 0.0):
        raise ParameterError("load_pwl values must be > 0 ohm")
    return [f"* load: conductance following {r.size} breakpoints ({r.min():g}-{r.max():g} ohm), node gload (1 V = 1 S)",
            _pwl_source("VGLOAD", "gload", "0", times, 1.0 / r),
            "BLOAD o r I = v(o,r) * v(gload)"]


def _switches_and_diodes(plant: Plant, duty: float, T: float, devices: str, gate: str = "pulse",
                         sense: bool = False) -> list[str]:
    c = plant.converter
    t_sw = c.t_sw
    if gate == "external":
        out = [f"* ---- gate: external source (value set by the caller at every time point), "
               f"0-{GATE_HIGH_V:g} V, period {t_sw:g} s"]
    else:
        out = [f"* ---- gate: {GATE_HIGH_V:g} V PWM, D = {duty:.6g}, period {t_sw:g} s, edges "
               f"{GATE_EDGE_S * 1e9:g} ns; switches on in [k T, (k + D) T) (mid-edge crossings)"]
    if devices in ("ideal", "capacitive"):
        out += [
            "VGATE gate 0 external" if gate == "external" else _gate_source("VGATE", "gate", "0", duty, t_sw),
            f"* switches: ideal, RON = r_ds_on = {c.r_ds_on:g} ohm, ROFF = {R_OFF:g} ohm, "
            f"c_oss = {c.c_oss:g} F across each",
            f".model SWIDEAL SW(VT={_g(GATE_HIGH_V / 2)} VH=0 RON={_g(_r(c.r_ds_on))} ROFF={_g(R_OFF)})",
            "S1 s 0 gate 0 SWIDEAL",
            "S2 a 0 gate 0 SWIDEAL",
            "S3 c r gate 0 SWIDEAL",
        ]
        if c.c_oss > 0.0:
            out += [f"COSS1 s 0 {_g(c.c_oss)} IC=0", f"COSS2 a 0 {_g(c.c_oss)} IC=0",
                    f"COSS3 c r {_g(c.c_oss)} IC=0"]
        out += [
            "",
            "* diodes: piecewise linear (workbench model)",
            pwl_diode_subcircuit(c.diode_v_f, c.diode_r_d, T),
            "XD1 s c DPWL",
            "XDO a o DPWL",
        ]
        if devices == "capacitive":
            from ..model.devices import device_params

            dev = device_params(c, "capacitive")
            out += [f"CJD1 s c {_g(dev.c_j_D1)} IC=0"] if dev.c_j_D1 > 0.0 else []
            out += [f"CJDO a o {_g(dev.c_j_Do)} IC=0"] if dev.c_j_Do > 0.0 else []
    else:
        out += [
            f"* isolated gate drivers (one per switch, referenced to its source) through {R_GATE:g} ohm",
            *(["VGATE gate 0 external", "EG1 g1d 0 gate 0 1", "EG2 g2d 0 gate 0 1", "EG3 g3d r gate 0 1"]
              if gate == "external" else
              [_gate_source("VG1", "g1d", "0", duty, t_sw), _gate_source("VG2", "g2d", "0", duty, t_sw),
               _gate_source("VG3", "g3d", "r", duty, t_sw)]),
            f"RG1 g1d g1 {_g(R_GATE)}",
            f"RG2 g2d g2 {_g(R_GATE)}",
            f"RG3 g3d g3 {_g(R_GATE)}",
            "* MOSFETs with body diodes:",
            *(f"* {line}" for line in IRFP264_NOTES),
            IRFP264_MODEL,
            *(["* current sensing: 0 V sources in series with the drains and the diode anodes",
                "VSM1 s m1d DC 0", "M1 m1d g1 0 IRFP264", "VSM2 a m2d DC 0", "M2 m2d g2 0 IRFP264",
                "VSM3 c m3d DC 0", "M3 m3d g3 r IRFP264"] if sense else
              ["M1 s g1 0 IRFP264", "M2 a g2 0 IRFP264", "M3 c g3 r IRFP264"]),
            "",
            "* diodes: MUR840 (public SPICE model)",
            MUR840_MODEL,
            *(["VSD1 s d1a DC 0", "D1 d1a c MUR840", "VSDO a doa DC 0", "DO doa o MUR840"] if sense else
              ["D1 s c MUR840", "DO a o MUR840"]),
        ]
    return out


def pv_dc_netlist(params, temperature_C: float, v_values) -> str:
    """DC netlist that holds the PV subcircuit at each voltage of ``v_values`` [V].

    A ``.dc`` sweep of an index source ``VIDX`` over 0..n-1 drives a behavioural source with
    ``pwl(v(idx), k, v_k)``, so arbitrary (unsorted, non-uniform) voltages are visited exactly.
    The module current is ``i(BPV)`` [A] (into the source's + terminal).
    """
    v = check_array_finite("v_values", v_values).ravel()
    if v.size == 0:
        raise ParameterError("v_values must hold at least one voltage")
    pts = v if v.size > 1 else np.array([v[0], v[0]])
    pairs = ", ".join(f"{k}, {_g(val)}" for k, val in enumerate(pts))
    return "\n".join([
        f"* PV module I-V at {len(v)} voltages, {temperature_C:g} degC",
        f".options TEMP={_g(temperature_C)} TNOM={_g(temperature_C)} reltol=1e-9 abstol=1e-14 vntol=1e-12",
        pv_subcircuit(params, temperature_C),
        "XPV pos 0 PVMOD",
        "VIDX idx 0 DC 0",
        f"BPV pos 0 V = pwl(v(idx), {pairs})",
        f".dc VIDX 0 {max(len(pts) - 1, 1)} 1",
        ".end",
        "",
    ])


def diode_dc_netlist(plant: Plant, currents, temperature_C: float | None = None,
                     devices: str = "ideal") -> str:
    """DC netlist forcing each current of ``currents`` [A] through the netlist's diode D1.

    The voltage across the diode is ``v(a)``; used to measure the PWL construction's I-V.
    """
    if devices not in DEVICE_LEVELS:
        raise ParameterError(f"devices = {devices!r} is unknown; allowed: {', '.join(DEVICE_LEVELS)}")
    i = check_array_finite("currents", currents).ravel()
    if i.size == 0:
        raise ParameterError("currents must hold at least one value")
    T = plant.load.temperature_C if temperature_C is None else float(temperature_C)
    c = plant.converter
    pts = i if i.size > 1 else np.array([i[0], i[0]])
    pairs = ", ".join(f"{k}, {_g(val)}" for k, val in enumerate(pts))
    if devices in ("ideal", "capacitive"):
        dev = [pwl_diode_subcircuit(c.diode_v_f, c.diode_r_d, T), "XD a 0 DPWL"]
    else:
        dev = [MUR840_MODEL, "D1 a 0 MUR840"]
    return "\n".join([
        f"* diode I-V ({devices}) at {len(i)} currents, {T:g} degC",
        f".options TEMP={_g(T)} TNOM={_g(T)} reltol=1e-9 abstol=1e-14 vntol=1e-12",
        *dev,
        "VIDX idx 0 DC 0",
        f"BI 0 a I = pwl(v(idx), {pairs})",
        f".dc VIDX 0 {max(len(pts) - 1, 1)} 1",
        ".end",
        "",
    ])
