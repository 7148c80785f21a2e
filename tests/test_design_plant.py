"""Designs know their plant: every design file records the fingerprint of the plant it was made for,
and a run on another plant refuses it (one line naming both) unless --design DIR chose it."""

import dataclasses
import json
import re
import shutil

import numpy as np
import pytest

from workbench.cli.main import main
from workbench.core.errors import DatasetMismatch, DesignMismatch
from workbench.core.paths import data_path
from workbench.model.fingerprint import FINGERPRINT_KEY, plant_fingerprint, record_fingerprint
from workbench.model.plant import load_plant

WEIGHTS = ("ann_weights.json", "ann_improved.json", "ann_memory.json")


@pytest.fixture(scope="module")
def default_fp():
    return plant_fingerprint(load_plant("default"))


def _one_line(capsys):
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err and len(cap.err.strip().splitlines()) == 1, cap.err
    return cap.err.strip()


def _other_converter(tmp_path):
    """The paper's converter with other L, C and f_sw, written to tmp_path."""
    from workbench.model.files import find_model_file

    text = find_model_file("converters", "hgbc_paper").read_text()
    text = re.sub(r'^(L[123]\s*=\s*\{ value = )3\.0', r'\g<1>3.3', text, flags=re.M)
    text = re.sub(r'^(C(?:in|1|o)\s*=\s*\{ value = )260\.0', r'\g<1>280.0', text, flags=re.M)
    text = re.sub(r'^(f_sw = \{ value = )30\.0', r'\g<1>32.0', text, flags=re.M)
    p = tmp_path / "other_conv.toml"
    p.write_text(text)
    conv = load_plant("default", converter=str(p)).converter
    assert (conv.L1, conv.Co, conv.f_sw) == pytest.approx((3.3e-3, 280e-6, 32e3))
    return p


def _short_scenario(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text('[meta]\nname = "short"\ndescription = "20 ms start-up"\n\n'
                 '[scenario]\nt_end_s = 0.02\nstart = "discharged"\ntemperature_C = 25.0\n\n'
                 '[[segments]]\nt_start_s = 0.0\nv_ref_V = 250.0\nirradiance_W_m2 = 1000.0\n')
    return p


# ------------------------------------------------------------------ the fingerprint
def test_fingerprint_same_plant_same_value_one_value_changed_differs(tmp_path, default_fp):
    a, b = load_plant("default"), load_plant("default")
    assert plant_fingerprint(a) == plant_fingerprint(b) == default_fp
    assert re.fullmatch(r"[0-9a-f]{64}", default_fp)
    assert plant_fingerprint(a.with_converter(L1=a.converter.L1 * 1.01)) != default_fp
    assert plant_fingerprint(a.with_converter(f_sw=31e3)) != default_fp
    assert plant_fingerprint(a.with_load(a.load.R_load * 2)) != default_fp
    envelope = dataclasses.replace(a.load, temperature_max_C=60.0)
    assert plant_fingerprint(dataclasses.replace(a, load=envelope)) != default_fp
    # a copy of the converter file under another name is the same plant; the device level is not part of it
    from workbench.model.files import find_model_file

    copy = tmp_path / "renamed.toml"
    shutil.copy(find_model_file("converters", "hgbc_paper"), copy)
    assert plant_fingerprint(load_plant("default", converter=str(copy))) == default_fp
    assert plant_fingerprint(a.with_devices("full")) == default_fp
    assert plant_fingerprint(a.with_converter(c_oss=10e-12)) == default_fp  # device levels and SPICE only


def test_fingerprint_ignores_last_bit_differences_of_fitted_values(default_fp):
    """The datasheet fit's parameters may differ in their last bits between CPUs: same fingerprint."""
    p = load_plant("default")
    pv = p.pv
    nudged = dataclasses.replace(pv, a_ref=float(np.nextafter(pv.a_ref, np.inf)),
                                 i_o_ref=float(np.nextafter(pv.i_o_ref, 0.0)))
    assert (nudged.a_ref, nudged.i_o_ref) != (pv.a_ref, pv.i_o_ref)
    assert plant_fingerprint(dataclasses.replace(p, pv=nudged)) == default_fp
    assert plant_fingerprint(dataclasses.replace(p, pv=dataclasses.replace(pv, a_ref=pv.a_ref * 1.001))) != default_fp


# ------------------------------------------------------------------ the shipped designs
def test_shipped_designs_carry_the_default_plant_and_pass(default_fp):
    from workbench.ann.network import load_weights
    from workbench.dataset.generate import load_dataset
    from workbench.study.registry import check_design_file, make_controller
    from workbench.tuning.gains_file import verify_gains_file

    plant = load_plant("default")
    assert verify_gains_file(data_path("designs", "pid_gains.json"))[FINGERPRINT_KEY] == default_fp
    for f in WEIGHTS:
        meta = load_weights(data_path("designs", f)).meta
        assert meta[FINGERPRINT_KEY] == default_fp and "hgbc_paper" in meta["plant_description"], f
    man = load_dataset(data_path("designs", "dataset")).manifest
    assert man[FINGERPRINT_KEY] == default_fp == record_fingerprint(man["plant"])
    for name, f in (("pid", "pid_gains.json"), ("ann", "ann_weights.json"), ("ann-improved", "ann_improved.json"),
                    ("ann-memory", "ann_memory.json")):
        assert check_design_file(name, data_path("designs", f), plant) is True
    for name in ("pid", "baseline-pid", "ann", "ann-improved", "ann-memory"):
        make_controller(name, plant)


def test_stamping_the_shipped_designs_again_changes_nothing(tmp_path):
    """The committed files are what their writers produce with the default plant's fingerprint."""
    from workbench.pipeline.steps import stamp_plant as mod

    shutil.copytree(data_path("designs"), tmp_path / "d", ignore=shutil.ignore_patterns("dataset.npz"))
    shutil.copy(data_path("designs", "dataset", "dataset.npz"), tmp_path / "d" / "dataset")
    assert mod.main(["--designs", str(tmp_path / "d")]) == 0
    for f in ("pid_gains.json", *WEIGHTS, "dataset/manifest.json"):
        assert (tmp_path / "d" / f).read_bytes() == data_path("designs", f).read_bytes(), f


# ------------------------------------------------------------------ edited or missing fingerprints
def test_an_edited_fingerprint_breaks_the_checksum(tmp_path):
    from workbench.ann.network import load_weights
    from workbench.dataset.generate import load_dataset
    from workbench.tuning.gains_file import verify_gains_file

    doc = json.loads(data_path("designs", "pid_gains.json").read_text())
    doc[FINGERPRINT_KEY] = "0" * 64
    (tmp_path / "g.json").write_text(json.dumps(doc, indent=2))
    with pytest.raises(DatasetMismatch, match="fails its SHA-256"):
        verify_gains_file(tmp_path / "g.json")
    doc = json.loads(data_path("designs", "ann_weights.json").read_text())
    doc["payload"]["meta"][FINGERPRINT_KEY] = "0" * 64
    (tmp_path / "w.json").write_text(json.dumps(doc, indent=1))
    with pytest.raises(DatasetMismatch, match="SHA-256 mismatch"):
        load_weights(tmp_path / "w.json")
    shutil.copytree(data_path("designs", "dataset"), tmp_path / "ds")
    man = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    man[FINGERPRINT_KEY] = "0" * 64
    (tmp_path / "ds" / "manifest.json").write_text(json.dumps(man, indent=2))
    with pytest.raises(DatasetMismatch, match="plant_fingerprint differs"):
        load_dataset(tmp_path / "ds")


def test_a_design_recording_no_plant_is_refused_unless_chosen(tmp_path, caplog):
    from workbench.study.registry import make_controller
    from workbench.tuning.gains_file import write_gains_file

    plant = load_plant("default")
    doc = json.loads(data_path("designs", "pid_gains.json").read_text())
    for k in (FINGERPRINT_KEY, "plant_description"):
        del doc[k]
    old = tmp_path / "pid_gains.json"
    write_gains_file(old, doc)  # an older writer: no plant
    with pytest.raises(DesignMismatch, match=r"records no plant .*regenerate it"):
        make_controller("pid", plant, path=old)
    caplog.clear()
    assert make_controller("pid", plant, design=tmp_path).gains.kp == doc["pid"]["gains"]["kp"]
    assert [r.levelname for r in caplog.records] == ["WARNING"]
    write_gains_file(old, doc, plant=plant)
    assert json.loads(old.read_text())[FINGERPRINT_KEY] == plant_fingerprint(plant)
    make_controller("pid", plant, path=old)


# ------------------------------------------------------------------ the CLI
def test_verify_refuses_the_shipped_design_on_another_converter(tmp_path, capsys, default_fp):
    conv = _other_converter(tmp_path)
    other_fp = plant_fingerprint(load_plant("default", converter=str(conv)))
    out = tmp_path / "out"
    rc = main(["verify", "--converter", str(conv), "--controller", "pid", "--scenario", "paper-a", "--out", str(out)])
    assert rc == 2
    line = _one_line(capsys)
    assert f"made for plant {default_fp[:8]}" in line and f"this run's plant is {other_fp[:8]}" in line
    assert "pid_gains.json" in line and "--design DIR" in line and "other_conv" in line
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["other_conv.toml"]


def test_verify_with_design_dir_warns_and_runs(tmp_path, capsys, default_fp):
    conv = _other_converter(tmp_path)
    design = tmp_path / "design"
    design.mkdir()
    shutil.copy(data_path("designs", "pid_gains.json"), design)
    out = tmp_path / "out"
    rc = main(["verify", "--converter", str(conv), "--controller", "pid", "--scenario", str(_short_scenario(tmp_path)),
               "--out", str(out), "--design", str(design)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    warn = [ln for ln in cap.err.splitlines() if "warning" in ln]
    assert len(warn) == 1 and f"made for plant {default_fp[:8]}" in warn[0] and "used anyway" in warn[0]
    assert (out / "metrics.json").exists()


@pytest.mark.parametrize("case", ["missing", "empty", "file"])
def test_design_option_is_validated(tmp_path, capsys, case):
    design = tmp_path / "design"
    if case == "empty":
        design.mkdir()
    elif case == "file":
        design.write_text("{}")
    out = tmp_path / "out"
    rc = main(["verify", "--controller", "pid", "--scenario", str(_short_scenario(tmp_path)), "--out", str(out),
               "--design", str(design)])
    assert rc == 2
    line = _one_line(capsys)
    assert "--design" in line and str(design) in line
    assert ("pid_gains.json" in line) if case == "empty" else ("not an existing folder" in line)
    assert not out.exists()


def test_design_option_needs_a_controller_with_a_design_file(tmp_path, capsys):
    rc = main(["verify", "--controller", "pi", "--scenario", str(_short_scenario(tmp_path)),
               "--out", str(tmp_path / "out"), "--design", str(tmp_path)])
    assert rc == 2 and "built from no design file" in _one_line(capsys)


def test_train_ann_refuses_a_dataset_of_another_plant(tmp_path, capsys, default_fp):
    conv = _other_converter(tmp_path)
    ds = tmp_path / "ds"
    shutil.copytree(data_path("designs", "dataset"), ds)
    out = tmp_path / "w.json"
    rc = main(["train-ann", "--converter", str(conv), "--dataset", str(ds), "--out", str(out), "--epochs", "1",
               "--quiet"])
    assert rc == 2
    line = _one_line(capsys)
    assert line.startswith("workbench: error: dataset ") and f"made for plant {default_fp[:8]}" in line
    assert "this run's plant is" in line and not out.exists()


def test_export_records_and_checks_the_designs_plant(tmp_path, caplog, default_fp):
    from workbench.export.emit import export_c

    plant = load_plant("default")
    out = export_c("pid", plant, tmp_path / "c")
    man = json.loads((out / "manifest.json").read_text())
    assert man["design_plants"]["pid_gains.json"][FINGERPRINT_KEY] == default_fp == man["plant_sha256"]
    other = plant.with_converter(Co=300e-6)
    with pytest.raises(DesignMismatch, match=r"pass --design DIR"):
        export_c("pid", other, tmp_path / "c2")
    assert not (tmp_path / "c2").exists()
    caplog.clear()
    export_c("pid", other, tmp_path / "c3", design=data_path("designs", "pid_gains.json"))
    assert [r.levelname for r in caplog.records] == ["WARNING"]


def test_an_older_dataset_manifest_is_judged_by_its_plant_record(tmp_path):
    """A manifest without plant_fingerprint still stores the plant's parameters: those decide."""
    from workbench.ann.workflow import dataset_for_training

    ds = tmp_path / "ds"
    shutil.copytree(data_path("designs", "dataset"), ds)
    man = json.loads((ds / "manifest.json").read_text())
    for k in (FINGERPRINT_KEY, "plant_description"):
        del man[k]
    (ds / "manifest.json").write_text(json.dumps(man, indent=2))
    plant = load_plant("default")
    assert len(dataset_for_training(plant, ds).y_train) > 0
    with pytest.raises(DesignMismatch, match=r"dataset .*ds was made for plant .*hgbc_paper"):
        dataset_for_training(plant.with_converter(L2=3.3e-3), ds)


@pytest.mark.parametrize("command", ["cosim", "falsify"])
def test_cosim_and_falsify_refuse_the_shipped_design_on_another_converter(tmp_path, capsys, default_fp, command):
    conv = _other_converter(tmp_path)
    out = tmp_path / "out"
    args = {"cosim": ["--scenario", str(_short_scenario(tmp_path)), "--t-end", "0.001"],
            "falsify": ["--budget", "1"]}[command]
    rc = main([command, "--converter", str(conv), "--controller", "ann-improved", *args, "--out", str(out)])
    assert rc == 2
    line = _one_line(capsys)
    assert f"made for plant {default_fp[:8]}" in line and "ann_improved.json" in line and "--design DIR" in line
    assert not out.exists()
