"""Wrong results with exit 0, made right: one meaning per scenario file for every closed-loop engine,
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
    firsts = {"switched": (sw.v_out_V[0], sw.duty[0]), "averaged": (av.v_out_V[0], av.duty[0]),
              "cosim": (co.v_out_V[0], co.duty[0]), "sil": (sil.v_out_V[0], sil.duty[0])}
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
    assert abs(sw.v_out_V[1] - av.v_out_V[1]) < 1.0  # both charging from 0 V, not one of them at a steady state


# ---- items 3 and 11: an export edited after export-c is refused, one line naming the file ---------

def _run(argv, capsys):
    from workbench.cli.main import main

    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    cap = capsys.readouterr()
    return code, cap.err


def _one_line(code, err, pattern):
    import re

    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert re.search(pattern, lines[0]), lines[0]
    return lines[0]


def _reseal(folder, files=True):
    """Recompute the hashes an edit broke (a user who edits the manifest deliberately): the C
    files' and the manifest's."""
    import hashlib
    import json

    from workbench.export.emit import manifest_digest

    man = json.loads((folder / "manifest.json").read_text())
    if files:
        man["file_sha256"] = {f: hashlib.sha256((folder / f).read_bytes()).hexdigest() for f in man.get("files", [])}
    man["sha256"] = manifest_digest(man)
    (folder / "manifest.json").write_text(json.dumps(man, indent=1))


@pytest.fixture(scope="module")
def float_export(plant, tmp_path_factory):
    from workbench.export.emit import export_c

    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    return export_c("pid", plant, tmp_path_factory.mktemp("expf") / "pidf", precision="float")


def _edited(src, tmp_path, edit, reseal):
    import json

    d = tmp_path / "edited"
    shutil.copytree(src, d)
    man = json.loads((d / "manifest.json").read_text())
    edit(d, man)
    (d / "manifest.json").write_text(json.dumps(man, indent=1))
    if reseal:
        _reseal(d)
    return d


def _kp100(d, man):
    import re

    text = (d / "pid.h").read_text()
    kp = re.search(r"#define PID_KP (\S+)", text).group(1)
    (d / "pid.h").write_text(text.replace(f"#define PID_KP {kp}", f"#define PID_KP {float(kp) * 100!r}"))


EDITS = {  # name: (edit of the folder and its manifest, what the one line says)
    "precision": (lambda d, m: m.update(precision="double"), r"precision = 'double', but .*pidf?\.h declares pid_real_t as float"),
    "measurement order": (lambda d, m: m["api"].update(measurement=m["api"]["measurement"][::-1]),
                          r"api\.measurement = .*in this order"),
    "initial duty": (lambda d, m: m.update(initial_duty=0.3), r"initial_duty = 0\.3 .*defines PID_INITIAL_DUTY as"),
    "prefix deleted": (lambda d, m: m.pop("prefix"), r"manifest\.json: missing key 'prefix'"),
    "api deleted": (lambda d, m: m.pop("api"), r"manifest\.json: missing key 'api'"),
}


@needs_gcc
@pytest.mark.parametrize("what", sorted(EDITS))
def test_an_edited_manifest_is_refused_by_verify(what, float_export, steady_file, tmp_path, capsys):
    edit, pattern = EDITS[what]
    out = tmp_path / "out"
    # as edited: the manifest's own SHA-256 no longer matches
    d = _edited(float_export, tmp_path, edit, reseal=False)
    code, err = _run(["verify", "--scenario", steady_file, "--controller", f"c:{d}", "--out", out], capsys)
    _one_line(code, err, rf"{d}/manifest\.json fails its SHA-256 \(edited after the export\)")
    # with the hashes recomputed: the manifest against the export's header
    shutil.rmtree(d)
    d = _edited(float_export, tmp_path, edit, reseal=True)
    code, err = _run(["verify", "--scenario", steady_file, "--controller", f"c:{d}", "--out", out], capsys)
    _one_line(code, err, pattern)
    assert not out.exists()


@needs_gcc
def test_edited_c_is_refused_everywhere_it_is_loaded(plant, pid_export, steady_file, tmp_path, capsys):
    """``KP`` x100 in the header: refused by verify, falsify and the SIL's CController, as a gains
    file with kp x100 is (a sealed export runs)."""
    from workbench.core.errors import DatasetMismatch
    from workbench.export.sil import CController

    d = _edited(pid_export, tmp_path, _kp100, reseal=False)
    for argv in (["verify", "--scenario", steady_file, "--controller", f"c:{d}", "--out", tmp_path / "v"],
                 ["falsify", "--controller", f"c:{d}", "--budget", "1", "--out", tmp_path / "f"]):
        code, err = _run(argv, capsys)
        _one_line(code, err, rf"{d}/pid\.h fails its SHA-256 recorded in {d}/manifest\.json")
    assert not (tmp_path / "v").exists() and not (tmp_path / "f").exists()
    with pytest.raises(DatasetMismatch, match=r"pid\.h fails its SHA-256"):
        CController(d, plant)
    _reseal(d, files=False)  # the manifest resealed, the C files' hashes left: still the C file named
    with pytest.raises(DatasetMismatch, match=r"pid\.h fails its SHA-256"):
        CController(d, plant)
    c = CController(pid_export, plant)  # the export as written loads
    assert c.manifest["sha256"] and c.precision == "double"


# ---- item 2: a search of c:DIR is tied to the export's content --------------------------------------

@needs_gcc
def test_a_search_of_a_c_export_is_not_resumed_after_a_re_export(plant, tmp_path, capsys):
    """Search ``c:DIR`` holding a ``pid`` export, re-export ``baseline-pid`` into DIR, search again:
    refused (another design), not "0 run now" on the old export's results."""
    import json

    from workbench.export.emit import export_c
    from workbench.study.falsify import identity
    from workbench.study.requirements import load_requirements

    cx, out = tmp_path / "cx", tmp_path / "search"
    export_c("pid", plant, cx)
    req = load_requirements(None)
    first = identity(plant, f"c:{cx}", None, req)
    assert set(first["design_files"]) == {"manifest.json", "pid.h", "pid.c"}
    code, err = _run(["falsify", "--controller", f"c:{cx}", "--budget", "1", "--out", out], capsys)
    assert code == 0, err
    assert json.loads((out / "identity.json").read_text())["design_files"] == first["design_files"]
    export_c("pid", plant, cx, precision="float")  # the same folder and file names, another export
    assert identity(plant, f"c:{cx}", None, req)["design_files"] != first["design_files"]
    shutil.rmtree(cx)
    export_c("baseline-pid", plant, cx)  # the same folder, another controller
    assert identity(plant, f"c:{cx}", None, req)["design_files"] != first["design_files"]
    code, err = _run(["falsify", "--controller", f"c:{cx}", "--budget", "2", "--out", out], capsys)
    _one_line(code, err, r"holds a search of another plant, controller design or requirements")
    assert len((out / "cases.jsonl").read_text().splitlines()) == 1  # the old results are left as they were


# ---- item 11: a malformed record of cases.jsonl is run again, as a damaged line is ------------------

def test_a_search_resumes_over_malformed_records(tmp_path, capsys):
    import json

    out = tmp_path / "s"
    code, err = _run(["falsify", "--controller", "pi", "--budget", "2", "--out", out], capsys)
    assert code == 0, err
    lines = (out / "cases.jsonl").read_text().splitlines()
    assert len(lines) == 2
    good = [json.loads(x) for x in lines]
    bad = [dict(good[0], margins=[1, 2]), dict(good[1], worst="abc")]
    (out / "cases.jsonl").write_text("".join(json.dumps(r) + "\n" for r in bad))
    code, err = _run(["falsify", "--controller", "pi", "--budget", "2", "--out", out, "--quiet"], capsys)
    assert code == 0 and "Traceback" not in err, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cases"] == 2 and summary["ran_in_this_call"] == 2  # both run again
    again = [json.loads(x) for x in (out / "cases.jsonl").read_text().splitlines()[2:]]
    assert {r["key"] for r in again} == {r["key"] for r in good}
    assert [r["margins"] for r in sorted(again, key=lambda r: r["key"])] == \
        [r["margins"] for r in sorted(good, key=lambda r: r["key"])]  # the same cases, the same margins


@pytest.mark.parametrize("change", [
    {"margins": [1, 2]}, {"worst": "abc"}, {"worst": float("nan")}, {"margins": {"settling": "x"}},
    {"margins": {"no-such-requirement": 0.1}}, {"detail": []}, {"detail": {"settling": 3}}, {"segments": {}},
    {"wall_s": None}, {"wall_s": True}, {"error": 3}, {"case": "abc"}, {"case": {"start": "steady"}},
    {"key": 5}, {"key": "0123456789abcdef"},
])
def test_a_record_of_another_shape_is_not_taken(tmp_path, change):
    import json

    from workbench.study.cases import Case
    from workbench.study.falsify import _load_store

    case = Case(25.0, "steady", 800.0, 240.0, 1.0, ())
    rec = {"key": case.key(), "case": case.to_dict(), "error": None, "margins": {"settling": 0.5, "overshoot": None},
           "worst": 0.5, "detail": {"settling": {"segment": 1}}, "segments": [], "wall_s": 0.3}
    p = tmp_path / "cases.jsonl"
    p.write_text(json.dumps(rec) + "\n")
    assert list(_load_store(p)) == [case.key()]  # the record as written is taken
    p.write_text(json.dumps(dict(rec, **change)) + "\n")
    assert _load_store(p) == {}


# ---- item 5: train-ann refuses dataset values the plant cannot produce -------------------------------

def _edited_dataset(tmp_path, column, value):
    """A copy of the shipped dataset with one value of ``column`` replaced, every hash recomputed
    (the bytes' SHA-256 and the values' identity), so only the values can tell."""
    import json

    from workbench.core.paths import designs_dir
    from workbench.dataset.generate import ARRAYS, _sha256, load_dataset
    from workbench.dataset.identity import values_identity

    src = load_dataset(designs_dir() / "dataset")
    d = tmp_path / "D"
    d.mkdir()
    arrays = {k: np.array(v, copy=True) for k, v in src.arrays.items()}
    arrays[column][len(arrays[column]) // 2] = value
    with open(d / "dataset.npz", "wb") as fh:
        np.savez(fh, **arrays)
    man = json.loads((designs_dir() / "dataset" / "manifest.json").read_text())
    man["sha256"] = _sha256(d / "dataset.npz")
    man["identity"]["sha256"] = values_identity(arrays, ARRAYS)
    (d / "manifest.json").write_text(json.dumps(man))
    got = load_dataset(d).arrays[column][len(arrays[column]) // 2]  # it loads: its hashes agree
    assert got == value or (np.isnan(got) and np.isnan(value))
    return d


@pytest.mark.parametrize("column, value, allowed", [
    ("duty", 1e30, r"\[0, 0\.8\] \(the converter's duty limits"),
    ("duty", -0.1, r"\[0, 0\.8\] \("),
    ("duty_prev", 0.85, r"\[0, 0\.8\] \("),
    ("v_out", 1e30, r"\[0, 400\.0004\] V"),
    ("v_pv", 60.0, r"\[0, 47\.\d+\] V \(0 to the module's open-circuit voltage"),
    ("irradiance", np.nan, r"\[0, 1500\] W/m2"),
    ("R_load", 0.0, r"\(0, inf\] ohm"),
])
def test_train_ann_refuses_values_outside_the_plant(column, value, allowed, tmp_path, capsys):
    d = _edited_dataset(tmp_path, column, value)
    code, err = _run(["train-ann", "--dataset", d, "--out", tmp_path / "w.json", "--epochs", "1"], capsys)
    _one_line(code, err, rf"D: column {column} spans \[.*\].*; allowed {allowed}")
    assert not (tmp_path / "w.json").exists()


def test_an_error_column_that_is_not_v_ref_minus_v_out_is_refused(tmp_path, capsys):
    d = _edited_dataset(tmp_path, "e", 12.0)
    code, err = _run(["train-ann", "--dataset", d, "--out", tmp_path / "w.json", "--epochs", "1"], capsys)
    _one_line(code, err, r"column e differs from v_ref - v_out by up to \d")


def test_the_shipped_dataset_is_within_the_plant(plant):
    from workbench.ann.workflow import check_dataset_values
    from workbench.core.paths import designs_dir
    from workbench.dataset.generate import load_dataset

    check_dataset_values(load_dataset(designs_dir() / "dataset"), plant)


# ---- item 7: no lock left by an interrupted run; a dead run's lock blocks nothing --------------------

_HOLD = ("import sys, time\nfrom workbench.core.lock import folder_lock\n"
         "with folder_lock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(600)\n")


def _holder(folder):
    """A process holding the lock of ``folder`` (it prints once it holds it)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", _HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_the_lock_file_goes_with_the_lock(tmp_path):
    from workbench.core.lock import LOCK_FILE, folder_lock

    with folder_lock(tmp_path) as path:
        assert path == tmp_path / LOCK_FILE and path.read_text() == f"{__import__('os').getpid()}\n"
    assert not (tmp_path / LOCK_FILE).exists()
    with pytest.raises(KeyboardInterrupt), folder_lock(tmp_path):
        raise KeyboardInterrupt
    assert not (tmp_path / LOCK_FILE).exists()


def test_a_killed_holder_blocks_nothing(tmp_path):
    """SIGKILL leaves the lock file with the dead process's id: the lock is free, and
    clear_stale_lock removes the file; a live holder's lock is neither taken nor removed."""
    import os
    import signal

    from workbench.core.errors import OutputError
    from workbench.core.lock import LOCK_FILE, clear_stale_lock, folder_lock

    live = _holder(tmp_path)
    try:
        with pytest.raises(OutputError, match=rf"another run \(process {live.pid}\) is writing it"):
            with folder_lock(tmp_path):
                pass
        assert not clear_stale_lock(tmp_path) and (tmp_path / LOCK_FILE).exists()
    finally:
        live.send_signal(signal.SIGKILL)
        live.wait()
    assert (tmp_path / LOCK_FILE).read_text() == f"{live.pid}\n"  # left by the killed run
    with folder_lock(tmp_path):
        assert (tmp_path / LOCK_FILE).read_text() == f"{os.getpid()}\n"
    assert not (tmp_path / LOCK_FILE).exists()
    dead = _holder(tmp_path)
    dead.send_signal(signal.SIGKILL)
    dead.wait()
    assert clear_stale_lock(tmp_path) and not (tmp_path / LOCK_FILE).exists()
    (tmp_path / LOCK_FILE).write_text("not a process id\n")  # not a lock file of ours: left alone
    assert not clear_stale_lock(tmp_path) and (tmp_path / LOCK_FILE).exists()


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_an_interrupted_dataset_generation_leaves_no_lock(sig, tmp_path):
    """``workbench dataset`` into an existing folder, interrupted while its workers solve: one line, no
    lock (the folder is not one it created, so it stays)."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "D"
    out.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "workbench", "dataset", "--plan", "smoke", "--out", str(out),
                             "--workers", "2", "--no-cache"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / ".lock").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None and (out / ".lock").exists(), "the generation ended before it locked its folder"
    time.sleep(0.3)
    proc.send_signal(getattr(signal, sig))
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == (130 if sig == "SIGINT" else 143), err[-2000:]
    assert err.strip().splitlines()[-1] in ("workbench: interrupted", "workbench: terminated"), err[-2000:]
    assert not (out / ".lock").exists() and not (out / "dataset.npz").exists()


def test_a_generation_after_a_killed_one_runs(tmp_path):
    """A run killed outright (SIGKILL) leaves its lock file; the next generation runs and leaves none."""
    import signal

    from workbench.dataset.generate import generate_dataset

    out = tmp_path / "D"
    out.mkdir()
    dead = _holder(out)
    dead.send_signal(signal.SIGKILL)
    dead.wait()
    assert (out / ".lock").exists()
    ds, _stats = generate_dataset("smoke", out, workers=1, progress=False, use_cache=False)
    assert ds.n_samples > 0 and not (out / ".lock").exists()


# ---- item 4: operating points within the duty range --------------------------------------------------

@pytest.mark.parametrize("irradiance", [1.0, 2.0, 5.0])
def test_operating_points_at_very_little_light_keep_to_the_duty_range(plant, irradiance):
    """At 1-5 W/m2 the family's maximum needs a negative duty (-0.29 at 1 W/m2): the operating point
    reports d_min, and the highest reachable output is the highest over [d_min, d_max], checked
    against the steady states at a scan of allowed duties and against the switched circuit's
    periodic steady state at d_min, found from 0 V."""
    from workbench.model.operating import _peak_output, max_output, operating_point, steady_state_at_duty
    from workbench.sim.switched import periodic_steady_state

    c = plant.converter
    T, R = plant.load.temperature_C, plant.load.R_load
    assert _peak_output(plant, irradiance, T, R).duty < c.d_min  # the family's maximum needs a negative duty
    op = operating_point(plant, irradiance, 250.0)
    assert not op.feasible and op.reason == "duty_limit"
    assert c.d_min <= op.duty <= c.d_max and c.d_min <= op.duty_at_v_out_max <= c.d_max
    assert op.duty == pytest.approx(c.d_min, abs=1e-12)
    scan = [steady_state_at_duty(plant, d, irradiance)[2] for d in np.linspace(c.d_min, c.d_max, 17)]
    assert op.v_out_max_V == pytest.approx(max(scan), rel=1e-9) == pytest.approx(scan[0], rel=1e-9)
    assert np.all(np.diff(scan) < 0)  # every allowed duty left of the maximum: the output falls with it
    mx = max_output(plant, irradiance, T, R)
    assert (mx.v_out_V, mx.duty) == (op.v_out_max_V, op.duty_at_v_out_max)
    x = periodic_steady_state(plant, c.d_min, irradiance, x_guess=np.zeros(6))  # the switched circuit's, from 0 V
    assert x[5] == pytest.approx(op.v_out_max_V, rel=1e-5)  # (within 2e-6: shooting's tolerance, the ESR)
    low = operating_point(plant, irradiance, 0.5 * op.v_out_max_V)  # below it: needs a duty below d_min
    assert low.reason == "duty_limit" and low.duty == pytest.approx(c.d_min, abs=1e-12)


@pytest.mark.parametrize("irradiance", ["1", "2", "5"])
def test_the_operating_point_command_reports_no_duty_below_d_min(plant, irradiance, capsys):
    import json

    from workbench.cli.main import main

    assert main(["operating-point", "--irradiance", irradiance, "--vref", "250", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["duty"] >= plant.converter.d_min and d["duty_at_v_out_max"] >= plant.converter.d_min
    assert d["reason"] == "duty_limit" and d["v_out_max_V"] == d["v_out_V"]
    assert main(["operating-point", "--irradiance", irradiance, "--vref", "250"]) == 0
    assert "duty -" not in capsys.readouterr().out


def test_a_segment_at_2_w_m2_is_judged_on_what_the_allowed_duties_reach(plant, tmp_path):
    """verify at 2 W/m2: the reachable voltage is the output at d_min (8.3 V), not the 13.06 V of a
    duty of -0.18."""
    from workbench.model.operating import max_output

    scn = tmp_path / "dim.toml"
    scn.write_text('[scenario]\nt_end_s = 0.02\n\n[[segments]]\nt_start_s = 0.0\nv_ref_V = 250.0\n'
                   'irradiance_W_m2 = 2.0\n')
    seg = verify(plant, str(scn), "pi").segments[0]
    want = max_output(plant, 2.0, plant.load.temperature_C, plant.load.R_load).v_out_V
    assert seg.v_reachable_V == want and 7.0 < want < 10.0
    assert not seg.metrics.feasible


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_an_interrupt_inside_an_ipopt_solve_stops_the_generation(sig, tmp_path):
    """With one worker the OCPs are solved in the command's own process, where IPOPT (through CasADi)
    catches the interrupt and returns a failed solve: the generation stops all the same, at once,
    with one line and the signal's exit status, instead of counting the scenario rejected and going on."""
    import signal
    import subprocess
    import sys
    import time

    import threading

    out = tmp_path / "D"
    proc = subprocess.Popen([sys.executable, "-m", "workbench", "dataset", "--plan", "default", "--out", str(out),
                             "--workers", "1", "--no-cache"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines, solving = [], threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line)
            if "/196" in line:  # a progress line: the solves have begun
                solving.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    assert solving.wait(180), "".join(lines)[-2000:]
    time.sleep(1.0)  # most of a solve's time is inside IPOPT
    assert proc.poll() is None, "the generation ended before the signal"
    t0 = time.monotonic()
    proc.send_signal(getattr(signal, sig))
    proc.wait(timeout=60)
    reader.join(10)
    err = "".join(lines)
    assert time.monotonic() - t0 < 5, err[-2000:]
    assert proc.returncode == (130 if sig == "SIGINT" else 143), err[-2000:]
    assert err.strip().splitlines()[-1] in ("workbench: interrupted", "workbench: terminated"), err[-2000:]
    assert "KeyboardInterruptException" not in err or "rejected 1" not in err, err[-2000:]
    assert not (out / "dataset.npz").exists()
