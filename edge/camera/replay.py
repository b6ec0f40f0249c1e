"""Replay of recorded stereo frames and of recorded 2D keypoints, as the same types live sources give.

Frame folder (`replay://DIR`, written by `FrameFolderWriter`):
  DIR/calibration.json      the StereoCalibration of the frames
  DIR/frames.csv            seq,t_host_s,left,right  (one row per frame; PNG paths relative to DIR)
  DIR/left/NNNNNN.png, DIR/right/NNNNNN.png
The frames are stored as the source delivered them, i.e. already rectified, so replay never remaps.

Keypoint file (.npz, `save_keypoints` / `KeypointReplay`): arrays t_host_s (T,), xy_l_px (T, 17, 2),
conf_l (T, 17), xy_r_px (T, 17, 2), conf_r (T, 17), and optionally calibration_json (a 0-d string).

Both deliver the recorded t_host_s (so a recording re-runs against its own IMU data); with
`realtime=True` they also wait between records as long as the recording did. A row whose images are
missing or unreadable, or whose time does not increase, is dropped and counted, never fatal.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType

import numpy as np

from edge.body.keypoints import N_KEYPOINTS
from edge.camera.source import (
    CameraConfig,
    CameraError,
    CameraNotFound,
    CameraSource,
    StereoCalibration,
    StereoFrame,
    StereoKeypoints,
)

CALIBRATION_FILE = "calibration.json"
INDEX_FILE = "frames.csv"
INDEX_HEADER = ("seq", "t_host_s", "left", "right")
KEYPOINT_ARRAYS = {
    "t_host_s": (),
    "xy_l_px": (N_KEYPOINTS, 2),
    "conf_l": (N_KEYPOINTS,),
    "xy_r_px": (N_KEYPOINTS, 2),
    "conf_r": (N_KEYPOINTS,),
}


class _Pacer:
    """Real-time pacing of recorded times: record t is due at wall t0 + (t - t_first)."""

    def __init__(self, realtime: bool) -> None:
        self.realtime = realtime
        self._offset_s: float | None = None  # monotonic time minus recorded time

    def wait(self, t_record_s: float, deadline_s: float) -> bool:
        """Sleep until the record is due; False (after sleeping to `deadline_s`) when it is due later."""
        if not self.realtime:
            return True
        if self._offset_s is None:
            self._offset_s = time.monotonic() - t_record_s
        due_s = t_record_s + self._offset_s
        if due_s > deadline_s:
            time.sleep(max(0.0, deadline_s - time.monotonic()))
            return False
        time.sleep(max(0.0, due_s - time.monotonic()))
        return True


class FrameFolderWriter:
    """Writes frames into a replay folder (see the module header); `close` (or the context) finishes it."""

    def __init__(self, directory: str | Path, calibration: StereoCalibration) -> None:
        self.directory = Path(directory)
        for sub in ("left", "right"):
            (self.directory / sub).mkdir(parents=True, exist_ok=True)
        calibration.save(self.directory / CALIBRATION_FILE)
        self._index = open(self.directory / INDEX_FILE, "w", newline="")  # noqa: SIM115 (closed in close)
        self._csv = csv.writer(self._index)
        self._csv.writerow(INDEX_HEADER)
        self.count = 0

    def write(self, frame: StereoFrame) -> None:
        import cv2

        names = []
        for side, image in (("left", frame.left), ("right", frame.right)):
            name = f"{side}/{frame.seq:06d}.png"
            if not cv2.imwrite(str(self.directory / name), image):
                raise CameraError(f"cannot write {self.directory / name}")
            names.append(name)
        self._csv.writerow([frame.seq, repr(float(frame.t_host_s)), *names])
        self.count += 1

    def close(self) -> None:
        self._index.close()

    def __enter__(self) -> FrameFolderWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class ReplaySource(CameraSource):
    """The frames of a replay folder, in order."""

    def __init__(self, url: str, directory: str | Path, realtime: bool = False) -> None:
        self.directory = Path(directory)
        if not (self.directory / INDEX_FILE).is_file():
            raise CameraNotFound(f"camera {url}: {self.directory} is not a replay folder (no {INDEX_FILE})")
        super().__init__(url, StereoCalibration.load(self.directory / CALIBRATION_FILE))
        with open(self.directory / INDEX_FILE, newline="") as index:
            rows = list(csv.reader(index))
        if not rows or tuple(rows[0]) != INDEX_HEADER:
            raise CameraError(
                f"{self.directory / INDEX_FILE} must start with the header {','.join(INDEX_HEADER)}"
            )
        self._rows = rows[1:]
        self._next = 0
        self._last_t_s = -np.inf
        self._pacer = _Pacer(realtime)

    def __len__(self) -> int:
        return len(self._rows)

    def _load(self, row: list[str]) -> StereoFrame | None:
        import cv2

        try:
            seq, t_host_s = int(row[0]), float(row[1])
            images = [cv2.imread(str(self.directory / name), cv2.IMREAD_UNCHANGED) for name in row[2:4]]
        except (ValueError, IndexError):
            return None
        expected = (self.calibration.height_px, self.calibration.width_px)
        if len(images) != 2 or any(im is None or im.shape[:2] != expected for im in images):
            return None
        if not (np.isfinite(t_host_s) and t_host_s > self._last_t_s):
            return None
        return StereoFrame(t_host_s=t_host_s, seq=seq, left=images[0], right=images[1])

    def _read(self, timeout_s: float) -> StereoFrame | None:
        deadline_s = time.monotonic() + timeout_s
        while self._next < len(self._rows):
            frame = self._load(self._rows[self._next])
            if frame is None:
                self._next += 1
                self._dropped += 1
                continue
            if not self._pacer.wait(frame.t_host_s, deadline_s):
                return None
            self._next += 1
            self._last_t_s = frame.t_host_s
            return frame
        self._ended = True
        return None


def open_replay(config: CameraConfig) -> ReplaySource:
    """Open a replay:// URL."""
    return ReplaySource(config.url, config.target, realtime=config.realtime)


def save_keypoints(
    path: str | Path, records: Sequence[StereoKeypoints], calibration: StereoCalibration | None = None
) -> None:
    """Write keypoint records (and the calibration they are in) to an .npz (see the module header)."""
    arrays: dict[str, np.ndarray] = {
        name: np.array([getattr(r, name) for r in records], dtype=np.float64).reshape((len(records), *shape))
        for name, shape in KEYPOINT_ARRAYS.items()
    }
    if calibration is not None:
        arrays["calibration_json"] = np.array(json.dumps(calibration.to_json()))
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)  # a file object: numpy would append .npz to a path without one


def load_keypoints(path: str | Path) -> tuple[list[StereoKeypoints], StereoCalibration | None]:
    """All records of a keypoint file and its calibration (None if it has none)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise CameraNotFound(f"keypoint file {path} does not exist") from None
    except (OSError, ValueError) as exc:
        raise CameraError(f"keypoint file {path} is not a readable .npz: {exc}") from None
    missing = sorted(set(KEYPOINT_ARRAYS) - set(arrays))
    if missing:
        raise CameraError(f"keypoint file {path} lacks the arrays {missing}")
    n_records = arrays["t_host_s"].shape[0] if arrays["t_host_s"].ndim == 1 else -1
    for name, shape in KEYPOINT_ARRAYS.items():
        if arrays[name].shape != (n_records, *shape):
            raise CameraError(
                f"keypoint file {path}: {name} has shape {arrays[name].shape}, expected (T, {shape}) with "
                f"T = len(t_host_s)"
            )
    calibration = None
    if "calibration_json" in arrays:
        calibration = StereoCalibration.from_json(json.loads(str(arrays["calibration_json"])))
    records = [
        StereoKeypoints(
            float(arrays["t_host_s"][i]),
            arrays["xy_l_px"][i],
            arrays["conf_l"][i],
            arrays["xy_r_px"][i],
            arrays["conf_r"][i],
        )  # fmt: skip
        for i in range(n_records)
    ]
    return records, calibration


class KeypointReplay:
    """Recorded keypoints delivered like a live detector's: `read(timeout_s)` -> StereoKeypoints | None."""

    def __init__(self, path: str | Path, realtime: bool = False) -> None:
        self.path = Path(path)
        self._records, self.calibration = load_keypoints(self.path)
        self._next = 0
        self._last_t_s = -np.inf
        self._pacer = _Pacer(realtime)
        self.frames = 0
        self.dropped = 0
        self.ended = False

    def __len__(self) -> int:
        return len(self._records)

    def read(self, timeout_s: float) -> StereoKeypoints | None:
        deadline_s = time.monotonic() + max(0.0, timeout_s)
        while self._next < len(self._records):
            record = self._records[self._next]
            if not (np.isfinite(record.t_host_s) and record.t_host_s > self._last_t_s):
                self._next += 1
                self.dropped += 1
                continue
            if not self._pacer.wait(record.t_host_s, deadline_s):
                return None
            self._next += 1
            self._last_t_s = record.t_host_s
            self.frames += 1
            return record
        self.ended = True
        return None

    def __iter__(self) -> Iterator[StereoKeypoints]:
        while not self.ended:
            record = self.read(1.0)
            if record is not None:
                yield record

    def close(self) -> None:
        self.ended = True

    def __enter__(self) -> KeypointReplay:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
