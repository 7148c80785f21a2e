"""The public functions check their argument types; the controller registry is one table.

A wrongly typed argument of a function in ``workbench.__all__`` is refused at entry with one
short line naming the function, the argument and the type it got (never the repr of a plant);
valid calls with numpy scalars and paths keep working.
"""

import importlib
from pathlib import Path

import numpy as np
import pytest

import workbench as wb
from workbench.core.errors import ParameterError, ParameterTypeError, WorkbenchError
from workbench.core.paths import designs_dir, models_dir
from workbench.sim.interface import ConstantDuty

T = np.linspace(0.0, 1.0, 11)
V = np.full(11, 250.0)


def _simulate(plant, **kw):
    return wb.simulate(plant, ConstantDuty(0.5), **({"t_end": 1e-3, "irradiance": 1000.0} | kw))


def _averaged(plant, **kw):
    return wb.simulate_averaged(plant, ConstantDuty(0.5), **({"t_end": 1e-3, "irradiance": 1000.0, "v_ref": 250.0} | kw))


def _ocp(plant, **kw):
    return wb.solve_ocp(plant, **({"x0": np.zeros(6), "v_ref": 200.0, "irradiance": 1000.0, "n_intervals": 10} | kw))


#: (function, argument, the type name it gets, call(plant)): one wrongly typed argument each
_CALLS = [
    ("load_plant", "name", "int", lambda plant: wb.load_plant(3)),
    ("load_plant", "converter", "float", lambda plant: wb.load_plant("default", converter=1.0)),
    ("characteristic", "module", "Plant", lambda plant: wb.characteristic(plant, 1000.0, 25.0)),
    ("characteristic", "irradiance", "str", lambda plant: wb.characteristic(plant.pv, "1000", 25.0)),
    ("characteristic", "temperature_C", "NoneType", lambda plant: wb.characteristic(plant.pv, 1000.0, None)),
    ("operating_point", "plant", "str", lambda plant: wb.operating_point("default", 1000.0, 250.0)),
    ("operating_point", "v_ref", "list", lambda plant: wb.operating_point(plant, 1000.0, [250.0])),
    ("operating_point", "R_load", "str", lambda plant: wb.operating_point(plant, 1000.0, 250.0, R_load="445")),
    ("linearise", "plant", "PVModule", lambda plant: wb.linearise(plant.pv, 1000.0, 250.0)),
    ("linearise", "irradiance", "ndarray", lambda plant: wb.linearise(plant, np.array([1000.0]), 250.0)),
    ("simulate", "controller", "str", lambda plant: wb.simulate(plant, "pid", t_end=1e-3, irradiance=1000.0)),
    ("simulate", "plant", "ConstantDuty",
     lambda plant: wb.simulate(ConstantDuty(0.5), plant, t_end=1e-3, irradiance=1000.0)),
    ("simulate", "irradiance", "str", lambda plant: _simulate(plant, irradiance="1000")),
    ("simulate", "record_raw", "int", lambda plant: _simulate(plant, record_raw=1)),
    ("simulate", "samples_per_period", "float", lambda plant: _simulate(plant, samples_per_period=20.0)),
    ("simulate_averaged", "t_end", "str", lambda plant: _averaged(plant, t_end="1e-3")),
    ("simulate_averaged", "v_ref", "NoneType", lambda plant: _averaged(plant, v_ref=None)),
    ("segment_metrics", "t", "float", lambda plant: wb.segment_metrics(1.0, V, t_start=0.0, t_end=1.0, v_ref=250.0)),
    ("segment_metrics", "v_ref", "str", lambda plant: wb.segment_metrics(T, V, t_start=0.0, t_end=1.0, v_ref="250")),
    ("design_pid", "spec", "str", lambda plant: wb.design_pid(plant, "pid_spec.toml")),
    ("design_pid", "progress", "str", lambda plant: wb.design_pid(plant, progress="print")),
    ("solve_ocp", "x0", "NoneType", lambda plant: _ocp(plant, x0=None)),
    ("solve_ocp", "n_intervals", "float", lambda plant: _ocp(plant, n_intervals=10.0)),
    ("solve_ocp", "config", "dict", lambda plant: _ocp(plant, config={"max_iter": 1})),
    ("load_scenario", "name", "Plant", lambda plant: wb.load_scenario(plant)),
    ("verify", "scenario", "int", lambda plant: wb.verify(plant, 3, "pi")),
    ("verify", "controller", "float", lambda plant: wb.verify(plant, "paper-a", 0.5)),
    ("verify", "controller_options", "list", lambda plant: wb.verify(plant, "paper-a", "pi", controller_options=[])),
    ("make_controller", "name", "Plant", lambda plant: wb.make_controller(plant, "pid")),
    ("make_controller", "plant", "str", lambda plant: wb.make_controller("pid", "default")),
    ("make_controller", "design", "int", lambda plant: wb.make_controller("pid", plant, design=3)),
]


def test_every_public_function_is_covered():
    """Each public function taking arguments has a wrongly typed call above."""
    functions = {n for n in wb.__all__ if callable(getattr(wb, n)) and not isinstance(getattr(wb, n), type)}
    assert functions - {"known_controllers"} == {f for f, *_ in _CALLS}


@pytest.mark.parametrize("func, arg, got, call", _CALLS, ids=[f"{f}-{a}" for f, a, *_ in _CALLS])
def test_wrong_type_names_function_argument_and_type(plant, func, arg, got, call):
    with pytest.raises(ParameterError) as info:
        call(plant)
    err = info.value
    assert isinstance(err, TypeError) and isinstance(err, WorkbenchError)
    msg = str(err)
    assert msg.startswith(f"{func}: {arg} must ") and msg.endswith(f", got {got}"), msg
    assert "\n" not in msg and len(msg) < 200, msg


def test_swapped_arguments_do_not_print_the_plant(plant):
    with pytest.raises(ParameterTypeError) as info:
        wb.make_controller(plant, "pid")
    assert str(info.value) == ("make_controller: name must be a str (a registered controller name or c:DIR), "
                               "got Plant")


def test_valid_calls_with_numpy_scalars_and_paths(plant):
    op = wb.operating_point(plant, 1000.0, 250.0)
    op_np = wb.operating_point(plant, np.float32(1000.0), np.int64(250), R_load=np.float64(plant.load.R_load))
    assert op_np.duty == op.duty
    c = wb.characteristic(plant.pv, np.float64(800.0), 25)
    assert c.v_mp_V == wb.characteristic(plant.pv, 800.0, 25.0).v_mp_V
    assert wb.load_plant(models_dir() / "plants" / "default.toml") == wb.load_plant(str(models_dir() / "plants"
                                                                                        / "default.toml"))
    path = models_dir() / "scenarios" / "paper-a.toml"
    assert wb.load_scenario(path) == wb.load_scenario("paper-a")
    m = wb.segment_metrics(list(T), tuple(V - 3.0), t_start=np.float64(0.0), t_end=1, v_ref=np.float32(250.0),
                           feasible=np.bool_(True))
    assert m.steady_state_error_V == pytest.approx(3.0)
    run = wb.simulate_averaged(plant, ConstantDuty(0.5), t_end=1e-3, irradiance=np.float64(1000.0),
                               v_ref=250.0, substeps=np.int64(2), control_every=np.int32(1))
    assert run.duty.size == int(np.ceil(1e-3 * plant.converter.f_sw - 1e-9))


def test_verify_takes_a_scenario_path(plant, tmp_path):
    text = (models_dir() / "scenarios" / "paper-a.toml").read_text().replace("t_end_s = 0.6", "t_end_s = 0.01")
    (tmp_path / "short.toml").write_text(text)
    v = wb.verify(plant, tmp_path / "short.toml", "pi")
    assert v.scenario == wb.load_scenario(str(tmp_path / "short.toml"))
    assert v.scenario.t_end_s == 0.01 and v.result.t_end_s == pytest.approx(0.01, abs=plant.converter.t_sw)


# --- the registry ----------------------------------------------------------------------------


def test_known_controllers_unchanged():
    assert wb.known_controllers() == ["ann", "ann-improved", "ann-memory", "baseline-pid", "pi", "pid"]


def test_registry_entries_are_consistent():
    from workbench.study import registry as r

    assert len(r._ENTRIES) == len(r.REGISTRY)  # no name registered twice
    for name, e in r.REGISTRY.items():
        assert e.name == name
        mod, _, func = e.factory.partition(":")
        assert callable(getattr(importlib.import_module(mod), func)), name
        assert (e.file_option is None) == (not e.design_files), name
        for f in e.design_files:
            assert (designs_dir() / f).is_file(), (name, f)
        if e.design_files:
            # a --design folder maps to the factory's keyword naming the file
            assert r.design_options(name, designs_dir()) == {e.file_option: designs_dir() / e.design_files[0]}
            assert r.design_files(name) == [designs_dir() / f for f in e.design_files]
        else:
            with pytest.raises(ParameterError, match="built from no design file"):
                r.design_options(name, designs_dir())
            assert r.design_files(name) == []
    # the shipped gains file serves the gains controllers, weights files the networks
    assert {n for n, e in r.REGISTRY.items() if e.gains_file} == {"pid", "baseline-pid"}
    assert {e.file_option for e in r.REGISTRY.values() if e.gains_file} == {"path"}
    assert {e.file_option for e in r.REGISTRY.values() if e.design_files and not e.gains_file} == {"weights"}


def test_registry_views_are_derived_and_read_only():
    from workbench.study import registry as r

    assert r.CONTROLLERS == {n: (e.factory, e.description) for n, e in r.REGISTRY.items()}
    assert r.SHIPPED_DESIGNS == {"pid": ("pid_gains.json",), "baseline-pid": ("pid_gains.json",),
                                 "ann": ("ann_weights.json",), "ann-improved": ("ann_improved.json",),
                                 "ann-memory": ("ann_memory.json",)}
    assert set(r.GAINS_CONTROLLERS) == {"pid", "baseline-pid"}
    for view in (r.REGISTRY, r.CONTROLLERS, r.SHIPPED_DESIGNS):
        with pytest.raises(TypeError):
            view["new"] = None


@pytest.mark.parametrize("kw", [dict(factory="workbench.controllers.pi"),
                                dict(design_files=("x.json",)),
                                dict(file_option="path"),
                                dict(gains_file=True)])
def test_inconsistent_entry_is_refused(kw):
    from workbench.study.registry import ControllerEntry

    args = dict(name="x", factory="workbench.controllers.pi:simple_pi", description="d") | kw
    with pytest.raises(ValueError, match="controller x"):
        ControllerEntry(**args)


def test_unknown_name_still_lists_the_known(plant):
    with pytest.raises(ParameterError, match=r"unknown controller 'pdi'; known: ann, ann-improved, .*pid$"):
        wb.make_controller("pdi", plant)


def test_path_accepted_as_design_folder(plant):
    ctrl = wb.make_controller("pid", plant, design=Path(designs_dir()))
    assert ctrl.gains == wb.make_controller("pid", plant).gains
