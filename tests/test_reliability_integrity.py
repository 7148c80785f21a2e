"""design files and checkpoints are verified; the dataset's identity survives a
change of CPU (last-digit differences) while its exact-bytes hash does not.
"""

import json
import shutil
import zipfile

import numpy as np
import pytest

from workbench.cli.main import main
from workbench.core.errors import DatasetMismatch
from workbench.core.paths import data_path


def _err(capsys):
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err and len(cap.err.strip().splitlines()) == 1, cap.err
    return cap.err.strip()


# ------------------------------------------------------------------ 8. gains file
def test_committed_gains_file_carries_a_valid_checksum():
    from workbench.tuning.gains_file import gains_digest, verify_gains_file

    doc = verify_gains_file(data_path("designs", "pid_gains.json"))
    assert doc["sha256"] == gains_digest(doc) and {"pid", "baseline-pid"} <= set(doc)


def test_edited_gains_are_refused(plant, tmp_path, capsys):
    from workbench.study.registry import make_controller
    from workbench.tuning.gains_file import write_gains_file

    doc = json.loads(data_path("designs", "pid_gains.json").read_text())
    good = tmp_path / "good.json"
    write_gains_file(good, doc)
    assert make_controller("pid", plant, path=good).gains.kp == doc["pid"]["gains"]["kp"]
    doc["pid"]["gains"]["kp"] *= 100  # edited by hand, checksum left as it was
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc, indent=2))
    for name in ("pid", "baseline-pid"):
        with pytest.raises(DatasetMismatch, match=r"bad\.json: gains file fails its SHA-256"):
            make_controller(name, plant, path=bad)
    del doc["sha256"]
    bad.write_text(json.dumps(doc))
    with pytest.raises(DatasetMismatch, match=r"gains file has no sha256"):
        make_controller("pid", plant, path=bad)


def test_writer_replaces_a_stale_checksum(tmp_path):
    from workbench.tuning.gains_file import verify_gains_file, write_gains_file

    p = write_gains_file(tmp_path / "g.json", {"pid": {"gains": {"kp": 1e-4}}, "sha256": "stale"})
    assert verify_gains_file(p)["pid"]["gains"]["kp"] == 1e-4


# ------------------------------------------------------------------ 8. training checkpoints
def _tiny_data(seed=0):
    from workbench.ann.train import TrainingData

    rng = np.random.default_rng(seed)

    def part(n):
        vr = rng.uniform(150, 300, n)
        vo = vr + rng.normal(0, 15, n)
        vp = rng.uniform(30, 38, n)
        return np.column_stack([vr, vo, vp, vr - vo]), np.clip(1 - 0.9 * np.sqrt(vp / vr), 0.0, 0.8)

    return TrainingData(*part(300), *part(100), *part(100))


def test_checkpoints_are_verified(tmp_path):
    from workbench.ann.train import TrainConfig, train

    data = _tiny_data()
    cfg = TrainConfig(hidden=(4, 4), epochs=5, batch_size=64, seed=1)
    ck = tmp_path / "ck.npz"
    train(data, cfg, checkpoint=ck, progress=False, stop_after=2)
    good = ck.read_bytes()
    # weights x 1000, saved as a well-formed npz: refused, not resumed
    with np.load(ck, allow_pickle=False) as z:
        members = {k: z[k].copy() for k in z.files}
    name = next(k for k in members if k.startswith("net/"))
    members[name] = members[name] * 1000.0
    with open(ck, "wb") as fh:
        np.savez(fh, **members)
    with pytest.raises(DatasetMismatch, match=r"ck\.npz fails its SHA-256"):
        train(data, cfg, checkpoint=ck, progress=False)
    # truncated
    ck.write_bytes(good[: len(good) // 2])
    with pytest.raises(DatasetMismatch, match=r"ck\.npz is unreadable"):
        train(data, cfg, checkpoint=ck, progress=False)
    ck.write_bytes(good)
    assert train(data, cfg, checkpoint=ck, progress=False).resumed_from == 2


def test_truncated_checkpoint_on_the_command_line(tmp_path, capsys):
    cks = tmp_path / "cks"
    cks.mkdir()
    (cks / "ann_16x16.ckpt.npz").write_bytes(b"PK\x03\x04 truncated")
    code = main(["train-ann", "--dataset", str(data_path("designs", "dataset")), "--out", str(tmp_path / "w.json"),
                 "--checkpoints", str(cks), "--quiet", "--epochs", "1"])
    assert code == 2 and "ann_16x16.ckpt.npz is unreadable" in _err(capsys)
    assert not (tmp_path / "w.json").exists()


# ------------------------------------------------------------------ 8. no ./designs from the working directory
def test_designs_in_the_working_folder_are_not_used(tmp_path, monkeypatch, capsys):
    from workbench.study.registry import design_files

    for d in (tmp_path / "designs", tmp_path / "workbench" / "data" / "designs"):
        d.mkdir(parents=True)
        for f in ("ann_weights.json", "pid_gains.json"):
            (d / f).write_text("{ not the shipped design")
    monkeypatch.chdir(tmp_path)
    for name, f in (("ann", "ann_weights.json"), ("pid", "pid_gains.json")):
        assert design_files(name) == [data_path("designs", f)]
    (tmp_path / "s.toml").write_text('[scenario]\nt_end_s = 0.002\n\n[[segments]]\nt_start_s = 0.0\n'
                                     'v_ref_V = 250.0\nirradiance_W_m2 = 1000.0\n')
    for ctrl in ("ann", "pid"):
        assert main(["verify", "--scenario", "s.toml", "--controller", ctrl, "--out", f"o-{ctrl}"]) == 0
        capsys.readouterr()


# ------------------------------------------------------------------ 10. dataset identity across CPUs
def _arrays():
    from workbench.dataset.generate import load_dataset

    return load_dataset(data_path("designs", "dataset"))


def test_identity_survives_last_digit_differences_and_catches_real_ones(tmp_path):
    from workbench.dataset.generate import ARRAYS, _sha256, _write_npz
    from workbench.dataset.identity import EXCLUDED, values_identity

    ds = _arrays()
    assert ds.identity == ds.manifest["identity"]["sha256"]
    rng = np.random.default_rng(0)
    other = {}
    for k, a in ds.arrays.items():  # what another CPU gives: a few ulps here and there, other solver diagnostics
        if a.dtype.kind == "f":
            a = a * (1.0 + rng.integers(-4, 5, size=a.shape) * np.finfo(float).eps)
        if k in EXCLUDED:
            a = a + 1 if a.dtype.kind in "iu" else a * 1.3
        other[k] = a.astype(ds.arrays[k].dtype)
    _write_npz(tmp_path / "a.npz", ds.arrays)
    _write_npz(tmp_path / "a2.npz", ds.arrays)
    _write_npz(tmp_path / "b.npz", other)
    # the bytes are reproducible in one environment, and the members (data, CRC) are the committed
    # file's; the zip headers themselves differ between Python patch releases (3.11.2 writes
    # version 2.0 with the sizes in the local header, 3.11.7 version 4.5 with zip64 placeholders),
    # so the committed file's SHA-256 is not the reference here
    assert _sha256(tmp_path / "a.npz") == _sha256(tmp_path / "a2.npz")
    with zipfile.ZipFile(tmp_path / "a.npz") as za, zipfile.ZipFile(data_path("designs", "dataset", "dataset.npz")) as zc:
        assert [(i.filename, i.CRC, i.file_size) for i in za.infolist()] == \
            [(i.filename, i.CRC, i.file_size) for i in zc.infolist()]
    assert _sha256(tmp_path / "b.npz") != _sha256(tmp_path / "a.npz")  # but not across CPUs
    assert values_identity(other, ARRAYS) == ds.identity  # the identity is
    for key, change in (("duty", 1e-5), ("v_out", 1e-3)):  # a real difference is not hidden
        changed = dict(ds.arrays)
        changed[key] = ds.arrays[key].copy()
        changed[key][7] += change
        assert values_identity(changed, ARRAYS) != ds.identity, key


def test_identity_edited_in_the_manifest_is_refused(tmp_path):
    from workbench.dataset.generate import load_dataset

    d = tmp_path / "D"
    shutil.copytree(data_path("designs", "dataset"), d)
    man = json.loads((d / "manifest.json").read_text())
    man["identity"]["sha256"] = "0" * 64
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(DatasetMismatch, match="identity hash of the values differs"):
        load_dataset(d)


def test_dataset_command_prints_both_hashes(tmp_path, capsys):
    assert main(["dataset", "--plan", "smoke", "--out", str(tmp_path / "d"), "--workers", "1", "--quiet",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    man = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert out["sha256"] == man["sha256"] and out["identity"] == man["identity"]["sha256"]
    assert man["identity"]["tolerance"] == 1e-7
    with zipfile.ZipFile(tmp_path / "d" / "dataset.npz") as zf:
        assert "duty.npy" in zf.namelist()
