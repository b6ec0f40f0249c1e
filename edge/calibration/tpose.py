"""Detect a held T-pose from the lifted 3D keypoints alone, one frame at a time (a headless appliance's cue).

`TPoseDetector.update(t_s, p_c_m, conf)` returns a `TPoseStatus`: no person, not a T-pose (and why),
holding for X s, or ready once the pose has been held for `hold_s`. The caller then calibrates from the
window [hold_start_s, t_s].

Per-frame test (`tpose_violation`), on keypoints smoothed in time: a per-keypoint sliding median over
`smoothing_window_s` (per-frame stereo depth noise is 10-20 cm at 3-4 m, far more than the angles below
tolerate, while a held pose does not change; a median also ignores the odd mismatched keypoint, which
would linger in a moving average). A limb keypoint seen in under half the window's frames is lost.
Everything is measured against the body's own axes, so the camera's unknown pitch only enters the
upright test:

- upright: the trunk axis (hip centre -> shoulder centre) within `max_trunk_tilt_deg` of the camera's
  up (-y); the tolerance covers a camera tilted down at the subject;
- arms: shoulder -> wrist within `max_arm_deg` of the outward shoulder line, elbows bent at most
  `max_limb_bend_deg`;
- legs: hip -> ankle within `max_leg_deg` of the downward trunk axis, knees bent at most `max_limb_bend_deg`.

Held: the pose passes every frame (a failure shorter than `grace_s` is taken for noise), frames come at
most `max_gap_s` apart, and the mean of the twelve limb and trunk keypoints stays within `max_drift_m`
of where it was when the hold began. The defaults were set on the synthetic OAK-D (edge.synth.stereo):
at 2.5-4 m a held T-pose is ready 3.0-3.3 s after it starts; at 5 m the depth noise (about 27 cm per
frame) bends the smoothed elbows past 45 deg and the hold keeps restarting, so calibrate within 4 m.
The shoulder -> wrist line is the arms' robust test; the short forearm's bend the noisiest.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np

from edge.body.skeleton import COCO17_INDEX
from edge.calibration import CalibrationError

_I = COCO17_INDEX
BODY_KEYPOINTS: tuple[int, ...] = tuple(
    _I[f"{side}_{part}"]
    for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
    for side in ("left", "right")
)
CAMERA_UP = np.array([0.0, -1.0, 0.0])  # OpenCV camera frame: y down


@dataclass(frozen=True)
class TPoseSettings:
    """Tolerances of the detector; `DEFAULT_TPOSE_SETTINGS` is the documented default."""

    hold_s: float = 3.0  # DESIGN.md: "a T-pose held for about 3 s"
    smoothing_window_s: float = 0.8  # the sliding median's length
    min_conf: float = 0.3  # a limb keypoint below this is "not seen"
    max_trunk_tilt_deg: float = 25.0
    max_arm_deg: float = 30.0
    max_leg_deg: float = 25.0
    max_limb_bend_deg: float = 45.0  # the short forearm's bend is the noisiest angle: loose
    max_drift_m: float = 0.08
    max_gap_s: float = 0.25
    grace_s: float = 0.25  # a violation shorter than this does not end a hold (noise spikes)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise CalibrationError(f"TPoseSettings.{f.name} = {value!r}, expected a number")
            if value <= 0:
                raise CalibrationError(f"TPoseSettings.{f.name} = {value!r}, expected > 0")


DEFAULT_TPOSE_SETTINGS = TPoseSettings()


class TPoseState(enum.Enum):
    NO_PERSON = "no_person"  # too few limb keypoints seen
    NOT_TPOSE = "not_tpose"
    HOLDING = "holding"
    READY = "ready"


@dataclass(frozen=True)
class TPoseStatus:
    state: TPoseState
    held_s: float  # 0 unless holding or ready
    hold_start_s: float | None  # time of the first frame of the current hold
    reason: str  # why not a T-pose (empty when holding or ready)

    def message(self, hold_s: float = DEFAULT_TPOSE_SETTINGS.hold_s) -> str:
        """One line for a status LED's log or a terminal."""
        if self.state is TPoseState.READY:
            return f"ready: T-pose held for {self.held_s:.1f} s"
        if self.state is TPoseState.HOLDING:
            return f"T-pose held for {self.held_s:.1f} s of {hold_s:.1f} s"
        return self.reason


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-9 or nb < 1e-9:
        return 180.0
    return math.degrees(math.acos(float(np.clip(a @ b / (na * nb), -1.0, 1.0))))


def tpose_angles_deg(p_m: np.ndarray) -> dict[str, float]:
    """The detector's angles (deg) of one frame of keypoints (17, 3) in the camera frame."""
    p = np.asarray(p_m, dtype=np.float64)
    hip_c = 0.5 * (p[_I["left_hip"]] + p[_I["right_hip"]])
    trunk = 0.5 * (p[_I["left_shoulder"]] + p[_I["right_shoulder"]]) - hip_c
    out = {"trunk_tilt": _angle_deg(trunk, CAMERA_UP)}
    for side, other in (("left", "right"), ("right", "left")):
        sh, el, wr = (p[_I[f"{side}_{k}"]] for k in ("shoulder", "elbow", "wrist"))
        hip, knee, ankle = (p[_I[f"{side}_{k}"]] for k in ("hip", "knee", "ankle"))
        outward = sh - p[_I[f"{other}_shoulder"]]
        out[f"{side}_arm"] = _angle_deg(wr - sh, outward)
        out[f"{side}_elbow_bend"] = _angle_deg(el - sh, wr - el)
        out[f"{side}_leg"] = _angle_deg(ankle - hip, -trunk)
        out[f"{side}_knee_bend"] = _angle_deg(knee - hip, ankle - knee)
    return out


def tpose_violation(p_m: np.ndarray, settings: TPoseSettings = DEFAULT_TPOSE_SETTINGS) -> str | None:
    """Why one frame of keypoints (17, 3) is not a T-pose, or None if it is."""
    a = tpose_angles_deg(p_m)
    s = settings
    if a["trunk_tilt"] > s.max_trunk_tilt_deg:
        return f"not upright: trunk {a['trunk_tilt']:.0f} deg off vertical (limit {s.max_trunk_tilt_deg:.0f})"
    for side in ("left", "right"):
        if a[f"{side}_arm"] > s.max_arm_deg:
            off = a[f"{side}_arm"]
            return f"{side} arm not straight out sideways: {off:.0f} deg off (limit {s.max_arm_deg:.0f})"
        if a[f"{side}_elbow_bend"] > s.max_limb_bend_deg:
            return f"{side} elbow bent {a[f'{side}_elbow_bend']:.0f} deg (limit {s.max_limb_bend_deg:.0f})"
        if a[f"{side}_leg"] > s.max_leg_deg:
            return f"{side} leg not straight down: {a[f'{side}_leg']:.0f} deg off (limit {s.max_leg_deg:.0f})"
        if a[f"{side}_knee_bend"] > s.max_limb_bend_deg:
            return f"{side} knee bent {a[f'{side}_knee_bend']:.0f} deg (limit {s.max_limb_bend_deg:.0f})"
    return None


class TPoseDetector:
    """Feed it every frame; it says how long a T-pose has been held. Not thread-safe; one per camera."""

    def __init__(self, settings: TPoseSettings = DEFAULT_TPOSE_SETTINGS) -> None:
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        self._t_s: deque[float] = deque()
        self._p_m: deque[np.ndarray] = deque()  # (17, 3) per frame, NaN where not seen
        self._last_t_s: float | None = None
        self._hold_start_s: float | None = None
        self._anchor_m: np.ndarray | None = None  # (3,) centroid at the hold's start
        self._violation_since_s: float | None = None

    def _not(self, state: TPoseState, reason: str) -> TPoseStatus:
        self._hold_start_s = None
        self._anchor_m = None
        return TPoseStatus(state, 0.0, None, reason)

    def _smoothed(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-keypoint median over the window (17, 3) and the number of frames it saw each in (17,)."""
        p = np.stack(self._p_m)  # (W, 17, 3)
        count = np.sum(np.isfinite(p[..., 0]), axis=0)  # (17,)
        # NaN-aware median by sorting (NaNs sort last): np.nanmedian takes ~10 ms a frame here.
        ordered = np.sort(p, axis=0)
        lo = np.maximum(count - 1, 0) // 2
        hi = np.maximum(count, 1) // 2
        pick = lambda i: np.take_along_axis(ordered, np.broadcast_to(i[None, :, None], (1, 17, 3)), axis=0)[0]  # noqa: E731
        median = 0.5 * (pick(lo) + pick(hi))
        return np.where(count[:, None] > 0, median, 0.0), count

    def update(self, t_s: float, p_c_m: np.ndarray, conf: np.ndarray) -> TPoseStatus:
        """One frame: time (s), lifted keypoints (17, 3) in the camera frame, confidences (17,)."""
        p = np.asarray(p_c_m, dtype=np.float64)
        c = np.asarray(conf, dtype=np.float64)
        if p.shape != (17, 3) or c.shape != (17,):
            raise CalibrationError(f"keypoints {p.shape} and conf {c.shape}, expected (17, 3) and (17,)")
        s = self.settings
        t_s = float(t_s)
        if self._last_t_s is not None and not (0 < t_s - self._last_t_s <= s.max_gap_s):
            self.reset()  # a gap or a clock step: start over rather than smooth across it
        self._last_t_s = t_s
        seen = (c >= s.min_conf) & np.all(np.isfinite(p), axis=1)  # (17,)
        self._t_s.append(t_s)
        self._p_m.append(np.where(seen[:, None], p, np.nan))
        while self._t_s[0] < t_s - s.smoothing_window_s:
            self._t_s.popleft()
            self._p_m.popleft()
        smooth_m, count = self._smoothed()
        body = list(BODY_KEYPOINTS)
        lost = count[body] < max(1, 0.5 * len(self._t_s))
        if np.any(lost):
            return self._not(TPoseState.NO_PERSON, f"{int(lost.sum())} of 12 limb keypoints not seen")
        why = tpose_violation(smooth_m, s)
        if why is not None:
            if self._violation_since_s is None:
                self._violation_since_s = t_s
            if self._hold_start_s is None or t_s - self._violation_since_s >= s.grace_s:
                return self._not(TPoseState.NOT_TPOSE, why)
        else:
            self._violation_since_s = None
        centroid = smooth_m[body].mean(axis=0)
        if self._hold_start_s is None or self._anchor_m is None:
            self._hold_start_s, self._anchor_m = t_s, centroid
        drift_m = float(np.linalg.norm(centroid - self._anchor_m))
        if drift_m > s.max_drift_m:
            self._hold_start_s, self._anchor_m = t_s, centroid
            return TPoseStatus(
                TPoseState.NOT_TPOSE, 0.0, None, f"moving: {100 * drift_m:.0f} cm since the hold began"
            )
        held_s = t_s - self._hold_start_s
        state = TPoseState.READY if held_s >= s.hold_s else TPoseState.HOLDING
        return TPoseStatus(state, held_s, self._hold_start_s, "")
