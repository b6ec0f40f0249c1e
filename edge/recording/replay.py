"""`sipose replay`: re-run the pipeline offline on a recording's raw inputs, into a new recording.

What it feeds the pipeline is what the live system had: each pod's samples on their recorded (clock-fitted)
host times, resampled at the recorded tick times (the `/pose` t_pose_s; a 60 Hz grid if the recording has
no poses), and the camera frames lifted again from their 2D keypoints with the recorded camera calibration
(or, without 2D keypoints, the recorded lifted ones), picked for each tick as the live mailbox picks them.
The recorded calibration is applied; the model is the one named (default: the recording's, else the
shipped `sipose_fusion`). The same `Pipeline.step` runs, so a replay with the same model reproduces the
live poses up to what only the live run knew (which samples had arrived when a tick ran).

The output holds every raw input and metadata message of the source unchanged, the replay's `/model`, and
the new `/pose` messages, each at the log time of its tick (the source's host-to-unix clock offset).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from edge.body.rotations import matrix_to_quat
from edge.recording import RecordingError
from edge.recording.reader import Recording, read_recording
from edge.recording.writer import (
    MESSAGE_ENCODING,
    PROFILE,
    SCHEMA_ENCODING,
    SCHEMAS,
    encode_message,
    pose_message,
)

TICK_HZ = 60.0
_REPLACED_TOPICS = ("/pose", "/model")


@dataclass
class ReplayResult:
    source: Path
    out: Path
    model: str
    ticks: int = 0
    poses: int = 0
    recorded_seconds: float = 0.0
    wall_seconds: float = 0.0
    counters: dict = field(default_factory=dict)

    @property
    def speed_x(self) -> float:
        return self.recorded_seconds / self.wall_seconds if self.wall_seconds > 0 else float("inf")


def default_output_path(source: Path) -> Path:
    """`x.mcap` -> `x.replay.mcap`."""
    return (
        source.with_suffix(".replay.mcap")
        if source.suffix == ".mcap"
        else source.with_name(source.name + ".replay.mcap")
    )


def _model_name(recording: Recording, model: str | None) -> str:
    if model:
        return model
    recorded = (recording.model or {}).get("name", "")
    for suffix in (".int8.onnx", ".onnx"):
        if recorded.endswith(suffix):
            return recorded[: -len(suffix)]
    return "sipose_fusion"


def tick_times_s(recording: Recording) -> np.ndarray:
    """The ticks to replay: the recorded poses' tick times, or a 60 Hz grid over the pods' common span."""
    if len(recording.poses):
        return np.asarray(recording.poses.t_pose_s, dtype=np.float64)
    spans = [(p.t_host_s.min(), p.t_host_s.max()) for p in recording.pods.values() if p.t_host_s.size]
    if not spans:
        return np.zeros(0)
    t0, t1 = max(s[0] for s in spans), min(s[1] for s in spans)
    return t0 + np.arange(max(0, int((t1 - t0) * TICK_HZ))) / TICK_HZ


def pods_at_ticks(recording: Recording, ticks_s: np.ndarray) -> list[dict]:
    """Per tick, {BodyLocation: TickSample}: every pod's samples resampled at the ticks in one pass."""
    from edge.pods.manager import TickSample
    from edge.pods.protocol import BodyLocation
    from edge.pods.resample import DEFAULT_MAX_GAP_S, PodSeries, Resampled, resample

    per_tick: list[dict] = [{} for _ in ticks_s]
    for name, track in recording.pods.items():
        location = BodyLocation[name]
        order = np.argsort(track.t_host_s, kind="stable")
        t = track.t_host_s[order]
        keep = np.concatenate([[True], np.diff(t) > 0])  # strictly increasing (a reboot may repeat)
        series = PodSeries(
            t[keep],
            track.quat_world_from_sensor[order][keep],
            track.acc_world_mps2[order][keep],
            track.gyr_sensor_rps[order][keep],
        )
        r = resample(series, ticks_s, DEFAULT_MAX_GAP_S)
        for i in range(len(ticks_s)):
            at = slice(i, i + 1)
            one = Resampled(r.t_host_s[at], r.quat_world_from_sensor[at], r.acc_world_mps2[at],
                            r.gyr_sensor_rps[at], r.valid[at])  # fmt: skip
            per_tick[i][location] = TickSample(one, None)
    return per_tick


def lifted_keypoints(recording: Recording, relift: bool = False) -> list:
    """The camera frames as the pipeline takes them (LiftedKeypoints), oldest first: the recorded lifted
    frames, or (`relift`, or none recorded) the 2D keypoints lifted again with the camera calibration."""
    from edge.perception.stage import lift_detections

    use_2d = relift or not recording.keypoints3d
    if use_2d and recording.keypoints2d and recording.camera_calibration is not None:
        frames = [lift_detections(d, recording.camera_calibration) for d in recording.keypoints2d]
    else:
        frames = list(recording.keypoints3d)
    return sorted(frames, key=lambda k: k.t_capture_s)


def replay_recording(
    source: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    model: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    relift: bool = False,
    block_ticks: int = 600,
    model_dir: str | os.PathLike[str] | None = None,
) -> ReplayResult:
    """Replay `source` into `out` (default FILE.replay.mcap); see the module docstring. `relift`: lift
    the 2D keypoints again (a changed lifting) instead of using the recorded lifted ones; the ticks run
    `block_ticks` at a time through Pipeline.step_many; `model_dir`: where the model NAME is (default
    edge.paths.model_dir())."""
    from edge.fusion.inference import FusionModel, FusionModelError
    from edge.pipeline import KeypointMailbox, PipelineSettings, start_pipeline

    t_start = time.perf_counter()
    source = Path(source)
    out = Path(out) if out is not None else default_output_path(source)
    if out.resolve() == source.resolve():
        raise RecordingError(f"{out}: the output must not be the recording being replayed")
    topics = {"/pods/samples", "/camera/keypoints3d", "/pose"} | (
        {"/camera/keypoints2d"} if relift else set()
    )
    recording = read_recording(source, topics=topics, keep_raw=True)
    if recording.calibration is None:
        raise RecordingError(f"{source}: holds no calibration (it stopped before the T-pose calibrated)")
    if len(recording.pods) < 6:
        raise RecordingError(f"{source}: holds samples of {len(recording.pods)} pods, the pipeline needs 6")
    name = _model_name(recording, model)
    try:
        fusion_model = FusionModel.load(name, precision="int8", model_dir=model_dir)
    except FusionModelError as exc:
        raise RecordingError(f"model {name!r}: {exc}") from None

    ticks_s = tick_times_s(recording)
    pods = pods_at_ticks(recording, ticks_s)
    frames = lifted_keypoints(recording, relift)
    settings = PipelineSettings(tick_hz=TICK_HZ)
    pipeline = start_pipeline(recording.calibration, fusion_model, settings)
    mailbox = KeypointMailbox()
    poses = []
    next_frame = 0
    for start in range(0, len(ticks_s), block_ticks):
        block = ticks_s[start : start + block_ticks]
        keypoints = []
        for t_s in block:  # as the live mailbox picks them: the newest frame that belongs to the tick
            while (
                next_frame < len(frames)
                and frames[next_frame].t_capture_s <= t_s + settings.keypoint_max_lead_s
            ):
                mailbox.put(frames[next_frame], arrived_s=frames[next_frame].t_capture_s)
                next_frame += 1
            keypoints.append(mailbox.for_tick(float(t_s), settings)[0])
        block_pods = pods[start : start + block_ticks]
        poses += [p for p in pipeline.step_many(block.tolist(), block_pods, keypoints) if p is not None]
        if progress is not None:
            progress(min(start + block_ticks, len(ticks_s)), len(ticks_s))

    model_doc = {"name": fusion_model.onnx_path.name,
                 "version": {k: fusion_model.meta.get(k) for k in ("code_version", "training_data")},
                 "replay_of": str(source)}  # fmt: skip
    _write_output(recording.raw, out, poses, recording.unix_offset_ns, model_doc)
    result = ReplayResult(source, out, name, ticks=len(ticks_s), poses=len(poses))
    result.recorded_seconds = recording.duration_s
    result.counters = dict(pipeline.counters.__dict__)
    result.wall_seconds = time.perf_counter() - t_start
    return result


def _write_output(
    messages: list[tuple[str, int, bytes]], out: Path, poses: list, offset_ns: int, model_doc: dict
) -> None:
    """Source messages (less /pose and /model) + the new /model + the new poses, merged by log time."""
    tmp = out.with_name(out.name + ".part")
    with tmp.open("wb") as f:
        writer = Writer(f, compression=CompressionType.LZ4)  # offline: lz4 compresses ~5x faster than zstd
        writer.start(profile=PROFILE, library="sipose replay")
        channels: dict[str, int] = {}

        def add(topic: str, data: bytes, t_ns: int) -> None:
            if topic not in channels:
                schema = SCHEMAS.get(topic, {"title": topic, "type": "object"})
                schema_id = writer.register_schema(
                    schema["title"], SCHEMA_ENCODING, json.dumps(schema).encode()
                )
                channels[topic] = writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
            writer.add_message(channels[topic], log_time=t_ns, data=data, publish_time=t_ns)

        pose_ns = [offset_ns + int(p.t_pose_s * 1e9) for p in poses]
        quats = matrix_to_quat(np.array([p.rot_local for p in poses])) if poses else np.zeros((0, 24, 4))
        k = 0
        first = True
        for topic, t_ns, data in messages:
            if first:
                add("/model", encode_message("/model", model_doc), t_ns)
                first = False
            while k < len(poses) and pose_ns[k] <= t_ns:
                add("/pose", encode_message("/pose", pose_message(poses[k], quats[k])), pose_ns[k])
                k += 1
            if topic not in _REPLACED_TOPICS:
                add(topic, data, t_ns)
        for j in range(k, len(poses)):
            add("/pose", encode_message("/pose", pose_message(poses[j], quats[j])), pose_ns[j])
        writer.finish()
    os.replace(tmp, out)
