"""`sipose demo`: the whole kit on simulated hardware, with nothing to plug in and nothing to download.

A short real motion bundled with the package (edge.demo_clip) becomes a capture session
(edge.synth.scene): six pod simulators (`pod-sim`, the firmware's own pod-core, each with its own clock
error and link jitter, all booted at one instant) replay the raw gyro/accel of their body sites, and a
simulated stereo camera (an OAK-D preset) delivers 2D keypoint detections at 60 Hz with a 2 s dropout
in the middle of the clip. The runtime side is the real one: the pod manager (transport, decoder, clock
fit, resampling), the stereo lift (edge.perception.stage), the calibration session (heading reference,
held T-pose found by the T-pose detector, camera alignment and body shape), the live pipeline
(edge.pipeline: the shipped int8 fusion model and the root tracker), the UDP pose stream, and a BVH of the
output. One pod's USB link drops once mid-clip and re-attaches.

It prints frames, camera dropouts carried, end-to-end latency (last input in -> pose out) p50/p99, pod
health, and the accuracy against the clip's ground truth; writes `poses.bvh`, `preview.png` (top view of
the estimated and true root paths, skeleton snapshots) and `summary.json` to `--out`.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from edge.body.fk import forward_kinematics
from edge.camera.source import StereoCalibration, StereoKeypoints
from edge.demo_clip import DemoClip, load_demo_clip
from edge.errors import SiposeError
from edge.eval import metrics
from edge.host import format_host, format_pod_clock_latency, read_cpu_times, steal_pct
from edge.mocap.bvh_write import BvhWriter
from edge.output.pose import PoseFrame
from edge.output.udp import DEFAULT_ADDRESS, UdpPoseSender
from edge.pipeline import KeypointMailbox, Pipeline, PipelineSettings, start_pipeline
from edge.pods.locations import PodLocations
from edge.pods.manager import ManagerSettings, PodManager
from edge.pods.simulator import SimPod, default_location, default_serial
from edge.recording.process import RecorderProcess
from edge.runner import (
    COLLECT_MAX_BEHIND_S,
    DEFAULT_LAG_S,
    LIVE_MAX_BEHIND_S,
    CalibrationCollector,
    Tick,
    TickCpu,
    TickLoopCounters,
    hand_over_frame,
    tick_loop,
)
from edge.synth.imu import write_raw_csv
from edge.synth.scene import Scene, build_scene

TICK_HZ = 60.0
# A tick is processed this long after its time, so the pod sample after it has arrived (5 ms at 200 Hz
# plus link jitter); this is the pods' share of the pipeline's latency.
RESAMPLE_LAG_S = DEFAULT_LAG_S
CAMERA_LATENCY_S = 0.004  # the camera's detections of a frame arrive this long after its capture
# Per-pod clock errors (ppm) and link jitter: what cheap crystals and USB scheduling do to real pods.
CLOCK_PPM = (-80.0, -35.0, 0.0, 25.0, 60.0, 100.0)
JITTER_US = 500.0
BOOT_DELAY_S = 1.0  # the simulators are started, then all boot at one instant this much later
SEED = 2026
PIPELINE_SETTINGS = PipelineSettings(tick_hz=TICK_HZ)


class DemoError(SiposeError):
    """The demo could not run (simulator missing, model missing, calibration refused)."""


def _truncate(clip: DemoClip, seconds: float) -> DemoClip:
    n = min(clip.n_frames, int(round(seconds * clip.fps)))
    return DemoClip(clip.name, clip.subject, clip.fps, clip.rot_local[:n], clip.root_pos_m[:n], clip.shape,
                    clip.source)  # fmt: skip


class SimCamera:
    """The simulated stereo camera and on-camera detector: frame k's detections are handed over at
    boot + t_k + CAMERA_LATENCY_S, lifted by the runtime's perception stage, into the mailbox."""

    def __init__(
        self, scene: Scene, boot_s: float, mailbox: KeypointMailbox, recorder: RecorderProcess | None
    ) -> None:
        self.scene, self.boot_s, self.mailbox, self.recorder = scene, boot_s, mailbox, recorder
        self.calibration = StereoCalibration.from_rig(scene.rig)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-camera", daemon=True)

    def start(self) -> SimCamera:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        obs = self.scene.obs
        for k, t_s in enumerate(self.scene.t_s):
            t_capture_s = self.boot_s + float(t_s)
            delay_s = t_capture_s + CAMERA_LATENCY_S - time.monotonic()
            if delay_s > 0 and self._stop.wait(delay_s):
                return
            detections = StereoKeypoints(
                t_capture_s, obs.p2d_l_px[k], obs.conf_l[k], obs.p2d_r_px[k], obs.conf_r[k]
            )
            hand_over_frame(detections, self.calibration, self.mailbox, self.recorder)


def run_demo(
    out_dir: Path,
    seconds: float,
    udp_address: str = DEFAULT_ADDRESS,
    model_dir: Path | None = None,
    record: bool = False,
    tick_cpu: int | str | None = "auto",
) -> dict:
    from edge.eval.fusion_methods import FUSION_MODEL_NAME
    from edge.fusion.inference import FusionModel, FusionModelError

    try:
        model = FusionModel.load(FUSION_MODEL_NAME, precision="int8", model_dir=model_dir)
    except FusionModelError as exc:
        raise DemoError(f"the shipped fusion model is not usable: {exc}") from None
    clip = _truncate(load_demo_clip(), seconds)
    rng = np.random.default_rng(SEED)
    scene = build_scene(clip, rng)
    pods_dir = out_dir / "pods"
    pods_dir.mkdir(parents=True, exist_ok=True)
    boot_ns = time.monotonic_ns() + int(BOOT_DELAY_S * 1e9)
    boot_s = boot_ns * 1e-9
    clip_start_s, clip_end_s = scene.window("clip")
    link_drop_s = clip_start_s + 0.3 * (clip_end_s - clip_start_s)

    # The simulators, the pod readers, the camera and the recorder run on the other CPUs (edge.runner).
    with TickCpu(tick_cpu) as cpus:
        sims: list[SimPod] = []
        mailbox = KeypointMailbox()
        # Every raw input and every pose, written by a recording process of its own (edge.recording.process).
        recorder = RecorderProcess(out_dir / "recordings") if record else None
        camera = SimCamera(scene, boot_s, mailbox, recorder)
        try:
            for i, ppm in enumerate(CLOCK_PPM):
                t_raw, gyr, acc = scene.streams.raws[i]
                csv = write_raw_csv(pods_dir / f"raw-{i}.csv", t_raw, gyr, acc)
                # One pod's link drops once mid-clip (the host connects before the boot, so + BOOT_DELAY_S).
                drop_after_s = link_drop_s + BOOT_DELAY_S if i == 3 else None
                sim = SimPod(
                    default_serial(i), default_location(i), motion=csv, clock_ppm=ppm, jitter_us=JITTER_US,
                    boot_at_ns=boot_ns, disconnect_after_s=drop_after_s,
                )  # fmt: skip
                sims.append(sim.start())
            settings = ManagerSettings(urls=tuple(sim.url for sim in sims), scan_usb=False)
            with PodManager(settings, PodLocations()) as manager:
                if recorder is not None:
                    manager.on_sample = recorder.write_pod_sample
                if not manager.wait_for_pods(len(sims), timeout_s=5.0 + BOOT_DELAY_S):
                    raise DemoError("the simulated pods did not attach within 6 s")
                camera.start()
                result = _capture(
                    manager, mailbox, scene, boot_s, model, out_dir, udp_address, recorder, cpus
                )
                stats = manager.stats()
        finally:
            camera.stop()
            for sim in sims:
                sim.stop()
            recording = recorder.close() if recorder is not None else None
    result["pods"] = [
        {"serial": s.serial, "location": s.location.name.lower(), "samples": s.samples,
         "missing_samples": s.missing_samples, "bad_reports": s.bad_reports, "reconnects": s.reconnects,
         "clock_ppm_fit": -s.clock_drift_ppm}
        for s in stats.values()
    ]  # fmt: skip
    if recording is not None:
        result["recording"] = {"files": [str(f) for f in recording.files], "messages": recording.messages,
                               "dropped": recording.dropped_messages, "state": recording.state}  # fmt: skip
    result["keypoint_frames"] = {"received": mailbox.received, "dropped_unused": mailbox.dropped_unused}
    (out_dir / "summary.json").write_text(json.dumps(result, indent=2))
    return result


def _capture(
    manager,
    mailbox,
    scene: Scene,
    boot_s: float,
    model,
    out_dir: Path,
    udp_address: str,
    recorder,
    cpus: TickCpu,
) -> dict:
    """Tick at the camera frames: calibrate on the T-pose (edge.runner), then run the pipeline."""
    ref0_s, ref1_s = scene.window("reference")
    collector = CalibrationCollector("demo", (boot_s + ref0_s + 0.2, boot_s + ref1_s))
    skips = TickLoopCounters()
    pipeline: Pipeline | None = None
    calibration_info: dict = {}
    est_rot, est_root, est_frame, latency_ms = [], [], [], []
    step_cpu_ms = []  # the tick thread's CPU time per pipeline step: what the host's load does to a tick
    pod_clock_ms = []  # each pose's latency from its inputs' times on the pods' clocks (_from_pod_clocks)
    udp = UdpPoseSender(udp_address)
    cpus.pin_tick_thread()
    cpu_times_before = read_cpu_times()
    try:
        loop = tick_loop(
            manager, mailbox, boot_s + scene.t_s, PIPELINE_SETTINGS, RESAMPLE_LAG_S, counters=skips,
            max_behind_s=lambda: COLLECT_MAX_BEHIND_S if pipeline is None else LIVE_MAX_BEHIND_S,
        )  # fmt: skip
        for tick in loop:
            if pipeline is None:
                session = collector.add(tick)
                if session is None:
                    continue
                pipeline, calibration_info = _start_pipeline(session, scene, model, boot_s)
                pipeline.sinks.append(udp)
                if recorder is not None:
                    pipeline.sinks.append(recorder)
                    recorder.write_metadata(
                        calibration=session.calibration,
                        camera_calibration=StereoCalibration.from_rig(scene.rig),
                        model_name=model.onnx_path.name,
                        model_version={k: model.meta.get(k) for k in ("code_version", "training_data")},
                    )  # fmt: skip
                continue
            cpu0_s = time.thread_time()
            pose = pipeline.step(tick.t_s, tick.pods, tick.keypoints, tick.keypoints_arrived_s)
            if pose is None:
                continue
            step_cpu_ms.append(1e3 * (time.thread_time() - cpu0_s))
            est_frame.append(tick.index)
            est_rot.append(pose.rot_local)
            est_root.append(pose.root_pos_m)
            latency_ms.append(pose.latency_ms)
            pod_clock_ms.append(_from_pod_clocks(tick, pose))
    finally:
        udp.close()
    steal = steal_pct(cpu_times_before, read_cpu_times())
    if pipeline is None:
        why = "; ".join(collector.refusals) or (
            collector.status.message() if collector.status else "no ticks"
        )
        raise DemoError(f"the demo never calibrated: {why}")
    # The BVH after the capture, not per pose: its Euler conversion would cost the live loop (sipose
    # export writes one from any recording).
    with BvhWriter(out_dir / "poses.bvh", pipeline.shape, TICK_HZ) as bvh:
        for rot_local, root_pos_m in zip(est_rot, est_root, strict=True):
            bvh.write(rot_local, root_pos_m)
    estimate = (np.array(est_frame), np.array(est_rot), np.array(est_root), np.array(latency_ms))
    result = _score(scene, pipeline, calibration_info, *estimate, udp, out_dir)
    result["latency_ms"]["from_pod_clocks"] = {
        q: float(np.nanpercentile(pod_clock_ms, int(q[1:]))) for q in ("p50", "p99")
    }
    result["ticks_skipped"] = skips.skipped  # behind real time (the calibration's fit, a busy CPU)
    result["tick_cpu"] = cpus.cpu
    result["host"] = {
        # None without /proc/stat; the tick CPU's is None when the tick loop is not pinned
        "steal_pct": steal.get("all"),
        "steal_pct_tick_cpu": None if cpus.cpu is None else steal.get(f"cpu{cpus.cpu}"),
        "step_cpu_ms": {q: float(np.percentile(step_cpu_ms, int(q[1:]))) for q in ("p50", "p99")},
    }
    return result


def _from_pod_clocks(tick: Tick, pose: PoseFrame) -> float:
    """A pose's latency, ms, from its last input's time with the pods' samples taken at their times on the
    pods' fitted clocks (TickSample.t_sample_s: sent, plus the quickest transport the fit has seen) instead
    of their arrival stamps. A stamp can come late: a reader stamps a sample once it holds the interpreter
    lock, so while another thread runs Python the pose's own latency_ms looks shorter than it was; this
    one also counts the link's jitter. The keypoints keep their arrival stamp (the camera has no such
    clock here). NaN for a tick without either."""
    times_s = [p.t_sample_s for p in tick.pods.values() if p.t_sample_s is not None]
    if tick.keypoints is not None and tick.keypoints.seen and tick.keypoints_arrived_s is not None:
        times_s.append(tick.keypoints_arrived_s)
    return 1e3 * (pose.t_host_s - max(times_s)) if times_s else float("nan")


def _start_pipeline(session, scene: Scene, model, boot_s: float) -> tuple[Pipeline, dict]:
    cal = session.calibration
    info = {
        "tpose_detected_at_s": session.detected_at_s - boot_s,
        "bone_length_error_mm_mean": float(
            1e3 * np.mean(np.abs(cal.bone_lengths_m - scene.shape.bone_lengths_m))
        ),
        "residuals": cal.residuals,
    }
    return start_pipeline(cal, model, PIPELINE_SETTINGS), info


def _score(scene, pipeline, calibration_info, frames, rot, root, latency_ms, udp, out_dir) -> dict:
    """Accuracy against the scene's truth over the clip (the calibrated world is the scene's, up to the
    calibration's own error: the origin is the floor below the T-pose pelvis, +Z its facing)."""
    in_clip = scene.phase[frames] == "clip"
    f = frames[in_clip]
    rot_true, root_true = scene.rot_local[f], scene.root_pos_m[f]
    # The calibrated world's origin is the floor below the T-pose pelvis; the scene's is the same point.
    jpe = metrics.jpe_mm(rot[in_clip], rot_true, scene.shape)
    te_err_cm = 100.0 * np.linalg.norm(root[in_clip] - root_true, axis=-1)
    dropout = scene.camera_dropout[f]
    result = {
        "clip": {"frames": int(in_clip.sum()), "fps": TICK_HZ},
        "calibration": calibration_info,
        "frames": int(len(frames)),
        "camera_dropout_frames_carried": int(np.sum(dropout)),
        "camera_missing_ticks": pipeline.counters.camera_missing_ticks,
        "latency_ms": {
            "p50": float(np.percentile(latency_ms, 50)),
            "p99": float(np.percentile(latency_ms, 99)),
        },
        "accuracy": {
            "jpe_mm": jpe,
            "angle_deg": metrics.angle_deg(rot[in_clip], rot_true),
            "sip_deg": metrics.sip_deg(rot[in_clip], rot_true),
            "te_cm": float(np.mean(te_err_cm)),
            "te_cm_camera": float(np.mean(te_err_cm[~dropout])) if np.any(~dropout) else None,
            "te_cm_dropout": float(np.mean(te_err_cm[dropout])) if np.any(dropout) else None,
        },
        "pipeline": pipeline.counters.__dict__,
        "udp": {"sent": udp.stats.sent, "dropped": udp.stats.dropped},
        "bvh": str(out_dir / "poses.bvh"),
        "preview": str(
            write_preview(out_dir / "preview.png", scene, f, rot[in_clip], root[in_clip], pipeline.shape)
        ),
    }
    return result


def write_preview(
    path: Path, scene: Scene, frames: np.ndarray, rot: np.ndarray, root: np.ndarray, shape
) -> Path:
    """Top view of the true (green) and estimated (orange) root paths; five skeleton snapshots (front)."""
    import cv2

    h, w = 480, 1200
    img = np.full((h, w, 3), 255, np.uint8)
    true_root = scene.root_pos_m[frames][:, [0, 2]]
    est_root = root[:, [0, 2]]
    both = np.concatenate([true_root, est_root])
    lo, span = both.min(0) - 0.25, max(float(np.ptp(both, 0).max()) + 0.5, 1.0)
    to_px = lambda p: (40 + (p - lo) / span * 400).astype(np.int32)  # noqa: E731
    cv2.rectangle(img, (40, 40), (440, 440), (200, 200, 200), 1)
    for pts, color in ((true_root, (60, 160, 60)), (est_root, (0, 130, 255))):
        cv2.polylines(img, [to_px(pts).reshape(-1, 1, 2)], False, color, 2, cv2.LINE_AA)
    dropped = scene.camera_dropout[frames]
    for p in to_px(est_root[dropped]):
        cv2.circle(img, tuple(int(v) for v in p), 2, (0, 0, 220), -1)
    cv2.putText(img, "top view: truth (green), sipose (orange), camera dropout (red)", (40, 25),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    from edge.body.skeleton import PARENTS

    picks = np.linspace(0, len(frames) - 1, 5).astype(int)
    for n, i in enumerate(picks):
        cx = 520 + n * 140
        true_pos = forward_kinematics(scene.rot_local[frames[i]][None], scene.shape)[0][0]
        est_pos = forward_kinematics(rot[i][None], shape)[0][0]
        for pos, color in ((true_pos, (60, 160, 60)), (est_pos, (0, 130, 255))):
            px = np.stack([cx + 110 * pos[:, 0], 300 - 110 * pos[:, 1]], -1).astype(int)
            for j in range(1, len(PARENTS)):
                cv2.line(img, tuple(px[j]), tuple(px[PARENTS[j]]), color, 2, cv2.LINE_AA)
        cv2.putText(img, f"t={frames[i] / scene.fps:.1f}s", (cx - 30, 420), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    cv2.imwrite(str(path), img)
    return path


def format_summary(result: dict) -> str:
    acc, lat, cal = result["accuracy"], result["latency_ms"], result["calibration"]
    te_cam = acc["te_cm_camera"]
    te_drop = acc["te_cm_dropout"]
    lines = [
        f"sipose demo: six simulated pods + a simulated OAK-D, {result['clip']['frames'] / TICK_HZ:.1f} s "
        "of real mocap",
        f"calibration: T-pose found at {cal['tpose_detected_at_s']:.1f} s, bone lengths within "
        f"{cal['bone_length_error_mm_mean']:.1f} mm (mean)",
        f"frames: {result['frames']} poses, {result['camera_dropout_frames_carried']} carried through the "
        "camera dropout",
        f"latency (last input in -> pose out): p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms"
        + (f" (tick loop on CPU {result['tick_cpu']} alone)" if result.get("tick_cpu") is not None else ""),
        format_pod_clock_latency(lat["from_pod_clocks"]),
        format_host(result.get("host")),
        f"accuracy: JPE {acc['jpe_mm']:.1f} mm, SIP {acc['sip_deg']:.1f} deg, "
        f"angle {acc['angle_deg']:.1f} deg, "
        f"TE {acc['te_cm']:.1f} cm (camera {te_cam:.1f} cm, dropout {te_drop:.1f} cm)",
        "pods: "
        + ", ".join(
            f"{p['location']} {p['samples']} samples, {p['missing_samples']} missing, "
            f"{p['reconnects']} re-attach"
            for p in result["pods"]
        ),  # fmt: skip
        f"wrote {result['bvh']}, {result['preview']} and summary.json; "
        f"UDP poses sent: {result['udp']['sent']}",
    ]
    return "\n".join(lines)
