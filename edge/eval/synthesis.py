"""One recording's synthetic sensor inputs, made the same way for evaluation and for the training set.

`synthesize_session` takes a loaded `Motion` and gives the six IMU streams (edge.synth.imu), the stereo
keypoints of each requested condition (edge.synth.stereo) and the true foot contact labels
(edge.synth.contact). Randomness is derived from a global seed and a key (the file's relative path), so
a file gets the same inputs whatever else is in the run and in whatever order or process it is built:

- the IMU stream draws from `derived_rng(seed, key, "imu")`;
- the camera is placed once per file from `derived_rng(seed, key, "camera")`, and every condition's
  keypoints draw from the SAME `derived_rng(seed, key, "keypoints")`: the conditions of one file share
  the camera and the detector's noise draws, and differ only in what the condition itself changes.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field

import numpy as np

from edge.errors import SiposeError
from edge.mocap.retarget import Motion
from edge.synth.conditions import CONDITION_NAMES, parse_condition
from edge.synth.contact import DEFAULT_CONTACT_SETTINGS, foot_contact
from edge.synth.imu import MODES as IMU_MODES
from edge.synth.imu import ImuSeq, ImuSynthSettings, synthesize_imu
from edge.synth.stereo import (
    RIGS,
    DetectorSettings,
    PlacementSettings,
    StereoObs,
    place_camera,
    synthesize_keypoints,
)


class SynthesisSettingsError(SiposeError):
    """An unknown rig, IMU mode or condition was asked for."""


@dataclass(frozen=True)
class SynthSettings:
    """How sensors are synthesised: the stereo rig preset, the IMU mode and its error model."""

    rig: str = "oak-d"  # a key of edge.synth.stereo.RIGS
    imu_mode: str = "model"  # "model" (error model) or "pod_sim" (the firmware's fusion)
    imu: ImuSynthSettings = field(default_factory=ImuSynthSettings)

    def __post_init__(self) -> None:
        if self.rig not in RIGS:
            raise SynthesisSettingsError(f"rig {self.rig!r} unknown; expected one of {', '.join(RIGS)}")
        if self.imu_mode not in IMU_MODES:
            raise SynthesisSettingsError(f"IMU mode {self.imu_mode!r} unknown; expected one of {IMU_MODES}")

    def as_json(self) -> dict[str, object]:
        """A JSON-able description (for reports and config hashes), with the synthesis defaults used.

        The detector, placement and contact settings are those modules' defaults; they are listed so
        that a change of a default changes a training set's config hash and so rebuilds it.
        """
        return {
            "rig": self.rig,
            "rig_params": _jsonable(dataclasses.asdict(RIGS[self.rig])),
            "imu_mode": self.imu_mode,
            "imu": _jsonable(dataclasses.asdict(self.imu)),
            "detector": _jsonable(dataclasses.asdict(DetectorSettings())),
            "placement": _jsonable(dataclasses.asdict(PlacementSettings())),
            "contact": _jsonable(dataclasses.asdict(DEFAULT_CONTACT_SETTINGS)),
        }


def _jsonable(value: object) -> object:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return repr(value)  # JSON has no inf / nan
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return repr(value)


def check_conditions(conditions: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The conditions as a tuple, each checked against edge.synth.conditions."""
    if not conditions:
        raise SynthesisSettingsError("no condition given; expected some of " + ", ".join(CONDITION_NAMES))
    return tuple(parse_condition(name).value for name in conditions)


def derived_rng(seed: int, *keys: str) -> np.random.Generator:
    """A generator that depends only on `seed` and the string `keys` (stable across runs and processes)."""
    digest = hashlib.sha256("\x1f".join(keys).encode()).digest()
    words = [int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4)]
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, *words]))


@dataclass(frozen=True)
class Session:
    """The synthesised inputs of one motion; `keypoints` is keyed by condition name."""

    motion: Motion
    imu: ImuSeq
    keypoints: dict[str, StereoObs]
    contact: np.ndarray  # (T, 2) bool, left / right foot, from the true motion


def truncate_motion(motion: Motion, n_frames: int) -> Motion:
    """The first `n_frames` frames of `motion` (every per-frame field sliced; others unchanged)."""
    total = motion.rot_local.shape[0]
    if n_frames >= total:
        return motion
    changes = {}
    for f in dataclasses.fields(motion):
        value = getattr(motion, f.name)
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == total:
            changes[f.name] = value[:n_frames]
    return dataclasses.replace(motion, **changes)


def synthesize_session(
    motion: Motion, conditions: tuple[str, ...], seed: int, key: str, settings: SynthSettings
) -> Session:
    """IMU, keypoints per condition and contact labels for `motion`; deterministic in (seed, key)."""
    conditions = check_conditions(conditions)
    imu = synthesize_imu(motion, derived_rng(seed, key, "imu"), settings.imu, mode=settings.imu_mode)
    rig = RIGS[settings.rig]
    camera = place_camera(derived_rng(seed, key, "camera"), motion.pos_world_m)
    keypoints = {
        cond: synthesize_keypoints(motion, rig, derived_rng(seed, key, "keypoints"), cond, camera=camera)
        for cond in conditions
    }
    contact = foot_contact(motion.pos_world_m, motion.fps)
    return Session(motion=motion, imu=imu, keypoints=keypoints, contact=contact)
