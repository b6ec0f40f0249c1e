"""`sipose run --config FILE`: the live system on real devices, as the service runs it.

Config (JSON; every key optional, defaults below):

    {"subject": "default",                 calibration name (stored under the state dir when it succeeds)
     "pods": {"urls": [], "scan_usb": true},   explicit pod URLs (sim://, serial://, i2c://) and/or USB HID
     "camera": "oakd://",                  camera URL (edge.camera), or keypoints://FILE.npz (recorded 2D
                                           keypoints, replayed in real time, no detector; re-stamped to
                                           start now, or ?clock=recorded: kept on their recorded host times)
     "detector": "blazepose",              2D keypoint detector (edge.perception.detector)
     "reference_s": 2.0,                   once the six pods attach they lie flat this long (heading ref.)
     "udp": "127.0.0.1:9763",              pose stream (edge/output/FORMAT.md); null = off
     "vmc": null,                          VMC/OSC address, e.g. "127.0.0.1:39539"; null = off
     "model": "sipose_fusion",             fusion model name (edge.paths.model_dir())
     "seconds": null}                      stop after this long (null: until SIGINT/SIGTERM)

Flow: wait for the six located pods; the pods lie flat for `reference_s`; strap them on and hold a T-pose
in view of the camera; the T-pose detector calibrates (edge.runner); then every tick runs the pipeline
and streams the pose. Stops cleanly on SIGINT/SIGTERM and prints the counters.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

from edge.errors import SiposeError

TICK_HZ = 60.0
N_PODS = 6


class RunConfigError(SiposeError):
    """The run config is unreadable or names an unknown key or a bad value."""


@dataclass(frozen=True)
class RunConfig:
    subject: str = "default"
    pods: dict = field(default_factory=lambda: {"urls": [], "scan_usb": True})
    camera: str = "oakd://"
    detector: str = "blazepose"
    reference_s: float = 2.0
    udp: str | None = "127.0.0.1:9763"
    vmc: str | None = None
    model: str = "sipose_fusion"
    seconds: float | None = None

    @classmethod
    def load(cls, path: Path) -> RunConfig:
        try:
            values = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise RunConfigError(f"cannot read the run config {path}: {exc}") from None
        if not isinstance(values, dict):
            raise RunConfigError(f"{path}: the config must be a JSON object")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise RunConfigError(f"{path}: unknown keys {unknown}; known: {sorted(known)}")
        config = cls(**values)
        if not (isinstance(config.reference_s, (int, float)) and config.reference_s > 0.5):
            raise RunConfigError(f"{path}: reference_s must be > 0.5 s, got {config.reference_s!r}")
        if set(config.pods) - {"urls", "scan_usb"}:
            raise RunConfigError(f"{path}: pods takes 'urls' and 'scan_usb', got {sorted(config.pods)}")
        return config


class CameraThread:
    """Camera -> detector -> stereo lift -> mailbox, on its own thread (the detector may run below 60 Hz)."""

    def __init__(self, config: RunConfig, mailbox) -> None:
        from edge.camera.replay import load_keypoints
        from edge.camera.source import StereoCalibration, open_camera

        self.mailbox = mailbox
        self._stop = threading.Event()
        self.errors = 0
        self.frames = 0
        if config.camera.startswith("keypoints://"):
            path, _, query = config.camera[len("keypoints://") :].partition("?")
            if query not in ("", "clock=recorded"):
                raise RunConfigError(f"{config.camera}: the only option is ?clock=recorded")
            self._restamp = query == ""
            records, calibration = load_keypoints(path)
            if calibration is None:
                raise RunConfigError(f"{config.camera}: the keypoint file holds no camera calibration")
            self._records, self._source, self._detector = records, None, None
        else:
            from edge.perception.detector import make_detector

            self._records = None
            self._source = open_camera(config.camera)
            calibration = self._source.calibration
            self._detector = make_detector(config.detector)
        self.calibration: StereoCalibration = calibration
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)

    def start(self) -> CameraThread:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)
        if self._source is not None:
            self._source.close()

    def _run(self) -> None:
        from edge.camera.source import StereoKeypoints
        from edge.perception.detector import detect_stereo
        from edge.perception.stage import lift_detections

        if self._records is not None:  # recorded keypoints, re-stamped onto this session's clock
            t0_rec = self._records[0].t_host_s
            t0_now = time.monotonic() if self._restamp else t0_rec
            for r in self._records:
                t_s = t0_now + (r.t_host_s - t0_rec)
                if self._stop.wait(max(0.0, t_s - time.monotonic())):
                    return
                detections = StereoKeypoints(t_s, r.xy_l_px, r.conf_l, r.xy_r_px, r.conf_r)
                self.mailbox.put(lift_detections(detections, self.calibration))
                self.frames += 1
            return
        while not self._stop.is_set():
            frame = self._source.read(timeout_s=0.5)  # type: ignore[union-attr]
            if frame is None:
                if self._source.ended:  # type: ignore[union-attr]
                    return
                continue
            try:
                left, right = detect_stereo(self._detector, frame.left, frame.right)  # type: ignore[arg-type]
            except SiposeError:
                self.errors += 1
                continue
            detections = StereoKeypoints(frame.t_host_s, left.xy_px, left.conf, right.xy_px, right.conf)
            self.mailbox.put(lift_detections(detections, self.calibration))
            self.frames += 1


def run(config: RunConfig, stop: threading.Event) -> dict:
    """The live system until `stop` is set or `config.seconds` pass; returns the counters."""
    from edge.body.shape import BodyShape
    from edge.calibration.store import save_calibration
    from edge.fusion.inference import FusionModel
    from edge.output.udp import UdpPoseSender
    from edge.output.vmc import VmcSender
    from edge.pipeline import KeypointMailbox, Pipeline, PipelineSettings, start_pipeline
    from edge.pods.locations import PodLocations
    from edge.pods.manager import ManagerSettings, PodManager
    from edge.runner import CalibrationCollector, TickLoopCounters, tick_loop

    model = FusionModel.load(config.model, precision="int8")
    settings = PipelineSettings(tick_hz=TICK_HZ)
    mailbox = KeypointMailbox()
    manager_settings = ManagerSettings(
        urls=tuple(config.pods.get("urls", [])), scan_usb=bool(config.pods.get("scan_usb", True))
    )
    result: dict = {"calibrated": False}
    with PodManager(manager_settings, PodLocations()) as manager:
        print(f"waiting for {N_PODS} pods ...", flush=True)
        while not manager.wait_for_pods(N_PODS, timeout_s=1.0):
            if stop.is_set():
                return result | {"pods": len(manager.serials())}
        print(f"pods attached; lay them flat, arrows towards the camera's side you will face, for "
              f"{config.reference_s:g} s; then strap them on and hold a T-pose", flush=True)  # fmt: skip
        camera = CameraThread(config, mailbox).start()
        t0_s = time.monotonic()
        collector = CalibrationCollector(config.subject, (t0_s + 0.2, t0_s + config.reference_s))
        counters = TickLoopCounters()
        sinks: list = []
        if config.udp:
            sinks.append(UdpPoseSender(config.udp))
        pipeline: Pipeline | None = None

        def tick_times():
            k = 0
            while not stop.is_set() and (config.seconds is None or k / TICK_HZ < config.seconds):
                yield t0_s + k / TICK_HZ
                k += 1

        try:
            for tick in tick_loop(manager, mailbox, tick_times(), settings, counters=counters):
                if pipeline is None:
                    session = collector.add(tick)
                    if session is None:
                        continue
                    cal = session.calibration
                    path = save_calibration(cal)
                    print(f"calibrated {cal.subject}: saved {path}", flush=True)
                    if config.vmc:
                        sinks.append(VmcSender(config.vmc, shape=BodyShape(cal.bone_lengths_m)))
                    pipeline = start_pipeline(cal, model, settings, sinks)
                    result["calibrated"] = True
                    continue
                pipeline.step(tick.t_s, tick.pods, tick.keypoints, tick.keypoints_arrived_s)
        finally:
            camera.stop()
            for sink in sinks:
                sink.close()
        result |= {
            "ticks": counters.ticks,
            "ticks_skipped": counters.skipped,
            "camera_frames": camera.frames,
            "camera_errors": camera.errors,
            "calibration_refusals": collector.refusals,
            "pipeline": None if pipeline is None else pipeline.counters.__dict__,
        }
    return result


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = groups.add_parser("run", help="run the live system on real devices (as the service does)")
    p.add_argument("--config", type=Path, required=True, help="run config (JSON; see `sipose run --help`)")
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    config = RunConfig.load(args.config)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    result = run(config, stop)
    print(json.dumps(result, indent=2))
    return 0
