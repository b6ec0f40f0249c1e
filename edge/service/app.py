"""`sipose service --config FILE`: boot-and-capture, the way systemd runs the kit (deploy/sipose.service).

    switch-on ─> READY=1 ─> wait for the six pods ─> start recording (every raw input, from now on)
             ─> camera thread ─> calibration: the stored one when the pods have run since it was made
                 (a service restart), else the self-calibrating T-pose (edge.runner)
             ─> every tick: pipeline -> UDP / VMC / recorder; the status page and STATUS= line updated

It keeps going through pod unplugs (the pod manager re-attaches; the pipeline holds the pod's last value)
and camera dropouts (the tracker carries the root), and a full, read-only or pulled card stops only the
recording (its state on the status page). The watchdog is fed from a thread of its own only while the tick
loop's heartbeat is fresh: a loop stuck in a driver gets the service restarted (Restart=on-failure).
SIGTERM (systemctl stop) sends STOPPING=1, closes the recording cleanly and exits 0.

`sipose run` is this same loop without systemd, recording or status page (edge.cli_run).
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from edge.cli_run import N_PODS, TICK_HZ, CameraThread, RunConfig, RunConfigError
from edge.service.notify import SystemdNotifier, feed_interval_s

if TYPE_CHECKING:
    from edge.runner import TickCpu

log = logging.getLogger(__name__)

HEARTBEAT_STALE_S = 3.0  # the tick loop beats every tick (60 Hz); a calibration fit takes ~1 s
STATUS_INTERVAL_S = 0.5


@dataclass(frozen=True)
class ServiceConfig(RunConfig):
    """RunConfig (edge.cli_run) plus where the appliance records and shows its status."""

    recordings: str | None = "/var/lib/sipose/recordings"  # null: do not record
    status_address: str | None = "127.0.0.1:8080"  # null: no status page
    reuse_calibration: bool = True  # reuse the stored calibration when the pods have run since it was made

    @classmethod
    def load(cls, path: Path) -> ServiceConfig:
        config = super().load(path)
        if not isinstance(config.reuse_calibration, bool):
            raise RunConfigError(f"{path}: reuse_calibration must be true or false")
        return config  # type: ignore[return-value]


class Watchdog:
    """Feeds systemd's watchdog every `feed_interval_s` while `beat()` was called within `stale_after_s`."""

    def __init__(self, notifier: SystemdNotifier, stale_after_s: float = HEARTBEAT_STALE_S) -> None:
        self.notifier = notifier
        self.stale_after_s = stale_after_s
        self.interval_s = feed_interval_s(notifier.watchdog_interval_s)
        self.fed = 0
        self.withheld = 0  # feeds skipped because the heartbeat was stale
        self._last_beat_s = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="watchdog", daemon=True)

    def beat(self) -> None:
        self._last_beat_s = time.monotonic()

    def healthy(self) -> bool:
        return time.monotonic() - self._last_beat_s <= self.stale_after_s

    def start(self) -> Watchdog:
        if self.interval_s is not None:
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        assert self.interval_s is not None
        while not self._stop.wait(self.interval_s):
            if self.healthy():
                self.notifier.watchdog()
                self.fed += 1
            else:
                if not self.withheld:
                    log.warning("the capture loop is stuck: not feeding the watchdog")
                self.withheld += 1


def pods_booted_before(latest: dict, t_unix_s: float, now_unix_s: float) -> bool:
    """Whether every pod (edge.pods.manager.LatestSample by serial) has run since before `t_unix_s`: its
    pod clock (microseconds since its boot) says it booted earlier, so its heading reference is the same
    one a calibration made then was fitted to."""
    if not latest:
        return False
    return all(now_unix_s - s.sample.t_pod_us * 1e-6 < t_unix_s for s in latest.values())


class ServiceState:
    """The latest status snapshot (edge.service.status_page's contract), swapped whole under a lock."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._snapshot: dict[str, Any] = {}

    def set(self, snapshot: dict[str, Any]) -> None:
        with self._lock:
            self._snapshot = snapshot

    def get(self) -> dict[str, Any]:
        with self._lock:
            return self._snapshot


def _pods_panel(manager: Any, now_s: float) -> list[dict[str, Any]]:
    latest = manager.latest()
    rows = []
    for serial, st in sorted(manager.stats().items()):
        sample = latest.get(serial)
        rows.append(
            {
                "serial": serial,
                "location": st.location.name.lower(),
                "connected": st.connected,
                "rate_hz": st.rate_hz,
                "missing_samples": st.missing_samples,
                "bad_reports": st.bad_reports,
                "reconnects": st.reconnects,
                "temperature_c": sample.sample.temperature_c if sample is not None else None,
                "last_seen_s": None if st.last_t_host_s is None else max(0.0, now_s - st.last_t_host_s),
            }
        )
    return rows


def _recording_panel(recorder: Any, folder: str | None) -> dict[str, Any]:
    if recorder is None:
        return {"state": "off", "file": None, "bytes": 0, "free_bytes": None, "messages": 0, "dropped": 0,
                "error": ""}  # fmt: skip
    st = recorder.status()
    try:
        free = shutil.disk_usage(folder).free if folder else None
    except OSError:
        free = None
    return {"state": st.state, "file": str(st.path) if st.path else None, "bytes": st.bytes_written,
            "free_bytes": free, "messages": st.messages, "dropped": st.dropped_messages,
            "error": st.last_error}  # fmt: skip


def _pose_panel(pose: Any, shape: Any) -> dict[str, Any] | None:
    if pose is None:
        return None
    from edge.body.fk import forward_kinematics
    from edge.body.skeleton import PARENTS

    pos_rel_m, _ = forward_kinematics(pose.rot_local[None], shape)
    return {"t_s": pose.t_pose_s, "joints_m": pos_rel_m[0] + pose.root_pos_m, "parents": list(PARENTS),
            "root_pos_m": pose.root_pos_m, "flags": int(pose.flags)}  # fmt: skip


def run_service(
    config: ServiceConfig,
    stop: threading.Event,
    notifier: SystemdNotifier | None = None,
    state: ServiceState | None = None,
) -> dict:
    """The appliance until `stop` is set or `config.seconds` pass (see the module docstring); the counters.
    Everything it starts runs on the CPUs the tick loop leaves (edge.runner.TickCpu, `config.tick_cpu`)."""
    from edge.runner import TickCpu

    with TickCpu(config.tick_cpu) as cpus:
        return _run_service(config, stop, notifier, state, cpus)


def _run_service(
    config: ServiceConfig,
    stop: threading.Event,
    notifier: SystemdNotifier | None,
    state: ServiceState | None,
    cpus: TickCpu,
) -> dict:
    from edge import __version__
    from edge.body.shape import BodyShape
    from edge.calibration import CalibrationError
    from edge.calibration.store import load_calibration, save_calibration
    from edge.fusion.inference import FusionModel
    from edge.output.udp import UdpPoseSender
    from edge.output.vmc import VmcSender
    from edge.pipeline import SITE_LOCATIONS, KeypointMailbox, Pipeline, PipelineSettings, start_pipeline
    from edge.pods.locations import PodLocations
    from edge.pods.manager import ManagerSettings, PodManager
    from edge.runner import (
        COLLECT_MAX_BEHIND_S,
        LIVE_MAX_BEHIND_S,
        CalibrationCollector,
        TickLoopCounters,
        tick_loop,
    )

    notifier = notifier or SystemdNotifier({})
    state = state or ServiceState()
    t_start_s = time.monotonic()
    watchdog = Watchdog(notifier).start()
    model = FusionModel.load(config.model, precision="int8")
    settings = PipelineSettings(tick_hz=TICK_HZ)
    mailbox = KeypointMailbox()
    manager_settings = ManagerSettings(
        urls=tuple(config.pods.get("urls", [])), scan_usb=bool(config.pods.get("scan_usb", True))
    )
    result: dict = {"calibrated": False, "calibration": None}
    panels: dict[str, Any] = {
        "service": {"state": "waiting for pods", "uptime_s": 0.0, "version": __version__, "error": ""},
        "expected_locations": [loc.name.lower() for loc in SITE_LOCATIONS],
        "calibration": {"state": "waiting", "subject": config.subject, "detail": ""},
        "recording": _recording_panel(None, None),
        "camera": {
            "url": config.camera,
            "state": "off",
            "frames": 0,
            "fps": None,
            "errors": 0,
            "seen": False,
        },
        "pods": [],
        "pose": None,
    }
    status_server = None
    if config.status_address:
        from edge.service.status_page import StatusServer

        status_server = StatusServer(config.status_address, state.get).start()
        log.info("status page on %s", status_server.url)
    notifier.ready(status="waiting for pods")
    recorder = camera = None
    sinks: list = []
    pipeline: Pipeline | None = None
    try:
        with PodManager(manager_settings, PodLocations()) as manager:
            print(f"waiting for {N_PODS} pods ...", flush=True)
            while not manager.wait_for_pods(N_PODS, timeout_s=0.5):
                watchdog.beat()  # waiting is healthy
                panels["pods"] = _pods_panel(manager, time.monotonic())
                panels["service"]["uptime_s"] = time.monotonic() - t_start_s
                state.set(dict(panels))
                if stop.is_set():
                    return result | {"pods": len(manager.serials())}
            if config.recordings:
                from edge.recording.process import RecorderProcess

                recorder = RecorderProcess(config.recordings)
                manager.on_sample = recorder.write_pod_sample
                sinks.append(recorder)
            camera = _wait_for_camera(config, mailbox, recorder, stop, watchdog, notifier, state, panels)
            if camera is None:
                return result | {"pods": len(manager.serials()), "camera": "never found"}
            if recorder is not None:
                version = {k: model.meta.get(k) for k in ("code_version", "training_data")}
                recorder.write_metadata(
                    camera_calibration=camera.calibration,
                    model_name=model.onnx_path.name,
                    model_version=version,
                )
            if config.udp:
                sinks.append(UdpPoseSender(config.udp))
            t0_s = time.monotonic()
            collector = CalibrationCollector(config.subject, (t0_s + 0.2, t0_s + config.reference_s))
            counters = TickLoopCounters()

            def begin(cal, how: str) -> Pipeline:
                if config.vmc:
                    sinks.append(VmcSender(config.vmc, shape=BodyShape(cal.bone_lengths_m)))
                if recorder is not None:
                    recorder.write_metadata(calibration=cal)
                made = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(cal.created_unix_s))
                panels["calibration"] = {"state": how, "subject": cal.subject, "detail": f"made {made}"}
                result.update(calibrated=True, calibration=how)
                return start_pipeline(cal, model, settings, sinks)

            if config.reuse_calibration:
                try:
                    stored = load_calibration(config.subject)
                except CalibrationError:
                    stored = None
                if stored is not None and pods_booted_before(
                    manager.latest(), stored.created_unix_s, time.time()
                ):
                    pipeline = begin(stored, "reused")
                    print(
                        f"reusing the calibration of {stored.subject} (the pods ran since it was made)",
                        flush=True,
                    )
            if pipeline is None:
                detail = f"lay the pods flat {config.reference_s:g} s, then hold a T-pose"
                panels["calibration"] = {"state": "collecting", "subject": config.subject, "detail": detail}
                print(f"pods attached; {detail} (strap them on first)", flush=True)

            def tick_times():
                k = 0
                while not stop.is_set() and (config.seconds is None or k / TICK_HZ < config.seconds):
                    yield t0_s + k / TICK_HZ
                    k += 1

            last_pose = None
            t_status_s = 0.0
            frames_then, t_then = 0, time.monotonic()
            panels["service"]["state"] = "capturing"
            cpus.pin_tick_thread()

            def max_behind_s() -> float:  # every tick of the T-pose counts; once streaming, fresh ones
                return COLLECT_MAX_BEHIND_S if pipeline is None else LIVE_MAX_BEHIND_S

            loop = tick_loop(
                manager, mailbox, tick_times(), settings, max_behind_s=max_behind_s, counters=counters
            )
            for tick in loop:
                watchdog.beat()
                if pipeline is None:
                    session = collector.add(tick)
                    if session is not None:
                        path = save_calibration(session.calibration)
                        print(f"calibrated {session.calibration.subject}: saved {path}", flush=True)
                        pipeline = begin(session.calibration, "calibrated")
                    elif collector.refusals:
                        panels["calibration"]["detail"] = f"refused: {collector.refusals[-1]} (hold it again)"
                else:
                    pose = pipeline.step(tick.t_s, tick.pods, tick.keypoints, tick.keypoints_arrived_s)
                    last_pose = pose if pose is not None else last_pose
                now_s = time.monotonic()
                if now_s - t_status_s >= STATUS_INTERVAL_S:
                    fps = (camera.frames - frames_then) / max(now_s - t_then, 1e-6)
                    frames_then, t_then, t_status_s = camera.frames, now_s, now_s
                    seen = tick.keypoints is not None and tick.keypoints.seen
                    panels.update(
                        pods=_pods_panel(manager, now_s),
                        camera={"url": config.camera, "state": "streaming" if fps > 0 else "no frames",
                                "frames": camera.frames, "fps": fps, "errors": camera.errors, "seen": seen},
                        recording=_recording_panel(recorder, config.recordings),
                        pose=_pose_panel(last_pose, pipeline.shape) if pipeline is not None else None,
                    )  # fmt: skip
                    panels["service"] = dict(panels["service"], uptime_s=now_s - t_start_s)
                    state.set(dict(panels))
                    notifier.status(_status_line(panels))
            result |= {
                "ticks": counters.ticks,
                "ticks_skipped": counters.skipped,
                "camera_frames": camera.frames,
                "camera_errors": camera.errors,
                "calibration_refusals": collector.refusals,
                "pipeline": None if pipeline is None else pipeline.counters.__dict__,
                "pods": len(manager.serials()),
            }
    finally:
        notifier.stopping()
        watchdog.stop()
        if camera is not None:
            camera.stop()
        for sink in sinks:
            if sink is not recorder:
                sink.close()
        if recorder is not None:
            final = recorder.close()
            result["recording"] = {"state": final.state, "files": [str(f) for f in final.files],
                                   "messages": final.messages, "dropped": final.dropped_messages,
                                   "error": final.last_error}  # fmt: skip
        if status_server is not None:
            status_server.stop()
    result["watchdog"] = {"fed": watchdog.fed, "withheld": watchdog.withheld}
    return result


def _wait_for_camera(config, mailbox, recorder, stop, watchdog, notifier, state, panels):
    """The camera thread, once the camera is there: a camera not plugged in yet (CameraNotFound) is
    waited for, with the reason on the status page and in STATUS=; any other camera error is a bad
    config and raises. None when stopped first."""
    from edge.camera.source import CameraNotFound

    while not stop.is_set():
        try:
            return CameraThread(config, mailbox, recorder).start()
        except CameraNotFound as exc:
            panels["camera"] = dict(panels["camera"], state=f"waiting: {exc}")
            panels["service"] = dict(panels["service"], state="waiting for the camera")
            state.set(dict(panels))
            notifier.status(f"waiting for the camera ({config.camera}): {exc}")
            watchdog.beat()  # waiting is healthy
            stop.wait(1.0)
    return None


def _status_line(panels: dict[str, Any]) -> str:
    """systemd's one-line STATUS= (systemctl status shows it)."""
    pods = panels["pods"]
    rec = panels["recording"]
    return (f"{sum(p['connected'] for p in pods)}/{N_PODS} pods, camera {panels['camera']['state']}, "
            f"calibration {panels['calibration']['state']}, recording {rec['state']}")  # fmt: skip


__all__ = ["ServiceConfig", "ServiceState", "Watchdog", "pods_booted_before", "run_service"]
