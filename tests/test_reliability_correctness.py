"""Issue 36, wrong results with exit 0: one meaning per scenario file for every closed-loop engine,
search results tied to the controller they were made with, exports that cannot be edited
silently, operating points within the duty range, dataset values within the plant's limits;
interrupted runs leave no lock, compiled loops see Ctrl-C; malformed inputs are one line."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from workbench.study.scenarios import load_scenario, scenario_start
from workbench.study.verify import averaged_scenario, verify

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed (apt-get install -y gcc)")

STEADY = """[scenario]
t_end_s = 0.04
start = "steady"
temperature_C = 25.0

[[segments]]
t_start_s = 0.0
v_ref_V = 250.0
irradiance_W_m2 = 1000.0

[[segments]]
t_start_s = 0.02
v_ref_V = 230.0
irradiance_W_m2 = 1000.0
"""


@pytest.fixture(scope="module")
def steady_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("scn") / "steady.toml"
    p.write_text(STEADY)
    return p


@pytest.fixture(scope="module")
def pid_export(plant, tmp_path_factory):
    from workbench.export.emit import export_c

    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    return export_c("pid", plant, tmp_path_factory.mktemp("exp") / "pid", precision="double")


# ---- item 1: one initial condition per scenario file, whatever the engine --------------------------

@needs_gcc
@pytest.mark.ngspice
def test_a_steady_scenario_starts_at_the_same_point_in_every_engine(plant, steady_file, pid_export):
    """``start = "steady"`` through the switched simulation, the averaged loop, the co-simulation on
    ngspice and the exported C in the loop: the same duty before the first output and the first
    period at the reference.

    Tolerances: the duty is the one value :func:`scenario_start` gives every engine (equal to
    1e-12). The first period's output is each engine's own steady state at that duty: the
    averaged equilibrium is the operating point (250 V to the solver's 1e-9); the switched
    periodic steady state at the same duty lies 0.03 V above it (the ripple and the averaged
    model's error, 1.2e-4 relative); the co-simulation starts from the switched state, and its
    first-period average is ngspice's integral of the same period (within 0.025 V of the switched
    simulation, the co-simulation's documented agreement). 0.1 V covers these with a margin and
    is 350 times smaller than the discharged start the co-simulation took (36.9 V)."""
    from workbench.model.operating import operating_point
    from workbench.study.cosim import cosim_scenario

    scn = load_scenario(str(steady_file))
    start = scenario_start(plant, scn)
    op = operating_point(plant, 1000.0, 250.0)
    assert start.start == "steady" and start.x0 == "pss" and start.duty0 == pytest.approx(op.duty, abs=1e-12)

    sw = verify(plant, str(steady_file), "pid").result.period
    av = averaged_scenario(plant, str(steady_file), "pid")
    co = cosim_scenario(plant, str(steady_file), "pid", t_end=20 * plant.converter.t_sw).result.period
    sil = verify(plant, str(steady_file), f"c:{pid_export}").result.period
    firsts = {"switched": (sw.v_out[0], sw.duty[0]), "averaged": (av.v_out_V[0], av.duty[0]),
              "cosim": (co.v_out[0], co.duty[0]), "sil": (sil.v_out[0], sil.duty[0])}
    for engine, (v0, d0) in firsts.items():
        assert d0 == pytest.approx(start.duty0, abs=1e-12), engine
        assert v0 == pytest.approx(250.0, abs=0.1), engine
    assert firsts["averaged"][0] == pytest.approx(250.0, abs=1e-6)
    assert firsts["cosim"][0] == pytest.approx(firsts["switched"][0], abs=0.025)
    # and the first periods of the C in the loop are those of the Python controller, bit for bit
    assert np.array_equal(sil.duty[:100], sw.duty[:100])


def test_a_discharged_scenario_starts_from_zero_in_every_engine(plant):
    """``start = "discharged"``: zero state and the controller's own initial duty, in the switched
    simulation and in the averaged loop (whose default for a run without ``x0`` is the
    equilibrium, not a discharged start)."""
    from workbench.controllers.pid import designed_pid
    from workbench.study.cosim import truncate_scenario

    scn = truncate_scenario(load_scenario("paper-a"), 0.002)
    start = scenario_start(plant, scn)
    assert (start.start, start.x0, start.duty0) == ("discharged", None, None)
    d0 = designed_pid(plant).initial_duty
    sw = verify(plant, scn, "pid").result.period
    av = averaged_scenario(plant, scn, "pid")
    assert np.all(sw.x_start[0] == 0.0) and np.all(av.x[0] == 0.0)
    assert sw.duty[0] == av.duty[0] == d0
    assert abs(sw.v_out[1] - av.v_out_V[1]) < 1.0  # both charging from 0 V, not one of them at a steady state
