"""Rotation representations and conversions, vectorised over any leading batch shape (...).

Conventions (the whole project's): quaternions are (w, x, y, z); rotation matrices act on column
vectors, `rot_a_from_b @ v_b = v_a`; axis-angle is the rotation vector (axis * angle in rad); the 6D
representation (Zhou et al., CVPR 2019) is the first two COLUMNS of the matrix, concatenated
(`[R[:, 0], R[:, 1]]`, as TransPose/PIP store it).

Euler angles follow BVH: a joint's channels `Zrotation Yrotation Xrotation` mean
R = Rz(z) @ Ry(y) @ Rx(x), i.e. intrinsic rotations in the listed order (the first listed channel is
the outermost factor). `euler_to_matrix(angles, "ZYX")` takes the angles in that same listed order; it
equals scipy's `Rotation.from_euler("ZYX", angles)` (upper case = intrinsic).

Pure functions, float64, no I/O. Quaternion slerp lives in edge.pods.resample (`slerp_wxyz`).
"""

from __future__ import annotations

import numpy as np

from edge.errors import SiposeError


class RotationError(SiposeError):
    """A rotation input has the wrong shape or an unknown Euler order."""


_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def _check_last(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> None:
    if arr.shape[arr.ndim - len(shape) :] != shape:
        raise RotationError(f"{name} has shape {arr.shape}, expected (..., {', '.join(map(str, shape))})")


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (normalised here) -> (..., 3, 3) rotation matrices."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    _check_last("quat_wxyz", q, (4,))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rot = np.empty(q.shape[:-1] + (3, 3))
    rot[..., 0, 0] = 1 - 2 * (y * y + z * z)
    rot[..., 0, 1] = 2 * (x * y - w * z)
    rot[..., 0, 2] = 2 * (x * z + w * y)
    rot[..., 1, 0] = 2 * (x * y + w * z)
    rot[..., 1, 1] = 1 - 2 * (x * x + z * z)
    rot[..., 1, 2] = 2 * (y * z - w * x)
    rot[..., 2, 0] = 2 * (x * z - w * y)
    rot[..., 2, 1] = 2 * (y * z + w * x)
    rot[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return rot


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with w >= 0.

    Shepperd's method: take the square root of the largest of (w, x, y, z)^2 so that no branch divides
    by a near-zero number.
    """
    m = np.asarray(rot, dtype=np.float64)
    _check_last("rot", m, (3, 3))
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4 * (w^2, x^2, y^2, z^2)
    cand = np.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1
    )
    best = np.argmax(cand, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(cand, best[..., None], axis=-1)[..., 0], 1e-300))
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s21, s02, s10 = m[..., 2, 1] + m[..., 1, 2], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1]
    rows = [
        np.stack([s / 4, d21 / s, d02 / s, d10 / s], axis=-1),
        np.stack([d21 / s, s / 4, s10 / s, s02 / s], axis=-1),
        np.stack([d02 / s, s10 / s, s / 4, s21 / s], axis=-1),
        np.stack([d10 / s, s02 / s, s21 / s, s / 4], axis=-1),
    ]
    q = np.choose(best[..., None], rows)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def axis_angle_to_matrix(axis_angle_rad: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors (axis * angle, rad) -> (..., 3, 3), exact at angle 0 (Rodrigues)."""
    v = np.asarray(axis_angle_rad, dtype=np.float64)
    _check_last("axis_angle_rad", v, (3,))
    angle = np.linalg.norm(v, axis=-1)
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0; the series keeps it exact for tiny angles.
    small = angle < 1e-8
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    quat = np.concatenate([np.cos(half)[..., None], v * scale[..., None]], axis=-1)
    return quat_to_matrix(quat)


def matrix_to_axis_angle(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) rotation vectors with angle in [0, pi]."""
    q = matrix_to_quat(rot)  # w >= 0, so the angle is in [0, pi]
    vec = q[..., 1:]
    sin_half = np.linalg.norm(vec, axis=-1)
    angle = 2.0 * np.arctan2(sin_half, q[..., 0])
    small = sin_half < 1e-12
    scale = np.where(small, 2.0, angle / np.where(small, 1.0, sin_half))
    return vec * scale[..., None]


def matrix_to_6d(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): column 0 then column 1."""
    m = np.asarray(rot, dtype=np.float64)
    _check_last("rot", m, (3, 3))
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def sixd_to_matrix(sixd: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt: column 0 is normalised, column 1 made orthogonal to it."""
    r6 = np.asarray(sixd, dtype=np.float64)
    _check_last("sixd", r6, (6,))
    a, b = r6[..., 0:3], r6[..., 3:6]
    c0 = a / np.sqrt(_sum_last(a * a))
    b = b - _sum_last(c0 * b) * c0
    c1 = b / np.sqrt(_sum_last(b * b))
    rot = np.empty(r6.shape[:-1] + (3, 3))
    rot[..., :, 0], rot[..., :, 1] = c0, c1
    # c0 x c1, written out: np.cross costs 4x this on small arrays
    rot[..., :, 2] = c0[..., _NEXT] * c1[..., _PREV] - c0[..., _PREV] * c1[..., _NEXT]
    return rot


_NEXT, _PREV = [1, 2, 0], [2, 0, 1]


def _sum_last(x: np.ndarray) -> np.ndarray:
    """np.sum(x, axis=-1, keepdims=True) without np.sum's Python wrapper (a third of its cost here)."""
    return np.add.reduce(x, axis=-1, keepdims=True)


def rotation_about(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """Elementary rotation about 'X', 'Y' or 'Z' by (...) angles -> (..., 3, 3)."""
    if axis.upper() not in _AXIS_INDEX:
        raise RotationError(f"rotation axis {axis!r} unknown; expected 'X', 'Y' or 'Z'")
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    i = _AXIS_INDEX[axis.upper()]
    j, k = (i + 1) % 3, (i + 2) % 3
    rot = np.zeros(a.shape + (3, 3))
    rot[..., i, i] = 1.0
    rot[..., j, j] = c
    rot[..., k, k] = c
    rot[..., k, j] = s
    rot[..., j, k] = -s
    return rot


def euler_to_matrix(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """(..., 3) angles in the listed axis order -> R = R_order[0] @ R_order[1] @ R_order[2] (BVH, intrinsic).

    `order` is three letters of X, Y, Z, e.g. "ZYX" for channels `Zrotation Yrotation Xrotation`; any
    of the 12 Tait-Bryan and proper-Euler sequences is accepted.
    """
    a = np.asarray(angles_rad, dtype=np.float64)
    _check_last("angles_rad", a, (3,))
    key = order.upper()
    if len(key) != 3 or any(ch not in _AXIS_INDEX for ch in key) or key[0] == key[1] or key[1] == key[2]:
        raise RotationError(f"Euler order {order!r} invalid; expected three of X/Y/Z like 'ZYX' or 'ZXY'")
    r0 = rotation_about(key[0], a[..., 0])
    r1 = rotation_about(key[1], a[..., 1])
    r2 = rotation_about(key[2], a[..., 2])
    return r0 @ r1 @ r2


def quat_mul(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Hamilton product q_a * q_b of (..., 4) wxyz quaternions (the rotation q_b first, then q_a)."""
    a = np.asarray(q_a, dtype=np.float64)
    b = np.asarray(q_b, dtype=np.float64)
    _check_last("q_a", a, (4,))
    _check_last("q_b", b, (4,))
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) -> conjugate (the inverse for unit quaternions)."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    _check_last("quat_wxyz", q, (4,))
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotation_angle_deg(rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
    """Geodesic angle (deg, in [0, 180]) between (..., 3, 3) rotations, i.e. the angle of rot_a^T rot_b.

    atan2(|sin|, cos) from the skew and trace parts stays accurate near 0 and near 180 degrees, where
    arccos of the trace alone loses half the digits.
    """
    a = np.asarray(rot_a, dtype=np.float64)
    b = np.asarray(rot_b, dtype=np.float64)
    _check_last("rot_a", a, (3, 3))
    _check_last("rot_b", b, (3, 3))
    rel = np.swapaxes(a, -1, -2) @ b
    two_sin = np.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]],
        axis=-1,
    )
    two_cos = rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1.0
    return np.degrees(np.arctan2(np.linalg.norm(two_sin, axis=-1), two_cos))


def random_rotation(rng: np.random.Generator, n: int) -> np.ndarray:
    """n rotations uniform on SO(3) (normalised 4D Gaussian quaternions) -> (n, 3, 3)."""
    q = rng.standard_normal((n, 4))
    return quat_to_matrix(q)
