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

from workbench.cli.main import main
from workbench.core.errors import WorkbenchError
from workbench.core.paths import checkout_root, designs_dir
from workbench.model.fingerprint import plant_fingerprint
from workbench.model.plant import load_converter, load_plant
from workbench.sweep import run as sweep_mod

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
    for name, co in (("Co-130uF", 130e-6), ("Co-260uF", 260e-6)):
        r, folder = rows[name], out / "variants" / name
        assert r["status"] == "ok", r["error"]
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
    grid = sweep_mod.load_grid(_grid(tmp_path, "[grid]\nL1 = { values = [1.5, 3.0], unit = \"mH\" }\n"
                                               "Co_uF = [130, 260]\nd_max = [0.75, 0.8]\n"))
    assert [(p.name, p.unit, p.values) for p in grid.parameters] == [
        ("L1", "mH", (1.5, 3.0)), ("Co", "uF", (130.0, 260.0)), ("d_max", "1", (0.75, 0.8))]
    assert grid.parameters[0].si == pytest.approx((1.5e-3, 3.0e-3), rel=1e-15)
    variants = grid.variants()
    assert len(variants) == 8 and variants[0].name == "L1-1.5mH_Co-130uF_d_max-0.75"
    assert variants[-1].values == pytest.approx({"L1": 3.0e-3, "Co": 260e-6, "d_max": 0.8}, rel=1e-15)
    base = load_converter()
    path = tmp_path / f"{variants[1].name}.toml"
    path.write_text(sweep_mod.converter_text(CONVERTER, variants[1], grid))
    conv = load_converter(str(path))
    assert (conv.L1, conv.Co, conv.d_max) == (variants[1].values["L1"], variants[1].values["Co"], 0.8)
    assert conv.to_dict() | {"name": ""} == base.to_dict() | {"L1": conv.L1, "Co": conv.Co, "name": ""}
    assert conv.name == variants[1].name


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
    monkeypatch.setattr(sweep_mod, "variant_metrics", fake_metrics)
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
