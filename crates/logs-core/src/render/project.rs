//! Stage 1 of rendering: project each 3-D Gaussian to a 2-D screen-space Gaussian (EWA splatting, 3DGS
//! conventions).
//!
//! Contract, per Gaussian `i`:
//! - `p = W·μ + t` in the camera (OpenCV axes); culled when `z < near` or `z > far`.
//! - `Σ = R S Sᵀ Rᵀ`, `Σ_cam = W Σ Wᵀ`, `Σ' = J Σ_cam Jᵀ + 0.3·I` where `J` is the pinhole Jacobian at the mean with
//!   `x/z`, `y/z` clamped to the frustum widened by 30 % of the half field of view on each side (3DGS), and
//!   `0.3 px²` is the 3DGS low-pass dilation. The conic is `Σ'⁻¹`; culled when `det Σ' ≤ 0`.
//! - mean `(fx·x/z + cx, fy·y/z + cy)` (unclamped), depth `z`, opacity `sigmoid(raw)`, colour
//!   `max(0, SH(d) + 0.5)` with `d = (μ − camera centre)/‖·‖`.
//! - The screen-space extent is the exact bounding box of the ellipse where `opacity·G ≥ 1/255`, i.e.
//!   `dᵀ Σ'⁻¹ d ≤ 2 ln(255·opacity)`: outside it the rasterizer would skip the Gaussian anyway, so binning by it
//!   changes no pixel. Gaussians with `opacity < 1/255` never contribute and are culled.
//!
//! A Gaussian whose mean lies so far outside the image that an upper bound of its bounding box misses it is
//! culled before its covariance and colour are computed (`surely_outside`): the same splats, most of a map's
//! projection cost saved when the view sees a part of it.
//!
//! [`project`] and [`project_prepared`] run eight Gaussians at a time: the early test (`surely_outside_x8`),
//! then the Gaussians it keeps, packed, through the covariance, conic and colour (`project_x8`). Each lane does
//! the scalar path's operations in its order, so the splats are those of [`splat`] bit for bit (tested). The
//! pose tangents and the projection backward recompute eight at a time the same way (`project_x8`'s
//! `view_terms_x8`), each tested against its scalar twin on `intermediates`.
//!
//! `intermediates` is generic over the float type: the scalar path runs it in f32, the plain reference renderer
//! and the finite-difference tests in f64, so all of them render the very same function.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, RealField, Vector3};
use rayon::prelude::*;
use wide::f32x8;

use crate::camera::Camera;
use crate::gaussians::{GaussianSet, Gaussians};
use crate::se3::Pose;
use crate::sh;
use crate::unwritten::{filled, Unwritten};

use super::project_x8::{local_covariance_x8, mat_vec, padded_group, splat_matrix, splats_x8, Lanes};

/// Rendering settings shared by all stages.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    /// Background colour added with the final transmittance.
    pub background: [f32; 3],
    /// Gaussians whose camera-space depth is below `near` or above `far` are culled.
    pub near: f32,
    pub far: f32,
    /// Highest SH degree evaluated (training raises it step by step; coefficients above stay unused).
    pub sh_degree_limit: usize,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self { background: [0.0; 3], near: 0.01, far: 1e10, sh_degree_limit: 3 }
    }
}

impl RenderSettings {
    /// The SH degree actually evaluated for a map of `degree`.
    pub fn sh_degree(&self, degree: usize) -> usize {
        degree.min(self.sh_degree_limit)
    }
}

/// Alpha below which a Gaussian is skipped at a pixel (3DGS).
pub const ALPHA_MIN: f32 = 1.0 / 255.0;
/// Alpha is clamped to this (3DGS).
pub const ALPHA_MAX: f32 = 0.99;
/// Compositing stops before a Gaussian that would bring the transmittance below this (3DGS).
pub const T_MIN: f32 = 1e-4;
/// Screen-space dilation added to the 2-D covariance diagonal, px² (3DGS low-pass filter).
pub const COV2D_DILATION: f64 = 0.3;
/// Extra fraction of the half field of view the Jacobian clamp allows beyond the image (3DGS: 1.3×).
pub const FRUSTUM_MARGIN: f64 = 0.3;

/// One projected Gaussian, as the rasterizer reads it (one cache line).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(64))]
pub struct Splat {
    pub mean2d: [f32; 2],
    /// Upper triangle `(a, b, c)` of the conic `Σ'⁻¹ = [[a, b], [b, c]]`.
    pub conic: [f32; 3],
    pub depth: f32,
    pub opacity: f32,
    pub color: [f32; 3],
    /// Tile range `[x0, x1) × [y0, y1)`; empty when culled.
    pub tiles: [u32; 4],
    /// Half-widths of the pixel bounding box (for row-restricted rasterization).
    pub extent: [f32; 2],
}

impl Splat {
    pub fn is_visible(&self) -> bool {
        self.tiles[0] < self.tiles[2] && self.tiles[1] < self.tiles[3]
    }
}

/// The camera pose in the float type of a computation.
#[derive(Clone, Copy, Debug)]
pub struct View<T: RealField + Copy> {
    pub rotation: Matrix3<T>,
    pub translation: Vector3<T>,
    pub center: Vector3<T>,
    pub fx: T,
    pub fy: T,
    pub cx: T,
    pub cy: T,
    /// Clamp limits of `x/z` (negative side, positive side) and `y/z`.
    pub lim_x: (T, T),
    pub lim_y: (T, T),
}

impl<T: RealField + Copy> View<T> {
    pub fn new(camera: &Camera, cam_from_world: &Pose) -> Self {
        let cv = |x: f64| -> T { nalgebra::convert(x) };
        let (w, h) = (camera.width as f64, camera.height as f64);
        let (tan_x, tan_y) = (0.5 * w / camera.fx, 0.5 * h / camera.fy);
        Self {
            rotation: cam_from_world.rotation.map(cv),
            translation: cam_from_world.translation.map(cv),
            center: cam_from_world.camera_center().map(cv),
            fx: cv(camera.fx),
            fy: cv(camera.fy),
            cx: cv(camera.cx),
            cy: cv(camera.cy),
            lim_x: (
                cv(camera.cx / camera.fx + FRUSTUM_MARGIN * tan_x),
                cv((w - camera.cx) / camera.fx + FRUSTUM_MARGIN * tan_x),
            ),
            lim_y: (
                cv(camera.cy / camera.fy + FRUSTUM_MARGIN * tan_y),
                cv((h - camera.cy) / camera.fy + FRUSTUM_MARGIN * tan_y),
            ),
        }
    }
}

/// Everything the projection of one Gaussian computes; the backward pass recomputes and reuses it.
#[derive(Clone, Copy, Debug)]
pub struct Intermediates<T: RealField + Copy> {
    pub quat_norm: T,
    /// Normalised quaternion (w, x, y, z).
    pub quat: [T; 4],
    pub rot: Matrix3<T>,
    pub scales: Vector3<T>,
    pub cov3d: Matrix3<T>,
    pub p_cam: Vector3<T>,
    pub opacity: T,
    /// What depends on the view beyond `p_cam`.
    pub view: ViewTerms<T>,
}

#[inline(always)]
fn cv<T: RealField + Copy>(x: f64) -> T {
    nalgebra::convert(x)
}

/// Rotation matrix of a unit quaternion (w, x, y, z).
#[inline]
pub fn quat_to_rotation<T: RealField + Copy>(q: [T; 4]) -> Matrix3<T> {
    let [w, x, y, z] = q;
    let one = T::one();
    let two = cv::<T>(2.0);
    Matrix3::new(
        one - two * (y * y + z * z),
        two * (x * y - w * z),
        two * (x * z + w * y),
        two * (x * y + w * z),
        one - two * (x * x + z * z),
        two * (y * z - w * x),
        two * (x * z - w * y),
        two * (y * z + w * x),
        one - two * (x * x + y * y),
    )
}

/// `sigmoid(raw)`, the opacity of a raw opacity.
#[inline(always)]
pub(crate) fn sigmoid<T: RealField + Copy>(raw: T) -> T {
    T::one() / (T::one() + (-raw).exp())
}

/// `exp(2·max log scale)`: the largest variance of a Gaussian's covariance (an eigenvalue of `Σ`).
#[inline(always)]
fn largest_variance(log_scales: [f32; 3]) -> f32 {
    (2.0 * log_scales[0].max(log_scales[1]).max(log_scales[2])).exp()
}

/// Gaussian `i`'s mean in the camera: `p = W·μ + t`.
#[inline(always)]
fn camera_space_mean<T: RealField + Copy>(gaussians: &GaussianSet<T>, i: usize, view: &View<T>) -> Vector3<T> {
    let m = gaussians.means[i];
    view.rotation * Vector3::new(m[0], m[1], m[2]) + view.translation
}

/// The view-independent frame of Gaussian `i`: `(‖q‖, q/‖q‖, R, exp(log_scales), Σ = R S Sᵀ Rᵀ)`.
#[inline]
#[allow(clippy::type_complexity)]
fn local_covariance<T: RealField + Copy>(
    gaussians: &GaussianSet<T>,
    i: usize,
) -> (T, [T; 4], Matrix3<T>, Vector3<T>, Matrix3<T>) {
    let q = gaussians.quats[i];
    let quat_norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let quat = q.map(|v| v / quat_norm);
    let rot = quat_to_rotation(quat);
    let ls = gaussians.log_scales[i];
    let scales = Vector3::new(ls[0].exp(), ls[1].exp(), ls[2].exp());
    let rs = rot * Matrix3::from_diagonal(&scales);
    (quat_norm, quat, rot, scales, rs * rs.transpose())
}

/// What projecting a Gaussian computes from the view, given its camera-space mean and world covariance.
#[derive(Clone, Copy, Debug)]
pub struct ViewTerms<T: RealField + Copy> {
    /// `x/z`, `y/z` after clamping and whether each was inside the clamp range.
    pub tan_clamped: [T; 2],
    pub tan_inside: [bool; 2],
    pub jac: Matrix2x3<T>,
    pub cov_cam: Matrix3<T>,
    pub cov2d: Matrix2<T>,
    pub conic: Matrix2<T>,
    pub mean2d: [T; 2],
    /// Unit view direction and the distance it was normalised by.
    pub dir: [T; 3],
    pub dir_len: T,
    /// `Σ_k basis_k·sh_k + 0.5` per channel, before the clamp at 0.
    pub color_unclamped: [T; 3],
}

/// [`ViewTerms`] of Gaussian `i` with camera-space mean `p_cam` and world covariance `cov3d`; `None` for a
/// degenerate screen covariance.
#[inline]
fn view_terms<T: RealField + Copy>(
    gaussians: &GaussianSet<T>,
    i: usize,
    view: &View<T>,
    settings: &RenderSettings,
    p_cam: Vector3<T>,
    cov3d: &Matrix3<T>,
) -> Option<ViewTerms<T>> {
    let z = p_cam.z;
    let clamp = |r: T, lim: (T, T)| -> (T, bool) {
        if r < -lim.0 {
            (-lim.0, false)
        } else if r > lim.1 {
            (lim.1, false)
        } else {
            (r, true)
        }
    };
    let (tx, in_x) = clamp(p_cam.x / z, view.lim_x);
    let (ty, in_y) = clamp(p_cam.y / z, view.lim_y);
    let jac = Matrix2x3::new(view.fx / z, T::zero(), -view.fx * tx / z, T::zero(), view.fy / z, -view.fy * ty / z);
    let cov_cam = view.rotation * cov3d * view.rotation.transpose();
    let mut cov2d = jac * cov_cam * jac.transpose();
    cov2d[(0, 0)] += cv(COV2D_DILATION);
    cov2d[(1, 1)] += cv(COV2D_DILATION);
    let det = cov2d[(0, 0)] * cov2d[(1, 1)] - cov2d[(0, 1)] * cov2d[(1, 0)];
    if det <= T::zero() || !det.is_finite() {
        return None;
    }
    let conic = Matrix2::new(cov2d[(1, 1)], -cov2d[(0, 1)], -cov2d[(1, 0)], cov2d[(0, 0)]) / det;
    let mean2d = [view.fx * p_cam.x / z + view.cx, view.fy * p_cam.y / z + view.cy];

    let m = gaussians.means[i];
    let offset = Vector3::new(m[0], m[1], m[2]) - view.center;
    let dir_len = offset.norm();
    let dir = if dir_len > T::zero() {
        [offset.x / dir_len, offset.y / dir_len, offset.z / dir_len]
    } else {
        [T::zero(), T::zero(), T::one()]
    };
    let degree = settings.sh_degree(gaussians.sh_degree);
    let mut basis = [T::zero(); 16];
    sh::basis(degree, dir, &mut basis);
    let coeffs = gaussians.sh_of(i);
    let mut color_unclamped = [cv::<T>(0.5); 3];
    for (k, b) in basis.iter().enumerate().take(crate::gaussians::num_sh_coeffs(degree)) {
        for (ch, out) in color_unclamped.iter_mut().enumerate() {
            *out += *b * coeffs[3 * k + ch];
        }
    }
    Some(ViewTerms {
        tan_clamped: [tx, ty],
        tan_inside: [in_x, in_y],
        jac,
        cov_cam,
        cov2d,
        conic,
        mean2d,
        dir,
        dir_len,
        color_unclamped,
    })
}

/// Project Gaussian `i`; `None` when it is culled by the near/far planes, a degenerate covariance, or an
/// opacity too low to ever reach 1/255.
#[inline]
pub fn intermediates<T: RealField + Copy>(
    gaussians: &GaussianSet<T>,
    i: usize,
    view: &View<T>,
    settings: &RenderSettings,
) -> Option<Intermediates<T>> {
    let f = |x: f32| -> T { nalgebra::convert(x as f64) };
    let p_cam = camera_space_mean(gaussians, i, view);
    let z = p_cam.z;
    if z < f(settings.near) || z > f(settings.far) {
        return None;
    }
    let opacity = sigmoid(gaussians.raw_opacities[i]);
    if opacity < f(ALPHA_MIN) {
        return None;
    }
    let (quat_norm, quat, rot, scales, cov3d) = local_covariance(gaussians, i);
    let terms = view_terms(gaussians, i, view, settings, p_cam, &cov3d)?;
    Some(Intermediates { quat_norm, quat, rot, scales, cov3d, p_cam, opacity, view: terms })
}

/// The view-independent part of projecting each Gaussian of a map — its world covariance, opacity, largest
/// variance and box level — computed once for many views: a query's refinement renders the same map 10–20
/// times, and this part (a normalised quaternion, four exponentials, `R S Sᵀ Rᵀ`) is most of a visible
/// Gaussian's projection.
/// [`project_prepared`] with it gives exactly the splats of [`project`].
#[derive(Clone, Debug)]
pub struct Prepared {
    /// Upper triangle `(00, 01, 02, 11, 12, 22)` of `Σ`.
    cov3d: Vec<[f32; 6]>,
    opacity: Vec<f32>,
    /// `exp(2·max log scale)`, the bound of the early outside test ([`surely_outside_x8`]).
    var_max: Vec<f32>,
    /// [`box_level`] of the opacity (the same bits as the scalar test's own).
    level: Vec<f32>,
}

impl Prepared {
    pub fn new(gaussians: &Gaussians) -> Self {
        let n = gaussians.len();
        let cov3d = (0..n)
            .into_par_iter()
            .with_min_len(1024)
            .map(|i| {
                let c = local_covariance(gaussians, i).4;
                [c[(0, 0)], c[(0, 1)], c[(0, 2)], c[(1, 1)], c[(1, 2)], c[(2, 2)]]
            })
            .collect();
        let opacity: Vec<f32> =
            gaussians.raw_opacities.par_iter().with_min_len(4096).map(|&raw| sigmoid(raw)).collect();
        let var_max = gaussians.log_scales.par_iter().with_min_len(4096).map(|&ls| largest_variance(ls)).collect();
        let level = opacity.par_iter().with_min_len(4096).map(|&o| box_level(o)).collect();
        Self { cov3d, opacity, var_max, level }
    }

    /// The number of Gaussians it was prepared for.
    pub fn len(&self) -> usize {
        self.opacity.len()
    }

    pub fn is_empty(&self) -> bool {
        self.opacity.is_empty()
    }

    fn cov3d(&self, i: usize) -> Matrix3<f32> {
        let [a, b, c, d, e, f] = self.cov3d[i];
        Matrix3::new(a, b, c, b, d, e, c, e, f)
    }
}

/// Side length of a square tile, in pixels.
pub const TILE: u32 = 16;

/// Bounding-box half-widths are widened by this relative margin, plus [`OUTSIDE_SLACK_PX`], in
/// [`surely_outside`]: far more than the f32 rounding of the covariance products they bound.
const OUTSIDE_MARGIN: f32 = 0.01;
const OUTSIDE_SLACK_PX: f32 = 0.1;

/// Whether Gaussian `i` is culled by [`splat`] for a reason [`surely_outside`] can tell without the
/// covariance, SH colour or conic: behind the near plane, beyond the far one, too transparent, or so far
/// outside the image that an upper bound of its bounding box misses it. The bound: the box half-width
/// `√(level·Σ'₀₀)` with `Σ'₀₀ = j₀ᵀ Σ_cam j₀ + 0.3 ≤ ‖j₀‖²·σ_max² + 0.3`, `j₀ = (fx/z, 0, −fx·x/z)` the first row
/// of the (clamped) pinhole Jacobian and `σ_max` the largest scale (`Σ_cam`'s largest eigenvalue is `σ_max²`);
/// the same for `y`. It only ever says `true` where `splat` returns an empty tile range, so skipping the rest
/// changes no splat that reaches the image — and most of a map is outside any one view.
#[inline]
fn surely_outside(
    gaussians: &Gaussians,
    i: usize,
    view: &View<f32>,
    camera: &Camera,
    settings: &RenderSettings,
) -> bool {
    let p_cam = camera_space_mean(gaussians, i, view);
    let opacity = sigmoid(gaussians.raw_opacities[i]);
    let var_max = largest_variance(gaussians.log_scales[i]);
    let z = p_cam.z;
    if z < settings.near || z > settings.far {
        return true;
    }
    if opacity < ALPHA_MIN {
        return true;
    }
    let tx = (p_cam.x / z).clamp(-view.lim_x.0, view.lim_x.1);
    let ty = (p_cam.y / z).clamp(-view.lim_y.0, view.lim_y.1);
    let (jx, jy) = (view.fx / z, view.fy / z);
    let level = box_level(opacity);
    let half_width = |j: f32, t: f32| {
        let var = j * j * (1.0 + t * t) * var_max + COV2D_DILATION as f32;
        box_half_width(level, var) * (1.0 + OUTSIDE_MARGIN) + OUTSIDE_SLACK_PX
    };
    let mean = [view.fx * p_cam.x / z + view.cx, view.fy * p_cam.y / z + view.cy];
    box_misses_image(mean, [half_width(jx, tx), half_width(jy, ty)], camera)
}

/// [`surely_outside`] of the eight Gaussians `i0..i0 + 8` (bit `l` for `i0 + l`; lanes past the end of the
/// map are set), given their opacities, largest variances and box levels (lanes past the end: 0): the same
/// operations lane for lane, so the same answers, eight at a time.
#[inline]
#[allow(clippy::too_many_arguments)]
fn surely_outside_x8(
    gaussians: &Gaussians,
    i0: usize,
    opacity: f32x8,
    var_max: f32x8,
    level: f32x8,
    view: &View<f32>,
    camera: &Camera,
    settings: &RenderSettings,
) -> u32 {
    let n = (gaussians.len() - i0).min(8);
    let m: [f32x8; 3] = std::array::from_fn(|k| {
        f32x8::from(std::array::from_fn::<f32, 8, _>(|l| if l < n { gaussians.means[i0 + l][k] } else { 0.0 }))
    });
    // `camera_space_mean`'s `W·μ + t`, in its order.
    let w_m = mat_vec(&splat_matrix(&view.rotation), &m);
    let p: [f32x8; 3] = std::array::from_fn(|row| w_m[row] + f32x8::splat(view.translation[row]));
    let z = p[2];
    let culled = z.simd_lt(f32x8::splat(settings.near))
        | z.simd_gt(f32x8::splat(settings.far))
        | opacity.simd_lt(f32x8::splat(ALPHA_MIN));
    let clamp = |t: f32x8, lim: (f32, f32)| {
        // `f32::clamp(t, lo, hi)`'s answers: lo below lo, hi above hi, else t (NaN passes through in both).
        let t = t.simd_lt(f32x8::splat(-lim.0)).select(f32x8::splat(-lim.0), t);
        t.simd_gt(f32x8::splat(lim.1)).select(f32x8::splat(lim.1), t)
    };
    let tx = clamp(p[0] / z, view.lim_x);
    let ty = clamp(p[1] / z, view.lim_y);
    let (jx, jy) = (f32x8::splat(view.fx) / z, f32x8::splat(view.fy) / z);
    let half_width = |j: f32x8, t: f32x8| {
        let var = j * j * (f32x8::ONE + t * t) * var_max + f32x8::splat(COV2D_DILATION as f32);
        ((level * var).sqrt() * f32x8::splat(1.0001) + f32x8::splat(0.01)) * f32x8::splat(1.0 + OUTSIDE_MARGIN)
            + f32x8::splat(OUTSIDE_SLACK_PX)
    };
    let (ex, ey) = (half_width(jx, tx), half_width(jy, ty));
    let mx = f32x8::splat(view.fx) * p[0] / z + f32x8::splat(view.cx);
    let my = f32x8::splat(view.fy) * p[1] / z + f32x8::splat(view.cy);
    let (w, h) = (f32x8::splat(camera.width as f32), f32x8::splat(camera.height as f32));
    // `box_misses_image`: NaN compares false, a miss.
    let inside =
        (mx + ex).simd_ge(f32x8::ZERO) & (mx - ex).simd_le(w) & (my + ey).simd_ge(f32x8::ZERO) & (my - ey).simd_le(h);
    let outside = culled | !inside;
    // Lanes past the end are culled already (opacity 0); the mask says so without relying on it.
    outside.to_bitmask() | (u32::MAX << n) & 0xff
}

/// The level of `dᵀ Σ'⁻¹ d` where `opacity·G = 1/255`: the edge of a splat's bounding box.
#[inline(always)]
fn box_level(opacity: f32) -> f32 {
    2.0 * (opacity / ALPHA_MIN).ln()
}

/// Half-width of the bounding box along an axis of screen variance `variance`, with a hair of margin for
/// rounding.
#[inline(always)]
fn box_half_width(level: f32, variance: f32) -> f32 {
    (level * variance).sqrt() * 1.0001 + 0.01
}

/// Whether the box `mean ± half` misses the image. NaN (a degenerate Gaussian) compares false: a miss.
#[inline(always)]
fn box_misses_image(mean: [f32; 2], half: [f32; 2], camera: &Camera) -> bool {
    let ([mx, my], [ex, ey]) = (mean, half);
    let (w, h) = (camera.width as f32, camera.height as f32);
    !(mx + ex >= 0.0 && mx - ex <= w && my + ey >= 0.0 && my - ey <= h)
}

/// The splat of Gaussian `i` (culled splats have an empty tile range).
#[inline]
pub fn splat(gaussians: &Gaussians, i: usize, view: &View<f32>, camera: &Camera, settings: &RenderSettings) -> Splat {
    if surely_outside(gaussians, i, view, camera, settings) {
        return Splat::default();
    }
    splat_projected(gaussians, i, view, camera, settings)
}

/// [`splat`] without the early [`surely_outside`] test: every Gaussian through [`intermediates`].
#[inline]
fn splat_projected(
    gaussians: &Gaussians,
    i: usize,
    view: &View<f32>,
    camera: &Camera,
    settings: &RenderSettings,
) -> Splat {
    let Some(it) = intermediates::<f32>(gaussians, i, view, settings) else {
        return Splat::default();
    };
    let v = &it.view;
    splat_of(v.mean2d, &v.cov2d, &v.conic, it.p_cam.z, it.opacity, box_level(it.opacity), v.color_unclamped, camera)
}

/// The camera-space mean and [`ViewTerms`] of a Gaussian that projects (the near/far and opacity culls of
/// [`intermediates`] passed), with its world covariance from `prepared` when given: those of
/// [`intermediates`], bit for bit.
pub(crate) fn view_intermediates(
    gaussians: &Gaussians,
    prepared: Option<&Prepared>,
    i: usize,
    view: &View<f32>,
    settings: &RenderSettings,
) -> Option<(Vector3<f32>, ViewTerms<f32>)> {
    let p_cam = camera_space_mean(gaussians, i, view);
    let cov3d = prepared.map_or_else(|| local_covariance(gaussians, i).4, |p| p.cov3d(i));
    view_terms(gaussians, i, view, settings, p_cam, &cov3d).map(|v| (p_cam, v))
}

/// The splat of a projected Gaussian, or an empty one when its bounding box misses the image.
#[inline]
#[allow(clippy::too_many_arguments)]
pub(super) fn splat_of(
    mean2d: [f32; 2],
    cov2d: &Matrix2<f32>,
    conic: &Matrix2<f32>,
    depth: f32,
    opacity: f32,
    level: f32,
    color_unclamped: [f32; 3],
    camera: &Camera,
) -> Splat {
    // Ellipse bounding box at the level set where opacity·G = 1/255 (`level` = `box_level(opacity)`).
    let (ex, ey) = (box_half_width(level, cov2d[(0, 0)]), box_half_width(level, cov2d[(1, 1)]));
    let [mx, my] = mean2d;
    if box_misses_image(mean2d, [ex, ey], camera) {
        return Splat::default();
    }
    let tiles_x = camera.width.div_ceil(TILE);
    let tiles_y = camera.height.div_ceil(TILE);
    let tile = TILE as f32;
    let x0 = ((mx - ex) / tile).floor().max(0.0) as u32;
    let y0 = ((my - ey) / tile).floor().max(0.0) as u32;
    let x1 = (((mx + ex) / tile).floor() as u32 + 1).min(tiles_x);
    let y1 = (((my + ey) / tile).floor() as u32 + 1).min(tiles_y);
    Splat {
        mean2d,
        conic: [conic[(0, 0)], conic[(0, 1)], conic[(1, 1)]],
        depth,
        opacity,
        color: color_unclamped.map(|c| c.max(0.0)),
        tiles: [x0, y0, x1, y1],
        extent: [ex, ey],
    }
}

/// Project all Gaussians in parallel. `[N]` splats, index-aligned with the Gaussians.
pub fn project(gaussians: &Gaussians, camera: &Camera, cam_from_world: &Pose, settings: &RenderSettings) -> Vec<Splat> {
    project_chunks(gaussians, None, camera, cam_from_world, settings)
}

/// [`project`] with the view-independent part from `prepared` (made by [`Prepared::new`] for these Gaussians):
/// the same splats, bit for bit.
pub fn project_prepared(
    gaussians: &Gaussians,
    prepared: &Prepared,
    camera: &Camera,
    cam_from_world: &Pose,
    settings: &RenderSettings,
) -> Vec<Splat> {
    assert_eq!(prepared.len(), gaussians.len(), "Prepared made for another map");
    project_chunks(gaussians, Some(prepared), camera, cam_from_world, settings)
}

/// The world covariances (upper triangles) of Gaussians `index`, from `prepared` when given: those of
/// `local_covariance` either way.
pub(crate) fn cov3d_x8(gaussians: &Gaussians, prepared: Option<&Prepared>, index: &[usize; 8]) -> [f32x8; 6] {
    match prepared {
        Some(prepared) => {
            let c: [[f32; 6]; 8] = std::array::from_fn(|l| prepared.cov3d[index[l]]);
            std::array::from_fn(|k| f32x8::from(std::array::from_fn::<f32, 8, _>(|l| c[l][k])))
        }
        None => local_covariance_x8(gaussians, index),
    }
}

/// The first `values.len()` (at most 8) lanes from `values`, the others 0.
#[inline(always)]
fn zero_padded(values: &[f32]) -> f32x8 {
    f32x8::from(std::array::from_fn::<f32, 8, _>(|l| values.get(l).copied().unwrap_or(0.0)))
}

/// Gaussians per parallel task of the projection.
const CHUNK: usize = 1024;

/// The splats of all Gaussians, a chunk per task: the early test eight at a time, its inputs (opacity, largest
/// variance, box level) from `prepared` or computed as [`Prepared::new`] computes them, then the Gaussians it
/// keeps, eight at a time through [`splats_x8`] with their world covariances ([`cov3d_x8`]).
fn project_chunks(
    gaussians: &Gaussians,
    prepared: Option<&Prepared>,
    camera: &Camera,
    cam_from_world: &Pose,
    settings: &RenderSettings,
) -> Vec<Splat> {
    let view = View::<f32>::new(camera, cam_from_world);
    // Not filled first: each task fills its own chunk (while it is in its cache), then writes the kept splats.
    let poison = Splat { depth: f32::NAN, ..Splat::default() };
    let mut splats = Unwritten::new(gaussians.len(), poison);
    splats.slots().par_chunks_mut(CHUNK).enumerate().for_each(|(c, out)| {
        let out = filled(out, Splat::default());
        let (first, len) = (CHUNK * c, out.len());
        let (mut opacity, mut var_max, mut level) = ([0.0f32; CHUNK], [0.0f32; CHUNK], [0.0f32; CHUNK]);
        match prepared {
            Some(p) => {
                opacity[..len].copy_from_slice(&p.opacity[first..first + len]);
                var_max[..len].copy_from_slice(&p.var_max[first..first + len]);
                level[..len].copy_from_slice(&p.level[first..first + len]);
            }
            None => {
                for j in 0..len {
                    opacity[j] = sigmoid(gaussians.raw_opacities[first + j]);
                    var_max[j] = largest_variance(gaussians.log_scales[first + j]);
                    level[j] = box_level(opacity[j]);
                }
            }
        }
        // Most of a map fails the early test in any one view: the rest is packed so that all eight lanes work.
        let mut kept = [0usize; CHUNK];
        let mut num_kept = 0;
        for j0 in (0..len).step_by(8) {
            let lanes = j0..(j0 + 8).min(len);
            let (o, v, l) = (&opacity[lanes.clone()], &var_max[lanes.clone()], &level[lanes.clone()]);
            let outside = surely_outside_x8(
                gaussians,
                first + j0,
                zero_padded(o),
                zero_padded(v),
                zero_padded(l),
                &view,
                camera,
                settings,
            );
            for j in lanes {
                if outside >> (j - j0) & 1 == 0 {
                    kept[num_kept] = first + j;
                    num_kept += 1;
                }
            }
        }
        for group in kept[..num_kept].chunks(8) {
            let index = padded_group(group);
            let lanes = Lanes {
                index,
                cov3d: cov3d_x8(gaussians, prepared, &index),
                opacity: index.map(|i| opacity[i - first]),
                level: index.map(|i| level[i - first]),
            };
            splats_x8(gaussians, &lanes, group.len(), &view, camera, settings, |l, splat| {
                out[index[l] - first] = splat
            });
        }
    });
    // SAFETY: the chunks cover the buffer, and each task filled its own.
    unsafe { splats.assume_written() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{wide_view_scene, SceneSpec};

    /// Gaussians spread over a view three times wider than the camera's, large ones included, so that many
    /// straddle the image border or lie just outside it.
    fn straddling_scene() -> (Gaussians, Camera, Pose) {
        let spec = SceneSpec {
            count: 20_000,
            sh_degree: 3,
            depth: (0.05, 8.0),
            log_scale: (-5.0, 0.0),
            raw_opacity: (-7.0, 4.0),
            sh_rest: 0.2,
        };
        let (g, camera) = wide_view_scene(7, &spec);
        (g, camera, Pose::identity())
    }

    #[test]
    fn surely_outside_only_skips_gaussians_the_full_projection_culls() {
        let (g, camera, pose) = straddling_scene();
        let settings = RenderSettings::default();
        let view = View::<f32>::new(&camera, &pose);
        let (mut skipped, mut culled) = (0, 0);
        for i in 0..g.len() {
            let full = splat_projected(&g, i, &view, &camera, &settings);
            culled += usize::from(!full.is_visible());
            if surely_outside(&g, i, &view, &camera, &settings) {
                skipped += 1;
                assert!(!full.is_visible(), "Gaussian {i} skipped but visible: {full:?}");
            }
            assert_eq!(splat(&g, i, &view, &camera, &settings).tiles, full.tiles, "Gaussian {i}");
        }
        // The test has teeth only if the early test does skip most of what the full projection culls.
        assert!(skipped > culled * 3 / 4, "skipped {skipped} of {culled} culled");
        assert!(culled < g.len(), "some Gaussians must be visible");
    }

    #[test]
    fn the_eight_lane_early_test_answers_as_the_scalar_one() {
        let (g, camera, _) = straddling_scene();
        let prepared = Prepared::new(&g);
        let settings = RenderSettings { near: 0.3, far: 7.0, ..Default::default() };
        let turned = Pose::new(
            nalgebra::Rotation3::from_euler_angles(-0.2, 0.3, 0.1).into_inner(),
            nalgebra::Vector3::new(-0.2, 0.1, 0.4),
        )
        .unwrap();
        let mut outside = 0;
        for pose in [Pose::identity(), turned] {
            let view = View::<f32>::new(&camera, &pose);
            // Blocks of 8 from 0, and one starting 4 before the end, whose last 4 lanes lie past the map.
            for i0 in (0..g.len()).step_by(8).chain([g.len() - 4]) {
                let lanes = |v: &[f32]| zero_padded(&v[i0..(i0 + 8).min(g.len())]);
                let (opacity, var_max, level) =
                    (lanes(&prepared.opacity), lanes(&prepared.var_max), lanes(&prepared.level));
                let bits = surely_outside_x8(&g, i0, opacity, var_max, level, &view, &camera, &settings);
                for l in 0..8 {
                    let want = i0 + l >= g.len() || surely_outside(&g, i0 + l, &view, &camera, &settings);
                    assert_eq!(bits >> l & 1 == 1, want, "Gaussian {}", i0 + l);
                    outside += usize::from(want && i0 + l < g.len());
                }
            }
        }
        assert!(outside > 1000 && outside < 2 * g.len() * 9 / 10, "the scene must have Gaussians both ways: {outside}");
    }

    /// A splat as bits: equal floats are not enough for "the same render".
    fn splat_bits(s: &Splat) -> ([u32; 7], [u32; 3], [u32; 4], [u32; 2]) {
        let f = [s.mean2d[0], s.mean2d[1], s.conic[0], s.conic[1], s.conic[2], s.depth, s.opacity];
        (f.map(f32::to_bits), s.color.map(f32::to_bits), s.tiles, s.extent.map(f32::to_bits))
    }

    #[test]
    fn the_eight_lane_projection_gives_the_scalar_splats_bit_for_bit() {
        let (g, camera, _) = straddling_scene();
        let turned = Pose::new(
            nalgebra::Rotation3::from_euler_angles(0.3, 0.2, -0.1).into_inner(),
            nalgebra::Vector3::new(-0.1, 0.2, 0.1),
        )
        .unwrap();
        for (pose, degree) in [(Pose::identity(), 3), (turned, 3), (turned, 2), (turned, 1), (Pose::identity(), 0)] {
            let settings = RenderSettings { sh_degree_limit: degree, ..Default::default() };
            let view = View::<f32>::new(&camera, &pose);
            let fast = project(&g, &camera, &pose, &settings);
            let mut visible = 0;
            for (i, s) in fast.iter().enumerate() {
                let plain = splat_projected(&g, i, &view, &camera, &settings);
                assert_eq!(splat_bits(s), splat_bits(&plain), "Gaussian {i}, degree {degree}");
                visible += usize::from(s.is_visible());
            }
            assert!(visible > 1000 && visible < g.len() / 2, "the test needs both kinds: {visible} visible");
        }
    }

    #[test]
    fn prepared_projection_gives_the_same_splats_bit_for_bit() {
        let (g, camera, _) = straddling_scene();
        let prepared = Prepared::new(&g);
        let settings = RenderSettings { sh_degree_limit: 2, ..Default::default() };
        let turned = Pose::new(
            nalgebra::Rotation3::from_euler_angles(0.1, -0.2, 0.05).into_inner(),
            nalgebra::Vector3::new(0.3, -0.1, 0.2),
        )
        .unwrap();
        for pose in [Pose::identity(), turned] {
            let plain = project(&g, &camera, &pose, &settings);
            let fast = project_prepared(&g, &prepared, &camera, &pose, &settings);
            assert!(plain.iter().filter(|s| s.is_visible()).count() > 1000, "the test needs visible splats");
            for (i, (a, b)) in plain.iter().zip(&fast).enumerate() {
                assert_eq!(splat_bits(a), splat_bits(b), "Gaussian {i}");
            }
        }
    }
}
