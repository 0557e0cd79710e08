//! Backward of stage 1 (projection): per-splat gradients → gradients of the Gaussian parameters and of the
//! camera pose.
//!
//! Contract: the vector-Jacobian product of [`crate::render::project::intermediates`] (f32), with
//! - parameter gradients `v_means [N,3]`, `v_log_scales [N,3]`, `v_quats [N,4]` (of the unnormalised
//!   quaternion), `v_raw_opacities [N]` (of the logit), `v_sh [N,K,3]`;
//! - the pose gradient on the left-perturbation tangent `δ = [ρ; φ]` (`cam_from_world ← Exp(δ)·cam_from_world`),
//!   through the camera-space means (`∂p/∂ρ = I`, `∂p/∂φ = −[p]×`), the camera-space covariances
//!   (`dΣ_cam = [φ]×Σ_cam − Σ_cam[φ]×`) and the SH view direction (the camera centre moves by `−Rᵀρ`).
//!
//! Gaussians are processed in fixed-size chunks whose f64 pose sums are added in chunk order, so the result
//! does not depend on the thread count. The pose-only path skips every parameter gradient.

use nalgebra::{Matrix2, Matrix3, Vector3};
use rayon::prelude::*;

use super::rasterize::SplatGrads;
use crate::gaussians::Gaussians;
use crate::render::project::{intermediates, View};
use crate::render::RenderState;
use crate::sh;

/// Gradients of the Gaussian parameters, shaped like [`Gaussians`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GaussianGrads {
    pub v_means: Vec<[f32; 3]>,
    pub v_log_scales: Vec<[f32; 3]>,
    pub v_quats: Vec<[f32; 4]>,
    pub v_raw_opacities: Vec<f32>,
    pub v_sh: Vec<f32>,
}

impl GaussianGrads {
    pub fn zeros(n: usize, sh_coeffs: usize) -> Self {
        Self {
            v_means: vec![[0.0; 3]; n],
            v_log_scales: vec![[0.0; 3]; n],
            v_quats: vec![[0.0; 4]; n],
            v_raw_opacities: vec![0.0; n],
            v_sh: vec![0.0; n * sh_coeffs * 3],
        }
    }
}

/// Where one Gaussian's parameter gradients go (absent on the pose-only path).
struct ParamOut<'a> {
    v_mean: &'a mut [f32; 3],
    v_log_scale: &'a mut [f32; 3],
    v_quat: &'a mut [f32; 4],
    v_raw_opacity: &'a mut f32,
    v_sh: &'a mut [f32],
}

const CHUNK: usize = 1024;

/// Gradient of `L(R(q̂))` with respect to the unit quaternion `q̂ = (w, x, y, z)`, given `v_r = ∂L/∂R`.
fn rotation_vjp(q: [f32; 4], v: &Matrix3<f32>) -> [f32; 4] {
    let [w, x, y, z] = q;
    let g = |r: usize, c: usize| v[(r, c)];
    [
        2.0 * (-z * g(0, 1) + y * g(0, 2) + z * g(1, 0) - x * g(1, 2) - y * g(2, 0) + x * g(2, 1)),
        2.0 * (y * g(0, 1) + z * g(0, 2) + y * g(1, 0) - 2.0 * x * g(1, 1) - w * g(1, 2) + z * g(2, 0) + w * g(2, 1)
            - 2.0 * x * g(2, 2)),
        2.0 * (-2.0 * y * g(0, 0) + x * g(0, 1) + w * g(0, 2) + x * g(1, 0) + z * g(1, 2) - w * g(2, 0) + z * g(2, 1)
            - 2.0 * y * g(2, 2)),
        2.0 * (-2.0 * z * g(0, 0) - w * g(0, 1) + x * g(0, 2) + w * g(1, 0) - 2.0 * z * g(1, 1)
            + y * g(1, 2)
            + x * g(2, 0)
            + y * g(2, 1)),
    ]
}

/// Backward of one Gaussian; returns its contribution to the pose gradient `[ρ; φ]`.
fn gaussian_backward(
    gaussians: &Gaussians,
    i: usize,
    view: &View<f32>,
    state: &RenderState,
    sg: &SplatGrads,
    out: Option<ParamOut>,
) -> [f64; 6] {
    if !state.splats[i].is_visible() {
        return [0.0; 6];
    }
    let v_mean2d = sg.v_mean2d[i];
    let v_conic = sg.v_conic[i];
    let v_col = sg.v_color[i];
    if v_mean2d == [0.0; 2]
        && v_conic == [0.0; 3]
        && v_col == [0.0; 3]
        && sg.v_opacity[i] == 0.0
        && sg.v_depth[i] == 0.0
    {
        return [0.0; 6];
    }
    let it = intermediates::<f32>(gaussians, i, view, &state.settings).expect("a visible splat projects");
    let (fx, fy) = (view.fx, view.fy);
    let p = it.p_cam;
    let (x, y, z) = (p.x, p.y, p.z);

    // Colour → SH coefficients and view direction (zero where the clamp at 0 is active).
    let v_c = [0, 1, 2].map(|ch| if it.view.color_unclamped[ch] > 0.0 { v_col[ch] } else { 0.0 });
    let degree = state.settings.sh_degree(gaussians.sh_degree);
    let k_coeffs = crate::gaussians::num_sh_coeffs(degree);
    let mut v_offset = Vector3::zeros();
    if v_c != [0.0; 3] {
        let coeffs = gaussians.sh_of(i);
        if degree > 0 {
            let mut dbasis = [[0.0f32; 3]; 16];
            sh::basis_grad(degree, it.view.dir, &mut dbasis);
            let mut v_dir = Vector3::<f32>::zeros();
            for (k, db) in dbasis.iter().enumerate().take(k_coeffs).skip(1) {
                let s = coeffs[3 * k] * v_c[0] + coeffs[3 * k + 1] * v_c[1] + coeffs[3 * k + 2] * v_c[2];
                v_dir += Vector3::from(*db) * s;
            }
            let d = Vector3::from(it.view.dir);
            v_offset = (v_dir - d * d.dot(&v_dir)) / it.view.dir_len;
        }
    }

    // Screen mean and depth → camera-space mean.
    let mut v_p = Vector3::new(
        v_mean2d[0] * fx / z,
        v_mean2d[1] * fy / z,
        -(v_mean2d[0] * fx * x + v_mean2d[1] * fy * y) / (z * z) + sg.v_depth[i],
    );

    // Conic → 2-D covariance → (Jacobian, camera covariance).
    let g = Matrix2::new(v_conic[0], 0.5 * v_conic[1], 0.5 * v_conic[1], v_conic[2]);
    let v_cov2d = -(it.view.conic * g * it.view.conic);
    let v_jac = 2.0 * v_cov2d * it.view.jac * it.view.cov_cam;
    let v_cov_cam = it.view.jac.transpose() * v_cov2d * it.view.jac;

    // Jacobian → camera-space mean (J00 = fx/z, J02 = −fx·rx/z, J11 = fy/z, J12 = −fy·ry/z).
    let [rx, ry] = it.view.tan_clamped;
    let z2 = z * z;
    v_p.z += -fx / z2 * v_jac[(0, 0)] - fy / z2 * v_jac[(1, 1)];
    if it.view.tan_inside[0] {
        v_p.x += -fx / z2 * v_jac[(0, 2)];
        v_p.z += 2.0 * fx * x / (z2 * z) * v_jac[(0, 2)];
    } else {
        v_p.z += fx * rx / z2 * v_jac[(0, 2)];
    }
    if it.view.tan_inside[1] {
        v_p.y += -fy / z2 * v_jac[(1, 2)];
        v_p.z += 2.0 * fy * y / (z2 * z) * v_jac[(1, 2)];
    } else {
        v_p.z += fy * ry / z2 * v_jac[(1, 2)];
    }

    // Pose: translation and rotation through p, the covariance, and the camera centre.
    let w = view.rotation;
    let a = v_cov_cam * it.view.cov_cam - it.view.cov_cam * v_cov_cam;
    let v_phi_cov = Vector3::new(a[(2, 1)] - a[(1, 2)], a[(0, 2)] - a[(2, 0)], a[(1, 0)] - a[(0, 1)]);
    let v_phi = p.cross(&v_p) + v_phi_cov;
    let v_rho = v_p + w * v_offset;
    let pose = [v_rho.x, v_rho.y, v_rho.z, v_phi.x, v_phi.y, v_phi.z].map(|v| v as f64);

    let Some(out) = out else {
        return pose;
    };
    let v_mean = w.transpose() * v_p + v_offset;
    *out.v_mean = [v_mean.x, v_mean.y, v_mean.z];
    let op = it.opacity;
    *out.v_raw_opacity = sg.v_opacity[i] * op * (1.0 - op);
    out.v_sh.fill(0.0);
    if v_c != [0.0; 3] {
        let mut basis = [0.0f32; 16];
        sh::basis(degree, it.view.dir, &mut basis);
        for (k, b) in basis.iter().enumerate().take(k_coeffs) {
            for (ch, v) in v_c.iter().enumerate() {
                out.v_sh[3 * k + ch] = b * v;
            }
        }
    }

    // Camera covariance → world covariance → (rotation, scales) → (quaternion, log-scales).
    let v_cov3d = w.transpose() * v_cov_cam * w;
    let m = it.rot * Matrix3::from_diagonal(&it.scales);
    let v_m = 2.0 * v_cov3d * m;
    let mut v_rot = v_m;
    for j in 0..3 {
        let s = it.scales[j];
        let v_s = it.rot[(0, j)] * v_m[(0, j)] + it.rot[(1, j)] * v_m[(1, j)] + it.rot[(2, j)] * v_m[(2, j)];
        out.v_log_scale[j] = v_s * s;
        for r in 0..3 {
            v_rot[(r, j)] = v_m[(r, j)] * s;
        }
    }
    let v_qhat = rotation_vjp(it.quat, &v_rot);
    let qhat = it.quat;
    let dot: f32 = (0..4).map(|k| qhat[k] * v_qhat[k]).sum();
    *out.v_quat = [0, 1, 2, 3].map(|k| (v_qhat[k] - qhat[k] * dot) / it.quat_norm);
    pose
}

fn sum_in_order(parts: Vec<[f64; 6]>) -> [f64; 6] {
    parts.into_iter().fold([0.0; 6], |mut acc, p| {
        for k in 0..6 {
            acc[k] += p[k];
        }
        acc
    })
}

/// Parameter and pose gradients from per-splat gradients.
pub fn project_backward(gaussians: &Gaussians, state: &RenderState, sg: &SplatGrads) -> (GaussianGrads, [f64; 6]) {
    let view = View::<f32>::new(&state.camera, &state.cam_from_world);
    let k3 = gaussians.num_sh_coeffs() * 3;
    let mut grads = GaussianGrads::zeros(gaussians.len(), gaussians.num_sh_coeffs());
    let parts: Vec<[f64; 6]> = grads
        .v_means
        .par_chunks_mut(CHUNK)
        .zip(grads.v_log_scales.par_chunks_mut(CHUNK))
        .zip(grads.v_quats.par_chunks_mut(CHUNK))
        .zip(grads.v_raw_opacities.par_chunks_mut(CHUNK))
        .zip(grads.v_sh.par_chunks_mut(CHUNK * k3.max(1)))
        .enumerate()
        .map(|(chunk, ((((v_means, v_log_scales), v_quats), v_raw_opacities), v_sh))| {
            let mut pose = [0.0; 6];
            for (j, v_mean) in v_means.iter_mut().enumerate() {
                let out = ParamOut {
                    v_mean,
                    v_log_scale: &mut v_log_scales[j],
                    v_quat: &mut v_quats[j],
                    v_raw_opacity: &mut v_raw_opacities[j],
                    v_sh: &mut v_sh[j * k3..(j + 1) * k3],
                };
                let contribution = gaussian_backward(gaussians, chunk * CHUNK + j, &view, state, sg, Some(out));
                for k in 0..6 {
                    pose[k] += contribution[k];
                }
            }
            pose
        })
        .collect();
    (grads, sum_in_order(parts))
}

/// Pose gradient only (no per-Gaussian parameter gradients are formed).
pub fn project_backward_pose(gaussians: &Gaussians, state: &RenderState, sg: &SplatGrads) -> [f64; 6] {
    let view = View::<f32>::new(&state.camera, &state.cam_from_world);
    let n = gaussians.len();
    let parts: Vec<[f64; 6]> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|chunk| {
            let mut pose = [0.0; 6];
            for i in chunk * CHUNK..((chunk + 1) * CHUNK).min(n) {
                let contribution = gaussian_backward(gaussians, i, &view, state, sg, None);
                for k in 0..6 {
                    pose[k] += contribution[k];
                }
            }
            pose
        })
        .collect();
    sum_in_order(parts)
}
