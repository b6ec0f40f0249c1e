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
     "seconds": null,                      stop after this long (null: until SIGINT/SIGTERM)
     "tick_cpu": "auto"}                   the capture loop's own CPU, everything else on the others
                                           (edge.runner.TickCpu): "auto" = the last one, a number, null = off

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
    tick_cpu: int | str | None = "auto"  # the tick loop's own CPU (edge.runner.TickCpu); null: no pinning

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
        from edge.runner import TickCpu, TickCpuError

        try:
            TickCpu(config.tick_cpu)
        except TickCpuError as exc:
            raise RunConfigError(f"{path}: {exc}") from None
        return config


class CameraThread:
    """Camera -> detector -> stereo lift -> mailbox, on its own thread (the detector may run below 60 Hz)."""

    def __init__(self, config: RunConfig, mailbox, recorder=None) -> None:
        """`recorder`: an edge.recording sink that gets every frame's 2D and lifted keypoints."""
        from edge.camera.replay import load_keypoints
        from edge.camera.source import StereoCalibration, open_camera

        self.mailbox = mailbox
        self.recorder = recorder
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

        if self._records is not None:  # recorded keypoints, re-stamped onto this session's clock
            t0_rec = self._records[0].t_host_s
            t0_now = time.monotonic() if self._restamp else t0_rec
            for r in self._records:
                t_s = t0_now + (r.t_host_s - t0_rec)
                if self._stop.wait(max(0.0, t_s - time.monotonic())):
                    return
                detections = StereoKeypoints(t_s, r.xy_l_px, r.conf_l, r.xy_r_px, r.conf_r)
                self._hand_over(detections)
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
            self._hand_over(detections)

    def _hand_over(self, detections) -> None:
        from edge.runner import hand_over_frame

        hand_over_frame(detections, self.calibration, self.mailbox, self.recorder)
        self.frames += 1


def run(config: RunConfig, stop: threading.Event) -> dict:
    """The live system until `stop` is set or `config.seconds` pass; returns the counters: the appliance's
    loop (edge.service.app) without recording, status page, systemd or stored-calibration reuse."""
    from dataclasses import asdict

    from edge.service.app import ServiceConfig, run_service

    service = ServiceConfig(**asdict(config), recordings=None, status_address=None, reuse_calibration=False)
    return run_service(service, stop)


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
