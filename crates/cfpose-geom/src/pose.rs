//! Rigid poses `x_cam = R x_model + t` (metres) and their quaternion form (w, x, y, z).
//!
//! The quaternion conversions follow the reference (`reference_spec.md` §6): the matrix of a
//! quaternion is the one DenseFusion's loss builds (after normalising q), and the matrix ->
//! quaternion conversion is the trace-based method of Gohlke's `quaternion_from_matrix(M,
//! isprecise=True)`, sign-normalised so that w >= 0.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{GeomError, Vec3};

/// Default tolerance on `max |R^T R - I|` when a rotation read from a file is checked.
///
/// Rotations written with 6-8 significant digits (BOP JSON, CSV results) deviate by ~1e-6, but
/// real annotations are looser: in the LM-O test GT (`scene_gt.json` of scene 2) one object's
/// rotations are scaled by 1.0029 (`max |R^T R - I|` = 1.95e-3). 5e-3 accepts those and still
/// rejects a 1 % shear, which is not a rotation that was merely rounded.
pub const ORTHONORMAL_TOLERANCE: f64 = 5e-3;

/// Below this squared norm a quaternion is treated as zero (4 machine epsilons, as Gohlke's
/// `quaternion_matrix` does).
const QUAT_ZERO_NORM_SQ: f64 = 4.0 * f64::EPSILON;

/// A rigid transform from the object (model) frame to the camera frame, in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Rotation, object -> camera.
    pub r: Matrix3<f64>,
    /// Translation in metres: the object origin in camera coordinates.
    pub t: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    /// A pose from a rotation matrix and a translation in metres (no checks).
    pub fn new(r: Matrix3<f64>, t: Vector3<f64>) -> Self {
        Self { r, t }
    }

    /// A pose from a row-major 3x3 rotation (as BOP/LineMOD/CSV write it) and a translation
    /// in metres, checked to be a finite proper rotation within `tolerance`.
    pub fn from_row_major(r: &[f64; 9], t_m: Vec3, tolerance: f64) -> Result<Self, GeomError> {
        let pose = Self {
            r: Matrix3::from_row_slice(r),
            t: Vector3::from(t_m),
        };
        pose.validate(tolerance)?;
        Ok(pose)
    }

    /// The rotation as 9 numbers, row-major.
    pub fn r_row_major(&self) -> [f64; 9] {
        let r = &self.r;
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
        ]
    }

    /// The translation as an array, metres.
    pub fn t_array(&self) -> Vec3 {
        [self.t.x, self.t.y, self.t.z]
    }

    /// Checks that every entry is finite, that `R^T R = I` within `tolerance` (max abs entry
    /// deviation), and that `det R > 0`. Nothing is repaired: a bad rotation is reported.
    pub fn validate(&self, tolerance: f64) -> Result<(), GeomError> {
        if self.r.iter().any(|v| !v.is_finite()) {
            return Err(GeomError::NonFinite { what: "rotation" });
        }
        if self.t.iter().any(|v| !v.is_finite()) {
            return Err(GeomError::NonFinite {
                what: "translation",
            });
        }
        let deviation = self.orthonormality_error();
        if deviation > tolerance {
            return Err(GeomError::NotOrthonormal {
                deviation,
                tolerance,
            });
        }
        let det = self.r.determinant();
        if det <= 0.0 {
            return Err(GeomError::Reflection { det });
        }
        Ok(())
    }

    /// `max |R^T R - I|` over the nine entries.
    pub fn orthonormality_error(&self) -> f64 {
        let e = self.r.transpose() * self.r - Matrix3::identity();
        e.iter().fold(0.0_f64, |m, v| m.max(v.abs()))
    }

    /// `self ∘ other`: first `other`, then `self` (`x -> R_s (R_o x + t_o) + t_s`).
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            r: self.r * other.r,
            t: self.r * other.t + self.t,
        }
    }

    /// The inverse transform (`R^T`, `-R^T t`), exact for a proper rotation.
    pub fn inverse(&self) -> Pose {
        let rt = self.r.transpose();
        Pose {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// Applies the pose to one point.
    #[inline]
    pub fn transform(&self, p: &Vec3) -> Vec3 {
        let r = &self.r;
        [
            r[(0, 0)] * p[0] + r[(0, 1)] * p[1] + r[(0, 2)] * p[2] + self.t.x,
            r[(1, 0)] * p[0] + r[(1, 1)] * p[1] + r[(1, 2)] * p[2] + self.t.y,
            r[(2, 0)] * p[0] + r[(2, 1)] * p[1] + r[(2, 2)] * p[2] + self.t.z,
        ]
    }

    /// Applies the pose to every point.
    pub fn transform_all(&self, points: &[Vec3]) -> Vec<Vec3> {
        points.iter().map(|p| self.transform(p)).collect()
    }

    /// A pose from a quaternion (w, x, y, z), normalised first, and a translation in metres.
    ///
    /// The matrix is the reference's (`reference_spec.md` §6). A zero quaternion is an error.
    pub fn from_quaternion_wxyz(q: [f64; 4], t_m: Vec3) -> Result<Pose, GeomError> {
        Ok(Pose {
            r: quaternion_to_matrix(q)?,
            t: Vector3::from(t_m),
        })
    }

    /// The rotation as a unit quaternion (w, x, y, z) with w >= 0.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        matrix_to_quaternion(&self.r)
    }
}

/// The rotation matrix of a quaternion (w, x, y, z); q is normalised first.
pub fn quaternion_to_matrix(q: [f64; 4]) -> Result<Matrix3<f64>, GeomError> {
    if q.iter().any(|v| !v.is_finite()) {
        return Err(GeomError::NonFinite { what: "quaternion" });
    }
    let n2: f64 = q.iter().map(|v| v * v).sum();
    if n2 < QUAT_ZERO_NORM_SQ {
        return Err(GeomError::ZeroQuaternion);
    }
    let n = n2.sqrt();
    let [w, x, y, z] = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
    Ok(Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * x * y - 2.0 * w * z,
        2.0 * w * y + 2.0 * x * z,
        2.0 * x * y + 2.0 * w * z,
        1.0 - 2.0 * (x * x + z * z),
        -2.0 * w * x + 2.0 * y * z,
        -2.0 * w * y + 2.0 * x * z,
        2.0 * w * x + 2.0 * y * z,
        1.0 - 2.0 * (x * x + y * y),
    ))
}

/// The unit quaternion (w, x, y, z), w >= 0, of a rotation matrix: Gohlke's trace-based
/// `quaternion_from_matrix(M, isprecise=True)` on the homogeneous 4x4 of `r`.
pub fn matrix_to_quaternion(r: &Matrix3<f64>) -> [f64; 4] {
    let m = |i: usize, j: usize| r[(i, j)];
    // Trace of the homogeneous matrix: trace(R) + M[3,3] with M[3,3] = 1.
    let trace4 = r.trace() + 1.0;
    let mut q = [0.0_f64; 4];
    let t;
    if trace4 > 1.0 {
        t = trace4;
        q[0] = t;
        q[3] = m(1, 0) - m(0, 1);
        q[2] = m(0, 2) - m(2, 0);
        q[1] = m(2, 1) - m(1, 2);
    } else {
        let (mut i, mut j, mut k) = (0usize, 1usize, 2usize);
        if m(1, 1) > m(0, 0) {
            (i, j, k) = (1, 2, 0);
        }
        if m(2, 2) > m(i, i) {
            (i, j, k) = (2, 0, 1);
        }
        t = m(i, i) - (m(j, j) + m(k, k)) + 1.0;
        // xyz in slots 1..=3 (slot i+1 etc.), w in slot 0.
        q[i + 1] = t;
        q[j + 1] = m(i, j) + m(j, i);
        q[k + 1] = m(k, i) + m(i, k);
        q[0] = m(k, j) - m(j, k);
    }
    let s = 0.5 / t.sqrt();
    for v in &mut q {
        *v *= s;
    }
    if q[0] < 0.0 {
        for v in &mut q {
            *v = -*v;
        }
    }
    q
}

/// Rotation by `angle` radians about `axis` (normalised first), Rodrigues' formula.
pub fn axis_angle(axis: Vec3, angle: f64) -> Matrix3<f64> {
    let a = Vector3::from(axis);
    let n = a.norm();
    if n == 0.0 {
        return Matrix3::identity();
    }
    let a = a / n;
    let (s, c) = angle.sin_cos();
    let k = Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0);
    Matrix3::identity() * c + k * s + (a * a.transpose()) * (1.0 - c)
}

/// Rotation error (bop_toolkit `re`) in **radians**: the angle of `R_est R_gt^T`, cosine
/// clipped to [-1, 1]. bop_toolkit returns degrees; convert at the report boundary.
pub fn re(r_est: &Matrix3<f64>, r_gt: &Matrix3<f64>) -> f64 {
    let d = r_est * r_gt.transpose();
    ((d.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// Translation error (bop_toolkit `te`): `|t_gt - t_est|`, metres.
pub fn te(t_est: &Vector3<f64>, t_gt: &Vector3<f64>) -> f64 {
    (t_gt - t_est).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn quaternion_of_90_degrees_about_z() {
        let r = axis_angle([0.0, 0.0, 1.0], FRAC_PI_2);
        let q = matrix_to_quaternion(&r);
        let h = (0.5_f64).sqrt();
        for (a, b) in q.iter().zip([h, 0.0, 0.0, h]) {
            assert!(close(*a, b, 1e-12), "{q:?}");
        }
        // The reference matrix for that quaternion maps x to y.
        let back = quaternion_to_matrix(q).unwrap();
        let x = back * Vector3::new(1.0, 0.0, 0.0);
        assert!(close(x.y, 1.0, 1e-12) && close(x.x, 0.0, 1e-12));
    }

    #[test]
    fn quaternion_sign_is_normalised_for_180_degree_turns() {
        // trace <= 0 branch: 180 deg about x, y, z and a skew axis.
        for axis in [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, -2.0, 0.5],
        ] {
            let r = axis_angle(axis, PI);
            let q = matrix_to_quaternion(&r);
            assert!(q[0] >= 0.0);
            let back = quaternion_to_matrix(q).unwrap();
            assert!((back - r).abs().max() < 1e-12, "axis {axis:?}");
        }
    }

    #[test]
    fn quaternion_round_trip_over_many_rotations() {
        // A deterministic sweep over axes and angles, both branches of the conversion.
        for i in 0..200 {
            let f = i as f64;
            let axis = [(f * 0.37).sin(), (f * 0.91).cos(), (f * 0.13).sin() + 0.2];
            let angle = -PI + 2.0 * PI * (f / 199.0);
            let r = axis_angle(axis, angle);
            let q = matrix_to_quaternion(&r);
            let n: f64 = q.iter().map(|v| v * v).sum();
            assert!(close(n, 1.0, 1e-12));
            assert!(q[0] >= 0.0);
            let back = quaternion_to_matrix(q).unwrap();
            assert!((back - r).abs().max() < 1e-11, "i={i}");
        }
    }

    #[test]
    fn unnormalised_and_zero_quaternions() {
        let a = quaternion_to_matrix([2.0, 0.0, 0.0, 2.0]).unwrap();
        let b = quaternion_to_matrix([1.0, 0.0, 0.0, 1.0]).unwrap();
        assert!((a - b).abs().max() < 1e-15);
        assert_eq!(
            quaternion_to_matrix([0.0; 4]),
            Err(GeomError::ZeroQuaternion)
        );
        assert!(quaternion_to_matrix([f64::NAN, 0.0, 0.0, 1.0]).is_err());
    }

    #[test]
    fn compose_and_inverse() {
        let a = Pose::new(
            axis_angle([0.3, 1.0, -0.2], 0.7),
            Vector3::new(0.1, -0.2, 0.9),
        );
        let b = Pose::new(
            axis_angle([1.0, 0.0, 0.4], -1.1),
            Vector3::new(-0.05, 0.3, 0.2),
        );
        let p = [0.02, -0.03, 0.05];
        let ab = a.compose(&b).transform(&p);
        let a_b = a.transform(&b.transform(&p));
        for k in 0..3 {
            assert!(close(ab[k], a_b[k], 1e-15));
        }
        let id = a.compose(&a.inverse());
        assert!((id.r - Matrix3::identity()).abs().max() < 1e-15);
        assert!(id.t.norm() < 1e-15);
    }

    #[test]
    fn validation_reports_instead_of_fixing() {
        let mut r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert!(Pose::from_row_major(&r, [0.0; 3], ORTHONORMAL_TOLERANCE).is_ok());
        r[1] = 0.01; // shear
        assert!(matches!(
            Pose::from_row_major(&r, [0.0; 3], ORTHONORMAL_TOLERANCE),
            Err(GeomError::NotOrthonormal { .. })
        ));
        let mirror = [-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert!(matches!(
            Pose::from_row_major(&mirror, [0.0; 3], ORTHONORMAL_TOLERANCE),
            Err(GeomError::Reflection { .. })
        ));
        assert!(matches!(
            Pose::from_row_major(&[f64::NAN; 9], [0.0; 3], ORTHONORMAL_TOLERANCE),
            Err(GeomError::NonFinite { .. })
        ));
    }

    #[test]
    fn row_major_round_trip() {
        let r = axis_angle([0.2, 0.5, 0.9], 1.3);
        let pose = Pose::new(r, Vector3::new(1.0, 2.0, 3.0));
        let again = Pose::from_row_major(&pose.r_row_major(), pose.t_array(), 1e-9).unwrap();
        assert_eq!(again, pose);
        // Row-major means entry (0, 1) is the second number.
        assert_eq!(pose.r_row_major()[1], r[(0, 1)]);
    }

    #[test]
    fn rotation_and_translation_errors() {
        let a = axis_angle([0.0, 1.0, 0.0], 0.25);
        let b = axis_angle([0.0, 1.0, 0.0], -0.15);
        assert!(close(re(&a, &b), 0.4, 1e-12));
        assert!(close(re(&a, &a), 0.0, 1e-7));
        assert!(close(
            te(&Vector3::new(0.0, 0.0, 1.0), &Vector3::new(0.0, 0.03, 0.96)),
            0.05,
            1e-12
        ));
    }
}
