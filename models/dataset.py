"""The training set builder behind `sipose dataset build`: one .npz of synthetic sensor data per BVH.

For every `.bvh` / `.bvh.gz` under the mocap folder it loads the motion (edge.mocap.retarget, 60 Hz),
synthesises the six IMU streams and the stereo keypoints of each training condition and the true
foot-contact labels (edge.eval.synthesis, the same code the evaluation harness uses), and writes
`OUT/<relative path without .bvh/.bvh.gz>.npz` plus `OUT/index.json`.

Deterministic: each file's random draws derive from the global seed and the file's path relative to
the mocap folder only. Incremental: a file whose input sha256 (the BVH bytes and the manifest.tsv files
of its folders, which set its frame rate) and config hash are unchanged, and whose .npz exists, is not
rebuilt; anything else is. Files that fail to load are listed in the index under "failed" and tried
again next time.

Training-data format (each .npz; T frames at 60 Hz; float arrays float32, stored as computed in float64):

    fps                                  ()              60.0
    rot_local                            (T, 24, 3, 3)   true local joint rotations (rest = T-pose)
    root_pos_m                           (T, 3)          true root (pelvis joint) position, world, Y up
    pos_world_m                          (T, 24, 3)      true joint positions, world
    bone_lengths_m                       (23,)           the shape vector (edge.body.shape.BodyShape)
    shape_is_subjects_own                ()   bool       False for retargeted (Daz) skeletons
    contact                              (T, 2) bool     true foot contact, left / right (edge.synth.contact)
    imu_rot_world_from_sensor            (T, 6, 3, 3)    sensor orientations, sites in IMU_SITE_ORDER
    imu_acc_world_mps2                   (T, 6, 3)       gravity-free sensor accelerations, world
    imu_rot_bone_from_sensor             (6, 3, 3)       true sensor-to-bone mounting
    imu_rot_bone_from_sensor_calibrated  (6, 3, 3)       the mounting as the T-pose calibration estimated it
    kp_<COND>_p_c_m                      (T, 17, 3)      lifted COCO-17 keypoints, left-camera frame
    kp_<COND>_p_r_m                      (T, 17, 3)      root-relative COCO-17 keypoints
    kp_<COND>_conf                       (T, 17)         keypoint confidence (0 = not seen)
    kp_<COND>_rot_camera_from_world      (3, 3)          camera pose: p_cam = R p_world + t
    kp_<COND>_t_camera_from_world_m      (3,)

with one `kp_<COND>_*` group per condition built (default: every condition of edge.synth.conditions).
index.json: {"format_version", "config", "config_hash", "files": {REL: {"npz", "input_sha256",
"config_hash", "frames", "subject", "source", "shape_is_subjects_own", "fps_source", "unmapped_joints"}},
"failed": {REL: error}}; `subject` lets training split validation by subject.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import warnings
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from edge.errors import SiposeError
from edge.eval.synthesis import SynthSettings, check_conditions, synthesize_session
from edge.synth.conditions import CONDITION_NAMES

FORMAT_VERSION = 1
"""Bump when the npz layout or the meaning of a key changes: it is part of the config hash."""
INDEX_NAME = "index.json"
BVH_SUFFIXES: tuple[str, ...] = (".bvh.gz", ".bvh")
MANIFEST_NAME = "manifest.tsv"


class DatasetError(SiposeError):
    """The mocap folder holds no BVH, none could be loaded, or the output folder is unusable."""


@dataclass(frozen=True)
class DatasetSettings:
    """What a build makes: seed, training conditions, synthesis settings, worker processes."""

    seed: int = 0
    conditions: tuple[str, ...] = CONDITION_NAMES
    synth: SynthSettings = field(default_factory=SynthSettings)
    workers: int = 1  # not part of the config: the output does not depend on it

    def __post_init__(self) -> None:
        check_conditions(self.conditions)
        if self.workers < 1:
            raise DatasetError(f"workers is {self.workers}, expected 1 or more")

    def config(self) -> dict[str, object]:
        """Everything that changes the output, as JSON."""
        return {
            "format_version": FORMAT_VERSION,
            "seed": self.seed,
            "conditions": list(self.conditions),
            "synth": self.synth.as_json(),
        }

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.config(), sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class BuildSummary:
    """What one `build_dataset` call did."""

    built: list[str]
    unchanged: list[str]
    failed: dict[str, str]
    removed: list[str]
    frames: int  # over every file in the index
    out_dir: Path


def find_mocap_files(mocap_dir: Path) -> list[tuple[Path, str]]:
    """(file, relative posix path) of every BVH under `mocap_dir`, sorted by relative path."""
    if not mocap_dir.is_dir():
        raise DatasetError(f"mocap folder {mocap_dir} does not exist or is not a folder")
    files = sorted(
        (p.relative_to(mocap_dir).as_posix(), p)
        for p in mocap_dir.rglob("*")
        if p.is_file() and p.name.lower().endswith(BVH_SUFFIXES)
    )
    if not files:
        raise DatasetError(f"{mocap_dir} holds no .bvh or .bvh.gz file")
    return [(p, rel) for rel, p in files]


def npz_name(rel: str) -> str:
    """`a/b/01_01.bvh.gz` -> `a/b/01_01.npz`."""
    lower = rel.lower()
    for suffix in BVH_SUFFIXES:
        if lower.endswith(suffix):
            return rel[: -len(suffix)] + ".npz"
    raise DatasetError(f"{rel} is not a BVH name; expected .bvh or .bvh.gz")


def input_sha256(path: Path, mocap_dir: Path) -> str:
    """sha256 over the file's bytes and the manifest.tsv files of its folders up to `mocap_dir`."""
    digest = hashlib.sha256(path.read_bytes())
    folder = path.parent
    while True:
        manifest = folder / MANIFEST_NAME
        if manifest.is_file():
            digest.update(manifest.relative_to(mocap_dir).as_posix().encode())
            digest.update(manifest.read_bytes())
        if folder == mocap_dir or mocap_dir not in folder.parents:
            break
        folder = folder.parent
    return digest.hexdigest()


def _f32(arr: np.ndarray) -> np.ndarray:
    return np.asarray(arr, dtype=np.float32)


def build_arrays(
    path: Path, rel: str, settings: DatasetSettings
) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Load and synthesise one file -> (npz arrays, index metadata). Raises what the loader raises."""
    from edge.mocap.retarget import load_motion

    motion = load_motion(path)
    session = synthesize_session(motion, settings.conditions, settings.seed, rel, settings.synth)
    arrays: dict[str, np.ndarray] = {
        "fps": np.asarray(motion.fps, dtype=np.float64),
        "rot_local": _f32(motion.rot_local),
        "root_pos_m": _f32(motion.root_pos_m),
        "pos_world_m": _f32(motion.pos_world_m),
        "bone_lengths_m": _f32(motion.shape.bone_lengths_m),
        "shape_is_subjects_own": np.asarray(bool(motion.shape_is_subjects_own)),
        "contact": np.asarray(session.contact, dtype=bool),
        "imu_rot_world_from_sensor": _f32(session.imu.rot_world_from_sensor),
        "imu_acc_world_mps2": _f32(session.imu.acc_world_mps2),
        "imu_rot_bone_from_sensor": _f32(session.imu.rot_bone_from_sensor),
        "imu_rot_bone_from_sensor_calibrated": _f32(session.imu.rot_bone_from_sensor_calibrated),
    }
    for cond, obs in session.keypoints.items():
        arrays[f"kp_{cond}_p_c_m"] = _f32(obs.p_c_m)
        arrays[f"kp_{cond}_p_r_m"] = _f32(obs.p_r_m)
        arrays[f"kp_{cond}_conf"] = _f32(obs.conf)
        arrays[f"kp_{cond}_rot_camera_from_world"] = _f32(obs.camera.rot_camera_from_world)
        arrays[f"kp_{cond}_t_camera_from_world_m"] = _f32(obs.camera.t_camera_from_world_m)
    meta: dict[str, object] = {
        "frames": int(motion.rot_local.shape[0]),
        "subject": str(motion.subject),
        "source": str(motion.source),
        "shape_is_subjects_own": bool(motion.shape_is_subjects_own),
        "fps_source": float(motion.fps_source),
        "unmapped_joints": list(motion.unmapped_joints),
    }
    return arrays, meta


def _write_npz_atomic(arrays: dict[str, np.ndarray], target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=target.parent)
    os.close(fd)
    try:
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_json_atomic(data: dict, target: Path) -> None:
    tmp = target.with_name(f".tmp-{target.name}")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, target)


def _build_one(
    path: Path, rel: str, digest: str, settings: DatasetSettings, out_dir: Path
) -> dict[str, object]:
    """Worker: build and write one file's npz; returns its index entry (or {"error": ...})."""
    try:
        arrays, meta = build_arrays(path, rel, settings)
    except (SiposeError, OSError, ValueError, EOFError, UnicodeDecodeError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    _write_npz_atomic(arrays, out_dir / npz_name(rel))
    return {"npz": npz_name(rel), "input_sha256": digest, "config_hash": settings.config_hash(), **meta}


def load_index(out_dir: Path) -> dict:
    """The output folder's index.json, or an empty one."""
    path = out_dir / INDEX_NAME
    if not path.exists():
        return {"files": {}, "failed": {}}
    try:
        index = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path} is not valid JSON ({exc}); delete it to rebuild everything") from None
    index.setdefault("files", {})
    index.setdefault("failed", {})
    return index


def build_dataset(
    mocap_dir: str | Path,
    out_dir: str | Path,
    settings: DatasetSettings,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> BuildSummary:
    """Build (or bring up to date) the training set of `mocap_dir` in `out_dir`."""
    mocap = Path(mocap_dir).resolve()
    out = Path(out_dir).resolve()
    if out == mocap or mocap in out.parents:
        raise DatasetError(f"output folder {out} lies inside the mocap folder {mocap}; choose another")
    files = find_mocap_files(mocap)
    out.mkdir(parents=True, exist_ok=True)
    index = load_index(out)
    config_hash = settings.config_hash()
    say = log or (lambda msg: print(msg, file=sys.stderr))

    todo: list[tuple[Path, str, str]] = []
    unchanged: list[str] = []
    for path, rel in files:
        digest = input_sha256(path, mocap)
        entry = index["files"].get(rel)
        if (
            entry is not None
            and entry.get("input_sha256") == digest
            and entry.get("config_hash") == config_hash
            and (out / entry["npz"]).is_file()
        ):
            unchanged.append(rel)
        else:
            todo.append((path, rel, digest))

    present = {rel for _, rel in files}
    removed = sorted(rel for rel in index["files"] if rel not in present)
    for rel in removed:
        (out / index["files"].pop(rel)["npz"]).unlink(missing_ok=True)
    index["failed"] = {rel: err for rel, err in index["failed"].items() if rel in present}
    index.update(format_version=FORMAT_VERSION, config=settings.config(), config_hash=config_hash)

    built: list[str] = []
    failed: dict[str, str] = {}

    def record(rel: str, result: dict[str, object]) -> None:
        if "error" in result:
            failed[rel] = str(result["error"])
            index["failed"][rel] = failed[rel]
            index["files"].pop(rel, None)
            warnings.warn(f"skipping {rel}: {result['error']}", stacklevel=3)
        else:
            index["files"][rel] = result
            index["failed"].pop(rel, None)
            built.append(rel)
        _write_json_atomic(index, out / INDEX_NAME)  # after every file: an interrupted build keeps its work

    bar = tqdm(
        total=len(files),
        initial=len(unchanged),
        desc="dataset",
        unit="file",
        file=sys.stderr,
        disable=not progress,
    )
    if settings.workers == 1 or len(todo) <= 1:
        for path, rel, digest in todo:
            bar.set_postfix_str(rel[-40:])
            record(rel, _build_one(path, rel, digest, settings, out))
            bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=settings.workers) as pool:
            futures = {
                pool.submit(_build_one, path, rel, digest, settings, out): rel for path, rel, digest in todo
            }
            for future in as_completed(futures):
                record(futures[future], future.result())
                bar.update(1)
    bar.close()
    _write_json_atomic(index, out / INDEX_NAME)

    if not index["files"]:
        raise DatasetError(f"none of the {len(files)} BVH files under {mocap} could be loaded: {failed}")
    frames = sum(int(e["frames"]) for e in index["files"].values())
    say(
        f"dataset: {len(built)} built, {len(unchanged)} unchanged, {len(failed)} failed, "
        f"{len(removed)} removed; "
        f"{len(index['files'])} files, {frames} frames ({frames / 3600.0:.2f} min at 60 Hz) in {out}"
    )
    return BuildSummary(
        built=sorted(built), unchanged=unchanged, failed=failed, removed=removed, frames=frames, out_dir=out
    )
