"""edge.fusion.encoding (version 2): layout, shapes, what each block holds, heading invariance, decode."""

from __future__ import annotations

import numpy as np
import pytest

from edge.body.fk import forward_kinematics
from edge.body.ik import keypoint_ik
from edge.body.keypoints import coco17_from_body, root_from_hips_m, root_relative
from edge.body.rotations import matrix_to_6d, random_rotation, rotation_about, sixd_to_matrix
from edge.body.shape import MEAN_BODY, BodyShape
from edge.body.skeleton import COCO17_INDEX, COCO_TRUNK9, IMU_JOINTS, IMU_SITE_ORDER, JOINT_INDEX
from edge.fusion import FusionError
from edge.fusion.encoding import (
    ACC_SCALE_MPS2,
    N_INPUT,
    N_OUTPUT,
    SHAPE_SCALE_M,
    T_CENTRE_M,
    T_HALF_RANGE_M,
    X_SLICES,
    Y_SLICES,
    FrameInputs,
    decode,
    encode,
    imu_rot_world_from_bone,
    root_measurement,
    root_rotation_camera,
    targets,
)

FPS = 60.0
N_FRAMES = 20
POD_JOINTS = [IMU_JOINTS[site] for site in IMU_SITE_ORDER]  # the joints the six pods sit on
# the blocks that describe the pose in the pelvis frame: neither the camera nor the heading may show in them
POSE_BLOCKS = ("imu_rot", "imu_up", "imu_acc", "kp", "kp_conf", "ik", "ik_seen", "shape")


def _sequence(rng: np.random.Generator, n_frames: int = N_FRAMES) -> dict[str, np.ndarray]:
    """A random but physically consistent sequence: pose, root path, keypoints seen by a camera."""
    rot_local = random_rotation(rng, n_frames * 24).reshape(n_frames, 24, 3, 3)
    root_pos_m = np.cumsum(rng.normal(0, 0.01, (n_frames, 3)), axis=0) + [0.0, 0.9, 0.0]
    shape = MEAN_BODY.scaled(rng.uniform(0.9, 1.1, 23))
    pos_m, rot_world = forward_kinematics(rot_local, shape, root_pos_m)
    rot_cw = random_rotation(rng, 1)[0]
    t_cw = np.array([0.0, 0.5, 4.0])
    kp_world_m = coco17_from_body(pos_m, rot_world)  # (T, 17, 3)
    p_c = kp_world_m @ rot_cw.T + t_cw
    return {
        "rot_local": rot_local,
        "root_pos_m": root_pos_m,
        "bone_lengths_m": shape.bone_lengths_m,
        "rot_world": rot_world[:, POD_JOINTS],
        "acc": rng.normal(0, 5, (n_frames, 6, 3)),
        "rot_cw": rot_cw,
        "t_cw": t_cw,
        "kp_world_m": kp_world_m,
        "p_c": p_c,
        "p_r": root_relative(p_c),
        "conf": rng.uniform(0.5, 1.0, (n_frames, 17)),
        "contact": rng.random((n_frames, 2)) > 0.5,
    }


def _inputs(s: dict[str, np.ndarray]) -> FrameInputs:
    return FrameInputs(
        s["rot_world"], s["acc"], s["rot_cw"], s["p_c"], s["p_r"], s["conf"], s["bone_lengths_m"]
    )


def _block(x: np.ndarray, name: str) -> np.ndarray:
    return x[..., X_SLICES[name]].astype(np.float64)


def test_layout_is_contiguous_and_sized() -> None:
    for slices, total in ((X_SLICES, N_INPUT), (Y_SLICES, N_OUTPUT)):
        stops = [0] + [s.stop for s in slices.values()]
        assert [s.start for s in slices.values()] == stops[:-1] and stops[-1] == total
    widths = {name: s.stop - s.start for name, s in X_SLICES.items()}
    assert widths == {
        "imu_rot": 5 * 6,
        "imu_up": 3,
        "imu_acc": 6 * 3,
        "cam_root": 6,
        "root_meas": 3 + 1,
        "kp": 17 * 3,
        "kp_conf": 17,
        "ik": 23 * 6,
        "ik_seen": 23,
        "shape": 23,
    }
    assert N_INPUT == 313 and N_OUTPUT == 23 * 6 + 3 + 3 + 2
    # the model's residual base reads y's rot6d from x's ik block: the two must be the same width
    assert Y_SLICES["rot6d"].stop - Y_SLICES["rot6d"].start == widths["ik"]


def test_shapes_dtype_determinism_and_leading_dims() -> None:
    s = _sequence(np.random.default_rng(0))
    x = encode(_inputs(s))
    assert x.shape == (N_FRAMES, N_INPUT) and x.dtype == np.float32 and np.all(np.isfinite(x))
    np.testing.assert_array_equal(x, encode(_inputs(s)))
    frame = FrameInputs(
        *(a[3] for a in (s["rot_world"], s["acc"])),
        s["rot_cw"],
        s["p_c"][3],
        s["p_r"][3],
        s["conf"][3],
        s["bone_lengths_m"],
    )
    assert encode(frame).shape == (N_INPUT,)
    np.testing.assert_allclose(encode(frame), x[3], atol=1e-6)
    batch = FrameInputs(
        *(np.stack([a, a]) for a in (s["rot_world"], s["acc"])),
        s["rot_cw"],
        *(np.stack([a, a]) for a in (s["p_c"], s["p_r"], s["conf"])),
        s["bone_lengths_m"],
    )
    xb = encode(batch)
    assert xb.shape == (2, N_FRAMES, N_INPUT)
    np.testing.assert_allclose(xb[1], x, atol=1e-6)
    # a camera dropout (nothing seen) still encodes to finite numbers
    dark = dict(s, conf=np.zeros_like(s["conf"]), p_c=np.zeros_like(s["p_c"]), p_r=np.zeros_like(s["p_r"]))
    assert np.all(np.isfinite(encode(_inputs(dark))))


def test_imu_blocks() -> None:
    s = _sequence(np.random.default_rng(1))
    x = encode(_inputs(s))
    rot_root = s["rot_world"][:, 0]  # world_from_pelvis
    rot_root_t = np.swapaxes(rot_root, -1, -2)
    # imu_rot: the five other pods relative to the pelvis, in IMU_SITE_ORDER
    rel = rot_root_t[:, None] @ s["rot_world"][:, 1:]
    np.testing.assert_allclose(_block(x, "imu_rot"), matrix_to_6d(rel).reshape(N_FRAMES, 30), atol=1e-6)
    # imu_up: the world's +Y seen from the pelvis (the tilt)
    np.testing.assert_allclose(_block(x, "imu_up"), rot_root_t[:, :, 1], atol=1e-6)
    # imu_acc: the pelvis's own acceleration, the others relative to it, all in the pelvis frame
    acc = s["acc"]
    want = np.concatenate([acc[:, :1], acc[:, 1:] - acc[:, :1]], axis=1)
    want = np.einsum("tji,tkj->tki", rot_root, want) / ACC_SCALE_MPS2
    np.testing.assert_allclose(_block(x, "imu_acc"), want.reshape(N_FRAMES, 18), atol=1e-6)
    # cam_root: the pelvis in the camera frame, the rotation decode puts at joint 0
    rot_cam_root = s["rot_cw"] @ rot_root
    np.testing.assert_allclose(_block(x, "cam_root"), matrix_to_6d(rot_cam_root), atol=1e-6)
    np.testing.assert_allclose(root_rotation_camera(_inputs(s)), rot_cam_root, atol=1e-12)


def test_root_measurement_block() -> None:
    s = _sequence(np.random.default_rng(2))
    shape = BodyShape(s["bone_lengths_m"])
    rot_cam_root = s["rot_cw"] @ s["rot_world"][:, 0]
    x = encode(_inputs(s))
    meas = _block(x, "root_meas")
    root_m, valid = root_from_hips_m(s["p_c"], s["conf"], rot_cam_root, shape)
    assert np.all(valid)
    np.testing.assert_allclose(meas[:, :3], (root_m - T_CENTRE_M) / T_HALF_RANGE_M, atol=1e-6)
    np.testing.assert_allclose(meas[:, 3], s["conf"][:, list(COCO_TRUNK9)].mean(-1), atol=1e-6)
    # on consistent data it IS the root: the true pelvis in the camera frame
    true_root_cam_m = s["root_pos_m"] @ s["rot_cw"].T + s["t_cw"]
    np.testing.assert_allclose(T_CENTRE_M + T_HALF_RANGE_M * meas[:, :3], true_root_cam_m, atol=1e-5)
    # root_measurement is the same function (the tracker's position measurement)
    root_fn_m, conf_fn = root_measurement(s["p_c"], s["conf"], rot_cam_root, shape)
    np.testing.assert_allclose(root_fn_m, root_m, atol=1e-12)
    np.testing.assert_allclose(conf_fn, meas[:, 3], atol=1e-6)

    # one hip unseen on frames 0-4: no measurement there (zeros, confidence 0), the others untouched
    s["conf"][:5, COCO17_INDEX["left_hip"]] = 0.0
    meas_drop = _block(encode(_inputs(s)), "root_meas")
    assert np.all(meas_drop[:5] == 0.0)
    np.testing.assert_allclose(meas_drop[5:, :3], meas[5:, :3], atol=1e-6)
    assert np.all(meas_drop[5:, 3] > 0.0)
    _, conf_fn = root_measurement(s["p_c"], s["conf"], rot_cam_root, shape)
    assert np.all(conf_fn[:5] == 0.0)


def test_keypoint_blocks() -> None:
    s = _sequence(np.random.default_rng(3))
    unseen = COCO17_INDEX["nose"]
    s["conf"][:, unseen] = 0.0
    x = encode(_inputs(s))
    rot_cam_root = s["rot_cw"] @ s["rot_world"][:, 0]
    # kp: R_camera_from_root^T p_R, the keypoints in the pelvis frame; zero where unseen
    want = np.einsum("tji,tkj->tki", rot_cam_root, s["p_r"])
    want[:, unseen] = 0.0
    kp = _block(x, "kp").reshape(N_FRAMES, 17, 3)
    np.testing.assert_allclose(kp, want, atol=1e-6)
    assert np.all(kp[:, unseen] == 0.0) and np.all(np.linalg.norm(kp[:, 5:], axis=-1) > 1e-3)
    np.testing.assert_allclose(_block(x, "kp_conf"), s["conf"], atol=1e-6)
    # metres, not a per-frame normalisation: the hips sit half the hip width from the origin
    left_hip, right_hip = COCO17_INDEX["left_hip"], COCO17_INDEX["right_hip"]
    hip_width_m = np.linalg.norm(s["p_r"][:, left_hip] - s["p_r"][:, right_hip], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(kp[:, left_hip], axis=-1), hip_width_m / 2, atol=1e-6)


def test_ik_blocks() -> None:
    s = _sequence(np.random.default_rng(4))
    shape = BodyShape(s["bone_lengths_m"])
    x = encode(_inputs(s))
    rot_cam_bone = s["rot_cw"] @ s["rot_world"]  # (T, 6, 3, 3) the pods in the camera frame
    local, seen = keypoint_ik(s["p_r"], s["conf"], rot_cam_bone, shape)
    ik = _block(x, "ik")
    np.testing.assert_allclose(ik, matrix_to_6d(local[:, 1:]).reshape(N_FRAMES, 138), atol=1e-6)
    np.testing.assert_array_equal(_block(x, "ik_seen"), seen[:, 1:].astype(np.float64))
    # everything seen: the camera shapes hips, knees, spine, collars, shoulders, elbows (not the rest)
    shaped = ["L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "Spine3", "L_Collar", "R_Collar"]
    shaped += ["L_Shoulder", "R_Shoulder", "L_Elbow", "R_Elbow"]
    want_seen = np.zeros(23)
    want_seen[[JOINT_INDEX[j] - 1 for j in shaped]] = 1.0
    assert np.all(_block(x, "ik_seen") == want_seen)
    # the IK pose is the geometry: its legs put hips, knees and ankles where the camera saw them
    rot_ik = np.empty((N_FRAMES, 24, 3, 3))
    rot_ik[:, 0] = rot_cam_bone[:, 0]
    rot_ik[:, 1:] = sixd_to_matrix(ik.reshape(N_FRAMES, 23, 6))
    pos_m, _ = forward_kinematics(rot_ik, shape)
    legs = {"left_hip": "L_Hip", "right_hip": "R_Hip", "left_knee": "L_Knee", "right_knee": "R_Knee"}
    legs |= {"left_ankle": "L_Ankle", "right_ankle": "R_Ankle"}
    hip_centre_m = 0.5 * (pos_m[:, JOINT_INDEX["L_Hip"]] + pos_m[:, JOINT_INDEX["R_Hip"]])
    for kp_name, joint in legs.items():
        got_m = pos_m[:, JOINT_INDEX[joint]] - hip_centre_m
        np.testing.assert_allclose(got_m, s["p_r"][:, COCO17_INDEX[kp_name]], atol=1e-4, err_msg=joint)

    # an unseen left knee: the thigh falls back to the lower-leg pod (a straight knee), not seen
    s["conf"][:, COCO17_INDEX["left_knee"]] = 0.0
    x_hidden = encode(_inputs(s))
    ik_seen = _block(x_hidden, "ik_seen")
    for joint, want in (("L_Hip", 0.0), ("L_Knee", 0.0), ("R_Hip", 1.0), ("R_Knee", 1.0)):
        assert np.all(ik_seen[:, JOINT_INDEX[joint] - 1] == want), joint
    knee_6d = _block(x_hidden, "ik").reshape(N_FRAMES, 23, 6)[:, JOINT_INDEX["L_Knee"] - 1]
    np.testing.assert_allclose(
        sixd_to_matrix(knee_6d), np.broadcast_to(np.eye(3), (N_FRAMES, 3, 3)), atol=1e-5
    )


def test_shape_block_and_use_shape_false() -> None:
    s = _sequence(np.random.default_rng(5))
    x = encode(_inputs(s))
    np.testing.assert_allclose(
        _block(x, "shape")[0], (s["bone_lengths_m"] - MEAN_BODY.bone_lengths_m) / SHAPE_SCALE_M, atol=1e-6
    )
    assert np.abs(_block(x, "shape")).max() > 0.01 and np.all(_block(x, "shape") == _block(x, "shape")[0])
    mean = dict(s, bone_lengths_m=MEAN_BODY.bone_lengths_m)
    x_mean = encode(_inputs(mean))
    np.testing.assert_allclose(_block(x_mean, "shape"), 0.0, atol=1e-6)
    # use_shape False: the mean body everywhere (the IK, the root), whatever the bone lengths say
    x_no = encode(_inputs(s), use_shape=False)
    assert np.all(_block(x_no, "shape") == 0.0)
    np.testing.assert_array_equal(x_no, x_mean)
    rot_cam_root = s["rot_cw"] @ s["rot_world"][:, 0]
    root_mean_m, _ = root_from_hips_m(s["p_c"], s["conf"], rot_cam_root, MEAN_BODY)
    np.testing.assert_allclose(
        _block(x_no, "root_meas")[:, :3], (root_mean_m - T_CENTRE_M) / T_HALF_RANGE_M, atol=1e-6
    )
    local_mean, _ = keypoint_ik(s["p_r"], s["conf"], s["rot_cw"] @ s["rot_world"], MEAN_BODY)
    ik_mean = matrix_to_6d(local_mean[:, 1:]).reshape(N_FRAMES, -1)
    np.testing.assert_allclose(_block(x_no, "ik"), ik_mean, atol=1e-6)
    # ... which is not the subject's: the ablation must not see the shape through the IK or the root
    assert np.abs(_block(x_no, "root_meas") - _block(x, "root_meas")).max() > 1e-4
    assert np.abs(_block(x_no, "ik") - _block(x, "ik")).max() > 1e-4


def _assert_pose_blocks_equal(x_a: np.ndarray, x_b: np.ndarray) -> None:
    for name in POSE_BLOCKS:
        np.testing.assert_allclose(_block(x_a, name), _block(x_b, name), atol=2e-5, err_msg=name)


def test_a_rotated_camera_gives_the_same_pose_blocks() -> None:
    rng = np.random.default_rng(6)
    s = _sequence(rng)
    s["conf"][:4, COCO17_INDEX["right_elbow"]] = 0.0  # some fallbacks too
    x = encode(_inputs(s))
    rot_c = random_rotation(rng, 1)[0]  # the camera turned and moved
    p_c = s["p_c"] @ rot_c.T + [0.3, -0.2, 1.0]
    moved = dict(s, rot_cw=rot_c @ s["rot_cw"], p_c=p_c, p_r=root_relative(p_c))
    x_moved = encode(_inputs(moved))
    _assert_pose_blocks_equal(x, x_moved)
    # the camera-frame blocks do change (the test would not notice a camera-blind encoding otherwise)
    assert np.abs(_block(x_moved, "cam_root") - _block(x, "cam_root")).max() > 0.1
    assert np.abs(_block(x_moved, "root_meas") - _block(x, "root_meas")).max() > 0.01


def test_a_body_turned_about_the_vertical_gives_the_same_pose_blocks() -> None:
    s = _sequence(np.random.default_rng(7))
    x = encode(_inputs(s))
    rot_y = rotation_about("Y", np.array(1.1))  # world +Y is up
    kp_world_m = s["kp_world_m"] @ rot_y.T + [0.5, 0.0, -0.4]
    p_c = kp_world_m @ s["rot_cw"].T + s["t_cw"]
    turned = dict(
        s,
        rot_world=rot_y @ s["rot_world"],
        acc=s["acc"] @ rot_y.T,
        p_c=p_c,
        p_r=root_relative(p_c),
    )
    x_turned = encode(_inputs(turned))
    _assert_pose_blocks_equal(x, x_turned)
    assert np.abs(_block(x_turned, "cam_root") - _block(x, "cam_root")).max() > 0.1
    # a tilt is not a heading: turning about a horizontal axis moves the up vector in the pelvis frame
    rot_x = rotation_about("X", np.array(0.4))
    tilted = dict(s, rot_world=rot_x @ s["rot_world"])
    assert np.abs(_block(encode(_inputs(tilted)), "imu_up") - _block(x, "imu_up")).max() > 0.1


def test_decode_of_targets_gives_back_the_pose_and_root() -> None:
    s = _sequence(np.random.default_rng(8))
    y = targets(s["rot_local"], s["root_pos_m"], s["contact"], s["rot_cw"], s["t_cw"], FPS)
    assert y.shape == (N_FRAMES, N_OUTPUT) and y.dtype == np.float32
    rot_camera_from_root = s["rot_cw"] @ s["rot_local"][:, 0]
    out = decode(y, rot_camera_from_root)
    np.testing.assert_allclose(out.rot_local[:, 1:], s["rot_local"][:, 1:], atol=1e-5)
    np.testing.assert_allclose(out.rot_local[:, 0], rot_camera_from_root, atol=1e-12)
    root_cam_m = s["root_pos_m"] @ s["rot_cw"].T + s["t_cw"]
    np.testing.assert_allclose(out.root_pos_camera_m, root_cam_m, atol=1e-5)
    vel = np.diff(root_cam_m, axis=0) * FPS
    np.testing.assert_allclose(out.root_vel_camera_mps[1:], vel, atol=1e-4)
    np.testing.assert_allclose(out.root_vel_camera_mps[0], vel[0], atol=1e-4)
    np.testing.assert_array_equal(y[:, Y_SLICES["contact_logit"]], s["contact"].astype(np.float32))
    assert np.all(decode(y).rot_local[:, 0] == np.eye(3))
    # y's root_pos and x's root measurement share one scaling (the model's residual base relies on it)
    x = encode(_inputs(s))
    np.testing.assert_allclose(x[:, X_SLICES["root_meas"]][:, :3], y[:, Y_SLICES["root_pos"]], atol=1e-5)
    # batch of sequences
    yb = targets(
        np.stack([s["rot_local"]] * 2),
        np.stack([s["root_pos_m"]] * 2),
        np.stack([s["contact"]] * 2),
        s["rot_cw"],
        s["t_cw"],
        FPS,
    )
    np.testing.assert_array_equal(yb[1], y)


def test_mounting_and_errors() -> None:
    rng = np.random.default_rng(9)
    mount = random_rotation(rng, 6)
    world_from_bone = random_rotation(rng, 6)
    np.testing.assert_allclose(
        imu_rot_world_from_bone(world_from_bone @ mount, mount), world_from_bone, atol=1e-12
    )
    s = _sequence(rng)
    with pytest.raises(FusionError, match="conf"):
        encode(_inputs(dict(s, conf=s["conf"][:, :9])))
    with pytest.raises(FusionError, match="imu_acc_world_mps2"):
        encode(_inputs(dict(s, acc=s["acc"][:, :5])))
    with pytest.raises(FusionError, match="p_r_m"):  # more leading dims than the pods have
        encode(_inputs(dict(s, p_r=np.stack([s["p_r"]] * 2))))
    # one shape per call: bone lengths that change over the frames are refused ...
    bones = np.tile(s["bone_lengths_m"], (N_FRAMES, 1))
    np.testing.assert_array_equal(encode(_inputs(dict(s, bone_lengths_m=bones))), encode(_inputs(s)))
    bones[7] *= 1.05
    with pytest.raises(FusionError, match="bone_lengths_m varies"):
        encode(_inputs(dict(s, bone_lengths_m=bones)))
    # ... unless the shape is not used at all (the mean body)
    np.testing.assert_array_equal(
        encode(_inputs(dict(s, bone_lengths_m=bones)), use_shape=False), encode(_inputs(s), use_shape=False)
    )
    with pytest.raises(FusionError, match="N_OUTPUT|146"):
        decode(np.zeros((3, 10)))
    with pytest.raises(FusionError, match="rot_local"):
        targets(s["rot_local"][:, :20], s["root_pos_m"], s["contact"], s["rot_cw"], s["t_cw"], FPS)


def test_mismatched_leading_dims_raise_a_fusion_error() -> None:
    s = _sequence(np.random.default_rng(10))
    with pytest.raises(FusionError):
        encode(_inputs(dict(s, p_c=s["p_c"][:-1])))  # 19 frames of keypoints, 20 of pods
