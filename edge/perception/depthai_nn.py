"""Keypoints computed on the camera: parse the output of a depthai NeuralNetwork node into Keypoints2D.

The OAK-D's VPU can run a COCO-17 pose network next to the stereo pair, so the host only parses its
tensor. This backend is not a `KeypointDetector` (it never sees an image): `DepthaiNNKeypoints.parse`
takes the node's `dai.NNData` message, `parse_heatmaps` the raw array.

The one layout supported (SimpleBaseline / HRNet style heatmap heads, e.g. a top-down COCO model run on
the whole frame): one tensor of heatmaps, (1, 17, H, W) or (17, H, W), channel k the COCO-17 keypoint k,
values in [0, 1] (`activation="sigmoid"` for a head that outputs logits). The network input is the
frame resized (stretched, no letterbox) to its input size, and heatmap cell (row, col) is the centre of
a stride x stride block of it, so cell centres map to frame pixels as x = (col + 0.5) frame_w / W - 0.5.

Per keypoint: the argmax cell, refined to sub-cell precision by a parabola through the log of the peak
and its two neighbours on each axis (exact for a Gaussian blob, the shape such heads are trained on;
a plain quarter-cell step toward the larger neighbour where a neighbour is <= 0; none for a peak on the
heatmap's border). Confidence = the peak cell's value clipped to [0, 1] (so up to a few % below the
blob's true peak), and 0 below `min_conf`, for an all-zero or non-finite channel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from edge.perception.detector import N_COCO17, DetectorError, Keypoints2D

Activation = Literal["none", "sigmoid"]


def _subcell_offset(minus: np.ndarray, peak: np.ndarray, plus: np.ndarray) -> np.ndarray:
    """Offset in cells (-0.5..0.5) of the maximum of a parabola through log values at -1, 0, +1."""
    with np.errstate(divide="ignore", invalid="ignore"):
        positive = (minus > 0) & (peak > 0) & (plus > 0)
        lm, lp, lq = (np.log(np.where(positive, v, 1.0)) for v in (minus, peak, plus))
        curvature = lm - 2.0 * lp + lq
        safe_curvature = np.where(curvature < 0, curvature, -1.0)
        gauss = np.where(positive & (curvature < 0), 0.5 * (lm - lq) / safe_curvature, 0.0)
    quarter = 0.25 * np.sign(plus - minus)
    return np.clip(np.where(positive & (curvature < 0), gauss, quarter), -0.5, 0.5)


def parse_heatmaps(
    heatmaps: np.ndarray,
    frame_size_px: tuple[int, int],
    *,
    min_conf: float = 0.1,
    activation: Activation = "none",
) -> Keypoints2D:
    """COCO-17 keypoints in frame pixels from heatmaps (1, 17, H, W) or (17, H, W) (module docstring);
    frame_size_px = (width, height) of the frame the network input was resized from."""
    heatmaps = np.asarray(heatmaps, dtype=np.float64)
    if heatmaps.ndim == 4 and heatmaps.shape[0] == 1:
        heatmaps = heatmaps[0]
    if heatmaps.ndim != 3 or heatmaps.shape[0] != N_COCO17 or min(heatmaps.shape[1:]) < 3:
        raise DetectorError(
            f"heatmaps must be (1, 17, H, W) or (17, H, W) with H, W >= 3, got {heatmaps.shape}"
        )
    frame_w, frame_h = frame_size_px
    if not (frame_w > 0 and frame_h > 0):
        raise DetectorError(f"frame_size_px must be a positive (width, height), got {frame_size_px}")
    if activation == "sigmoid":
        heatmaps = 1.0 / (1.0 + np.exp(-np.clip(heatmaps, -100.0, 100.0)))
    elif activation != "none":
        raise DetectorError(f"activation must be 'none' or 'sigmoid', got {activation!r}")
    finite = np.all(np.isfinite(heatmaps), axis=(1, 2))  # (17,)
    heatmaps = np.where(finite[:, None, None], heatmaps, 0.0)
    _, rows, cols = heatmaps.shape
    flat = heatmaps.reshape(N_COCO17, -1).argmax(axis=1)
    row, col = np.divmod(flat, cols)
    k = np.arange(N_COCO17)
    peak = heatmaps[k, row, col]
    # A peak on the border has one neighbour on that axis: no parabola, the cell centre (offset 0).
    inner_x = (col > 0) & (col < cols - 1)
    inner_y = (row > 0) & (row < rows - 1)
    c_lo, c_hi = np.clip(col - 1, 0, cols - 1), np.clip(col + 1, 0, cols - 1)
    r_lo, r_hi = np.clip(row - 1, 0, rows - 1), np.clip(row + 1, 0, rows - 1)
    dx = np.where(inner_x, _subcell_offset(heatmaps[k, row, c_lo], peak, heatmaps[k, row, c_hi]), 0.0)
    dy = np.where(inner_y, _subcell_offset(heatmaps[k, r_lo, col], peak, heatmaps[k, r_hi, col]), 0.0)
    x_px = (col + dx + 0.5) * frame_w / cols - 0.5
    y_px = (row + dy + 0.5) * frame_h / rows - 0.5
    conf = np.clip(peak, 0.0, 1.0)
    conf = np.where(finite & (conf >= min_conf) & (conf > 0), conf, 0.0)
    return Keypoints2D(np.stack([x_px, y_px], axis=1), conf)


@dataclass(frozen=True)
class DepthaiNNKeypoints:
    """Parser of a depthai NeuralNetwork node's output (`dai.NNData`) into Keypoints2D.

    frame_size_px: (width, height) of the camera frame the network input was resized from;
    layer_name: the heatmap output layer (None: the first tensor); min_conf, activation: as in
    `parse_heatmaps`."""

    frame_size_px: tuple[int, int]
    layer_name: str | None = None
    min_conf: float = 0.1
    activation: Activation = "none"

    name = "depthai-nn"

    def parse(self, nn_data: object) -> Keypoints2D:
        """Keypoints from one NNData message (FP16/INT8 tensors are dequantised by depthai)."""
        get_layers = getattr(nn_data, "getAllLayerNames", None)
        if get_layers is None:
            raise DetectorError(f"expected a depthai NNData message, got {type(nn_data).__name__}")
        layers = list(get_layers())
        if self.layer_name is not None and self.layer_name not in layers:
            raise DetectorError(f"NNData has no layer {self.layer_name!r}; it has {layers}")
        if not layers:
            raise DetectorError("NNData holds no tensor")
        tensor = nn_data.getTensor(self.layer_name or layers[0], dequantize=True)  # type: ignore[attr-defined]
        return parse_heatmaps(
            np.asarray(tensor), self.frame_size_px, min_conf=self.min_conf, activation=self.activation
        )
