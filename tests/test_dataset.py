"""Dataset of optimal trajectories: plans, split hygiene, determinism, resume, file checks."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import workbench.dataset.generate as ds
from workbench.cli.main import main as cli_main
from workbench.core.errors import DatasetMismatch, ModelFileError
from workbench.dataset.plan import SPLITS, load_plan, sample_scenarios

TINY = """
[meta]
name = "tiny"

[plan]
format_version = 1
seed = 3
plant = "default"
split = {{ train = 0.5, val = 0.25, test = 0.25 }}
tail_ms = 2

[ocp]
control_periods = 15

[[groups]]
name = "up"
kind = "vref_step"
count = 2
duration_ms = 4
irradiance = [700, 1000]
v_ref_from = [190, 210]
v_ref_delta = [5, 10]
step_ms = 0.5

[[groups]]
name = "ramp"
kind = "irradiance_ramp"
count = 1
duration_ms = 4
irradiance_from = 1000
irradiance_to = 800
v_ref = 200
step_ms = 0.5
ramp_ms = 2

[[groups]]
name = "plim"
kind = "vref_step"
count = 1
duration_ms = 4
irradiance = 200
v_ref_from = 150
v_ref_delta = {delta}
step_ms = 0.5
"""


def write_plan(folder: Path, delta="40", **replace) -> Path:
    text = TINY.format(delta=delta)
    for a, b in replace.items():
        text = text.replace(a, b)
    path = folder / "plan_tiny.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny plan generated once in-process: (plan path, output folder, dataset)."""
    root = tmp_path_factory.mktemp("tiny")
    plan = write_plan(root)
    data, stats = ds.generate_dataset(str(plan), root / "a", workers=1, progress=False)
    assert stats.solved == 4 and stats.rejected == 0
    return plan, root / "a", data


def test_arrays_match_the_documented_layout(tiny, plant):
    _, _, data = tiny
    a, man = data.arrays, data.manifest
    assert set(a) == set(ds.ARRAYS) == set(man["arrays"])
    n = data.n_samples
    assert n == 4 * 8  # 4 ms kept of each trajectory at 0.5 ms
    for k, spec in man["arrays"].items():
        assert list(a[k].shape) == spec["shape"] and str(a[k].dtype) == spec["dtype"] and spec["unit"]
    assert a["x"].shape == (n, 6)
    np.testing.assert_allclose(a["e"], a["v_ref"] - a["v_out"])
    assert data.ann_inputs().shape == (n, 4) and data.target_duty().shape == (n,)
    c = plant.converter
    assert np.all((a["duty"] >= c.d_min - 1e-9) & (a["duty"] <= c.d_max + 1e-9))
    assert np.all(a["traj_residual_v_out_V"] < 0.05)
    for tid, off, length in zip(a["traj_id"], a["traj_offset"], a["traj_length"]):
        rows = slice(off, off + length)
        assert np.all(a["traj"][rows] == tid)
        np.testing.assert_array_equal(a["step"][rows], np.arange(length))
        np.testing.assert_allclose(a["duty_prev"][rows][1:], a["duty"][rows][:-1])
    assert man["sizes"]["samples"] == n and man["sha256"] == data.sha256
    assert man["code"]["package_version"] is not None and "git_describe" in man["code"]


def test_no_label_anticipates_a_change(tiny):
    """Until the reference steps, the plant rests in its initial steady state (causal labels)."""
    _, _, data = tiny
    a = data.arrays
    for tid in a["traj_id"][a["traj_group"] == data.manifest["groups"].index("up")]:
        t = data.trajectory(int(tid))
        k = int(np.argmax(t["v_ref"] != t["v_ref"][0]))
        assert k > 0
        np.testing.assert_array_equal(t["duty"][:k], t["duty"][0])
        np.testing.assert_allclose(t["x"][:k], t["x"][:1].repeat(k, 0))
        assert abs(t["duty"][k] - t["duty"][0]) > 1e-3  # and it reacts at the step


def test_power_limited_samples_are_labelled(tiny, plant):
    _, _, data = tiny
    a = data.arrays
    plim = a["traj_group"] == data.manifest["groups"].index("plim")
    tid = int(a["traj_id"][plim][0])
    t = data.trajectory(tid)
    assert np.all(t["power_limited"][t["v_ref"] > 160.0])
    assert not np.any(t["power_limited"][t["v_ref"] < 150.5])
    np.testing.assert_allclose(t["v_out_max"], 152.36, atol=0.5)  # 200 W/m2, 445 ohm
    others = a["traj"] != tid
    assert not np.any(a["power_limited"][others])


def test_split_hygiene(tiny):
    _, _, data = tiny
    a = data.arrays
    splits = data.split()
    assert set(splits) == set(SPLITS)  # every split populated
    for tid, sp in zip(a["traj_id"], a["traj_split"]):
        assert set(splits[a["traj"] == tid]) == {SPLITS[sp]}  # a trajectory lives in one split
    parts = [set(a["traj"][splits == s]) for s in SPLITS]
    assert not (parts[0] & parts[1] or parts[0] & parts[2] or parts[1] & parts[2])
    assert set().union(*parts) == set(a["traj_id"])
    assert sum(len(data.select(s)["duty"]) for s in SPLITS) == data.n_samples


def test_split_is_stratified_and_independent_of_solving():
    plan = load_plan("default")
    sc = sample_scenarios(plan)
    assert 150 <= len(sc) <= 300
    for g in plan.groups:
        labels = [s.split for s in sc if s.group == g.name]
        assert labels.count("train") >= 0.5 * len(labels) and "val" in labels and "test" in labels
    assert [s.split for s in sample_scenarios(plan)] == [s.split for s in sc]


def test_deterministic_bytes_serial_and_parallel(tiny, tmp_path):
    plan, first, _ = tiny
    data, stats = ds.generate_dataset(str(plan), tmp_path / "b", workers=2, progress=False)
    assert stats.workers == 2 and stats.solved == 4
    assert (first / ds.DATA_FILE).read_bytes() == (tmp_path / "b" / ds.DATA_FILE).read_bytes()
    assert same_manifest(first, tmp_path / "b")


@pytest.mark.slow
def test_dask_cluster_gives_the_serial_bytes(tiny, tmp_path):
    """The OCPs through the executor of the envelope search on a Dask cluster (a local one):
    the same dataset, byte for byte, the cache written by this process."""
    from dask import distributed

    plan, first, _ = tiny
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        data, stats = ds.generate_dataset(str(plan), tmp_path / "k", progress=False, scheduler=cl.scheduler_address)
    assert stats.solved == 4
    assert (first / ds.DATA_FILE).read_bytes() == (tmp_path / "k" / ds.DATA_FILE).read_bytes()
    assert len(list((tmp_path / "k" / ".cache" / "ocp").glob("*.npz"))) == 4


def test_unreachable_scheduler_writes_nothing(tiny, tmp_path, capsys):
    from workbench.cli.main import main

    plan, _, _ = tiny
    out = tmp_path / "never"
    assert main(["dataset", "--plan", str(plan), "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scheduler tcp://127.0.0.1:9 is unreachable" in err[0]
    assert not out.exists()


def same_manifest(a: Path, b: Path) -> bool:
    """Manifests equal but for the source tree's git describe (others commit while tests run)."""
    ma, mb = (json.loads((p / ds.MANIFEST_FILE).read_text()) for p in (a, b))
    for m in (ma, mb):
        m["code"].pop("git_describe")
    return ma == mb


def test_resume_after_losing_part_of_the_cache(tiny, tmp_path):
    plan, first, _ = tiny
    out = tmp_path / "c"
    shutil.copytree(first / ".cache", out / ".cache")
    files = sorted((out / ".cache" / "ocp").glob("*.npz"))
    assert len(files) == 4
    for f in files[:2]:
        f.unlink()
    _, stats = ds.generate_dataset(str(plan), out, workers=1, progress=False)
    assert (stats.cached, stats.solved) == (2, 2)
    assert (out / ds.DATA_FILE).read_bytes() == (first / ds.DATA_FILE).read_bytes()


def test_interrupted_run_leaves_no_dataset_and_resumes(tiny, tmp_path, monkeypatch):
    plan, first, _ = tiny
    out = tmp_path / "d"
    calls = {"n": 0}
    real = ds._worker

    def dying(task):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(ds, "_worker", dying)
    with pytest.raises(KeyboardInterrupt):
        ds.generate_dataset(str(plan), out, workers=1, progress=False)
    assert not (out / ds.DATA_FILE).exists() and not (out / ds.MANIFEST_FILE).exists()
    assert len(list((out / ".cache" / "ocp").glob("*.npz"))) == 2
    monkeypatch.setattr(ds, "_worker", real)
    _, stats = ds.generate_dataset(str(plan), out, workers=1, progress=False)
    assert (stats.cached, stats.solved) == (2, 2)
    assert (out / ds.DATA_FILE).read_bytes() == (first / ds.DATA_FILE).read_bytes()


def test_corrupted_file_is_a_checksum_mismatch(tiny, tmp_path):
    _, first, _ = tiny
    bad = tmp_path / "e"
    shutil.copytree(first, bad, ignore=shutil.ignore_patterns(".cache"))
    raw = bytearray((bad / ds.DATA_FILE).read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (bad / ds.DATA_FILE).write_bytes(bytes(raw))
    with pytest.raises(DatasetMismatch, match="checksum mismatch"):
        ds.load_dataset(bad)


def test_incompatible_manifest_version(tiny, tmp_path):
    _, first, _ = tiny
    bad = tmp_path / "f"
    shutil.copytree(first, bad, ignore=shutil.ignore_patterns(".cache"))
    man = json.loads((bad / ds.MANIFEST_FILE).read_text())
    man["format_version"] = 99
    (bad / ds.MANIFEST_FILE).write_text(json.dumps(man))
    with pytest.raises(DatasetMismatch, match="incompatible dataset format version 99"):
        ds.load_dataset(bad)
    with pytest.raises(DatasetMismatch, match="no dataset here"):
        ds.load_dataset(tmp_path / "nothing")


@pytest.mark.parametrize("replace, match", [
    ({"v_ref = 200": "v_ref = 400"}, r"'v_ref' = 400 V is out of range: allowed \[150, 300\] V"),
    ({"irradiance = 200\n": "irradiance = 50\n"}, r"'irradiance' = 50 W/m2 is out of range"),
    ({"count = 1\nduration_ms = 4\nirradiance_from": "count = -1\nduration_ms = 4\nirradiance_from"}, "'count'"),
    ({"ramp_ms = 2": "ramp_ms = 2\nspeed = 3"}, "unknown key.*speed"),
    ({'kind = "irradiance_ramp"': 'kind = "ramp"'}, "kind = 'ramp'; allowed"),
    ({"format_version = 1": "format_version = 2"}, "format_version = 2"),
    ({"train = 0.5": "train = 0.9"}, "summing to 1"),
    ({"v_ref_from = [190, 210]": "v_ref_from = [210, 190]"}, "low > high"),
    ({"control_periods = 15": "control_periods = 0"}, r"\[ocp\]"),
    ({"tail_ms = 2": "tail_ms = 500"}, "tail_ms"),
    ({"tail_ms = 2": "tail_ms = 2\nreplan_ms = 0"}, "replan_ms"),
])
def test_bad_plans(tmp_path, replace, match):
    with pytest.raises(ModelFileError, match=match):
        load_plan(str(write_plan(tmp_path, **replace)))


def test_unknown_plan_name():
    with pytest.raises(ModelFileError, match="known: .*default.*smoke"):
        load_plan("nonexistent")


def test_builtin_smoke_plan_is_small():
    sc = sample_scenarios(load_plan("smoke"))
    assert 5 <= len(sc) <= 12 and {s.split for s in sc} == set(SPLITS)
    assert {s.kind for s in sc} == {"startup", "vref_step", "irradiance_step", "irradiance_ramp",
                                    "combined", "load_step"}


def test_cli_dataset(tiny, tmp_path, capsys):
    plan, first, _ = tiny
    out = tmp_path / "g"
    shutil.copytree(first / ".cache", out / ".cache")  # all cached: quick
    assert cli_main(["dataset", "--plan", str(plan), "--out", str(out), "--workers", "1", "--quiet", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["sizes"]["trajectories"] == 4 and d["run"]["cached"] == 4
    assert (out / ds.DATA_FILE).read_bytes() == (first / ds.DATA_FILE).read_bytes()
    assert cli_main(["dataset", "--plan", "nonexistent", "--out", str(out)]) == 2
    assert "unknown dataset plan" in capsys.readouterr().err
