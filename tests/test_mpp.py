"""The V_mp(G, T) table the controllers follow, and what following it buys at a hot module."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from workbench.controllers.mpp import MppMap, mpp_map
from workbench.model.pv import characteristic
from workbench.study.cases import Case, Change, case_margins
from workbench.study.requirements import Requirements
from workbench.study.verify import verify


def test_table_matches_the_single_diode_model(plant):
    m = mpp_map(plant.pv, plant.load.temperature_C)
    rng = np.random.default_rng(4)
    for g, t in zip(rng.uniform(200, 1000, 40), rng.uniform(-10, 70, 40)):
        assert m(g, t) == pytest.approx(characteristic(plant.pv, g, t).v_mp_V, abs=0.02)
    # grid points exactly, clipping outside the grid, NaN temperature -> the default
    assert m(600.0, 25.0) == pytest.approx(characteristic(plant.pv, 600.0, 25.0).v_mp_V, abs=1e-9)
    assert m(5000.0, 25.0) == pytest.approx(m(1500.0, 25.0))
    assert m(600.0, math.nan) == pytest.approx(m(600.0, 25.0))
    # V_mp falls with temperature (about 0.4 %/K)
    assert m(600.0, 70.0) < m(600.0, 25.0) < m(600.0, -10.0)


def test_bad_grids_are_refused(plant):
    with pytest.raises(ValueError, match="increasing"):
        MppMap(plant.pv, [1000.0, 200.0], [0.0, 25.0])
    with pytest.raises(ValueError, match="increasing"):
        MppMap(plant.pv, [200.0, 1000.0], [25.0])


def test_a_floor_fixed_at_25_degC_starves_a_hot_module_and_one_that_follows_does_not(plant, tmp_path):
    """At 70 degC and 600 W/m2 the module's V_mp is 26 V; the committed PID's guard floor follows it.
    The same gains with the floor fixed at its 25 degC value (30.8 V) cannot hold the power-limited
    output: the PV voltage is kept far right of the maximum-power point."""
    from workbench.controllers.pid import _load_entry, gains_file
    from workbench.tuning.gains_file import write_gains_file

    entry = _load_entry(gains_file(), "pid")
    assert entry["pv_guard"].get("v_pv_fraction") is not None  # the committed floor follows the module
    fixed = json.loads(gains_file().read_text())
    fixed["pid"]["pv_guard"]["v_pv_fraction"] = None
    path = tmp_path / "fixed.json"
    write_gains_file(path, fixed)  # with its SHA-256: the registry runs no unverified gains
    case = Case(70.0, "steady", 600.0, 230.0, 1.0, (Change("reference", 280.0),))
    req = Requirements()
    follow = case_margins(plant, case, verify(plant, case.scenario(plant), "pid"), req)
    stuck = case_margins(plant, case, verify(plant, case.scenario(plant), "pid", controller_options={"path": path}),
                         req)
    assert follow["margins"]["power_limit_hold"] > 0.0
    assert stuck["margins"]["power_limit_hold"] < 0.0


def test_the_memo_returns_the_interpolated_values(plant):
    """MppMap memoises (irradiance, temperature) -> V_mp (a run asks the same few points every
    period): over 600 random points, asked twice each and past the memo's 256-entry bound, every
    answer equals the bilinear interpolation of the table computed afresh, and a point between grid
    nodes lies between the node values."""
    m = MppMap(plant.pv, [200.0, 600.0, 1000.0], [-10.0, 25.0, 70.0])
    rng = np.random.default_rng(3)
    pts = [(float(g), float(t)) for g, t in zip(rng.uniform(150, 1100, 600), rng.uniform(-20, 80, 600))]
    for g, t in pts + pts[::-1]:
        fresh = MppMap._interpolate(m, g, t)
        assert m(g, t) == fresh
    assert len(m._memo) <= 256
    lo, hi = sorted((m.table[0, 1], m.table[1, 1]))
    assert lo < m(400.0, 25.0) < hi
    assert m(400.0) == m(400.0, 25.0)  # no temperature: the default
