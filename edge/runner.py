"""Running the live system on the host clock: the tick loop and the self-calibrating start.

- `tick_loop`: at each tick time (the camera's frames, 60 Hz) wait until every pod's sample after it has
  arrived (at most `lag_s`), then hand out the pods resampled there and the keypoint frame that belongs to the
  tick. A tick processed late (a busy CPU) still gets its own inputs: the pods keep seconds of samples and
  the mailbox a second of frames; its latency shows it.
- `TickCpu`: the tick loop on a CPU of its own. Everything the run starts (pod readers, the camera thread,
  the recorder process, the simulators) runs on the other CPUs, and the tick thread alone on the last one:
  on this 2-core machine the demo's latency p99 was 6-8 ms with the tick thread sharing both CPUs and
  3.3-6.2 ms pinned (back-to-back runs of the same code).
- `hand_over_frame`: the camera thread's job, one frame's detections into the KeypointMailbox.
- `CalibrationCollector`: the appliance needs no screen. From switch-on it keeps every tick's pod samples
  (in the pods' own worlds) and lifted keypoints; the T-pose detector watches the keypoints, and when it
  says ready, the calibration session (edge.calibration.session) runs on what was collected: the heading
  reference window (the pods lying flat before they were strapped on), the held T-pose, the camera
  alignment and the body shape. A refusal says why; collection goes on and a later hold is tried again.

Used by `sipose demo` (simulated pods and camera) and `sipose run` (real devices).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from edge.calibration import CalibrationRefused
from edge.calibration.imu import PodWindow
from edge.calibration.session import Capture, SessionResult, calibrate_capture
from edge.calibration.tpose import TPoseDetector, TPoseState, TPoseStatus
from edge.errors import SiposeError
from edge.perception.stage import LiftedKeypoints, lift_detections
from edge.pipeline import SITE_LOCATIONS, KeypointMailbox, PipelineSettings
from edge.pods.manager import PodManager, TickSample
from edge.pods.protocol import BodyLocation
from edge.priority import TICK_PRIORITY

# The longest a tick waits for the pod samples after it (5 ms at 200 Hz plus link jitter); a pod that is
# later than this (or gone) is resampled from what it has, or held (edge.pipeline).
DEFAULT_LAG_S = 0.012
# How late past its deadline a tick may still be processed (tick_loop): while the T-pose is collected, and
# once poses stream (half a 60 Hz tick).
COLLECT_MAX_BEHIND_S = 0.05
LIVE_MAX_BEHIND_S = 0.5 / 60.0


class TickCpuError(SiposeError):
    """A tick_cpu setting that names no usable CPU."""


class TickCpu:
    """Give the tick loop a CPU of its own (see the module docstring), as a context:

        with TickCpu("auto") as cpus:   # from here the calling thread runs on the other CPUs, and so does
            ...start pods, camera, recorder...   # every thread and process it starts
            cpus.pin_tick_thread()      # then the calling thread moves to the tick CPU alone
            for tick in tick_loop(...): ...
                                        # on exit the calling thread may run anywhere again

    `setting`: "auto" (the highest CPU this process may use, when it may use at least two), a CPU number, or
    None (no pinning). Where the OS has no CPU affinity (macOS), nothing is pinned."""

    def __init__(self, setting: int | str | None = "auto") -> None:
        self.allowed = frozenset(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else frozenset()
        self.cpu = self._choose(setting)

    def _choose(self, setting: int | str | None) -> int | None:
        if setting is None or len(self.allowed) < 2:
            return None
        if setting == "auto":
            return max(self.allowed)
        if isinstance(setting, bool) or not isinstance(setting, int) or setting not in self.allowed:
            raise TickCpuError(
                f'tick_cpu = {setting!r}: expected "auto", null or one of the CPUs {sorted(self.allowed)}'
            )
        return setting

    def __enter__(self) -> TickCpu:
        if self.cpu is not None:
            os.sched_setaffinity(threading.get_native_id(), self.allowed - {self.cpu})
        return self

    def pin_tick_thread(self) -> None:
        """Move the calling thread (the tick loop's) onto the tick CPU."""
        if self.cpu is not None:
            os.sched_setaffinity(threading.get_native_id(), {self.cpu})

    def __exit__(self, *exc: object) -> None:
        if self.cpu is not None:
            os.sched_setaffinity(threading.get_native_id(), self.allowed)


@dataclass(frozen=True)
class Tick:
    index: int
    t_s: float  # host clock
    pods: dict[BodyLocation, TickSample]
    keypoints: LiftedKeypoints | None
    keypoints_arrived_s: float | None


@dataclass
class TickLoopCounters:
    ticks: int = 0
    skipped: int = 0  # ticks dropped because the loop was more than max_behind_s late


def tick_loop(
    manager: PodManager,
    mailbox: KeypointMailbox,
    tick_times_s: Iterable[float],
    settings: PipelineSettings,
    lag_s: float = DEFAULT_LAG_S,
    max_behind_s: float | Callable[[], float] = COLLECT_MAX_BEHIND_S,
    counters: TickLoopCounters | None = None,
    stall_s: float = 0.1,
) -> Iterator[Tick]:
    """One Tick per host time in `tick_times_s`, each handed out once its inputs are due. A tick more than
    `max_behind_s` past its deadline (t + lag_s) is skipped and counted: a live system drops ticks rather
    than falling behind for good. `max_behind_s` may be a function, asked at every tick: the consumer
    tolerates late ticks while it collects the T-pose (COLLECT_MAX_BEHIND_S: every tick of the hold
    counts) and drops them once it streams poses (LIVE_MAX_BEHIND_S: a pose 50 ms late is worth less
    than the next one on time). After a stall (the consumer spent more than `stall_s` on one tick: the
    calibration's fit, a few hundred ms) every tick already past its deadline is skipped, so the pipeline
    starts on a live tick instead of working through a backlog."""
    counters = counters if counters is not None else TickLoopCounters()
    stalled = False
    for index, t_s in enumerate(tick_times_s):
        late_s = time.monotonic() - (t_s + lag_s)
        limit_s = max_behind_s() if callable(max_behind_s) else max_behind_s
        if late_s > (0.0 if stalled else limit_s):
            counters.skipped += 1
            continue
        stalled = False
        manager.wait_for_samples_after(t_s, deadline_s=t_s + lag_s)  # early when all pods are in
        with TICK_PRIORITY.critical():  # the I/O threads wait (edge.priority); Pipeline.step goes on
            pods = manager.tick(t_s)
            keypoints, arrived_s = mailbox.for_tick(t_s, settings)
        counters.ticks += 1
        handed_s = time.monotonic()
        yield Tick(index, t_s, pods, keypoints, arrived_s)
        stalled = time.monotonic() - handed_s > stall_s


def hand_over_frame(detections, calibration, mailbox: KeypointMailbox, recorder=None) -> LiftedKeypoints:
    """One camera frame's detections (edge.camera.source.StereoKeypoints) into the mailbox: the camera
    thread's job in `sipose run` and the demo. Stamped as they come in, lifted with the StereoCalibration
    once a running tick is out (edge.priority: a frame that comes during a tick is not its input), handed to
    the recorder (when there is one) and to the mailbox."""
    arrived_s = time.monotonic()
    TICK_PRIORITY.wait()
    lifted = lift_detections(detections, calibration)
    if recorder is not None:
        recorder.write_keypoints(detections, lifted)
    mailbox.put(lifted, arrived_s=arrived_s)
    return lifted


def pod_samples(pods: dict[BodyLocation, TickSample]) -> tuple[np.ndarray, np.ndarray]:
    """(quat (6, 4), acc (6, 3)) in IMU_SITE_ORDER, in the pods' own worlds; NaN for a pod without a value."""
    quat, acc = np.full((len(SITE_LOCATIONS), 4), np.nan), np.full((len(SITE_LOCATIONS), 3), np.nan)
    for i, location in enumerate(SITE_LOCATIONS):
        tick = pods.get(location)
        if tick is not None and bool(tick.resampled.valid[0]):
            quat[i], acc[i] = tick.resampled.quat_world_from_sensor[0], tick.resampled.acc_world_mps2[0]
    return quat, acc


@dataclass
class CalibrationCollector:
    """Collect ticks until a held T-pose calibrates (see the module docstring).

    `reference_window_s`: (start, end) tick times during which the pods lay flat as the heading
    reference; None calibrates the headings from the T-pose and the nominal mountings (less exact).
    `keep_s` bounds the memory: older ticks are forgotten (the reference window is kept).
    """

    subject: str
    reference_window_s: tuple[float, float] | None
    keep_s: float = 30.0
    detector: TPoseDetector = field(default_factory=TPoseDetector)
    status: TPoseStatus | None = None
    refusals: list[str] = field(default_factory=list)
    _t: list[float] = field(default_factory=list)
    _quat: list[np.ndarray] = field(default_factory=list)
    _acc: list[np.ndarray] = field(default_factory=list)
    _p: list[np.ndarray] = field(default_factory=list)
    _c: list[np.ndarray] = field(default_factory=list)
    _reference: PodWindow | None = None

    def _window(self, t0_s: float, t1_s: float) -> PodWindow:
        t = np.array(self._t)
        keep = (t >= t0_s) & (t <= t1_s)
        return PodWindow(t[keep], np.array(self._quat)[keep], np.array(self._acc)[keep])

    def add(self, tick: Tick) -> SessionResult | None:
        """One tick; the session's result once a T-pose calibrated, else None."""
        quat, acc = pod_samples(tick.pods)
        kp = tick.keypoints if tick.keypoints is not None else LiftedKeypoints.unseen(tick.t_s)
        self._t.append(tick.t_s)
        self._quat.append(quat)
        self._acc.append(acc)
        self._p.append(kp.p_c_m)
        self._c.append(kp.conf)
        ref = self.reference_window_s
        if ref is not None and self._reference is None and tick.t_s > ref[1]:
            self._reference = self._window(*ref)
        while self._t and self._t[0] < tick.t_s - self.keep_s:
            for values in (self._t, self._quat, self._acc, self._p, self._c):
                values.pop(0)
        self.status = self.detector.update(tick.t_s, kp.p_c_m, kp.conf)
        if self.status.state is not TPoseState.READY:
            return None
        capture = Capture(
            reference=self._reference,  # type: ignore[arg-type]
            pods=self._window(-np.inf, np.inf),
            t_s=np.array(self._t),
            p_c_m=np.array(self._p),
            conf=np.array(self._c),
        )
        try:
            return calibrate_capture(capture, self.subject, use_reference=self._reference is not None)
        except CalibrationRefused as exc:
            self.refusals.append(str(exc))
            self.detector.reset()
            return None
