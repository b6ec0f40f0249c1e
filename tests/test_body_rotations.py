"""edge.body.rotations against scipy.spatial.transform.Rotation and hand-computed cases."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from edge.body import rotations as rt


def _wxyz(rot: Rotation) -> np.ndarray:
    q = rot.as_quat()  # scipy: x, y, z, w
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


@pytest.fixture
def rots() -> Rotation:
    rng = np.random.default_rng(7)
    extra = Rotation.from_rotvec(
        [[0, 0, 0], [1e-9, 0, 0], [np.pi, 0, 0], [0, np.pi - 1e-7, 0], [0, 0, -np.pi / 2]]
    )
    return Rotation.concatenate([Rotation.random(200, random_state=rng), extra])


def test_quat_to_matrix_matches_scipy(rots: Rotation) -> None:
    np.testing.assert_allclose(rt.quat_to_matrix(_wxyz(rots)), rots.as_matrix(), atol=1e-12)


def test_matrix_to_quat_matches_scipy_up_to_sign(rots: Rotation) -> None:
    q = rt.matrix_to_quat(rots.as_matrix())
    ref = _wxyz(rots)
    sign = np.sign(np.sum(q * ref, axis=-1, keepdims=True))
    np.testing.assert_allclose(q, sign * ref, atol=1e-9)
    assert np.all(q[:, 0] >= 0)


def test_quat_hand_case_90deg_about_z() -> None:
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(rt.quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_axis_angle_round_trip_and_scipy(rots: Rotation) -> None:
    rotvec = rots.as_rotvec()
    np.testing.assert_allclose(rt.axis_angle_to_matrix(rotvec), rots.as_matrix(), atol=1e-12)
    back = rt.matrix_to_axis_angle(rots.as_matrix())
    np.testing.assert_allclose(rt.axis_angle_to_matrix(back), rots.as_matrix(), atol=1e-9)
    assert np.all(np.linalg.norm(back, axis=-1) <= np.pi + 1e-12)
    regular = np.linalg.norm(rotvec, axis=-1) < np.pi - 1e-3  # away from the +-pi ambiguity
    np.testing.assert_allclose(back[regular], rotvec[regular], atol=1e-9)


def test_sixd_round_trip_and_gram_schmidt(rots: Rotation) -> None:
    mats = rots.as_matrix()
    sixd = rt.matrix_to_6d(mats)
    assert sixd.shape == (mats.shape[0], 6)
    np.testing.assert_allclose(sixd[:, :3], mats[:, :, 0])
    np.testing.assert_allclose(rt.sixd_to_matrix(sixd), mats, atol=1e-12)
    # A perturbed, unnormalised 6D vector still gives a proper rotation, first column along column 0.
    rng = np.random.default_rng(1)
    noisy = 3.0 * sixd + 0.1 * rng.standard_normal(sixd.shape)
    out = rt.sixd_to_matrix(noisy)
    np.testing.assert_allclose(
        out @ np.swapaxes(out, -1, -2), np.broadcast_to(np.eye(3), out.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        out[:, :, 0], noisy[:, :3] / np.linalg.norm(noisy[:, :3], axis=1, keepdims=True)
    )


@pytest.mark.parametrize("order", ["ZYX", "ZXY", "XYZ", "YXZ", "YZX", "XZY", "ZXZ"])
def test_euler_intrinsic_matches_scipy(order: str) -> None:
    rng = np.random.default_rng(3)
    angles = rng.uniform(-np.pi, np.pi, (50, 3))
    ref = Rotation.from_euler(order, angles).as_matrix()  # upper case: intrinsic
    np.testing.assert_allclose(rt.euler_to_matrix(angles, order), ref, atol=1e-12)


def test_euler_is_product_in_listed_order() -> None:
    # BVH channels "Zrotation Yrotation Xrotation" with values (z, y, x): R = Rz(z) Ry(y) Rx(x).
    z, y, x = 0.3, -0.7, 1.1
    rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
    np.testing.assert_allclose(rt.euler_to_matrix(np.array([z, y, x]), "ZYX"), rz @ ry @ rx, atol=1e-15)


def test_euler_rejects_bad_order() -> None:
    with pytest.raises(rt.RotationError, match="ZZX"):
        rt.euler_to_matrix(np.zeros(3), "ZZX")
    with pytest.raises(rt.RotationError, match="expected"):
        rt.euler_to_matrix(np.zeros(3), "ABC")


def test_quat_mul_and_conj_match_scipy(rots: Rotation) -> None:
    a, b = rots[:100], rots[100:200]
    prod = rt.quat_mul(_wxyz(a), _wxyz(b))
    np.testing.assert_allclose(rt.quat_to_matrix(prod), (a * b).as_matrix(), atol=1e-12)
    ident = rt.quat_mul(_wxyz(a), rt.quat_conj(_wxyz(a)))
    np.testing.assert_allclose(ident, np.tile([1.0, 0, 0, 0], (100, 1)), atol=1e-12)


def test_rotation_angle_deg_geodesic(rots: Rotation) -> None:
    a, b = rots[:100], rots[100:200]
    ref = np.degrees((a.inv() * b).magnitude())
    np.testing.assert_allclose(rt.rotation_angle_deg(a.as_matrix(), b.as_matrix()), ref, atol=1e-9)
    # Tiny and near-180 angles stay accurate.
    eye = np.eye(3)
    tiny = Rotation.from_rotvec([1e-7, 0, 0]).as_matrix()
    assert rt.rotation_angle_deg(eye, tiny) == pytest.approx(np.degrees(1e-7), rel=1e-6)
    almost = Rotation.from_rotvec([0, 0, np.pi - 1e-6]).as_matrix()
    assert rt.rotation_angle_deg(eye, almost) == pytest.approx(180 - np.degrees(1e-6), abs=1e-7)


def test_random_rotation_proper_and_uniform() -> None:
    mats = rt.random_rotation(np.random.default_rng(0), 20000)
    np.testing.assert_allclose(np.linalg.det(mats), 1.0, atol=1e-12)
    # Uniform on SO(3): each column is uniform on the sphere, so its mean is ~0 and E[x^2] = 1/3.
    col = mats[:, :, 2]
    assert np.all(np.abs(col.mean(axis=0)) < 0.03)
    np.testing.assert_allclose((col**2).mean(axis=0), 1 / 3, atol=0.01)
    # The angle density of a uniform rotation is (1 - cos t)/pi: mean angle = pi/2 + 2/pi.
    angles = np.radians(rt.rotation_angle_deg(np.eye(3), mats))
    assert angles.mean() == pytest.approx(np.pi / 2 + 2 / np.pi, abs=0.02)


def test_shape_errors_name_the_shape() -> None:
    with pytest.raises(rt.RotationError, match=r"\(5, 3\)"):
        rt.quat_to_matrix(np.zeros((5, 3)))
    with pytest.raises(rt.RotationError, match="expected"):
        rt.sixd_to_matrix(np.zeros((4,)))
