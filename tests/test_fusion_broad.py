"""The pod's orientation fusion on the real BROAD recordings, scored against their optical ground truth.

The pod's fusion runs as the pod runs it: the `pod-sim` binary (pod-core's VQF) offline on the raw
samples, its SAMPLE reports decoded by `edge.pods.protocol`. It must stay under thresholds set 25 % above
what was measured, agree with the `vqf` package (the authors' implementation of the same filter), and beat
the Madgwick baseline on inclination, which it does on every trial (heading: see README/firmware table;
on trial 30 the 6D Madgwick drifts less in heading than VQF, so heading is not compared).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge.body.rotations import quat_mul
from edge.pods import fusion_eval
from edge.pods.fusion_eval import (
    FusionRun,
    OrientationErrors,
    broad_trial_paths,
    load_broad_trial,
    orientation_errors,
    quat_about_z,
    run_madgwick,
    run_pod_fusion,
    run_vqf_python,
)
from edge.pods.madgwick import Madgwick, MadgwickSettings

TRIALS = (
    "02_undisturbed_slow_rotation_B",
    "16_undisturbed_fast_translation_B",
    "30_disturbed_stationary_magnet_C",
)
# Measured (VQF pod, inclination / heading RMS, deg): 0.40 / 0.46, 0.50 / 0.38, 1.26 / 5.07; +25 %.
POD_MAX_INCLINATION_RMS_DEG = {TRIALS[0]: 0.50, TRIALS[1]: 0.63, TRIALS[2]: 1.58}
POD_MAX_HEADING_RMS_DEG = {TRIALS[0]: 0.58, TRIALS[1]: 0.48, TRIALS[2]: 6.34}
# pod-core (f32, vqf-rs) against the vqf package (f64, C++): measured 0.010 deg RMS, 0.064 deg worst.
POD_VS_REFERENCE_RMS_DEG = 0.05
POD_VS_REFERENCE_MAX_DEG = 0.25
POD_VS_REFERENCE_FIGURE_DEG = 0.05


def _angle_deg(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    return np.degrees(2.0 * np.arccos(np.clip(np.abs(np.sum(qa * qb, axis=-1)), 0.0, 1.0)))


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[fusion_eval.BroadTrial, FusionRun, FusionRun, FusionRun]]:
    """Every trial through the three methods, once for the module."""
    try:
        binary = fusion_eval.require_pod_sim()
    except fusion_eval.FusionEvalError as err:
        pytest.fail(str(err))
    paths = broad_trial_paths()
    assert tuple(p.stem for p in paths) == TRIALS, f"BROAD trials present: {[p.stem for p in paths]}"
    out = {}
    for path in paths:
        trial = load_broad_trial(path)
        out[trial.name] = (trial, run_pod_fusion(trial, binary), run_vqf_python(trial), run_madgwick(trial))
    return out


@pytest.mark.parametrize("name", TRIALS)
def test_pod_fusion_under_thresholds(runs, name):
    trial, pod, _, _ = runs[name]
    # 200 Hz reports from 285.7 Hz samples over the whole trial.
    duration_s = len(trial.gyr_sensor_rps) / trial.rate_hz
    assert len(pod.sample_index) == pytest.approx(200 * duration_s, rel=0.01)
    errors = orientation_errors(trial, pod)
    assert errors.scored_count > 15000
    assert errors.inclination_rms_deg < POD_MAX_INCLINATION_RMS_DEG[name], errors
    assert errors.heading_rms_deg < POD_MAX_HEADING_RMS_DEG[name], errors


@pytest.mark.parametrize("name", TRIALS)
def test_pod_fusion_agrees_with_python_vqf(runs, name):
    trial, pod, reference, _ = runs[name]
    diff_deg = _angle_deg(pod.quat_world_from_sensor, reference.quat_world_from_sensor[pod.sample_index])
    assert math.sqrt(float(np.mean(diff_deg**2))) < POD_VS_REFERENCE_RMS_DEG
    assert float(diff_deg.max()) < POD_VS_REFERENCE_MAX_DEG
    pod_errors = orientation_errors(trial, pod)
    ref_errors = orientation_errors(trial, reference)
    assert pod_errors.inclination_rms_deg == pytest.approx(
        ref_errors.inclination_rms_deg, abs=POD_VS_REFERENCE_FIGURE_DEG
    )
    assert pod_errors.heading_rms_deg == pytest.approx(
        ref_errors.heading_rms_deg, abs=POD_VS_REFERENCE_FIGURE_DEG
    )


@pytest.mark.parametrize("name", TRIALS)
def test_pod_fusion_beats_madgwick_on_inclination(runs, name):
    trial, pod, _, madgwick = runs[name]
    pod_errors = orientation_errors(trial, pod)
    madgwick_errors = orientation_errors(trial, madgwick)
    assert pod_errors.inclination_rms_deg < madgwick_errors.inclination_rms_deg


def test_table_lists_every_trial_and_method(runs):
    rows = [
        fusion_eval.EvalRow(name, method, orientation_errors(trial, run), run.runtime_s)
        for name, (trial, *method_runs) in runs.items()
        for method, run in zip(
            (fusion_eval.METHOD_POD, fusion_eval.METHOD_VQF_PY, fusion_eval.METHOD_MADGWICK),
            method_runs,
            strict=True,
        )
    ]
    table = fusion_eval.format_table(rows, markdown=True)
    assert table.count("\n") == 1 + 3 * 3
    for name in TRIALS:
        assert name in table


# --- the metric and the baseline, on synthetic data where the answer is known -------------------------


def _random_quats(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _synthetic_trial(quat_ref: np.ndarray) -> fusion_eval.BroadTrial:
    n = len(quat_ref)
    return fusion_eval.BroadTrial(
        "synthetic", 100.0, np.zeros((n, 3)), np.zeros((n, 3)), quat_ref, np.ones(n, bool)
    )


def test_metric_removes_misalignment_and_heading_offset_only():
    ref = _random_quats(2000, seed=1)
    misalignment = _random_quats(1, seed=2)[0]
    est = quat_mul(quat_about_z(2.0), quat_mul(ref, misalignment))
    trial = _synthetic_trial(ref)
    exact = orientation_errors(trial, FusionRun(np.arange(len(ref)), est, 0.0))
    assert exact.inclination_rms_deg < 1e-3 and exact.heading_rms_deg < 1e-3
    # A known error on top: 2 deg of tilt (about world x) on every sample, 3 deg of heading on half.
    tilt = np.array([math.cos(math.radians(1.0)), math.sin(math.radians(1.0)), 0.0, 0.0])
    heading = np.where(
        np.arange(len(ref))[:, None] % 2 == 0, quat_about_z(math.radians(3.0)), quat_about_z(0.0)
    )
    wrong = quat_mul(heading, quat_mul(tilt, est))
    errors = orientation_errors(trial, FusionRun(np.arange(len(ref)), wrong, 0.0))
    assert errors.inclination_rms_deg == pytest.approx(2.0, abs=0.05)
    # The constant part of the heading error (its mean, 1.5 deg) is the offset; +-1.5 deg remains.
    assert errors.heading_rms_deg == pytest.approx(1.5, abs=0.1)


def test_metric_scores_only_movement_samples_with_ground_truth():
    ref = _random_quats(1000, seed=3)
    ref[::10] = np.nan  # markers lost
    trial = _synthetic_trial(ref)
    trial.movement[500:] = False
    run = FusionRun(np.arange(len(ref)), np.nan_to_num(ref, nan=1.0), 0.0)
    errors: OrientationErrors = orientation_errors(trial, run)
    assert errors.scored_count == 450


def test_madgwick_tracks_rotation_and_tilt():
    # Still and tilted 40 deg about x: the filter settles on the accelerometer's tilt.
    tilt_rad = math.radians(40.0)
    acc = (0.0, 9.81 * math.sin(tilt_rad), 9.81 * math.cos(tilt_rad))
    filt = Madgwick(MadgwickSettings(beta=0.1, init_from_first_acc=False))
    for _ in range(4000):
        q = filt.update((0.0, 0.0, 0.0), acc, 0.01)
    assert _angle_deg(np.array(q), np.array([math.cos(tilt_rad / 2), math.sin(tilt_rad / 2), 0, 0])) < 0.5
    # Level, turning 90 deg/s about z for 1 s: the gyro integrates to a 90 deg heading change.
    filt = Madgwick()
    for _ in range(100):
        q = filt.update((0.0, 0.0, math.radians(90.0)), (0.0, 0.0, 9.81), 0.01)
    assert _angle_deg(np.array(q), quat_about_z(math.radians(90.0))) < 0.5
