//! Rigid poses (f64) and the SE(3) exponential/logarithm on the left-perturbation tangent `δ = [ρ; φ]`.
//!
//! A `Pose` maps points of its source frame into its target frame: `p_target = R·p_source + t`. The camera
//! pose used everywhere is `cam_from_world`.

use nalgebra::{Matrix3, Matrix4, UnitQuaternion, Vector3, Vector6};

use crate::{input_error, Result};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

/// The skew-symmetric matrix `[v]×` with `[v]× w = v × w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

impl Pose {
    pub fn identity() -> Self {
        Self { rotation: Matrix3::identity(), translation: Vector3::zeros() }
    }

    /// A pose from a rotation matrix and translation; the rotation must be orthonormal with det +1
    /// (to 1e-6), since every formula downstream assumes it.
    pub fn new(rotation: Matrix3<f64>, translation: Vector3<f64>) -> Result<Self> {
        if !rotation.iter().chain(translation.iter()).all(|x| x.is_finite()) {
            return Err(input_error!("pose has non-finite entries"));
        }
        let orth_err = (rotation.transpose() * rotation - Matrix3::identity()).abs().max();
        if orth_err > 1e-6 || rotation.determinant() < 0.0 {
            return Err(input_error!(
                "pose rotation is not a rotation matrix (|RᵀR − I| = {orth_err:.2e}, det = {:.6})",
                rotation.determinant()
            ));
        }
        Ok(Self { rotation, translation })
    }

    /// From the top 3×4 block of a 4×4 (or 3×4) row-major matrix.
    pub fn from_rows(m: &[[f64; 4]]) -> Result<Self> {
        if m.len() < 3 {
            return Err(input_error!("pose matrix needs at least 3 rows, got {}", m.len()));
        }
        let rotation = Matrix3::from_fn(|r, c| m[r][c]);
        Self::new(rotation, Vector3::new(m[0][3], m[1][3], m[2][3]))
    }

    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// From a quaternion `[w, x, y, z]` (normalised here) and a translation.
    pub fn from_quat_wxyz(q: [f64; 4], translation: [f64; 3]) -> Result<Self> {
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(norm.is_finite() && norm > 1e-12) {
            return Err(input_error!("pose quaternion must be finite and non-zero, got {q:?}"));
        }
        let uq = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
        Self::new(uq.to_rotation_matrix().into_inner(), Vector3::from(translation))
    }

    /// The rotation as a unit quaternion `[w, x, y, z]` with `w ≥ 0`.
    pub fn quat_wxyz(&self) -> [f64; 4] {
        let rot = nalgebra::Rotation3::from_matrix_unchecked(self.rotation);
        let q = UnitQuaternion::from_rotation_matrix(&rot);
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.w, s * q.i, s * q.j, s * q.k]
    }

    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self { rotation: rt, translation: -(rt * self.translation) }
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Pose) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// For a `cam_from_world` pose: the camera centre in world coordinates, `−Rᵀ t`.
    pub fn camera_center(&self) -> Vector3<f64> {
        -(self.rotation.transpose() * self.translation)
    }

    /// `Exp(δ)·self`: the pose perturbed on the left by the tangent `δ = [ρ; φ]`.
    pub fn perturbed(&self, delta: &Vector6<f64>) -> Self {
        exp(delta).compose(self)
    }
}

/// SO(3) exponential of `φ` and the left Jacobian `V` with `t = V·ρ`, both by closed forms (Taylor near 0).
fn so3_exp_and_v(phi: &Vector3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
    let theta2 = phi.norm_squared();
    let theta = theta2.sqrt();
    let k = skew(phi);
    let k2 = k * k;
    let (a, b, c) = if theta < 1e-5 {
        (1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
    } else {
        (theta.sin() / theta, (1.0 - theta.cos()) / theta2, (theta - theta.sin()) / (theta2 * theta))
    };
    let i = Matrix3::identity();
    (i + k * a + k2 * b, i + k * b + k2 * c)
}

/// SE(3) exponential: `δ = [ρ; φ]` ↦ the pose `(Exp(φ), V(φ)·ρ)`.
pub fn exp(delta: &Vector6<f64>) -> Pose {
    let rho = Vector3::new(delta[0], delta[1], delta[2]);
    let phi = Vector3::new(delta[3], delta[4], delta[5]);
    let (rotation, v) = so3_exp_and_v(&phi);
    Pose { rotation, translation: v * rho }
}

/// SE(3) logarithm, the inverse of [`exp`] for rotation angles below π.
pub fn log(pose: &Pose) -> Vector6<f64> {
    let rot = nalgebra::Rotation3::from_matrix_unchecked(pose.rotation);
    let phi = UnitQuaternion::from_rotation_matrix(&rot).scaled_axis();
    let (_, v) = so3_exp_and_v(&phi);
    let rho = v.try_inverse().expect("V(φ) is invertible for |φ| < 2π") * pose.translation;
    Vector6::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_then_log_round_trips() {
        for delta in [
            Vector6::new(0.1, -0.2, 0.3, 0.4, -0.5, 0.6),
            Vector6::new(1.0, 2.0, 3.0, 1e-7, 0.0, -2e-7),
            Vector6::new(0.0, 0.0, 0.0, 2.5, 0.3, -0.1),
        ] {
            let back = log(&exp(&delta));
            assert!((back - delta).norm() < 1e-9, "{delta:?} -> {back:?}");
        }
    }

    #[test]
    fn exp_matches_matrix_exponential_of_twist() {
        let delta = Vector6::new(0.3, -0.1, 0.2, 0.5, 0.2, -0.4);
        let mut twist = Matrix4::zeros();
        twist.fixed_view_mut::<3, 3>(0, 0).copy_from(&skew(&Vector3::new(delta[3], delta[4], delta[5])));
        twist[(0, 3)] = delta[0];
        twist[(1, 3)] = delta[1];
        twist[(2, 3)] = delta[2];
        // Truncated power series of the 4x4 matrix exponential.
        let (mut term, mut sum) = (Matrix4::identity(), Matrix4::identity());
        for k in 1..30 {
            term = term * twist / k as f64;
            sum += term;
        }
        assert!((exp(&delta).to_matrix() - sum).abs().max() < 1e-12);
    }

    #[test]
    fn quaternion_round_trips_and_rejects_zero() {
        let pose = exp(&Vector6::new(0.0, 0.0, 0.0, 0.3, -2.0, 1.1));
        let q = pose.quat_wxyz();
        let back = Pose::from_quat_wxyz(q, [0.0; 3]).unwrap();
        assert!((back.rotation - pose.rotation).abs().max() < 1e-12);
        assert!(Pose::from_quat_wxyz([0.0; 4], [0.0; 3]).is_err());
    }

    #[test]
    fn new_rejects_non_rotations() {
        let mut m = Matrix3::identity();
        m[(0, 0)] = -1.0;
        assert!(Pose::new(m, Vector3::zeros()).is_err());
        assert!(Pose::new(Matrix3::identity() * 1.01, Vector3::zeros()).is_err());
    }

    #[test]
    fn camera_center_is_fixed_point_of_inverse() {
        let pose = exp(&Vector6::new(0.3, -0.1, 0.2, 0.5, 0.2, -0.4));
        let c = pose.camera_center();
        assert!(pose.transform_point(&c).norm() < 1e-12);
        assert!((pose.inverse().translation - c).norm() < 1e-12);
    }
}
