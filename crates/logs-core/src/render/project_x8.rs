//! The view-dependent part of the projection for eight Gaussians at a time: the camera-space mean, the
//! screen covariance and its conic, the screen mean and the SH colour of [`super::project::view_terms`],
//! then [`super::project::splat_of`] per lane.
//!
//! Contract: the same splats bit for bit as the scalar path. Every lane does the scalar path's operations in
//! its order, nalgebra's included: a product `A·B` of small matrices sums `A[i][k]·B[k][j]` over `k` from 0
//! up, the products with the pinhole Jacobian's zero entries too, and a norm is `√((x² + y²) + z²)`. There is
//! no fused multiply-add and no reordering, so the eight lanes are eight scalar projections.

use nalgebra::{Matrix2, Matrix3};
use wide::f32x8;

use super::project::{splat_of, RenderSettings, Splat, View, COV2D_DILATION};
use crate::camera::Camera;
use crate::gaussians::{num_sh_coeffs, Gaussians};
use crate::sh;

/// Eight Gaussians' view-independent inputs to [`splats_x8`]: their indices, the upper triangle
/// `(00, 01, 02, 11, 12, 22)` of each world covariance, each opacity and its box level. Lanes past the last
/// Gaussian of a group repeat a real one; their splats are not written.
pub(super) struct Lanes {
    pub index: [usize; 8],
    pub cov3d: [f32x8; 6],
    pub opacity: [f32; 8],
    pub level: [f32; 8],
}

/// Small matrices of eight lanes, row-major.
pub(crate) type Mat<const R: usize, const C: usize> = [[f32x8; C]; R];

/// `A·B` in nalgebra's order: each entry `Σ_k A[i][k]·B[k][j]` summed from `k = 0` up, every product made.
#[inline(always)]
pub(crate) fn mat_mul<const R: usize, const K: usize, const C: usize>(a: &Mat<R, K>, b: &Mat<K, C>) -> Mat<R, C> {
    std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            let mut sum = a[i][0] * b[0][j];
            for k in 1..K {
                sum += a[i][k] * b[k][j];
            }
            sum
        })
    })
}

/// `Aᵀ`.
#[inline(always)]
pub(crate) fn transposed<const R: usize, const C: usize>(a: &Mat<R, C>) -> Mat<C, R> {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

/// A 3×3 matrix of one view, the same in every lane.
#[inline(always)]
pub(crate) fn splat_matrix(m: &Matrix3<f32>) -> Mat<3, 3> {
    std::array::from_fn(|i| std::array::from_fn(|j| f32x8::splat(m[(i, j)])))
}

/// `A·v` in nalgebra's order (as [`mat_mul`]).
#[inline(always)]
pub(crate) fn mat_vec(a: &Mat<3, 3>, v: &[f32x8; 3]) -> [f32x8; 3] {
    std::array::from_fn(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

/// `a × b` as nalgebra's `Vector3::cross`.
#[inline(always)]
pub(crate) fn cross(a: [f32x8; 3], b: [f32x8; 3]) -> [f32x8; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Eight lanes for the Gaussians of `group` (1 to 8 of them): lanes past its end repeat its last Gaussian, so
/// that every lane computes on real data; their results are not used.
#[inline(always)]
pub(crate) fn padded_group(group: &[usize]) -> [usize; 8] {
    std::array::from_fn(|l| group[l.min(group.len() - 1)])
}

#[inline(always)]
fn lanes(f: impl Fn(usize) -> f32) -> f32x8 {
    f32x8::from(std::array::from_fn::<f32, 8, _>(f))
}

/// [`super::project::ViewTerms`] and the camera-space mean of eight Gaussians, lane by lane (all 2×2
/// matrices full, as the scalar path has them).
pub(crate) struct ViewTermsX8 {
    pub p_cam: [f32x8; 3],
    pub tan_clamped: [f32x8; 2],
    /// All bits set in a lane whose `x/z` (`y/z`) was inside the clamp range.
    pub tan_inside: [f32x8; 2],
    pub jac: [[f32x8; 3]; 2],
    pub cov_cam: [[f32x8; 3]; 3],
    /// Dilated.
    pub cov2d: [[f32x8; 2]; 2],
    pub conic: [[f32x8; 2]; 2],
    /// Bit `l` set where lane `l` projects (the scalar path's `Some`).
    pub projects: u32,
    pub mean2d: [f32x8; 2],
    pub dir: [f32x8; 3],
    pub dir_len: f32x8,
}

/// The view terms of Gaussians `index` with world covariances `cov3d` (upper triangles) — those of the
/// scalar `view_terms` lane by lane, bit for bit (the SH colour apart: [`colors_x8`]).
#[inline]
pub(crate) fn view_terms_x8(
    gaussians: &Gaussians,
    index: &[usize; 8],
    cov3d: &[f32x8; 6],
    view: &View<f32>,
) -> ViewTermsX8 {
    let s = f32x8::splat;
    let m: [f32x8; 3] = std::array::from_fn(|k| lanes(|l| gaussians.means[index[l]][k]));
    // `camera_space_mean`: `W·μ + t`.
    let w = splat_matrix(&view.rotation);
    let w_m = mat_vec(&w, &m);
    let p: [f32x8; 3] = std::array::from_fn(|row| w_m[row] + s(view.translation[row]));
    let z = p[2];
    // `view_terms`' clamp: below the lower limit, the lower limit; else above the upper one, the upper one.
    let clamp = |t: f32x8, lim: (f32, f32)| {
        let (below, above) = (t.simd_lt(s(-lim.0)), t.simd_gt(s(lim.1)));
        (below.select(s(-lim.0), above.select(s(lim.1), t)), !(below | above))
    };
    let (tx, in_x) = clamp(p[0] / z, view.lim_x);
    let (ty, in_y) = clamp(p[1] / z, view.lim_y);
    let zero = f32x8::ZERO;
    let jac = [[s(view.fx) / z, zero, s(-view.fx) * tx / z], [zero, s(view.fy) / z, s(-view.fy) * ty / z]];
    const UPPER: [[usize; 3]; 3] = [[0, 1, 2], [1, 3, 4], [2, 4, 5]];
    let sigma: Mat<3, 3> = UPPER.map(|row| row.map(|k| cov3d[k]));
    // `Σ_cam = (W·Σ)·Wᵀ`, `Σ' = (J·Σ_cam)·Jᵀ + 0.3·I`.
    let cov_cam = mat_mul(&mat_mul(&w, &sigma), &transposed(&w));
    let mut cov2d = mat_mul(&mat_mul(&jac, &cov_cam), &transposed(&jac));
    let dilation = s(COV2D_DILATION as f32);
    cov2d[0][0] += dilation;
    cov2d[1][1] += dilation;
    let [[c00, c01], [c10, c11]] = cov2d;
    let det = c00 * c11 - c01 * c10;
    // `det <= 0 || !det.is_finite()` culls: NaN compares false.
    let projects = (det.simd_gt(zero) & det.simd_lt(s(f32::INFINITY))).to_bitmask();
    let conic = [[c11 / det, -c01 / det], [-c10 / det, c00 / det]];
    let mean2d = [s(view.fx) * p[0] / z + s(view.cx), s(view.fy) * p[1] / z + s(view.cy)];

    // The unit direction from the camera centre.
    let offset: [f32x8; 3] = std::array::from_fn(|k| m[k] - s(view.center[k]));
    let dir_len = (offset[0] * offset[0] + offset[1] * offset[1] + offset[2] * offset[2]).sqrt();
    let away = dir_len.simd_gt(zero);
    let dir = [
        away.select(offset[0] / dir_len, zero),
        away.select(offset[1] / dir_len, zero),
        away.select(offset[2] / dir_len, f32x8::ONE),
    ];
    ViewTermsX8 {
        p_cam: p,
        tan_clamped: [tx, ty],
        tan_inside: [in_x, in_y],
        jac,
        cov_cam,
        cov2d,
        conic,
        projects,
        mean2d,
        dir,
        dir_len,
    }
}

/// `view_terms`' `color_unclamped` of the first `n` lanes: `Σ_k basis_k(dir)·sh_k + 0.5`, eight lanes at a
/// time. A Gaussian's coefficients are contiguous: the eight rows are loaded eight values at a time and
/// transposed, so that each product and sum is one vector operation (lanes past `n` repeat lane 0's
/// Gaussian, and their results are not used). Per lane the products and sums of the scalar projection in its
/// order (by coefficient, then channel), so the same bits.
#[inline]
pub(crate) fn colors_x8(
    gaussians: &Gaussians,
    index: &[usize; 8],
    n: usize,
    dir: [f32x8; 3],
    settings: &RenderSettings,
) -> [[f32; 3]; 8] {
    if n == 0 {
        return [[0.5; 3]; 8];
    }
    let degree = settings.sh_degree(gaussians.sh_degree);
    let basis = basis_x8(degree, dir);
    let k3 = 3 * num_sh_coeffs(degree);
    let rows: [&[f32]; 8] = std::array::from_fn(|l| &gaussians.sh_of(index[if l < n { l } else { 0 }])[..k3]);
    let mut sum = [f32x8::splat(0.5); 3];
    for j0 in (0..k3).step_by(8) {
        let m = (k3 - j0).min(8);
        // A whole block is loaded as one array: the copy of a run-time length `m` was a `memcpy` call per row
        // and block (2 % of a forward's samples).
        let block: [f32x8; 8] = std::array::from_fn(|l| {
            let row = &rows[l][j0..j0 + m];
            let mut v = [0f32; 8];
            match <&[f32; 8]>::try_from(row) {
                Ok(whole) => v = *whole,
                Err(_) => v[..m].copy_from_slice(row),
            }
            f32x8::from(v)
        });
        // `coefficient[i]`: coefficient `j0 + i` of the eight Gaussians.
        let coefficient = f32x8::transpose(block);
        for (i, c) in coefficient.iter().enumerate().take(m) {
            let j = j0 + i;
            sum[j % 3] += basis[j / 3] * *c;
        }
    }
    let sum = sum.map(|s| s.to_array());
    std::array::from_fn(|l| [sum[0][l], sum[1][l], sum[2][l]])
}

/// The splats of the first `n` Gaussians of `lanes` (which passed the near/far and opacity culls), each
/// handed to `write(lane, splat)`: those of the scalar projection, bit for bit.
#[inline]
pub(super) fn splats_x8(
    gaussians: &Gaussians,
    lanes_in: &Lanes,
    n: usize,
    view: &View<f32>,
    camera: &Camera,
    settings: &RenderSettings,
    mut write: impl FnMut(usize, Splat),
) {
    let index = &lanes_in.index;
    let v = view_terms_x8(gaussians, index, &lanes_in.cov3d, view);
    let colors = colors_x8(gaussians, index, n, v.dir, settings);
    let mean2d = v.mean2d.map(|x| x.to_array());
    let cov2d = v.cov2d.map(|row| row.map(|x| x.to_array()));
    let conic = v.conic.map(|row| row.map(|x| x.to_array()));
    let z = v.p_cam[2].to_array();
    for l in 0..n {
        if v.projects >> l & 1 == 0 {
            write(l, Splat::default());
            continue;
        }
        let cov2d = Matrix2::new(cov2d[0][0][l], cov2d[0][1][l], cov2d[1][0][l], cov2d[1][1][l]);
        let conic = Matrix2::new(conic[0][0][l], conic[0][1][l], conic[1][0][l], conic[1][1][l]);
        let (opacity, level) = (lanes_in.opacity[l], lanes_in.level[l]);
        let splat = splat_of([mean2d[0][l], mean2d[1][l]], &cov2d, &conic, z[l], opacity, level, colors[l], camera);
        write(l, splat);
    }
}

/// [`super::project::local_covariance`] of eight Gaussians: `‖q‖`, `q̂ = q/‖q‖`, `R(q̂)`, the scales, `R S`
/// and `Σ = (R S)(R S)ᵀ` (upper triangle), the exponentials per lane (the scalar path's own `f32::exp`).
pub(crate) struct LocalFrameX8 {
    pub quat_norm: f32x8,
    pub quat: [f32x8; 4],
    pub rot: [[f32x8; 3]; 3],
    pub scales: [f32x8; 3],
    pub rot_scale: [[f32x8; 3]; 3],
    pub cov3d: [f32x8; 6],
}

#[inline]
pub(crate) fn local_frame_x8(gaussians: &Gaussians, index: &[usize; 8]) -> LocalFrameX8 {
    let q: [f32x8; 4] = std::array::from_fn(|k| lanes(|l| gaussians.quats[index[l]][k]));
    let quat_norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let quat = q.map(|v| v / quat_norm);
    let [w, x, y, z] = quat;
    let (one, two) = (f32x8::ONE, f32x8::splat(2.0));
    // `quat_to_rotation`.
    let rot = [
        [one - two * (y * y + z * z), two * (x * y - w * z), two * (x * z + w * y)],
        [two * (x * y + w * z), one - two * (x * x + z * z), two * (y * z - w * x)],
        [two * (x * z - w * y), two * (y * z + w * x), one - two * (x * x + y * y)],
    ];
    let scales: [f32x8; 3] = std::array::from_fn(|k| lanes(|l| gaussians.log_scales[index[l]][k].exp()));
    // `R·diag(s)` as a matrix product, its zero entries included, then `(R S)(R S)ᵀ`.
    let zero = f32x8::ZERO;
    let diag = |k: usize, j: usize| if k == j { scales[j] } else { zero };
    let rs = mat_mul(&rot, &std::array::from_fn(|k| std::array::from_fn(|j| diag(k, j))));
    let cov = |i: usize, j: usize| rs[i][0] * rs[j][0] + rs[i][1] * rs[j][1] + rs[i][2] * rs[j][2];
    let cov3d = [cov(0, 0), cov(0, 1), cov(0, 2), cov(1, 1), cov(1, 2), cov(2, 2)];
    LocalFrameX8 { quat_norm, quat, rot, scales, rot_scale: rs, cov3d }
}

/// The world covariances (upper triangles) of [`local_frame_x8`].
#[inline]
pub(super) fn local_covariance_x8(gaussians: &Gaussians, index: &[usize; 8]) -> [f32x8; 6] {
    local_frame_x8(gaussians, index).cov3d
}

/// [`sh::basis`] of eight directions: the same expressions, constant by constant.
#[inline(always)]
fn basis_x8(degree: usize, d: [f32x8; 3]) -> [f32x8; 16] {
    let k = |x: f64| f32x8::splat(x as f32);
    let [x, y, z] = d;
    let mut out = [f32x8::ZERO; 16];
    out[0] = k(sh::C0);
    if degree == 0 {
        return out;
    }
    out[1] = -k(sh::C1) * y;
    out[2] = k(sh::C1) * z;
    out[3] = -k(sh::C1) * x;
    if degree == 1 {
        return out;
    }
    let (xx, yy, zz) = (x * x, y * y, z * z);
    out[4] = k(sh::C2[0]) * x * y;
    out[5] = k(sh::C2[1]) * y * z;
    out[6] = k(sh::C2[2]) * (k(2.0) * zz - xx - yy);
    out[7] = k(sh::C2[3]) * x * z;
    out[8] = k(sh::C2[4]) * (xx - yy);
    if degree == 2 {
        return out;
    }
    out[9] = k(sh::C3[0]) * y * (k(3.0) * xx - yy);
    out[10] = k(sh::C3[1]) * x * y * z;
    out[11] = k(sh::C3[2]) * y * (k(4.0) * zz - xx - yy);
    out[12] = k(sh::C3[3]) * z * (k(2.0) * zz - k(3.0) * xx - k(3.0) * yy);
    out[13] = k(sh::C3[4]) * x * (k(4.0) * zz - xx - yy);
    out[14] = k(sh::C3[5]) * z * (xx - yy);
    out[15] = k(sh::C3[6]) * x * (xx - k(3.0) * yy);
    out
}
