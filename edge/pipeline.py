"""The live pipeline, one tick per camera frame (DESIGN.md's data flow), after the calibration.

    pods (PodManager.tick)  ─┐
    keypoints (LiftedKeypoints, newest from the camera thread's KeypointMailbox) ─┤
                             └─> Pipeline.step: calibration applied (R_MB, a_M) -> FrameInputs
                                  -> FusionPipeline (one ONNX step, root tracker) -> PoseFrame -> sinks

`Pipeline.step` is a pure-ish function of its inputs and the recurrent state: the caller (the demo, `sipose
run`, `sipose bench`) owns the clock, the pods and the camera, so the same step runs live, in replay and in
tests. A tick whose keypoints are missing or stale is a partial camera dropout for the model and the
tracker, never a stall. A pod without a valid sample at the tick keeps its last value (counted); a pod
never seen means there is nothing to fuse yet (the tick returns None, counted).

Latency of a tick: from the arrival of the last input the tick uses (the first pod sample after the tick
time, or its keypoints) to its pose handed to the sinks; `latency_ms` of each PoseFrame.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from edge.body.keypoints import N_KEYPOINTS
from edge.body.shape import BodyShape
from edge.body.skeleton import IMU_SITE_ORDER
from edge.calibration.imu import apply_imu_calibration
from edge.calibration.store import Calibration
from edge.fusion.encoding import FrameInputs
from edge.fusion.step import FusionPipeline
from edge.output.pose import PoseFlags, PoseFrame
from edge.perception.stage import LiftedKeypoints
from edge.pods.manager import TickSample
from edge.pods.protocol import BodyLocation
from edge.priority import TICK_PRIORITY

SITE_LOCATIONS: tuple[BodyLocation, ...] = tuple(BodyLocation[name.upper()] for name in IMU_SITE_ORDER)
TRUNK_CONF_SEEN = 0.05  # mean trunk confidence below this: the camera does not see the subject


@dataclass(frozen=True)
class PipelineSettings:
    tick_hz: float = 60.0
    keypoint_max_age_s: float = 0.05  # keypoints captured longer than this before the tick are stale
    keypoint_max_lead_s: float = 0.009  # ...or this long after it (half a 60 Hz frame)


def is_fresh(t_tick_s: float, keypoints: LiftedKeypoints | None, settings: PipelineSettings) -> bool:
    """Whether `keypoints` belong to the tick at `t_tick_s` (captured within the settings' window)."""
    return keypoints is not None and (
        t_tick_s - settings.keypoint_max_age_s
        <= keypoints.t_capture_s
        <= t_tick_s + settings.keypoint_max_lead_s
    )


class PoseSink(Protocol):
    def send(self, frame: PoseFrame) -> object: ...


@dataclass
class PipelineCounters:
    ticks: int = 0
    poses: int = 0
    not_ready: int = 0  # ticks before every pod had sent a sample
    imu_held: int = 0  # pod-ticks that reused the pod's last valid sample
    camera_ticks: int = 0  # ticks with fresh keypoints of the subject
    camera_missing_ticks: int = 0  # ticks without (dropout, occlusion, stale keypoints)
    sink_errors: int = 0


class KeypointMailbox:
    """Hand-over from the camera thread: the last `keep_s` of lifted frames, so a tick processed late still
    finds the frame that belongs to it. Frames are never queued without bound: the oldest fall out, and
    one that falls out before any tick looked at it is counted as dropped."""

    def __init__(self, keep_s: float = 1.0, max_rate_hz: float = 120.0) -> None:
        self._lock = threading.Lock()
        self._frames: deque[tuple[LiftedKeypoints, float, list[bool]]] = deque(
            maxlen=int(keep_s * max_rate_hz)
        )
        self.received = 0
        self.dropped_unused = 0

    def put(self, keypoints: LiftedKeypoints, arrived_s: float | None = None) -> None:
        arrived_s = time.monotonic() if arrived_s is None else arrived_s
        with self._lock:
            if len(self._frames) == self._frames.maxlen and not self._frames[0][2][0]:
                self.dropped_unused += 1
            self._frames.append((keypoints, arrived_s, [False]))
            self.received += 1

    def for_tick(
        self, t_tick_s: float, settings: PipelineSettings
    ) -> tuple[LiftedKeypoints | None, float | None]:
        """The newest frame that belongs to the tick at `t_tick_s` (is_fresh), with its arrival time."""
        with self._lock:
            for keypoints, arrived_s, used in reversed(self._frames):
                if is_fresh(t_tick_s, keypoints, settings):
                    used[0] = True
                    return keypoints, arrived_s
        return None, None


@dataclass
class Pipeline:
    """Calibration + fusion + sinks; `step` once per tick (see the module docstring)."""

    calibration: Calibration
    fusion: FusionPipeline
    settings: PipelineSettings = field(default_factory=PipelineSettings)
    sinks: list[PoseSink] = field(default_factory=list)
    counters: PipelineCounters = field(default_factory=PipelineCounters)
    _last_quat: np.ndarray = field(default_factory=lambda: np.full((len(SITE_LOCATIONS), 4), np.nan))
    _last_acc: np.ndarray = field(default_factory=lambda: np.zeros((len(SITE_LOCATIONS), 3)))
    _ready: bool = False  # every site has had a valid sample
    _seq: int = 0

    @property
    def shape(self) -> BodyShape:
        return BodyShape(self.calibration.bone_lengths_m)

    def _pods(self, pods: dict[BodyLocation, TickSample]) -> tuple[bool, float | None]:
        """Update the per-site samples from a tick; (every site has a value, last arrival time)."""
        arrived: list[float] = []
        rows: list[int] = []
        quats, accs = [], []
        for i, location in enumerate(SITE_LOCATIONS):
            tick = pods.get(location)
            if tick is not None and tick.resampled.valid[0]:
                rows.append(i)
                quats.append(tick.resampled.quat_world_from_sensor)
                accs.append(tick.resampled.acc_world_mps2)
                if tick.arrived_s is not None:
                    arrived.append(tick.arrived_s)
        self.counters.imu_held += len(SITE_LOCATIONS) - len(rows)
        if rows:  # one copy for all sites (each value (1, 4) / (1, 3): the tick's one time)
            self._last_quat[rows] = np.concatenate(quats)
            self._last_acc[rows] = np.concatenate(accs)
        if not self._ready:
            self._ready = bool(np.all(np.isfinite(self._last_quat)))
        return self._ready, (max(arrived) if arrived else None)

    def fresh(self, t_tick_s: float, keypoints: LiftedKeypoints | None) -> bool:
        return is_fresh(t_tick_s, keypoints, self.settings)

    def step(
        self,
        t_tick_s: float,
        pods: dict[BodyLocation, TickSample],
        keypoints: LiftedKeypoints | None = None,
        keypoints_arrived_s: float | None = None,
    ) -> PoseFrame | None:
        """One tick at host time `t_tick_s`: the pods resampled there, the newest keypoints (or None)."""
        return self.step_many([t_tick_s], [pods], [keypoints], [keypoints_arrived_s])[0]

    def step_many(
        self,
        ticks_s: Sequence[float],
        pods: Sequence[dict[BodyLocation, TickSample]],
        keypoints: Sequence[LiftedKeypoints | None],
        keypoints_arrived_s: Sequence[float | None] | None = None,
    ) -> list[PoseFrame | None]:
        """Consecutive ticks at once (`sipose replay`): the same poses as `step` on each in turn, with the
        per-frame maths vectorised over the ticks (FusionPipeline.run). The poses are made inside the tick's
        critical section (edge.priority), then handed to the sinks."""
        with TICK_PRIORITY.critical():
            poses = self._poses(ticks_s, pods, keypoints, keypoints_arrived_s)
        for pose in poses:
            if pose is None:
                continue
            for sink in self.sinks:
                try:
                    sink.send(pose)
                except Exception:  # noqa: BLE001 - a broken sink must not stop capture; counted
                    self.counters.sink_errors += 1
        return poses

    def _poses(
        self,
        ticks_s: Sequence[float],
        pods: Sequence[dict[BodyLocation, TickSample]],
        keypoints: Sequence[LiftedKeypoints | None],
        keypoints_arrived_s: Sequence[float | None] | None,
    ) -> list[PoseFrame | None]:
        n = len(ticks_s)
        arrived_kp = list(keypoints_arrived_s) if keypoints_arrived_s is not None else [None] * n
        quat, acc = np.empty((n, *self._last_quat.shape)), np.empty((n, *self._last_acc.shape))
        p_c, p_r, conf = (
            np.zeros((n, N_KEYPOINTS, 3)),
            np.zeros((n, N_KEYPOINTS, 3)),
            np.zeros((n, N_KEYPOINTS)),
        )
        ready = np.zeros(n, dtype=bool)
        inputs_arrived: list[list[float]] = [[] for _ in range(n)]
        for i, t_tick_s in enumerate(ticks_s):
            self.counters.ticks += 1
            ready[i], pods_arrived_s = self._pods(pods[i])
            if not ready[i]:
                self.counters.not_ready += 1
                continue
            kp = keypoints[i]
            if self.fresh(t_tick_s, kp) and kp.seen:  # type: ignore[union-attr]
                p_c[i], p_r[i], conf[i] = kp.p_c_m, kp.p_r_m, kp.conf  # type: ignore[union-attr]
                if arrived_kp[i] is not None:
                    inputs_arrived[i].append(arrived_kp[i])  # type: ignore[arg-type]
            if pods_arrived_s is not None:
                inputs_arrived[i].append(pods_arrived_s)
            quat[i], acc[i] = self._last_quat, self._last_acc
        poses: list[PoseFrame | None] = [None] * n
        idx = np.flatnonzero(ready)
        if idx.size == 0:
            return poses
        cal = self.calibration
        rot_world_from_bone, acc_world_mps2 = apply_imu_calibration(
            quat[idx], acc[idx], cal.rot_model_from_imu, cal.rot_sensor_from_bone
        )
        frames = FrameInputs(
            imu_rot_world_from_bone=rot_world_from_bone,
            imu_acc_world_mps2=acc_world_mps2,
            rot_camera_from_world=cal.rot_camera_from_world,
            p_c_m=p_c[idx],
            p_r_m=p_r[idx],
            conf=conf[idx],
            bone_lengths_m=cal.bone_lengths_m,
        )
        out, root_cam_m, root_vel_cam_mps = self.fusion.run(frames, 1.0 / self.settings.tick_hz)
        rot_cw = np.asarray(cal.rot_camera_from_world)
        root_pos_m = (root_cam_m - cal.t_camera_from_world_m) @ rot_cw  # rows: R^T (p - t)
        root_vel_mps = root_vel_cam_mps @ rot_cw
        for k, i in enumerate(idx):
            confidence = float(np.mean(conf[i]))
            seen = confidence >= TRUNK_CONF_SEEN
            self.counters.camera_ticks += int(seen)
            self.counters.camera_missing_ticks += int(not seen)
            pose = PoseFrame(
                seq=self._seq,
                t_pose_s=float(ticks_s[i]),
                t_host_s=0.0,  # stamped below, once the frame is checked
                rot_local=out.rot_local[k],
                root_pos_m=root_pos_m[k],
                root_vel_mps=root_vel_mps[k],
                contact=np.asarray(out.contact_prob[k], dtype=np.float64),
                confidence=confidence,
                flags=(PoseFlags.NONE if seen else PoseFlags.CAMERA_DROPOUT)
                | (PoseFlags.ROOT_UNCERTAIN if self.fusion.root_uncertain[k] else PoseFlags.NONE),
            )
            now_s = time.monotonic()
            pose = pose.stamped(now_s, 1e3 * (now_s - max(inputs_arrived[i])) if inputs_arrived[i] else 0.0)
            self._seq += 1
            self.counters.poses += 1
            poses[i] = pose
        return poses


def start_pipeline(
    calibration: Calibration,
    model,
    settings: PipelineSettings | None = None,
    sinks: list[PoseSink] | None = None,
) -> Pipeline:
    """The pipeline for a fresh calibration: the subject's shape, the model's recurrent state zeroed, the
    tracker starting from the first camera measurement."""
    fusion = FusionPipeline(model, BodyShape(calibration.bone_lengths_m))
    # the calibration puts the world's origin on the floor (edge.calibration.camera)
    fusion.set_floor(calibration.rot_camera_from_world, calibration.t_camera_from_world_m, 0.0)
    fusion.reset()
    return Pipeline(calibration, fusion, settings or PipelineSettings(), list(sinks or []))


__all__ = [
    "start_pipeline",
    "KeypointMailbox",
    "Pipeline",
    "PipelineCounters",
    "PipelineSettings",
    "PoseSink",
    "SITE_LOCATIONS",
]
