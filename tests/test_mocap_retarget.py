"""Loading real mocap onto the 24-joint body: every conversion, units, fps, T-pose frame, name maps.

The retargeting error (body-model FK of rot_local + shape + root against the BVH's own FK of the
mapped joints, at the source rate) is measured per conversion on one real file each.
"""

from __future__ import annotations

import numpy as np
import pytest

from edge.body.fk import forward_kinematics
from edge.body.skeleton import JOINT_INDEX, JOINT_NAMES
from edge.mocap.bvh import read_bvh, read_text
from edge.mocap.joint_map import (
    CMU_UNIT_M,
    CONVERSIONS,
    UNIT_M,
    JointMapError,
    detect_conversion,
    map_joints,
    normalize_name,
)
from edge.mocap.retarget import is_tpose, load_motion, retarget
from edge.paths import shared_data_dir

MOCAP = shared_data_dir() / "mocap"

# One small file per conversion folder: (path, conversion, own shape, fps of the capture).
FILES = {
    "cmu_mb": ("cmu_mb/08/08_01.bvh", "cgspeed_mb", True, 120.0),
    "cmu_daz": ("cmu_daz/13/13_11.bvh", "cgspeed_daz", False, 120.0),
    "cmu_daz_acrnn": ("cmu_daz_acrnn/60/60_10.bvh.gz", "cgspeed_daz", False, 60.0),
    "cmu_daz_gpmat": ("cmu_daz_gpmat/10/10_03.bvh.gz", "cgspeed_daz", False, 120.0),
    "cmu_amc2bvh": ("cmu_amc2bvh/16/16_01.bvh", "cmu_asf", True, 120.0),
    "cmu_asfamc": ("cmu_asfamc/16/16_21.bvh.gz", "cmu_asf", True, 120.0),
}
# Measured mean / max retargeting error on those files (cm): see the report; bounds with headroom.
MAX_MEAN_ERROR_M = 0.03
MAX_ERROR_M = 0.08


@pytest.fixture(scope="module")
def motions():
    return {folder: load_motion(MOCAP / rel) for folder, (rel, *_rest) in FILES.items()}


def test_every_conversion_folder_is_covered() -> None:
    folders = {p.name for p in MOCAP.iterdir() if p.is_dir()}
    assert folders - {"reactidle"} <= set(FILES), folders


@pytest.mark.parametrize("folder", sorted(FILES))
def test_loads_with_plausible_units_and_rate(motions, folder: str) -> None:
    rel, conversion, own, fps = FILES[folder]
    motion = motions[folder]
    assert motion.source == conversion and motion.shape_is_subjects_own is own
    assert motion.fps == 60.0 and motion.fps_source == fps
    assert motion.rot_local.shape == (motion.n_frames, 24, 3, 3) and motion.root_pos_m.shape == (
        motion.n_frames,
        3,
    )
    lengths = motion.shape.bone_lengths_m
    thigh, shank = lengths[JOINT_INDEX["L_Knee"] - 1], lengths[JOINT_INDEX["L_Ankle"] - 1]
    assert 0.35 < thigh < 0.5 and 0.35 < shank < 0.5, (thigh, shank)
    # Joint-to-joint height (head joint to foot joint); stature adds about 0.2 m (skull, sole).
    assert 1.25 < motion.shape.height_m() < 1.8, motion.shape.height_m()
    pos = motion.pos_world_m
    feet_y = pos[:, [7, 8, 10, 11], 1]
    assert -0.1 < feet_y.min() < 0.1, feet_y.min()  # feet on a floor at y = 0
    standing = np.median(pos[:, JOINT_INDEX["Head"], 1] - feet_y.min(axis=1))
    assert 1.2 < standing < 1.9, standing
    # The body faces +Z with left = +X: the left hip is at +X in the pelvis frame.
    rel_hip = np.einsum("tji,tj->ti", motion.rot_world_from_joint[:, 0], pos[:, 1] - pos[:, 0])
    assert np.median(rel_hip[:, 0]) > 0.05


@pytest.mark.parametrize("folder", sorted(FILES))
def test_retargeting_error_is_small(folder: str) -> None:
    rel, conversion, *_ = FILES[folder]
    bvh = read_bvh(MOCAP / rel)
    result = retarget(bvh, map_joints(bvh.names, conversion), UNIT_M[conversion])
    error_m = result.joint_error_m()  # (T, 24)
    assert error_m.mean() < MAX_MEAN_ERROR_M, error_m.mean()
    assert error_m.max() < MAX_ERROR_M, (error_m.max(), JOINT_NAMES[int(np.argmax(error_m.max(axis=0)))])
    # The IMU sites' segments carry the BVH's own rotation: their child bones point where the BVH's do.
    pos_m, _ = forward_kinematics(result.rot_local, result.shape, result.root_pos_m)
    for joint, child in ((18, 20), (4, 7)):
        np.testing.assert_allclose(
            pos_m[:, child] - pos_m[:, joint],
            result.target_pos_m[:, child] - result.target_pos_m[:, joint],
            atol=1e-6,
        )


def test_retargeting_is_exact_on_a_skeleton_shaped_like_the_template() -> None:
    # Error comes only from the rest fit and folded joints: a zero-motion rest frame of the file is exact
    # for the joints below single-child chains (knee, ankle relative to hip).
    bvh = read_bvh(MOCAP / FILES["cmu_asfamc"][0])
    result = retarget(bvh, map_joints(bvh.names), CMU_UNIT_M)
    pos_m, _ = forward_kinematics(result.rot_local, result.shape, result.root_pos_m)
    leg = pos_m[:, 7] - pos_m[:, 1]
    np.testing.assert_allclose(leg, result.target_pos_m[:, 7] - result.target_pos_m[:, 1], atol=1e-9)


def test_tpose_frame0_dropped_only_for_cgspeed() -> None:
    rel = FILES["cmu_mb"][0]
    bvh = read_bvh(MOCAP / rel)
    result = retarget(bvh, map_joints(bvh.names), CMU_UNIT_M)
    assert is_tpose(result.rot_local[0]) and not is_tpose(result.rot_local[1])
    motion = load_motion(MOCAP / rel)  # 120 fps: frames 1..N-1 -> (N - 2) / 2 + 1 at 60 Hz
    assert motion.n_frames == (bvh.n_frames - 2) // 2 + 1
    np.testing.assert_allclose(motion.rot_local[0], result.rot_local[1], atol=1e-9)
    # ASF conversions have no T-pose frame: frame 0 is kept.
    rel = FILES["cmu_amc2bvh"][0]
    bvh = read_bvh(MOCAP / rel)
    assert load_motion(MOCAP / rel).n_frames == (bvh.n_frames - 1) // 2 + 1


def test_manifest_fps_wins_and_override_applies() -> None:
    rel = MOCAP / FILES["cmu_amc2bvh"][0]
    assert read_bvh(rel).frame_time_s == pytest.approx(1 / 30, rel=1e-3)  # the header is wrong
    assert load_motion(rel).fps_source == 120.0
    slow = load_motion(rel, fps_override=30.0)
    assert slow.fps_source == 30.0 and slow.n_frames == 2 * (read_bvh(rel).n_frames - 1) + 1
    salsa = load_motion(MOCAP / FILES["cmu_daz_acrnn"][0])
    assert (
        salsa.fps_source == 60.0
        and salsa.n_frames == read_bvh(MOCAP / FILES["cmu_daz_acrnn"][0]).n_frames - 1
    )


def test_free_fall_in_a_jump_at_the_manifest_rate() -> None:
    # cmu_amc2bvh/16_01 is a jump captured at 120 fps (its header says 30): in flight the pelvis falls at g.
    motion = load_motion(MOCAP / "cmu_amc2bvh/16/16_01.bvh")
    feet_y = motion.pos_world_m[:, [7, 8, 10, 11], 1].min(axis=1)
    flight = np.flatnonzero(feet_y > feet_y.min() + 0.12)
    assert flight.size >= 8, flight.size  # >= 0.13 s airborne
    t_s = flight / motion.fps
    acc = 2.0 * np.polyfit(t_s, motion.root_pos_m[flight, 1], 2)[0]
    assert -11.5 < acc < -8.3, acc


def test_unknown_joint_names_give_a_clear_error(tmp_path) -> None:
    text = read_text(MOCAP / FILES["cmu_asfamc"][0])
    bvh = read_bvh(MOCAP / FILES["cmu_asfamc"][0])
    for k, name in enumerate(bvh.names):
        text = text.replace(f"JOINT {name}\n", f"JOINT Bone{k:02d}\n").replace(
            f"ROOT {name}\n", "ROOT Bone00\n"
        )
    path = tmp_path / "unknown.bvh"
    path.write_text(text)
    with pytest.raises(JointMapError) as info:
        load_motion(path)
    message = str(info.value)
    assert "Pelvis" in message and "L_Knee" in message and "Bone03" in message, message


# CMU ASF names -> Mixamo-style names with a namespace (joints with no alias keep odd names and are ignored).
MIXAMO = {
    "hip": "Hips", "lfemur": "LeftUpLeg", "ltibia": "LeftLeg", "lfoot": "LeftFoot", "ltoes": "LeftToeBase",
    "rfemur": "RightUpLeg", "rtibia": "RightLeg", "rfoot": "RightFoot", "rtoes": "RightToeBase",
    "upperback": "Spine", "thorax": "Spine1", "lowerneck": "Spine2", "upperneck": "Neck", "head": "Head",
    "lclavicle": "LeftShoulder", "lhumerus": "LeftArm", "lradius": "LeftForeArm", "lwrist": "LeftHand",
    "lhand": "LeftHandMiddle1", "rclavicle": "RightShoulder", "rhumerus": "RightArm",
    "rradius": "RightForeArm", "rwrist": "RightHand", "rhand": "RightHandMiddle1", "lowerback": "BackTwist",
    "lhipjoint": "LPelvisX",
    "rhipjoint": "RPelvisX", "lfingers": "LFingerX", "lthumb": "LThumbX", "rfingers": "RFingerX",
    "rthumb": "RThumbX",
}  # fmt: skip


def test_renamed_joints_load_through_the_alias_table(tmp_path) -> None:
    source = MOCAP / FILES["cmu_asfamc"][0]
    text = read_text(source)
    for old, new in MIXAMO.items():
        for keyword in ("ROOT", "JOINT"):
            text = text.replace(f"{keyword} {old}\n", f"{keyword} mixamorig:{new}\n")
    path = tmp_path / "renamed.bvh"
    path.write_text(text)
    assert detect_conversion(read_bvh(path).names) is None
    renamed = load_motion(path, fps_override=120.0)
    original = load_motion(source)
    assert renamed.source == "generic" and renamed.unmapped_joints == []
    np.testing.assert_allclose(renamed.shape.bone_lengths_m, original.shape.bone_lengths_m, atol=1e-9)
    np.testing.assert_allclose(renamed.rot_local, original.rot_local, atol=1e-9)
    np.testing.assert_allclose(renamed.root_pos_m, original.root_pos_m, atol=1e-9)


def test_name_normalisation_and_tables() -> None:
    assert normalize_name("mixamorig:LeftUpLeg") == "leftupleg"
    assert normalize_name("Armature|upper_arm.L") == "upperarml"
    for conversion, table in CONVERSIONS.items():
        assert tuple(table) == JOINT_NAMES, conversion
    daz = map_joints(read_bvh(MOCAP / FILES["cmu_daz"][0]).names)
    assert daz.conversion == "cgspeed_daz" and daz.unmapped == ["L_Foot", "R_Foot"]


def test_axes_are_fixed_for_a_z_up_file(tmp_path) -> None:
    # The same file with Y and Z swapped in every OFFSET and position (a Z-up, left-handed-free rotation of
    # axes: x -> x, y -> z, z -> -y) must load to the same motion.
    source = MOCAP / FILES["cmu_amc2bvh"][0]
    bvh = read_bvh(source)
    lines = read_text(source).split("\n")
    out = []
    for line in lines:
        tokens = line.split()
        if tokens[:1] == ["OFFSET"]:
            x, y, z = map(float, tokens[1:])
            line = f"OFFSET {x} {-z} {y}"
        out.append(line)
    motion_start = out.index("MOTION") + 3
    rows = bvh.motion.copy()
    # Root position channels and rotations: conjugate by the axis change A (z_up = A @ y_up).
    from scipy.spatial.transform import Rotation

    axes = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    rows[:, :3] = rows[:, :3] @ axes.T
    for joint in bvh.joints:
        cols = slice(
            joint.channel_start + (3 if len(joint.channels) == 6 else 0),
            joint.channel_start + len(joint.channels),
        )
        rot = Rotation.from_euler("ZYX", rows[:, cols], degrees=True).as_matrix()
        rows[:, cols] = Rotation.from_matrix(axes @ rot @ axes.T).as_euler("ZYX", degrees=True)
    out[motion_start:] = [" ".join(f"{v:.9f}" for v in row) for row in rows]
    path = tmp_path / "zup.bvh"
    path.write_text("\n".join(out) + "\n")
    turned = load_motion(path, fps_override=120.0, conversion="cmu_asf")
    original = load_motion(source)
    np.testing.assert_allclose(turned.pos_world_m, original.pos_world_m, atol=1e-6)
