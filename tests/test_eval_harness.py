"""The evaluation methods on hand-computed cases, and the harness end to end on real mocap."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from edge import cli_eval
from edge.body.fk import forward_kinematics
from edge.body.keypoints import coco17_from_body
from edge.body.shape import MEAN_BODY
from edge.body.skeleton import FOOT_JOINTS, N_JOINTS
from edge.eval.harness import (
    CONTACT_KEYS,
    METRIC_KEYS,
    EvalError,
    EvalSettings,
    _inputs_for,
    evaluate,
    find_bvh_files,
    floor_height_m,
    format_table,
)
from edge.eval.methods import (
    METHODS,
    EvalInputs,
    FunctionMethod,
    MethodError,
    Prediction,
    camera_only_root,
    dead_reckoning_root,
    get_method,
    hold_last_valid,
    register_method,
)
from edge.eval.synthesis import SynthSettings, synthesize_session
from edge.mocap.retarget import load_motion
from edge.paths import shared_data_dir
from edge.synth.conditions import CONDITION_NAMES
from edge.synth.stereo import OAK_D, look_at, observe_body

# --- methods -------------------------------------------------------------------------------------


def test_dead_reckoning_is_exact_for_constant_acceleration_and_drifts_with_a_bias() -> None:
    fps, n = 60.0, 181
    t_s = np.arange(n) / fps
    acc = np.array([0.5, -0.2, 1.5])
    p0, v0 = np.array([1.0, 0.9, -2.0]), np.array([0.3, 0.0, -1.0])
    truth = p0 + np.outer(t_s, v0) + 0.5 * np.outer(t_s**2, acc)
    root = dead_reckoning_root(np.tile(acc, (n, 1)), fps, p0, v0)
    np.testing.assert_allclose(root, truth, atol=1e-12)
    # A 0.05 m/s^2 bias (a good accelerometer's) costs 0.5 b t^2: 22.5 cm after 3 s, 90 cm after 6 s.
    biased = dead_reckoning_root(np.tile(acc + [0.05, 0.0, 0.0], (n, 1)), fps, p0, v0)
    assert np.linalg.norm(biased[-1] - truth[-1]) == pytest.approx(0.5 * 0.05 * 3.0**2, rel=1e-9)


def test_hold_last_valid() -> None:
    values = np.arange(6.0)[:, None] * [1.0, 2.0]
    valid = np.array([False, True, False, False, True, False])
    held = hold_last_valid(values, valid)
    np.testing.assert_array_equal(held[:, 0], [1, 1, 1, 1, 4, 4])
    assert np.isnan(hold_last_valid(values, np.zeros(6, dtype=bool))).all()


def test_camera_only_recovers_the_root_of_an_upright_mean_body_with_any_heading() -> None:
    n = 8
    rng = np.random.default_rng(5)
    rot_local = np.broadcast_to(np.eye(3), (n, N_JOINTS, 3, 3)).copy()
    rot_local[:, 0] = Rotation.from_euler("Y", rng.uniform(-np.pi, np.pi, (n, 1))).as_matrix()
    rot_local[:, 18] = Rotation.from_rotvec(rng.normal(0, 0.5, (n, 3))).as_matrix()  # arms move
    root_m = rng.normal(0, 1.0, (n, 3)) + [0.0, 0.95, 0.0]
    pos_m, rot_world = forward_kinematics(rot_local, MEAN_BODY, root_m)
    # Any rigid camera pose: the method maps back to the world through it.
    rot_cw = Rotation.random(random_state=rng).as_matrix()
    t_cw = np.array([0.2, -0.5, 4.0])
    p_c_m = coco17_from_body(pos_m, rot_world) @ rot_cw.T + t_cw
    conf = np.ones((n, 17))
    np.testing.assert_allclose(camera_only_root(p_c_m, conf, rot_cw, t_cw), root_m, atol=1e-9)
    # A frame without a hip holds the previous estimate.
    conf[3, 12] = 0.0
    held = camera_only_root(p_c_m, conf, rot_cw, t_cw)
    np.testing.assert_allclose(held[3], root_m[2], atol=1e-9)


def test_camera_only_method_uses_the_subjects_own_shape() -> None:
    # A tall subject: the mean body's hip-centre-to-pelvis offset would put its root 1.6 cm off.
    n = 6
    shape = MEAN_BODY.scaled(1.15)
    rot_local = np.broadcast_to(np.eye(3), (n, N_JOINTS, 3, 3)).copy()
    root_m = np.tile([0.0, 1.05, 0.0], (n, 1))
    pos_m, rot_world = forward_kinematics(rot_local, shape, root_m)
    camera = look_at(np.array([0.0, 1.2, 3.0]), root_m[0])
    stereo = observe_body(pos_m, rot_world, OAK_D, camera, np.random.default_rng(0), "ideal")
    inputs = EvalInputs(
        fps=60.0,
        n_frames=n,
        shape=shape,
        imu=None,
        stereo=stereo,
        rot_camera_from_world=camera.rot_camera_from_world,
        t_camera_from_world_m=camera.t_camera_from_world_m,
        root_pos0_m=root_m[0],
        root_vel0_mps=np.zeros(3),
    )
    prediction = get_method("camera_only").run(inputs)
    np.testing.assert_allclose(prediction.root_pos_m, root_m, atol=1e-9)


def test_registry_refuses_duplicates_and_unknown_names() -> None:
    assert {"camera_only", "imu_dead_reckoning", "keypoint_ik", "rest_pose"} <= set(METHODS)
    with pytest.raises(MethodError, match="already registered"):
        register_method(FunctionMethod("camera_only", frozenset(), lambda inputs: Prediction()))
    with pytest.raises(MethodError, match="unknown method 'nope'"):
        get_method("nope")
    with pytest.raises(MethodError, match="expected a subset"):
        register_method(FunctionMethod("x_test", frozenset({"lidar"}), lambda inputs: Prediction()))


# --- harness -------------------------------------------------------------------------------------

REAL_FILE = "cmu_asfamc/16/16_22.bvh.gz"  # a 2.5 s walk with the subject's own bone lengths
# The model-free methods: the shipped fusion artifacts may lag the checkout's encoding (then loading them
# fails), and these tests are about the harness, not about the trained models.
BASELINES: tuple[str, ...] = ("camera_only", "imu_dead_reckoning", "keypoint_ik", "rest_pose")


@pytest.fixture(scope="module")
def real_bvh() -> Path:
    path = shared_data_dir() / "mocap" / REAL_FILE
    assert path.is_file(), f"{path} missing: set SIPOSE_DATA to the shared data folder"
    return path


@pytest.fixture(scope="module")
def report(real_bvh: Path) -> dict:
    settings = EvalSettings(methods=BASELINES, seconds_per_file=1.5, seed=3)
    return evaluate([real_bvh], settings, progress=False)


def test_find_bvh_files_refuses_missing_paths_empty_folders_and_other_files(tmp_path: Path) -> None:
    with pytest.raises(EvalError, match="does not exist"):
        find_bvh_files([tmp_path / "nope.bvh"])
    with pytest.raises(EvalError, match="holds no .bvh"):
        find_bvh_files([tmp_path])
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(EvalError, match="not a BVH file"):
        find_bvh_files([tmp_path / "notes.txt"])
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "b" / "x.bvh.gz").write_bytes(b"")
    (tmp_path / "a" / "y.BVH").write_bytes(b"")
    keys = [key for _, key in find_bvh_files([tmp_path / "a"])]
    assert keys == ["a/b/x.bvh.gz", "a/y.BVH"]


def test_report_layout_and_nulls(report: dict) -> None:
    assert set(report["conditions"]) == set(CONDITION_NAMES)
    assert any("no PVE" in note for note in report["notes"])
    for block in report["conditions"].values():
        rows = block["methods"]
        assert set(rows) == set(BASELINES)  # every baseline has its inputs under every condition
        for row in rows.values():
            assert set(row) == {*METRIC_KEYS, "per_joint_mm", *CONTACT_KEYS, "frames"}
            assert row["frames"] == 90
            # per_joint_mm: 24 floats exactly where there is a pose, averaging to its JPE (rounded to 0.01)
            if row["jpe_mm"] is None:
                assert row["per_joint_mm"] is None
            else:
                assert len(row["per_joint_mm"]) == N_JOINTS
                assert all(isinstance(v, float) for v in row["per_joint_mm"])
                assert np.mean(row["per_joint_mm"]) == pytest.approx(row["jpe_mm"], abs=0.01)
            for key in CONTACT_KEYS:
                assert row[key] is None or (isinstance(row[key], float) and 0.0 <= row[key] <= 1.0)
        # only keypoint_ik estimates contact; the others have no contact row at all
        for name in ("camera_only", "imu_dead_reckoning", "rest_pose"):
            assert all(rows[name][key] is None for key in CONTACT_KEYS)
        assert rows["camera_only"]["jpe_mm"] is None and rows["camera_only"]["fs_mm"] is None
        assert rows["imu_dead_reckoning"]["angle_deg"] is None
        assert rows["rest_pose"]["te_cm"] is None and rows["rest_pose"]["jerk_km_s3"] == pytest.approx(0.0)
        assert rows["rest_pose"]["jpe_mm"] > 20.0  # walking is far from a T-pose
        # the masked joints (the root among them) are identity in both: no error there
        assert rows["rest_pose"]["per_joint_mm"][0] == 0.0
    assert report["inputs"]["n_files"] == 1 and report["inputs"]["frames"] == 90
    # ideal keypoints: keypoint_ik's feet stand when the labels say so (F1 measured 0.86 on these 1.5 s)
    assert report["conditions"]["ideal"]["methods"]["keypoint_ik"]["contact_f1"] > 0.7
    json.dumps(report)  # JSON-able as it stands


def test_camera_only_translation_error_grows_with_the_keypoint_noise(report: dict) -> None:
    te = {cond: block["methods"]["camera_only"]["te_cm"] for cond, block in report["conditions"].items()}
    # Ideal keypoints: only the pelvis's pitch, which the two hips cannot see, turns the hip-to-pelvis offset.
    assert te["ideal"] < 2.0
    # Per-axis Gaussian noise on the two hips, averaged: |e| ~ sigma * 1.6 / sqrt(2) -> ~5.6 and ~17 cm.
    assert 3.0 < te["noise5"] < 9.0
    assert 10.0 < te["noise15"] < 26.0
    assert te["ideal"] < te["stereo"] < te["noise15"]


def test_dead_reckoning_drifts(report: dict, real_bvh: Path) -> None:
    short = report["conditions"]["ideal"]["methods"]["imu_dead_reckoning"]["te_cm"]
    assert 0.0 < short
    longer = evaluate(
        [real_bvh],
        EvalSettings(conditions=("ideal",), methods=("imu_dead_reckoning",), seconds_per_file=2.4, seed=3),
        progress=False,
    )
    assert longer["conditions"]["ideal"]["methods"]["imu_dead_reckoning"]["te_cm"] > short


def test_same_seed_same_report(report: dict, real_bvh: Path) -> None:
    again = evaluate(
        [real_bvh], EvalSettings(methods=BASELINES, seconds_per_file=1.5, seed=3), progress=False
    )
    assert again["conditions"] == report["conditions"]
    other = evaluate(
        [real_bvh], EvalSettings(methods=BASELINES, seconds_per_file=1.5, seed=4), progress=False
    )
    assert other["conditions"]["noise5"] != report["conditions"]["noise5"]


def test_unloadable_files_are_skipped_and_counted(tmp_path: Path, real_bvh: Path) -> None:
    (tmp_path / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    settings = EvalSettings(conditions=("ideal",), methods=("camera_only",), seconds_per_file=0.5)
    with pytest.warns(UserWarning, match="broken.bvh"), pytest.raises(EvalError, match="none of the 1"):
        evaluate([tmp_path], settings, progress=False)
    with pytest.warns(UserWarning, match="broken.bvh"):
        rep = evaluate([tmp_path, real_bvh], settings, progress=False)
    assert rep["inputs"]["n_skipped"] == 1 and rep["inputs"]["n_files"] == 1
    with pytest.raises(EvalError, match="unknown method"):
        evaluate([real_bvh], EvalSettings(methods=("nope",)), progress=False)


def test_cli_writes_the_report_and_prints_the_table(
    tmp_path: Path, real_bvh: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = argparse.ArgumentParser(prog="sipose")
    cli_eval.register(parser.add_subparsers(dest="group"))
    out = tmp_path / "r" / "report.json"
    argv = ["eval", "--bvh", str(real_bvh), "--condition", "ideal", "--condition", "noise15"]
    argv += ["--methods", *BASELINES, "--seconds-per-file", "0.5", "--report", str(out), "--no-progress"]
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    written = json.loads(out.read_text())
    assert set(written["conditions"]) == {"ideal", "noise15"}
    assert format_table(written) in printed
    assert "camera_only" in printed and "no PVE" in printed


# --- the floor -----------------------------------------------------------------------------------


def test_floor_height_is_a_low_percentile_of_the_planted_foot_heights() -> None:
    left, right = FOOT_JOINTS
    pos_m = np.full((5, N_JOINTS, 3), 9.0)  # every other joint far off: only the feet may count
    pos_m[:, left, 1] = [0.10, 0.02, 0.03, 0.40, 0.05]
    pos_m[:, right, 1] = [0.04, 0.50, 0.01, 0.12, 0.30]
    contact = np.array([[0, 1], [1, 0], [1, 1], [0, 1], [1, 0]], dtype=bool)
    # planted: 0.01 0.02 0.03 0.04 0.05 0.12 (0.40 and 0.50 are lifted) -> the 5th percentile, 0.015 (a box
    # climbed would raise the median, not the ground)
    planted = [0.02, 0.03, 0.05, 0.04, 0.01, 0.12]
    assert floor_height_m(pos_m, contact) == pytest.approx(np.percentile(planted, 5.0), abs=1e-12)
    assert floor_height_m(pos_m, contact) == pytest.approx(0.0125, abs=1e-12)
    assert floor_height_m(pos_m, np.zeros((5, 2), dtype=bool)) is None


def test_inputs_carry_a_floor_under_the_real_feet(real_bvh: Path) -> None:
    motion = load_motion(real_bvh)
    session = synthesize_session(motion, ("ideal",), 0, REAL_FILE, SynthSettings())
    floor_y_m = _inputs_for(session, "ideal").floor_y_m
    assert floor_y_m is not None and np.isfinite(floor_y_m)
    feet_y_m = motion.pos_world_m[:, list(FOOT_JOINTS), 1]
    # a walk stands on its floor: the lowest foot within a few cm of it, the median foot not far above
    assert abs(floor_y_m - feet_y_m.min()) < 0.03
    assert floor_y_m <= np.median(feet_y_m) + 1e-9
