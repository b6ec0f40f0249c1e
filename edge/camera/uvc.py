"""A UVC stereo camera (or a video of one) delivering side-by-side frames, through cv2.VideoCapture.

    uvc://INDEX?calib=FILE[&fps=60&size=2560x720]   a live camera (/dev/videoINDEX); size is the whole
                                                    side-by-side frame, default twice the calibrated image
    uvc:///path/video.mp4?calib=FILE[&realtime=1]   a recorded side-by-side video

Each frame is split into its left half (the left camera, as ZED and similar cameras send it) and its
right half, then rectified on the host with the calibration's remap tables (edge.camera.source.Rectifier).

Timestamps: a live frame is stamped with time.monotonic() when `grab()` returns (the end of its transfer,
so a few ms after exposure); a file frame with the open time plus its presentation time in the file.
A live camera is read by a thread into a buffer of `LIVE_BUFFER_FRAMES`; when the consumer falls behind,
the oldest frame is dropped and counted. A file is decoded on demand, so nothing is ever dropped from it
except frames that cannot be decoded or have the wrong size.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from edge.camera.source import (
    CameraConfig,
    CameraError,
    CameraNotFound,
    CameraSource,
    Rectifier,
    StereoCalibration,
    StereoFrame,
)

LIVE_BUFFER_FRAMES = 2
"""Frames a live camera keeps for a slow consumer: enough to ride out one late read, never a backlog."""


def split_side_by_side(frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) halves of a side-by-side frame (H, 2W[, C]); CameraError on an odd width."""
    if frame.ndim not in (2, 3) or frame.shape[1] % 2:
        raise CameraError(f"a side-by-side frame must be (H, 2W[, C]) with an even width, got {frame.shape}")
    half = frame.shape[1] // 2
    return frame[:, :half], frame[:, half:]


class UvcSource(CameraSource):
    """Side-by-side frames from a cv2.VideoCapture, split and rectified."""

    def __init__(
        self, url: str, calibration: StereoCalibration, capture: Any, live: bool, realtime: bool
    ) -> None:
        super().__init__(url, calibration)
        self._capture = capture
        self._rectifier = Rectifier(calibration)
        self._live = live
        self._realtime = realtime
        self._seq = 0
        self._t_open_s = time.monotonic()
        self._pending: tuple[float, int, np.ndarray] | None = None  # file: a frame decoded but not yet due
        self._buffer: deque[tuple[float, int, np.ndarray]] = deque()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if live:
            self._thread = threading.Thread(target=self._grab_loop, name=f"uvc {url}", daemon=True)
            self._thread.start()

    def _grab_loop(self) -> None:
        while not self._stop.is_set():
            if not self._capture.grab():
                # A live camera that stops delivering: count it and retry (it may come back on replug).
                with self._cond:
                    self._dropped += 1
                time.sleep(0.01)
                continue
            t_host_s = time.monotonic()
            ok, image = self._capture.retrieve()
            with self._cond:
                seq, self._seq = self._seq, self._seq + 1
                if not ok or image is None:
                    self._dropped += 1
                    continue
                if len(self._buffer) >= LIVE_BUFFER_FRAMES:
                    self._buffer.popleft()
                    self._dropped += 1
                self._buffer.append((t_host_s, seq, image))
                self._cond.notify()

    def _next_file_frame(self) -> tuple[float, int, np.ndarray] | None:
        """The next decodable frame of the file, or None at its end (undecodable frames are counted)."""
        while True:
            if not self._capture.grab():
                return None
            t_file_s = self._capture.get(_cv2().CAP_PROP_POS_MSEC) / 1000.0
            ok, image = self._capture.retrieve()
            seq, self._seq = self._seq, self._seq + 1
            if ok and image is not None:
                return self._t_open_s + t_file_s, seq, image
            self._dropped += 1

    def _read(self, timeout_s: float) -> StereoFrame | None:
        deadline_s = time.monotonic() + timeout_s
        while True:
            item = self._take_live(deadline_s) if self._live else self._take_file(deadline_s)
            if item is None:
                return None
            t_host_s, seq, image = item
            try:
                left, right = self._rectifier.rectify(*split_side_by_side(image))
            except CameraError:
                self._dropped += 1  # a frame of the wrong size: counted, never a crash
                continue
            return StereoFrame(t_host_s=t_host_s, seq=seq, left=left, right=right)

    def _take_live(self, deadline_s: float) -> tuple[float, int, np.ndarray] | None:
        with self._cond:
            while not self._buffer:
                remaining_s = deadline_s - time.monotonic()
                if remaining_s <= 0:
                    return None
                self._cond.wait(remaining_s)
            return self._buffer.popleft()

    def _take_file(self, deadline_s: float) -> tuple[float, int, np.ndarray] | None:
        if self._pending is None:
            self._pending = self._next_file_frame()
            if self._pending is None:
                self._ended = True
                return None
        if self._realtime:
            wait_s = self._pending[0] - time.monotonic()
            if wait_s > deadline_s - time.monotonic():
                time.sleep(max(0.0, deadline_s - time.monotonic()))
                return None
            time.sleep(max(0.0, wait_s))
        item, self._pending = self._pending, None
        return item

    def _close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._capture.release()


def _cv2() -> Any:
    import cv2

    return cv2


def open_uvc(config: CameraConfig) -> UvcSource:
    """Open a uvc:// URL (see the module header)."""
    cv2 = _cv2()
    if config.calib_path is None:
        raise CameraError(
            f"camera {config.url}: a UVC camera needs its calibration, add ?calib=FILE "
            "(`sipose camera calibrate` writes one)"
        )
    calibration = StereoCalibration.load(config.calib_path)
    live = config.target.isdigit()
    if live:
        capture = cv2.VideoCapture(int(config.target))
        if not capture.isOpened():
            raise CameraNotFound(f"camera {config.url}: no video device with index {config.target}")
        width_px, height_px = config.size_px or (2 * calibration.width_px, calibration.height_px)
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
        if config.fps is not None:
            capture.set(cv2.CAP_PROP_FPS, config.fps)
    else:
        path = Path(config.target)
        if not path.is_file():
            raise CameraNotFound(f"camera {config.url}: video file {path} does not exist")
        capture = cv2.VideoCapture(str(path))
        if not capture.isOpened():
            raise CameraNotFound(f"camera {config.url}: OpenCV cannot decode {path}")
    got = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    expected = (2 * calibration.width_px, calibration.height_px)
    if got != expected:
        capture.release()
        raise CameraError(
            f"camera {config.url} gives {got[0]}x{got[1]} frames, but the calibration {config.calib_path} "
            f"is for a side-by-side {expected[0]}x{expected[1]} pair"
        )
    return UvcSource(config.url, calibration, capture, live=live, realtime=config.realtime)
