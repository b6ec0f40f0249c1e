"""`sipose export`: a recording's poses as BVH, AMASS-style NPZ or CSV, on the subject's calibrated body.

The poses are the recording's `/pose` messages (a `sipose replay` output exports the same way); the shape
is the recorded calibration's bone lengths (edge.body.shape.BodyShape). A file without poses or without a
calibration is refused with a RecordingError.

- **bvh** (edge.mocap.bvh_write.BvhWriter): the subject's skeleton, metres, Y up, one frame per 60 Hz
  tick. The pipeline skips ticks when it falls behind, and BVH knows only a uniform frame rate, so each
  skipped tick is filled by holding the previous pose (counted in `ExportResult.filled_frames`).
- **npz**, laid out like AMASS: `poses` (T, 72) axis-angle of the 24 joints in SMPL order (joint 0: the
  root's world orientation), `trans` (T, 3) the pelvis joint's world position (m; not SMPL's model-origin
  translation), `mocap_framerate`, `t_pose_s` (T,), `contact` (T, 2) left/right, `up_axis` "y". We have no
  SMPL betas, so the shape is `bone_lengths_m` (23,) with `joint_names` and `parents`; no `betas` is
  written. Only the real frames are kept (no filling): `t_pose_s` says when each was.
- **csv**: a header row, then one row per pose: seq, t_pose_s, flags, confidence, root x/y/z (m), contact
  l/r, and each joint's local quaternion (w, x, y, z) as `<joint>_qw` ... `<joint>_qz`.

The tick rate is measured from the poses' tick spacing (the pipeline's 60 Hz). Output is written to
`OUT.part` and renamed, so a failed export leaves no half file.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.body.rotations import matrix_to_axis_angle, quat_to_matrix
from edge.body.shape import BodyShape
from edge.body.skeleton import JOINT_NAMES, PARENTS
from edge.recording import RecordingError
from edge.recording.reader import PoseTrack, read_recording
from edge.recording.replay import TICK_HZ

FORMATS = ("bvh", "npz", "csv")
BLOCK_FRAMES = 600  # frames converted and written between progress calls (10 s at 60 Hz)
_QUAT_PARTS = ("qw", "qx", "qy", "qz")
CSV_HEADER: tuple[str, ...] = (
    "seq", "t_pose_s", "flags", "confidence", "root_x_m", "root_y_m", "root_z_m", "contact_l", "contact_r",
    *(f"{name}_{part}" for name in JOINT_NAMES for part in _QUAT_PARTS),
)  # fmt: skip

Progress = Callable[[int, int], None]  # (frames done, frames in all)


@dataclass
class ExportResult:
    source: Path
    out: Path
    format: str
    frames: int = 0  # frames written (bvh: the poses plus the filled ticks)
    seconds: float = 0.0  # from the first pose's tick to the last's
    filled_frames: int = 0  # bvh: frames holding the previous pose over a skipped tick
    rate_hz: float = TICK_HZ  # the tick rate (bvh frame rate, npz mocap_framerate)


def default_output_path(source: Path, fmt: str) -> Path:
    """`x.mcap` -> `x.bvh` (or `.npz`, `.csv`); any other name gets the suffix appended."""
    suffix = f".{fmt}"
    return source.with_suffix(suffix) if source.suffix == ".mcap" else source.with_name(source.name + suffix)


def tick_rate_hz(t_pose_s: np.ndarray) -> float:
    """The tick rate from the poses' spacing: the smallest step at least half the median step (skipped
    ticks make longer steps, a repeated time a zero one), to the mHz; 60 Hz if it cannot be told."""
    steps = np.diff(np.sort(np.asarray(t_pose_s, dtype=np.float64)))
    steps = steps[steps > 1e-6]
    if steps.size == 0:
        return TICK_HZ
    period_s = float(steps[steps >= 0.5 * np.median(steps)].min())
    return round(1.0 / period_s, 3)


def filled_frame_index(t_pose_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """(F,) the pose each uniform frame shows: frame f is tick f after the first pose, and a tick with no
    pose shows the latest pose before it (a hold). F - (number of distinct ticks) frames are filled."""
    t = np.asarray(t_pose_s, dtype=np.float64)
    order = np.argsort(t, kind="stable")
    slots = np.rint((t[order] - t[order[0]]) * rate_hz).astype(np.int64)  # (T,) nondecreasing
    latest = np.searchsorted(slots, np.arange(slots[-1] + 1), side="right") - 1
    return order[latest]


def _blocks(n: int, progress: Progress | None) -> Iterator[slice]:
    for start in range(0, n, BLOCK_FRAMES):
        yield slice(start, min(start + BLOCK_FRAMES, n))
        if progress is not None:
            progress(min(start + BLOCK_FRAMES, n), n)


def _write_bvh(
    poses: PoseTrack, shape: BodyShape, path: Path, result: ExportResult, progress: Progress | None
) -> None:
    from edge.mocap.bvh_write import BvhWriteError, BvhWriter  # here: scipy's rotations take ~0.5 s to import

    index = filled_frame_index(poses.t_pose_s, result.rate_hz)  # (F,)
    try:
        with BvhWriter(path, shape, result.rate_hz) as bvh:
            for block in _blocks(len(index), progress):
                at = index[block]
                bvh.write(quat_to_matrix(poses.quat_local_wxyz[at]), poses.root_pos_m[at])
    except BvhWriteError as exc:  # non-finite values in the recorded poses
        raise RecordingError(f"{exc}") from None
    result.frames = len(index)
    result.filled_frames = len(index) - len(np.unique(index))


def _write_npz(
    poses: PoseTrack, shape: BodyShape, path: Path, result: ExportResult, progress: Progress | None
) -> None:
    n = len(poses)
    axis_angle = np.empty((n, 3 * len(JOINT_NAMES)))  # (T, 72)
    for block in _blocks(n, progress):
        rot = quat_to_matrix(poses.quat_local_wxyz[block])  # (B, 24, 3, 3)
        axis_angle[block] = matrix_to_axis_angle(rot).reshape(-1, 3 * len(JOINT_NAMES))
    with path.open("wb") as f:  # a file object: np.savez would append ".npz" to a path
        np.savez(
            f,
            poses=axis_angle,
            trans=np.asarray(poses.root_pos_m, dtype=np.float64),
            mocap_framerate=np.float64(result.rate_hz),
            bone_lengths_m=shape.to_vector(),
            joint_names=np.array(JOINT_NAMES),
            parents=np.array(PARENTS, dtype=np.int64),
            up_axis=np.array("y"),
            t_pose_s=np.asarray(poses.t_pose_s, dtype=np.float64),
            contact=np.asarray(poses.contact, dtype=np.float64),
        )
    result.frames = n


def _write_csv(
    poses: PoseTrack, shape: BodyShape, path: Path, result: ExportResult, progress: Progress | None
) -> None:
    n = len(poses)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_HEADER)
        for block in _blocks(n, progress):
            columns = zip(
                poses.seq[block].tolist(),
                poses.t_pose_s[block].tolist(),
                poses.flags[block].tolist(),
                poses.confidence[block].tolist(),
                poses.root_pos_m[block].tolist(),
                poses.contact[block].tolist(),
                poses.quat_local_wxyz[block].reshape(-1, 4 * len(JOINT_NAMES)).tolist(),
                strict=True,
            )
            # floats as Python writes them (repr): the shortest text that reads back to the same float64
            writer.writerows([seq, t, flags, conf, *root, *contact, *quat]
                             for seq, t, flags, conf, root, contact, quat in columns)  # fmt: skip
    result.frames = n


_WRITERS = {"bvh": _write_bvh, "npz": _write_npz, "csv": _write_csv}


def export_recording(
    source: str | os.PathLike[str],
    fmt: str,
    out: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
) -> ExportResult:
    """Write the poses of the recording `source` as `fmt` ("bvh", "npz" or "csv"; see the module
    docstring) to `out` (default: `source` with the format's suffix). `progress(done, total)` is called
    as the frames are written."""
    if fmt not in FORMATS:
        raise RecordingError(f"export format {fmt!r}: expected one of {', '.join(FORMATS)}")
    source = Path(source)
    out = Path(out) if out is not None else default_output_path(source, fmt)
    if out.resolve() == source.resolve():
        raise RecordingError(f"{out}: the output must not be the recording being exported")
    recording = read_recording(source, topics={"/pose"})
    if not len(recording.poses):
        raise RecordingError(
            f"{source}: holds no poses (/pose); `sipose replay` computes them from its raw inputs "
            "if it has a calibration"
        )
    if recording.calibration is None:
        raise RecordingError(f"{source}: holds no calibration (/calibration), so no body shape to export on")
    poses = recording.poses
    shape = BodyShape(recording.calibration.bone_lengths_m)
    result = ExportResult(source, out, fmt, rate_hz=tick_rate_hz(poses.t_pose_s))
    result.seconds = float(poses.t_pose_s.max() - poses.t_pose_s.min())
    tmp = out.with_name(out.name + ".part")
    try:
        _WRITERS[fmt](poses, shape, tmp, result, progress)
        os.replace(tmp, out)
    except RecordingError as exc:
        raise RecordingError(f"{source}: {exc}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return result
