"""edge.fusion.encoding: shapes, ranges, determinism, and decode(targets) giving back the true pose."""

from __future__ import annotations

import numpy as np
import pytest

from edge.body.fk import forward_kinematics
from edge.body.keypoints import coco17_from_body, root_relative
from edge.body.rotations import matrix_to_6d, random_rotation
from edge.body.shape import MEAN_BODY
from edge.body.skeleton import COCO_TRUNK9
from edge.fusion import FusionError
from edge.fusion.encoding import (
    N_INPUT,
    N_OUTPUT,
    PE_VALUES,
    X_SLICES,
    Y_SLICES,
    FrameInputs,
    decode,
    encode,
    imu_rot_world_from_bone,
    normalise_root_relative,
    root_rotation_camera,
    targets,
)

FPS = 60.0


def _sequence(rng: np.random.Generator, n_frames: int = 20) -> dict[str, np.ndarray]:
    """A random but physically consistent sequence: pose, root path, keypoints seen by a camera."""
    rot_local = random_rotation(rng, n_frames * 24).reshape(n_frames, 24, 3, 3)
    root_pos_m = np.cumsum(rng.normal(0, 0.01, (n_frames, 3)), axis=0) + [0.0, 0.9, 0.0]
    shape = MEAN_BODY.scaled(rng.uniform(0.9, 1.1, 23))
    pos_m, rot_world = forward_kinematics(rot_local, shape, root_pos_m)
    rot_cw = random_rotation(rng, 1)[0]
    t_cw = np.array([0.0, 0.5, 4.0])
    kp_world = coco17_from_body(pos_m, rot_world)  # (T, 17, 3)
    p_c = kp_world @ rot_cw.T + t_cw
    joints = [0, 15, 18, 19, 4, 5]
    return {
        "rot_local": rot_local,
        "root_pos_m": root_pos_m,
        "bone_lengths_m": shape.bone_lengths_m,
        "rot_world": rot_world[:, joints],
        "acc": rng.normal(0, 5, (n_frames, 6, 3)),
        "rot_cw": rot_cw,
        "t_cw": t_cw,
        "p_c": p_c,
        "p_r": root_relative(p_c),
        "conf": rng.uniform(0.5, 1.0, (n_frames, 17)),
        "contact": rng.random((n_frames, 2)) > 0.5,
    }


def _inputs(s: dict[str, np.ndarray]) -> FrameInputs:
    return FrameInputs(
        s["rot_world"], s["acc"], s["rot_cw"], s["p_c"], s["p_r"], s["conf"], s["bone_lengths_m"]
    )


def test_layout_is_contiguous_and_sized() -> None:
    for slices, total in ((X_SLICES, N_INPUT), (Y_SLICES, N_OUTPUT)):
        stops = [0] + [s.stop for s in slices.values()]
        assert [s.start for s in slices.values()] == stops[:-1] and stops[-1] == total
    # The paper's input sizes: IENet 180, TransNet 9 x (8 x 3 + 1).
    assert X_SLICES["imu_acc"].stop == 180
    assert X_SLICES["trunk"].stop - X_SLICES["trunk"].start == 9 * (8 * 3 + 1)


def test_shapes_dtype_determinism_and_leading_dims() -> None:
    s = _sequence(np.random.default_rng(0))
    x = encode(_inputs(s))
    assert x.shape == (20, N_INPUT) and x.dtype == np.float32 and np.all(np.isfinite(x))
    np.testing.assert_array_equal(x, encode(_inputs(s)))
    frame = FrameInputs(
        *(a[3] for a in (s["rot_world"], s["acc"])),
        s["rot_cw"],
        s["p_c"][3],
        s["p_r"][3],
        s["conf"][3],
        s["bone_lengths_m"],
    )
    np.testing.assert_allclose(encode(frame), x[3], atol=1e-6)
    batch = FrameInputs(
        *(np.stack([a, a]) for a in (s["rot_world"], s["acc"])),
        s["rot_cw"],
        *(np.stack([a, a]) for a in (s["p_c"], s["p_r"], s["conf"])),
        s["bone_lengths_m"],
    )
    assert encode(batch).shape == (2, 20, N_INPUT)


def test_block_contents() -> None:
    s = _sequence(np.random.default_rng(1))
    s["conf"][:, 0] = 0.0  # the nose unseen
    x = encode(_inputs(s)).astype(np.float64)
    pe = x[:, X_SLICES["imu_acc"].start : X_SLICES["kp"].stop]
    assert np.all(np.abs(pe) <= 1.0 + 1e-6)
    # pelvis in the camera frame
    rot_root_cam = s["rot_cw"] @ s["rot_world"][:, 0]
    np.testing.assert_allclose(x[:, X_SLICES["imu_root_cam"]], matrix_to_6d(rot_root_cam), atol=1e-6)
    np.testing.assert_allclose(root_rotation_camera(_inputs(s)), rot_root_cam, atol=1e-12)
    # first relative rotation: head relative to pelvis
    rel = np.swapaxes(s["rot_world"][:, 0], -1, -2) @ s["rot_world"][:, 1]
    np.testing.assert_allclose(x[:, X_SLICES["imu_rot"]][:, :6], matrix_to_6d(rel), atol=1e-6)
    # trunk block: per keypoint 24 PE values then conf; the unseen nose is all zeros
    trunk = x[:, X_SLICES["trunk"]].reshape(20, 9, 3 * PE_VALUES + 1)
    np.testing.assert_allclose(trunk[..., -1], s["conf"][:, list(COCO_TRUNK9)], atol=1e-6)
    assert np.all(trunk[:, 0] == 0.0) and np.all(np.abs(trunk[:, 1:, :-1]).sum(-1) > 0)
    kp = x[:, X_SLICES["kp"]].reshape(20, 17, 3 * PE_VALUES + 1)
    np.testing.assert_allclose(kp[..., -1], s["conf"], atol=1e-6)
    # shape: the mean body and use_shape=False are zeros
    assert np.abs(x[:, X_SLICES["shape"]]).max() > 0.01
    mean = dict(s, bone_lengths_m=MEAN_BODY.bone_lengths_m)
    np.testing.assert_allclose(encode(_inputs(mean))[:, X_SLICES["shape"]], 0.0, atol=1e-6)
    assert np.all(encode(_inputs(s), use_shape=False)[:, X_SLICES["shape"]] == 0.0)


def test_root_relative_normalisation_per_axis() -> None:
    s = _sequence(np.random.default_rng(2))
    conf = s["conf"].copy()
    conf[:, 16] = 0.0
    u = normalise_root_relative(s["p_r"], conf)
    seen = u[:, :16]
    np.testing.assert_allclose(seen.min(axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(seen.max(axis=1), 1.0, atol=1e-12)
    assert np.all(u[:, 16] == 0.0)
    # nothing seen (camera dropout): all zeros, still finite
    assert np.all(normalise_root_relative(s["p_r"], np.zeros_like(conf)) == 0.0)


def test_decode_of_targets_gives_back_the_pose_and_root() -> None:
    s = _sequence(np.random.default_rng(3))
    y = targets(s["rot_local"], s["root_pos_m"], s["contact"], s["rot_cw"], s["t_cw"], FPS)
    assert y.shape == (20, N_OUTPUT) and y.dtype == np.float32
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
    rng = np.random.default_rng(4)
    mount = random_rotation(rng, 6)
    world_from_bone = random_rotation(rng, 6)
    np.testing.assert_allclose(
        imu_rot_world_from_bone(world_from_bone @ mount, mount), world_from_bone, atol=1e-12
    )
    s = _sequence(rng)
    with pytest.raises(FusionError, match="conf"):
        encode(
            dict_inputs := FrameInputs(
                s["rot_world"],
                s["acc"],
                s["rot_cw"],
                s["p_c"],
                s["p_r"],
                s["conf"][:, :9],
                s["bone_lengths_m"],
            )
        )
    del dict_inputs
    with pytest.raises(FusionError, match="N_OUTPUT|146"):
        decode(np.zeros((3, 10)))
