"""What the pipeline's steps share, defined once below them: the Markdown table, the fastest
start-up by optimal control, and the fidelity report rendered from its committed data."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from workbench.core.errors import ParameterError
from workbench.dataset.optimal_startup import OptimalStartup, optimal_startup
from workbench.model.plant import load_plant
from workbench.report.tables import markdown_table

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def plant():
    return load_plant("default")


# ---------------------------------------------------------------------------------------------
# markdown_table


def test_markdown_table_layout():
    lines = markdown_table(["a", "b [V]", "c"], [["x", 1.5, None], ["y|z", "2", ""]], align="lrc")
    assert lines == ["| a | b [V] | c |", "|---|---:|:---:|", "| x | 1.5 | None |", "| y\\|z | 2 |  |"]
    assert markdown_table(["only"], []) == ["| only |", "|---|"]


@pytest.mark.parametrize(
    "header, rows, align, match",
    [
        (["a", "b"], [["1"]], None, r"rows\[0\] has 1 cells; the header has 2 columns"),
        (["a", "b"], [["1", "2"], ["1", "2", "3"]], None, r"rows\[1\] has 3 cells"),
        (["a", "b"], [], "l", r"align = 'l' must be a string of 2 codes"),
        (["a", "b"], [], "lx", r"align = 'lx' holds 'x'; allowed codes: l, r, c"),
        (["a"], [["two\nlines"]], None, r"rows\[0\]\[0\] = 'two\\nlines' holds a line break"),
        ([], [], None, "header is empty"),
    ],
)
def test_markdown_table_rejects_bad_input(header, rows, align, match):
    with pytest.raises(ParameterError, match=match):
        markdown_table(header, rows, align=align)


# ---------------------------------------------------------------------------------------------
# optimal start-up


def test_optimal_startup_is_the_band_entry_of_the_ocp_optimum(plant):
    """1000 W/m2 to 250 V: the first horizon (60 ms) settles; its time is the first node after the
    last one outside 2 %, found here by a plain loop over a solve of the same problem."""
    from workbench.dataset.ocp import OCPConfig, precharged_state, solve_ocp

    r = optimal_startup(plant, 1000.0, 250.0, plant.load.R_load)
    assert r.settled and r.horizon_s == pytest.approx(0.06) and r.failures == ()
    cfg = OCPConfig(max_iter=1000)
    sol = solve_ocp(plant, precharged_state(plant, 1000.0, R_load=plant.load.R_load), 250.0, 1000.0,
                    plant.load.R_load, n_intervals=int(round(0.06 / cfg.interval_s(plant))), config=cfg)
    k = sol.t_s.size
    while abs(sol.v_out_V[k - 1] - 250.0) <= 5.0:
        k -= 1
    assert 0 < k < sol.t_s.size
    assert r.settling_time_s == float(sol.t_s[k])
    assert r.settling_time_s <= sol.t_s[-1] - 0.01
    assert r.to_dict() == {"irradiance_W_m2": 1000.0, "v_ref_V": 250.0, "load_ohm": plant.load.R_load,
                           "settling_time_s": r.settling_time_s, "horizon_s": r.horizon_s}


def test_optimal_startup_not_settled_lists_its_failures():
    r = OptimalStartup(300.0, 300.0, 445.0, None, 0.15, ("0.1 s: IPOPT stopped",))
    assert not r.settled
    assert r.to_dict()["failures"] == ["0.1 s: IPOPT stopped"]
    assert "failures" not in OptimalStartup(300.0, 150.0, 445.0, 0.06, 0.1, ("0.06 s: x",)).to_dict()


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(irradiance=0.0), r"irradiance = 0 W/m2 is out of range"),
        (dict(v_ref=-1.0), r"v_ref = -1 V is out of range"),
        (dict(band=0.5), r"band = 0.5 is out of range"),
        (dict(margin_s=-0.01), r"margin_s = -0.01 s is out of range"),
        (dict(horizons_s=()), "horizons_s must be a non-empty sequence"),
        (dict(horizons_s=(0.06, 0.0)), r"horizons_s\[1\] = 0 s is out of range"),
    ],
)
def test_optimal_startup_rejects_bad_input(plant, kw, match):
    args = dict(irradiance=1000.0, v_ref=250.0, R_load=445.0)
    args.update(kw)
    pos = [args.pop(k) for k in ("irradiance", "v_ref", "R_load")]
    with pytest.raises(ParameterError, match=match):
        optimal_startup(plant, *pos, **args)


# ---------------------------------------------------------------------------------------------
# the fidelity report


def test_fidelity_markdown_from_the_committed_data_is_the_committed_report(plant):
    """reports/fidelity.md is what the step renders from reports/fidelity.json (and the committed
    co-simulation efficiency), to the byte."""
    from workbench.pipeline.steps import fidelity

    data = json.loads((ROOT / "reports" / "fidelity.json").read_text())
    eff = json.loads((ROOT / "reports" / "cosim" / "efficiency.json").read_text())
    text = fidelity.markdown(data, eff, plant)
    assert text == (ROOT / "reports" / "fidelity.md").read_text()
