"""``workbench sweep``: a grid of converter values, each variant a study of its own, compared in one table.

A 2-point grid (Co at 130 and 260 uF) with the cheapest steps (``--steps pid --fast``) gives two
study folders with their own PID designs and a comparison whose numbers match the variants' own
files; a rerun skips both.  Bad grids (an unknown parameter, a value the converter file rejects, a
unit that does not convert, too many variants, an envelope the duty limit cannot reach) and output
folders inside the package, ``designs/`` or ``reports/`` are refused with one line and exit 2
before anything is written.  The ``full`` steps hand each variant's study to the report pipeline.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest

import workbench.sweep as sweep
from workbench.cli.main import main
from workbench.core.errors import WorkbenchError
from workbench.core.io import to_jsonable
from workbench.core.paths import checkout_root, designs_dir
from workbench.model.fingerprint import plant_description, plant_fingerprint
from workbench.model.plant import load_converter, load_plant
from workbench.sweep import variant as sweep_variant

REPO = checkout_root()
CONVERTER = designs_dir().parent / "models" / "converters" / "hgbc_paper.toml"

GRID_2 = """[meta]
description = "two output capacitors"

[grid]
Co = { values = [130.0, 260.0], unit = "uF" }
"""


def _grid(tmp_path, text: str, name: str = "grid.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _sweep(args, capsys):
    rc = main(["sweep", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _tree(path: Path) -> set:
    return {p.relative_to(path) for p in path.rglob("*")} if path.exists() else set()


def _json(data) -> str:
    """The text the sweep writes for ``data`` (:func:`workbench.core.io.atomic_write_json`): key order counts."""
    return json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n"


@pytest.mark.slow
def test_two_point_grid_with_the_pid_steps(tmp_path, capsys):
    grid, out = _grid(tmp_path, GRID_2), tmp_path / "sweep"
    t0 = time.perf_counter()
    rc, stdout, err = _sweep(["--converter-grid", str(grid), "--out", str(out), "--fast", "--workers", "2", "--json"],
                             capsys)
    elapsed = time.perf_counter() - t0
    assert rc == 0, err
    printed = json.loads(stdout)
    assert printed["variants"] == 2 and printed["failed"] == []
    rec = json.loads((out / "sweep.json").read_text())
    assert rec["status"] == "done" and rec["pending"] == [] and rec["steps"] == "pid" and rec["fast"] is True
    rows = {r["variant"]: r for r in rec["rows"]}
    assert set(rows) == {"Co-130uF", "Co-260uF"}
    kps = set()
    parsed = sweep.load_grid(grid)
    for name, co in (("Co-130uF", 130e-6), ("Co-260uF", 260e-6)):
        r, folder = rows[name], out / "variants" / name
        assert r["status"] == "ok", r["error"]
        # the variant's result.json reads back to the same text, and with its swept values it is the row
        text = (folder / "sweep" / "result.json").read_text()
        result = sweep.VariantResult.from_dict(json.loads(text))
        assert _json(result.to_dict()) == text
        var = next(v for v in parsed.variants() if v.name == name)
        assert _json(sweep.SweepRow(result, parsed.swept_values(var)).to_dict()) == _json(r)
        assert result.metrics.pid.worst_gain_margin_db == r["pid"]["worst_gain_margin_db"]
        assert result.metrics.nominal.switched.efficiency == r["nominal"]["efficiency_switched"]
        assert r["values"]["Co"] == {"value": co * 1e6, "unit": "uF", "si": co}
        # the variant's converter file and study folder: the grid's value, the rest of the base converter
        conv = load_converter(str(out / "converters" / f"{name}.toml"))
        assert conv.Co == pytest.approx(co, rel=1e-12) and conv.L1 == load_converter().L1
        plant = load_plant(str(folder / "plant" / "default.toml"))
        assert plant.converter.Co == pytest.approx(co, rel=1e-12)
        study = json.loads((folder / "study.json").read_text())
        assert study["plant_fingerprint"] == plant_fingerprint(plant) and study["fast"] is True
        gains = json.loads((folder / "sweep" / "pid_gains.json").read_text())
        assert gains["plant_fingerprint"] == plant_fingerprint(plant)  # designed for this variant
        kps.add(gains["pid"]["gains"]["kp"])
        # the row's numbers are those of the variant's own files
        margins = json.loads((folder / "sweep" / "pid_margins.json").read_text())
        assert r["pid"]["worst_phase_margin_deg"] == pytest.approx(margins["pid"]["worst"]["worst_phase_margin_deg"])
        assert r["pid"]["spec_met"] and r["pid"]["worst_phase_margin_deg"] >= 45.0 and r["pid"]["worst_ms"] <= 1.7 + 1e-6
        assert r["pid"]["worst_gain_margin_db"] >= 6.0
        scn = r["scenarios"]
        assert set(scn["scenarios"]) == {"paper-a", "paper-b", "paper-c", "paper-d"}
        settled = [s["settling_time_s"] for v in scn["scenarios"].values() for s in v["segments"] if s["feasible"]]
        assert scn["worst_settling_s"] == pytest.approx(max(settled)) and 0.0 < scn["worst_settling_s"] < 0.2
        assert scn["requirements_held"] is (not scn["violations"])
        nom = r["nominal"]
        assert 0.9 < nom["efficiency_switched"] < 1.0
        # the switched simulation's conduction losses are the averaged model's (ideal devices)
        assert nom["efficiency_switched"] == pytest.approx(nom["efficiency_averaged"], abs=2e-3)
        assert abs(nom["v_out_mean_V"] - nom["v_ref_V"]) < 0.5 and nom["v_out_ripple_pp_V"] > 0
        assert r["requirements_held"] == (r["pid"]["spec_met"] and scn["requirements_held"])
    assert len(kps) == 2  # each variant has its own design
    # a smaller output capacitor: more output ripple at the same point
    assert rows["Co-130uF"]["nominal"]["v_out_ripple_pp_V"] > rows["Co-260uF"]["nominal"]["v_out_ripple_pp_V"]
    md = (out / "sweep.md").read_text()
    assert "| `Co-130uF` | 130 |" in md and "| `Co-260uF` (base) | 260 |" in md
    assert (out / "sweep.png").stat().st_size > 10_000
    assert elapsed < 120, elapsed  # about 25 s with 2 workers here
    # a rerun skips the finished variants
    t0 = time.perf_counter()
    rc, _stdout, err = _sweep(["--converter-grid", str(grid), "--out", str(out), "--fast"], capsys)
    assert rc == 0, err
    assert err.count("finished earlier (ok), reused") == 2 and "designing" not in err
    assert time.perf_counter() - t0 < 30
    assert json.loads((out / "sweep.json").read_text())["rows"] == rec["rows"]


def test_grid_forms_and_the_variant_converter_file(tmp_path):
    grid = sweep.load_grid(_grid(tmp_path, "[grid]\nL1 = { values = [1.5, 3.0], unit = \"mH\" }\n"
                                               "Co_uF = [130, 260]\nd_max = [0.75, 0.8]\n"))
    assert [(p.name, p.unit, p.values) for p in grid.parameters] == [
        ("L1", "mH", (1.5, 3.0)), ("Co", "uF", (130.0, 260.0)), ("d_max", "1", (0.75, 0.8))]
    assert grid.parameters[0].si == pytest.approx((1.5e-3, 3.0e-3), rel=1e-15)
    variants = grid.variants()
    assert len(variants) == 8 and variants[0].name == "L1-1.5mH_Co-130uF_d_max-0.75"
    assert variants[-1].values == pytest.approx({"L1": 3.0e-3, "Co": 260e-6, "d_max": 0.8}, rel=1e-15)
    base = load_converter()
    path = tmp_path / f"{variants[1].name}.toml"
    path.write_text(sweep.converter_text(CONVERTER, variants[1], grid))
    conv = load_converter(str(path))
    assert (conv.L1, conv.Co, conv.d_max) == (variants[1].values["L1"], variants[1].values["Co"], 0.8)
    assert conv.to_dict() | {"name": ""} == base.to_dict() | {"L1": conv.L1, "Co": conv.Co, "name": ""}
    assert conv.name == variants[1].name


# A finished variant's result.json as the sweep writes it (full steps: the study stopped after its PID
# design, one envelope search), written out by hand: one scenario with a steady lead-in (not judged,
# no margins) and a segment violating its settling limit.
GAINS = {"kp": 0.0038546866181984273, "ki": 0.7503109509606498, "kd": 7.306640410612649e-06,
         "tf_s": 3.3333333333333335e-05, "b": 0.0, "tt_s": None, "anti_windup": "clamping", "slew_V_per_s": 1500.0,
         "slew_up_V_per_s": 6000.0, "periods_per_sample": 1, "lead_V": 4.0, "discharge_V": 10.0}
REQUIREMENTS = {"settling_band": 0.02, "settling_time_min": 0.1, "settling_time_factor": 1.5, "overshoot_max": 0.05,
                "steady_state_error_max": 0.005, "pv_collapse_fraction": 0.7000000000000001, "power_limit_hold": 0.98,
                "source": "workbench/data/designs/requirements.toml"}
OK_RESULT = {
    "variant": "Co-130uF", "steps": "full", "fast": True, "key": "ab" * 32, "ran_on": {"host": "vm", "process": 4242},
    "study_error": "report step 'ann-improved' failed (test)",
    "pid": {"gains": GAINS, "spec": {"pm_min_deg": 45.0, "gm_min_db": 6.0, "ms_max": 1.7, "mt_max": 1.3},
            "n_points": 8, "all_stable": True, "slowest_crossover_hz": 42.5, "worst_phase_margin_deg": 52.87,
            "worst_phase_margin_deg_at": None, "worst_gain_margin_db": 18.36, "worst_gain_margin_db_at": None,
            "worst_ms": 1.2119, "worst_ms_at": "1000 W/m2, 250 V, 1x load", "worst_mt": 1.297,
            "worst_mt_at": "1000 W/m2, 250 V, 1x load", "spec_met": True},
    "scenarios": {"worst_settling_s": 0.0643, "worst_settling_at": "paper-b #2", "all_settled": True, "unsettled": [],
                  "worst_overshoot_pct": 1.7, "worst_overshoot_at": "paper-b #2", "requirements_held": False,
                  "violations": {"settling": 1}, "worst_margin": -0.25, "worst_requirement": "settling",
                  "worst_margin_at": "paper-b #2", "requirements": REQUIREMENTS,
                  "scenarios": {"paper-b": {"wall_s": 1.1, "segments": [
                      {"segment": 1, "v_ref_V": 200.0, "irradiance_W_m2": 1000.0, "feasible": True,
                       "settling_time_s": 0.0, "settled": True, "overshoot_pct": 0.0, "steady_state_error_V": 0.01},
                      {"segment": 2, "v_ref_V": 250.0, "irradiance_W_m2": 1000.0, "feasible": True,
                       "settling_time_s": 0.0643, "settled": True, "overshoot_pct": 1.7, "steady_state_error_V": 0.07,
                       "margins": {"settling": -0.25, "overshoot": 0.66}}]}}},
    "nominal": {"irradiance_W_m2": 1000.0, "v_ref_V": 250.0, "load_ohm": 445.0, "temperature_C": 25.0,
                "feasible": True, "reason": None, "duty_averaged": 0.5318, "efficiency_averaged": 0.96925,
                "resonance_hz": 226.82, "resonance_damping": 0.0353, "rhp_zero_hz": 3352.4,
                "efficiency_switched": 0.96918, "p_out_W": 140.37, "p_pv_W": 144.835, "v_out_mean_V": 249.93,
                "duty_mean": 0.53178, "v_out_ripple_pp_V": 0.1498, "i_L1_ripple_pp_A": 0.2156, "window_s": 0.02,
                "run_s": 0.05, "devices": "ideal"},
    "falsify": {"pid": {"cases": 20, "cases_with_violation": 3, "worst_margin": -0.25}},
    "status": "ok", "error": None, "elapsed_s": 12.0}
FAILED_RESULT = {"variant": "Co-260uF", "steps": "full", "fast": True, "key": "cd" * 32,
                 "ran_on": {"host": "vm", "process": 4243}, "status": "failed",
                 "error": "report step 'pid' failed (test)", "elapsed_s": 0.5}
INFEASIBLE_NOMINAL = {"irradiance_W_m2": 1000.0, "v_ref_V": 250.0, "load_ohm": 445.0, "temperature_C": 25.0,
                      "feasible": False, "reason": "no operating point", "duty_averaged": None,
                      "efficiency_averaged": None, "resonance_hz": None, "resonance_damping": None, "rhp_zero_hz": None,
                      "efficiency_switched": None, "note": "the nominal point is not feasible (no operating point)"}


def test_results_read_back_to_the_json_they_were_read_from():
    """``from_dict`` then ``to_dict`` gives the same text (keys and their order), and the typed fields
    hold the file's values under their unit-suffixed names."""
    ok, failed = sweep.VariantResult.from_dict(OK_RESULT), sweep.VariantResult.from_dict(FAILED_RESULT)
    assert _json(ok.to_dict()) == _json(OK_RESULT) and _json(failed.to_dict()) == _json(FAILED_RESULT)
    m = ok.metrics
    assert (m.pid.worst_gain_margin_db, m.pid.slowest_crossover_hz, m.pid.gains.kp) == (18.36, 42.5, GAINS["kp"])
    assert m.pid.spec.mt_max == 1.3 and m.scenarios.requirements.pv_collapse_fraction == 0.7000000000000001
    steady, judged = m.scenarios.runs["paper-b"].segments
    assert steady.margins is None and judged.margins == {"settling": -0.25, "overshoot": 0.66}
    assert (m.nominal.resonance_hz, m.nominal.efficiency_switched, m.nominal.v_out_ripple_pp_V) == (226.82, 0.96918,
                                                                                                    0.1498)
    assert ok.falsify["pid"].cases_with_violation == 3 and ok.study_error.startswith("report step 'ann-improved'")
    # a violated scenario requirement: the variant finished but does not hold its requirements
    assert ok.ok and not ok.requirements_held
    assert sweep.VariantResult.from_dict({**OK_RESULT, "scenarios": {**OK_RESULT["scenarios"], "violations": {},
                                                                     "requirements_held": True}}).requirements_held
    assert failed.metrics is None and failed.falsify is None and not failed.ok and not failed.requirements_held
    nominal = sweep.NominalMetrics.from_dict(INFEASIBLE_NOMINAL)
    assert nominal.switched is None and nominal.efficiency_switched is None and nominal.i_L1_ripple_pp_A is None
    assert _json(nominal.to_dict()) == _json(INFEASIBLE_NOMINAL)
    # a frozen record: the results are values, not dicts to be edited on the way
    with pytest.raises(AttributeError):
        ok.status = "failed"


def test_comparison_is_written_from_the_results(tmp_path):
    """``write_outputs`` on two results (one finished, one failed) of a checked 2-point grid: the rows of
    ``sweep.json`` are the results with their swept values, and the table's cells are those numbers."""
    grid, out = _grid(tmp_path, GRID_2), tmp_path / "sweep"
    chk = sweep.check_sweep(sweep.SweepSpec(grid=grid, out=out, steps="full", fast=True))
    out.mkdir()
    record = sweep.SweepRecord(grid=chk.grid, base_plant=plant_description(chk.base), base_converter_file=str(CONVERTER),
                               base_converter=chk.base.converter, steps="full", fast=True, requirements_file=None,
                               variants=tuple(v.name for v in chk.variants))
    results = {"Co-130uF": sweep.VariantResult.from_dict(OK_RESULT),
               "Co-260uF": sweep.VariantResult.from_dict(FAILED_RESULT)}
    md = sweep.write_outputs(out, record, chk, results, plot=False, status="running").read_text()
    rec = json.loads((out / "sweep.json").read_text())
    assert rec["status"] == "running" and rec["pending"] == [] and "elapsed_s" not in rec
    assert rec["variants"] == ["Co-130uF", "Co-260uF"] and rec["base_converter"] == chk.base.converter.to_dict()
    expected = [{**OK_RESULT, "values": {"Co": {"value": 130.0, "unit": "uF", "si": 130.0 * 1e-6}},
                 "requirements_held": False},
                {**FAILED_RESULT, "values": {"Co": {"value": 260.0, "unit": "uF", "si": 260.0 * 1e-6}},
                 "requirements_held": False}]
    assert _json(rec["rows"]) == _json(expected)
    assert ("| `Co-130uF` (study incomplete) | 130 | 0.003855 / 0.7503 | 52.9 | 18.4 | 1.212 | met | 64.3 (paper-b #2) "
            "| 1.70 | violated: settling x1 (worst paper-b #2) | 96.92 | 0.150 | no |") in md
    assert "| `Co-260uF` (base) | 260 | failed: report step 'pid' failed (test) |" + "  |" * 9 + " no |" in md
    assert "| `Co-130uF` | 96.92 | 96.92 | 0.216 | 226.8 (0.035) | 3352 | 42.5 | 12 |" in md
    assert "| `Co-130uF` | pid | 20 | 3 | -0.250 |" in md
    assert "**Sweep running**: 2 of 2 variants finished" in md and "1 variant(s) failed" in md
    assert "Mt <= 1.3" in md and "device level `ideal`" in md


BAD_GRIDS = [
    ("unknown-parameter", "[grid]\nL4 = { values = [1.0], unit = \"mH\" }\n", r"unknown parameter 'L4'; allowed: L1, "),
    ("negative", "[grid]\nL1 = { values = [-1.0, 3.0], unit = \"mH\" }\n", r"L1 = -1 mH: .*out of range: it must be > 0"),
    ("f_sw", "[grid]\nf_sw_kHz = [30, 2000]\n", r"f_sw = 2000 kHz: .*allowed \[1000, 1e\+06\]"),
    ("d_max", "[grid]\nd_max = [0.8, 1.2]\n", r"d_max = 1.2: .*allowed \(0, 1\)"),
    ("envelope", "[grid]\nd_max = [0.5, 0.8]\n", r"variant d_max-0.5: d_max = 0.5 .*cannot reach v_ref_max .*allowed d_max"),
    ("too-many", "[grid]\nL1_mH = [1, 2, 3, 4]\nCo_uF = [100, 200, 300, 400, 500, 600, 700]\n",
     r"4 x 7 = 28 variants is too many: allowed at most 27"),
    ("unit", "[grid]\nL1 = { values = [1.0], unit = \"uF\" }\n", r"unit 'uF' is not convertible to 'H'"),
    ("no-unit", "[grid]\nL1 = [1e-3]\n", r"give the unit"),
    ("repeated", "[grid]\nL1_mH = [1, 1.0]\n", r"repeat"),
    ("no-grid", "[meta]\ndescription = \"x\"\n", r"missing table \[grid\]"),
    ("unknown-key", "[sweep]\nplants = \"default\"\n[grid]\nL1_mH = [1]\n", r"\[sweep\]: unknown key\(s\) plants"),
    ("unknown-plant", "[sweep]\nplant = \"nope\"\n[grid]\nL1_mH = [1]\n", r"\[sweep\]: unknown plant 'nope'"),
]


@pytest.mark.parametrize("name,text,pattern", BAD_GRIDS, ids=[b[0] for b in BAD_GRIDS])
def test_bad_grid_is_refused_before_anything_is_written(name, text, pattern, tmp_path, capsys):
    out = tmp_path / "sweep"
    t0 = time.perf_counter()
    rc, _out, err = _sweep(["--converter-grid", str(_grid(tmp_path, text)), "--out", str(out)], capsys)
    assert rc == 2, err
    assert err.startswith("workbench: error: ") and err.count("\n") == 1, err
    assert re.search(pattern, err), err
    assert not out.exists()
    assert time.perf_counter() - t0 < 20


@pytest.mark.skipif(REPO is None, reason="an installed package without its source checkout (reports/): run the tests from a clone")
@pytest.mark.parametrize("where", ["workbench/data/sweep-x", "reports/sweep-x", "."])
def test_output_inside_the_repository_is_refused(where, tmp_path, capsys):
    target = REPO / where
    existed = target.exists()
    rc, _out, err = _sweep(["--converter-grid", str(_grid(tmp_path, GRID_2)), "--out", str(target)], capsys)
    assert rc == 2 and err.count("\n") == 1, err
    assert re.search(r"is inside|holds", err), err
    assert target.exists() == existed


def test_other_output_folders_and_options_are_refused(tmp_path, capsys):
    grid = _grid(tmp_path, GRID_2)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    (tmp_path / "file.txt").write_text("a file")
    rc, _out, err = _sweep(["--converter-grid", str(grid), "--out", str(busy)], capsys)
    assert rc == 2 and "is not the folder of an earlier sweep (no readable sweep.json)" in err, err
    (busy / "sweep.json").write_text("{}")
    rc, _out, err = _sweep(["--converter-grid", str(grid), "--out", str(busy)], capsys)
    assert rc == 2 and "not the folder of an earlier sweep" in err, err
    assert sorted(p.name for p in busy.iterdir()) == ["notes.txt", "sweep.json"]
    rc, _out, err = _sweep(["--converter-grid", str(grid), "--out", str(tmp_path / "file.txt" / "x")], capsys)
    assert rc == 2, err
    for args, pattern in ((["--steps", "all"], r"--steps 'all' is unknown; allowed: pid, full"),
                          (["--workers", "0"], r"--workers 0 is out of range"),
                          (["--requirements", str(tmp_path / "none.toml")], r"not found")):
        rc, _out, err = _sweep(["--converter-grid", str(grid), "--out", str(tmp_path / "new"), *args], capsys)
        assert rc == 2 and re.search(pattern, err), err
        assert not (tmp_path / "new").exists()
    rc, _out, err = _sweep(["--converter-grid", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "new")], capsys)
    assert rc == 2 and "grid file not found" in err, err


@pytest.mark.skipif(REPO is None, reason="an installed package without its source checkout (reports/): run the tests from a clone")
@pytest.mark.parametrize("study_fails", [None, "pid", "ann-improved"])
def test_full_steps_run_the_study_of_each_variant(study_fails, tmp_path, capsys, monkeypatch):
    """The ``full`` steps give the report pipeline the variant's study (checked here without running it),
    then read that study's PID, also when a step after the PID's failed; an error is recorded in the
    variant's row, not raised."""
    import workbench.pipeline.run as pipeline

    seen = {}

    def fake_report(cfg):
        seen["cfg"] = cfg
        for f in (Path(cfg.designs) / "pid_gains.json", Path(cfg.out) / "pid" / "margins.json"):
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_text("{}")
        if study_fails:
            raise WorkbenchError(f"report step '{study_fails}' failed (designs/x.py exited 2)")
        return Path(cfg.out) / "report.md"

    def fake_metrics(plant, gains, margins, requirements):
        seen.update(plant=plant, gains=gains, margins=margins)
        raise WorkbenchError("no PID here (test)")

    monkeypatch.setattr(pipeline, "run_report", fake_report)
    monkeypatch.setattr(sweep_variant, "variant_metrics", fake_metrics)  # where run_variant looks it up
    out = tmp_path / "sweep"
    rc, _out, err = _sweep(["--converter-grid", str(_grid(tmp_path, "[grid]\nCo_uF = [200]\n")), "--out", str(out),
                            "--steps", "full", "--fast"], capsys)
    assert rc == 0, err
    folder = out / "variants" / "Co-200uF"
    cfg = seen["cfg"]
    assert Path(cfg.out) == folder and Path(cfg.designs) == folder / "designs" and cfg.fast
    assert Path(cfg.plant) == folder / "plant" / "default.toml" and "ann-improved" in cfg.controllers
    row = json.loads((out / "sweep.json").read_text())["rows"][0]
    assert row["status"] == "failed" and row["steps"] == "full"
    if study_fails == "pid":  # no PID to compare
        assert "plant" not in seen and row["error"].startswith("report step 'pid' failed")
        return
    assert seen["plant"].converter.Co == pytest.approx(200e-6)
    assert (seen["gains"], seen["margins"]) == (folder / "designs" / "pid_gains.json", folder / "pid" / "margins.json")
    assert row["error"] == "no PID here (test)"
    assert "failed: no PID here (test)" in (out / "sweep.md").read_text()
    assert (row.get("study_error") is not None) == (study_fails is not None)


def test_unreachable_scheduler_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "sweep"
    rc, _out, err = _sweep(["--converter-grid", str(_grid(tmp_path, GRID_2)), "--out", str(out),
                            "--scheduler", "tcp://127.0.0.1:9"], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "scheduler tcp://127.0.0.1:9 is unreachable" in err
    assert not out.exists()


@pytest.mark.slow
def test_variants_run_on_a_dask_cluster(tmp_path, capsys):
    """A one-point grid run on a Dask ``LocalCluster``: the variant runs in the cluster's worker
    process (not here), and its row holds the numbers of the files it wrote there."""
    import os

    from dask import distributed

    grid, out = _grid(tmp_path, "[grid]\nCo_uF = [200]\n"), tmp_path / "dask"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        with distributed.Client(cl.scheduler_address) as client:
            worker_pids = set(client.run(os.getpid).values())
        rc, _out, err = _sweep(["--converter-grid", str(grid), "--out", str(out), "--fast",
                                "--scheduler", cl.scheduler_address], capsys)
    assert rc == 0, err
    assert f"on the Dask cluster at {cl.scheduler_address}" in err
    rec = json.loads((out / "sweep.json").read_text())
    row = rec["rows"][0]
    assert rec["status"] == "done" and row["status"] == "ok", row.get("error")
    assert row["ran_on"]["process"] in worker_pids and row["ran_on"]["process"] != os.getpid()
    folder = out / "variants" / "Co-200uF"
    margins = json.loads((folder / "sweep" / "pid_margins.json").read_text())
    assert row["pid"]["worst_phase_margin_deg"] == pytest.approx(margins["pid"]["worst"]["worst_phase_margin_deg"])
    assert json.loads((folder / "sweep" / "result.json").read_text())["ran_on"] == row["ran_on"]
    assert load_plant(str(folder / "plant" / "default.toml")).converter.Co == pytest.approx(200e-6)
