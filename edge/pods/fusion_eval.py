"""Scores orientation fusion against the optical ground truth of the real BROAD recordings.

BROAD (D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD - A Benchmark for Robust Inertial Orientation
Estimation", Data 6(7), 2021) records one IMU with Optitrack ground truth. Three methods run on each trial:

- "VQF (pod)": the pod's own fusion, i.e. the `pod-sim` binary run offline on the raw samples (the same
  `pod-core` code the firmware runs), its SAMPLE reports decoded with `edge.pods.protocol`;
- "VQF (python reference)": the `vqf` package (the authors' C++ VQF), 6D, online, default parameters;
- "Madgwick (beta=...)": the baseline of `edge.pods.madgwick`.

Errors follow BROAD's definition for 6D (magnetometer-free) filters: the constant rotation between the IMU
and its marker body, and the heading offset between the optical and the estimate's reference frames, are
estimated from the data and removed; the remaining error quaternion (world frame) is split into heading
(rotation about the vertical) and inclination (the angle between the true and the estimated gravity
direction in the sensor frame). RMS over the `movement` samples whose optical quaternion is finite.

Entry point: `python -m edge.pods.fusion_eval [--data DIR] [--markdown]`.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.body.rotations import quat_conj, quat_mul
from edge.errors import SiposeError
from edge.paths import shared_data_dir
from edge.pods.madgwick import DEFAULT_BETA, MadgwickSettings, madgwick_batch
from edge.pods.simulator import SimulatorError, require_binary

METHOD_POD = "VQF (pod)"
METHOD_VQF_PY = "VQF (python reference)"
METHOD_MADGWICK = f"Madgwick (beta={DEFAULT_BETA:g})"

RAW_CSV_HEADER = "t_s,gx_rps,gy_rps,gz_rps,ax_mps2,ay_mps2,az_mps2"
POD_REPORT_RATE_HZ = 200
# The alternation converges linearly (about 4x per round on BROAD); stop when a round moves < 1e-6 deg.
ALIGNMENT_MAX_ITERATIONS = 200
ALIGNMENT_TOLERANCE_RAD = math.radians(1e-6)


class FusionEvalError(SiposeError):
    """The evaluation could not run: missing data, missing simulator binary, or a simulator failure."""


# --- quaternion helpers, (..., 4) arrays in (w, x, y, z) order (quat_mul, quat_conj: edge.body.rotations)


def quat_average(q: np.ndarray) -> np.ndarray:
    """Markley's average of unit quaternions (N, 4): the principal eigenvector of sum(q q^T), sign-free."""
    _, vecs = np.linalg.eigh(q.T @ q)
    mean = vecs[:, -1]
    return mean if mean[0] >= 0 else -mean


def quat_about_z(angle_rad: float) -> np.ndarray:
    """Rotation by `angle_rad` about the world vertical."""
    return np.array([math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2)])


def heading_rad(q: np.ndarray) -> np.ndarray:
    """Twist angle about z of world-frame rotations (..., 4), in (-pi, pi]."""
    return _wrap(2.0 * np.arctan2(q[..., 3], q[..., 0]))


def inclination_rad(q: np.ndarray) -> np.ndarray:
    """Angle between e_z and R(q) e_z: the swing part of q about the vertical (0..pi)."""
    return 2.0 * np.arccos(np.clip(np.sqrt(q[..., 0] ** 2 + q[..., 3] ** 2), 0.0, 1.0))


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    return (angle_rad + np.pi) % (2 * np.pi) - np.pi


# --- data ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BroadTrial:
    """One BROAD recording, in the file's own units and frames."""

    name: str
    rate_hz: float
    gyr_sensor_rps: np.ndarray  # (N, 3)
    acc_sensor_mps2: np.ndarray  # (N, 3), includes gravity
    quat_enu_from_marker: np.ndarray  # (N, 4) w, x, y, z; NaN rows where the markers were lost
    movement: np.ndarray  # (N,) bool: the samples BROAD scores

    @property
    def scored(self) -> np.ndarray:
        """Mask of the samples that count: movement phase and a finite optical quaternion."""
        return self.movement & np.isfinite(self.quat_enu_from_marker).all(axis=1)


def broad_dir(data_dir: Path | None = None) -> Path:
    """The BROAD folder inside the shared data folder."""
    return (data_dir or shared_data_dir()) / "imu" / "broad"


def broad_trial_paths(data_dir: Path | None = None) -> list[Path]:
    """Every BROAD trial file present, sorted by trial number."""
    folder = broad_dir(data_dir)
    paths = sorted(folder.glob("*.hdf5"))
    if not paths:
        raise FusionEvalError(f"no BROAD trials (*.hdf5) in {folder}; expected the files its README lists")
    return paths


def load_broad_trial(path: Path) -> BroadTrial:
    """Read one BROAD HDF5 file (layout in the file's `info` attribute and the data README)."""
    import h5py  # a dev dependency: only the evaluation needs it

    with h5py.File(path, "r") as f:
        return BroadTrial(
            name=path.stem,
            rate_hz=float(f.attrs["sampling_rate"]),
            gyr_sensor_rps=np.asarray(f["imu_gyr"], dtype=np.float64),
            acc_sensor_mps2=np.asarray(f["imu_acc"], dtype=np.float64),
            quat_enu_from_marker=np.asarray(f["opt_quat"], dtype=np.float64),
            movement=np.asarray(f["movement"], dtype=bool),
        )


# --- methods ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FusionRun:
    """Estimated orientations at a subset of the trial's samples, and how long the method took."""

    sample_index: np.ndarray  # (M,) int indices into the trial
    quat_world_from_sensor: np.ndarray  # (M, 4)
    runtime_s: float


def run_vqf_python(trial: BroadTrial) -> FusionRun:
    """The `vqf` package's online 6D VQF with default parameters (the pod uses vqf-rs defaults too)."""
    from vqf import VQF

    start = time.perf_counter()
    filt = VQF(1.0 / trial.rate_hz)
    out = filt.updateBatch(
        np.ascontiguousarray(trial.gyr_sensor_rps), np.ascontiguousarray(trial.acc_sensor_mps2)
    )
    runtime_s = time.perf_counter() - start
    return FusionRun(np.arange(len(trial.gyr_sensor_rps)), np.asarray(out["quat6D"]), runtime_s)


def run_madgwick(trial: BroadTrial, settings: MadgwickSettings | None = None) -> FusionRun:
    """The Madgwick baseline."""
    start = time.perf_counter()
    quat = madgwick_batch(trial.gyr_sensor_rps, trial.acc_sensor_mps2, trial.rate_hz, settings)
    return FusionRun(np.arange(len(quat)), quat, time.perf_counter() - start)


def write_raw_csv(trial: BroadTrial, path: Path) -> None:
    """The simulator's raw-sample file: sample i taken at t_s = i / rate (BROAD is uniformly sampled)."""
    t_s = np.arange(len(trial.gyr_sensor_rps)) / trial.rate_hz
    table = np.column_stack([t_s, trial.gyr_sensor_rps, trial.acc_sensor_mps2])
    np.savetxt(path, table, delimiter=",", header=RAW_CSV_HEADER, comments="", fmt="%.9g")


def require_pod_sim() -> Path:
    """The pod-sim binary, or a FusionEvalError saying how to build it."""
    try:
        return require_binary()
    except SimulatorError as exc:
        raise FusionEvalError(str(exc)) from None


def run_pod_fusion(
    trial: BroadTrial, binary: Path | None = None, report_rate_hz: int = POD_REPORT_RATE_HZ
) -> FusionRun:
    """Run the pod's own fusion: `pod-sim --raw IN.csv --offline --out OUT.bin`, then decode OUT.bin.

    The runtime counted is the simulator process alone (writing the CSV and decoding are not the filter)."""
    from edge.pods.protocol import REPORT_SIZE, SampleReport, decode_report

    binary = binary or require_pod_sim()
    with tempfile.TemporaryDirectory(prefix="sipose-broad-") as tmp:
        raw_csv = Path(tmp) / f"{trial.name}.csv"
        out_bin = Path(tmp) / f"{trial.name}.bin"
        write_raw_csv(trial, raw_csv)
        cmd = [str(binary), "--raw", str(raw_csv), "--offline", "--out", str(out_bin),
               "--report-rate-hz", str(report_rate_hz)]  # fmt: skip
        start = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        runtime_s = time.perf_counter() - start
        if proc.returncode != 0:
            raise FusionEvalError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr.strip()[-2000:]}")
        data = out_bin.read_bytes()
    if len(data) % REPORT_SIZE != 0 or not data:
        raise FusionEvalError(
            f"pod-sim wrote {len(data)} bytes, expected a non-zero multiple of {REPORT_SIZE}"
        )
    t_pod_us = []
    quats = []
    for off in range(0, len(data), REPORT_SIZE):
        report = decode_report(data[off : off + REPORT_SIZE])
        if not isinstance(report, SampleReport):
            raise FusionEvalError(f"pod-sim wrote a {type(report).__name__} at byte {off}, expected SAMPLE")
        t_pod_us.append(report.t_pod_us)
        quats.append(report.quat_world_from_sensor)
    # t_pod_us is the sample's time from the raw file (t_s = i / rate), so it maps back to the sample index.
    index = np.rint(np.asarray(t_pod_us, dtype=np.float64) * 1e-6 * trial.rate_hz).astype(np.int64)
    if index.min() < 0 or index.max() >= len(trial.gyr_sensor_rps):
        raise FusionEvalError(f"pod-sim report times map outside the trial: {index.min()}..{index.max()}")
    return FusionRun(index, np.asarray(quats, dtype=np.float64), runtime_s)


# --- errors -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Alignment:
    """The two constant rotations removed before scoring: est = heading_offset (x) ref (x) misalignment."""

    quat_est_world_from_ref_world: np.ndarray  # heading only (rotation about z)
    quat_marker_from_sensor: np.ndarray


def estimate_alignment(quat_est: np.ndarray, quat_ref: np.ndarray) -> Alignment:
    """Alternating estimate of the IMU-to-marker misalignment (right) and the heading offset (left).

    With the heading offset fixed, the misalignment is the quaternion average of ref^-1 (x) h^-1 (x) est;
    with the misalignment fixed, the heading offset is the circular mean of the heading of the world-frame
    error est (x) m^-1 (x) ref^-1. Rounds repeat until the misalignment stops moving."""
    heading = np.array([1.0, 0.0, 0.0, 0.0])
    misalignment = np.array([1.0, 0.0, 0.0, 0.0])
    for _ in range(ALIGNMENT_MAX_ITERATIONS):
        previous = misalignment
        misalignment = quat_average(quat_mul(quat_conj(quat_mul(heading, quat_ref)), quat_est))
        world_err = quat_mul(quat_est, quat_conj(quat_mul(quat_ref, misalignment)))
        angle = heading_rad(world_err)
        heading = quat_about_z(math.atan2(np.sin(angle).mean(), np.cos(angle).mean()))
        step = quat_mul(quat_conj(previous), misalignment)
        if 2.0 * math.acos(min(1.0, abs(float(step[0])))) < ALIGNMENT_TOLERANCE_RAD:
            break
    return Alignment(heading, misalignment)


@dataclass(frozen=True)
class OrientationErrors:
    """RMS errors over the scored samples, in degrees."""

    inclination_rms_deg: float
    heading_rms_deg: float
    scored_count: int


def orientation_errors(trial: BroadTrial, run: FusionRun) -> OrientationErrors:
    """BROAD-style 6D errors of one run: align on every sample with ground truth, score the movement ones."""
    ref = trial.quat_enu_from_marker[run.sample_index]
    finite = np.isfinite(ref).all(axis=1)
    scored = trial.scored[run.sample_index]
    if not scored.any():
        raise FusionEvalError(f"{trial.name}: no movement sample with ground truth among the run's samples")
    ref_unit = ref[finite] / np.linalg.norm(ref[finite], axis=1, keepdims=True)
    est_unit = run.quat_world_from_sensor[finite]
    est_unit = est_unit / np.linalg.norm(est_unit, axis=1, keepdims=True)
    align = estimate_alignment(est_unit, ref_unit)
    aligned_ref = quat_mul(
        align.quat_est_world_from_ref_world, quat_mul(ref_unit, align.quat_marker_from_sensor)
    )
    world_err = quat_mul(est_unit, quat_conj(aligned_ref))
    keep = scored[finite]
    incl = np.degrees(inclination_rad(world_err[keep]))
    head = np.degrees(heading_rad(world_err[keep]))
    return OrientationErrors(
        inclination_rms_deg=float(np.sqrt(np.mean(incl**2))),
        heading_rms_deg=float(np.sqrt(np.mean(head**2))),
        scored_count=int(keep.sum()),
    )


# --- table --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvalRow:
    """One line of the table."""

    trial: str
    method: str
    errors: OrientationErrors
    runtime_s: float


Method = Callable[[BroadTrial], FusionRun]


def default_methods(include_pod: bool = True) -> list[tuple[str, Method]]:
    """The three methods of the table; the pod's needs the pod-sim binary."""
    methods: list[tuple[str, Method]] = []
    if include_pod:
        binary = require_pod_sim()
        methods.append((METHOD_POD, lambda trial: run_pod_fusion(trial, binary)))
    methods.append((METHOD_VQF_PY, run_vqf_python))
    methods.append((METHOD_MADGWICK, run_madgwick))
    return methods


def evaluate(
    data_dir: Path | None = None, methods: Sequence[tuple[str, Method]] | None = None
) -> list[EvalRow]:
    """Every method on every BROAD trial present."""
    methods = list(methods) if methods is not None else default_methods()
    rows = []
    for path in broad_trial_paths(data_dir):
        trial = load_broad_trial(path)
        for name, method in methods:
            run = method(trial)
            rows.append(EvalRow(trial.name, name, orientation_errors(trial, run), run.runtime_s))
    return rows


def format_table(rows: Sequence[EvalRow], markdown: bool = False) -> str:
    """The table as aligned text or as Markdown."""
    header = ["trial", "method", "inclination RMS (deg)", "heading RMS (deg)", "runtime (s)"]
    body = [
        [r.trial, r.method, f"{r.errors.inclination_rms_deg:.2f}", f"{r.errors.heading_rms_deg:.2f}",
         f"{r.runtime_s:.2f}"]
        for r in rows
    ]  # fmt: skip
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
        lines += ["| " + " | ".join(cells) + " |" for cells in body]
        return "\n".join(lines)
    widths = [max(len(row[i]) for row in [header, *body]) for i in range(len(header))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)) for row in [header, *body]
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m edge.pods.fusion_eval",
        description="Inclination and heading errors of the pod's fusion on the BROAD recordings.",
    )
    parser.add_argument("--data", type=Path, default=None, help="shared data folder (default: SIPOSE_DATA)")
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table")
    parser.add_argument("--no-pod", action="store_true", help="skip the pod-sim run (python methods only)")
    args = parser.parse_args(argv)
    try:
        rows = evaluate(args.data, default_methods(include_pod=not args.no_pod))
    except FusionEvalError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(rows, markdown=args.markdown))
    return 0


if __name__ == "__main__":
    sys.exit(main())
