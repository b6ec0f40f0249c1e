"""Resampling a pod's series to requested host times, with scipy's Slerp as the oracle for orientation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from edge.pods.resample import PodSeries, resample, slerp_wxyz


def random_series(n: int, seed: int, rate_hz: float = 200.0) -> PodSeries:
    rng = np.random.default_rng(seed)
    t_host_s = 1000.0 + np.arange(n) / rate_hz + rng.uniform(-1e-4, 1e-4, n)
    # A smooth-ish random rotation walk, with every other quaternion sign-flipped: same rotations, and
    # an interpolator that does not take the short way would sweep through nonsense.
    rotvec = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)
    xyzw = Rotation.from_rotvec(rotvec).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz[::2] *= -1.0
    return PodSeries(
        t_host_s=t_host_s,
        quat_world_from_sensor=wxyz,
        acc_world_mps2=rng.normal(0, 2, (n, 3)),
        gyr_sensor_rps=rng.normal(0, 1, (n, 3)),
    )


def wxyz_to_rotation(wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.concatenate([wxyz[:, 1:], wxyz[:, :1]], axis=1))


def test_orientation_matches_scipy_slerp() -> None:
    series = random_series(400, seed=1)
    rng = np.random.default_rng(2)
    t_query_s = np.sort(rng.uniform(series.t_host_s[0], series.t_host_s[-1], 1000))
    out = resample(series, t_query_s)
    assert out.valid.all()
    oracle = Slerp(series.t_host_s, wxyz_to_rotation(series.quat_world_from_sensor))(t_query_s)
    angle_rad = (wxyz_to_rotation(out.quat_world_from_sensor) * oracle.inv()).magnitude()
    assert np.max(angle_rad) < 1e-9
    np.testing.assert_allclose(np.linalg.norm(out.quat_world_from_sensor, axis=1), 1.0, atol=1e-12)


def test_acc_and_gyr_are_linear() -> None:
    series = random_series(100, seed=3)
    t_query_s = np.linspace(series.t_host_s[0], series.t_host_s[-1], 333)
    out = resample(series, t_query_s)
    for got, src in (
        (out.acc_world_mps2, series.acc_world_mps2),
        (out.gyr_sensor_rps, series.gyr_sensor_rps),
    ):
        for axis in range(3):
            np.testing.assert_allclose(got[:, axis], np.interp(t_query_s, series.t_host_s, src[:, axis]))


def test_exact_sample_times_return_the_samples() -> None:
    series = random_series(50, seed=4)
    out = resample(series, series.t_host_s)
    assert out.valid.all()
    np.testing.assert_allclose(out.acc_world_mps2, series.acc_world_mps2, atol=1e-12)
    same_rotation = np.abs(np.sum(out.quat_world_from_sensor * series.quat_world_from_sensor, axis=1))
    np.testing.assert_allclose(same_rotation, 1.0, atol=1e-12)


def test_outside_the_data_is_flagged_not_extrapolated() -> None:
    series = random_series(50, seed=5)
    t_query_s = np.array([series.t_host_s[0] - 1e-3, series.t_host_s[10], series.t_host_s[-1] + 1e-3])
    out = resample(series, t_query_s)
    assert out.valid.tolist() == [False, True, False]
    assert np.isnan(out.quat_world_from_sensor[[0, 2]]).all()
    assert np.isnan(out.acc_world_mps2[[0, 2]]).all()


def test_across_a_gap_is_flagged() -> None:
    series = random_series(200, seed=6)
    keep = np.ones(200, dtype=bool)
    keep[100:130] = False  # 150 ms missing
    holed = PodSeries(
        series.t_host_s[keep],
        series.quat_world_from_sensor[keep],
        series.acc_world_mps2[keep],
        series.gyr_sensor_rps[keep],
    )
    t_query_s = np.array([series.t_host_s[50], series.t_host_s[115], series.t_host_s[150]])
    out = resample(holed, t_query_s, max_gap_s=0.05)
    assert out.valid.tolist() == [True, False, True]
    assert resample(holed, t_query_s, max_gap_s=0.5).valid.all()


def test_empty_series_and_single_sample() -> None:
    empty = PodSeries(np.zeros(0), np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, 3)))
    assert not resample(empty, np.array([1.0, 2.0])).valid.any()
    one = PodSeries(np.array([1.0]), np.array([[1.0, 0, 0, 0]]), np.ones((1, 3)), np.ones((1, 3)))
    assert resample(one, np.array([1.0, 1.1])).valid.tolist() == [True, False]


def test_slerp_endpoints_and_midpoint() -> None:
    q0 = np.array([[1.0, 0.0, 0.0, 0.0]])
    q1 = np.array([[np.cos(0.5), np.sin(0.5), 0.0, 0.0]])  # 1 rad about x
    mid = slerp_wxyz(q0, -q1, np.array([0.5]))  # -q1: the short way is still 0.5 rad
    np.testing.assert_allclose(np.abs(mid), [[np.cos(0.25), np.sin(0.25), 0, 0]], atol=1e-12)
    np.testing.assert_allclose(slerp_wxyz(q0, q1, np.array([1.0])), q1, atol=1e-12)


def test_series_shape_is_checked() -> None:
    with pytest.raises(ValueError, match="quat_world_from_sensor"):
        PodSeries(np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="strictly increasing"):
        PodSeries(np.array([1.0, 1.0]), np.zeros((2, 4)), np.zeros((2, 3)), np.zeros((2, 3)))
