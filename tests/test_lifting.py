"""Stereo lifting (edge.perception.lifting): hand-computed cases, cv2.triangulatePoints as the oracle,
the paper's confidence weights, and impossible inputs that must zero the confidence without a warning."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from edge.errors import SiposeError
from edge.perception.lifting import (
    LiftingError,
    depth_from_disparity,
    fuse_root_relative,
    fusion_weight,
    lift_stereo,
)

FX_PX, CX_PX, CY_PX, BASELINE_M = 880.0, 640.0, 400.0, 0.075
K = np.array([[FX_PX, 0.0, CX_PX], [0.0, FX_PX, CY_PX], [0.0, 0.0, 1.0]])
DEPTH_RANGE_M = (0.3, 15.0)


def project_pair(
    p_m: np.ndarray, k: np.ndarray = K, baseline_m: float = BASELINE_M
) -> tuple[np.ndarray, ...]:
    """Rectified pair projection done with cv2 (independent of the code under test)."""
    flat = p_m.reshape(-1, 1, 3)
    zero = np.zeros(3)
    left, _ = cv2.projectPoints(flat, zero, zero, k, None)
    right, _ = cv2.projectPoints(flat, zero, np.array([-baseline_m, 0.0, 0.0]), k, None)
    return left.reshape(p_m.shape[:-1] + (2,)), right.reshape(p_m.shape[:-1] + (2,))


def test_hand_computed_point() -> None:
    # (0.3, -0.2, 4.0): x_l = 640 + 880 * 0.3 / 4 = 706, y = 400 - 880 * 0.2 / 4 = 356,
    # x_r = 640 + 880 * 0.225 / 4 = 689.5, disparity 16.5 px, z = 880 * 0.075 / 16.5 = 4.0.
    p2d_l = np.array([[706.0, 356.0]])
    p2d_r = np.array([[689.5, 356.0]])
    p_c, c_c = lift_stereo(p2d_l, p2d_r, np.array([0.9]), np.array([0.7]), K, BASELINE_M, DEPTH_RANGE_M)
    np.testing.assert_allclose(p_c, [[0.3, -0.2, 4.0]], atol=1e-12)
    np.testing.assert_allclose(c_c, [0.8])
    depth_m, disparity_px = depth_from_disparity(np.array([706.0]), np.array([689.5]), FX_PX, BASELINE_M)
    np.testing.assert_allclose(disparity_px, [16.5])
    np.testing.assert_allclose(depth_m, [4.0])


def triangulate_cv2(p2d_l: np.ndarray, p2d_r: np.ndarray) -> np.ndarray:
    proj_l = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    proj_r = K @ np.hstack([np.eye(3), np.array([[-BASELINE_M], [0.0], [0.0]])])
    hom = cv2.triangulatePoints(proj_l, proj_r, p2d_l.reshape(-1, 2).T, p2d_r.reshape(-1, 2).T)
    return (hom[:3] / hom[3]).T


@pytest.mark.parametrize("x_noise_px", [0.0, 0.8])
def test_matches_cv2_triangulate_points(x_noise_px: float) -> None:
    rng = np.random.default_rng(7)
    n = 500
    z_m = rng.uniform(0.5, 10.0, n)
    p_m = np.stack([rng.uniform(-0.6, 0.6, n) * z_m, rng.uniform(-0.4, 0.4, n) * z_m, z_m], axis=-1)
    p2d_l, p2d_r = project_pair(p_m)
    # Noise along x only keeps both rays in one epipolar plane, so they still intersect exactly and the
    # paper's formula and the DLT must agree; without noise both must give back the points.
    p2d_l[:, 0] += x_noise_px * rng.standard_normal(n)
    p2d_r[:, 0] += x_noise_px * rng.standard_normal(n)
    conf_l, conf_r = rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, n)
    p_c, c_c = lift_stereo(p2d_l, p2d_r, conf_l, conf_r, K, BASELINE_M, (0.1, 1e6))
    ok = c_c > 0
    oracle = triangulate_cv2(p2d_l, p2d_r)
    if x_noise_px == 0.0:
        assert ok.all()
        np.testing.assert_allclose(p_c, p_m, rtol=1e-9, atol=0)
    else:
        assert ok.mean() > 0.95  # a few far points get a disparity <= 0 from the noise
    rel = np.linalg.norm(p_c[ok] - oracle[ok], axis=-1) / np.linalg.norm(oracle[ok], axis=-1)
    assert rel.max() < 1e-9
    np.testing.assert_allclose(c_c[ok], 0.5 * (conf_l + conf_r)[ok])


def test_confidence_weights_pick_between_the_two_rays() -> None:
    # y differs between the images (a detector error): the paper's p_C blends the two back-projections.
    p2d_l = np.array([[706.0, 356.0]])
    p2d_r = np.array([[689.5, 378.0]])  # 22 px lower
    z = 4.0
    y_left, y_right = z * (356.0 - CY_PX) / FX_PX, z * (378.0 - CY_PX) / FX_PX  # -0.2 and -0.1
    for c_l, c_r in ((0.75, 0.25), (1.0, 0.0001), (0.2, 0.6)):
        p_c, c_c = lift_stereo(p2d_l, p2d_r, np.array([c_l]), np.array([c_r]), K, BASELINE_M, DEPTH_RANGE_M)
        lam = c_l / (c_l + c_r)
        np.testing.assert_allclose(p_c[0], [0.3, lam * y_left + (1 - lam) * y_right, z], atol=1e-12)
        np.testing.assert_allclose(c_c, [(c_l + c_r) / 2])


def test_fuse_root_relative_weights() -> None:
    a = np.array([[[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]])  # (1, 2, 3)
    b = np.array([[[5.0, -2.0, 7.0], [4.0, 4.0, 4.0]]])
    out = fuse_root_relative(a, b, np.array([[0.75, 0.0]]), np.array([[0.25, 0.0]]))
    np.testing.assert_allclose(out[0, 0], 0.75 * a[0, 0] + 0.25 * b[0, 0])
    np.testing.assert_allclose(out[0, 1], [2.0, 2.0, 2.0])  # both 0: the documented 50/50
    np.testing.assert_allclose(fuse_root_relative(a, b, np.ones((1, 2)), np.zeros((1, 2))), a)
    np.testing.assert_allclose(
        fusion_weight(np.array([3.0, 0.0, 0.0]), np.array([1.0, 2.0, 0.0])), [0.75, 0, 0.5]
    )


def test_impossible_points_get_zero_confidence_without_warnings() -> None:
    x_l = np.array([700.0, 700.0, 700.0, 700.0, 700.0, np.nan, np.inf, 700.0, 700.0, 700.0])
    x_r = np.array([700.0, 710.0, 699.9, 600.0, 690.0, 690.0, np.inf, 690.0, 690.0, 690.0])
    # zero disparity, negative, too far (z = 660 m), too near (z = 0.66 m < 0.7), valid, NaN, inf-inf,
    # valid but conf_l 0, valid but conf_r 0, valid but NaN confidence
    conf_l = np.array([1, 1, 1, 1, 1, 1, 1, 0, 1, np.nan])
    conf_r = np.ones(10)
    conf_r[8] = 0.0
    p2d_l = np.stack([x_l, np.full(10, 400.0)], axis=-1)
    p2d_r = np.stack([x_r, np.full(10, 400.0)], axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p_c, c_c = lift_stereo(p2d_l, p2d_r, conf_l, conf_r, K, BASELINE_M, (0.7, 15.0))
    expect_valid = np.zeros(10, dtype=bool)
    expect_valid[4] = True
    np.testing.assert_array_equal(c_c > 0, expect_valid)
    assert np.all(np.isfinite(p_c))
    np.testing.assert_array_equal(p_c[~expect_valid], 0.0)
    np.testing.assert_allclose(p_c[4, 2], FX_PX * BASELINE_M / 10.0)


def test_batched_shapes_and_argument_errors() -> None:
    rng = np.random.default_rng(3)
    p_m = np.stack([rng.uniform(-1, 1, (4, 17)), rng.uniform(-1, 1, (4, 17)), rng.uniform(2, 6, (4, 17))], -1)
    p2d_l, p2d_r = project_pair(p_m)
    p_c, c_c = lift_stereo(p2d_l, p2d_r, np.ones((4, 17)), np.ones((4, 17)), K, BASELINE_M, DEPTH_RANGE_M)
    assert p_c.shape == (4, 17, 3) and c_c.shape == (4, 17)
    np.testing.assert_allclose(p_c, p_m, rtol=1e-9)
    with pytest.raises(LiftingError, match=r"\(4, 17, 2\).*\(4, 16, 2\)"):
        lift_stereo(p2d_l, p2d_r[:, :16], np.ones((4, 17)), np.ones((4, 17)), K, BASELINE_M, DEPTH_RANGE_M)
    with pytest.raises(LiftingError, match="conf_l"):
        lift_stereo(p2d_l, p2d_r, np.ones(17), np.ones((4, 17)), K, BASELINE_M, DEPTH_RANGE_M)
    with pytest.raises(LiftingError, match="baseline_m.*-0.1"):
        lift_stereo(p2d_l, p2d_r, np.ones((4, 17)), np.ones((4, 17)), K, -0.1, DEPTH_RANGE_M)
    with pytest.raises(LiftingError, match="depth_range_m"):
        lift_stereo(p2d_l, p2d_r, np.ones((4, 17)), np.ones((4, 17)), K, BASELINE_M, (5.0, 1.0))
    with pytest.raises(SiposeError, match="intrinsics"):
        lift_stereo(p2d_l, p2d_r, np.ones((4, 17)), np.ones((4, 17)), K[:2], BASELINE_M, DEPTH_RANGE_M)
