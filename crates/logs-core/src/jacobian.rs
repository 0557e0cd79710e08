//! Per-pixel pose Jacobians of the rendered images, by forward-mode differentiation through the renderer.
//!
//! # Contract
//! At a [`RenderState`], for every pixel: `∂colour/∂δ` (3×6), `∂depth/∂δ` (1×6) and `∂occupancy/∂δ` (1×6) with
//! respect to the pose tangent `δ = [ρ; φ]` of `cam_from_world ← Exp(δ)·cam_from_world` (left, camera frame;
//! the crate convention). Depth is the renderer's raw `Σ z α T`, occupancy `1 − T_final`. These are the exact
//! Jacobians of the function whose vector-Jacobian product [`crate::grad::backward_pose`] computes: the tile
//! lists, the skip decisions (`power > 0`, `α < 1/255`) and the early stop are held fixed (piecewise constant),
//! the derivative through `min(0.99, ·)` is zero where the clamp is active, and so is the derivative of a colour
//! channel clamped at 0. So `Jᵀv == backward_pose(v)` for every cotangent `v` (up to f32 rounding), which
//! the tests check, together with central finite differences of the f64 reference renderer.
//!
//! # Per Gaussian (f32, [`splat_tangents`])
//! With `p = W·μ + t` the camera-space mean: `∂p/∂ρ = I`, `∂p/∂φ = −[p]×`; the camera covariance moves as
//! `dΣ_cam = [φ]×Σ_cam − Σ_cam[φ]×`; the projection Jacobian `J(p)` (with its frustum clamp: a clamped `x/z`
//! is constant) moves with `p`, so `dΣ' = dJ Σ_cam Jᵀ + J dΣ_cam Jᵀ + J Σ_cam dJᵀ` and the conic
//! `d(Σ'⁻¹) = −Σ'⁻¹ dΣ' Σ'⁻¹`; the screen mean and the depth follow `p`; the colour follows the SH view
//! direction `(μ − c)/‖μ − c‖`, where the camera centre moves by `dc = −Wᵀρ` (rotations about the centre
//! leave it in place). Opacity does not depend on the pose. Refinement computes them eight splats at a time
//! (`gaussian_tangents_x8`, the same operations lane for lane as the scalar `gaussian_tangents` that
//! [`splat_tangents`] runs, tested bit for bit); the colour's part uses the SH degree the render evaluates.
//!
//! # Per pixel, front to back
//! `dα_i = α_i·dpower_i` (0 where clamped), `dC += dc_i α_i T_i + c_i dα_i T_i + c_i α_i dT_i`,
//! `dD` likewise with `z_i`, `dT_{i+1} = dT_i(1 − α_i) − T_i dα_i`, `dT_0 = 0`; at the end the background adds
//! `bg·dT_final` to the colour and `dO = −dT_final`. The walk recomputes `T` exactly as the forward pass does
//! (same f32 operations in the same order) and takes the contributing entries from the state's `n_contrib`,
//! so every decision is the forward's.
//!
//! # Layout and speed
//! Tiles run in parallel (rayon), each walking the forward's own tile list. Inside a tile, the pixels to
//! differentiate (inside the image and the caller's mask) are packed 4×2 block by 4×2 block into eight-lane
//! groups (`wide::f32x8`, pixels across lanes), so the work follows the masked pixels and a full mask gives
//! one compact block per group. Each pixel carries its 31 tangent accumulators (`T`, 6 of `dT`, 18 of `dC`,
//! 6 of `dD`, contiguous per group), updated for all six tangent components per splat (the colour's rotation
//! tangents are zero by construction and skipped; the depth accumulators only when asked for), with fused
//! multiply-adds where the build targets FMA ([`crate::fastmath::mul_add_x8`]). Tangents are computed only
//! for the splats some differentiated pixel composites (a masked query and the early stop leave many visible
//! ones out).
//! A splat is applied to a group only where the forward pass composited it: lanes on the rows of its bounding
//! box (the forward's row restriction), up to each pixel's last contributor. An entry whose row segments (the
//! bins' conservative masks) miss every group is skipped before its data are read, and so is a group it
//! misses (tested eight groups at a time), lies outside of, or counts in no lane of. The α of the groups an
//! entry reaches are computed four at a time, their exponentials interleaved (as in the rasterizer), before
//! each group's update. The list's splats and tangents are prefetched 32 entries at a time before they are
//! applied: read one by one at the head of the long per-entry work, each waited for memory (the list is in
//! depth order, scattered over the map's arrays). Pixels outside the mask get zero Jacobians.
//! [`for_each_tile`] hands each tile's Jacobians to a closure (the Gauss-Newton normal equations are reduced
//! there, per tile, without storing full-image Jacobians) and returns the results in tile order;
//! [`pose_jacobians`] assembles images.

use nalgebra::{Matrix2, Matrix2x3, Matrix3x2, Vector3};
use rayon::prelude::*;
use wide::{f32x8, u32x8};

use crate::fastmath::{mul_add_x8 as fma, prefetch};
use crate::gaussians::Gaussians;
use crate::render::project::{cov3d_x8, view_intermediates, Prepared, View, ALPHA_MAX, TILE};
use crate::render::project_x8::{colors_x8, cross, mat_mul, padded_group, transposed, view_terms_x8};
use crate::render::rasterize::{
    alpha_terms_x8n, exponent_coefs, exponent_x8, splat_rows, take_batch, transmittance_after_x8, TILE_PIXELS,
    TILE_VECS,
};
use crate::render::RenderState;
use crate::sh;
use crate::{input_error, Result};

const TS: usize = TILE as usize;
/// List entries gathered at a time by [`tile_jacobians`].
const GATHER: usize = 32;
/// Pixel groups whose α an entry computes together before their updates ([`alpha_terms_x8n`]).
const JBATCH: usize = 4;

/// Forward derivatives of one splat's screen-space parameters with respect to `δ = [ρ; φ]` (each `[6]`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SplatTangents {
    /// `∂(u, v)/∂δ` of the projected mean.
    pub mean2d: [[f32; 6]; 2],
    /// `∂(a, b, c)/∂δ` of the conic's upper triangle.
    pub conic: [[f32; 6]; 3],
    /// `∂z/∂δ` of the camera-space depth.
    pub depth: [f32; 6],
    /// `∂(r, g, b)/∂δ` of the clamped colour (zero in a channel clamped at 0).
    pub color: [[f32; 6]; 3],
}

/// The tangents of visible splat `i`, its projection made again (with the world covariance from `prepared`
/// when given: the same values).
fn gaussian_tangents(
    gaussians: &Gaussians,
    prepared: Option<&Prepared>,
    i: usize,
    view: &View<f32>,
    state: &RenderState,
) -> SplatTangents {
    let it = view_intermediates(gaussians, prepared, i, view, &state.settings);
    let (p, it) = it.expect("a visible splat projects");
    let (fx, fy) = (view.fx, view.fy);
    let (x, y, z) = (p.x, p.y, p.z);
    let z2 = z * z;
    let [tx, ty] = it.tan_clamped;
    let mut out = SplatTangents::default();
    let sigma = it.cov_cam;
    let jac = it.jac;

    // Shared by every component: Σ Jᵀ, and for the rotations the rows of J.
    let sigma_jt: Matrix3x2<f32> = sigma * jac.transpose();
    let (j0, j1) = (jac.row(0).transpose(), jac.row(1).transpose());
    for m in 0..6 {
        let e = Vector3::from_fn(|r, _| if r == m % 3 { 1.0f32 } else { 0.0 });
        // ∂p/∂ρ_m = e_m, ∂p/∂φ_m = −[p]× e_m = e_m × p.
        let dp = if m < 3 { e } else { e.cross(&p) };
        out.mean2d[0][m] = fx * dp.x / z - fx * x * dp.z / z2;
        out.mean2d[1][m] = fy * dp.y / z - fy * y * dp.z / z2;
        out.depth[m] = dp.z;

        // dJ: J00 = fx/z, J02 = −fx·tx/z, J11 = fy/z, J12 = −fy·ty/z, tx = x/z unless clamped.
        let dtx = if it.tan_inside[0] { dp.x / z - x * dp.z / z2 } else { 0.0 };
        let dty = if it.tan_inside[1] { dp.y / z - y * dp.z / z2 } else { 0.0 };
        let d_jac = Matrix2x3::new(
            -fx * dp.z / z2,
            0.0,
            -fx * (dtx / z - tx * dp.z / z2),
            0.0,
            -fy * dp.z / z2,
            -fy * (dty / z - ty * dp.z / z2),
        );
        // dΣ' = dJ Σ Jᵀ + (dJ Σ Jᵀ)ᵀ, and for a rotation J dΣ Jᵀ with dΣ = KΣ − ΣK (K = [e]×), which is
        // A + Aᵀ for A = (J K)(Σ Jᵀ) (K is antisymmetric); row r of J K is j_rᵀ K = (j_r × e)ᵀ.
        let mut half = d_jac * sigma_jt;
        if m >= 3 {
            let jk = Matrix2x3::from_rows(&[j0.cross(&e).transpose(), j1.cross(&e).transpose()]);
            half += jk * sigma_jt;
        }
        let d_cov2d: Matrix2<f32> = half + half.transpose();
        let d_conic = -(it.conic * d_cov2d * it.conic);
        out.conic[0][m] = d_conic[(0, 0)];
        out.conic[1][m] = d_conic[(0, 1)];
        out.conic[2][m] = d_conic[(1, 1)];
    }

    let degree = state.settings.sh_degree(gaussians.sh_degree);
    out.color = color_tangents(gaussians, i, degree, it.dir, it.dir_len, it.color_unclamped, view);
    out
}

/// `∂(r, g, b)/∂δ` of Gaussian `i`'s clamped colour, seen along unit direction `dir` at distance `dir_len`
/// with unclamped colour `color_unclamped`, its SH evaluated to `degree` (the render's, which
/// `RenderSettings::sh_degree_limit` may hold below the map's).
fn color_tangents(
    gaussians: &Gaussians,
    i: usize,
    degree: usize,
    dir: [f32; 3],
    dir_len: f32,
    color_unclamped: [f32; 3],
    view: &View<f32>,
) -> [[f32; 6]; 3] {
    let mut out = [[0.0; 6]; 3];
    // Only the translation moves the camera centre (dc = −Wᵀρ, so d(μ − c) = Wᵀρ).
    if degree > 0 {
        let coeffs = gaussians.sh_of(i);
        let mut dbasis = [[0.0f32; 3]; 16];
        sh::basis_grad(degree, dir, &mut dbasis);
        let d = Vector3::from(dir);
        for ch in 0..3 {
            if color_unclamped[ch] <= 0.0 {
                continue;
            }
            // ∂colour/∂dir, then through the normalisation: ∂colour/∂offset = (I − d dᵀ)·v / ‖offset‖.
            let mut v = Vector3::<f32>::zeros();
            for (k, db) in dbasis.iter().enumerate().take(crate::gaussians::num_sh_coeffs(degree)).skip(1) {
                v += Vector3::from(*db) * coeffs[3 * k + ch];
            }
            let v_offset = (v - d * d.dot(&v)) / dir_len;
            // ∂offset/∂ρ_m = Wᵀ e_m = row m of W.
            for m in 0..3 {
                let row = view.rotation.row(m).transpose();
                out[ch][m] = v_offset.dot(&row);
            }
        }
    }
    out
}

/// [`gaussian_tangents`] of the visible splats `index[..n]` into `out[..n]`, eight at a time: the same
/// operations lane for lane (nalgebra's order in every product, the unit vectors' zeros multiplied too), so
/// the same tangents bit for bit; the colour's part per lane.
fn gaussian_tangents_x8(
    gaussians: &Gaussians,
    prepared: Option<&Prepared>,
    index: &[usize; 8],
    n: usize,
    view: &View<f32>,
    state: &RenderState,
    out: &mut [SplatTangents],
) {
    let v = view_terms_x8(gaussians, index, &cov3d_x8(gaussians, prepared, index), view);
    let s = f32x8::splat;
    let (zero, one) = (f32x8::ZERO, f32x8::ONE);
    let (fx, fy) = (s(view.fx), s(view.fy));
    let [x, y, z] = v.p_cam;
    let z2 = z * z;
    let [tx, ty] = v.tan_clamped;
    let (sigma, jac, conic) = (&v.cov_cam, &v.jac, &v.conic);
    let sigma_jt = mat_mul(sigma, &transposed(jac));
    let (mut mean2d, mut d_conic, mut depth) = ([[zero; 6]; 2], [[zero; 6]; 3], [zero; 6]);
    for m in 0..6 {
        let e: [f32x8; 3] = std::array::from_fn(|r| if r == m % 3 { one } else { zero });
        let dp = if m < 3 { e } else { cross(e, v.p_cam) };
        mean2d[0][m] = fx * dp[0] / z - fx * x * dp[2] / z2;
        mean2d[1][m] = fy * dp[1] / z - fy * y * dp[2] / z2;
        depth[m] = dp[2];
        let dtx = v.tan_inside[0].select(dp[0] / z - x * dp[2] / z2, zero);
        let dty = v.tan_inside[1].select(dp[1] / z - y * dp[2] / z2, zero);
        let d_jac = [
            [s(-view.fx) * dp[2] / z2, zero, s(-view.fx) * (dtx / z - tx * dp[2] / z2)],
            [zero, s(-view.fy) * dp[2] / z2, s(-view.fy) * (dty / z - ty * dp[2] / z2)],
        ];
        let mut half = mat_mul(&d_jac, &sigma_jt);
        if m >= 3 {
            let more = mat_mul(&[cross(jac[0], e), cross(jac[1], e)], &sigma_jt);
            for (row, more_row) in half.iter_mut().zip(&more) {
                for (h, &extra) in row.iter_mut().zip(more_row) {
                    *h += extra;
                }
            }
        }
        let d_cov2d: [[f32x8; 2]; 2] = std::array::from_fn(|i| std::array::from_fn(|k| half[i][k] + half[k][i]));
        let cdc = mat_mul(&mat_mul(conic, &d_cov2d), conic);
        d_conic[0][m] = -cdc[0][0];
        d_conic[1][m] = -cdc[0][1];
        d_conic[2][m] = -cdc[1][1];
    }
    let colors = colors_x8(gaussians, index, n, v.dir, &state.settings);
    let degree = state.settings.sh_degree(gaussians.sh_degree);
    let (dir, dir_len) = (v.dir.map(|d| d.to_array()), v.dir_len.to_array());
    let arrays = |a: &[f32x8; 6]| a.map(|x| x.to_array());
    let (mean2d, d_conic, depth) = (mean2d.each_ref().map(arrays), d_conic.each_ref().map(arrays), arrays(&depth));
    let lane = |a: &[[f32; 8]; 6], l: usize| a.map(|x| x[l]);
    for (l, t) in out.iter_mut().enumerate().take(n) {
        debug_assert!(v.projects >> l & 1 == 1, "a visible splat projects");
        *t = SplatTangents {
            mean2d: [lane(&mean2d[0], l), lane(&mean2d[1], l)],
            conic: [lane(&d_conic[0], l), lane(&d_conic[1], l), lane(&d_conic[2], l)],
            depth: lane(&depth, l),
            color: color_tangents(
                gaussians,
                index[l],
                degree,
                [dir[0][l], dir[1][l], dir[2][l]],
                dir_len[l],
                colors[l],
                view,
            ),
        };
    }
}

/// Per-splat pose tangents, `[N]` index-aligned with the Gaussians (zeros for culled splats).
pub fn splat_tangents(gaussians: &Gaussians, state: &RenderState) -> Result<Vec<SplatTangents>> {
    crate::grad::check_gaussians(gaussians, state)?;
    let view = View::<f32>::new(&state.camera, &state.cam_from_world);
    Ok((0..gaussians.len())
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| {
            if state.splats[i].is_visible() {
                gaussian_tangents(gaussians, None, i, &view, state)
            } else {
                SplatTangents::default()
            }
        })
        .collect())
}

/// The tangents of the splats `used` marks, packed: splat `i`'s are `tangents[slots[i]]` (`slots` is
/// `u32::MAX` for the others). An `[N]`-aligned table would be 216 bytes per Gaussian of the map, most of it
/// zeros written and never read: 33 MB on a 153k-Gaussian map, the largest buffer of a refinement.
struct PackedTangents {
    slots: Vec<u32>,
    tangents: Vec<SplatTangents>,
}

impl PackedTangents {
    fn new(gaussians: &Gaussians, prepared: Option<&Prepared>, state: &RenderState, used: &[bool]) -> Self {
        let ids: Vec<usize> = (0..used.len()).filter(|&i| used[i]).collect();
        let mut slots = vec![u32::MAX; used.len()];
        for (k, &i) in ids.iter().enumerate() {
            slots[i] = k as u32;
        }
        let view = View::<f32>::new(&state.camera, &state.cam_from_world);
        let mut tangents = vec![SplatTangents::default(); ids.len()];
        tangents.par_chunks_mut(256).zip(ids.par_chunks(256)).for_each(|(out, ids)| {
            for (out, group) in out.chunks_mut(8).zip(ids.chunks(8)) {
                gaussian_tangents_x8(gaussians, prepared, &padded_group(group), group.len(), &view, state, out);
            }
        });
        Self { slots, tangents }
    }

    /// The tangents of used splat `id`.
    #[inline(always)]
    fn of(&self, id: u32) -> &SplatTangents {
        &self.tangents[self.slots[id as usize] as usize]
    }
}

/// Pixel blocks the eight-lane groups are packed from: 4 columns × 2 rows.
const BLOCK_COLS: usize = 4;
const BLOCK_ROWS: usize = 2;

/// The tile pixels to differentiate (inside the image and the mask) and their count, ordered block by block
/// (4×2 blocks, row-major, raster order inside a block). Packed eight at a time into lane groups, a full
/// mask gives one block per group: a splat a few pixels wide then covers most lanes of the few groups it
/// touches, where half-rows of eight would each hold a sliver of it.
fn tile_pixels(tx: u32, ty: u32, camera: &crate::Camera, mask: Option<&[bool]>) -> ([u16; TILE_PIXELS], usize) {
    let width = camera.width as usize;
    let cols = (camera.width - tx * TILE).min(TILE) as usize;
    let rows = (camera.height - ty * TILE).min(TILE) as usize;
    let mut pixels = [0u16; TILE_PIXELS];
    let mut count = 0;
    for br in (0..rows).step_by(BLOCK_ROWS) {
        for bc in (0..cols).step_by(BLOCK_COLS) {
            for r in br..(br + BLOCK_ROWS).min(rows) {
                for c in bc..(bc + BLOCK_COLS).min(cols) {
                    let o = (ty as usize * TS + r) * width + tx as usize * TS + c;
                    if mask.is_none_or(|m| m[o]) {
                        pixels[count] = (r * TS + c) as u16;
                        count += 1;
                    }
                }
            }
        }
    }
    (pixels, count)
}

/// Which splats any differentiated pixel composites — the entries of each tile's list up to the largest
/// `n_contrib` of its pixels to differentiate; only these need tangents (a masked query, or the early stop,
/// leaves many visible splats out) — and how many pixels each tile has to differentiate.
fn splats_used(state: &RenderState, mask: Option<&[bool]>) -> (Vec<bool>, Vec<usize>) {
    let bins = &state.bins;
    let width = state.camera.width as usize;
    let (last, counts): (Vec<usize>, Vec<usize>) = (0..bins.num_tiles())
        .into_par_iter()
        .map(|t| {
            let (tx, ty) = (t as u32 % bins.tiles_x, t as u32 / bins.tiles_x);
            let (pixels, count) = tile_pixels(tx, ty, &state.camera, mask);
            let last = pixels[..count]
                .iter()
                .map(|&p| {
                    let (r, c) = (p as usize / TS, p as usize % TS);
                    state.n_contrib[(ty as usize * TS + r) * width + tx as usize * TS + c] as usize
                })
                .max()
                .unwrap_or(0);
            (last, count)
        })
        .unzip();
    let mut used = vec![false; state.splats.len()];
    for (t, &n) in last.iter().enumerate() {
        for &id in &bins.tile(t)[..n] {
            used[id as usize] = true;
        }
    }
    (used, counts)
}

/// The Jacobians of one tile's pixels, planar (component-major): tile pixel `p = r·16 + c` (row `r`, column
/// `c` inside the tile) of component `m` of colour channel `ch` is `color[6·ch + m][p]`. Pixels outside the
/// image or outside the caller's mask are zero.
#[derive(Clone, Debug)]
pub struct TileJacobians {
    /// Tile column and row.
    pub tx: u32,
    pub ty: u32,
    /// Pixels of this tile inside the image (edge tiles are partial).
    pub cols: usize,
    pub rows: usize,
    /// `[18][256]`: `∂colour_ch/∂δ_m` at index `6·ch + m`.
    pub color: [[f32; TILE_PIXELS]; 18],
    /// `[6][256]`: `∂depth/∂δ_m`.
    pub depth: [[f32; TILE_PIXELS]; 6],
    /// `[6][256]`: `∂occupancy/∂δ_m`.
    pub occupancy: [[f32; TILE_PIXELS]; 6],
}

impl TileJacobians {
    /// Flat image index (`row·width + column`) of tile pixel `(r, c)`.
    #[inline]
    pub fn image_index(&self, r: usize, c: usize, width: usize) -> usize {
        (self.ty as usize * TS + r) * width + self.tx as usize * TS + c
    }

    /// `∂colour_ch/∂δ` of tile pixel `p = r·16 + c`.
    #[inline]
    pub fn color(&self, p: usize, ch: usize) -> [f32; 6] {
        std::array::from_fn(|m| self.color[6 * ch + m][p])
    }

    #[inline]
    pub fn depth(&self, p: usize) -> [f32; 6] {
        std::array::from_fn(|m| self.depth[m][p])
    }

    #[inline]
    pub fn occupancy(&self, p: usize) -> [f32; 6] {
        std::array::from_fn(|m| self.occupancy[m][p])
    }
}

/// The tangent accumulators of eight pixels (one lane each).
#[derive(Clone, Copy)]
struct Acc {
    t: f32x8,
    dt: [f32x8; 6],
    /// `6·ch + m`.
    dc: [f32x8; 18],
    dd: [f32x8; 6],
}

#[allow(clippy::too_many_arguments)]
fn tile_jacobians<const DEPTH: bool>(
    tx: u32,
    ty: u32,
    ids: &[u32],
    reach: &[u32],
    state: &RenderState,
    tangents: &PackedTangents,
    mask: Option<&[bool]>,
    out: &mut TileJacobians,
) {
    let width = state.camera.width as usize;
    let cols = (state.camera.width - tx * TILE).min(TILE) as usize;
    let rows = (state.camera.height - ty * TILE).min(TILE) as usize;
    let bg = state.settings.background;

    // The pixels to differentiate, packed block by block into eight-lane groups: the work follows the
    // masked pixels, and groups stay compact (a 4×2 block under a full mask).
    let (pixels, count) = tile_pixels(tx, ty, &state.camera, mask);
    let groups = count.div_ceil(8);
    let (x0, y0) = ((tx * TILE) as f32 + 0.5, (ty * TILE) as f32 + 0.5);
    let mut xs = [f32x8::ZERO; TILE_VECS];
    let mut rows_of = [f32x8::ZERO; TILE_VECS];
    let mut n_contrib = [f32x8::ZERO; TILE_VECS];
    // Per group: the last list entry any lane needs, its bounding box (columns, rows) inside the tile, and the
    // row segments its lanes lie in (bit `16·h + r`, as the bins' masks); `tile_segments` is their union.
    let mut group_max = [0usize; TILE_VECS];
    let mut bounds = [[0f32; 4]; TILE_VECS];
    let mut segments = [0u32; TILE_VECS];
    for k in 0..groups {
        let (mut x, mut row, mut n) = ([0f32; 8], [-1f32; 8], [0f32; 8]);
        let mut b = [f32::MAX, f32::MIN, f32::MAX, f32::MIN];
        for l in 0..8 {
            let Some(&p) = pixels[..count].get(8 * k + l) else { continue };
            let (r, c) = (p as usize / TS, p as usize % TS);
            let nc = state.n_contrib[(ty as usize * TS + r) * width + tx as usize * TS + c];
            (x[l], row[l], n[l]) = (x0 + c as f32, r as f32, nc as f32);
            group_max[k] = group_max[k].max(nc as usize);
            segments[k] |= 1 << (TS * (c / 8) + r);
            b = [b[0].min(x[l]), b[1].max(x[l]), b[2].min(r as f32), b[3].max(r as f32)];
        }
        (xs[k], rows_of[k], n_contrib[k], bounds[k]) = (f32x8::from(x), f32x8::from(row), f32x8::from(n), b);
    }

    // The same per group, as eight-lane vectors of eight groups (groups past `groups` are never reached:
    // their `group_max` is 0).
    let group_max_f: [f32x8; TILE_VECS / 8] =
        std::array::from_fn(|v| f32x8::from(std::array::from_fn::<f32, 8, _>(|l| group_max[8 * v + l] as f32)));
    let group_bounds: [[f32x8; 4]; TILE_VECS / 8] = std::array::from_fn(|v| {
        std::array::from_fn(|i| f32x8::from(std::array::from_fn::<f32, 8, _>(|l| bounds[8 * v + l][i])))
    });
    let group_segments: [u32x8; TILE_VECS / 8] =
        std::array::from_fn(|v| u32x8::from(std::array::from_fn::<u32, 8, _>(|l| segments[8 * v + l])));

    let zero = [f32x8::ZERO; 6];
    let mut acc = [Acc { t: f32x8::ONE, dt: zero, dc: [f32x8::ZERO; 18], dd: zero }; TILE_VECS];
    let alpha_max = f32x8::splat(ALPHA_MAX);
    let half = f32x8::splat(0.5);

    let max_n = group_max[..groups].iter().copied().max().unwrap_or(0);
    let tile_segments = segments[..groups].iter().fold(0, |u, &m| u | m);
    // The list's splats and tangents lie scattered over the map's arrays (the list is in depth order): they
    // are prefetched GATHER entries at a time in a short loop, whose independent loads the CPU overlaps,
    // rather than waited for one at a time at the head of the long per-entry work.
    let mut gathered_j = [0usize; GATHER];
    let mut gathered_segments = [0u32; GATHER];
    for j0 in (0..max_n).step_by(GATHER) {
        let mut n = 0;
        for j in j0..(j0 + GATHER).min(max_n) {
            // The bins' masks are conservative: where an entry's bit is clear, the forward's α is below 1/255
            // on the whole segment, so an entry reaching no segment of a group counts in none of its lanes.
            let entry_segments = reach[j] & tile_segments;
            if entry_segments != 0 {
                gathered_j[n] = j;
                gathered_segments[n] = entry_segments;
                prefetch(&state.splats[ids[j] as usize]);
                prefetch(tangents.of(ids[j]));
                n += 1;
            }
        }
        for e in 0..n {
            let (j, entry_segments) = (gathered_j[e], gathered_segments[e]);
            let (s, st) = (&state.splats[ids[j] as usize], tangents.of(ids[j]));
            // The forward pass composites a splat only on the rows of its bounding box (and its columns hold
            // every pixel where it can reach α ≥ 1/255).
            let (r0, r1) = splat_rows(s, ty);
            if r0 >= r1 {
                continue;
            }
            let (r0f, r1f) = (r0 as f32, r1 as f32);
            let (cx0, cx1) = (s.mean2d[0] - s.extent[0], s.mean2d[0] + s.extent[0]);
            // The groups this entry may reach: some lane still needs it (`j < group_max`), the segments meet,
            // and the group's box meets the splat's rows and columns. The bounds are finite (a binned splat's
            // box is), so these comparisons are the negation of a skip test. Eight groups at a time.
            let mut reach_bits = 0u64;
            let (j_f, es) = (f32x8::splat(j as f32), u32x8::splat(entry_segments));
            for v in 0..groups.div_ceil(8) {
                let b = &group_bounds[v];
                let segments_meet: f32x8 = wide::bytemuck::cast(!(group_segments[v] & es).simd_eq(u32x8::ZERO));
                let reached = j_f.simd_lt(group_max_f[v])
                    & segments_meet
                    & b[3].simd_ge(f32x8::splat(r0f))
                    & b[2].simd_lt(f32x8::splat(r1f))
                    & b[1].simd_ge(f32x8::splat(cx0))
                    & b[0].simd_le(f32x8::splat(cx1));
                reach_bits |= (reached.to_bitmask() as u64) << (8 * v);
            }
            if reach_bits == 0 {
                continue;
            }
            let [mx, my] = s.mean2d;
            let [ca, cb, cc] = s.conic.map(f32x8::splat);
            let coefs = exponent_coefs(s.conic);
            let col = s.color.map(f32x8::splat);
            let z = f32x8::splat(s.depth);
            let d_mx = st.mean2d[0].map(f32x8::splat);
            let d_my = st.mean2d[1].map(f32x8::splat);
            let d_a = st.conic[0].map(f32x8::splat);
            let d_b = st.conic[1].map(f32x8::splat);
            let d_c = st.conic[2].map(f32x8::splat);
            let d_z = st.depth.map(f32x8::splat);
            // The colour moves with the translation only (the camera centre): columns 0..3.
            let d_col: [[f32x8; 3]; 3] =
                std::array::from_fn(|ch| std::array::from_fn(|m| f32x8::splat(st.color[ch][m])));
            let entry = f32x8::splat(j as f32);
            let (row_lo, row_hi) = (f32x8::splat(r0f), f32x8::splat(r1f));
            // Their α computed JBATCH groups at a time ([`alpha_terms_x8n`]).
            while reach_bits != 0 {
                let (batch, taken) = take_batch!(reach_bits, JBATCH);
                let offsets =
                    batch.map(|k| (xs[k] - f32x8::splat(mx), (rows_of[k] + f32x8::splat(y0)) - f32x8::splat(my)));
                let [_, raws, alphas, counts] = alpha_terms_x8n::<JBATCH, true>(
                    offsets.map(|(dx, dy)| exponent_x8(coefs, dx, dy)),
                    [s.opacity; JBATCH],
                );
                for b in 0..taken {
                    let k = batch[b];
                    let (dx, dy) = offsets[b];
                    let (raw, alpha) = (raws[b], alphas[b]);
                    let in_rows = rows_of[k].simd_ge(row_lo) & rows_of[k].simd_lt(row_hi);
                    let ok = counts[b] & in_rows & entry.simd_lt(n_contrib[k]);
                    if !ok.any() {
                        continue;
                    }
                    let a = &mut acc[k];
                    let a_eff = alpha & ok;
                    // dα = α·dpower where the clamp is inactive; the lanes that do not count give exact zeros.
                    let s_alpha = alpha & (ok & raw.simd_le(alpha_max));
                    // ∂power/∂mean = (a dx + b dy, c dy + b dx); ∂power/∂(a, b, c) = (−dx²/2, −dx dy, −dy²/2).
                    let p_mx = s_alpha * (ca * dx + cb * dy);
                    let p_my = s_alpha * (cc * dy + cb * dx);
                    let p_a = -(s_alpha * half * dx * dx);
                    let p_b = -(s_alpha * dx * dy);
                    let p_c = -(s_alpha * half * dy * dy);
                    let tk = a.t;
                    let w = a_eff * tk;
                    for m in 0..6 {
                        let d_alpha =
                            fma(p_c, d_c[m], fma(p_b, d_b[m], fma(p_a, d_a[m], fma(p_my, d_my[m], p_mx * d_mx[m]))));
                        // u = d(α T) = T dα + α dT.
                        let u = fma(tk, d_alpha, a_eff * a.dt[m]);
                        for ch in 0..3 {
                            let dc = &mut a.dc[6 * ch + m];
                            // The colour moves with the translation only (the camera centre).
                            *dc = if m < 3 { fma(w, d_col[ch][m], fma(col[ch], u, *dc)) } else { fma(col[ch], u, *dc) };
                        }
                        if DEPTH {
                            a.dd[m] = fma(w, d_z[m], fma(z, u, a.dd[m]));
                        }
                        // dT_{i+1} = dT_i (1 − α) − T dα = dT_i − u.
                        a.dt[m] -= u;
                    }
                    // `T·(1 − 0) = T` where the entry does not count: a select with the old value would become a
                    // masked store, slow on AMD's Zen.
                    a.t = transmittance_after_x8(tk, alpha & ok);
                }
            }
        }
    }

    out.tx = tx;
    out.ty = ty;
    out.cols = cols;
    out.rows = rows;
    for plane in out.color.iter_mut().chain(out.depth.iter_mut()).chain(out.occupancy.iter_mut()) {
        plane.fill(0.0);
    }
    for (k, a) in acc.iter().enumerate().take(groups) {
        let lanes = (count - 8 * k).min(8);
        let group = &pixels[8 * k..8 * k + lanes];
        for m in 0..6 {
            let dtm = a.dt[m].to_array();
            for ch in 0..3 {
                let v = (a.dc[6 * ch + m] + f32x8::splat(bg[ch]) * a.dt[m]).to_array();
                for (l, &p) in group.iter().enumerate() {
                    out.color[6 * ch + m][p as usize] = v[l];
                }
            }
            let dd = a.dd[m].to_array();
            for (l, &p) in group.iter().enumerate() {
                out.depth[m][p as usize] = dd[l];
                out.occupancy[m][p as usize] = -dtm[l];
            }
        }
    }
}

/// Compute every tile's Jacobians (in parallel) and map each through `f`; the results come back in tile order
/// (row-major tiles), so a fixed-order reduction of them does not depend on the thread count. With `mask`
/// (`[H, W]`), only masked pixels are differentiated (the others are zero) and tiles without a masked pixel
/// are not computed at all (`f` is not called for them, and their slot is `None`). With `depth == false` the
/// depth Jacobians are not computed (left zero), which saves about a sixth of the work.
pub fn for_each_tile<R, F>(
    gaussians: &Gaussians,
    state: &RenderState,
    mask: Option<&[bool]>,
    depth: bool,
    f: F,
) -> Result<Vec<Option<R>>>
where
    R: Send,
    F: Fn(&TileJacobians) -> R + Sync,
{
    for_each_tile_prepared(gaussians, None, state, mask, depth, f)
}

/// [`for_each_tile`], the splats' projections made again for their tangents with the world covariances of
/// `prepared` (the map's [`Prepared`], when given): the same Jacobians, bit for bit.
pub fn for_each_tile_prepared<R, F>(
    gaussians: &Gaussians,
    prepared: Option<&Prepared>,
    state: &RenderState,
    mask: Option<&[bool]>,
    depth: bool,
    f: F,
) -> Result<Vec<Option<R>>>
where
    R: Send,
    F: Fn(&TileJacobians) -> R + Sync,
{
    crate::grad::check_gaussians(gaussians, state)?;
    if prepared.is_some_and(|p| p.len() != gaussians.len()) {
        return Err(input_error!("the prepared projection is not of these Gaussians"));
    }
    let n = state.camera.num_pixels();
    if let Some(m) = mask {
        if m.len() != n {
            return Err(input_error!("mask has {} values, expected {n} (H·W)", m.len()));
        }
    }
    let (used, pixel_counts) = splats_used(state, mask);
    let tangents = PackedTangents::new(gaussians, prepared, state, &used);
    let bins = &state.bins;
    Ok((0..bins.num_tiles())
        .into_par_iter()
        .map_init(
            || {
                Box::new(TileJacobians {
                    tx: 0,
                    ty: 0,
                    cols: 0,
                    rows: 0,
                    color: [[0.0; TILE_PIXELS]; 18],
                    depth: [[0.0; TILE_PIXELS]; 6],
                    occupancy: [[0.0; TILE_PIXELS]; 6],
                })
            },
            |buf, t| {
                let (tx, ty) = (t as u32 % bins.tiles_x, t as u32 / bins.tiles_x);
                if mask.is_some() && pixel_counts[t] == 0 {
                    return None;
                }
                if depth {
                    tile_jacobians::<true>(tx, ty, bins.tile(t), bins.tile_masks(t), state, &tangents, mask, buf);
                } else {
                    tile_jacobians::<false>(tx, ty, bins.tile(t), bins.tile_masks(t), state, &tangents, mask, buf);
                }
                Some(f(buf))
            },
        )
        .collect())
}

/// Full-image Jacobians: `color [H, W, 3, 6]`, `depth [H, W, 6]`, `occupancy [H, W, 6]`, flat row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoseJacobians {
    pub color: Vec<f32>,
    pub depth: Vec<f32>,
    pub occupancy: Vec<f32>,
}

/// The per-pixel pose Jacobians of the images rendered at `state` (see the module contract).
pub fn pose_jacobians(gaussians: &Gaussians, state: &RenderState) -> Result<PoseJacobians> {
    let n = state.camera.num_pixels();
    let width = state.camera.width as usize;
    type Pixel = (usize, [f32; 18], [f32; 6], [f32; 6]);
    let tiles: Vec<Option<Vec<Pixel>>> = for_each_tile(gaussians, state, None, true, |tj| {
        let mut px = Vec::with_capacity(tj.rows * tj.cols);
        for r in 0..tj.rows {
            for c in 0..tj.cols {
                let p = r * TS + c;
                let color: [f32; 18] = std::array::from_fn(|k| tj.color[k][p]);
                px.push((tj.image_index(r, c, width), color, tj.depth(p), tj.occupancy(p)));
            }
        }
        px
    })?;
    let mut out = PoseJacobians { color: vec![0.0; 18 * n], depth: vec![0.0; 6 * n], occupancy: vec![0.0; 6 * n] };
    for px in tiles.into_iter().flatten() {
        for (o, color, depth, occupancy) in px {
            out.color[18 * o..18 * o + 18].copy_from_slice(&color);
            out.depth[6 * o..6 * o + 6].copy_from_slice(&depth);
            out.occupancy[6 * o..6 * o + 6].copy_from_slice(&occupancy);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{project::Prepared, render, RenderSettings};
    use crate::se3::Pose;
    use crate::synthetic::{wide_view_scene, SceneSpec};

    #[test]
    fn the_eight_lane_tangents_are_the_scalar_ones_bit_for_bit() {
        // Many tangents clamped ([`wide_view_scene`]); SH degree 3 with large coefficients, so that some colour
        // channels clamp at 0.
        let spec = SceneSpec {
            count: 4000,
            sh_degree: 3,
            depth: (0.2, 8.0),
            log_scale: (-4.0, 0.0),
            raw_opacity: (-3.0, 4.0),
            sh_rest: 1.0,
        };
        let (g, camera) = wide_view_scene(11, &spec);
        let prepared = Prepared::new(&g);
        let turned = Pose::new(
            nalgebra::Rotation3::from_euler_angles(0.05, -0.1, 0.02).into_inner(),
            nalgebra::Vector3::new(0.05, -0.02, 0.1),
        )
        .unwrap();
        let settings = RenderSettings { sh_degree_limit: 2, ..Default::default() };
        let bits = |t: &SplatTangents| {
            let mut all: Vec<f32> = vec![];
            all.extend(t.mean2d.iter().flatten().chain(t.conic.iter().flatten()).copied());
            all.extend(t.depth.iter().chain(t.color.iter().flatten()).copied());
            all.into_iter().map(|v| v.to_bits()).collect::<Vec<u32>>()
        };
        // At the identity the scene's edge cases sit exactly on the clamp limits.
        for pose in [Pose::identity(), turned] {
            let (_, state) = render(&g, &camera, &pose, &settings);
            let view = View::<f32>::new(&camera, &pose);
            let visible: Vec<usize> = (0..g.len()).filter(|&i| state.splats[i].is_visible()).collect();
            assert!(visible.len() > 1000, "the test needs visible splats: {}", visible.len());
            let (mut clamped, mut dark) = (0, 0);
            for &i in &visible {
                let (_, it) = view_intermediates(&g, None, i, &view, &settings).unwrap();
                clamped += usize::from(it.tan_inside != [true; 2]);
                dark += usize::from(it.color_unclamped.iter().any(|&c| c <= 0.0));
            }
            assert!(clamped > 50 && dark > 50, "the test needs both clamps: {clamped} tangents, {dark} colours");
            for prepared in [None, Some(&prepared)] {
                // Groups of 8, the last one as long as it comes, and a short one of 3.
                for group in visible.chunks(8).chain([&visible[..3]]) {
                    let index = padded_group(group);
                    let mut fast = [SplatTangents::default(); 8];
                    gaussian_tangents_x8(&g, prepared, &index, group.len(), &view, &state, &mut fast);
                    for (l, &i) in group.iter().enumerate() {
                        let plain = gaussian_tangents(&g, prepared, i, &view, &state);
                        assert_eq!(bits(&fast[l]), bits(&plain), "Gaussian {i}");
                    }
                }
            }
        }
    }
}
