"""The `Calibration` record of one subject, saved as JSON under the state folder and reloaded.

File: `<state_dir>/calibrations/<subject>.json` (edge.paths.state_dir: SIPOSE_STATE_DIR, default
~/.config/sipose), written atomically (temp file + rename). Layout, version `CALIBRATION_FILE_VERSION`:

    {"version": 1, "subject": "alice", "created_unix_s": 1767000000.0, "software_version": "0.1.0",
     "site_names": ["pelvis", ...], "heading_source": "reference",
     "rot_model_from_imu": [6 x 3 x 3], "rot_sensor_from_bone": [6 x 3 x 3],
     "rot_camera_from_world": [3 x 3], "t_camera_from_world_m": [3], "bone_lengths_m": [23],
     "residuals": {"shape_fit_residual_m": 0.012, ...}}

A file of another version, other IMU sites, malformed JSON or non-rotation matrices is refused with the
path and what is wrong: a calibration silently misread would put every joint in the wrong place.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from edge import __version__
from edge.body.skeleton import IMU_SITE_ORDER, N_BONES
from edge.calibration import CalibrationError
from edge.calibration.camera import CameraAlignment
from edge.calibration.imu import HEADING_SOURCES, ImuCalibration
from edge.paths import state_dir

CALIBRATION_FILE_VERSION = 1
CALIBRATIONS_FOLDER = "calibrations"
SUBJECT_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_ROTATION_TOLERANCE = 1e-5
DOCUMENT_KEYS = frozenset(
    {
        "version", "subject", "created_unix_s", "software_version", "site_names", "heading_source",
        "rot_model_from_imu", "rot_sensor_from_bone", "rot_camera_from_world", "t_camera_from_world_m",
        "bone_lengths_m", "residuals",
    }
)  # fmt: skip


class CalibrationStoreError(CalibrationError):
    """A calibration file is missing, corrupt, of another version, or a subject name is unusable."""


@dataclass(frozen=True)
class Calibration:
    """Everything the runtime needs from one calibration session (IMU_SITE_ORDER for per-site arrays)."""

    subject: str
    rot_model_from_imu: np.ndarray  # (6, 3, 3) R_MI per pod
    rot_sensor_from_bone: np.ndarray  # (6, 3, 3) R_SB per pod
    rot_camera_from_world: np.ndarray  # (3, 3)
    t_camera_from_world_m: np.ndarray  # (3,)
    bone_lengths_m: np.ndarray  # (23,)
    heading_source: str
    residuals: dict[str, float] = field(default_factory=dict)
    created_unix_s: float = field(default_factory=time.time)
    software_version: str = __version__
    site_names: tuple[str, ...] = IMU_SITE_ORDER

    def rot_bone_from_sensor(self) -> np.ndarray:
        """(6, 3, 3) R_SB^T, the calibrated mounting as FrameInputs and ImuSeq name it."""
        return np.swapaxes(self.rot_sensor_from_bone, -1, -2)

    def to_document(self) -> dict[str, Any]:
        return {
            "version": CALIBRATION_FILE_VERSION,
            "subject": self.subject,
            "created_unix_s": float(self.created_unix_s),
            "software_version": self.software_version,
            "site_names": list(self.site_names),
            "heading_source": self.heading_source,
            "rot_model_from_imu": np.asarray(self.rot_model_from_imu).tolist(),
            "rot_sensor_from_bone": np.asarray(self.rot_sensor_from_bone).tolist(),
            "rot_camera_from_world": np.asarray(self.rot_camera_from_world).tolist(),
            "t_camera_from_world_m": np.asarray(self.t_camera_from_world_m).tolist(),
            "bone_lengths_m": np.asarray(self.bone_lengths_m).tolist(),
            "residuals": {k: float(v) for k, v in self.residuals.items()},
        }

    @classmethod
    def from_document(cls, document: Any, source: str = "calibration") -> Calibration:
        """Parse and check a document written by `to_document`; `source` names it in errors."""
        if not isinstance(document, dict):
            raise CalibrationStoreError(f"{source}: expected a JSON object, got {type(document).__name__}")
        if document.get("version") != CALIBRATION_FILE_VERSION:
            raise CalibrationStoreError(
                f"{source}: calibration file version {document.get('version')!r}, this software "
                f"({__version__}) reads version {CALIBRATION_FILE_VERSION}; calibrate again"
            )
        keys = set(DOCUMENT_KEYS)
        missing, unknown = sorted(keys - set(document)), sorted(set(document) - keys)
        if missing or unknown:
            raise CalibrationStoreError(f"{source}: missing keys {missing}, unknown keys {unknown}")
        if list(document["site_names"]) != list(IMU_SITE_ORDER):
            raise CalibrationStoreError(
                f"{source}: IMU sites {document['site_names']!r}, expected {list(IMU_SITE_ORDER)}"
            )
        if document["heading_source"] not in HEADING_SOURCES:
            raise CalibrationStoreError(
                f"{source}: heading_source {document['heading_source']!r}, expected one of {HEADING_SOURCES}"
            )
        n = len(IMU_SITE_ORDER)
        arrays = {
            "rot_model_from_imu": (n, 3, 3),
            "rot_sensor_from_bone": (n, 3, 3),
            "rot_camera_from_world": (3, 3),
            "t_camera_from_world_m": (3,),
            "bone_lengths_m": (N_BONES,),
        }
        values: dict[str, np.ndarray] = {}
        for name, shape in arrays.items():
            try:
                arr = np.asarray(document[name], dtype=np.float64)
            except (TypeError, ValueError):
                raise CalibrationStoreError(f"{source}: {name} is not an array of numbers") from None
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise CalibrationStoreError(
                    f"{source}: {name} has shape {arr.shape}, expected finite {shape}"
                )
            if name.startswith("rot_"):
                error = np.abs(arr @ np.swapaxes(arr, -1, -2) - np.eye(3)).max()
                if error > _ROTATION_TOLERANCE or np.any(np.linalg.det(arr) < 0):
                    raise CalibrationStoreError(
                        f"{source}: {name} is not a rotation (|R R^T - I| = {error:.2g})"
                    )
            values[name] = arr
        if np.any(values["bone_lengths_m"] < 0):
            raise CalibrationStoreError(f"{source}: bone_lengths_m has negative lengths")
        residuals = document["residuals"]
        if not isinstance(residuals, dict) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in residuals.values()
        ):
            raise CalibrationStoreError(f"{source}: residuals must map names to numbers, got {residuals!r}")
        created = document["created_unix_s"]
        if isinstance(created, bool) or not isinstance(created, (int, float)) or not math.isfinite(created):
            raise CalibrationStoreError(f"{source}: created_unix_s = {created!r}, expected a number")
        return cls(
            subject=check_subject(str(document["subject"])),
            heading_source=document["heading_source"],
            residuals={str(k): float(v) for k, v in residuals.items()},
            created_unix_s=float(created),
            software_version=str(document["software_version"]),
            **values,
        )


def make_calibration(
    subject: str,
    imu: ImuCalibration,
    camera: CameraAlignment,
    extra_residuals: dict[str, float] | None = None,
) -> Calibration:
    """The record of a session from its IMU and camera halves; residuals say how well each step fitted."""
    stats = imu.tpose_stats
    residuals = {
        "shape_fit_residual_m": camera.shape_fit_residual_m,
        "mean_keypoint_residual_m": camera.mean_keypoint_residual_m,
        "tpose_rotation_spread_deg_max": float(stats.rotation_spread_deg.max()),
        "tpose_acc_spread_mps2_max": float(stats.acc_spread_mps2.max()),
        "tpose_segment_tilt_deg_max": float(imu.segment_tilt_deg.max()),
        "tpose_window_s": stats.duration_s,
        "pelvis_height_m": camera.pelvis_height_m,
    }
    residuals.update(extra_residuals or {})
    return Calibration(
        subject=check_subject(subject),
        rot_model_from_imu=imu.rot_model_from_imu,
        rot_sensor_from_bone=imu.rot_sensor_from_bone,
        rot_camera_from_world=camera.rot_camera_from_world,
        t_camera_from_world_m=camera.t_camera_from_world_m,
        bone_lengths_m=camera.shape.bone_lengths_m,
        heading_source=imu.heading_source,
        residuals=residuals,
    )


def check_subject(subject: str) -> str:
    """A subject name usable as a file name: 1-64 of letters, digits, '_', '.', '-', not starting with '.'."""
    if not SUBJECT_PATTERN.match(subject):
        raise CalibrationStoreError(
            f"subject name {subject!r} must be 1-64 letters, digits, '_', '.' or '-', starting with a "
            "letter or digit"
        )
    return subject


def calibrations_dir() -> Path:
    return state_dir() / CALIBRATIONS_FOLDER


def calibration_path(subject: str, directory: Path | None = None) -> Path:
    return (directory or calibrations_dir()) / f"{check_subject(subject)}.json"


def save_calibration(calibration: Calibration, directory: Path | None = None) -> Path:
    """Write the subject's file atomically; returns its path (an older calibration is replaced)."""
    path = calibration_path(calibration.subject, directory)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{calibration.subject}.", suffix=".json", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as tmp:
            json.dump(calibration.to_document(), tmp, indent=1)
            tmp.write("\n")
            tmp.flush()
            os.fsync(tmp.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return path


def load_calibration(subject: str, directory: Path | None = None) -> Calibration:
    """Read the subject's file; missing, corrupt and version-mismatched files raise CalibrationStoreError."""
    path = calibration_path(subject, directory)
    if not path.exists():
        raise CalibrationStoreError(
            f"no calibration for subject {subject!r} ({path}); run `sipose calibrate`"
        )
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationStoreError(f"cannot read calibration file {path}: {exc}") from None
    return Calibration.from_document(document, str(path))


def list_subjects(directory: Path | None = None) -> list[str]:
    """Subjects with a calibration file, sorted."""
    folder = directory or calibrations_dir()
    return sorted(p.stem for p in folder.glob("*.json") if SUBJECT_PATTERN.match(p.stem))
