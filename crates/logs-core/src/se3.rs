//! Rigid poses (f64) and the SE(3) exponential/logarithm on the left-perturbation tangent `δ = [ρ; φ]`.
//!
//! A `Pose` maps points of its source frame into its target frame: `p_target = R·p_source + t`. The camera
//! pose used everywhere is `cam_from_world`.
//!
//! Pose interpolation ([`interpolate_pose`]): between poses `a` and `b` at `α ∈ [0, 1]` the camera CENTRE is
//! interpolated linearly, `c = (1−α)·c_a + α·c_b` — METHOD's `t = (1−α)t_i + α t_{i+1}` with `t` the
//! translation of world_from_cam — and the rotation by quaternion SLERP along the shorter arc, so the
//! rotation angle from `R_a` is exactly `α` times the angle from `R_a` to `R_b`. The returned pose is
//! `cam_from_world` with `t = −R·c`, its rotation built from a unit quaternion (orthonormal to rounding).
//! SLERP of `cam_from_world` rotations and of `world_from_cam` rotations give the same (transposed)
//! rotations, since the geodesic is bi-invariant. `α = 0` and `α = 1` return `a` and `b` exactly.

use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3, Vector6};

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

/// Spherical linear interpolation of unit quaternions `[w, x, y, z]` (normalised here) along the shorter arc:
/// `α = 0` gives `qa`, `α = 1` gives `±qb`. The angle between the two is computed as
/// `2·atan2(‖qa − qb‖, ‖qa + qb‖)`, accurate for small angles too.
pub fn slerp(qa: [f64; 4], qb: [f64; 4], alpha: f64) -> [f64; 4] {
    let qa = normalized(qa);
    let mut qb = normalized(qb);
    if dot4(&qa, &qb) < 0.0 {
        qb = qb.map(|v| -v);
    }
    let diff = norm4(&std::array::from_fn(|i| qa[i] - qb[i]));
    let sum = norm4(&std::array::from_fn(|i| qa[i] + qb[i]));
    let phi = 2.0 * diff.atan2(sum);
    let (wa, wb) = if phi < 1e-9 {
        // Below 1e-9 rad the linear blend differs from the arc by O(φ³): nothing in f64.
        (1.0 - alpha, alpha)
    } else {
        let s = phi.sin();
        (((1.0 - alpha) * phi).sin() / s, (alpha * phi).sin() / s)
    };
    normalized(std::array::from_fn(|i| wa * qa[i] + wb * qb[i]))
}

/// The pose between `a` and `b` (both `cam_from_world`) at `alpha`: centre interpolated linearly, rotation by
/// [`slerp`]; see the module header.
pub fn interpolate_pose(a: &Pose, b: &Pose, alpha: f64) -> Pose {
    if alpha == 0.0 {
        return *a;
    }
    if alpha == 1.0 {
        return *b;
    }
    let center = a.camera_center() * (1.0 - alpha) + b.camera_center() * alpha;
    let rotation = rotation_from_quat(slerp(a.quat_wxyz(), b.quat_wxyz(), alpha));
    Pose { rotation, translation: -(rotation * center) }
}

fn dot4(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm4(a: &[f64; 4]) -> f64 {
    dot4(a, a).sqrt()
}

fn normalized(q: [f64; 4]) -> [f64; 4] {
    let n = norm4(&q);
    q.map(|v| v / n)
}

fn rotation_from_quat(q: [f64; 4]) -> Matrix3<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(q[0], q[1], q[2], q[3])).to_rotation_matrix().into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::rng::Rng;

    fn random_pose(rng: &mut Rng, angle_scale: f64) -> Pose {
        let d = Vector6::from_fn(|k, _| if k < 3 { rng.uniform(-2.0, 2.0) } else { rng.normal() * angle_scale });
        exp(&d)
    }

    fn rotation_angle(r: &Matrix3<f64>) -> f64 {
        // Robust: the angle from the quaternion, 2·atan2(|v|, |w|).
        let q = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(*r));
        2.0 * q.imag().norm().atan2(q.w.abs())
    }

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

    #[test]
    fn interpolated_poses_are_rigid_and_evenly_turning() {
        let mut rng = Rng::new(7);
        for trial in 0..50 {
            // Angles from small to nearly π (shortest arc still well defined).
            let scale = [1e-7, 1e-3, 0.3, 1.0, 1.7][trial % 5];
            let a = random_pose(&mut rng, scale);
            let b = random_pose(&mut rng, scale).compose(&a);
            let total = rotation_angle(&(a.rotation.transpose() * b.rotation));
            let (ca, cb) = (a.camera_center(), b.camera_center());
            for &alpha in &[0.0, 1e-6, 0.1, 0.25, 0.5, 0.9, 1.0] {
                let p = interpolate_pose(&a, &b, alpha);
                let r = p.rotation;
                assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-12);
                assert!((r.determinant() - 1.0).abs() < 1e-12);
                let from_a = rotation_angle(&(a.rotation.transpose() * r));
                let to_b = rotation_angle(&(r.transpose() * b.rotation));
                assert!((from_a - alpha * total).abs() < 1e-9, "{trial} α={alpha}: {from_a} vs {}", alpha * total);
                assert!((to_b - (1.0 - alpha) * total).abs() < 1e-9);
                // Centre on the segment at the fraction α.
                let c = p.camera_center();
                assert!((c - (ca + (cb - ca) * alpha)).norm() < 1e-12 * (1.0 + ca.norm() + cb.norm()));
                // Pose::new accepts it.
                assert!(Pose::new(p.rotation, p.translation).is_ok());
            }
            assert_eq!(interpolate_pose(&a, &b, 0.0), a);
            assert_eq!(interpolate_pose(&a, &b, 1.0), b);
        }
    }

    #[test]
    fn slerp_takes_the_shorter_arc() {
        // Quaternions of opposite sign are the same rotation: the interpolation must not turn the long way.
        let qa = [1.0, 0.0, 0.0, 0.0];
        let half = 0.5 * 170f64.to_radians();
        let qb = [-half.cos(), -half.sin(), 0.0, 0.0]; // −q of a 170° turn about x
        let q = slerp(qa, qb, 0.5);
        let r = rotation_from_quat(q);
        assert!((rotation_angle(&r) - 85f64.to_radians()).abs() < 1e-12);
        let q1 = slerp(qa, qb, 1.0);
        assert!(q1.iter().zip(&qb).all(|(a, b)| (a + b).abs() < 1e-15), "α = 1 gives ±qb");
        let q0 = slerp(qa, qb, 0.0);
        assert!(q0.iter().zip(&qa).all(|(a, b)| (a - b).abs() < 1e-15));
    }
}
