//! Small f64 3-D math for the motion model: vectors, rotation matrices, quaternions.
//!
//! The simulator keeps its ground truth in f64 so that the truth is far more exact than the f32 pod it
//! feeds; only the values handed to the pod are rounded to f32.

/// A 3-vector.
pub type Vec3 = [f64; 3];
/// A rotation matrix, row-major: `m[row][col]`.
pub type Mat3 = [[f64; 3]; 3];
/// A unit quaternion (w, x, y, z).
pub type Quat = [f64; 4];

/// Rotation about x by `angle_rad`.
pub fn rot_x(angle_rad: f64) -> Mat3 {
    let (s, c) = angle_rad.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

/// Rotation about y by `angle_rad`.
pub fn rot_y(angle_rad: f64) -> Mat3 {
    let (s, c) = angle_rad.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

/// Rotation about z by `angle_rad`.
pub fn rot_z(angle_rad: f64) -> Mat3 {
    let (s, c) = angle_rad.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// Matrix product `a * b`.
pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, cell) in row.iter_mut().enumerate() {
            *cell = (0..3).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    out
}

/// Transpose (the inverse of a rotation).
pub fn transpose(m: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (r, row) in m.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            out[c][r] = *v;
        }
    }
    out
}

/// `m * v`.
pub fn mat_vec(m: &Mat3, v: &Vec3) -> Vec3 {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// `a + b`.
pub fn add(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a * s`.
pub fn scale(a: &Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Euclidean length.
pub fn norm(a: &Vec3) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// Hamilton product `a * b`.
pub fn quat_mul(a: &Quat, b: &Quat) -> Quat {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The quaternion of a rotation matrix (Shepperd's method, numerically safe for every rotation).
pub fn quat_from_mat(m: &Mat3) -> Quat {
    let trace = m[0][0] + m[1][1] + m[2][2];
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (m[2][1] - m[1][2]) / s,
            (m[0][2] - m[2][0]) / s,
            (m[1][0] - m[0][1]) / s,
        ]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        [
            (m[2][1] - m[1][2]) / s,
            0.25 * s,
            (m[0][1] + m[1][0]) / s,
            (m[0][2] + m[2][0]) / s,
        ]
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        [
            (m[0][2] - m[2][0]) / s,
            (m[0][1] + m[1][0]) / s,
            0.25 * s,
            (m[1][2] + m[2][1]) / s,
        ]
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        [
            (m[1][0] - m[0][1]) / s,
            (m[0][2] + m[2][0]) / s,
            (m[1][2] + m[2][1]) / s,
            0.25 * s,
        ]
    };
    quat_normalised(&q)
}

/// `q / |q|`.
pub fn quat_normalised(q: &Quat) -> Quat {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// The angle in radians of the rotation taking `a` to `b` (sign-insensitive: q and -q are the same).
pub fn quat_angle_between_rad(a: &Quat, b: &Quat) -> f64 {
    let dot = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
        .abs()
        .min(1.0);
    2.0 * dot.acos()
}

/// Advances `q` (body-to-world) by the body-frame rate `omega_body_rps` held for `dt_s` (exact for a
/// constant rate).
pub fn quat_integrate_body_rate(q: &Quat, omega_body_rps: &Vec3, dt_s: f64) -> Quat {
    let angle_rad = norm(omega_body_rps) * dt_s;
    if angle_rad < 1e-15 {
        return *q;
    }
    let axis = scale(omega_body_rps, 1.0 / norm(omega_body_rps));
    let (s, c) = (angle_rad / 2.0).sin_cos();
    quat_normalised(&quat_mul(q, &[c, axis[0] * s, axis[1] * s, axis[2] * s]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quat_from_mat_matches_axis_angle() {
        let q = quat_from_mat(&rot_z(0.5));
        let expect = [(0.25f64).cos(), 0.0, 0.0, (0.25f64).sin()];
        assert!(quat_angle_between_rad(&q, &expect) < 1e-12);
        let m = mat_mul(&rot_x(2.9), &rot_y(-2.0));
        let q2 = quat_from_mat(&m);
        let built = quat_mul(
            &[(1.45f64).cos(), (1.45f64).sin(), 0.0, 0.0],
            &[(-1.0f64).cos(), 0.0, (-1.0f64).sin(), 0.0],
        );
        assert!(quat_angle_between_rad(&q2, &built) < 1e-12);
    }
}
