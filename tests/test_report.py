"""Report generation: tables carry the paper's numbers and ours, read from the step outputs; the cache."""

import json

import pytest

from workbench.cache import StepCache, step_key
from workbench.report import ReportConfig, _run_scenarios
from workbench.report_md import headline_table, paper_segments, write_report


@pytest.fixture(scope="module")
def small_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep")
    cfg = ReportConfig(out=out, controllers=("pi",), scenarios=("paper-a", "paper-c"))
    cache = StepCache(out / ".cache")
    _run_scenarios(cfg, cache)
    return cfg, write_report(cfg)


def test_paper_numbers_from_the_data_file():
    b = paper_segments("paper-b")
    assert [s["ann"]["overshoot_pct"] for s in b] == [1.53, 15.48, 0.0]
    assert b[1]["pid"]["overshoot_V"] == 78.5
    assert paper_segments("paper-a")[0]["ann"]["rise_time_s"] == pytest.approx(0.10962)


def test_report_tables_show_ours_and_the_papers(small_report):
    cfg, path = small_report
    text = path.read_text()
    assert "| paper: ANN | 109.6 | 1.53 | 3.83 | 390.0 |" in text
    m = json.loads((cfg.out / "scenarios" / "paper-a" / "pi" / "metrics.json").read_text())[0]
    assert f"{m['settling_time_s'] * 1e3:.1f}" in text
    assert "power-limited" in text and "243.1 V" in text  # paper-c's 500 W/m2 segment
    assert (cfg.out / "figures" / "paper-c.png").exists()
    head = headline_table(cfg.out, cfg.scenarios, cfg.controllers)
    assert head.count("\n") == 1 + 1 + 3  # header, rule, 1 + 3 segments


def test_cached_scenarios_are_reused(small_report, capsys):
    cfg, _ = small_report
    _run_scenarios(cfg, StepCache(cfg.out / ".cache"))
    assert capsys.readouterr().err.count("unchanged, reused") == 2


def test_step_cache_key_mismatch(tmp_path):
    c = StepCache(tmp_path)
    k1, k2 = step_key("x", {"a": 1}), step_key("x", {"a": 2})
    assert k1 != k2
    c.put("x", k1, {"v": 3})
    assert c.get("x", k1) == {"v": 3} and c.get("x", k2) is None
    (tmp_path / "x.json").write_text("{truncated")
    assert c.get("x", k1) is None


def test_committed_report_is_what_the_code_makes_of_the_committed_json():
    """Every table of reports/report.md (and the README's headline) regenerates from reports/**.json."""
    from workbench.report import CONTROLLERS, REPO, SCENARIOS
    from workbench.report_md import scenario_table

    out = REPO / "reports"
    text = (out / "report.md").read_text()
    for scn in SCENARIOS:
        assert scenario_table(out, scn, CONTROLLERS) in text, scn
    head = headline_table(out, SCENARIOS, CONTROLLERS)
    assert head in text
    assert head in (REPO / "README.md").read_text()
