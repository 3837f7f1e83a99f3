//! Rigid transforms and SE(3) pose errors.

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result, check_finite};

/// A rigid transform `a_from_b`: `p_in_a = rotation * p_in_b + translation`. Metres, and a proper
/// rotation matrix. The product `a_from_b * b_from_c` is `a_from_c` (read right to left).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Rotation part (orthonormal, det +1).
    pub rotation: Matrix3<f64>,
    /// Translation part (m).
    pub translation: Vector3<f64>,
}

impl Default for Transform {
    fn default() -> Self {
        Self::identity()
    }
}

impl Transform {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// Builds a transform from its parts (not re-orthonormalised).
    pub fn from_parts(rotation: Matrix3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// A pure translation.
    pub fn from_translation(x: f64, y: f64, z: f64) -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::new(x, y, z),
        }
    }

    /// The URDF `<origin xyz rpy>` convention: `Trans(xyz) * Rz(yaw) * Ry(pitch) * Rx(roll)`.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        let rot = rot_z(rpy[2]) * rot_y(rpy[1]) * rot_x(rpy[0]);
        Self {
            rotation: rot,
            translation: Vector3::new(xyz[0], xyz[1], xyz[2]),
        }
    }

    /// Reads a homogeneous 4x4 matrix given row-major (16 values, last row `0 0 0 1`).
    ///
    /// # Errors
    /// [`Error::NotFinite`] for NaN/inf, [`Error::InvalidParameter`] when the last row is not
    /// `0 0 0 1` or the rotation is not orthonormal with det +1 (to 1e-6).
    pub fn from_row_major_4x4(m: &[f64; 16]) -> Result<Self> {
        check_finite("target", m)?;
        let last = [m[12], m[13], m[14], m[15]];
        if last != [0.0, 0.0, 0.0, 1.0] {
            return Err(Error::InvalidParameter {
                what: "target last row",
                value: m[12].abs() + m[13].abs() + m[14].abs() + (m[15] - 1.0).abs(),
                reason: "the last row of a homogeneous transform must be 0 0 0 1",
            });
        }
        let rotation = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
        let ortho = (rotation.transpose() * rotation - Matrix3::identity()).amax();
        let det = rotation.determinant();
        if ortho > 1e-6 || (det - 1.0).abs() > 1e-6 {
            return Err(Error::InvalidParameter {
                what: "target rotation",
                value: ortho.max((det - 1.0).abs()),
                reason: "the rotation block must be orthonormal with determinant +1",
            });
        }
        Ok(Self {
            rotation,
            translation: Vector3::new(m[3], m[7], m[11]),
        })
    }

    /// The homogeneous 4x4 matrix, row-major.
    pub fn to_row_major_4x4(&self) -> [f64; 16] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            t[0],
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            t[1],
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            t[2],
            0.0,
            0.0,
            0.0,
            1.0,
        ]
    }

    /// The inverse transform (`b_from_a` for `a_from_b`).
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }

    /// Applies the transform to a point.
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// Unit quaternion `[x, y, z, w]` of the rotation (w >= 0).
    pub fn quaternion_xyzw(&self) -> [f64; 4] {
        let q = nalgebra::UnitQuaternion::from_matrix(&self.rotation);
        let (x, y, z, w) = (q.i, q.j, q.k, q.w);
        if w < 0.0 {
            [-x, -y, -z, -w]
        } else {
            [x, y, z, w]
        }
    }

    /// Moves the pose by a twist `[vx vy vz wx wy wz]` (base axes) held for `dt_s`:
    /// `p += v dt`, `R = exp([w] dt) R`. This is how a teleoperation target integrates the
    /// haptic device's velocities.
    pub fn integrate_twist(&self, twist: &[f64; 6], dt_s: f64) -> Self {
        let w = Vector3::new(twist[3], twist[4], twist[5]) * dt_s;
        Self {
            rotation: exp_so3(&w) * self.rotation,
            translation: self.translation + Vector3::new(twist[0], twist[1], twist[2]) * dt_s,
        }
    }

    /// Checks that every element is finite.
    pub(crate) fn check_finite(&self, what: &'static str) -> Result<()> {
        check_finite(what, self.rotation.as_slice())?;
        check_finite(what, self.translation.as_slice())
    }
}

impl std::ops::Mul for Transform {
    type Output = Transform;
    fn mul(self, rhs: Transform) -> Transform {
        Transform {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation * rhs.translation + self.translation,
        }
    }
}

impl std::ops::Mul<&Transform> for &Transform {
    type Output = Transform;
    fn mul(self, rhs: &Transform) -> Transform {
        Transform {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation * rhs.translation + self.translation,
        }
    }
}

/// Rotation about x by `a` rad.
pub fn rot_x(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Rotation about y by `a` rad.
pub fn rot_y(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation about z by `a` rad.
pub fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Rodrigues' formula: the rotation `exp([w])` for a rotation vector `w` (axis * angle).
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let k = w.cross_matrix();
    if theta2 < 1e-16 {
        // Second-order Taylor expansion; exact to rounding for such small angles.
        return Matrix3::identity() + k + 0.5 * k * k;
    }
    let theta = theta2.sqrt();
    Matrix3::identity() + (theta.sin() / theta) * k + ((1.0 - theta.cos()) / theta2) * (k * k)
}

/// The rotation vector `log(R)` (axis * angle, angle in [0, pi]).
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let cos = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let v = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    );
    let sin2 = v.norm(); // = 2 sin(theta)
    let theta = sin2.atan2(2.0 * cos);
    if theta < 1e-7 {
        // log(R) ~ vee(R - R^T) / 2 for small angles.
        return 0.5 * v;
    }
    if std::f64::consts::PI - theta > 1e-5 {
        return v * (theta / sin2);
    }
    // Near pi: the axis comes from the symmetric part, R = 2 a a^T - I (+ O(pi - theta)).
    let b = (r + Matrix3::identity()) * 0.5;
    let diag = Vector3::new(b[(0, 0)], b[(1, 1)], b[(2, 2)]);
    let i = diag.imax();
    let mut axis = b.column(i).into_owned() / diag[i].max(1e-300).sqrt();
    // Pick the sign consistent with the (small) antisymmetric part.
    if axis.dot(&v) < 0.0 {
        axis = -axis;
    }
    let n = axis.norm();
    if n > 0.0 {
        axis /= n;
    }
    axis * theta
}

/// Pose error of `current` towards `target` in base axes: `[dp; dr]` with
/// `dp = p_target - p_current` (m) and `dr = log(R_target R_current^T)` (axis-angle, rad).
/// A small twist `dr` applied to `current` rotates it onto `target`; no Euler-angle differences.
pub fn pose_error(target: &Transform, current: &Transform) -> [f64; 6] {
    let dp = target.translation - current.translation;
    let dr = log_so3(&(target.rotation * current.rotation.transpose()));
    [dp[0], dp[1], dp[2], dr[0], dr[1], dr[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_log_round_trip_including_near_pi() {
        for w in [
            Vector3::new(0.3, -0.2, 0.1),
            Vector3::new(1e-9, 2e-9, 0.0),
            Vector3::new(0.0, 0.0, std::f64::consts::PI - 1e-7),
            Vector3::new(1.0, 2.0, -2.0) / 3.0 * 3.1,
        ] {
            let back = log_so3(&exp_so3(&w));
            assert!((back - w).norm() < 1e-6, "{w} -> {back}");
        }
    }

    #[test]
    fn rpy_matches_urdf_convention() {
        // Roll then pitch then yaw about fixed axes = Rz * Ry * Rx.
        let t = Transform::from_xyz_rpy([0.0; 3], [0.1, 0.2, 0.3]);
        let expected = rot_z(0.3) * rot_y(0.2) * rot_x(0.1);
        assert!((t.rotation - expected).amax() < 1e-15);
    }

    #[test]
    fn bad_homogeneous_matrices_are_rejected() {
        let mut m = Transform::identity().to_row_major_4x4();
        assert!(Transform::from_row_major_4x4(&m).is_ok());
        m[15] = 2.0;
        assert!(Transform::from_row_major_4x4(&m).is_err());
        let mut m = Transform::identity().to_row_major_4x4();
        m[0] = 2.0;
        assert!(Transform::from_row_major_4x4(&m).is_err());
        m[0] = f64::NAN;
        assert!(matches!(
            Transform::from_row_major_4x4(&m),
            Err(Error::NotFinite { .. })
        ));
    }
}
