"""Checkerboard stereo calibration with OpenCV: the StereoCalibration a UVC camera needs.

Steps: find the board's inner corners in both images of each pair (findChessboardCorners, refined by
cornerSubPix), calibrate each camera alone (calibrateCamera) for a starting point, refine both with the
extrinsics (stereoCalibrate), then rectify (edge.camera.source.rectify_raw_pair, cv2.stereoRectify).
The result carries the stereo RMS reprojection error; pairs where either image misses the board are
skipped, and fewer than `min_boards` usable pairs is refused with the counts, since a calibration from a
handful of views fits their noise, not the lenses.

The board is named by its INNER corners, columns x rows ("9x6" is the classic 10 x 7-square board), and
its square size; the lens model is OpenCV's five-coefficient one with k3 fixed at 0, which suits the
narrow lenses of stereo cameras and stays well-conditioned with a few dozen views.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.camera.source import DEFAULT_DEPTH_RANGE_M, CalibrationError, StereoCalibration, rectify_raw_pair
from edge.camera.uvc import split_side_by_side

MIN_BOARDS = 8
MAX_BOARDS = 40
"""More views than this add time, not accuracy: extra pairs are thinned evenly over the input."""
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True)
class Board:
    """A planar checkerboard: inner corners per row (`cols`) and per column (`rows`), square side."""

    cols: int
    rows: int
    square_m: float

    def __post_init__(self) -> None:
        if self.cols < 3 or self.rows < 3 or not self.square_m > 0:
            raise CalibrationError(
                f"a board needs at least 3x3 inner corners and a positive square size, got "
                f"{self.cols}x{self.rows} with {self.square_m} m squares"
            )

    @classmethod
    def parse(cls, text: str, square_mm: float) -> Board:
        """From "COLSxROWS" (inner corners) and the square side in millimetres."""
        cols, sep, rows = text.lower().partition("x")
        if not (sep and cols.isdigit() and rows.isdigit()):
            raise CalibrationError(f"board {text!r} must be COLSxROWS inner corners, e.g. 9x6")
        return cls(int(cols), int(rows), square_mm / 1000.0)

    def describe(self) -> str:
        return f"{self.cols}x{self.rows} inner corners, {self.square_m * 1000:g} mm squares"

    @property
    def pattern_size(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    def object_points_m(self) -> np.ndarray:
        """(cols*rows, 3) float32 corner positions on the board plane (z = 0), in OpenCV's corner order."""
        grid = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2)
        return np.hstack([grid * self.square_m, np.zeros((len(grid), 1))]).astype(np.float32)


@dataclass(frozen=True)
class CalibrationReport:
    """What a calibration achieved: the result, its stereo RMS error, and how many views it used."""

    calibration: StereoCalibration
    rms_px: float
    n_pairs: int  # pairs looked at
    n_boards: int  # pairs where both images showed the board
    n_used: int  # of those, the ones the fit used (at most MAX_BOARDS)

    def describe(self) -> str:
        return (
            f"board found in {self.n_boards} of {self.n_pairs} pairs, {self.n_used} used; "
            f"stereo RMS reprojection error {self.rms_px:.3f} px"
        )


def _grey(image: np.ndarray) -> np.ndarray:
    import cv2

    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


def find_corners(image: np.ndarray, board: Board) -> np.ndarray | None:
    """The board's inner corners (N, 1, 2) float32 px, sub-pixel refined, or None when not found."""
    import cv2

    grey = _grey(image)
    # No CALIB_CB_FAST_CHECK: it is quicker on frames without a board but here missed 2 boards in 14.
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(grey, board.pattern_size, flags=flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    refined = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), criteria)
    return np.asarray(refined, dtype=np.float32).reshape(-1, 1, 2)  # OpenCV 5 returns (N, 2), 4.x (N, 1, 2)


def _same_order(corners_l: np.ndarray, corners_r: np.ndarray) -> np.ndarray:
    """The right corners in the left image's order: the detector may start from the opposite corner in
    one image, and the two views are nearly parallel, so the first-to-last direction must agree."""
    d_l = corners_l[-1, 0] - corners_l[0, 0]
    d_r = corners_r[-1, 0] - corners_r[0, 0]
    return corners_r[::-1].copy() if float(d_l @ d_r) < 0 else corners_r


def calibrate_stereo(
    pairs: Iterable[tuple[np.ndarray, np.ndarray]],
    board: Board,
    min_boards: int = MIN_BOARDS,
    depth_range_m: tuple[float, float] = DEFAULT_DEPTH_RANGE_M,
    alpha: float = 0.0,
    name: str = "camera",
) -> CalibrationReport:
    """Calibrate a stereo pair from (left, right) images of `board` (see the module header)."""
    import cv2

    image_size: tuple[int, int] | None = None
    corners_l: list[np.ndarray] = []
    corners_r: list[np.ndarray] = []
    n_pairs = 0
    for left, right in pairs:
        n_pairs += 1
        if left.shape[:2] != right.shape[:2]:
            raise CalibrationError(
                f"pair {n_pairs}: left {left.shape} and right {right.shape} differ in size"
            )
        size = (left.shape[1], left.shape[0])
        if image_size is None:
            image_size = size
        elif size != image_size:
            raise CalibrationError(f"pair {n_pairs} is {size[0]}x{size[1]}, the first was {image_size}")
        found_l = find_corners(left, board)
        found_r = None if found_l is None else find_corners(right, board)
        if found_l is not None and found_r is not None:
            corners_l.append(found_l)
            corners_r.append(_same_order(found_l, found_r))
    n_boards = len(corners_l)
    if image_size is None or n_boards < min_boards:
        raise CalibrationError(
            f"found the {board.cols}x{board.rows} board in both images of only {n_boards} of {n_pairs} "
            f"pairs; need at least {min_boards}. Show the whole board (with its white border) to both "
            "cameras at several distances and angles, and check that --board counts INNER corners"
        )
    keep = np.unique(np.linspace(0, n_boards - 1, min(n_boards, MAX_BOARDS)).round().astype(int))
    corners_l = [corners_l[i] for i in keep]
    corners_r = [corners_r[i] for i in keep]
    objects = [board.object_points_m()] * len(keep)

    mono_flags = cv2.CALIB_FIX_K3
    _, k_l, d_l, _, _ = cv2.calibrateCamera(objects, corners_l, image_size, None, None, flags=mono_flags)
    _, k_r, d_r, _, _ = cv2.calibrateCamera(objects, corners_r, image_size, None, None, flags=mono_flags)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
    rms_px, k_l, d_l, k_r, d_r, rot, t, _e, _f = cv2.stereoCalibrate(
        objects, corners_l, corners_r, k_l, d_l, k_r, d_r, image_size,
        criteria=criteria, flags=cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3,
    )  # fmt: skip
    calibration = rectify_raw_pair(
        k_l, d_l, k_r, d_r, rot, t, image_size, depth_range_m=depth_range_m, alpha=alpha, name=name,
        rms_px=float(rms_px), extra={"board": board.describe(), "boards_used": len(keep)},
    )  # fmt: skip
    return CalibrationReport(calibration, float(rms_px), n_pairs, n_boards, len(keep))


def pairs_from_video(path: str | Path, every: int = 1) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(left, right) halves of every `every`-th frame of a side-by-side video."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"video {path} does not exist")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise CalibrationError(f"OpenCV cannot decode the video {path}")
    try:
        index = 0
        while capture.grab():
            if index % max(1, every) == 0:
                ok, frame = capture.retrieve()
                if ok and frame is not None:
                    yield split_side_by_side(frame)
            index += 1
    finally:
        capture.release()


def _images(directory: Path) -> list[Path]:
    if not directory.is_dir():
        raise CalibrationError(f"image folder {directory} does not exist")
    return sorted(p for p in directory.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def pairs_from_dirs(left_dir: str | Path, right_dir: str | Path) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(left, right) images paired by sorted file name; the two folders must hold as many images."""
    import cv2

    left_paths, right_paths = _images(Path(left_dir)), _images(Path(right_dir))
    if len(left_paths) != len(right_paths):
        raise CalibrationError(
            f"{left_dir} holds {len(left_paths)} images but {right_dir} holds {len(right_paths)}; "
            "they are paired by sorted name, so the counts must match"
        )
    for left_path, right_path in zip(left_paths, right_paths, strict=True):
        left = cv2.imread(str(left_path), cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(str(right_path), cv2.IMREAD_GRAYSCALE)
        if left is None or right is None:
            raise CalibrationError(f"cannot read the image pair {left_path}, {right_path}")
        yield left, right
