"""The trained eval methods (edge.eval.fusion_methods) with tiny exported models, on real mocap."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from edge.eval import fusion_methods
from edge.eval.harness import EvalSettings, _inputs_for, evaluate
from edge.eval.methods import METHODS
from edge.eval.synthesis import SynthSettings, synthesize_session, truncate_motion
from edge.fusion.inference import FusionModel
from edge.mocap.retarget import load_motion
from edge.paths import shared_data_dir

pytest.importorskip("torch")

from fusionkit import export_tiny_model  # noqa: E402

REAL_FILE = "cmu_asfamc/16/16_22.bvh.gz"  # a 2.5 s walk with the subject's own bone lengths
TRAINED = ("fusion", "imu_only", "no_shape")


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("artifacts")
    export_tiny_model(folder, fusion_methods.FUSION_MODEL_NAME, use_shape=True, seed=0)
    export_tiny_model(folder, fusion_methods.NO_SHAPE_MODEL_NAME, use_shape=False, seed=1)
    return folder


@pytest.fixture(scope="module")
def real_bvh() -> Path:
    path = shared_data_dir() / "mocap" / REAL_FILE
    assert path.is_file(), f"{path} missing: set SIPOSE_DATA to the shared data folder"
    return path


@pytest.fixture(scope="module")
def registered(artifacts: Path):
    saved = dict(METHODS)
    names = fusion_methods.register_fusion_methods(artifacts)
    yield names
    METHODS.clear()
    METHODS.update(saved)


@pytest.fixture(scope="module")
def inputs(real_bvh: Path):
    motion = truncate_motion(load_motion(real_bvh), 90)
    session = synthesize_session(motion, ("stereo",), 3, "t", SynthSettings())
    return _inputs_for(session, "stereo"), motion


def test_methods_register_only_when_their_artifacts_exist(artifacts: Path, tmp_path: Path) -> None:
    assert fusion_methods.fusion_methods(tmp_path) == []
    names = [m.name for m in fusion_methods.fusion_methods(artifacts)]
    assert names == list(TRAINED)
    (tmp_path / "sipose_fusion.int8.onnx").write_bytes((artifacts / "sipose_fusion.int8.onnx").read_bytes())
    assert fusion_methods.fusion_methods(tmp_path) == []  # no NAME.json beside it
    (tmp_path / "sipose_fusion.json").write_text((artifacts / "sipose_fusion.json").read_text())
    assert [m.name for m in fusion_methods.fusion_methods(tmp_path)] == ["fusion", "imu_only"]


def test_fusion_prediction_is_the_model_and_tracker_in_the_world_frame(artifacts: Path, inputs) -> None:
    eval_inputs, motion = inputs
    method = fusion_methods.fusion_methods(artifacts)[0]
    prediction = method.run(eval_inputs)
    n = eval_inputs.n_frames
    assert prediction.rot_local.shape == (n, 24, 3, 3) and prediction.root_pos_m.shape == (n, 3)
    assert prediction.contact.shape == (n, 2) and prediction.contact.dtype == bool
    # joint 0 is the pelvis IMU's orientation in the world
    np.testing.assert_allclose(prediction.rot_local[:, 0], eval_inputs.imu.rot_world_from_bone()[:, 0])
    # a random network, but the tracker's position comes from the lifted hips and the pelvis pod: it
    # follows the true root (stereo noise), and its per-frame steps stay within the correction limit
    err_m = np.linalg.norm(prediction.root_pos_m - motion.root_pos_m, axis=1)
    assert err_m.mean() < 0.25, err_m.mean()
    steps_m = np.linalg.norm(np.diff(prediction.root_pos_m, axis=0), axis=1)
    assert np.all(np.isfinite(steps_m)) and steps_m.max() < 0.3
    # the same numbers as run_fusion on a model loaded by hand (one code path)
    model = FusionModel.load(fusion_methods.FUSION_MODEL_NAME, model_dir=artifacts)
    result = fusion_methods.run_fusion(model, eval_inputs)
    rot_cw = eval_inputs.rot_camera_from_world
    world = (result.root_pos_camera_m - eval_inputs.t_camera_from_world_m) @ rot_cw
    np.testing.assert_allclose(world, prediction.root_pos_m)


def test_imu_only_ignores_the_camera_and_fusion_does_not(artifacts: Path, inputs) -> None:
    eval_inputs, _ = inputs
    by_name = {m.name: m for m in fusion_methods.fusion_methods(artifacts)}
    shifted_m = eval_inputs.stereo.p_c_m + np.array([0.3, 0.0, 0.0])
    moved = dataclasses.replace(eval_inputs, stereo=dataclasses.replace(eval_inputs.stereo, p_c_m=shifted_m))
    imu_a = by_name["imu_only"].run(eval_inputs)
    imu_b = by_name["imu_only"].run(moved)
    np.testing.assert_array_equal(imu_a.rot_local, imu_b.rot_local)
    np.testing.assert_array_equal(imu_a.root_pos_m, imu_b.root_pos_m)
    fus_a = by_name["fusion"].run(eval_inputs)
    fus_b = by_name["fusion"].run(moved)
    assert np.abs(fus_a.root_pos_m - fus_b.root_pos_m).max() > 1e-4


def test_no_shape_runs_on_the_mean_body(artifacts: Path, inputs) -> None:
    eval_inputs, _ = inputs
    method = {m.name: m for m in fusion_methods.fusion_methods(artifacts)}["no_shape"]
    assert method.use_shape() is False
    other_body = dataclasses.replace(eval_inputs, shape=eval_inputs.shape.scaled(1.2))
    np.testing.assert_array_equal(method.run(eval_inputs).rot_local, method.run(other_body).rot_local)
    fusion = {m.name: m for m in fusion_methods.fusion_methods(artifacts)}["fusion"]
    assert fusion.use_shape() is True
    assert np.abs(fusion.run(eval_inputs).rot_local - fusion.run(other_body).rot_local).max() > 1e-6


def test_harness_runs_the_trained_methods_by_default(registered: list[str], real_bvh: Path) -> None:
    assert registered == list(TRAINED)
    settings = EvalSettings(conditions=("stereo", "dropout"), seconds_per_file=1.0, seed=3)
    report = evaluate([real_bvh], settings, progress=False)
    for block in report["conditions"].values():
        rows = block["methods"]
        assert set(TRAINED) <= set(rows)
        for name in TRAINED:
            row = rows[name]
            assert row["frames"] == 60
            for key in ("jpe_mm", "angle_deg", "sip_deg", "te_cm", "jerk_km_s3", "fs_mm"):
                assert row[key] is not None and np.isfinite(row[key]), (name, key)


def test_the_per_frame_pipeline_gives_the_sequence_numbers(artifacts: Path, inputs) -> None:
    eval_inputs, _ = inputs
    model = FusionModel.load(fusion_methods.FUSION_MODEL_NAME, model_dir=artifacts)
    result = fusion_methods.run_fusion(model, eval_inputs)
    frames = fusion_methods.frame_inputs(eval_inputs, use_shape=True, camera=True)
    pipeline = fusion_methods.FusionPipeline(model, eval_inputs.shape)
    rot_cw, t_cw = eval_inputs.rot_camera_from_world, eval_inputs.t_camera_from_world_m
    if eval_inputs.floor_y_m is not None:  # as run_fusion does
        pipeline.set_floor(rot_cw, t_cw, eval_inputs.floor_y_m)
    pipeline.reset(rot_cw @ eval_inputs.root_pos0_m + t_cw, rot_cw @ eval_inputs.root_vel0_mps)
    roots, rots = [], []
    for t in range(eval_inputs.n_frames):
        out, root = pipeline.step(fusion_methods.frame_at(frames, t), 1.0 / eval_inputs.fps)
        roots.append(root)
        rots.append(out.rot_local)
    np.testing.assert_allclose(np.stack(rots), result.rot_local, atol=1e-6)
    np.testing.assert_allclose(np.stack(roots), result.root_pos_camera_m, atol=1e-6)
