"""BVH written by edge.mocap.bvh_write reloads through our own loader to the same joint positions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from edge.body.fk import forward_kinematics
from edge.mocap.bvh import read_bvh
from edge.mocap.bvh_write import BvhWriteError, BvhWriter, write_bvh
from edge.mocap.retarget import load_motion
from edge.paths import shared_data_dir

REAL_FILE = "cmu_asfamc/16/16_22.bvh.gz"


def test_real_motion_round_trips_to_the_same_joint_positions(tmp_path: Path) -> None:
    motion = load_motion(shared_data_dir() / "mocap" / REAL_FILE)
    out = write_bvh(tmp_path / "walk.bvh", motion.rot_local, motion.root_pos_m, motion.shape, motion.fps)
    again = load_motion(out)
    assert again.source == "sipose" and again.unmapped_joints == []
    assert again.n_frames == motion.n_frames and again.fps == motion.fps
    np.testing.assert_allclose(again.shape.bone_lengths_m, motion.shape.bone_lengths_m, atol=2e-6)
    # 6 decimals of degrees and metres: sub-millimetre agreement over the whole walk
    assert np.abs(again.pos_world_m - motion.pos_world_m).max() < 1e-4
    # the file's own FK (any BVH viewer's) gives the body model's joints too
    bvh = read_bvh(out)
    pos_file, _ = bvh.forward_kinematics()
    index = [bvh.index(name) for name in ("Pelvis", "L_Wrist", "R_Ankle", "Head")]
    truth, _ = forward_kinematics(motion.rot_local, motion.shape, motion.root_pos_m)
    assert np.abs(pos_file[:, index] - truth[:, [0, 20, 8, 15]]).max() < 1e-4


def test_streaming_writer_patches_the_frame_count(tmp_path: Path) -> None:
    motion = load_motion(shared_data_dir() / "mocap" / REAL_FILE)
    path = tmp_path / "stream.bvh"
    with BvhWriter(path, motion.shape, motion.fps) as writer:
        for t in range(25):
            writer.write(motion.rot_local[t], motion.root_pos_m[t])
    bvh = read_bvh(path)
    assert bvh.n_frames == 25
    assert bvh.frame_time_s == pytest.approx(1.0 / motion.fps, rel=1e-6)


def test_bad_motion_is_refused(tmp_path: Path) -> None:
    motion = load_motion(shared_data_dir() / "mocap" / REAL_FILE)
    rot = motion.rot_local[:5].copy()
    rot[2, 3] = np.nan
    with pytest.raises(BvhWriteError, match="non-finite"):
        write_bvh(tmp_path / "x.bvh", rot, motion.root_pos_m[:5], motion.shape, 60.0)
    with pytest.raises(BvhWriteError, match="shape"):
        write_bvh(tmp_path / "x.bvh", rot[:, :10], motion.root_pos_m[:5], motion.shape, 60.0)
