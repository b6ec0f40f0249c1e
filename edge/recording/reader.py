"""Reading a recording back: every message of one MCAP file (finished or not), as arrays per topic.

`stream_records` is the one tolerant walk over an MCAP file's records that `sipose recover`, `replay` and
`export` share: mcap 1.6's `make_reader` refuses a file whose writer never finished, `StreamReader` yields
every complete record until the tear; the walk stops there and says why.

`read_recording` decodes the sipose topics (edge.recording.writer's table) into a `Recording`: the pods'
raw samples per body location, the camera's 2D and lifted keypoints, the metadata (the calibration, the
camera calibration, the model) as they were last written, and the poses.
"""

from __future__ import annotations

import gc
import io
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream

from edge.errors import SiposeError
from edge.recording import RecordingError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_SIZE_LIMIT = 256 * 2**20  # a torn length field must not make us allocate gigabytes


@dataclass
class StreamEnd:
    """How a walk over a file ended: cleanly (footer and closing magic), or why it stopped early."""

    ended_cleanly: bool = False
    stop_reason: str = ""


def open_checked(path: str | os.PathLike[str]) -> Path:
    """`path` as a Path, after checking it is a file that starts with the MCAP magic."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    with path.open("rb") as f:
        magic = f.read(len(MCAP_MAGIC))
    if magic != MCAP_MAGIC:
        raise RecordingError(f"{path}: not an MCAP file (it starts with {magic!r}, not the MCAP magic)")
    return path


def stream_records(src, end: StreamEnd) -> Iterator[Schema | Channel | Message]:
    """Every complete Schema, Channel and Message of the open binary file `src`, in file order; `end` is
    filled in when the walk stops (at the footer, or at the first record that does not read)."""
    records = StreamReader(src, validate_crcs=True, record_size_limit=_RECORD_SIZE_LIMIT).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except (EndOfFile, struct.error):  # struct.error: a fixed-size field cut short
            end.stop_reason = "the file ends inside a record (the writer did not finish)"
            return
        except InvalidMagic:
            end.stop_reason = "the closing magic is missing or damaged"
            return
        except (McapError, ValueError, KeyError, IndexError) as exc:  # CRC, torn fields
            end.stop_reason = f"a damaged record: {exc}"
            return
        if isinstance(record, (Schema, Channel, Message)):
            yield record
        elif isinstance(record, Footer):
            end.ended_cleanly = True


_RECORD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, uncompressed crc, compression length


def iter_messages(
    path: str | os.PathLike[str], end: StreamEnd | None = None
) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, payload bytes) of every complete message of the file at `path`, in file order.

    The same records as `stream_records` (tested equal), read ~5x faster: mcap's StreamReader parses every
    field through Python stream objects, which dominated `sipose replay`; here the record framing and the
    messages inside chunks are unpacked straight from the bytes (mcap still decompresses and CRC-checks
    the chunks, and parses the rare Schema and Channel records)."""
    end = end if end is not None else StreamEnd()
    data = memoryview(open_checked(path).read_bytes())
    topics: dict[int, str] = {}
    offset = len(MCAP_MAGIC)
    while True:
        if offset == len(data):
            end.stop_reason = "the file ends without a footer (the writer did not finish)"
            return
        if offset + _RECORD.size > len(data):
            end.stop_reason = "the file ends inside a record (the writer did not finish)"
            return
        opcode, length = _RECORD.unpack_from(data, offset)
        start, offset = offset + _RECORD.size, offset + _RECORD.size + length
        if length > _RECORD_SIZE_LIMIT or offset > len(data):
            end.stop_reason = "the file ends inside a record (the writer did not finish)"
            return
        content = data[start:offset]
        try:
            if opcode == Opcode.MESSAGE:
                yield from _message(content, topics)
            elif opcode == Opcode.CHUNK:
                yield from _chunk_messages(content, topics)
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(ReadDataStream(io.BytesIO(content)))
                topics.setdefault(channel.id, channel.topic)
            elif opcode == Opcode.FOOTER:
                end.ended_cleanly = True  # as stream_records: the footer was read
                if bytes(data[offset:]) != MCAP_MAGIC:
                    end.stop_reason = "the closing magic is missing or damaged"
                return
        except (McapError, ValueError, KeyError, IndexError, struct.error) as exc:  # CRC, torn fields
            end.stop_reason = f"a damaged record: {exc}"
            return


def _message(content: memoryview, topics: dict[int, str]) -> Iterator[tuple[str, int, bytes]]:
    channel_id, _seq, log_time, _publish = _MESSAGE.unpack_from(content, 0)
    topic = topics.get(channel_id)
    if topic is not None:
        yield topic, log_time, bytes(content[_MESSAGE.size :])


def _chunk_messages(content: memoryview, topics: dict[int, str]) -> Iterator[tuple[str, int, bytes]]:
    t0, t1, size, crc, n_comp = _CHUNK_HEAD.unpack_from(content, 0)
    at = _CHUNK_HEAD.size
    compression = bytes(content[at : at + n_comp]).decode()
    (n_data,) = struct.unpack_from("<Q", content, at + n_comp)
    at += n_comp + 8
    chunk = Chunk(compression=compression, data=bytes(content[at : at + n_data]), message_start_time=t0,
                  message_end_time=t1, uncompressed_crc=crc, uncompressed_size=size)  # fmt: skip
    stream, n = get_chunk_data_stream(chunk, validate_crc=True)
    records = memoryview(stream.read(n))
    offset = 0
    while offset < n:
        opcode, length = _RECORD.unpack_from(records, offset)
        start, offset = offset + _RECORD.size, offset + _RECORD.size + length
        if opcode == Opcode.MESSAGE:
            yield from _message(records[start:offset], topics)
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(ReadDataStream(io.BytesIO(records[start:offset])))
            topics.setdefault(channel.id, channel.topic)


@dataclass(frozen=True)
class PodTrack:
    """One pod's recorded samples, in the order received (N of them); t_host_s as the clock fit stood."""

    serial: str
    location: str  # BodyLocation name
    seq: np.ndarray  # (N,) int
    t_pod_us: np.ndarray  # (N,) int
    t_host_s: np.ndarray  # (N,)
    flags: np.ndarray  # (N,) int
    quat_world_from_sensor: np.ndarray  # (N, 4) wxyz
    acc_world_mps2: np.ndarray  # (N, 3)
    gyr_sensor_rps: np.ndarray  # (N, 3)


@dataclass(frozen=True)
class PoseTrack:
    """The recorded output poses (T of them)."""

    seq: np.ndarray  # (T,)
    t_pose_s: np.ndarray  # (T,) the tick time
    t_host_s: np.ndarray  # (T,)
    quat_local_wxyz: np.ndarray  # (T, 24, 4)
    root_pos_m: np.ndarray  # (T, 3) world
    root_vel_mps: np.ndarray  # (T, 3)
    contact: np.ndarray  # (T, 2)
    confidence: np.ndarray  # (T,)
    flags: np.ndarray  # (T,)
    latency_ms: np.ndarray  # (T,)

    def __len__(self) -> int:
        return int(self.t_pose_s.shape[0])


@dataclass
class Recording:
    """Everything one recording file holds (see the module docstring)."""

    path: Path
    pods: dict[str, PodTrack]  # by location name
    keypoints2d: list[Any]  # edge.camera.source.StereoKeypoints
    keypoints3d: list[Any]  # edge.perception.stage.LiftedKeypoints
    calibration: Any  # edge.calibration.store.Calibration, or None
    camera_calibration: Any  # edge.camera.source.StereoCalibration, or None
    model: dict[str, Any] | None
    poses: PoseTrack
    messages_by_topic: dict[str, int] = field(default_factory=dict)
    undecodable: int = 0  # messages whose JSON did not decode into their type (skipped)
    end: StreamEnd = field(default_factory=StreamEnd)
    unix_offset_ns: int = 0  # log time (unix ns) minus host time (ns), from the pod batches
    raw: list[tuple[str, int, bytes]] = field(default_factory=list)  # every message, when asked (keep_raw)

    @property
    def duration_s(self) -> float:
        t = [p.t_host_s for p in self.pods.values() if p.t_host_s.size] + (
            [self.poses.t_pose_s] if len(self.poses) else []
        )
        if not t:
            return 0.0
        return float(max(a.max() for a in t) - min(a.min() for a in t))


_POSE_FIELDS = ("seq", "t_pose_s", "t_host_s", "quat_local_wxyz", "root_pos_m", "root_vel_mps", "contact",
                "confidence", "flags", "latency_ms")  # fmt: skip


def _pose_track(rows: list[dict[str, Any]]) -> PoseTrack:
    cols = {name: [row[name] for row in rows] for name in _POSE_FIELDS}
    shapes = {"quat_local_wxyz": (24, 4), "root_pos_m": (3,), "root_vel_mps": (3,), "contact": (2,)}
    arrays = {}
    for name, values in cols.items():
        dtype = np.int64 if name in ("seq", "flags") else np.float64
        arr = np.asarray(values, dtype=dtype)
        if not rows:
            arr = arr.reshape((0, *shapes.get(name, ())))
        arrays[name] = arr
    return PoseTrack(**arrays)


def _pod_track(serial: str, location: str, docs: list[dict[str, Any]]) -> PodTrack:
    """A pod's /pods/samples batches joined (each batch's fields are per-sample lists)."""

    def column(name: str, dtype: type, width: int | None = None) -> np.ndarray:
        values = [v for doc in docs for v in doc[name]]  # one conversion per field, not per batch
        return np.asarray(values, dtype=dtype).reshape((-1,) if width is None else (-1, width))

    return PodTrack(
        serial=serial,
        location=location,
        seq=column("seq", np.int64),
        t_pod_us=column("t_pod_us", np.int64),
        t_host_s=column("t_host_s", np.float64),
        flags=column("flags", np.int64),
        quat_world_from_sensor=column("quat_world_from_sensor_wxyz", np.float64, 4),
        acc_world_mps2=column("acc_world_mps2", np.float64, 3),
        gyr_sensor_rps=column("gyr_sensor_rps", np.float64, 3),
    )


def read_recording(
    path: str | os.PathLike[str], topics: set[str] | None = None, keep_raw: bool = False
) -> Recording:
    """Decode the file at `path` (see the module docstring); `topics` limits what is decoded (the
    metadata topics are always read); `keep_raw` also keeps every message's bytes (one pass for a
    replay that copies them). A malformed message is skipped and counted, never fatal."""
    path = Path(path)
    gc_was_on = gc.isenabled()
    gc.disable()  # decoding makes ~10^5 containers and no cycles: collections only cost (a third)
    try:
        return _read(path, topics, keep_raw)
    finally:
        if gc_was_on:
            gc.enable()


def _read(path: Path, topics: set[str] | None, keep_raw: bool) -> Recording:
    from edge.calibration.store import Calibration
    from edge.camera.source import StereoCalibration, StereoKeypoints
    from edge.perception.stage import LiftedKeypoints
    from edge.recording.writer import METADATA_TOPICS

    end = StreamEnd()
    counts: dict[str, int] = {}
    pod_rows: dict[tuple[str, str], list[dict[str, Any]]] = {}
    pose_rows: list[dict[str, Any]] = []
    kp2d: list[Any] = []
    kp3d: list[Any] = []
    meta: dict[str, Any] = {}
    undecodable = 0
    raw: list[tuple[str, int, bytes]] = []
    offsets_ns: list[int] = []
    for topic, t_ns, data in iter_messages(path, end):
        counts[topic] = counts.get(topic, 0) + 1
        if keep_raw:
            raw.append((topic, t_ns, data))
        if topics is not None and topic not in topics and topic not in METADATA_TOPICS:
            continue
        try:
            doc = orjson.loads(data)
            if topic == "/pods/samples":
                n = len(doc["seq"])
                if not all(len(doc[k]) == n for k in ("t_pod_us", "t_host_s", "flags", "acc_world_mps2")):
                    raise ValueError("a batch whose fields differ in length")
                pod_rows.setdefault((doc["serial"], doc["location"]), []).append(doc)
                if n:  # a batch is handed to the recorder as its last sample arrives
                    offsets_ns.append(t_ns - int(doc["t_host_s"][-1] * 1e9))
            elif topic == "/pose":
                pose_rows.append(doc)
            elif topic == "/camera/keypoints2d":
                arrays = [np.asarray(doc[k], dtype=float) for k in ("xy_l_px", "conf_l", "xy_r_px", "conf_r")]
                kp2d.append(StereoKeypoints(float(doc["t_host_s"]), *arrays))
            elif topic == "/camera/keypoints3d":
                arrays = [np.asarray(doc[k], dtype=float) for k in ("p_c_m", "p_r_m", "conf")]
                kp3d.append(LiftedKeypoints(float(doc["t_capture_s"]), *arrays))
            elif topic == "/calibration":
                meta[topic] = Calibration.from_document(doc, source=f"{path} /calibration")
            elif topic == "/camera/calibration":
                meta[topic] = StereoCalibration.from_json(doc)
            elif topic == "/model":
                meta[topic] = doc
        except (ValueError, KeyError, TypeError, SiposeError):  # not its type (orjson errors are ValueErrors)
            undecodable += 1
    pods: dict[str, PodTrack] = {}
    for (serial, location), rows in pod_rows.items():
        if location in pods:  # a pod swapped mid-session: keep the one with more samples
            if len(rows) <= pods[location].seq.size:
                continue
        pods[location] = _pod_track(serial, location, rows)
    return Recording(
        path=path,
        pods=pods,
        keypoints2d=kp2d,
        keypoints3d=kp3d,
        calibration=meta.get("/calibration"),
        camera_calibration=meta.get("/camera/calibration"),
        model=meta.get("/model"),
        poses=_pose_track(pose_rows),
        messages_by_topic=counts,
        undecodable=undecodable,
        end=end,
        unix_offset_ns=int(np.median(offsets_ns)) if offsets_ns else 0,
        raw=raw,
    )
