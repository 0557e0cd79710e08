//! Stage 3 of rendering: front-to-back alpha compositing of each tile's splats.
//!
//! Contract, per pixel with centre `q` (3DGS semantics): walk the tile's list front to back; for splat `i`
//! let `d = q − mean`, `power = −½ dᵀ conic d`, `α = min(0.99, opacity·exp(power))`; skip it when `power > 0`
//! or `α < 1/255`; stop *before* a splat that would make the transmittance `T·(1 − α) < 1e-4`; otherwise add
//! `c·α·T` and set `T ← T·(1 − α)`. Outputs colour `Σ c α T + T_final·background`, depth `Σ z α T`
//! (not normalised), occupancy `1 − T_final`, and for the backward pass `T_final` and `n_contrib` — the
//! number of list entries up to and including the last one that contributed.
//!
//! Arithmetic: `power·log₂e` is evaluated as `(A dx + B dy)·dx + C dy·dy` from the conic pre-scaled by `log₂ e`
//! ([`exponent_coefs`]) and `exp(power)` as `2^(power·log₂e)` ([`crate::fastmath::exp2_neg`]), with fused
//! multiply-adds where the build has FMA; `T ← T·(1 − α)`, the sums `c·α·T` as fused multiply-adds. The
//! backward pass and the Jacobians evaluate α with the same functions, so all passes see the same bits.
//!
//! Layout for speed: a tile is 256 pixels held as 32 eight-lane vectors (`wide::f32x8`, vector `v` = row
//! `v % 16`, columns `8·(v / 16)..+8`). The list is taken [`CHUNK`] entries at a time (their parameters
//! gathered as structure-of-arrays); each vector still compositing then walks, front to back with its state
//! in registers, the chunk's entries whose row-segment mask ([`TileBins::masks`]) reaches it, branch-free
//! over its lanes, and drops out for good once its last lane stopped. It takes those entries eight at a time
//! and computes their α first, the eight exponentials interleaved (one α is a chain of a dozen dependent
//! operations, which the CPU cannot overlap on its own), then the transmittance after each of them (one
//! multiply per entry on the dependency chain), then the stop tests and the sums, which no longer wait on
//! each other (together 1.7× on the frustum scene against compositing entry by entry). Segments outside an
//! entry's mask cannot reach α ≥ 1/255, so skipping them changes nothing: every pixel sees exactly the
//! operations of the plain per-pixel loop above, in the same order (a test compares the two bit for bit).
//! Tile rows are rendered in parallel; every pixel is written by exactly one task.
//!
//! [`rasterize_only`] renders the pixels of a mask and leaves the others unrendered (as if no splat reached
//! them: background colour, zero depth and occupancy, `T_final = 1`, no contributor). A lane outside the mask
//! never composites, and a vector or tile without a masked pixel is not walked at all; the masked pixels are
//! those of [`rasterize`], bit for bit (each lane's compositing depends on its own pixel only).

use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::project::{Splat, ALPHA_MAX, ALPHA_MIN, TILE, T_MIN};
use super::tiles::TileBins;
use crate::camera::Camera;
use crate::fastmath::{exp2_neg, exp2_neg_x8n, mul_add, mul_add_x8, prefetch};
use crate::unwritten::Unwritten;
use wide::{f32x8, u32x8};

pub(crate) const TILE_PIXELS: usize = (TILE * TILE) as usize;
const TS: usize = TILE as usize;
/// SIMD vectors per tile row and per tile.
pub(crate) const ROW_VECS: usize = TS / 8;
pub(crate) const TILE_VECS: usize = TILE_PIXELS / 8;

/// Image-sized outputs of the forward pass.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rendered {
    /// `[H, W, 3]`.
    pub color: Vec<f32>,
    /// `[H, W]` `Σ z α T`.
    pub depth: Vec<f32>,
    /// `[H, W]` `1 − T_final`.
    pub occupancy: Vec<f32>,
    /// `[H, W]` final transmittance.
    pub final_t: Vec<f32>,
    /// `[H, W]` number of tile-list entries up to the last contributor.
    pub n_contrib: Vec<u32>,
}

impl Rendered {
    /// Zeroed `w × h` images, to be written pixel by pixel.
    #[cfg(test)]
    fn zeros(w: usize, h: usize) -> Self {
        Self {
            color: vec![0.0; 3 * w * h],
            depth: vec![0.0; w * h],
            occupancy: vec![0.0; w * h],
            final_t: vec![0.0; w * h],
            n_contrib: vec![0; w * h],
        }
    }
}

/// Pixel-centre x of the 8-lane halves of a tile row.
#[inline]
pub(crate) fn tile_columns(tx: u32) -> [f32x8; ROW_VECS] {
    std::array::from_fn(|h| {
        f32x8::from(std::array::from_fn::<f32, 8, _>(|l| (tx * TILE) as f32 + (8 * h + l) as f32 + 0.5))
    })
}

/// The rows `[r0, r1)` of tile row `ty` whose pixel centres lie inside the splat's bounding box.
#[inline]
pub(crate) fn splat_rows(s: &Splat, ty: u32) -> (usize, usize) {
    let top = (ty * TILE) as f32 + 0.5;
    let r0 = (s.mean2d[1] - s.extent[1] - top).ceil().max(0.0);
    let r1 = ((s.mean2d[1] + s.extent[1] - top).floor() + 1.0).min(TILE as f32);
    if r1 <= r0 {
        (0, 0)
    } else {
        (r0 as usize, r1 as usize)
    }
}

/// The coefficients of `power·log₂e = A dx² + B dx dy + C dy²` for the conic `(a, b, c)` of
/// `power = −½(a dx² + c dy²) − b dx dy`: `(A, B, C) = (−½a, −b, −½c)·log₂e`. Every pass takes α as
/// `opacity·2^(power·log₂e)` ([`exponent_x8`], [`alpha_terms_x8n`]), so all see the same bits.
#[inline(always)]
pub(crate) fn exponent_coefs(conic: [f32; 3]) -> [f32; 3] {
    const HALF_LOG2_E: f32 = 0.5 * std::f32::consts::LOG2_E;
    let [a, b, c] = conic;
    [-HALF_LOG2_E * a, -std::f32::consts::LOG2_E * b, -HALF_LOG2_E * c]
}

/// `power·log₂e` on 8 lanes, from [`exponent_coefs`]: `(A dx + B dy)·dx + C dy·dy` in two fused
/// multiply-adds where the build has FMA ([`mul_add_x8`]).
#[inline(always)]
pub(crate) fn exponent_x8(coefs: [f32; 3], dx: f32x8, dy: f32x8) -> f32x8 {
    let [a, b, c] = coefs.map(f32x8::splat);
    mul_add_x8(mul_add_x8(a, dx, b * dy), dx, c * dy * dy)
}

/// The per-lane terms of `N` (exponent, opacity) pairs, the exponent `power·log₂e` ([`exponent_x8`]):
/// `G = exp(power)`, the raw `opacity·G`, the clamped α, and the mask of lanes where it counts (`power ≤ 0`
/// and `α ≥ 1/255`). The `N` exponentials are interleaved ([`exp2_neg_x8n`], which says what `UNROLL` does):
/// each is a chain of a dozen dependent operations, and the CPU does not look far enough ahead to overlap them
/// one at a time. Lane for lane the operations of [`splat_alpha`].
#[inline(always)]
pub(crate) fn alpha_terms_x8n<const N: usize, const UNROLL: bool>(
    exponent: [f32x8; N],
    opacity: [f32; N],
) -> [[f32x8; N]; 4] {
    let g = exp2_neg_x8n::<N, UNROLL>(exponent);
    let raw: [f32x8; N] = std::array::from_fn(|k| f32x8::splat(opacity[k]) * g[k]);
    let alpha = raw.map(|r| r.fast_min(f32x8::splat(ALPHA_MAX)));
    let counts = std::array::from_fn(|k| exponent[k].simd_le(f32x8::ZERO) & alpha[k].simd_ge(f32x8::splat(ALPHA_MIN)));
    [g, raw, alpha, counts]
}

/// The transmittance after compositing α: `T·(1 − α)` (`α = 0` leaves `T` as it is, bit for bit). The forward
/// pass and the Jacobians' walk, which recompute the same `T`, both use it.
#[inline(always)]
pub(crate) fn transmittance_after_x8(t: f32x8, alpha: f32x8) -> f32x8 {
    t * (f32x8::ONE - alpha)
}

/// `take_batch!(bits, N)`: the lowest `N` set bits of the `u64` variable `bits`, taken out of it, as
/// `([usize; N], taken)`; a short batch repeats its last index (which the caller then masks out or replaces).
/// `bits` must not be empty. A macro, not a function: through a `&mut` the compiler kept `bits` in memory,
/// which cost the rasterizer loops that use it 5–10 %.
macro_rules! take_batch {
    ($bits:ident, $n:expr) => {{
        let mut batch = [0usize; $n];
        let mut taken = 0;
        while taken < $n && $bits != 0 {
            batch[taken] = $bits.trailing_zeros() as usize;
            $bits &= $bits - 1;
            taken += 1;
        }
        for k in taken..$n {
            batch[k] = batch[taken - 1];
        }
        (batch, taken)
    }};
}
pub(crate) use take_batch;

/// The scalar twin of [`alpha_terms_x8n`]: splat `s`'s α at pixel centre `(x, y)` (the same operations, so
/// the same bits), or `None` where the rasterizer skips it (`power > 0` or `α < 1/255`).
pub fn splat_alpha(s: &Splat, x: f32, y: f32) -> Option<f32> {
    let (dx, dy) = (x - s.mean2d[0], y - s.mean2d[1]);
    let [a, b, c] = exponent_coefs(s.conic);
    let exponent = mul_add(mul_add(a, dx, b * dy), dx, c * dy * dy);
    let alpha = (s.opacity * exp2_neg(exponent)).min(ALPHA_MAX);
    (exponent <= 0.0 && alpha >= ALPHA_MIN).then_some(alpha)
}

/// One tile row's part of the outputs, every pixel of which its tiles write.
struct TileOut<'a> {
    width: u32,
    height: u32,
    background: [f32; 3],
    color: &'a mut [MaybeUninit<f32>],
    depth: &'a mut [MaybeUninit<f32>],
    occupancy: &'a mut [MaybeUninit<f32>],
    final_t: &'a mut [MaybeUninit<f32>],
    n_contrib: &'a mut [MaybeUninit<u32>],
}

/// Entries of a tile list gathered at a time (their parameters as structure-of-arrays).
pub(crate) const CHUNK: usize = 64;
/// Entries whose α a vector computes together before compositing them ([`chunk_alphas_x8n`]).
const BATCH: usize = 8;
/// The [`ChunkParams`] slot whose colour and depth a short batch's padding adds (times a zero weight): all
/// zeros, so the padding adds nothing whatever the real entries hold (an infinite colour included).
const PAD: usize = CHUNK;

/// The compositing parameters of up to [`CHUNK`] consecutive entries of a tile list, and one more slot,
/// [`PAD`], that stays all zeros.
pub(crate) struct ChunkParams {
    pub mx: [f32; CHUNK + 1],
    pub my: [f32; CHUNK + 1],
    /// [`exponent_coefs`] of the conic.
    pub coefs: [[f32; CHUNK + 1]; 3],
    pub opacity: [f32; CHUNK + 1],
    pub color: [[f32; CHUNK + 1]; 3],
    pub depth: [f32; CHUNK + 1],
    /// The entry's position in the tile list counted from 1, as f32 (exact below 2^24).
    pub number: [f32; CHUNK + 1],
}

impl ChunkParams {
    pub(crate) fn new() -> Self {
        Self {
            mx: [0.0; CHUNK + 1],
            my: [0.0; CHUNK + 1],
            coefs: [[0.0; CHUNK + 1]; 3],
            opacity: [0.0; CHUNK + 1],
            color: [[0.0; CHUNK + 1]; 3],
            depth: [0.0; CHUNK + 1],
            number: [0.0; CHUNK + 1],
        }
    }

    /// The parameters of the entries `ids`, which start at position `first` of their tile list.
    #[inline]
    pub(crate) fn gather(&mut self, ids: &[u32], first: usize, splats: &[Splat]) {
        for (e, &id) in ids.iter().enumerate() {
            self.number[e] = (first + e + 1) as f32;
            let s = &splats[id as usize];
            self.mx[e] = s.mean2d[0];
            self.my[e] = s.mean2d[1];
            let coefs = exponent_coefs(s.conic);
            for k in 0..3 {
                self.coefs[k][e] = coefs[k];
                self.color[k][e] = s.color[k];
            }
            self.opacity[e] = s.opacity;
            self.depth[e] = s.depth;
        }
    }
}

/// `cover[v]`: bit `e` set when entry `e` of the chunk may reach vector `v` (bit `v` of its mask), for the
/// vectors in `wanted`. Eight entries at a time: bit `v` of their masks shifted to the sign bit and the
/// eight sign bits collected at once (one pass per vector a group reaches, not one per mask bit).
#[inline]
pub(crate) fn transpose_masks(masks: &[u32], wanted: u32, cover: &mut [u64; TILE_VECS]) {
    *cover = [0; TILE_VECS];
    for (g, group) in masks.chunks(8).enumerate() {
        let mut lanes = [0u32; 8];
        lanes[..group.len()].copy_from_slice(group);
        let mut todo = wanted & lanes.iter().fold(0, |a, &m| a | m);
        let lanes = u32x8::from(lanes);
        while todo != 0 {
            let v = todo.trailing_zeros();
            todo &= todo - 1;
            let signs: f32x8 = wide::bytemuck::cast(lanes << (31 - v));
            cover[v as usize] |= (signs.to_bitmask() as u64) << (8 * g);
        }
    }
}

/// The `(row, half)` of tile vector `v` (mask bit `16·h + r`).
#[inline(always)]
pub(crate) fn vector_row_half(v: usize) -> (usize, usize) {
    (v % TS, v / TS)
}

/// The clamped α and counting mask of `N` entries of a chunk at the eight pixels `(x, y)` ([`alpha_terms_x8n`]).
#[inline(always)]
fn chunk_alphas_x8n<const N: usize>(p: &ChunkParams, entries: &[usize; N], x: f32x8, y: f32) -> [[f32x8; N]; 2] {
    let exponent = entries.map(|e| {
        let coefs = [p.coefs[0][e], p.coefs[1][e], p.coefs[2][e]];
        exponent_x8(coefs, x - f32x8::splat(p.mx[e]), f32x8::splat(y - p.my[e]))
    });
    let [_, _, alpha, counts] = alpha_terms_x8n::<N, true>(exponent, entries.map(|e| p.opacity[e]));
    [alpha, counts]
}

fn rasterize_tile(
    tx: u32,
    ty: u32,
    ids: &[u32],
    masks: &[u32],
    splats: &[Splat],
    only: Option<&[bool]>,
    out: &mut TileOut,
) {
    let (width, height, background) = (out.width, out.height, out.background);
    let xs = tile_columns(tx);
    let cols = (width - tx * TILE).min(TILE) as usize;
    let rows = (height - ty * TILE).min(TILE) as usize;
    // Per vector `v` (row `v % 16`, columns `8·(v / 16)..`): transmittance, colour, depth, the entry count
    // as f32 (exact below 2^24, so every per-lane select stays in one vector type), and all-ones lanes
    // while a pixel still composites (zero once it stopped or lies outside the image).
    let mut t = [f32x8::ONE; TILE_VECS];
    let mut rgb = [[f32x8::ZERO; TILE_VECS]; 3];
    let mut dep = [f32x8::ZERO; TILE_VECS];
    let mut n_contrib = [f32x8::ZERO; TILE_VECS];
    let mut alive = [f32x8::ZERO; TILE_VECS];
    // Vectors with a live lane.
    let mut live = 0u32;
    for v in 0..TILE_VECS {
        let (r, h) = vector_row_half(v);
        if r < rows && 8 * h < cols {
            let row = (ty * TILE) as usize + r;
            let wanted = |c: usize| only.is_none_or(|m| m[row * width as usize + (tx * TILE) as usize + c]);
            let inside: [f32; 8] =
                std::array::from_fn(|l| if 8 * h + l < cols && wanted(8 * h + l) { 1.0 } else { 0.0 });
            alive[v] = f32x8::from(inside).simd_gt(f32x8::ZERO);
            if alive[v].any() {
                live |= 1 << v;
            }
        }
    }
    let t_min = f32x8::splat(T_MIN);
    let mut params = ChunkParams::new();
    let mut cover = [0u64; TILE_VECS];

    // Entries are taken a chunk at a time; each vector walks the chunk's entries that reach it, front to
    // back, until its last lane stops. Each pixel sees the same operations in the same order as a plain
    // per-pixel loop over the list would do.
    for j0 in (0..ids.len()).step_by(CHUNK) {
        if live == 0 {
            break;
        }
        let j1 = (j0 + CHUNK).min(ids.len());
        params.gather(&ids[j0..j1], j0, splats);
        // The next chunk's splats lie far apart in memory: fetched while this chunk is walked.
        for &id in &ids[j1..(j1 + CHUNK).min(ids.len())] {
            prefetch(&splats[id as usize]);
        }
        transpose_masks(&masks[j0..j1], live, &mut cover);
        let mut todo = live;
        while todo != 0 {
            let v = todo.trailing_zeros() as usize;
            todo &= todo - 1;
            let mut entries = cover[v];
            if entries == 0 {
                continue;
            }
            let (r, h) = vector_row_half(v);
            let x = xs[h];
            let y = (ty * TILE) as f32 + r as f32 + 0.5;
            let (mut tv, mut rv, mut gv, mut bv, mut dv, mut nv, mut av) =
                (t[v], rgb[0][v], rgb[1][v], rgb[2][v], dep[v], n_contrib[v], alive[v]);
            'walk: while entries != 0 {
                // The α of the next BATCH entries first, their exponentials interleaved: each is a chain of
                // about 20 dependent operations that the compositing waits for, and the CPU does not look far
                // enough ahead to overlap them by itself. A short batch repeats its last entry for the α.
                let (batch, taken) = take_batch!(entries, BATCH);
                let [alphas, counts] = chunk_alphas_x8n(&params, &batch, x, y);
                // The transmittance after each entry, `T·(1 − α)` over the counting ones in order: one multiply
                // per entry on the dependency chain, the stop tests and the sums off it. It only falls, so the
                // entries from the first stop on fail the test too, and nothing after a stop counts.
                // The loops run over the whole batch, so that the compiler keeps its arrays in registers; the
                // entries past `taken` count nowhere and add the all-zero `PAD`'s terms, which leaves every state
                // as it was (`T·(1 − 0) = T`, `+0·0` added to sums that are never −0, whatever colour the
                // repeated entry has).
                let ok: [f32x8; BATCH] = std::array::from_fn(|b| if b < taken { av & counts[b] } else { f32x8::ZERO });
                let mut t_after = [tv; BATCH];
                let mut t_k = tv;
                for b in 0..BATCH {
                    t_k = transmittance_after_x8(t_k, alphas[b] & ok[b]);
                    t_after[b] = t_k;
                }
                let mut t_before = tv;
                for b in 0..BATCH {
                    let e = if b < taken { batch[b] } else { PAD };
                    let contrib = ok[b] & !t_after[b].simd_lt(t_min);
                    let w = (alphas[b] * t_before) & contrib;
                    rv = mul_add_x8(w, f32x8::splat(params.color[0][e]), rv);
                    gv = mul_add_x8(w, f32x8::splat(params.color[1][e]), gv);
                    bv = mul_add_x8(w, f32x8::splat(params.color[2][e]), bv);
                    dv = mul_add_x8(w, f32x8::splat(params.depth[e]), dv);
                    tv = contrib.select(t_after[b], tv);
                    nv = contrib.select(f32x8::splat(params.number[e]), nv);
                    t_before = t_after[b];
                }
                av &= !t_after[BATCH - 1].simd_lt(t_min);
                if !av.any() {
                    live &= !(1 << v);
                    break 'walk;
                }
            }
            (t[v], rgb[0][v], rgb[1][v], rgb[2][v], dep[v], n_contrib[v], alive[v]) = (tv, rv, gv, bv, dv, nv, av);
        }
    }

    for r in 0..rows {
        let row = |a: &[f32x8; TILE_VECS]| -> [f32; TS] {
            let mut out = [0.0; TS];
            for h in 0..ROW_VECS {
                out[8 * h..8 * h + 8].copy_from_slice(&a[h * TS + r].to_array());
            }
            out
        };
        let (tr, dr, nr) = (row(&t), row(&dep), row(&n_contrib));
        let rgb_r = [row(&rgb[0]), row(&rgb[1]), row(&rgb[2])];
        // The row's pixels as slices, so that the copies below carry no index checks.
        let o = r * width as usize + (tx * TILE) as usize;
        let (tr, dr, nr) = (&tr[..cols], &dr[..cols], &nr[..cols]);
        out.depth[o..o + cols].write_copy_of_slice(dr);
        out.final_t[o..o + cols].write_copy_of_slice(tr);
        for (occupancy, &t) in out.occupancy[o..o + cols].iter_mut().zip(tr) {
            occupancy.write(1.0 - t);
        }
        for (n, &count) in out.n_contrib[o..o + cols].iter_mut().zip(nr) {
            n.write(count as u32);
        }
        for (c, pixel) in out.color[3 * o..3 * (o + cols)].chunks_exact_mut(3).enumerate() {
            for ch in 0..3 {
                pixel[ch].write(rgb_r[ch][c] + tr[c] * background[ch]);
            }
        }
    }
}

pub fn rasterize(splats: &[Splat], bins: &TileBins, camera: &Camera, background: [f32; 3]) -> Rendered {
    rasterize_only(splats, bins, camera, background, None)
}

/// [`rasterize`] of the pixels `only` (`[H, W]`) marks, all of them with `None` (see the module contract).
pub fn rasterize_only(
    splats: &[Splat],
    bins: &TileBins,
    camera: &Camera,
    background: [f32; 3],
    only: Option<&[bool]>,
) -> Rendered {
    let (w, h) = (camera.width as usize, camera.height as usize);
    if let Some(m) = only {
        assert_eq!(m.len(), w * h, "the pixel mask is [H, W]");
    }
    // Every pixel is written below (each tile row's tiles cover its band), so nothing is zeroed first.
    let n = w * h;
    let (mut color, mut depth, mut occupancy) =
        (Unwritten::new(3 * n, f32::NAN), Unwritten::new(n, f32::NAN), Unwritten::new(n, f32::NAN));
    let (mut final_t, mut n_contrib) = (Unwritten::new(n, f32::NAN), Unwritten::new(n, u32::MAX));
    let band = TS * w;
    color
        .slots()
        .par_chunks_mut(3 * band)
        .zip(depth.slots().par_chunks_mut(band))
        .zip(occupancy.slots().par_chunks_mut(band))
        .zip(final_t.slots().par_chunks_mut(band))
        .zip(n_contrib.slots().par_chunks_mut(band))
        .enumerate()
        .for_each(|(ty, ((((color, depth), occupancy), final_t), n_contrib))| {
            let ty = ty as u32;
            let (width, height) = (camera.width, camera.height);
            let mut tile_out = TileOut { width, height, background, color, depth, occupancy, final_t, n_contrib };
            for tx in 0..bins.tiles_x {
                let t = (ty * bins.tiles_x + tx) as usize;
                rasterize_tile(tx, ty, bins.tile(t), bins.tile_masks(t), splats, only, &mut tile_out);
            }
        });
    // SAFETY: the bands cover the images, and each band's tiles wrote all of its pixels.
    unsafe {
        Rendered {
            color: color.assume_written(),
            depth: depth.assume_written(),
            occupancy: occupancy.assume_written(),
            final_t: final_t.assume_written(),
            n_contrib: n_contrib.assume_written(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The contract read plainly, pixel by pixel: every entry of the pixel's tile list front to back (no
    /// masks, no batches), α from [`splat_alpha`], the stop before `T·(1 − α) < 1e-4`, the sums as fused
    /// multiply-adds where the build has them. Also returns how many pixels stopped early.
    fn rasterize_plain(splats: &[Splat], bins: &TileBins, camera: &Camera, bg: [f32; 3]) -> (Rendered, usize) {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut out = Rendered::zeros(w, h);
        let mut stopped = 0;
        for py in 0..h {
            for px in 0..w {
                let t_index = (py / TS) * bins.tiles_x as usize + px / TS;
                let (x, y) = (px as f32 + 0.5, py as f32 + 0.5);
                let (mut t, mut rgb, mut depth, mut n) = (1.0f32, [0.0f32; 3], 0.0f32, 0u32);
                for (j, &id) in bins.tile(t_index).iter().enumerate() {
                    let s = &splats[id as usize];
                    let Some(alpha) = splat_alpha(s, x, y) else { continue };
                    let next_t = t * (1.0 - alpha);
                    if next_t < T_MIN {
                        stopped += 1;
                        break;
                    }
                    let weight = alpha * t;
                    for ch in 0..3 {
                        rgb[ch] = mul_add(weight, s.color[ch], rgb[ch]);
                    }
                    depth = mul_add(weight, s.depth, depth);
                    t = next_t;
                    n = j as u32 + 1;
                }
                let o = py * w + px;
                for ch in 0..3 {
                    out.color[3 * o + ch] = rgb[ch] + t * bg[ch];
                }
                (out.depth[o], out.occupancy[o], out.final_t[o], out.n_contrib[o]) = (depth, 1.0 - t, t, n);
            }
        }
        (out, stopped)
    }

    #[test]
    fn rasterizer_is_the_plain_per_pixel_loop_bit_for_bit() {
        use crate::render::project::{project, RenderSettings};
        use crate::synthetic::{random_scene, SceneSpec};
        use crate::Pose;
        // Partial edge tiles; opaque splats in many layers, so that most pixels stop early (some of them
        // inside a batch of eight), and faint ones that the masks leave out of whole segments.
        let camera = Camera::new(120.0, 120.0, 75.0, 55.0, 150, 110).unwrap();
        let spec = SceneSpec {
            count: 6_000,
            sh_degree: 1,
            depth: (0.5, 6.0),
            log_scale: (-4.0, -1.0),
            raw_opacity: (-4.0, 5.0),
            sh_rest: 0.2,
        };
        let g = random_scene(9, &spec, &camera, &Pose::identity());
        let splats = project(&g, &camera, &Pose::identity(), &RenderSettings::default());
        let bins = crate::render::tiles::bin(&splats, &camera);
        let bg = [0.2, 0.3, 0.4];
        let fast = rasterize(&splats, &bins, &camera, bg);
        let (plain, stopped) = rasterize_plain(&splats, &bins, &camera, bg);
        assert!(stopped > camera.num_pixels() / 4, "the scene must stop many pixels early: {stopped}");
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fast.color), bits(&plain.color));
        assert_eq!(bits(&fast.depth), bits(&plain.depth));
        assert_eq!(bits(&fast.occupancy), bits(&plain.occupancy));
        assert_eq!(bits(&fast.final_t), bits(&plain.final_t));
        assert_eq!(fast.n_contrib, plain.n_contrib);
    }

    #[test]
    fn a_short_batch_adds_nothing_even_after_an_infinite_colour() {
        // Faint splats over the whole image, so that every one counts at every pixel; the last of each list
        // has an infinite red. Lists of every length up to past a batch of eight end in a short batch
        // (except eight), whose padding must add nothing: the plain loop's `inf`, not `0·inf = NaN`.
        let camera = Camera::new(60.0, 60.0, 16.0, 12.0, 32, 24).unwrap();
        for n in 1..=10 {
            let splats: Vec<Splat> = (0..n)
                .map(|k| Splat {
                    mean2d: [16.0, 12.0],
                    conic: [1e-4, 0.0, 1e-4],
                    depth: 1.0 + k as f32,
                    opacity: 0.05,
                    color: if k + 1 == n { [f32::INFINITY, 0.5, 0.25] } else { [0.3, 0.6, 0.9] },
                    tiles: [0, 0, 2, 2],
                    extent: [1e3, 1e3],
                })
                .collect();
            let bins = crate::render::tiles::bin(&splats, &camera);
            let fast = rasterize(&splats, &bins, &camera, [0.0; 3]);
            let (plain, _) = rasterize_plain(&splats, &bins, &camera, [0.0; 3]);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert!(plain.color.iter().step_by(3).all(|&r| r == f32::INFINITY), "every pixel counts every splat");
            assert_eq!(bits(&fast.color), bits(&plain.color), "{n} splats");
            assert_eq!(bits(&fast.depth), bits(&plain.depth), "{n} splats");
        }
    }

    #[test]
    fn masked_pixels_are_rendered_bit_for_bit_and_the_others_left_unrendered() {
        use crate::render::project::{project, RenderSettings};
        use crate::synthetic::{random_scene, SceneSpec};
        use crate::{Camera, Pose};
        // 150×110: partial edge tiles; the mask leaves whole tiles, whole vectors and single lanes out.
        let camera = Camera::new(120.0, 120.0, 75.0, 55.0, 150, 110).unwrap();
        let pose = Pose::identity();
        let spec = SceneSpec {
            count: 5_000,
            sh_degree: 1,
            depth: (0.5, 6.0),
            log_scale: (-4.0, -1.0),
            raw_opacity: (-3.0, 4.0),
            sh_rest: 0.2,
        };
        let g = random_scene(3, &spec, &camera, &pose);
        let splats = project(&g, &camera, &pose, &RenderSettings::default());
        let bins = crate::render::tiles::bin(&splats, &camera);
        let bg = [0.2, 0.3, 0.4];
        let full = rasterize(&splats, &bins, &camera, bg);
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mask: Vec<bool> = (0..w * h).map(|o| (o % w) > 40 && (o * 7919) % 3 == 0).collect();
        let part = rasterize_only(&splats, &bins, &camera, bg, Some(&mask));
        for o in 0..w * h {
            if mask[o] {
                assert_eq!(part.color[3 * o..3 * o + 3], full.color[3 * o..3 * o + 3]);
                assert_eq!(
                    (part.depth[o], part.occupancy[o], part.final_t[o], part.n_contrib[o]),
                    (full.depth[o], full.occupancy[o], full.final_t[o], full.n_contrib[o])
                );
            } else {
                assert_eq!(part.color[3 * o..3 * o + 3], bg);
                assert_eq!((part.depth[o], part.occupancy[o], part.final_t[o], part.n_contrib[o]), (0.0, 0.0, 1.0, 0));
            }
        }
        assert!(full.n_contrib.iter().zip(&mask).any(|(&n, &m)| n > 0 && !m), "the mask leaves rendered pixels out");
    }

    #[test]
    fn transposed_masks_list_the_entries_reaching_each_vector() {
        let mut rng = Rng::new(11);
        for len in [1usize, 7, 8, 9, 33, CHUNK] {
            let masks: Vec<u32> = (0..len)
                .map(|_| (rng.uniform(0.0, 1.0) * 4294967295.0) as u32 & (rng.uniform(0.0, 1.0) * 4294967295.0) as u32)
                .collect();
            let wanted = (rng.uniform(0.0, 1.0) * 4294967295.0) as u32;
            let mut cover = [u64::MAX; TILE_VECS];
            transpose_masks(&masks, wanted, &mut cover);
            for v in 0..TILE_VECS {
                let want =
                    (0..len).filter(|&e| wanted >> v & 1 == 1 && masks[e] >> v & 1 == 1).fold(0u64, |a, e| a | 1 << e);
                assert_eq!(cover[v], want, "vector {v} of {len} entries");
            }
        }
    }

    #[test]
    fn splat_alpha_is_the_scalar_twin_of_the_simd_lanes() {
        let mut rng = Rng::new(5);
        for _ in 0..20_000 {
            let a = rng.uniform(1e-4, 3.4) as f32;
            let c = rng.uniform(1e-4, 3.4) as f32;
            let b = (rng.uniform(-0.999, 0.999) * (a as f64 * c as f64).sqrt()) as f32;
            let s = Splat {
                mean2d: [rng.uniform(-50.0, 700.0) as f32, rng.uniform(-50.0, 500.0) as f32],
                conic: [a, b, c],
                opacity: rng.uniform(0.001, 1.0) as f32,
                ..Default::default()
            };
            let x0 = (rng.uniform(0.0, 640.0) as f32).floor() + 0.5;
            let y = (rng.uniform(0.0, 480.0) as f32).floor() + 0.5;
            let xs = f32x8::from(std::array::from_fn::<f32, 8, _>(|l| x0 + l as f32));
            let exponent =
                exponent_x8(exponent_coefs(s.conic), xs - f32x8::splat(s.mean2d[0]), f32x8::splat(y - s.mean2d[1]));
            let [_, _, [alpha], [counts]] = alpha_terms_x8n::<1, true>([exponent], [s.opacity]);
            let (alpha, counts) = (alpha.to_array(), counts.to_bitmask());
            for l in 0..8 {
                let want = splat_alpha(&s, x0 + l as f32, y);
                let got = (counts >> l & 1 == 1).then_some(alpha[l]);
                assert_eq!(got.map(f32::to_bits), want.map(f32::to_bits), "{s:?} at ({}, {y})", x0 + l as f32);
            }
        }
    }
}
