"""The evaluation harness behind `sipose eval`: BVH files in, one JSON report and a table out.

For every BVH file (or every `.bvh` / `.bvh.gz` under a folder, recursively) it loads the motion
(edge.mocap.retarget.load_motion, 60 Hz), optionally keeps only its first `seconds_per_file` seconds,
synthesises the sensors (edge.eval.synthesis: IMU once per file, keypoints per condition), runs every
registered method whose inputs are there, and scores it with edge.eval.metrics against the truth.
Each metric is the frames-weighted mean over the files (contact scores: from the counts summed over the
files); a metric the method cannot produce is None.

Report layout (`evaluate` returns it, `write_report` stores it as JSON):

    {"conditions": {COND: {"methods": {METHOD: {"jpe_mm", "angle_deg", "sip_deg", "te_cm",
                                                "jerk_km_s3", "fs_mm", "per_joint_mm" (24 values,
                                                JOINT_NAMES order), "contact_precision",
                                                "contact_recall", "contact_f1", "frames"}}}},
     "notes": [...], "inputs": {...}}

Files that fail to load are skipped with a warning and counted in `inputs.skipped`; when none loads, or
a path holds no BVH at all, `EvalError` is raised.
"""

from __future__ import annotations

import json
import math
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from edge.body.fk import forward_kinematics
from edge.errors import SiposeError
from edge.eval import fusion_methods as _fusion_methods  # noqa: F401  (registers the shipped trained methods)
from edge.eval import metrics
from edge.eval.methods import METHODS, EvalInputs, Method, Prediction, available, get_method
from edge.eval.synthesis import Session, SynthSettings, check_conditions, synthesize_session, truncate_motion
from edge.mocap.retarget import Motion, load_motion
from edge.synth.conditions import CONDITION_NAMES

METRIC_KEYS: tuple[str, ...] = ("jpe_mm", "angle_deg", "sip_deg", "te_cm", "jerk_km_s3", "fs_mm")
BVH_SUFFIXES: tuple[str, ...] = (".bvh", ".bvh.gz")
NOTES: tuple[str, ...] = (
    "no PVE: the body model has no mesh",
    "pose metrics (jpe_mm, angle_deg, sip_deg, jerk_km_s3) as the anchors' evaluator: joints "
    f"{list(metrics.IGNORED_JOINTS)} set to identity local rotation in prediction and truth, FK on the "
    "subject's true bone lengths, root fixed at the origin",
    "te_cm: mean absolute root position error in the world (= camera) frame; fs_mm: mean per-frame "
    "displacement of the predicted foot joints while the truth has that foot in contact (edge.synth.contact)",
    "inputs: synthetic IMU (edge.synth.imu) and stereo keypoints (edge.synth.stereo) per condition from "
    "real mocap; methods see the subject's true bone lengths and the true initial root position/velocity",
    "per_joint_mm: the JPE of each joint, in JOINT_NAMES order; contact_precision / recall / f1: the "
    "method's foot contact against edge.synth.contact's labels, from counts summed over files and feet",
    "every metric is the frames-weighted mean over files; null = the method does not estimate it",
)


class EvalError(SiposeError):
    """A path holds no BVH, no file could be loaded, or the settings name an unknown method."""


@dataclass(frozen=True)
class EvalSettings:
    """What `evaluate` runs: conditions, methods (None = all registered), per-file cut, seed, synthesis."""

    conditions: tuple[str, ...] = CONDITION_NAMES
    methods: tuple[str, ...] | None = None
    seconds_per_file: float | None = None
    seed: int = 0
    synth: SynthSettings = field(default_factory=SynthSettings)

    def __post_init__(self) -> None:
        check_conditions(self.conditions)
        if self.seconds_per_file is not None and not self.seconds_per_file > 0:
            raise EvalError(
                f"seconds_per_file is {self.seconds_per_file}, expected a positive number of seconds"
            )


def find_bvh_files(paths: Sequence[str | Path]) -> list[tuple[Path, str]]:
    """(file, key) for every BVH named or under a named folder; key = path relative to the argument.

    The key (a folder argument's name plus the relative path, or a file's name) seeds the synthesis, so
    it does not depend on where the data folder is mounted.
    """
    found: list[tuple[Path, str]] = []
    for raw in paths:
        path = Path(raw)
        if path.is_file():
            if not path.name.lower().endswith(BVH_SUFFIXES):
                raise EvalError(f"{path} is not a BVH file; expected a name ending in .bvh or .bvh.gz")
            found.append((path, path.name))
        elif path.is_dir():
            files = sorted(
                p for p in path.rglob("*") if p.is_file() and p.name.lower().endswith(BVH_SUFFIXES)
            )
            if not files:
                raise EvalError(f"{path} holds no .bvh or .bvh.gz file")
            found.extend((p, f"{path.name}/{p.relative_to(path).as_posix()}") for p in files)
        else:
            raise EvalError(f"{path} does not exist; expected a BVH file or a folder of them")
    return found


def _inputs_for(session: Session, condition: str) -> EvalInputs:
    motion = session.motion
    stereo = session.keypoints[condition]
    root = motion.root_pos_m
    vel0 = (root[1] - root[0]) * motion.fps if root.shape[0] > 1 else np.zeros(3)
    return EvalInputs(
        fps=motion.fps,
        n_frames=root.shape[0],
        shape=motion.shape,
        imu=session.imu,
        stereo=stereo,
        rot_camera_from_world=stereo.camera.rot_camera_from_world,
        t_camera_from_world_m=stereo.camera.t_camera_from_world_m,
        root_pos0_m=root[0].copy(),
        root_vel0_mps=vel0,
        floor_y_m=floor_height_m(motion.pos_world_m, session.contact),
    )


FLOOR_PERCENTILE = 5.0
"""The floor is this percentile of the planted feet's heights: the ground, not a box the subject climbs
(CMU subject 01 stands on a 0.5 m box for most of some takes; the median would put the floor there)."""


def floor_height_m(pos_world_m: np.ndarray, contact: np.ndarray) -> float | None:
    """The floor as the live calibration has it (world y of the foot joints standing on the ground): the
    FLOOR_PERCENTILE-th percentile of the feet's heights while the labels say they are planted; None
    without a planted frame."""
    from edge.body.skeleton import FOOT_JOINTS

    feet_y = np.asarray(pos_world_m)[:, list(FOOT_JOINTS), 1]  # (T, 2)
    planted = feet_y[np.asarray(contact, dtype=bool)]
    return float(np.percentile(planted, FLOOR_PERCENTILE)) if planted.size else None


CONTACT_KEYS: tuple[str, ...] = ("contact_precision", "contact_recall", "contact_f1")


def score(prediction: Prediction, motion: Motion, contact_true: np.ndarray) -> dict[str, object]:
    """The metrics of one prediction against the true `motion` (None where the method gives no input):
    METRIC_KEYS as floats, `per_joint_mm` as 24 floats, `contact_counts` as (tp, fp, fn)."""
    out: dict[str, object] = dict.fromkeys((*METRIC_KEYS, "per_joint_mm", "contact_counts"))
    if prediction.rot_local is not None:
        errors_mm = metrics.joint_errors_mm(prediction.rot_local, motion.rot_local, motion.shape)
        out["jpe_mm"] = float(np.mean(errors_mm)) if errors_mm.size else None
        out["per_joint_mm"] = metrics.per_joint_mm(errors_mm).tolist()
        out["angle_deg"] = metrics.angle_deg(prediction.rot_local, motion.rot_local)
        out["sip_deg"] = metrics.sip_deg(prediction.rot_local, motion.rot_local)
        out["jerk_km_s3"] = metrics.pose_jerk_km_s3(prediction.rot_local, motion.shape, motion.fps)
    if prediction.root_pos_m is not None:
        out["te_cm"] = metrics.te_cm(prediction.root_pos_m, motion.root_pos_m)
    if prediction.rot_local is not None and prediction.root_pos_m is not None:
        pos_pred_m, _ = forward_kinematics(prediction.rot_local, motion.shape, prediction.root_pos_m)
        out["fs_mm"] = metrics.fs_mm(pos_pred_m, contact_true)
    if prediction.contact is not None:
        out["contact_counts"] = metrics.contact_counts(prediction.contact, contact_true)
    for k in METRIC_KEYS:
        v = out[k]
        out[k] = None if v is None or not math.isfinite(v) else float(v)  # type: ignore[arg-type]
    return out


class _Accumulator:
    """Frames-weighted sums per (condition, method, metric); summed contact counts."""

    def __init__(self) -> None:
        self.sums: dict[tuple[str, str, str], float | np.ndarray] = {}
        self.weights: dict[tuple[str, str, str], int] = {}
        self.frames: dict[tuple[str, str], int] = {}
        self.contact: dict[tuple[str, str], np.ndarray] = {}

    def add(self, condition: str, method: str, scores: dict[str, object], frames: int) -> None:
        self.frames[condition, method] = self.frames.get((condition, method), 0) + frames
        for key in (*METRIC_KEYS, "per_joint_mm"):
            value = scores.get(key)
            if value is None:
                continue
            value = np.asarray(value, dtype=np.float64)
            if not np.all(np.isfinite(value)):
                continue
            k = (condition, method, key)
            self.sums[k] = self.sums.get(k, 0.0) + value * frames
            self.weights[k] = self.weights.get(k, 0) + frames
        counts = scores.get("contact_counts")
        if counts is not None:
            key2 = (condition, method)
            self.contact[key2] = self.contact.get(key2, np.zeros(3, np.int64)) + np.asarray(counts)

    def result(self, condition: str, method: str) -> dict[str, object]:
        row: dict[str, object] = {}
        for key in METRIC_KEYS:
            w = self.weights.get((condition, method, key), 0)
            row[key] = float(self.sums[condition, method, key]) / w if w else None
        w = self.weights.get((condition, method, "per_joint_mm"), 0)
        per_joint = self.sums.get((condition, method, "per_joint_mm"))
        row["per_joint_mm"] = None if not w else [round(float(v) / w, 2) for v in per_joint]  # type: ignore[union-attr]
        counts = self.contact.get((condition, method))
        scores = (None, None, None) if counts is None else metrics.contact_scores(*counts.tolist())
        for key, value in zip(CONTACT_KEYS, scores, strict=True):
            row[key] = None if value is None or not math.isfinite(value) else float(value)
        row["frames"] = self.frames.get((condition, method), 0)
        return row


def _select_methods(names: tuple[str, ...] | None) -> list[Method]:
    if names is None:
        return [METHODS[n] for n in sorted(METHODS)]
    try:
        return [get_method(n) for n in names]
    except SiposeError as exc:
        raise EvalError(str(exc)) from None


def evaluate(paths: Sequence[str | Path], settings: EvalSettings, progress: bool = True) -> dict:
    """Run the harness over `paths` (BVH files or folders) and return the report dict."""
    files = find_bvh_files(paths)
    methods = _select_methods(settings.methods)
    acc = _Accumulator()
    evaluated: list[dict[str, object]] = []
    skipped: list[dict[str, str]] = []
    bar = tqdm(total=len(files), desc="eval", unit="file", file=sys.stderr, disable=not progress)
    for path, key in files:
        bar.set_postfix_str(key[-40:])
        try:
            motion = load_motion(path)
        except (SiposeError, OSError, ValueError, EOFError, UnicodeDecodeError) as exc:
            warnings.warn(f"skipping {path}: {exc}", stacklevel=2)
            skipped.append({"path": str(path), "error": str(exc)})
            bar.update(1)
            continue
        if settings.seconds_per_file is not None:
            motion = truncate_motion(motion, max(4, int(round(settings.seconds_per_file * motion.fps))))
        session = synthesize_session(motion, settings.conditions, settings.seed, key, settings.synth)
        n_frames = motion.rot_local.shape[0]
        for condition in settings.conditions:
            inputs = _inputs_for(session, condition)
            for method in methods:
                if available(method, inputs):
                    acc.add(
                        condition, method.name, score(method.run(inputs), motion, session.contact), n_frames
                    )
        evaluated.append(
            {
                "path": str(path),
                "key": key,
                "frames": n_frames,
                "subject": motion.subject,
                "source": motion.source,
            }
        )
        bar.update(1)
    bar.close()
    if not evaluated:
        raise EvalError(
            f"none of the {len(files)} BVH files could be loaded (first error: {skipped[0]['error']})"
        )

    conditions = {
        cond: {"methods": {m.name: acc.result(cond, m.name) for m in methods if (cond, m.name) in acc.frames}}
        for cond in settings.conditions
    }
    frames = sum(int(e["frames"]) for e in evaluated)  # type: ignore[call-overload]
    return {
        "conditions": conditions,
        "notes": list(NOTES),
        "inputs": {
            "files": evaluated,
            "skipped": skipped,
            "n_files": len(evaluated),
            "n_skipped": len(skipped),
            "frames": frames,
            "minutes": frames / 60.0 / 60.0,
            "seconds_per_file": settings.seconds_per_file,
            "seed": settings.seed,
            "conditions": list(settings.conditions),
            "methods": [m.name for m in methods],
            "synthesis": settings.synth.as_json(),
        },
    }


def write_report(report: dict, path: str | Path) -> None:
    """Write the report as indented JSON (parent folders created)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")


def format_table(report: dict) -> str:
    """The report's metrics as a fixed-width text table, one row per (condition, method)."""
    columns = (*METRIC_KEYS, "contact_f1")
    header = ("condition", "method", *columns, "frames")
    rows = [header]
    for cond, block in report["conditions"].items():
        for method, row in block["methods"].items():
            cells = [cond, method]
            cells += ["-" if row.get(k) is None else f"{row[k]:.2f}" for k in columns]
            cells.append(str(row["frames"]))
            rows.append(tuple(cells))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = [
        "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
        for r in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    inputs = report["inputs"]
    lines.append(
        f"{inputs['n_files']} files ({inputs['minutes']:.2f} min at 60 Hz), {inputs['n_skipped']} skipped; "
        "null metrics shown as '-'; no PVE (the body model has no mesh)"
    )
    return "\n".join(lines)
