//! The fast plane sweep of one reference view (the contract is in [`crate::mvs`]).
//!
//! Layout: the reference rows are cut into bands of [`BAND_ROWS`]; each band (in parallel, on its own) warps
//! every source onto the band's rows (plus the window's margin) for one plane at a time (positions computed
//! without branches so they vectorise, then the bilinear lookups), box-filters `W`, `W²`, `I·W` and the count
//! of unseen samples (vertical sums sliding down the band, then horizontal sums of `window` taps over
//! contiguous rows), turns them into one NCC per pixel with the reference window's precomputed sum and
//! variance, folds the source's cost into a per-pixel best-`k` list (a min/max exchange network, branch-free),
//! and keeps the band's cost curve `[P, band, W]` for the winner-take-all, which reads it in blocks of pixels
//! made contiguous per pixel. Nothing is allocated inside the band loop.
//!
//! Grey images are centred on their mean first (NCC does not change) so the f32 window sums carry less
//! cancellation.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::{check_image, DepthMap, PosedImage, SweepOptions, MAX_COST, MAX_SOURCES};
use crate::camera::Camera;
use crate::{input_error, Result};

/// Reference rows per parallel work item (a fixed size, so results do not depend on the thread count).
pub const BAND_ROWS: usize = 32;
/// The largest cost buffer of one band (one per thread at a time).
const MAX_BAND_BYTES: usize = 1 << 30;

/// The inverse depths `ρ_k` of the planes, `k = 0` nearest: `1/depth_min − k·Δρ`, `Δρ` spacing them uniformly
/// down to `1/depth_max`.
pub fn plane_inverse_depths(options: &SweepOptions) -> Vec<f64> {
    let (near, far) = (1.0 / options.depth_min, 1.0 / options.depth_max);
    let step = (near - far) / (options.num_planes - 1) as f64;
    (0..options.num_planes).map(|k| near - k as f64 * step).collect()
}

fn intrinsics(c: &Camera) -> Matrix3<f64> {
    Matrix3::new(c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0)
}

/// Where reference pixels land in a source for a fronto-parallel reference plane `z = 1/ρ`: the homogeneous
/// source point of the pixel centre `p̃ = (u, v, 1)` is `A·p̃ + ρ·b`. (The ray's point at depth `z` is
/// `z·K_r⁻¹p̃`; in the source it is `z·(R K_r⁻¹p̃ + ρ t)`, and the scale `z` drops out of the projection.)
#[derive(Clone, Copy, Debug)]
pub struct PairGeometry {
    /// `K_s R K_r⁻¹`, row-major.
    pub a: [f64; 9],
    /// `K_s t`.
    pub b: [f64; 3],
}

impl PairGeometry {
    pub fn new(reference: &PosedImage, source: &PosedImage) -> Self {
        let s_from_r = source.cam_from_world.compose(&reference.cam_from_world.inverse());
        let k_s = intrinsics(&source.camera);
        let k_r_inv = intrinsics(&reference.camera).try_inverse().expect("focal lengths are positive");
        let a = k_s * s_from_r.rotation * k_r_inv;
        let b: Vector3<f64> = k_s * s_from_r.translation;
        Self { a: [0, 1, 2, 3, 4, 5, 6, 7, 8].map(|k| a[(k / 3, k % 3)]), b: [b.x, b.y, b.z] }
    }

    /// The plane homography `A + ρ·b·e_zᵀ` (row-major, f32): only its third column depends on `ρ`.
    pub fn homography(&self, rho: f64) -> [f32; 9] {
        let a = &self.a;
        let b = &self.b;
        [
            a[0] as f32,
            a[1] as f32,
            (a[2] + rho * b[0]) as f32,
            a[3] as f32,
            a[4] as f32,
            (a[5] + rho * b[1]) as f32,
            a[6] as f32,
            a[7] as f32,
            (a[8] + rho * b[2]) as f32,
        ]
    }
}

/// The part of `H·(u, v, 1)` that is the same along a reference row `v` (pixel-centre coordinate).
#[inline(always)]
pub fn row_terms(h: &[f32; 9], v: f32) -> [f32; 3] {
    [h[1] * v + h[2], h[4] * v + h[5], h[7] * v + h[8]]
}

/// Array coordinates (pixel centres at integers) of the warp of reference pixel-centre column `u` (row given
/// by its [`row_terms`]), and whether the point is in front of the source and inside the span of its pixel
/// centres (NaN and ±inf, from `z ≈ 0`, fail).
#[inline(always)]
fn position(h: &[f32; 9], row: &[f32; 3], u: f32, last_x: f32, last_y: f32) -> (f32, f32, bool) {
    let z = h[6] * u + row[2];
    let inv_z = 1.0 / z;
    let x = (h[0] * u + row[0]) * inv_z - 0.5;
    let y = (h[3] * u + row[1]) * inv_z - 0.5;
    (x, y, (z > 0.0) & (x >= 0.0) & (y >= 0.0) & (x <= last_x) & (y <= last_y))
}

/// The top-left pixel of the bilinear cell of an in-range `(x, y)` as a flat index, and the fractions.
/// The cell corner is found with `floor` and turned into an integer through the float's bits (exact for
/// integers below 2²³; images are at most 16384 wide): a saturating `as` conversion would not vectorise.
#[inline(always)]
fn cell(x: f32, y: f32, width: usize, height: usize) -> (u32, f32, f32) {
    const MAGIC: f32 = 8_388_608.0; // 2²³: adding it puts a small integer in the mantissa's low bits
    let x0 = x.floor().min((width - 2) as f32);
    let y0 = y.floor().min((height - 2) as f32);
    let to_int = |v: f32| (v + MAGIC).to_bits() - MAGIC.to_bits();
    (to_int(y0) * width as u32 + to_int(x0), x - x0, y - y0)
}

/// Bilinear interpolation of the cell `[a b; d e]` (top row `a b`) at fractions `(fx, fy)`.
#[inline(always)]
fn bilinear(a: f32, b: f32, d: f32, e: f32, fx: f32, fy: f32) -> f32 {
    let top = a + fx * (b - a);
    let bottom = d + fx * (e - d);
    top + fy * (bottom - top)
}

/// The source grey at the warp of reference pixel-centre column `u`, bilinear, or NaN when the point is behind
/// the source or outside the span of its pixel centres. The reference twin samples through here; the fast
/// path's [`warp_row`] does the same arithmetic, so both see the same values.
#[inline(always)]
pub fn sample(h: &[f32; 9], row: &[f32; 3], u: f32, src: &[f32], width: usize, height: usize) -> f32 {
    let (x, y, ok) = position(h, row, u, (width - 1) as f32, (height - 1) as f32);
    if !ok {
        return f32::NAN;
    }
    let (o, fx, fy) = cell(x, y, width, height);
    // The cell's four pixels: o ≤ (H−2)·W + W−2, so the slice is in range.
    let s = &src[o as usize..o as usize + width + 2];
    bilinear(s[0], s[1], s[width], s[width + 1], fx, fy)
}

/// Per-row buffers of [`warp_row`].
struct RowWarp {
    cell: Vec<u32>,
    fx: Vec<f32>,
    fy: Vec<f32>,
}

impl RowWarp {
    fn new(width: usize) -> Self {
        Self { cell: vec![0; width], fx: vec![0.0; width], fy: vec![0.0; width] }
    }
}

/// [`sample`] for every column of a reference row, in two passes: the positions without branches (the
/// compiler vectorises it), then the bilinear lookups. Unseen samples come out as value 0 with `unseen` 1
/// (seen: the value of [`sample`], `unseen` 0).
fn warp_row(
    h: &[f32; 9],
    row: &[f32; 3],
    src: &[f32],
    (width, height): (usize, usize),
    buf: &mut RowWarp,
    values: &mut [f32],
    unseen: &mut [f32],
) {
    let (last_x, last_y) = ((width - 1) as f32, (height - 1) as f32);
    let n = values.len();
    let (cells, fxs, fys, unseen) = (&mut buf.cell[..n], &mut buf.fx[..n], &mut buf.fy[..n], &mut unseen[..n]);
    // The first and one past the last seen column, found in the same (vectorised) pass.
    let (mut first, mut end) = (n as u32, 0u32);
    for c in 0..n {
        let (x, y, ok) = position(h, row, c as f32 + 0.5, last_x, last_y);
        // Unseen samples read the cell at pixel 0 and are zeroed afterwards.
        let (x, y) = if ok { (x, y) } else { (0.0, 0.0) };
        let (o, fx, fy) = cell(x, y, width, height);
        cells[c] = o;
        fxs[c] = fx;
        fys[c] = fy;
        unseen[c] = if ok { 0.0 } else { 1.0 };
        first = first.min(if ok { c as u32 } else { n as u32 });
        end = end.max(if ok { c as u32 + 1 } else { 0 });
    }
    let (first, end) = (first as usize, end as usize);
    // A reference row warps onto a line, which meets the source rectangle in one segment: look the values up
    // between the first and the last seen column only (the select keeps it right if rounding breaks that).
    if first >= end {
        values.fill(0.0);
        return;
    }
    values[..first].fill(0.0);
    values[end..].fill(0.0);
    // `get(..).unwrap_or` rather than indexing: a conditional load the compiler turns into masked gathers
    // (every index is in range, so the fallback is never taken).
    let at = |i: usize| src.get(i).copied().unwrap_or(0.0);
    for c in first..end {
        let o = cells[c] as usize;
        let value = bilinear(at(o), at(o + 1), at(o + width), at(o + width + 1), fxs[c], fys[c]);
        values[c] = if unseen[c] == 0.0 { value } else { 0.0 };
    }
}

/// `grey − mean(grey)`.
fn centred(grey: &[f32]) -> Vec<f32> {
    let mean = (grey.iter().map(|&g| g as f64).sum::<f64>() / grey.len() as f64) as f32;
    grey.iter().map(|&g| g - mean).collect()
}

/// Everything a band needs, shared read-only between bands.
struct Context {
    width: usize,
    height: usize,
    radius: usize,
    /// Centred reference grey `[H, W]`.
    ref_grey: Vec<f32>,
    /// Window sum of the centred reference grey `[H, W]`.
    ref_sum: Vec<f32>,
    /// Window `n·variance` of the reference `[H, W]`; NaN where the pixel has no window (border, untextured).
    ref_var: Vec<f32>,
    /// Centred source greys and their sizes.
    sources: Vec<(Vec<f32>, usize, usize)>,
    /// `[P, N]` plane homographies.
    homographies: Vec<[f32; 9]>,
    num_planes: usize,
    best_k: usize,
    /// `n·min_texture²`: the least `n·variance` of a warped source patch.
    min_var: f32,
}

impl Context {
    fn new(reference: &PosedImage, sources: &[PosedImage], options: &SweepOptions) -> Result<Self> {
        options.validate()?;
        if sources.is_empty() {
            return Err(input_error!("multi-view stereo needs at least one source view"));
        }
        if sources.len() > MAX_SOURCES {
            return Err(input_error!("{} source views given, at most {MAX_SOURCES} are supported", sources.len()));
        }
        check_image("reference image", reference, options.window)?;
        for (s, src) in sources.iter().enumerate() {
            check_image(&format!("source image {s}"), src, options.window)?;
        }
        let (width, height) = (reference.camera.width as usize, reference.camera.height as usize);
        // A band keeps its whole cost curve: refuse sizes whose buffer would not reasonably fit in memory.
        let band_bytes = options.num_planes * (BAND_ROWS * width + 16) * std::mem::size_of::<f32>();
        if band_bytes > MAX_BAND_BYTES {
            return Err(input_error!(
                "{} planes over a {width}-pixel-wide reference need {} MiB per band of {BAND_ROWS} rows (at most {} \
                 MiB): use fewer planes or a smaller image",
                options.num_planes,
                band_bytes >> 20,
                MAX_BAND_BYTES >> 20
            ));
        }
        let radius = options.window / 2;
        let ref_grey = centred(reference.grey);
        let (ref_sum, ref_var) = window_stats(&ref_grey, width, height, radius, options.min_texture);
        let rhos = plane_inverse_depths(options);
        let pairs: Vec<PairGeometry> = sources.iter().map(|s| PairGeometry::new(reference, s)).collect();
        let homographies = rhos.iter().flat_map(|&rho| pairs.iter().map(move |p| p.homography(rho))).collect();
        let n = (options.window * options.window) as f32;
        Ok(Self {
            width,
            height,
            radius,
            ref_grey,
            ref_sum,
            ref_var,
            sources: sources
                .iter()
                .map(|s| (centred(s.grey), s.camera.width as usize, s.camera.height as usize))
                .collect(),
            homographies,
            num_planes: options.num_planes,
            best_k: options.best_k.min(sources.len()),
            min_var: n * options.min_texture * options.min_texture,
        })
    }
}

/// Window sum and `n·variance` of `grey` (f64 sums, once per sweep); the variance is NaN where the window
/// leaves the image or its standard deviation is below `min_texture`.
fn window_stats(grey: &[f32], width: usize, height: usize, radius: usize, min_texture: f32) -> (Vec<f32>, Vec<f32>) {
    let win = 2 * radius + 1;
    let n = (win * win) as f64;
    let mut sum = vec![0.0f32; width * height];
    let mut var = vec![f32::NAN; width * height];
    sum.par_chunks_mut(width).zip(var.par_chunks_mut(width)).enumerate().for_each(|(r, (sum_row, var_row))| {
        if r < radius || r + radius >= height {
            return;
        }
        for c in radius..width - radius {
            let (mut s, mut s2) = (0.0f64, 0.0f64);
            for rr in r - radius..=r + radius {
                for &g in &grey[rr * width + c - radius..][..win] {
                    s += g as f64;
                    s2 += g as f64 * g as f64;
                }
            }
            let v = s2 - s * s / n;
            sum_row[c] = s as f32;
            if v >= n * (min_texture as f64).powi(2) && v > 0.0 {
                var_row[c] = v as f32;
            }
        }
    });
    (sum, var)
}

/// Per-band buffers, allocated once per band.
struct Scratch {
    /// `[band + 2r, W]` warped source grey (0 where unseen) and the unseen indicator (1 where unseen).
    warped: Vec<f32>,
    unseen: Vec<f32>,
    row_warp: RowWarp,
    /// `[W]` vertical window sums of `W`, `W²`, `I·W`, unseen.
    vertical: [Vec<f32>; 4],
    /// `[W]` full window sums (column `c` holds the window of pixel `c + r`), same order.
    window: [Vec<f32>; 4],
    /// `[W]` one source's costs of the current row.
    row_cost: Vec<f32>,
    /// `[k, band, W]` the best `k` source costs so far, ascending.
    best: Vec<f32>,
    /// `[P, plane_stride]` the aggregated cost curve of the band's pixels.
    cost: Vec<f32>,
    plane_stride: usize,
    /// `[WTA_BLOCK, P]` a block of pixels' cost curves, each contiguous.
    curves: Vec<f32>,
}

/// Pixels whose cost curves the winner-take-all gathers at a time.
const WTA_BLOCK: usize = 16;

impl Scratch {
    fn new(ctx: &Context) -> Self {
        let w = ctx.width;
        let band = BAND_ROWS.min(ctx.height);
        let rows = band + 2 * ctx.radius;
        // Padding the planes apart keeps a pixel's curve from mapping onto one cache set (4 KiB aliasing).
        let plane_stride = band * w + 16;
        let row = || vec![0.0f32; w];
        Self {
            warped: vec![0.0; rows * w],
            unseen: vec![0.0; rows * w],
            row_warp: RowWarp::new(w),
            vertical: [row(), row(), row(), row()],
            window: [row(), row(), row(), row()],
            row_cost: row(),
            best: vec![0.0; ctx.best_k * band * w],
            cost: vec![0.0; ctx.num_planes * plane_stride],
            plane_stride,
            curves: vec![0.0; WTA_BLOCK * ctx.num_planes],
        }
    }
}

/// The aggregated costs of reference rows `row0 .. row0 + rows` into `scratch.cost` (plane `k` of pixel `o` of
/// the band at `k·plane_stride + o`; NaN for pixels without a reference window).
fn band_costs(ctx: &Context, row0: usize, rows: usize, scratch: &mut Scratch) {
    let (w, h, r) = (ctx.width, ctx.height, ctx.radius);
    let win = 2 * r + 1;
    let inv_n = 1.0 / (win * win) as f32;
    let band_len = rows * w;
    let stride = scratch.plane_stride;
    scratch.cost.fill(f32::NAN);
    // Output rows whose window fits in the image, and the rows to warp for them.
    let (out_lo, out_hi) = (row0.max(r), (row0 + rows).min(h.saturating_sub(r)));
    if out_lo >= out_hi {
        return;
    }
    let warp_lo = out_lo - r;
    let inner = w - 2 * r;
    let k_best = ctx.best_k;
    let n_src = ctx.sources.len();
    let Scratch { warped, unseen, row_warp, vertical, window, row_cost, best, cost, .. } = scratch;
    for plane in 0..ctx.num_planes {
        best[..k_best * band_len].fill(MAX_COST);
        for (s, (src, sw, sh)) in ctx.sources.iter().enumerate() {
            let hom = &ctx.homographies[plane * n_src + s];
            for (i, row) in (warp_lo..out_hi + r).enumerate() {
                let terms = row_terms(hom, row as f32 + 0.5);
                let (values, flags) = (&mut warped[i * w..(i + 1) * w], &mut unseen[i * w..(i + 1) * w]);
                warp_row(hom, &terms, src, (*sw, *sh), row_warp, values, flags);
            }
            for out in out_lo..out_hi {
                let [v_w, v_ww, v_iw, v_u] = vertical;
                if out == out_lo {
                    // The first window of the band: summed directly.
                    for v in [&mut *v_w, &mut *v_ww, &mut *v_iw, &mut *v_u] {
                        v.fill(0.0);
                    }
                    for j in 0..win {
                        let i = out - r + j - warp_lo;
                        let (x, u) = (&warped[i * w..][..w], &unseen[i * w..][..w]);
                        let g = &ctx.ref_grey[(out - r + j) * w..][..w];
                        for c in 0..w {
                            v_w[c] += x[c];
                            v_ww[c] += x[c] * x[c];
                            v_iw[c] += g[c] * x[c];
                            v_u[c] += u[c];
                        }
                    }
                } else {
                    // Slide down one row: add the entering row, remove the leaving one.
                    let (enter, leave) = (out + r - warp_lo, out - r - 1 - warp_lo);
                    let (xa, ua) = (&warped[enter * w..][..w], &unseen[enter * w..][..w]);
                    let (xl, ul) = (&warped[leave * w..][..w], &unseen[leave * w..][..w]);
                    let ga = &ctx.ref_grey[(out + r) * w..][..w];
                    let gl = &ctx.ref_grey[(out - r - 1) * w..][..w];
                    for c in 0..w {
                        v_w[c] += xa[c] - xl[c];
                        v_ww[c] += xa[c] * xa[c] - xl[c] * xl[c];
                        v_iw[c] += ga[c] * xa[c] - gl[c] * xl[c];
                        v_u[c] += ua[c] - ul[c];
                    }
                }
                let [s_w, s_ww, s_iw, s_u] = window;
                for (sum, v) in [(&mut *s_w, &*v_w), (&mut *s_ww, &*v_ww), (&mut *s_iw, &*v_iw), (&mut *s_u, &*v_u)] {
                    let sum = &mut sum[..inner];
                    sum.copy_from_slice(&v[..inner]);
                    for j in 1..win {
                        let v = &v[j..j + inner];
                        for c in 0..inner {
                            sum[c] += v[c];
                        }
                    }
                }
                let ref_sum = &ctx.ref_sum[out * w + r..][..inner];
                let ref_var = &ctx.ref_var[out * w + r..][..inner];
                let costs = &mut row_cost[..inner];
                for c in 0..inner {
                    let var_w = s_ww[c] - s_w[c] * s_w[c] * inv_n;
                    let cov = s_iw[c] - ref_sum[c] * s_w[c] * inv_n;
                    let ncc = cov / (ref_var[c] * var_w).sqrt();
                    // Any unseen sample, a flat warped patch or no reference window (NaN): no support.
                    let ok = (s_u[c] == 0.0) & (var_w > ctx.min_var) & ncc.is_finite();
                    costs[c] = if ok { 1.0 - ncc.clamp(-1.0, 1.0) } else { MAX_COST };
                }
                // Insert into the ascending best-k list: the cost sinks through it by min/max exchanges.
                let o = (out - row0) * w + r;
                for k in 0..k_best {
                    let list = &mut best[k * band_len + o..][..inner];
                    for c in 0..inner {
                        let (lo, hi) = (list[c].min(costs[c]), list[c].max(costs[c]));
                        list[c] = lo;
                        costs[c] = hi;
                    }
                }
            }
        }
        let inv_k = 1.0 / k_best as f32;
        for out in out_lo..out_hi {
            let o = (out - row0) * w + r;
            let dst = &mut cost[plane * stride + o..][..inner];
            let ref_var = &ctx.ref_var[out * w + r..][..inner];
            dst.copy_from_slice(&best[o..][..inner]);
            for k in 1..k_best {
                let list = &best[k * band_len + o..][..inner];
                for c in 0..inner {
                    dst[c] += list[c];
                }
            }
            for c in 0..inner {
                dst[c] = if ref_var[c].is_nan() { f32::NAN } else { dst[c] * inv_k };
            }
        }
    }
}

fn bands(height: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..height.div_ceil(BAND_ROWS)).map(move |b| (b * BAND_ROWS, BAND_ROWS.min(height - b * BAND_ROWS)))
}

/// The aggregated cost volume `[P, H, W]` of the fast path (NaN where a pixel has no reference window): what
/// [`sweep`] reduces, exposed for tests and diagnostics.
pub fn cost_volume(reference: &PosedImage, sources: &[PosedImage], options: &SweepOptions) -> Result<Vec<f32>> {
    let ctx = Context::new(reference, sources, options)?;
    let (w, h, p) = (ctx.width, ctx.height, ctx.num_planes);
    let band_list: Vec<(usize, usize)> = bands(h).collect();
    let computed: Vec<Vec<f32>> = band_list
        .par_iter()
        .map(|&(row0, rows)| {
            let mut scratch = Scratch::new(&ctx);
            band_costs(&ctx, row0, rows, &mut scratch);
            (0..p).flat_map(|k| scratch.cost[k * scratch.plane_stride..][..rows * w].to_vec()).collect()
        })
        .collect();
    let mut volume = vec![0.0f32; p * h * w];
    for (&(row0, rows), band) in band_list.iter().zip(&computed) {
        for plane in 0..p {
            volume[(plane * h + row0) * w..][..rows * w].copy_from_slice(&band[plane * rows * w..][..rows * w]);
        }
    }
    Ok(volume)
}

/// Winner-take-all over one pixel's cost curve `[P]`: `(plane + sub-plane offset, confidence)`, or `None` when
/// the pixel gets no depth.
fn winner(curve: &[f32], max_cost: f32) -> Option<(f64, f32)> {
    let num_planes = curve.len();
    if curve[0].is_nan() {
        return None;
    }
    let mut best = 0;
    for k in 1..num_planes {
        if curve[k] < curve[best] {
            best = k;
        }
    }
    let c1 = curve[best];
    if best == 0 || best == num_planes - 1 || c1 > max_cost {
        return None;
    }
    // Parabola through (−1, c₋), (0, c₁), (1, c₊): vertex at (c₋ − c₊) / (2(c₋ − 2c₁ + c₊)).
    let (cm, cp) = (curve[best - 1] as f64, curve[best + 1] as f64);
    let curvature = cm - 2.0 * c1 as f64 + cp;
    let offset = if curvature > 1e-12 { (0.5 * (cm - cp) / curvature).clamp(-0.5, 0.5) } else { 0.0 };
    // The winner's basin: planes reached while the cost does not decrease.
    let (mut lo, mut hi) = (best, best);
    while lo > 0 && curve[lo - 1] >= curve[lo] {
        lo -= 1;
    }
    while hi + 1 < num_planes && curve[hi + 1] >= curve[hi] {
        hi += 1;
    }
    let c2 = curve[..lo].iter().chain(&curve[hi + 1..]).fold(MAX_COST, |m, &c| m.min(c));
    let matched = (1.0 - c1).clamp(0.0, 1.0);
    let uniqueness = if c2 > 0.0 { ((c2 - c1) / c2).clamp(0.0, 1.0) } else { 0.0 };
    Some((best as f64 + offset, matched * uniqueness))
}

/// Depth and confidence of `reference` from `sources` (see the module contract in [`crate::mvs`]).
pub fn sweep(reference: &PosedImage, sources: &[PosedImage], options: &SweepOptions) -> Result<DepthMap> {
    let ctx = Context::new(reference, sources, options)?;
    let (w, h, p) = (ctx.width, ctx.height, ctx.num_planes);
    let near = 1.0 / options.depth_min;
    let step = (near - 1.0 / options.depth_max) / (p - 1) as f64;
    let max_cost = 1.0 - options.min_ncc;
    let mut out = DepthMap::empty(w, h);
    out.depth.par_chunks_mut(BAND_ROWS * w).zip(out.confidence.par_chunks_mut(BAND_ROWS * w)).enumerate().for_each(
        |(b, (depth, confidence))| {
            let rows = depth.len() / w;
            let mut scratch = Scratch::new(&ctx);
            band_costs(&ctx, b * BAND_ROWS, rows, &mut scratch);
            let stride = scratch.plane_stride;
            for o0 in (0..rows * w).step_by(WTA_BLOCK) {
                let n = WTA_BLOCK.min(rows * w - o0);
                for k in 0..p {
                    for (j, &c) in scratch.cost[k * stride + o0..][..n].iter().enumerate() {
                        scratch.curves[j * p + k] = c;
                    }
                }
                for j in 0..n {
                    if let Some((k, conf)) = winner(&scratch.curves[j * p..][..p], max_cost) {
                        depth[o0 + j] = (1.0 / (near - k * step)) as f32;
                        confidence[o0 + j] = conf;
                    }
                }
            }
        },
    );
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{exp, Pose};
    use nalgebra::Vector6;

    #[test]
    fn homography_maps_pixels_to_the_projection_of_their_plane_point() {
        let cam_r = Camera::new(200.0, 190.0, 80.5, 60.2, 160, 120).unwrap();
        let cam_s = Camera::new(210.0, 205.0, 78.0, 63.0, 150, 130).unwrap();
        let pose_r = exp(&Vector6::new(0.2, -0.1, 0.3, 0.05, -0.1, 0.02));
        let pose_s = exp(&Vector6::new(-0.1, 0.05, 0.2, -0.03, 0.08, 0.01));
        let (gr, gs) = (vec![0.0; 160 * 120], vec![0.0; 150 * 130]);
        let r = PosedImage { camera: cam_r, cam_from_world: pose_r, grey: &gr };
        let s = PosedImage { camera: cam_s, cam_from_world: pose_s, grey: &gs };
        let pair = PairGeometry::new(&r, &s);
        let world_from_r: Pose = pose_r.inverse();
        for (u, v, z) in [(10.5, 20.5, 1.3), (100.5, 7.5, 4.0), (150.5, 110.5, 0.7)] {
            let x_r = Vector3::new((u - cam_r.cx) / cam_r.fx * z, (v - cam_r.cy) / cam_r.fy * z, z);
            let x_s = pose_s.transform_point(&world_from_r.transform_point(&x_r));
            let want = (cam_s.fx * x_s.x / x_s.z + cam_s.cx, cam_s.fy * x_s.y / x_s.z + cam_s.cy);
            let hm = pair.homography(1.0 / z);
            let t = row_terms(&hm, v as f32);
            let q = [0, 3, 6].map(|k| hm[k] * u as f32 + t[k / 3]);
            let got = ((q[0] / q[2]) as f64, (q[1] / q[2]) as f64);
            assert!((got.0 - want.0).abs() < 1e-3 && (got.1 - want.1).abs() < 1e-3, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn sample_is_bilinear_and_nan_outside() {
        let (w, h) = (4, 3);
        let img: Vec<f32> = (0..w * h).map(|o| (o % w) as f32 + 10.0 * (o / w) as f32).collect();
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        // Pixel centre (1.5, 0.5) is array (1, 0); (2.25, 1.75) is array (1.75, 1.25): 1.75 + 12.5.
        let at = |u: f32, v: f32| sample(&identity, &row_terms(&identity, v), u, &img, w, h);
        assert_eq!(at(1.5, 0.5), 1.0);
        assert!((at(2.25, 1.75) - 14.25).abs() < 1e-6);
        assert_eq!(at(3.5, 2.5), 23.0);
        assert!(at(3.6, 1.0).is_nan() && at(0.4, 1.0).is_nan() && at(1.0, 2.6).is_nan());
        let behind = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0];
        assert!(sample(&behind, &row_terms(&behind, 1.0), 1.0, &img, w, h).is_nan());
    }

    #[test]
    fn winner_refines_a_parabola_and_scores_uniqueness() {
        // A parabola sampled at integers with its vertex at 4.3, plus a second dip at plane 9.
        let mut curve: Vec<f32> = (0..12).map(|k| (0.1 + 0.05 * (k as f64 - 4.3).powi(2)) as f32).collect();
        curve[9] = 0.4;
        let (k, conf) = winner(&curve, 1.0).unwrap();
        assert!((k - 4.3).abs() < 1e-5, "{k}");
        let c1 = curve[4];
        assert!((conf - (1.0 - c1) * (0.4 - c1) / 0.4).abs() < 1e-6, "{conf}");
        // A winner at either end, a cost above the limit, or no window: no depth.
        let falling: Vec<f32> = (0..5).map(|k| 1.0 - 0.1 * k as f32).collect();
        assert!(winner(&falling, 2.0).is_none());
        assert!(winner(&[0.9, 0.8, 0.9], 0.5).is_none());
        assert!(winner(&[f32::NAN; 3], 2.0).is_none());
        // A single basin: c₂ = MAX_COST.
        let (_, conf) = winner(&[0.5, 0.2, 0.6], 1.0).unwrap();
        assert!((conf - 0.8 * 0.9).abs() < 1e-6, "{conf}");
    }
}
