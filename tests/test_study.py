"""``workbench study``: the whole pipeline for the user's own plant, written under its folder only.

The bad inputs fail before any work with one line and exit 2, nothing written; a fast study of a
different converter redesigns the PID for it (margins within the spec on that plant), stamps its
designs with that plant's fingerprint and leaves the repository as it was.
"""

from __future__ import annotations

import json
import re
import subprocess
import time
from pathlib import Path

import pytest

from workbench.cli.main import main
from workbench.core.paths import checkout_root, designs_dir
from workbench.model.fingerprint import plant_fingerprint
from workbench.model.plant import load_plant

REPO = checkout_root()
CONVERTER = designs_dir().parent / "models" / "converters" / "hgbc_paper.toml"
LOAD = designs_dir().parent / "models" / "loads" / "paper_default.toml"

pytestmark = pytest.mark.skipif(REPO is None, reason="an installed package without its source checkout (reports/): run the tests from a clone")


def _edit(text: str, key: str, value: float) -> str:
    """Replace ``key = { value = X`` in a model file's text (the key must be there)."""
    new, n = re.subn(rf"^({re.escape(key)}\s*=\s*{{\s*value\s*=\s*)[-0-9.eE+]+", rf"\g<1>{value!r}", text, flags=re.M)
    assert n == 1, key
    return new


def _converter(tmp_path, name="my_conv", **values) -> Path:
    text = CONVERTER.read_text()
    for k, v in values.items():
        text = _edit(text, k, v)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def _study(args, capsys):
    rc = main(["study", *args])
    err = capsys.readouterr().err
    return rc, err


def _git_status() -> str:
    return subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=REPO, capture_output=True,
                          text=True, check=True).stdout


def _tree(path: Path) -> set:
    return {p.relative_to(path) for p in path.rglob("*")} if path.exists() else set()


def _refused(args, capsys, out: Path | None, pattern: str) -> None:
    """The study refuses ``args`` with one line matching ``pattern``, quickly, and writes nothing under
    ``out`` (None: nothing in the repository, by ``git status``)."""
    before = _tree(out) if out is not None else _git_status()
    t0 = time.perf_counter()
    rc, err = _study(args, capsys)
    assert rc == 2, err
    assert err.startswith("workbench: error: ") and err.count("\n") == 1, err
    assert re.search(pattern, err), err
    assert (_tree(out) if out is not None else _git_status()) == before  # nothing written
    assert time.perf_counter() - t0 < 30  # refused before the work (the design steps take minutes)


@pytest.mark.parametrize("where", ["reports/study-x", "workbench/data/study-x", "."])
def test_output_inside_the_repository_is_refused(where, capsys):
    out = REPO / where
    _refused(["--out", str(out), "--fast"], capsys, None, r"is inside|holds")
    assert not (REPO / where).exists() or where == "."


def test_envelope_without_a_feasible_point_is_refused(tmp_path, capsys):
    text = LOAD.read_text()
    for k, v in (("irradiance_min", 200.0), ("irradiance_max", 300.0), ("v_ref_min", 380.0), ("v_ref_max", 400.0)):
        text = _edit(text, k, v)
    (tmp_path / "dim.toml").write_text(text)
    out = tmp_path / "study"
    _refused(["--load-file", str(tmp_path / "dim.toml"), "--out", str(out), "--fast"], capsys, out,
             r"envelope of load dim .* has no feasible operating point")
    assert not out.exists()


def test_duty_limit_below_the_envelope_is_refused(tmp_path, capsys):
    conv = _converter(tmp_path, "short", d_max=0.5)
    out = tmp_path / "study"
    _refused(["--converter", str(conv), "--out", str(out), "--fast"], capsys, out,
             r"d_max = 0.5 of converter short cannot reach v_ref_max = 300 V .*allowed d_max \[0\.\d+, 1\)")
    assert not out.exists()


def test_output_that_is_not_a_study_of_this_plant_is_refused(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("x")
    _refused(["--out", str(f), "--fast"], capsys, tmp_path, r"it is a file")
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    _refused(["--out", str(other), "--fast"], capsys, other, r"not the folder of an earlier study")
    # a study folder of another plant (its study.json records another fingerprint)
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "study.json").write_text(json.dumps({"plant_fingerprint": plant_fingerprint(load_plant()),
                                                    "plant_description": "default"}))
    conv = _converter(tmp_path, L1=4e0)
    _refused(["--converter", str(conv), "--out", str(earlier), "--fast"], capsys, earlier,
             r"holds a study of another plant")


def test_empty_plant_part_names_are_refused(tmp_path, capsys):
    out = tmp_path / "study"
    _refused(["--load-file", "", "--out", str(out), "--fast"], capsys, out, r"--load-file '' is empty")
    _refused(["--load", "445", "--out", str(out), "--fast"], capsys, out, r"--load is a load resistance .*--load-file")
    _refused(["--workers", "0", "--out", str(out), "--fast"], capsys, out, r"--workers 0 is out of range")
    _refused(["--scheduler", "tcp://127.0.0.1:9", "--out", str(out), "--fast"], capsys, out,
             r"scheduler tcp://127.0.0.1:9 is unreachable")


@pytest.mark.slow
def test_fast_study_of_another_converter(tmp_path, capsys):
    """A fast study of a converter with other inductances, output capacitor and switching frequency."""
    conv = _converter(tmp_path, L1=4.0, L2=4.0, L3=4.0, Co=330.0, f_sw=25.0)  # mH, uF, kHz as in the file
    plant = load_plant("default", converter=str(conv))
    fp = plant_fingerprint(plant)
    assert fp != plant_fingerprint(load_plant())
    status = _git_status()
    shipped_mtimes = {p: p.stat().st_mtime_ns for p in list(designs_dir().rglob("*")) + list((REPO / "reports").rglob("*"))}
    out = tmp_path / "study"
    t0 = time.perf_counter()
    rc, err = _study(["--converter", str(conv), "--out", str(out), "--fast"], capsys)
    elapsed = time.perf_counter() - t0
    assert rc == 0, err[-3000:]
    print(f"fast study: {elapsed:.0f} s")
    assert (out / "report.md").exists()
    assert _git_status() == status  # nothing in the repository changed
    assert {p: p.stat().st_mtime_ns for p in shipped_mtimes} == shipped_mtimes
    # the designs carry the new plant's fingerprint
    for f in ("pid_gains.json", "dataset/manifest.json"):
        assert json.loads((out / "designs" / f).read_text())["plant_fingerprint"] == fp, f
    for f in ("ann_weights.json", "ann_improved.json", "ann_memory.json"):
        assert json.loads((out / "designs" / f).read_text())["payload"]["meta"]["plant_fingerprint"] == fp, f
    # the PID was redesigned for it: other gains than the shipped ones, and its margins hold on this plant
    mine = json.loads((out / "designs" / "pid_gains.json").read_text())
    shipped = json.loads((designs_dir() / "pid_gains.json").read_text())
    kp, kp0 = mine["pid"]["gains"]["kp"], shipped["pid"]["gains"]["kp"]
    ki, ki0 = mine["pid"]["gains"]["ki"], shipped["pid"]["gains"]["ki"]
    assert abs(kp - kp0) > 1e-3 * abs(kp0) or abs(ki - ki0) > 1e-3 * abs(ki0)
    margins = json.loads((out / "pid" / "margins.json").read_text())
    assert margins["pid"]["gains"]["kp"] == pytest.approx(kp, rel=1e-12)  # the margins are of these gains
    spec = margins["spec"]["margins"]
    for worst in (margins["pid"]["worst"], margins["pid"]["validation_worst"]):
        assert worst["worst_phase_margin_deg"] >= spec["pm_min_deg"] - 1e-3
        assert worst["worst_gain_margin_db"] >= spec["gm_min_db"] - 1e-3
        assert worst["worst_ms"] <= spec["ms_max"] + 1e-3
        assert worst["worst_mt"] <= spec["mt_max"] + 1e-3
    # ... on this plant: recomputed here, the study's gains on the study's converter over its validation grid
    from workbench.controllers.pid import PIDGains, pid_feedback_tf
    from workbench.tuning.margin_table import envelope_grid, margin_table
    from workbench.tuning.pid_design import load_spec

    sp = load_spec(out / "designs" / "pid_spec.toml")
    g = mine["pid"]["gains"]
    gains = PIDGains(kp=g["kp"], ki=g["ki"], kd=g["kd"], tf_s=g["tf_s"], b=g["b"], periods_per_sample=sp.periods_per_sample)
    grid = envelope_grid(plant, sp.validation_irradiances, sp.validation_v_refs, sp.validation_load_factors)
    table = margin_table(grid, pid_feedback_tf(gains, sp.periods_per_sample / plant.converter.f_sw),
                         f_sw_hz=plant.converter.f_sw, periods_per_sample=sp.periods_per_sample,
                         delay_periods=sp.delay_periods)
    assert table.rows and table.violations(sp.margins) == []
    # the scenario runs and the searches used the study's designs, on the study's plant
    for scn in ("paper-a", "paper-b", "paper-c", "paper-d"):
        for c in ("pid", "baseline-pid", "ann", "ann-improved"):
            assert (out / "scenarios" / scn / c / "metrics.json").exists(), (scn, c)
    for c in ("pid", "ann-improved"):
        assert json.loads((out / "falsify" / c / "summary.json").read_text())["cases"] >= 1
    # a second run reuses every step (and refuses nothing: the folder is a study of this plant)
    t1 = time.perf_counter()
    rc, err = _study(["--converter", str(conv), "--out", str(out), "--fast"], capsys)
    assert rc == 0, err[-3000:]
    assert "running" not in err and "simulated in" not in err
    assert time.perf_counter() - t1 < elapsed


def test_plan_and_spec_follow_the_plant_envelope(tmp_path):
    """The study's dataset plan and PID grid are the shipped ones mapped onto the plant's envelope."""
    import tomllib

    from workbench.dataset.plan import load_plan
    from workbench.pipeline.study_inputs import plan_for_plant, spec_for_plant, write_plant_files
    from workbench.tuning.pid_design import load_spec

    text = LOAD.read_text()
    for k, v in (("irradiance_min", 300.0), ("irradiance_max", 900.0), ("v_ref_min", 100.0), ("v_ref_max", 200.0)):
        text = _edit(text, k, v)
    (tmp_path / "narrow.toml").write_text(text)
    plant_file = write_plant_files(tmp_path / "plant", "default", load=str(tmp_path / "narrow.toml"))
    plant = load_plant(plant_file)
    assert plant_fingerprint(plant) == plant_fingerprint(load_plant("default", load=str(tmp_path / "narrow.toml")))
    plan = load_plan(str(plan_for_plant("default", plant_file, plant, tmp_path / "plan.toml")))  # validated
    assert Path(plan.plant_name) == plant_file
    groups = {g.name: dict(g.params) for g in plan.groups}
    assert groups["startup"]["v_ref"] == (100.0, 200.0)  # 150-300 V of the default envelope
    assert groups["vref_up"]["irradiance"] == (300.0, 900.0)
    lo, hi = groups["vref_up"]["v_ref_delta"]
    assert (lo, hi) == (pytest.approx(10.0 * 100 / 150), pytest.approx(80.0 * 100 / 150))
    shipped = tomllib.loads((designs_dir() / "dataset_plan_default.toml").read_text())
    assert [g["count"] for g in shipped["groups"]] == [g.count for g in plan.groups]
    spec = load_spec(spec_for_plant(plant, tmp_path / "spec.toml"))
    assert min(spec.irradiances) == 300.0 and max(spec.irradiances) == 900.0
    assert min(spec.v_refs) == 100.0 and max(spec.v_refs) == 200.0
    assert spec.margins == load_spec(designs_dir() / "pid_spec.toml").margins
    fast = load_spec(spec_for_plant(plant, tmp_path / "fast.toml", fast=True))
    assert len(fast.irradiances) == 2 and len(fast.v_refs) == 2 and fast.derivative_filter_samples == (1.0,)
    # an unchanged envelope gives the shipped values back
    same = load_plant(write_plant_files(tmp_path / "same", "default"))
    plan0 = load_plan(str(plan_for_plant("default", tmp_path / "same" / "default.toml", same, tmp_path / "p0.toml")))
    assert [g.params for g in plan0.groups] == [g.params for g in load_plan("default").groups]


def test_an_earlier_study_of_the_same_plant_and_an_empty_folder_are_taken(tmp_path):
    from workbench.pipeline.study import StudySpec, check_study

    conv = _converter(tmp_path, Co=330.0)
    plant = load_plant("default", converter=str(conv))
    earlier = tmp_path / "earlier"
    (earlier / "designs").mkdir(parents=True)
    (earlier / "report.md").write_text("an earlier run")
    (earlier / "study.json").write_text(json.dumps({"plant_fingerprint": plant_fingerprint(plant)}))
    assert check_study(StudySpec(out=earlier, converter=str(conv)), plant) == earlier.resolve()
    (tmp_path / "empty").mkdir()
    assert check_study(StudySpec(out=tmp_path / "empty"), load_plant()) == (tmp_path / "empty").resolve()


def test_toml_writer_round_trips_and_refuses_what_toml_cannot_hold():
    import tomllib

    from workbench.core.errors import ParameterError
    from workbench.core.tomlwrite import dumps

    doc = {"top": 1, "meta": {"name": "x \"quoted\" é", "flag": True},
           "plan": {"seed": 7, "split": {"train": 0.6, "val": 0.2}, "r": [0.1, 2.5e-7]},
           "groups": [{"name": "a", "v": [150.0, 300.0]}, {"name": "b", "count": 2}]}
    assert tomllib.loads(dumps(doc, header="two\nlines")) == doc
    with pytest.raises(ParameterError, match=r"plan.r = nan cannot be written"):
        dumps({"plan": {"r": float("nan")}})
    with pytest.raises(ParameterError, match=r"of type NoneType"):
        dumps({"plan": {"r": None}})
