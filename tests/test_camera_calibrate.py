"""Checkerboard stereo calibration on images rendered from a known stereo rig, and `sipose camera`.

The renderer projects a planar board (cv2.projectPoints, with lens distortion) at several poses into the
left and right cameras of a rig with different intrinsics, a small rotation and a 75 mm baseline, fills
the squares at 4x resolution and averages down (sub-pixel edges), then adds sensor noise.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest

from edge import cli_camera
from edge.camera.calibrate import Board, calibrate_stereo, find_corners, pairs_from_dirs, pairs_from_video
from edge.camera.source import CalibrationError, Rectifier, StereoCalibration
from edge.cli import CliError

SIZE_PX = (640, 400)
BOARD = Board(9, 6, 0.025)
K_L = np.array([[440.0, 0.0, 322.0], [0.0, 441.0, 198.0], [0.0, 0.0, 1.0]])
K_R = np.array([[443.0, 0.0, 318.0], [0.0, 443.0, 203.0], [0.0, 0.0, 1.0]])
D_L = np.array([-0.05, 0.02, 0.0, 0.0, 0.0])
D_R = np.array([-0.04, 0.015, 0.0, 0.0, 0.0])
ROT_RIGHT_FROM_LEFT = cv2.Rodrigues(np.radians([0.5, -1.0, 0.3]))[0]
T_RIGHT_FROM_LEFT_M = np.array([-0.075, 0.001, 0.0005])
TRUE_BASELINE_M = float(np.linalg.norm(T_RIGHT_FROM_LEFT_M))
FOCAL_TOLERANCE = 0.01  # relative
BASELINE_TOLERANCE = 0.01  # relative


def render_board(
    k: np.ndarray, dist: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, supersample: int = 4
) -> np.ndarray:
    """A grey image of BOARD (a white card with a one-square margin) seen by camera (k, dist)."""
    w, h = SIZE_PX
    k_hi = k.copy()
    k_hi[:2, :2] *= supersample
    k_hi[:2, 2] = supersample * k[:2, 2] + (supersample - 1) / 2  # pixel centres of the fine grid
    image = np.full((h * supersample, w * supersample), 110, np.uint8)
    sq = BOARD.square_m

    def quad(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], np.float64)
        px, _ = cv2.projectPoints(corners, rvec, tvec, k_hi, dist)
        return np.round(px.reshape(-1, 2) * 16).astype(np.int32)  # 4 fractional bits

    card = quad(-2 * sq, -2 * sq, (BOARD.cols + 1) * sq, (BOARD.rows + 1) * sq)
    cv2.fillConvexPoly(image, card, 235, cv2.LINE_8, 4)
    for i in range(BOARD.cols + 1):
        for j in range(BOARD.rows + 1):
            if (i + j) % 2 == 0:
                x0, y0 = (i - 1) * sq, (j - 1) * sq
                cv2.fillConvexPoly(image, quad(x0, y0, x0 + sq, y0 + sq), 20, cv2.LINE_8, 4)
    return cv2.resize(image, SIZE_PX, interpolation=cv2.INTER_AREA)


def render_pairs(n_poses: int, seed: int = 3) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    centre = np.array([(BOARD.cols - 1) * BOARD.square_m / 2, (BOARD.rows - 1) * BOARD.square_m / 2, 0.0])
    pairs = []
    for _ in range(n_poses):
        rot = cv2.Rodrigues(np.radians(rng.uniform(-30, 30, 3) * np.array([1.0, 1.0, 0.5])))[0]
        position_m = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.08, 0.08), rng.uniform(0.55, 0.9)])
        t_left = position_m - rot @ centre
        rot_right = ROT_RIGHT_FROM_LEFT @ rot
        t_right = ROT_RIGHT_FROM_LEFT @ t_left + T_RIGHT_FROM_LEFT_M
        left = render_board(K_L, D_L, cv2.Rodrigues(rot)[0], t_left)
        right = render_board(K_R, D_R, cv2.Rodrigues(rot_right)[0], t_right)
        noisy = [
            np.clip(im + rng.normal(0.0, 2.0, im.shape), 0, 255).astype(np.uint8) for im in (left, right)
        ]
        pairs.append((noisy[0], noisy[1]))
    return pairs


@pytest.fixture(scope="module")
def pairs() -> list[tuple[np.ndarray, np.ndarray]]:
    return render_pairs(14)


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="sipose")
    groups = parser.add_subparsers(dest="group")
    cli_camera.register(groups)
    args = parser.parse_args(argv)
    return int(args.func(args))


def test_calibration_recovers_focal_length_and_baseline(pairs: list[tuple[np.ndarray, np.ndarray]]) -> None:
    report = calibrate_stereo(pairs, BOARD)
    raw = report.calibration.raw
    assert raw is not None
    assert report.n_boards == report.n_used == 14
    assert report.rms_px < 0.3
    for k_est, k_true in ((raw.intrinsics_l, K_L), (raw.intrinsics_r, K_R)):
        assert abs(k_est[0, 0] / k_true[0, 0] - 1) < FOCAL_TOLERANCE
        assert abs(k_est[1, 1] / k_true[1, 1] - 1) < FOCAL_TOLERANCE
    assert abs(report.calibration.baseline_m / TRUE_BASELINE_M - 1) < BASELINE_TOLERANCE
    rot_error_deg = np.degrees(
        np.linalg.norm(cv2.Rodrigues(raw.rot_right_from_left @ ROT_RIGHT_FROM_LEFT.T)[0])
    )
    assert rot_error_deg < 0.2


def test_rectified_board_corners_share_rows_and_give_true_depth(
    pairs: list[tuple[np.ndarray, np.ndarray]],
) -> None:
    calibration = calibrate_stereo(pairs, BOARD).calibration
    rectifier = Rectifier(calibration)
    # A pose not used for the calibration.
    left, right = rectifier.rectify(*render_pairs(1, seed=99)[0])
    corners_l, corners_r = find_corners(left, BOARD), find_corners(right, BOARD)
    assert corners_l is not None and corners_r is not None
    xy_l, xy_r = corners_l.reshape(-1, 2), corners_r.reshape(-1, 2)
    assert np.abs(xy_l[:, 1] - xy_r[:, 1]).max() < 0.5  # rectified: corresponding points on one row
    disparity_px = xy_l[:, 0] - xy_r[:, 0]
    assert np.all(disparity_px > 0)  # the right camera at +x, as edge.perception.lifting assumes
    depth_m = calibration.intrinsics[0, 0] * calibration.baseline_m / disparity_px
    assert 0.4 < depth_m.mean() < 1.1


def test_too_few_boards_are_refused_with_the_counts(pairs: list[tuple[np.ndarray, np.ndarray]]) -> None:
    blank = np.full(SIZE_PX[::-1], 110, np.uint8)
    with pytest.raises(CalibrationError, match="only 3 of 5 pairs; need at least 8"):
        calibrate_stereo(pairs[:3] + [(blank, blank)] * 2, BOARD)
    # The wrong board size finds nothing in these images.
    with pytest.raises(CalibrationError, match="only 0 of 4"):
        calibrate_stereo(pairs[:4], Board(7, 5, 0.025))


def test_board_parse() -> None:
    assert Board.parse("9x6", 25) == Board(9, 6, 0.025)
    with pytest.raises(CalibrationError, match="COLSxROWS"):
        Board.parse("9by6", 25)
    with pytest.raises(CalibrationError, match="positive square"):
        Board.parse("9x6", 0)


def test_cli_calibrate_from_image_folders_and_video(tmp_path, pairs, capsys) -> None:  # type: ignore[no-untyped-def]
    left_dir, right_dir = tmp_path / "left", tmp_path / "right"
    left_dir.mkdir()
    right_dir.mkdir()
    for i, (left, right) in enumerate(pairs):
        cv2.imwrite(str(left_dir / f"{i:03d}.png"), left)
        cv2.imwrite(str(right_dir / f"{i:03d}.png"), right)
    assert len(list(pairs_from_dirs(left_dir, right_dir))) == len(pairs)
    out = tmp_path / "calib.json"
    argv = ["camera", "calibrate", "--left-dir", str(left_dir), "--right-dir", str(right_dir)]
    assert run_cli(argv + ["--board", "9x6", "--square-mm", "25", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "stereo RMS reprojection error" in printed
    from_dirs = StereoCalibration.load(out)
    assert abs(from_dirs.baseline_m / TRUE_BASELINE_M - 1) < BASELINE_TOLERANCE

    video = tmp_path / "sbs.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (2 * SIZE_PX[0], SIZE_PX[1]))
    assert writer.isOpened()
    for left, right in pairs:
        writer.write(cv2.cvtColor(np.hstack([left, right]), cv2.COLOR_GRAY2BGR))
    writer.release()
    assert len(list(pairs_from_video(video, every=2))) == 7
    out_video = tmp_path / "calib_video.json"
    argv = [
        "camera",
        "calibrate",
        "--video",
        str(video),
        "--every",
        "1",
        "--board",
        "9x6",
        "--square-mm",
        "25",
    ]
    assert run_cli(argv + ["--out", str(out_video)]) == 0
    from_video = StereoCalibration.load(out_video)
    np.testing.assert_allclose(from_video.intrinsics, from_dirs.intrinsics, rtol=1e-6)

    assert run_cli(["camera", "info", str(out_video)]) == 0
    assert f"baseline: {from_video.baseline_m * 1000:.2f} mm" in capsys.readouterr().out

    with pytest.raises(CliError, match="calibration refused: .* only 0 of 2 pairs"):
        run_cli(
            [
                "camera",
                "calibrate",
                "--video",
                str(video),
                "--every",
                "7",
                "--board",
                "8x5",
                "--square-mm",
                "25",
            ]
            + ["--out", str(tmp_path / "never.json")]
        )
    assert not (tmp_path / "never.json").exists()
