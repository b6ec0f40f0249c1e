"""The evaluation metrics of DESIGN.md "Metrics", computed the way the anchors' evaluation code does.

The anchors (TransPose, PIP, PNP: articulate's `FullMotionEvaluator` wrapped by `ReducedPoseEvaluator`)
first set the LOCAL rotation of joints `IGNORED_JOINTS` (the root, ankles, feet, wrists and hands, which
their six sensors cannot observe) to identity in both prediction and truth; every pose metric here does
the same, then runs forward kinematics with the TRUE shape and no root translation. So:

- `jpe_mm`: mean over frames and the 24 joints of |p_pred - p_true|, pelvis-aligned (both roots at the
  origin, root rotation identity), in mm.
- `angle_deg`: mean over frames and the 24 joints of the geodesic angle between the predicted and true
  global (root-relative, since the root is masked) joint rotations, in degrees.
- `sip_deg`: the same over the hips and shoulders only (`SIP_JOINTS` = 1, 2, 16, 17).
- `jerk_km_s3`: mean over frames and joints of |x[t+3] - 3x[t+2] + 3x[t+1] - x[t]| * fps^3, in km/s^3,
  of the predicted joint positions of that masked, root-fixed FK (PIP's "Jitter Error (km/s^3)").
- `per_joint_mm`: the JPE of each of the 24 joints (mean over frames), to see which joints are wrong.
- `te_cm`: mean over frames of |root_pred - root_true|, in cm, both in one fixed frame (the paper's
  absolute translation error in the camera/world frame; a rigid change of frame does not change it).
- `fs_mm`: foot skating, the mean displacement (mm) of a predicted foot joint (`FOOT_JOINTS`) between
  frames t-1 and t, over the (frame, foot) pairs where the ground truth has that foot in contact at both
  t-1 and t (contact labels from `edge.synth.contact.foot_contact` on the true motion).

- contact precision / recall / F1 of predicted foot contact against those labels, from summed counts
  (`contact_counts`, `contact_scores`), so files weigh by their frames.

Pure functions over arrays; each returns a Python float (NaN when there is nothing to average).
"""

from __future__ import annotations

import numpy as np

from edge.body.fk import forward_kinematics
from edge.body.rotations import rotation_angle_deg
from edge.body.shape import BodyShape
from edge.body.skeleton import FOOT_JOINTS, N_JOINTS
from edge.errors import SiposeError

IGNORED_JOINTS: tuple[int, ...] = (0, 7, 8, 10, 11, 20, 21, 22, 23)
"""Joints whose local rotation is set to identity in prediction and truth before any pose metric."""
SIP_JOINTS: tuple[int, ...] = (1, 2, 16, 17)
"""L_Hip, R_Hip, L_Shoulder, R_Shoulder: the SIP error's joints."""


class MetricInputError(SiposeError):
    """A metric was given arrays of the wrong shape or of mismatched lengths."""


def _check_rot_local(name: str, rot_local: np.ndarray) -> np.ndarray:
    arr = np.asarray(rot_local, dtype=np.float64)
    if arr.ndim != 4 or arr.shape[1:] != (N_JOINTS, 3, 3):
        raise MetricInputError(f"{name} has shape {arr.shape}, expected (T, {N_JOINTS}, 3, 3)")
    return arr


def _check_pair(rot_local_pred: np.ndarray, rot_local_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = _check_rot_local("rot_local_pred", rot_local_pred)
    true = _check_rot_local("rot_local_true", rot_local_true)
    if pred.shape != true.shape:
        raise MetricInputError(f"rot_local_pred has shape {pred.shape} but rot_local_true has {true.shape}")
    return pred, true


def mask_ignored(rot_local: np.ndarray) -> np.ndarray:
    """A copy of (T, 24, 3, 3) local rotations with `IGNORED_JOINTS` set to identity."""
    masked = np.array(rot_local, dtype=np.float64, copy=True)
    masked[:, list(IGNORED_JOINTS)] = np.eye(3)
    return masked


def masked_fk(rot_local: np.ndarray, shape: BodyShape | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """FK of the masked pose with the root at the origin -> (pos_m (T,24,3), rot_global (T,24,3,3))."""
    masked = mask_ignored(_check_rot_local("rot_local", rot_local))
    return forward_kinematics(masked, shape, np.zeros((masked.shape[0], 3)))


def _mean_or_nan(values: np.ndarray) -> float:
    return float(np.mean(values)) if values.size else float("nan")


def joint_errors_mm(
    rot_local_pred: np.ndarray, rot_local_true: np.ndarray, shape: BodyShape | np.ndarray
) -> np.ndarray:
    """(T, 24) position error (mm) of every joint, pelvis-aligned, both posed on the true `shape`."""
    pred, true = _check_pair(rot_local_pred, rot_local_true)
    pos_pred_m, _ = masked_fk(pred, shape)  # (T, 24, 3)
    pos_true_m, _ = masked_fk(true, shape)
    return np.linalg.norm(pos_pred_m - pos_true_m, axis=-1) * 1000.0


def jpe_mm(rot_local_pred: np.ndarray, rot_local_true: np.ndarray, shape: BodyShape | np.ndarray) -> float:
    """Mean joint position error (mm) over the 24 joints, pelvis-aligned, both posed on the true `shape`."""
    return _mean_or_nan(joint_errors_mm(rot_local_pred, rot_local_true, shape))


def per_joint_mm(joint_errors: np.ndarray) -> np.ndarray:
    """(24,) mean over the frames of `joint_errors_mm`'s (T, 24); NaN without frames."""
    errors = np.asarray(joint_errors, dtype=np.float64)
    return errors.mean(axis=0) if errors.shape[0] else np.full(errors.shape[1:], np.nan)


def contact_counts(contact_pred: np.ndarray, contact_true: np.ndarray) -> tuple[int, int, int]:
    """(true positives, false positives, false negatives) of (T, 2) bool foot-contact predictions."""
    pred = np.asarray(contact_pred, dtype=bool)
    true = np.asarray(contact_true, dtype=bool)
    if pred.shape != true.shape or pred.ndim != 2 or pred.shape[1] != 2:
        raise MetricInputError(f"contact shapes {pred.shape} (pred) and {true.shape} (true), expected (T, 2)")
    return int(np.sum(pred & true)), int(np.sum(pred & ~true)), int(np.sum(~pred & true))


def contact_scores(tp: int, fp: int, fn: int) -> tuple[float, float, float]:
    """(precision, recall, F1) from contact counts; NaN where a ratio has nothing to count."""
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else float("nan")
    return precision, recall, f1


def _global_angle_errors_deg(rot_local_pred: np.ndarray, rot_local_true: np.ndarray) -> np.ndarray:
    """(T, 24) geodesic angles between masked global rotations; bone lengths do not matter for them."""
    pred, true = _check_pair(rot_local_pred, rot_local_true)
    no_offsets_m = np.zeros((N_JOINTS, 3))
    _, rot_pred = masked_fk(pred, no_offsets_m)
    _, rot_true = masked_fk(true, no_offsets_m)
    return rotation_angle_deg(rot_pred, rot_true)


def angle_deg(rot_local_pred: np.ndarray, rot_local_true: np.ndarray) -> float:
    """Mean global rotation error (deg) over all 24 joints (after masking, so root-relative)."""
    return _mean_or_nan(_global_angle_errors_deg(rot_local_pred, rot_local_true))


def sip_deg(rot_local_pred: np.ndarray, rot_local_true: np.ndarray) -> float:
    """Mean global rotation error (deg) of the hips and shoulders (`SIP_JOINTS`)."""
    return _mean_or_nan(_global_angle_errors_deg(rot_local_pred, rot_local_true)[:, list(SIP_JOINTS)])


def te_cm(root_pos_pred_m: np.ndarray, root_pos_true_m: np.ndarray) -> float:
    """Mean absolute root translation error (cm); both (T, 3) in the same frame."""
    pred = np.asarray(root_pos_pred_m, dtype=np.float64)
    true = np.asarray(root_pos_true_m, dtype=np.float64)
    if pred.ndim != 2 or pred.shape[1] != 3 or pred.shape != true.shape:
        raise MetricInputError(
            f"root positions have shapes {pred.shape} (pred) and {true.shape} (true), expected two (T, 3)"
        )
    return _mean_or_nan(np.linalg.norm(pred - true, axis=-1)) * 100.0


def jerk_km_s3(pos_m: np.ndarray, fps: float) -> float:
    """Mean jerk magnitude (km/s^3) of (T, J, 3) positions sampled at `fps` (third forward difference)."""
    pos = np.asarray(pos_m, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise MetricInputError(f"pos_m has shape {pos.shape}, expected (T, J, 3)")
    if not fps > 0:
        raise MetricInputError(f"fps is {fps}, expected a positive frame rate")
    third_diff = pos[3:] - 3.0 * pos[2:-1] + 3.0 * pos[1:-2] - pos[:-3]  # (T-3, J, 3)
    return _mean_or_nan(np.linalg.norm(third_diff, axis=-1)) * fps**3 / 1000.0


def pose_jerk_km_s3(rot_local_pred: np.ndarray, shape: BodyShape | np.ndarray, fps: float) -> float:
    """`jerk_km_s3` of the predicted pose as the anchors compute it: masked FK, root fixed at the origin."""
    pos_m, _ = masked_fk(rot_local_pred, shape)
    return jerk_km_s3(pos_m, fps)


def fs_mm(pos_pred_world_m: np.ndarray, contact_true: np.ndarray) -> float:
    """Foot skating (mm): mean per-frame displacement of a predicted foot joint during true contact.

    `pos_pred_world_m` (T, 24, 3) are the predicted joints in a fixed (world) frame; `contact_true`
    (T, 2) bool says whether the left / right foot (`FOOT_JOINTS`) is in contact in the ground truth. A
    step t-1 -> t counts when the foot is in contact in both frames.
    """
    pos = np.asarray(pos_pred_world_m, dtype=np.float64)
    contact = np.asarray(contact_true, dtype=bool)
    if pos.ndim != 3 or pos.shape[1:] != (N_JOINTS, 3):
        raise MetricInputError(f"pos_pred_world_m has shape {pos.shape}, expected (T, {N_JOINTS}, 3)")
    if contact.shape != (pos.shape[0], 2):
        raise MetricInputError(f"contact_true has shape {contact.shape}, expected ({pos.shape[0]}, 2)")
    feet_m = pos[:, list(FOOT_JOINTS)]  # (T, 2, 3)
    step_m = np.linalg.norm(np.diff(feet_m, axis=0), axis=-1)  # (T-1, 2)
    both = contact[1:] & contact[:-1]  # (T-1, 2)
    return _mean_or_nan(step_m[both]) * 1000.0
