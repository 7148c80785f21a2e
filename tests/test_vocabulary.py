"""The names of quantities (``docs/design.md``, "Names of quantities") on the package's public types
and on the JSON it writes: time ``t_s`` / ``*_s``, voltages ``*_V``, currents ``*_A``, power ``*_W``,
energy ``*_J``, the load ``load_ohm``, irradiance ``irradiance_W_m2``, temperature ``temperature_C``,
frequency ``*_hz``, angles ``*_deg``, gains ``*_db``.

The types are found by importing every module of the package and reading ``dataclasses.fields``
(and the ``_fields`` of named tuples, and the properties), not from a hand list; the hand list is
of the types exempt from the rules, each with its reason, and it is checked to hold only types that
need the exemption.
"""

import dataclasses
import functools
import importlib
import inspect
import json
import pkgutil
import re

import pytest

import workbench

#: A name that starts with (or contains) the first pattern names that quantity and must end in
#: one of the suffixes.
RULES = (
    ("time", r"^(t|dt)(_|$)", ("_s",)),
    ("voltage", r"^v(_|$)", ("_V", "_V_per_s", "_fraction")),
    ("current", r"^i(_|$)", ("_A",)),
    ("power", r"^p_", ("_W",)),
    ("energy", r"^e_|energy", ("_J",)),
    ("charge", r"^q(_|$)", ("_C",)),
    ("irradiance", r"irradiance", ("_W_m2",)),
    ("temperature", r"temperature", ("_C",)),
    ("frequency", r"^f_|crossover|resonance(?!_damping)|rhp_zero", ("_hz", "_rad_s")),
    ("angle", r"phase_margin|^pm_", ("_deg",)),
    ("gain in dB", r"gain_margin|^gm_", ("_db",)),
)
#: Names no quantity may have.
FORBIDDEN = (
    ("the load resistance is load_ohm", r"^(R|R0|R_load\w*)$"),
    ("irradiance is irradiance_W_m2", r"^G0?$"),
    ("units are spelled _hz, _db, in SI", r"_(Hz|kHz|dB|mV|mA|us)$"),
)

#: Types whose names are not names of results, with the reason.
EXEMPT = {
    "workbench.model.pv.PVModule": "the PV module file's keys",
    "workbench.model.pv.DiodeParams": "the single-diode parameters of the PV module's model",
    "workbench.model.pv.SingleDiodeFit": "the PV module file's keys of the single-diode fit",
    "workbench.model.plant.ConverterParams": "the converter file's keys",
    "workbench.model.plant.LoadParams": "the load file's keys",
    "workbench.model.devices.DeviceParams": "the converter file's [devices] keys",
    "workbench.tuning.pid_design.PIDSpec": "the PID specification file's keys",
    "workbench.model.averaged.AveragedModel": "CasADi functions (f, h, f_conv), not quantities",
    "workbench.model.topology.ModeEquations": "symbolic CasADi expressions of the model's outputs",
    "workbench.model.device_topology.DeviceModeEquations": "symbolic CasADi expressions of the model's outputs",
    "workbench.tuning.margins.SampledPlant": "a loop model; dt is python-control's name of the sample time",
    "workbench.tuning.margins.LoopModel": "a loop model; dt is python-control's name of the sample time",
}


def violations(name: str) -> list[str]:
    """The rules ``name`` breaks (empty: it follows the names of quantities)."""
    if name.endswith("_at") or "_to_" in name:  # the label of where, a transfer channel
        return []
    out = [why for why, pat in FORBIDDEN if re.search(pat, name)]
    for what, pat, suffixes in RULES:
        if re.search(pat, name) and not name.endswith(suffixes):
            out.append(f"{what}: ends in {' or '.join(suffixes)}")
    return out


def _public_types():
    """Every public dataclass and named tuple defined in a module of the package."""
    found = {}
    for info in pkgutil.walk_packages(workbench.__path__, "workbench."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if (inspect.isclass(obj) and obj.__module__ == mod.__name__ and not name.startswith("_")
                    and (dataclasses.is_dataclass(obj) or (issubclass(obj, tuple) and hasattr(obj, "_fields")))):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return found


def _names(cls) -> list[str]:
    fields = [f.name for f in dataclasses.fields(cls)] if dataclasses.is_dataclass(cls) else list(cls._fields)
    props = [n for n, v in vars(cls).items()
             if isinstance(v, (property, functools.cached_property)) and not n.startswith("_")]
    return fields + props


@pytest.fixture(scope="module")
def public_types():
    return _public_types()


def _keys(obj, where=""):
    """``(path, key)`` of every key of the nested dicts of a JSON value."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield f"{where}/{k}", k
            yield from _keys(v, f"{where}/{k}")
    elif isinstance(obj, list):
        for v in obj:
            yield from _keys(v, where + "[]")


def test_the_rules_tell_the_old_names_from_the_new():
    old = ("t", "v_out", "v_pv", "i_pv", "v_ref", "irradiance", "R_load", "R_load_ohm", "t_sw", "t_end", "G0", "R0",
           "v_track", "v_out_start", "slowest_crossover_Hz", "worst_gain_margin_dB", "resonance_Hz", "f_sw",
           "e_on", "q_rr", "p_out")
    new = ("t_s", "v_out_V", "v_pv_V", "i_pv_A", "v_ref_V", "irradiance_W_m2", "load_ohm", "load0_ohm", "t_sw_s",
           "t_end_s", "irradiance0_W_m2", "v_track_V", "residual_v_out_V", "slowest_crossover_hz",
           "worst_gain_margin_db", "resonance_hz", "f_sw_hz", "e_on_J", "q_rr_C", "p_out_W", "temperature_C",
           "duty", "x", "efficiency", "overshoot_pct", "worst_gain_margin_db_at", "w_gc_rad_s", "slew_V_per_s",
           "v_pv_fraction", "resonance_damping", "n_points", "feasible", "edge_energy_J", "duty_to_vout")
    assert [n for n in old if not violations(n)] == []
    assert {n: violations(n) for n in new if violations(n)} == {}


def test_the_package_has_its_result_types(public_types):
    """The discovery reaches every layer (a broken walk would check nothing)."""
    for name in ("workbench.sim.switched.SwitchedResult", "workbench.sim.switched.PeriodAverages",
                 "workbench.dataset.ocp.OCPResult", "workbench.model.operating.OperatingPoint",
                 "workbench.spice.fidelity.Agreement", "workbench.sweep.results.NominalMetrics",
                 "workbench.dataset.plan.PlanScenario", "workbench.sim.run_inputs.RunInputs"):
        assert name in public_types, name
    assert len(public_types) > 80


def test_every_public_result_type_follows_the_names_of_quantities(public_types):
    bad = {f"{q}.{n}": violations(n) for q, cls in public_types.items() if q not in EXEMPT
           for n in _names(cls) if violations(n)}
    assert bad == {}


def test_the_exemptions_are_needed(public_types):
    """Each exempt type exists and has a name outside the rules (else it is checked like the rest)."""
    for q in EXEMPT:
        assert q in public_types, f"{q} is no public type any more"
        assert any(violations(n) for n in _names(public_types[q])), f"{q} follows the rules: remove its exemption"


def test_verification_outputs_follow_the_names(tmp_path):
    from workbench.cli.main import main

    out = tmp_path / "v"
    assert main(["verify", "--scenario", "paper-a", "--controller", "pi", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    run = json.loads((out / "run.json").read_text())
    header = (out / "waveform.csv").read_text().splitlines()[0].split(",")
    keys = list(_keys(metrics)) + list(_keys(run)) + [(f"waveform.csv/{h}", h) for h in header]
    assert {"t_s", "v_out_V", "load_ohm"} <= set(header) and "settling_time_s" in metrics[0]
    assert {path: violations(k) for path, k in keys if violations(k)} == {}


def test_operating_point_and_linearisation_json_follow_the_names(plant):
    from workbench.model.linear import linearise

    lin = linearise(plant, 800.0, 220.0, R_load=600.0)
    d = json.loads(json.dumps(lin.to_dict(), default=float))
    op = d["operating_point"]
    assert op["load_ohm"] == 600.0 and op["irradiance_W_m2"] == 800.0
    assert op["i_L1_A"] == pytest.approx(lin.op.x[1]) and op["v_Co_V"] == pytest.approx(lin.op.x[5])
    assert {path: violations(k) for path, k in _keys(d) if violations(k)} == {}
