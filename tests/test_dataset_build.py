"""`sipose dataset build` on a tiny mocap folder cut from the real data: builds, is incremental, is seeded."""

from __future__ import annotations

import argparse
import csv
import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from edge import cli_dataset
from edge.paths import shared_data_dir
from models.dataset import INDEX_NAME, DatasetError, DatasetSettings, build_dataset, npz_name

# (source file relative to the mocap root, frames kept incl. a cgspeed T-pose frame 0, stored name)
TINY_FILES = (
    ("cmu_asfamc/16/16_22.bvh.gz", 90, "cmu_asfamc/16/16_22.bvh.gz"),
    ("cmu_mb/02/02_03.bvh", 91, "cmu_mb/02/02_03.bvh"),
)


def _read_text(path: Path) -> str:
    if path.name.endswith(".gz"):
        with gzip.open(path, "rt", newline="") as fh:
            return fh.read()
    with open(path, newline="") as fh:
        return fh.read()


def _truncated_bvh(text: str, n_frames: int) -> str:
    lines = text.splitlines(keepends=True)
    motion = next(i for i, line in enumerate(lines) if line.strip() == "MOTION")
    frames_line = motion + 1
    assert lines[frames_line].strip().startswith("Frames:")
    eol = "\r\n" if lines[frames_line].endswith("\r\n") else "\n"
    lines[frames_line] = f"Frames: {n_frames}{eol}"
    return "".join(lines[: frames_line + 2 + n_frames])


def make_tiny_mocap(root: Path) -> Path:
    """Two real files, cut short, with manifest rows whose frame counts match the cut."""
    source = shared_data_dir() / "mocap"
    mocap = root / "mocap"
    for rel, n_frames, stored in TINY_FILES:
        text = _truncated_bvh(_read_text(source / rel), n_frames)
        target = mocap / stored
        target.parent.mkdir(parents=True, exist_ok=True)
        if stored.endswith(".gz"):
            with gzip.open(target, "wt", newline="") as fh:
                fh.write(text)
        else:
            with open(target, "w", newline="") as fh:
                fh.write(text)
        # The manifest row from the real manifest of its folder (cmu_mb is in the root one).
        top = rel.split("/")[0]
        manifest = source / top / "manifest.tsv"
        if not manifest.is_file():
            manifest = source / "manifest.tsv"
        with open(manifest, newline="") as fh:
            reader = csv.DictReader(fh, delimiter="\t")
            fields = reader.fieldnames
            row = next(r for r in reader if r["file"] == rel)
        row["frames"] = str(n_frames)
        out_manifest = mocap / manifest.relative_to(source)
        new = not out_manifest.exists()
        with open(out_manifest, "a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=fields, delimiter="\t")
            if new:
                writer.writeheader()
            writer.writerow(row)
    return mocap


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, DatasetSettings]:
    root = tmp_path_factory.mktemp("dataset")
    mocap = make_tiny_mocap(root)
    settings = DatasetSettings(seed=7, conditions=("ideal", "stereo"))
    out = root / "out"
    build_dataset(mocap, out, settings, progress=False, log=lambda msg: None)
    return mocap, out, settings


def _mtimes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in out.rglob("*.npz")}


def test_build_writes_one_npz_per_file_with_the_documented_keys(tiny) -> None:
    mocap, out, settings = tiny
    index = json.loads((out / INDEX_NAME).read_text())
    assert sorted(index["files"]) == sorted(stored for _, _, stored in TINY_FILES)
    assert index["config_hash"] == settings.config_hash()
    for rel, entry in index["files"].items():
        assert entry["npz"] == npz_name(rel)
        assert len(entry["input_sha256"]) == 64 and entry["subject"] in ("16", "02")
        data = np.load(out / entry["npz"])
        t = entry["frames"]
        # 120 fps cut to 90 (or 91 with the T-pose dropped) frames -> 45 frames at 60 Hz.
        assert 40 <= t <= 46
        expected = {
            "rot_local": (t, 24, 3, 3),
            "root_pos_m": (t, 3),
            "pos_world_m": (t, 24, 3),
            "bone_lengths_m": (23,),
            "contact": (t, 2),
            "imu_rot_world_from_sensor": (t, 6, 3, 3),
            "imu_acc_world_mps2": (t, 6, 3),
            "imu_rot_bone_from_sensor": (6, 3, 3),
            "imu_rot_bone_from_sensor_calibrated": (6, 3, 3),
        }
        for cond in settings.conditions:
            expected |= {
                f"kp_{cond}_p_c_m": (t, 17, 3),
                f"kp_{cond}_p_r_m": (t, 17, 3),
                f"kp_{cond}_conf": (t, 17),
                f"kp_{cond}_rot_camera_from_world": (3, 3),
                f"kp_{cond}_t_camera_from_world_m": (3,),
            }
        for key, shape in expected.items():
            assert data[key].shape == shape, key
        assert float(data["fps"]) == 60.0
        assert data["contact"].dtype == bool
        assert bool(data["shape_is_subjects_own"]) is entry["shape_is_subjects_own"] is True
        assert "kp_noise5_p_c_m" not in data
        # The ideal keypoints are the truth: the hips' mid point is within a few cm of the pelvis.
        rot, tr = data["kp_ideal_rot_camera_from_world"], data["kp_ideal_t_camera_from_world_m"]
        hips_world = (data["kp_ideal_p_c_m"][:, 11:13].mean(axis=1) - tr) @ rot
        assert np.abs(hips_world - data["root_pos_m"]).max() < 0.15


def test_rebuild_is_a_no_op_and_a_changed_input_or_config_rebuilds(tiny) -> None:
    mocap, out, settings = tiny
    before = _mtimes(out)
    summary = build_dataset(mocap, out, settings, progress=False, log=lambda msg: None)
    assert summary.built == [] and len(summary.unchanged) == 2
    assert _mtimes(out) == before

    # Touch one input's content: only that file is rebuilt.
    changed = mocap / "cmu_mb/02/02_03.bvh"
    changed.write_text(changed.read_text() + "\n")
    summary = build_dataset(mocap, out, settings, progress=False, log=lambda msg: None)
    assert summary.built == ["cmu_mb/02/02_03.bvh"]

    # Another config (seed) rebuilds everything.
    other = DatasetSettings(seed=8, conditions=settings.conditions)
    summary = build_dataset(mocap, out, other, progress=False, log=lambda msg: None)
    assert len(summary.built) == 2
    build_dataset(mocap, out, settings, progress=False, log=lambda msg: None)


def test_same_seed_gives_identical_arrays_and_another_seed_other_noise(tiny, tmp_path: Path) -> None:
    mocap, out, settings = tiny
    again = tmp_path / "again"
    build_dataset(mocap, again, settings, progress=False, log=lambda msg: None)
    rel = "cmu_asfamc/16/16_22.npz"
    a, b = np.load(out / rel), np.load(again / rel)
    assert sorted(a.files) == sorted(b.files)
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    other = tmp_path / "other"
    build_dataset(mocap, other, DatasetSettings(seed=99, conditions=("stereo",)), progress=False, log=print)
    c = np.load(other / rel)
    np.testing.assert_array_equal(a["rot_local"], c["rot_local"])
    assert not np.array_equal(a["imu_acc_world_mps2"], c["imu_acc_world_mps2"])
    assert not np.array_equal(a["kp_stereo_p_c_m"], c["kp_stereo_p_c_m"])


def test_errors_for_a_folder_without_bvh_and_for_files_that_do_not_load(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match="holds no .bvh"):
        build_dataset(empty, tmp_path / "o1", DatasetSettings(), progress=False)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    with pytest.warns(UserWarning, match="broken.bvh"), pytest.raises(DatasetError, match="could be loaded"):
        build_dataset(bad, tmp_path / "o2", DatasetSettings(conditions=("ideal",)), progress=False)
    index = json.loads((tmp_path / "o2" / INDEX_NAME).read_text())
    assert "broken.bvh" in index["failed"]


def test_cli_build_parses_and_runs(tiny, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mocap, _, _ = tiny
    parser = argparse.ArgumentParser(prog="sipose")
    cli_dataset.register(parser.add_subparsers(dest="group"))
    out = tmp_path / "cli"
    args = parser.parse_args(
        [
            "dataset",
            "build",
            "--mocap",
            str(mocap),
            "--out",
            str(out),
            "--conditions",
            "noise5",
            "--no-progress",
        ]
    )
    assert args.func(args) == 0
    assert "2 built" in capsys.readouterr().out
    assert "kp_noise5_conf" in np.load(out / "cmu_mb/02/02_03.npz").files
