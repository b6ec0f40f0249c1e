"""`sipose bench`: how fast the fusion step and the whole per-frame pipeline run on this machine, in one run.

Report (JSON):

    {"step_us": {"int8": {"p50", "p99"}, "fp32": {"p50", "p99"}, "torch": {"p50", "p99"} or null},
     "pipeline_fps": N, "peak_rss_mb": N, "peak_rss_mb_with_torch": N or null, "inputs": {...}}

- step_us: one `FusionModel.step` (onnxruntime, 1 intra-op thread) per sample, over `n_steps` (>= 2000 by
  default) steps after `n_warmup`, fed the encoded frames of the replayed sequence in order (the state
  carries as it does live); torch: `SiposeNet.step` in eager mode, 1 thread, under inference_mode, from the
  artifact's NAME.pt, when torch (the `train` extra) is importable, else null.
- pipeline_fps: frames per second of the live per-frame path (edge.fusion.step.FusionPipeline:
  encode, int8 step, decode, FK of the feet, tracker) over a replayed synthesised sequence: IMU and stereo
  keypoints from edge.eval.synthesis on a BVH (`bvh`) or, by default, a synthetic walk.
- latency_ms: {"p50", "p99"} end to end through the live pipeline, from the last input of a frame in (the
  last pod sample after the tick, or its keypoints) to its pose handed to the sinks: a `sipose demo` session
  (six pod-sim processes, the simulated camera, the pod manager, calibration, the int8 model, the tracker,
  the UDP stream, the recorder in its own process) of `latency_seconds`.
  With it, "host": the tick thread's CPU time per step ("step_cpu_ms": {"p50", "p99"}) and the share of
  the CPUs' time the hypervisor stole during the session ("steal_pct", "steal_pct_tick_cpu"; edge.host):
  on a shared VM these say how loaded the host was, which moves the latency more than any code change.
- replay: {"speed_x", "recorded_s", "wall_s", "poses"}: `sipose replay` of that session's recording (times
  real time: the recording's span over the replay's wall time, reading and writing included).
- peak_rss_mb: the process's peak resident memory (resource.getrusage) BEFORE torch is imported, i.e. what
  the runtime needs (onnxruntime, numpy, both sessions, the pipeline); peak_rss_mb_with_torch after the
  torch timing (torch alone is several hundred MB).
"""

from __future__ import annotations

import platform
import resource
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from edge.errors import SiposeError


class BenchError(SiposeError):
    """The benchmark's model is missing or its settings are out of range."""


@dataclass(frozen=True)
class BenchSettings:
    """What `run_bench` measures; counts are steps or frames, durations in seconds."""

    model_name: str = "sipose_fusion"
    model_dir: str | None = None  # None: edge.paths.model_dir()
    n_steps: int = 2000  # timed steps per runtime
    n_warmup: int = 200  # untimed steps first
    pipeline_seconds: float = 20.0  # length of the replayed sequence
    bvh: str | None = None  # replay this BVH's motion instead of the synthetic walk
    condition: str = "stereo"
    seed: int = 0
    torch: bool = True  # time torch eager when importable
    # seconds of the demo session whose latency is measured (0: skip); 12, the whole clip: some 830 poses, so
    # that p99 is the 9th slowest, not the 4th
    latency_seconds: float = 12.0

    def __post_init__(self) -> None:
        if self.n_steps < 1 or self.n_warmup < 0:
            raise BenchError(f"n_steps = {self.n_steps}, n_warmup = {self.n_warmup}; expected >= 1 and >= 0")
        if not self.pipeline_seconds > 0:
            raise BenchError(f"pipeline_seconds = {self.pipeline_seconds}, expected > 0")


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MB (ru_maxrss is KiB on Linux, bytes on macOS)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 1e6 if sys.platform == "darwin" else rss * 1024 / 1e6


def synthetic_walk(seconds: float, fps: float = 60.0):
    """A Motion on the mean body: a walk at 1.2 m/s, legs and arms swinging, the heading slowly turning."""
    from edge.body.rotations import axis_angle_to_matrix
    from edge.body.shape import MEAN_BODY
    from edge.body.skeleton import JOINT_INDEX, N_JOINTS
    from edge.mocap.retarget import Motion

    n = max(int(round(seconds * fps)), 8)
    t = np.arange(n) / fps
    phase = 2 * np.pi * 0.9 * t  # (T,) gait phase, 0.9 strides per second
    aa = np.zeros((n, N_JOINTS, 3))  # axis-angle per joint
    aa[:, 0, 1] = 0.3 * np.sin(2 * np.pi * 0.05 * t)  # slow turn
    for side, sign in (("L", 1.0), ("R", -1.0)):
        aa[:, JOINT_INDEX[f"{side}_Hip"], 0] = -0.45 * sign * np.sin(phase)
        aa[:, JOINT_INDEX[f"{side}_Knee"], 0] = 0.5 * (1 + np.sin(phase + sign * np.pi / 2)) * 0.8
        aa[:, JOINT_INDEX[f"{side}_Shoulder"], 2] = -sign * 1.2  # arms down from the T-pose
        aa[:, JOINT_INDEX[f"{side}_Shoulder"], 0] = 0.3 * sign * np.sin(phase)
    heading = aa[:, 0, 1]
    vel = 1.2 * np.stack([np.sin(heading), np.zeros(n), np.cos(heading)], axis=1)
    root = np.cumsum(vel, axis=0) / fps + np.array([0.0, 0.95, 0.0])
    root[:, 1] += 0.02 * np.sin(2 * phase)
    return Motion(
        name="synthetic_walk",
        subject="synthetic",
        source="generic",
        fps=fps,
        rot_local=axis_angle_to_matrix(aa),
        root_pos_m=root,
        shape=MEAN_BODY,
        shape_is_subjects_own=True,
        unmapped_joints=[],
        fps_source=fps,
    )


def _percentiles_us(times_s: list[float]) -> dict[str, float]:
    arr = np.asarray(times_s) * 1e6
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99))}


def time_steps(step, x: np.ndarray, n_steps: int, n_warmup: int) -> dict[str, float]:
    """p50 / p99 in microseconds of `step(x[i % T])` over n_steps calls after n_warmup."""
    clock = time.perf_counter
    for i in range(n_warmup):
        step(x[i % len(x)])
    times = []
    for i in range(n_steps):
        frame = x[(n_warmup + i) % len(x)]
        t0 = clock()
        step(frame)
        times.append(clock() - t0)
    return _percentiles_us(times)


def _torch_step_us(pt_path: Path, x: np.ndarray, settings: BenchSettings) -> dict[str, float] | None:
    try:
        import torch
    except ImportError:
        return None
    from models.model import SiposeNet

    torch.set_num_threads(1)
    model = SiposeNet.from_checkpoint(pt_path).eval()
    state = [model.initial_state(1)]
    frames = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))

    def step(frame: torch.Tensor) -> None:
        _, state[0] = model.step(frame[None], state[0])

    with torch.inference_mode():
        return time_steps(step, frames, settings.n_steps, settings.n_warmup)


def run_bench(settings: BenchSettings = BenchSettings()) -> dict:
    """Measure everything in the module docstring; returns the report dict."""
    from edge.eval.fusion_methods import frame_at, frame_inputs
    from edge.eval.harness import _inputs_for
    from edge.eval.synthesis import SynthSettings, synthesize_session, truncate_motion
    from edge.fusion.encoding import encode
    from edge.fusion.inference import FusionModel, model_files
    from edge.fusion.step import FusionPipeline

    files = model_files(settings.model_name, settings.model_dir)
    if not files.int8_onnx.is_file():
        raise BenchError(f"no model to bench: {files.int8_onnx} does not exist")
    if settings.bvh is not None:
        from edge.mocap.retarget import load_motion

        motion = load_motion(settings.bvh)
        motion = truncate_motion(motion, int(round(settings.pipeline_seconds * motion.fps)))
    else:
        motion = synthetic_walk(settings.pipeline_seconds)
    session = synthesize_session(motion, (settings.condition,), settings.seed, motion.name, SynthSettings())
    inputs = _inputs_for(session, settings.condition)

    int8 = FusionModel.load(settings.model_name, precision="int8", model_dir=settings.model_dir)
    fp32 = FusionModel.load(settings.model_name, precision="fp32", model_dir=settings.model_dir)
    use_shape = int8.use_shape
    frames = frame_inputs(inputs, use_shape=use_shape, camera=True)
    x = encode(frames, use_shape=use_shape)  # (T, N_INPUT)

    step_us: dict[str, dict[str, float] | None] = {}
    for name, model in (("int8", int8), ("fp32", fp32)):
        model.reset()
        step_us[name] = time_steps(model.step, x, settings.n_steps, settings.n_warmup)

    pipeline = FusionPipeline(int8, inputs.shape, use_shape)
    rot_cw, t_cw = inputs.rot_camera_from_world, inputs.t_camera_from_world_m
    pipeline.reset(rot_cw @ inputs.root_pos0_m + t_cw, rot_cw @ inputs.root_vel0_mps)
    dt_s = 1.0 / inputs.fps
    t0 = time.perf_counter()
    for t in range(inputs.n_frames):
        pipeline.step(frame_at(frames, t), dt_s)
    pipeline_fps = inputs.n_frames / (time.perf_counter() - t0)
    rss_runtime_mb = peak_rss_mb()

    # Before torch is imported: the runtime never has it, and its threads would compete.
    latency = replay = None
    if settings.latency_seconds > 0:
        import tempfile

        from edge.demo import run_demo
        from edge.recording.replay import replay_recording

        with tempfile.TemporaryDirectory(prefix="sipose-bench-") as tmp:
            # recording on, as the appliance runs (its own process); then that recording replayed
            demo = run_demo(Path(tmp), max(4.0, settings.latency_seconds), model_dir=settings.model_dir,
                            record=True)  # fmt: skip
            source = Path(demo["recording"]["files"][0])
            done = replay_recording(source, Path(tmp) / "replay.mcap", model=settings.model_name,
                                    model_dir=settings.model_dir)  # fmt: skip
        latency = demo["latency_ms"] | {"frames": demo["frames"], "ticks_skipped": demo["ticks_skipped"],
                                        "host": demo["host"]}  # fmt: skip
        replay = {"speed_x": done.speed_x, "recorded_s": done.recorded_seconds, "wall_s": done.wall_seconds,
                  "poses": done.poses}  # fmt: skip

    step_us["torch"] = None
    rss_torch_mb = None
    if settings.torch and files.checkpoint_pt.is_file():
        step_us["torch"] = _torch_step_us(files.checkpoint_pt, x, settings)
        if step_us["torch"] is not None:
            rss_torch_mb = peak_rss_mb()

    import onnxruntime

    return {
        "latency_ms": latency,
        "replay": replay,
        "step_us": step_us,
        "pipeline_fps": float(pipeline_fps),
        "peak_rss_mb": float(rss_runtime_mb),
        "peak_rss_mb_with_torch": rss_torch_mb,
        "inputs": {
            "model": settings.model_name,
            "model_files": {"int8": str(files.int8_onnx), "fp32": str(files.fp32_onnx)},
            "n_parameters": int8.meta.get("n_parameters"),
            "threads": 1,
            "pipeline_frames": int(inputs.n_frames),
            "pipeline_motion": motion.name,
            "settings": asdict(settings),
            "onnxruntime": onnxruntime.__version__,
            "machine": platform.machine(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
        },
    }
