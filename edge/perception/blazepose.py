"""MediaPipe BlazePose (full) on the CPU with LiteRT: detector -> ROI -> landmark model -> COCO-17.

The two tflite files of the mediapipe 0.10.x wheels (Apache-2.0; `edge.perception.fetch_models` installs
them) run here without mediapipe, following its CPU graphs (modules/pose_detection/pose_detection_cpu,
pose_landmark/pose_detection_to_roi, pose_landmark_by_roi_cpu, pose_landmarks_to_roi):

1. detector (224 x 224, letterboxed, [-1, 1]): 2254 SSD anchors, sigmoid scores, weighted NMS at IoU 0.3;
   of its 4 keypoints, 0 is the mid-hip and 1 a point whose offset encodes body size and rotation;
2. ROI: centred on keypoint 0, side 2 |kp1 - kp0| x 1.25, rotated so that kp0 -> kp1 points up;
3. landmark model on that rotated square crop (256 x 256, [0, 1]): 39 points (x, y, z, visibility,
   presence logits), a pose-presence score, a 64 x 64 heatmap that refines x, y (kernel 7);
4. tracking: the next frame's ROI comes from auxiliary landmarks 33, 34 (side x 1.25), and the detector
   runs again only when the presence score drops below `min_presence_score`.

Deviations: (a) when tracking is lost, MediaPipe reports nothing for that frame and detects on the next
one; here the detector runs on the same frame, so a lost track costs time, not a frame. (b) Crops that
shrink the image more than 2x are area-averaged before the bilinear warp: plain bilinear sampling
aliases, and a 1 px shift of the image then moves keypoints by several pixels, which is stereo
disparity noise (measured on a shifted pair: shoulder disparity error 8.0 -> 5.3 px rms). (c) The
tracking ROI scale: MediaPipe's graphs have held both 1.5 and 1.25; 1.5 made the ROI grow frame after
frame on a half-body photograph until the track was lost, 1.25 keeps it steady.

Confidence of a point: min(visibility, presence) (MediaPipe defines visibility as "present and not
occluded", so it should not exceed presence), and 0 for a point outside the image. The landmark
smoothing filter of MediaPipe is not applied: temporal filtering belongs to the tracker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import cv2
import numpy as np

from edge.perception.detector import N_BLAZEPOSE, DetectorError, Keypoints2D, check_image
from edge.perception.fetch_models import require_models

DETECTOR_INPUT_PX = 224
LANDMARK_INPUT_PX = 256
N_LANDMARKS = 39  # 33 body points + 6 auxiliary ones (33, 34: the ROI's centre and scale point)
DETECTION_ROI_SCALE = 1.25
TRACKING_ROI_SCALE = 1.25
NMS_IOU = 0.3
HEATMAP_KERNEL = 7
HEATMAP_MIN_CONF = 0.5
MIN_ROI_PX = 8.0
ANTIALIAS_BELOW = 0.5  # crops shrinking the image more than 2x are area-averaged first (see crop)


@dataclass(frozen=True)
class BlazePoseSettings:
    """num_threads: LiteRT CPU threads; min_detection_score: the detector's score threshold (MediaPipe's
    min_detection_confidence); min_presence_score: the landmark model's pose-presence threshold below
    which tracking is lost (min_tracking_confidence); refine_with_heatmap: MediaPipe's heatmap step;
    model_dir: the folder with the two tflite files (default fetch_models.detector_model_dir())."""

    num_threads: int = 2
    min_detection_score: float = 0.5
    min_presence_score: float = 0.5
    refine_with_heatmap: bool = True
    model_dir: Path | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.num_threads, int) and 1 <= self.num_threads <= 64):
            raise DetectorError(f"num_threads must be an int in 1..64, got {self.num_threads!r}")
        for name in ("min_detection_score", "min_presence_score"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise DetectorError(f"{name} must be a number in [0, 1], got {value!r}")


@dataclass(frozen=True)
class Roi:
    """A rotated square region: centre (OpenCV pixel coordinates), side in pixels, rotation in radians
    (MediaPipe's NormalizedRect.rotation: the crop's up axis turned clockwise on the image)."""

    center_px: tuple[float, float]
    size_px: float
    rotation_rad: float


@dataclass
class BlazePoseStats:
    """Counts since construction: detector and landmark-model runs, frames tracked, tracks lost."""

    detector_runs: int = 0
    landmark_runs: int = 0
    tracked_frames: int = 0
    tracks_lost: int = 0


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(np.asarray(x, dtype=np.float64), -100.0, 100.0)))


def _normalize_rad(angle: float) -> float:
    return angle - 2.0 * math.pi * math.floor((angle + math.pi) / (2.0 * math.pi))


def ssd_anchors() -> np.ndarray:
    """The detector's 2254 anchor centres (N, 2) in [0, 1] tensor coordinates (x, y): MediaPipe's
    SsdAnchorsCalculator with strides 8, 16, 32, 32, 32, one aspect ratio plus the interpolated scale
    (2 anchors per layer), fixed anchor size; layers of equal stride share one feature map."""
    strides = (8, 16, 32, 32, 32)
    centres: list[np.ndarray] = []
    layer = 0
    while layer < len(strides):
        same = [i for i in range(layer, len(strides)) if strides[i] == strides[layer]]
        per_cell = 2 * len(same)
        cells = math.ceil(DETECTOR_INPUT_PX / strides[layer])
        grid = (np.arange(cells) + 0.5) / cells
        xx, yy = np.meshgrid(grid, grid)  # row-major: y outer, x inner
        cell_xy = np.stack([xx.ravel(), yy.ravel()], axis=1)
        centres.append(np.repeat(cell_xy, per_cell, axis=0))
        layer = same[-1] + 1
    return np.concatenate(centres, axis=0)


def decode_detections(
    raw_boxes: np.ndarray, raw_scores: np.ndarray, anchors: np.ndarray, min_score: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """raw (N, 12) [x, y, w, h, 4 x (kx, ky)] offsets in input pixels, raw scores (N,) logits ->
    (boxes (M, 4) [x_center, y_center, w, h], keypoints (M, 4, 2), scores (M,)) in [0, 1] tensor
    coordinates, for the M anchors scoring at least min_score."""
    scores = _sigmoid(raw_scores.astype(np.float64))
    keep = scores >= min_score
    raw = raw_boxes[keep].astype(np.float64) / DETECTOR_INPUT_PX
    centre = anchors[keep]
    boxes = np.concatenate([raw[:, 0:2] + centre, raw[:, 2:4]], axis=1)
    keypoints = raw[:, 4:12].reshape(-1, 4, 2) + centre[:, None, :]
    return boxes, keypoints, scores[keep]


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    lo = np.maximum(box[:2] - box[2:] / 2, boxes[:, :2] - boxes[:, 2:] / 2)
    hi = np.minimum(box[:2] + box[2:] / 2, boxes[:, :2] + boxes[:, 2:] / 2)
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=1)
    union = np.prod(box[2:]) + np.prod(boxes[:, 2:], axis=1) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def best_detection(
    boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray
) -> tuple[np.ndarray, float] | None:
    """The first output of MediaPipe's weighted NMS: the top-scoring detection's keypoints (4, 2),
    averaged with every detection overlapping it at IoU > 0.3, weighted by score; and the top score."""
    if len(scores) == 0:
        return None
    top = int(np.argmax(scores))
    group = _iou(boxes[top], boxes) > NMS_IOU
    group[top] = True
    weights = scores[group] / scores[group].sum()
    return np.einsum("n,nkc->kc", weights, keypoints[group]), float(scores[top])


def roi_from_alignment(centre_px: np.ndarray, scale_px: np.ndarray, scale: float) -> Roi:
    """MediaPipe's AlignmentPointsRectsCalculator (target angle 90 deg) + RectTransformation (square):
    centred on `centre_px`, side 2 |scale - centre| x `scale`, rotated so centre -> scale point is up."""
    dx, dy = float(scale_px[0] - centre_px[0]), float(scale_px[1] - centre_px[1])
    rotation = _normalize_rad(math.pi / 2 - math.atan2(-dy, dx))
    return Roi((float(centre_px[0]), float(centre_px[1])), 2.0 * math.hypot(dx, dy) * scale, rotation)


def _rotation(roi: Roi) -> np.ndarray:
    c, s = math.cos(roi.rotation_rad), math.sin(roi.rotation_rad)
    return np.array([[c, -s], [s, c]])


def tensor_to_image(xy_tensor: np.ndarray, roi: Roi) -> np.ndarray:
    """(..., 2) points in [0, 1] crop coordinates -> image pixels (MediaPipe's LandmarkProjection)."""
    return np.asarray(roi.center_px) + roi.size_px * (np.asarray(xy_tensor) - 0.5) @ _rotation(roi).T


def crop(rgb: np.ndarray, roi: Roi, size_px: int) -> np.ndarray:
    """The ROI resampled to (size_px, size_px, 3) uint8, zero outside the image; output pixel (u, v) is
    crop coordinate ((u + 0.5) / size_px, (v + 0.5) / size_px), so `tensor_to_image` inverts it."""
    linear = roi.size_px / size_px * _rotation(roi)
    offset = np.asarray(roi.center_px) + roi.size_px * _rotation(roi) @ np.array([0.5 / size_px - 0.5] * 2)
    shrink = size_px / roi.size_px
    if shrink < ANTIALIAS_BELOW:
        # Bilinear sampling at a 1/shrink stride aliases, so a shift of the image by a pixel changes the
        # crop (and the keypoints) by more than a pixel; area-average down first. New pixel centres sit at
        # x_new = f x_old + (f - 1) / 2 (OpenCV's resize convention).
        height, width = rgb.shape[:2]
        small = (max(1, round(width * shrink)), max(1, round(height * shrink)))
        factor = np.array([small[0] / width, small[1] / height])
        rgb = cv2.resize(rgb, small, interpolation=cv2.INTER_AREA)
        linear = factor[:, None] * linear
        offset = factor * offset + (factor - 1.0) / 2.0
    dst_to_src = np.concatenate([linear, offset[:, None]], axis=1)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    return cv2.warpAffine(rgb, dst_to_src, (size_px, size_px), flags=flags, borderValue=(0, 0, 0))


def refine_from_heatmap(xy_tensor: np.ndarray, heatmap: np.ndarray) -> np.ndarray:
    """MediaPipe's RefineLandmarksFromHeatmap: each point (N, 2) in [0, 1] moves to the sigmoid-weighted
    mean cell of its 7 x 7 window of heatmap (H, W, N) when that window's peak is >= 0.5. The mean cell
    index over the width is used as is (no half-cell shift), exactly as MediaPipe does."""
    rows, cols = heatmap.shape[:2]
    refined = np.array(xy_tensor, dtype=np.float64)
    half = (HEATMAP_KERNEL - 1) // 2
    for i, (x, y) in enumerate(xy_tensor):
        col, row = int(x * cols), int(y * rows)  # truncation toward zero, as the C++ int conversion
        if not (0 <= col < cols and 0 <= row < rows):
            continue
        r0, r1 = max(0, row - half), min(rows, row + half + 1)
        c0, c1 = max(0, col - half), min(cols, col + half + 1)
        weights = _sigmoid(heatmap[r0:r1, c0:c1, i].astype(np.float64))
        total = weights.sum()
        if weights.max() >= HEATMAP_MIN_CONF and total > 0:
            rr, cc = np.mgrid[r0:r1, c0:c1]
            refined[i] = ((weights * cc).sum() / total / cols, (weights * rr).sum() / total / rows)
    return refined


class _TfliteModel:
    """One tflite file in a LiteRT interpreter, with its outputs found by shape."""

    def __init__(self, path: Path, num_threads: int) -> None:
        try:
            from ai_edge_litert.interpreter import Interpreter
        except ImportError as e:
            raise DetectorError(
                "the BlazePose detector needs LiteRT: pip install ai-edge-litert (1.4.0 on a Jetson, cp310)"
            ) from e
        self._interpreter = Interpreter(model_path=str(path), num_threads=num_threads)
        self._interpreter.allocate_tensors()
        self._input = self._interpreter.get_input_details()[0]["index"]
        self._outputs = {tuple(d["shape"][1:]): d["index"] for d in self._interpreter.get_output_details()}

    def run(self, tensor: np.ndarray) -> dict[tuple[int, ...], np.ndarray]:
        """Outputs by shape without the batch axis, e.g. (195,) or (64, 64, 39)."""
        self._interpreter.set_tensor(self._input, tensor[None].astype(np.float32))
        self._interpreter.invoke()
        return {shape: self._interpreter.get_tensor(i)[0] for shape, i in self._outputs.items()}


class BlazePoseDetector:
    """The `KeypointDetector` "blazepose"; options are the BlazePoseSettings fields."""

    name = "blazepose"

    def __init__(self, **options: object) -> None:
        known = {f.name for f in fields(BlazePoseSettings)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise DetectorError(f"unknown blazepose options {unknown}; known: {sorted(known)}")
        self.settings = BlazePoseSettings(**options)  # type: ignore[arg-type]
        paths = require_models(self.settings.model_dir)
        self._detector = _TfliteModel(paths["pose_detection.tflite"], self.settings.num_threads)
        self._landmarker = _TfliteModel(paths["pose_landmark_full.tflite"], self.settings.num_threads)
        self._anchors = ssd_anchors()
        self._rois: dict[int, Roi] = {}
        self.stats = BlazePoseStats()

    def detect(self, image: np.ndarray, *, view: int = 0) -> Keypoints2D:
        if self._detector is None:
            raise DetectorError("this BlazePose detector is closed")
        rgb = check_image(image)
        result = None
        roi = self._rois.pop(view, None)
        if roi is not None:
            result = self._landmarks(rgb, roi)
            if result is None:
                self.stats.tracks_lost += 1
            else:
                self.stats.tracked_frames += 1
        if result is None:
            roi = self._detect_roi(rgb)
            if roi is None:
                return Keypoints2D.empty()
            result = self._landmarks(rgb, roi)
            if result is None:
                return Keypoints2D.empty()
        xy_px, conf, next_roi = result
        if next_roi is not None:
            self._rois[view] = next_roi
        return Keypoints2D.from_blazepose33(xy_px, conf)

    def reset(self) -> None:
        """Forget the tracked ROIs: the next frame of every view runs the detector."""
        self._rois.clear()

    def close(self) -> None:
        self._detector = self._landmarker = None  # type: ignore[assignment]
        self._rois.clear()

    def _detect_roi(self, rgb: np.ndarray) -> Roi | None:
        """The detector on the whole image, letterboxed into a square: the ROI of the best person."""
        self.stats.detector_runs += 1
        height, width = rgb.shape[:2]
        frame = Roi(((width - 1) / 2, (height - 1) / 2), float(max(width, height)), 0.0)
        tensor = crop(rgb, frame, DETECTOR_INPUT_PX).astype(np.float32) / 127.5 - 1.0
        out = self._detector.run(tensor)
        raw_boxes, raw_scores = out[(len(self._anchors), 12)], out[(len(self._anchors), 1)][:, 0]
        decoded = decode_detections(raw_boxes, raw_scores, self._anchors, self.settings.min_detection_score)
        best = best_detection(*decoded)
        if best is None:
            return None
        keypoints_px = tensor_to_image(best[0], frame)  # (4, 2)
        roi = roi_from_alignment(keypoints_px[0], keypoints_px[1], DETECTION_ROI_SCALE)
        return roi if roi.size_px >= MIN_ROI_PX else None

    def _landmarks(self, rgb: np.ndarray, roi: Roi) -> tuple[np.ndarray, np.ndarray, Roi | None] | None:
        """The landmark model on the ROI: (xy_px (33, 2), conf (33,), the next frame's ROI), or None
        when the model says no pose is there."""
        self.stats.landmark_runs += 1
        tensor = crop(rgb, roi, LANDMARK_INPUT_PX).astype(np.float32) / 255.0
        out = self._landmarker.run(tensor)
        if float(out[(1,)][0]) < self.settings.min_presence_score:
            return None
        raw = out[(N_LANDMARKS * 5,)].reshape(N_LANDMARKS, 5).astype(np.float64)
        xy_tensor = raw[:, 0:2] / LANDMARK_INPUT_PX
        if self.settings.refine_with_heatmap:
            xy_tensor = refine_from_heatmap(xy_tensor, out[(64, 64, N_LANDMARKS)])
        xy_px = tensor_to_image(xy_tensor, roi)
        conf = np.minimum(_sigmoid(raw[:, 3]), _sigmoid(raw[:, 4]))
        height, width = rgb.shape[:2]
        inside = (xy_px[:, 0] >= -0.5) & (xy_px[:, 0] <= width - 0.5)
        inside &= (xy_px[:, 1] >= -0.5) & (xy_px[:, 1] <= height - 0.5)
        conf = np.where(inside & np.all(np.isfinite(xy_px), axis=1), conf, 0.0)
        next_roi = roi_from_alignment(xy_px[33], xy_px[34], TRACKING_ROI_SCALE)
        if not (MIN_ROI_PX <= next_roi.size_px <= 4.0 * max(width, height)):
            next_roi = None
        return xy_px[:N_BLAZEPOSE], conf[:N_BLAZEPOSE], next_roi
