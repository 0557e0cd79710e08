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
//! does not depend on the thread count. The pose-only path skips every parameter gradient. Within a chunk the
//! Gaussians with a backward are packed and run eight at a time (`gaussian_backward_x8`), each lane doing the
//! operations of the plain per-Gaussian `gaussian_backward` in its order: the same gradients bit for bit
//! (tested against it).

#[cfg(test)]
use nalgebra::Matrix2;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use wide::f32x8;

use super::rasterize::SplatGrads;
use crate::gaussians::Gaussians;
#[cfg(test)]
use crate::render::project::intermediates;
use crate::render::project::{sigmoid, View};
use crate::render::project_x8::{
    colors_x8, cross, local_frame_x8, mat_mul, mat_vec, padded_group, splat_matrix, transposed, view_terms_x8,
};
use crate::render::RenderState;
use crate::sh;
use crate::unwritten::{filled, Unwritten};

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
#[cfg(test)]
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

/// Backward of one Gaussian; returns its contribution to the pose gradient `[ρ; φ]`. The plain reference of
/// [`gaussian_backward_x8`] (tested to give the same bits).
#[cfg(test)]
fn gaussian_backward(
    gaussians: &Gaussians,
    i: usize,
    view: &View<f32>,
    state: &RenderState,
    sg: &SplatGrads,
    out: Option<ParamOut>,
) -> [f64; 6] {
    if !has_backward(i, state, sg) {
        return [0.0; 6];
    }
    let (v_mean2d, v_conic, v_col) = (sg.v_mean2d[i], sg.v_conic[i], sg.v_color[i]);
    let it = intermediates::<f32>(gaussians, i, view, &state.settings).expect("a visible splat projects");
    let (fx, fy) = (view.fx, view.fy);
    let p = it.p_cam;
    let (x, y, z) = (p.x, p.y, p.z);

    // Colour → SH coefficients and view direction (zero where the clamp at 0 is active).
    let v_c = [0, 1, 2].map(|ch| if it.view.color_unclamped[ch] > 0.0 { v_col[ch] } else { 0.0 });
    let degree = state.settings.sh_degree(gaussians.sh_degree);
    let v_offset = Vector3::from(offset_vjp(gaussians, i, degree, it.view.dir, it.view.dir_len, v_c));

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
    sh_vjp(degree, it.view.dir, v_c, out.v_sh);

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
    *out.v_quat = quat_vjp(it.quat, it.quat_norm, &v_rot);
    pose
}

/// `∂L/∂(μ − c)` through the SH colour of Gaussian `i` (degree `degree`) seen along unit direction `dir` at
/// distance `dir_len`, given `v_c = ∂L/∂colour` where the clamp at 0 is inactive (zero where it is).
fn offset_vjp(gaussians: &Gaussians, i: usize, degree: usize, dir: [f32; 3], dir_len: f32, v_c: [f32; 3]) -> [f32; 3] {
    if v_c == [0.0; 3] || degree == 0 {
        return [0.0; 3];
    }
    let coeffs = gaussians.sh_of(i);
    let mut dbasis = [[0.0f32; 3]; 16];
    sh::basis_grad(degree, dir, &mut dbasis);
    let mut v_dir = Vector3::<f32>::zeros();
    for (k, db) in dbasis.iter().enumerate().take(crate::gaussians::num_sh_coeffs(degree)).skip(1) {
        let s = coeffs[3 * k] * v_c[0] + coeffs[3 * k + 1] * v_c[1] + coeffs[3 * k + 2] * v_c[2];
        v_dir += Vector3::from(*db) * s;
    }
    let d = Vector3::from(dir);
    let v_offset = (v_dir - d * d.dot(&v_dir)) / dir_len;
    [v_offset.x, v_offset.y, v_offset.z]
}

/// `∂L/∂sh` (`[K, 3]`, zeros above `degree`) given `v_c = ∂L/∂colour` along `dir`.
fn sh_vjp(degree: usize, dir: [f32; 3], v_c: [f32; 3], v_sh: &mut [f32]) {
    v_sh.fill(0.0);
    if v_c != [0.0; 3] {
        let mut basis = [0.0f32; 16];
        sh::basis(degree, dir, &mut basis);
        for (k, b) in basis.iter().enumerate().take(crate::gaussians::num_sh_coeffs(degree)) {
            for (ch, v) in v_c.iter().enumerate() {
                v_sh[3 * k + ch] = b * v;
            }
        }
    }
}

/// `∂L/∂q` of the unnormalised quaternion `q = ‖q‖·q̂` given `v_rot = ∂L/∂R(q̂)`.
fn quat_vjp(qhat: [f32; 4], quat_norm: f32, v_rot: &Matrix3<f32>) -> [f32; 4] {
    let v_qhat = rotation_vjp(qhat, v_rot);
    let dot: f32 = (0..4).map(|k| qhat[k] * v_qhat[k]).sum();
    [0, 1, 2, 3].map(|k| (v_qhat[k] - qhat[k] * dot) / quat_norm)
}

/// Whether Gaussian `i` has a backward: a visible splat with a splat gradient that is not all zero.
#[inline]
fn has_backward(i: usize, state: &RenderState, sg: &SplatGrads) -> bool {
    state.splats[i].is_visible()
        && !(sg.v_mean2d[i] == [0.0; 2]
            && sg.v_conic[i] == [0.0; 3]
            && sg.v_color[i] == [0.0; 3]
            && sg.v_opacity[i] == 0.0
            && sg.v_depth[i] == 0.0)
}

/// What [`gaussian_backward_x8`] gives per lane: the pose contribution and, unless pose-only, the parameter
/// gradients (`v_c` and `dir` for the lane's [`sh_vjp`]).
#[derive(Clone, Copy, Default)]
struct LaneGrads {
    pose: [f32; 6],
    v_mean: [f32; 3],
    v_log_scale: [f32; 3],
    v_quat: [f32; 4],
    v_raw_opacity: f32,
    v_c: [f32; 3],
    dir: [f32; 3],
}

/// [`gaussian_backward`] of the Gaussians `index[..n]` (each [`has_backward`]), eight at a time: the same
/// operations lane for lane — nalgebra's order in every product, the Jacobian's zero entries multiplied too —
/// so the same gradients bit for bit. The SH colour's part and the quaternion's normalisation run per lane
/// (the same functions as the scalar path). `params`: whether to form the parameter gradients.
fn gaussian_backward_x8(
    gaussians: &Gaussians,
    index: &[usize; 8],
    n: usize,
    view: &View<f32>,
    state: &RenderState,
    sg: &SplatGrads,
    params: bool,
) -> [LaneGrads; 8] {
    let s = f32x8::splat;
    let lanes = |f: &dyn Fn(usize) -> f32| f32x8::from(std::array::from_fn::<f32, 8, _>(|l| f(index[l])));
    let frame = local_frame_x8(gaussians, index);
    let v = view_terms_x8(gaussians, index, &frame.cov3d, view);
    let colors = colors_x8(gaussians, index, n, v.dir, &state.settings);
    let degree = state.settings.sh_degree(gaussians.sh_degree);
    let (dir, dir_len) = (v.dir.map(|d| d.to_array()), v.dir_len.to_array());
    let mut out = [LaneGrads::default(); 8];
    let mut offset = [[0.0f32; 3]; 8];
    for l in 0..n {
        let v_col = sg.v_color[index[l]];
        out[l].v_c = [0, 1, 2].map(|ch| if colors[l][ch] > 0.0 { v_col[ch] } else { 0.0 });
        out[l].dir = [dir[0][l], dir[1][l], dir[2][l]];
        offset[l] = offset_vjp(gaussians, index[l], degree, out[l].dir, dir_len[l], out[l].v_c);
    }
    let v_offset: [f32x8; 3] = std::array::from_fn(|k| f32x8::from(std::array::from_fn::<f32, 8, _>(|l| offset[l][k])));
    let (fx, fy) = (s(view.fx), s(view.fy));
    let [x, y, z] = v.p_cam;
    let v_mean2d = [lanes(&|i| sg.v_mean2d[i][0]), lanes(&|i| sg.v_mean2d[i][1])];
    let v_conic: [f32x8; 3] = std::array::from_fn(|k| lanes(&|i| sg.v_conic[i][k]));

    // Screen mean and depth → camera-space mean.
    let mut v_p = [
        v_mean2d[0] * fx / z,
        v_mean2d[1] * fy / z,
        -(v_mean2d[0] * fx * x + v_mean2d[1] * fy * y) / (z * z) + lanes(&|i| sg.v_depth[i]),
    ];

    // Conic → 2-D covariance → (Jacobian, camera covariance), as 2×2 / 2×3 / 3×3 products.
    let half_b = s(0.5) * v_conic[1];
    let g = [[v_conic[0], half_b], [half_b, v_conic[2]]];
    let v_cov2d = mat_mul(&mat_mul(&v.conic, &g), &v.conic).map(|row| row.map(|e| -e));
    let two_v = v_cov2d.map(|row| row.map(|e| s(2.0) * e));
    let (jac, cov_cam) = (&v.jac, &v.cov_cam);
    let v_jac = mat_mul(&mat_mul(&two_v, jac), cov_cam);
    let v_cov_cam = mat_mul(&mat_mul(&transposed(jac), &v_cov2d), jac);

    // Jacobian → camera-space mean (J00 = fx/z, J02 = −fx·rx/z, J11 = fy/z, J12 = −fy·ry/z).
    let [rx, ry] = v.tan_clamped;
    let z2 = z * z;
    v_p[2] += s(-view.fx) / z2 * v_jac[0][0] - fy / z2 * v_jac[1][1];
    let (inside_x, inside_y) = (v.tan_inside[0], v.tan_inside[1]);
    let x_in = v_p[0] + s(-view.fx) / z2 * v_jac[0][2];
    let (z_in, z_out) = (v_p[2] + s(2.0) * fx * x / (z2 * z) * v_jac[0][2], v_p[2] + fx * rx / z2 * v_jac[0][2]);
    (v_p[0], v_p[2]) = (inside_x.select(x_in, v_p[0]), inside_x.select(z_in, z_out));
    let y_in = v_p[1] + s(-view.fy) / z2 * v_jac[1][2];
    let (z_in, z_out) = (v_p[2] + s(2.0) * fy * y / (z2 * z) * v_jac[1][2], v_p[2] + fy * ry / z2 * v_jac[1][2]);
    (v_p[1], v_p[2]) = (inside_y.select(y_in, v_p[1]), inside_y.select(z_in, z_out));

    // Pose: translation and rotation through p, the covariance, and the camera centre.
    let (w, wt) = (splat_matrix(&view.rotation), splat_matrix(&view.rotation.transpose()));
    let (vs, sv) = (mat_mul(&v_cov_cam, cov_cam), mat_mul(cov_cam, &v_cov_cam));
    let a = |i: usize, j: usize| vs[i][j] - sv[i][j];
    let v_phi_cov = [a(2, 1) - a(1, 2), a(0, 2) - a(2, 0), a(1, 0) - a(0, 1)];
    let p_cross_v = cross(v.p_cam, v_p);
    let w_offset = mat_vec(&w, &v_offset);
    let pose: [[f32; 8]; 6] = [
        (v_p[0] + w_offset[0]).to_array(),
        (v_p[1] + w_offset[1]).to_array(),
        (v_p[2] + w_offset[2]).to_array(),
        (p_cross_v[0] + v_phi_cov[0]).to_array(),
        (p_cross_v[1] + v_phi_cov[1]).to_array(),
        (p_cross_v[2] + v_phi_cov[2]).to_array(),
    ];
    for (l, lane) in out.iter_mut().enumerate().take(n) {
        lane.pose = std::array::from_fn(|k| pose[k][l]);
    }
    if !params {
        return out;
    }

    let wt_vp = mat_vec(&wt, &v_p);
    let v_mean: [[f32; 8]; 3] = std::array::from_fn(|k| (wt_vp[k] + v_offset[k]).to_array());
    // Camera covariance → world covariance → (rotation, scales) → (quaternion, log-scales).
    let v_cov3d = mat_mul(&mat_mul(&wt, &v_cov_cam), &w);
    let v_m = mat_mul(&v_cov3d.map(|row| row.map(|e| s(2.0) * e)), &frame.rot_scale);
    let rot = &frame.rot;
    let mut v_log_scale = [[0.0f32; 8]; 3];
    let mut v_rot = [[[0.0f32; 8]; 3]; 3];
    for j in 0..3 {
        let scale = frame.scales[j];
        let v_s = rot[0][j] * v_m[0][j] + rot[1][j] * v_m[1][j] + rot[2][j] * v_m[2][j];
        v_log_scale[j] = (v_s * scale).to_array();
        for r in 0..3 {
            v_rot[r][j] = (v_m[r][j] * scale).to_array();
        }
    }
    let (quat, quat_norm) = (frame.quat.map(|q| q.to_array()), frame.quat_norm.to_array());
    for (l, lane) in out.iter_mut().enumerate().take(n) {
        let i = index[l];
        lane.v_mean = std::array::from_fn(|k| v_mean[k][l]);
        let op = sigmoid(gaussians.raw_opacities[i]);
        lane.v_raw_opacity = sg.v_opacity[i] * op * (1.0 - op);
        lane.v_log_scale = std::array::from_fn(|j| v_log_scale[j][l]);
        let v_rot = Matrix3::from_fn(|r, c| v_rot[r][c][l]);
        lane.v_quat = quat_vjp(std::array::from_fn(|k| quat[k][l]), quat_norm[l], &v_rot);
    }
    out
}

fn sum_in_order(parts: Vec<[f64; 6]>) -> [f64; 6] {
    parts.into_iter().fold([0.0; 6], |mut acc, p| {
        for k in 0..6 {
            acc[k] += p[k];
        }
        acc
    })
}

/// Where a chunk's parameter gradients go (Gaussians `first..first + len`).
struct ChunkOut<'a> {
    v_means: &'a mut [[f32; 3]],
    v_log_scales: &'a mut [[f32; 3]],
    v_quats: &'a mut [[f32; 4]],
    v_raw_opacities: &'a mut [f32],
    v_sh: &'a mut [f32],
}

/// The backward of the Gaussians `first..first + len`: those [`has_backward`] keeps, packed, eight at a time;
/// returns the chunk's pose sum in Gaussian order (the others add exact zeros in the scalar path, so leaving
/// them out changes no bit) and fills `out` when given (the others keep their zeros).
fn backward_chunk(
    gaussians: &Gaussians,
    first: usize,
    len: usize,
    view: &View<f32>,
    state: &RenderState,
    sg: &SplatGrads,
    mut out: Option<ChunkOut>,
) -> [f64; 6] {
    let k3 = gaussians.num_sh_coeffs() * 3;
    let degree = state.settings.sh_degree(gaussians.sh_degree);
    let mut kept = [0usize; CHUNK];
    let mut num_kept = 0;
    for i in first..first + len {
        if has_backward(i, state, sg) {
            kept[num_kept] = i;
            num_kept += 1;
        }
    }
    let mut pose = [0.0f64; 6];
    for group in kept[..num_kept].chunks(8) {
        let lanes = gaussian_backward_x8(gaussians, &padded_group(group), group.len(), view, state, sg, out.is_some());
        for (&i, lane) in group.iter().zip(&lanes) {
            for k in 0..6 {
                pose[k] += lane.pose[k] as f64;
            }
            if let Some(out) = out.as_mut() {
                let j = i - first;
                out.v_means[j] = lane.v_mean;
                out.v_log_scales[j] = lane.v_log_scale;
                out.v_quats[j] = lane.v_quat;
                out.v_raw_opacities[j] = lane.v_raw_opacity;
                sh_vjp(degree, lane.dir, lane.v_c, &mut out.v_sh[j * k3..(j + 1) * k3]);
            }
        }
    }
    pose
}

/// Parameter and pose gradients from per-splat gradients.
pub fn project_backward(gaussians: &Gaussians, state: &RenderState, sg: &SplatGrads) -> (GaussianGrads, [f64; 6]) {
    let view = View::<f32>::new(&state.camera, &state.cam_from_world);
    let k3 = gaussians.num_sh_coeffs() * 3;
    // Zeroed chunk by chunk by the tasks (Gaussians without a backward keep zero gradients), not up front: a
    // serial memset of every array (the SH alone take 192 bytes a Gaussian at degree 3) cost more than the
    // tasks' zeroing of their own part, in their cache.
    let n = gaussians.len();
    let (mut v_means, mut v_log_scales, mut v_quats) =
        (Unwritten::new(n, [0.0; 3]), Unwritten::new(n, [0.0; 3]), Unwritten::new(n, [0.0; 4]));
    let (mut v_raw_opacities, mut v_sh) = (Unwritten::new(n, 0.0), Unwritten::new(n * k3, 0.0));
    let parts: Vec<[f64; 6]> = v_means
        .slots()
        .par_chunks_mut(CHUNK)
        .zip(v_log_scales.slots().par_chunks_mut(CHUNK))
        .zip(v_quats.slots().par_chunks_mut(CHUNK))
        .zip(v_raw_opacities.slots().par_chunks_mut(CHUNK))
        .zip(v_sh.slots().par_chunks_mut(CHUNK * k3.max(1)))
        .enumerate()
        .map(|(chunk, ((((v_means, v_log_scales), v_quats), v_raw_opacities), v_sh))| {
            let len = v_means.len();
            let out = ChunkOut {
                v_means: filled(v_means, [0.0; 3]),
                v_log_scales: filled(v_log_scales, [0.0; 3]),
                v_quats: filled(v_quats, [0.0; 4]),
                v_raw_opacities: filled(v_raw_opacities, 0.0),
                v_sh: filled(v_sh, 0.0),
            };
            backward_chunk(gaussians, chunk * CHUNK, len, &view, state, sg, Some(out))
        })
        .collect();
    // SAFETY: the chunks cover every array, and each task filled all of its part.
    let grads = unsafe {
        GaussianGrads {
            v_means: v_means.assume_written(),
            v_log_scales: v_log_scales.assume_written(),
            v_quats: v_quats.assume_written(),
            v_raw_opacities: v_raw_opacities.assume_written(),
            v_sh: v_sh.assume_written(),
        }
    };
    (grads, sum_in_order(parts))
}

/// Pose gradient only (no per-Gaussian parameter gradients are formed).
pub fn project_backward_pose(gaussians: &Gaussians, state: &RenderState, sg: &SplatGrads) -> [f64; 6] {
    let view = View::<f32>::new(&state.camera, &state.cam_from_world);
    let n = gaussians.len();
    let parts: Vec<[f64; 6]> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|chunk| backward_chunk(gaussians, chunk * CHUNK, CHUNK.min(n - chunk * CHUNK), &view, state, sg, None))
        .collect();
    sum_in_order(parts)
}

/// The scalar twin of [`project_backward`], Gaussian by Gaussian: the reference the eight-lane path is tested
/// against.
#[cfg(test)]
fn project_backward_scalar(gaussians: &Gaussians, state: &RenderState, sg: &SplatGrads) -> (GaussianGrads, [f64; 6]) {
    let view = View::<f32>::new(&state.camera, &state.cam_from_world);
    let k3 = gaussians.num_sh_coeffs() * 3;
    let mut grads = GaussianGrads::zeros(gaussians.len(), gaussians.num_sh_coeffs());
    let mut parts = vec![];
    for chunk in 0..gaussians.len().div_ceil(CHUNK) {
        let mut pose = [0.0; 6];
        for i in chunk * CHUNK..((chunk + 1) * CHUNK).min(gaussians.len()) {
            let out = ParamOut {
                v_mean: &mut grads.v_means[i],
                v_log_scale: &mut grads.v_log_scales[i],
                v_quat: &mut grads.v_quats[i],
                v_raw_opacity: &mut grads.v_raw_opacities[i],
                v_sh: &mut grads.v_sh[i * k3..(i + 1) * k3],
            };
            let contribution = gaussian_backward(gaussians, i, &view, state, sg, Some(out));
            for k in 0..6 {
                pose[k] += contribution[k];
            }
        }
        parts.push(pose);
    }
    (grads, sum_in_order(parts))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grad::rasterize::rasterize_backward;
    use crate::grad::ImageCotangents;
    use crate::render::{render, RenderSettings};
    use crate::rng::Rng;
    use crate::se3::Pose;
    use crate::synthetic::{wide_view_scene, SceneSpec};

    #[test]
    fn the_eight_lane_backward_is_the_scalar_one_bit_for_bit() {
        // Many tangents clamped ([`wide_view_scene`]), SH degree 3 with large coefficients (colour channels
        // clamped at 0), and a cotangent that is zero on part of the image (splats without a backward).
        let spec = SceneSpec {
            count: 5000,
            sh_degree: 3,
            depth: (0.2, 8.0),
            log_scale: (-4.0, -1.0),
            raw_opacity: (-5.0, -1.0),
            sh_rest: 1.0,
        };
        let (g, camera) = wide_view_scene(5, &spec);
        let turned = Pose::new(
            nalgebra::Rotation3::from_euler_angles(-0.05, 0.1, 0.02).into_inner(),
            nalgebra::Vector3::new(-0.05, 0.03, 0.1),
        )
        .unwrap();
        // At the identity the scene's edge cases sit exactly on the clamp limits.
        for pose in [Pose::identity(), turned] {
            let settings = RenderSettings { sh_degree_limit: 2, ..Default::default() };
            let (_, state) = render(&g, &camera, &pose, &settings);
            let mut rng = Rng::new(3);
            let n = camera.num_pixels();
            let mut v_color: Vec<f32> = (0..3 * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
            v_color[..3 * n / 4].fill(0.0);
            let v_depth: Vec<f32> =
                (0..n).map(|p| if p < n / 4 { 0.0 } else { rng.uniform(-0.1, 0.1) as f32 }).collect();
            let sg = rasterize_backward(
                &state,
                &ImageCotangents { v_color: &v_color, v_depth: Some(&v_depth), v_occupancy: None },
            );
            let kept = (0..g.len()).filter(|&i| has_backward(i, &state, &sg)).count();
            let visible = state.splats.iter().filter(|s| s.is_visible()).count();
            assert!(kept > 500 && kept < visible, "the test needs both kinds: {kept} of {visible} visible");

            let (fast, fast_pose) = project_backward(&g, &state, &sg);
            let (plain, plain_pose) = project_backward_scalar(&g, &state, &sg);
            assert_eq!(fast_pose.map(f64::to_bits), plain_pose.map(f64::to_bits));
            assert_eq!(project_backward_pose(&g, &state, &sg).map(f64::to_bits), plain_pose.map(f64::to_bits));
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
            assert_eq!(bits(fast.v_means.as_flattened()), bits(plain.v_means.as_flattened()));
            assert_eq!(bits(fast.v_log_scales.as_flattened()), bits(plain.v_log_scales.as_flattened()));
            assert_eq!(bits(fast.v_quats.as_flattened()), bits(plain.v_quats.as_flattened()));
            assert_eq!(bits(&fast.v_raw_opacities), bits(&plain.v_raw_opacities));
            assert_eq!(bits(&fast.v_sh), bits(&plain.v_sh));
        }
    }
}
