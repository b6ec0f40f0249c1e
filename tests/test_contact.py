"""Foot-contact labels: a foot at rest against a moving one, the threshold, flicker removal, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from edge.body.skeleton import FOOT_JOINTS, N_JOINTS
from edge.paths import shared_data_dir
from edge.synth.contact import (
    CONTACT_SPEED_THRESHOLD_MPS,
    ContactError,
    ContactSettings,
    foot_contact,
    foot_speed_mps,
)

FPS = 60.0
LEFT, RIGHT = FOOT_JOINTS


def _feet(left_m: np.ndarray, right_m: np.ndarray) -> np.ndarray:
    pos = np.zeros((left_m.shape[0], N_JOINTS, 3))
    pos[:, LEFT], pos[:, RIGHT] = left_m, right_m
    return pos


def _path(speed_mps: np.ndarray) -> np.ndarray:
    """A foot moving along +Z at the given per-frame speeds (T,) -> positions (T, 3)."""
    z = np.concatenate([[0.0], np.cumsum(speed_mps[1:] / FPS)])
    return np.stack([np.full_like(z, 0.1), np.full_like(z, 0.05), z], -1)


def test_foot_at_rest_is_in_contact_and_a_moving_foot_is_not() -> None:
    speed = np.concatenate([np.zeros(60), np.full(60, 1.0), np.zeros(60)])  # still, a 1 m/s step, still
    contact = foot_contact(_feet(_path(speed), _path(np.full(180, 0.5))), FPS)
    assert contact.shape == (180, 2) and contact.dtype == bool
    left = contact[:, 0]
    assert left[:58].all() and left[63:118].sum() == 0 and left[122:].all()
    assert not contact[:, 1].any()  # the right foot glides at 0.5 m/s the whole time


def test_threshold_is_on_speed_and_independent_of_the_frame_rate() -> None:
    for fps in (30.0, 60.0, 120.0):
        t = np.arange(int(fps * 2)) / fps
        slow = np.stack([np.zeros_like(t), np.zeros_like(t), 0.2 * t], -1)
        fast = np.stack([0.3 * t, np.zeros_like(t), np.zeros_like(t)], -1)
        contact = foot_contact(_feet(slow, fast), fps)
        assert contact[:, 0].all() and not contact[:, 1].any()
    np.testing.assert_allclose(
        foot_speed_mps(_feet(slow, fast), 120.0), np.tile([0.2, 0.3], (240, 1)), atol=1e-9
    )
    assert CONTACT_SPEED_THRESHOLD_MPS == 0.25


def test_majority_vote_removes_single_frame_flicker() -> None:
    left = np.zeros((120, 3))
    left[60] = [0.0, 0.0, 0.01]  # one frame of jitter: 0.3 m/s on the frames either side of it
    pos = _feet(left, left)
    raw = foot_contact(pos, FPS, ContactSettings(smoothing_frames=1))
    assert raw[:, 0].tolist().count(False) == 2 and not raw[59, 0] and not raw[61, 0]
    smoothed = foot_contact(pos, FPS, ContactSettings(smoothing_frames=7))
    assert smoothed[:, 0].all()


def test_bad_input_is_refused_by_name() -> None:
    with pytest.raises(ContactError, match=r"pos_world_m has shape \(10, 23, 3\)"):
        foot_contact(np.zeros((10, 23, 3)), FPS)
    with pytest.raises(ContactError, match="fps = 0"):
        foot_contact(np.zeros((10, N_JOINTS, 3)), 0.0)
    with pytest.raises(ContactError, match="smoothing_frames = 4"):
        ContactSettings(smoothing_frames=4)
    assert foot_contact(np.zeros((1, N_JOINTS, 3)), FPS).tolist() == [[True, True]]


def test_real_walk_alternates_feet_with_double_support() -> None:
    from edge.mocap.retarget import load_motion

    motion = load_motion(shared_data_dir() / "mocap" / "cmu_asfamc" / "16" / "16_16.bvh.gz")  # 4.2 s walk
    contact = foot_contact(motion.pos_world_m, motion.fps)
    fraction = contact.mean(axis=0)
    assert ((fraction > 0.3) & (fraction < 0.7)).all(), fraction  # stance is about half of a gait cycle
    assert contact.any(axis=1).mean() > 0.85  # walking has no flight phase
    onsets = np.count_nonzero(np.diff(contact.astype(int), axis=0) == 1, axis=0)
    assert (onsets >= 2).all(), onsets  # about one step per foot per second
    # A still stance foot moves less than 0.25 m/s / fps per frame; a swinging one far more.
    step_m = np.linalg.norm(np.diff(motion.pos_world_m[:, list(FOOT_JOINTS)], axis=0), axis=-1)
    assert np.median(step_m[contact[1:]]) < 0.25 / motion.fps
    assert np.median(step_m[~contact[1:]]) > 0.25 / motion.fps
