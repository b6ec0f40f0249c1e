"""`Recorder`: the raw inputs and the pose of a session as MCAP files, built to survive the field.

One JSON-encoded channel per input, each with a JSON schema (Foxglove shows them as they are):

| topic | payload |
|---|---|
| `/pods/samples` | a pod's samples in batches of <= 10: serial, location; each seq, t_pod_us, t_host_s, |
| | quat, acc, gyr, flags |
| `/camera/keypoints2d` | `StereoKeypoints` (rectified pixels, both images) |
| `/camera/keypoints3d` | `LiftedKeypoints` (p_C, p_R, confidence) |
| `/camera/calibration` | `StereoCalibration.to_json()` |
| `/calibration` | `Calibration.to_document()` |
| `/model` | the fusion model's name and version info |
| `/pose` | `PoseFrame` with `rot_local` as 24 wxyz quaternions |

Times: every message's MCAP `log_time` is the unix time (ns) it was handed to the recorder, the same
clock as `RecorderStatus`; the payloads keep their own `t_host_s` (time.monotonic) and pod clocks.

Why it is built this way (DESIGN.md, mcap 1.6 as measured): a killed writer loses only its open chunk,
so chunks are small (16 KiB, a fraction of a second at 6 x 200 Hz + 60 Hz); bytes go to the kernel as
each chunk closes (no user-space buffer), so a killed process loses nothing more; `fdatasync` runs at
most every `fsync_interval_s` so a power cut loses about that much without hammering the card; files
rotate every `rotate_after_s` and each new file repeats the metadata, so every file stands alone.
A full disk or a vanished / read-only card stops the recorder (state says why); later writes are
counted as dropped and never raise, so capture and live output go on.
"""

from __future__ import annotations

import errno
import json
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.writer import CompressionType, Writer

from edge.priority import TICK_PRIORITY
from edge.recording import RecordingError

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
PROFILE = "sipose"

STATE_RECORDING = "recording"
STATE_DISK_FULL = "stopped_disk_full"
STATE_ERROR = "stopped_error"
STATE_CLOSED = "closed"

_DISK_FULL_ERRNOS = {errno.ENOSPC, errno.EDQUOT}

_NUM = {"type": "number"}
_INT = {"type": "integer"}


def _arr(item: dict[str, Any], n: int | None = None) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "array", "items": item}
    if n is not None:
        schema.update(minItems=n, maxItems=n)
    return schema


def _obj(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties, "required": sorted(properties)}


_VEC3 = _arr(_NUM, 3)
_DOC = {"type": "object"}  # documents whose own format (and version field) lives with their module

SCHEMAS: dict[str, dict[str, Any]] = {
    "/pods/samples": _obj(
        "sipose.PodSamples",
        {
            "serial": {"type": "string"},
            "location": {"type": "string"},
            "seq": _arr(_INT),
            "t_pod_us": _arr(_INT),
            "t_host_s": _arr(_NUM),
            "flags": _arr(_INT),
            "quat_world_from_sensor_wxyz": _arr(_arr(_NUM, 4)),
            "acc_world_mps2": _arr(_VEC3),
            "gyr_sensor_rps": _arr(_VEC3),
        },
    ),
    "/camera/keypoints2d": _obj(
        "sipose.StereoKeypoints",
        {
            "t_host_s": _NUM,
            "xy_l_px": _arr(_arr(_NUM, 2)),
            "conf_l": _arr(_NUM),
            "xy_r_px": _arr(_arr(_NUM, 2)),
            "conf_r": _arr(_NUM),
        },
    ),
    "/camera/keypoints3d": _obj(
        "sipose.LiftedKeypoints",
        {"t_capture_s": _NUM, "p_c_m": _arr(_VEC3), "p_r_m": _arr(_VEC3), "conf": _arr(_NUM)},
    ),
    "/camera/calibration": {"title": "sipose.StereoCalibration", **_DOC},
    "/calibration": {"title": "sipose.Calibration", **_DOC},
    "/model": _obj("sipose.Model", {"name": {"type": "string"}, "version": {"type": "object"}}),
    "/pose": _obj(
        "sipose.PoseFrame",
        {
            "seq": _INT,
            "t_pose_s": _NUM,
            "t_host_s": _NUM,
            "quat_local_wxyz": _arr(_arr(_NUM, 4), 24),
            "root_pos_m": _VEC3,
            "root_vel_mps": _VEC3,
            "contact": _arr(_NUM, 2),
            "confidence": _NUM,
            "flags": _INT,
            "latency_ms": _NUM,
        },
    ),
}
METADATA_TOPICS = ("/camera/calibration", "/calibration", "/model")


@dataclass(frozen=True)
class RecorderSettings:
    """How the recorder writes; the defaults suit an SD card at the kit's data rates."""

    chunk_size_bytes: int = 16 * 1024  # a killed writer loses at most one open chunk
    fsync_interval_s: float = 0.5  # fdatasync at most this often (power-cut loss vs card wear)
    rotate_after_s: float = 600.0  # a new file every 10 min
    compression: str = "zstd"  # "zstd", "lz4" or "none"
    file_prefix: str = "sipose"
    # write_* only queue the message; a background thread encodes and writes it, so the pods' reader
    # threads and the pipeline never wait on JSON or the card. A full queue drops (counted).
    queue_messages: int = 20_000  # about 13 s at the kit's ~1,500 messages/s

    def __post_init__(self) -> None:
        if self.queue_messages < 1:
            raise RecordingError(f"queue_messages must be >= 1, got {self.queue_messages}")
        if self.chunk_size_bytes < 1024:
            raise RecordingError(f"chunk_size_bytes must be >= 1024, got {self.chunk_size_bytes}")
        if not self.fsync_interval_s >= 0:
            raise RecordingError(f"fsync_interval_s must be >= 0, got {self.fsync_interval_s}")
        if not self.rotate_after_s > 0:
            raise RecordingError(f"rotate_after_s must be > 0, got {self.rotate_after_s}")
        if self.compression not in _COMPRESSION:
            raise RecordingError(
                f"compression must be one of {sorted(_COMPRESSION)}, got {self.compression!r}"
            )


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass(frozen=True)
class RecorderStatus:
    state: str  # recording | stopped_disk_full | stopped_error | closed
    path: Path | None  # the file being (or last) written
    files: tuple[Path, ...]  # every file this recorder opened, oldest first
    bytes_written: int  # handed to the kernel, all files
    messages: int  # accepted into the writer, all files
    dropped_messages: int  # refused: after a stop, or not encodable
    last_error: str  # "" when none
    fsync_count: int
    fsync_total_s: float
    fsync_max_s: float


class _KernelFile:
    """The file object the MCAP writer writes to: every write goes straight to the kernel (no Python
    buffer a SIGKILL would lose), short writes are completed, and bytes are counted."""

    def __init__(self, path: Path) -> None:
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.ino = os.fstat(self.fd).st_ino
        self.offset = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            self.offset += n
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self.offset

    def flush(self) -> None:
        pass

    def close(self) -> None:
        fd, self.fd = self.fd, -1
        if fd >= 0:
            os.close(fd)


@dataclass
class _Open:
    """The file in progress: its writer and the channel ids it registered."""

    path: Path
    file: _KernelFile
    writer: Writer
    channel_ids: dict[str, int] = field(default_factory=dict)
    t_opened_s: float = 0.0


def encode_message(topic: str, payload: Any) -> bytes:
    """A message's JSON bytes (orjson writes numpy arrays directly); ValueError when it is not valid."""
    data = orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY)
    # orjson writes NaN/inf as null; no field of the sample, keypoint and pose schemas may be null, so a
    # null there is a non-finite value: not a valid message.
    if topic not in METADATA_TOPICS and b"null" in data:
        raise ValueError("a non-finite number")
    return data


def pod_samples_message(serial: str, location: object, rows: list[tuple[Any, float]]) -> dict[str, Any]:
    """One pod's batch: rows of (SampleReport, t_host_s), oldest first."""
    reports = [report for report, _ in rows]
    return {
        "serial": str(serial),
        "location": getattr(location, "name", str(location)),
        "seq": [int(r.seq) for r in reports],
        "t_pod_us": [int(r.t_pod_us) for r in reports],
        "t_host_s": [float(t) for _, t in rows],
        "flags": [int(r.flags) for r in reports],
        "quat_world_from_sensor_wxyz": _list([r.quat_world_from_sensor for r in reports]),
        "acc_world_mps2": _list([r.acc_world_mps2 for r in reports]),
        "gyr_sensor_rps": _list([r.gyr_sensor_rps for r in reports]),
    }


def keypoints2d_message(detections: Any) -> dict[str, Any]:
    return {
        "t_host_s": float(detections.t_host_s),
        "xy_l_px": _list(detections.xy_l_px),
        "conf_l": _list(detections.conf_l),
        "xy_r_px": _list(detections.xy_r_px),
        "conf_r": _list(detections.conf_r),
    }


def keypoints3d_message(lifted: Any) -> dict[str, Any]:
    return {
        "t_capture_s": float(lifted.t_capture_s),
        "p_c_m": _list(lifted.p_c_m),
        "p_r_m": _list(lifted.p_r_m),
        "conf": _list(lifted.conf),
    }


def pose_message(frame: Any, quat_local_wxyz: np.ndarray | None = None) -> dict[str, Any]:
    """`quat_local_wxyz`: the frame's quaternions when the caller has them (one call for many frames)."""
    quat = frame.quat_local_wxyz() if quat_local_wxyz is None else quat_local_wxyz
    return {
        "seq": int(frame.seq),
        "t_pose_s": float(frame.t_pose_s),
        "t_host_s": float(frame.t_host_s),
        "quat_local_wxyz": _list(quat),
        "root_pos_m": _list(frame.root_pos_m),
        "root_vel_mps": _list(frame.root_vel_mps),
        "contact": _list(frame.contact),
        "confidence": float(frame.confidence),
        "flags": int(frame.flags),
        "latency_ms": float(frame.latency_ms),
    }


POD_BATCH_SAMPLES = 10  # pod samples per /pods/samples message (50 ms at 200 Hz)
POD_BATCH_MAX_AGE_S = 0.1  # a pod's partial batch is written once its first sample is this old


class RecordingSink:
    """The write interface every recorder offers (in this process, or in its own: edge.recording.process).
    Each write_* hands `_submit` the topic and a function that builds the message's JSON-able dict.

    Pod samples, the bulk of the data (6 x 200 Hz), go out in batches per pod: a tenth of the messages,
    so a tenth of the per-message cost in the writer, the file and every reader; a batch waits at most
    `POD_BATCH_MAX_AGE_S` (well inside the 0.5 s a power cut may lose)."""

    _pods_lock: threading.Lock
    _pod_batches: dict[str, tuple[object, list[tuple[Any, float]], float]]

    def _init_sink(self) -> None:
        self._pods_lock = threading.Lock()
        self._pod_batches = {}  # serial -> (location, rows, monotonic time of the first)
        self._next_age_check_s = 0.0
        self.bad_samples = 0  # non-finite samples refused (counted in the status's dropped_messages)
        self.sink_error = ""

    def _submit(self, topic: str, payload: Callable[[], Any]) -> None:
        raise NotImplementedError

    def write_pod_sample(self, serial: str, location: object, report: Any, t_host_s: float) -> None:
        """One `SampleReport` of pod `serial` at `location` (a BodyLocation or its name)."""
        finite = math.isfinite(t_host_s) and all(
            math.isfinite(v)
            for v in (*report.quat_world_from_sensor, *report.acc_world_mps2, *report.gyr_sensor_rps)
        )
        now_s = time.monotonic()
        full: list[tuple[str, object, list[tuple[Any, float]]]] = []
        with self._pods_lock:
            if not finite:
                self.bad_samples += 1
                self.sink_error = f"/pods/samples: pod {serial} sent a non-finite sample (seq {report.seq})"
                return
            entry = self._pod_batches.get(serial)
            if entry is None or entry[0] != location:
                if entry is not None:
                    full.append((serial, entry[0], entry[1]))
                entry = (location, [], now_s)
                self._pod_batches[serial] = entry
            entry[1].append((report, float(t_host_s)))
            if len(entry[1]) >= POD_BATCH_SAMPLES:
                full.append((serial, location, entry[1]))
                del self._pod_batches[serial]
            if now_s >= self._next_age_check_s:  # not every sample: this runs 1,200 times a second
                self._next_age_check_s = now_s + POD_BATCH_MAX_AGE_S / 4
                for other, (loc, rows, t_first_s) in list(self._pod_batches.items()):
                    if now_s - t_first_s >= POD_BATCH_MAX_AGE_S:  # a pod that went quiet
                        full.append((other, loc, rows))
                        del self._pod_batches[other]
        for one_serial, loc, rows in full:
            self._submit_pods(one_serial, loc, rows)

    def flush_pod_batches(self) -> None:
        """Hand over every partial pod batch now (before a close or a flush)."""
        with self._pods_lock:
            batches, self._pod_batches = self._pod_batches, {}
        for serial, (location, rows, _) in batches.items():
            self._submit_pods(serial, location, rows)

    def _submit_pods(self, serial: str, location: object, rows: list[tuple[Any, float]]) -> None:
        self._submit("/pods/samples", lambda: pod_samples_message(serial, location, rows))

    def write_keypoints(self, detections: Any = None, lifted: Any = None) -> None:
        """A camera frame's `StereoKeypoints` and / or its `LiftedKeypoints`."""
        if detections is not None:
            self._submit("/camera/keypoints2d", lambda: keypoints2d_message(detections))
        if lifted is not None:
            self._submit("/camera/keypoints3d", lambda: keypoints3d_message(lifted))

    def send(self, frame: Any) -> None:
        """The pipeline's sink interface (edge.pipeline.PoseSink): record the pose."""
        self.write_pose(frame)

    def write_pose(self, frame: Any) -> None:
        """One `PoseFrame`."""
        self._submit("/pose", lambda: pose_message(frame))

    def write_metadata(
        self,
        *,
        calibration: Any = None,
        camera_calibration: Any = None,
        model_name: str | None = None,
        model_version: Mapping[str, Any] | None = None,
    ) -> None:
        """The session's context: a `Calibration`, a `StereoCalibration`, the model's name and version
        info. Each is written now and again at the start of every later file."""
        if calibration is not None:
            self._submit("/calibration", calibration.to_document)
        if camera_calibration is not None:
            self._submit("/camera/calibration", camera_calibration.to_json)
        if model_name is not None:
            self._submit("/model", lambda: {"name": str(model_name), "version": dict(model_version or {})})


class Recorder(RecordingSink):
    """Writes one session into `folder` (see the module header). Thread-safe; never raises on I/O."""

    def __init__(self, folder: str | os.PathLike[str], settings: RecorderSettings | None = None) -> None:
        self._init_sink()
        self.folder = Path(folder)
        self.settings = settings or RecorderSettings()
        self._lock = threading.Lock()
        self._state = STATE_RECORDING
        self._open: _Open | None = None
        self._files: list[Path] = []
        self._bytes_closed = 0
        self._messages = 0
        self._dropped = 0
        self._last_error = ""
        self._metadata: dict[str, bytes] = {}  # topic -> payload, repeated at the start of each file
        self._t_last_sync_s = time.monotonic()
        self._fsync_count = 0
        self._fsync_total_s = 0.0
        self._fsync_max_s = 0.0
        self._queue: queue.Queue[tuple[str, Any, int] | None] = queue.Queue(self.settings.queue_messages)
        self._drainer = threading.Thread(target=self._drain, name="recorder", daemon=True)
        with self._lock:
            self._guard(self._start_file)
        self._drainer.start()

    def status(self) -> RecorderStatus:
        """The state after every message queued so far (waits for the writer thread to catch up)."""
        if self._drainer.is_alive():
            self.flush()
        with self._lock:
            current = self._open.file.offset if self._open is not None else 0
            return RecorderStatus(
                state=self._state,
                path=self._files[-1] if self._files else None,
                files=tuple(self._files),
                bytes_written=self._bytes_closed + current,
                messages=self._messages,
                dropped_messages=self._dropped + self.bad_samples,
                last_error=self._last_error or self.sink_error,
                fsync_count=self._fsync_count,
                fsync_total_s=self._fsync_total_s,
                fsync_max_s=self._fsync_max_s,
            )

    def close(self) -> RecorderStatus:
        """Finish the current file (a valid MCAP with its summary); later writes count as dropped."""
        self.flush_pod_batches()
        if self._drainer.is_alive():
            self.flush()
            self._queue.put(None)
            self._drainer.join()
        with self._lock:
            if self._state == STATE_RECORDING:
                self._guard(self._finish_file)
            if self._state == STATE_RECORDING:
                self._state = STATE_CLOSED
        return self.status()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals ----------------------------------------------------------------------------------

    def _submit(self, topic: str, payload: Any) -> None:
        """Queue a message (payload: a function building its JSON-able dict, called on the writer thread)."""
        self._enqueue((topic, payload, time.time_ns()))

    def write_encoded(self, topic: str, data: bytes, t_ns: int) -> None:
        """Queue a message already encoded (encode_message) and stamped (unix ns), as a recorder in another
        process hands it over."""
        self._enqueue((topic, data, t_ns))

    def _enqueue(self, item: tuple[str, Any, int]) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._lock:
                self._dropped += 1
                self._last_error = f"{item[0]}: recorder queue full ({self.settings.queue_messages} messages)"

    def _drain(self) -> None:
        while True:
            item = self._queue.get()
            TICK_PRIORITY.wait()  # not while a tick runs (edge.priority)
            try:
                if item is None:
                    return
                self._write_now(*item)
            finally:
                self._queue.task_done()

    def flush(self) -> None:
        """Hand over the partial pod batches and wait until every queued message is written (or dropped)."""
        self.flush_pod_batches()
        self._queue.join()

    def _write_now(self, topic: str, payload: Any, t_ns: int) -> None:
        try:
            data = payload if isinstance(payload, bytes) else encode_message(topic, payload())
        except (TypeError, ValueError, AttributeError) as exc:
            with self._lock:
                self._dropped += 1
                self._last_error = f"{topic}: message not encodable ({exc})"
            return
        with self._lock:
            if topic in METADATA_TOPICS:
                self._metadata[topic] = data
            if self._state != STATE_RECORDING:
                self._dropped += 1
                return
            self._guard(self._add, topic, data, t_ns)
            if self._state != STATE_RECORDING:
                self._dropped += 1  # it hit the error: in the file only if its chunk was whole

    def _add(self, topic: str, data: bytes, t_ns: int) -> None:
        assert self._open is not None
        now_s = time.monotonic()
        if now_s - self._open.t_opened_s >= self.settings.rotate_after_s:
            self._finish_file()
            self._start_file(t_ns)
        self._add_to_open(topic, data, t_ns)
        self._messages += 1
        if now_s - self._t_last_sync_s >= self.settings.fsync_interval_s:
            self._sync(now_s)

    def _add_to_open(self, topic: str, data: bytes, t_ns: int) -> None:
        assert self._open is not None
        channel_id = self._open.channel_ids.get(topic)
        if channel_id is None:
            writer = self._open.writer
            schema_id = writer.register_schema(
                SCHEMAS[topic]["title"], SCHEMA_ENCODING, json.dumps(SCHEMAS[topic]).encode()
            )
            channel_id = writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
            self._open.channel_ids[topic] = channel_id
        self._open.writer.add_message(channel_id, log_time=t_ns, data=data, publish_time=t_ns)

    def _sync(self, now_s: float) -> None:
        """fdatasync the open file, and notice a file that vanished (card pulled, folder removed):
        writes to an unlinked file succeed and are lost, so check that the name still points at it."""
        assert self._open is not None
        t0 = time.perf_counter()
        os.fdatasync(self._open.file.fd)
        dt_s = time.perf_counter() - t0
        self._fsync_count += 1
        self._fsync_total_s += dt_s
        self._fsync_max_s = max(self._fsync_max_s, dt_s)
        self._t_last_sync_s = now_s
        try:
            same = os.stat(self._open.path).st_ino == self._open.file.ino
        except FileNotFoundError:
            same = False
        if not same:
            raise FileNotFoundError(errno.ENOENT, "the recording file was removed", str(self._open.path))

    def _start_file(self, t_ns: int | None = None) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime())
        for n in range(1000):
            path = self.folder / f"{self.settings.file_prefix}-{stamp}-{n:03d}.mcap"
            if not path.exists():
                break
        file = _KernelFile(path)
        self._files.append(path)
        writer = Writer(
            file,  # type: ignore[arg-type]  # duck-typed: write / tell / flush / close
            chunk_size=self.settings.chunk_size_bytes,
            compression=_COMPRESSION[self.settings.compression],
        )
        self._open = _Open(path, file, writer, t_opened_s=time.monotonic())
        writer.start(profile=PROFILE, library="sipose")
        t_ns = time.time_ns() if t_ns is None else t_ns  # not after the message that rotated
        for topic, data in self._metadata.items():
            self._add_to_open(topic, data, t_ns)

    def _finish_file(self) -> None:
        current, self._open = self._open, None
        if current is None:
            return
        try:
            current.writer.finish()
            os.fdatasync(current.file.fd)
        finally:
            self._bytes_closed += current.file.offset
            current.file.close()

    def _guard(self, action: Any, *args: Any) -> None:
        """Run `action`; an OSError stops the recorder cleanly instead of reaching the capture loop."""
        try:
            action(*args)
        except OSError as exc:
            self._stop(exc)

    def _stop(self, exc: OSError) -> None:
        self._state = STATE_DISK_FULL if exc.errno in _DISK_FULL_ERRNOS else STATE_ERROR
        where = exc.filename or (self._open.path if self._open else self.folder)
        self._last_error = f"{where}: {exc.strerror or exc} (errno {exc.errno}); recording stopped"
        current, self._open = self._open, None
        if current is not None:
            # No finish(): after a failed write the file ends in a partial record; `sipose recover`
            # salvages every complete chunk before it.
            self._bytes_closed += current.file.offset
            try:
                current.file.close()
            except OSError:
                pass


def _list(value: Any) -> np.ndarray:
    """An array orjson writes as nested JSON lists (non-finite values become null, which readers reject)."""
    return np.ascontiguousarray(value, dtype=np.float64)
