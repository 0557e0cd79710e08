//! Backward of stage 3 (rasterization): cotangents of colour, depth and occupancy → per-splat gradients of
//! the 2-D mean, conic, opacity, colour and depth.
//!
//! Contract: the vector-Jacobian product of [`crate::render::rasterize`] at the state it left, treating the
//! tile lists, the skip decisions (`α < 1/255`, `power > 0`) and the early stop as fixed (they are piecewise
//! constant). Unlike the reference 3DGS code, the gradient through `min(0.99, ·)` is zero where the clamp is
//! active. Occupancy is the channel whose colour is 1 and depth the channel whose colour is `z`.
//!
//! Per pixel, back to front from its last contributor, with `v` the pixel's cotangent over the five channels
//! and `dot_i = v·(c_i, z_i, 1)`: `T_i = T_{i+1} / (1 − α_i)` (from `T_final`, as 3DGS), and the cotangent-
//! weighted colour behind entry `i`, `Q_i = Σ_{k>i} α_k T_k dot_k + T_final·(v·background)`, one running
//! sum per pixel. Then `∂L/∂α_i = T_i·dot_i − Q_i/(1 − α_i)`; with `e = G·∂L/∂α` the conic and mean
//! gradients follow from the per-entry moments `Σe, Σe·dx, Σe·dy, Σe·dx², Σe·dx·dy, Σe·dy²`
//! (`∂L/∂mean = opacity·[a b; b c]·(Σe·dx, Σe·dy)`, `∂L/∂(a, b, c) = −opacity·(½Σe·dx², Σe·dx·dy, ½Σe·dy²)`,
//! `∂L/∂opacity = Σe`) and the colour and depth gradients are `Σ α T v_channel`.
//!
//! Layout for speed: tiles run in parallel; in a tile, entries are walked back to front, each over the
//! eight-pixel vectors of its row-segment mask that composited it (lanes up to each pixel's `n_contrib`),
//! with per-pixel state (`T`, `Q`) in the tile's vectors and the entry's sums in registers; the α of four
//! vectors are computed together first (as in the forward pass, with its functions, so with its bits), then
//! each vector's update in order; the splat of the entry [`PREFETCH`] places ahead is prefetched.
//! Per-entry sums go to a buffer of each tile's entries up to its last contributor (the others have none),
//! tile after tile, and are then added per splat in tile order, in parallel over ranges of splats (each task
//! streaming through all those entries for its own), so the result does not depend on the thread count.

use std::mem::MaybeUninit;

use rayon::prelude::*;

use crate::fastmath::prefetch;
use crate::render::project::{ALPHA_MAX, TILE};
use crate::render::rasterize::{
    alpha_terms_x8n, exponent_coefs, exponent_x8, take_batch, tile_columns, vector_row_half, TILE_VECS,
};
use crate::render::RenderState;
use crate::unwritten::{split_lengths, Unwritten};
use wide::f32x8;

/// Vectors whose α an entry computes together before updating them ([`alpha_terms_x8n`]). Four, not the
/// forward's eight: the update keeps ten sums live besides the batch's terms, and with eight the registers
/// spilled (`raster_bwd` 0.923 against eight, side by side; two, three, six and sixteen were slower still).
const BATCH: usize = 4;

const TS: usize = TILE as usize;
/// Entries ahead (in the walk's order) whose splat is prefetched: each entry's splat is a cache miss (the
/// list is in depth order, scattered over the splats), and the work of one entry is too long for the CPU to
/// reach the next one's load by itself (1.1× on the frustum scene).
const PREFETCH: usize = 8;

/// Image cotangents: `v_color [H, W, 3]`, `v_depth [H, W]`, `v_occupancy [H, W]`; `None` means zero.
#[derive(Clone, Copy, Debug)]
pub struct ImageCotangents<'a> {
    pub v_color: &'a [f32],
    pub v_depth: Option<&'a [f32]>,
    pub v_occupancy: Option<&'a [f32]>,
}

/// Gradients with respect to each splat's screen-space parameters, `[N]` index-aligned with the Gaussians.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SplatGrads {
    pub v_mean2d: Vec<[f32; 2]>,
    /// With respect to the conic's upper triangle `(a, b, c)`, `power = −½(a dx² + c dy²) − b dx dy`.
    pub v_conic: Vec<[f32; 3]>,
    /// With respect to the opacity after the sigmoid.
    pub v_opacity: Vec<f32>,
    /// With respect to the clamped colour.
    pub v_color: Vec<[f32; 3]>,
    pub v_depth: Vec<f32>,
}

/// Per list entry: `[v_mx, v_my, v_a, v_b, v_c, v_opacity, v_r, v_g, v_b, v_z]`.
type EntryGrad = [f32; 10];

/// Fetch the image rows tile `(tx, ty)` reads first (colour and depth cotangents, final transmittance, counts)
/// while the tile before it is walked: each tile starts by reading 16 row segments far apart in memory.
/// Only whole tiles inside the image; a no-op past the last column.
#[inline]
fn prefetch_tile_inputs(tx: u32, ty: u32, state: &RenderState, cot: &ImageCotangents) {
    let (width, height) = (state.camera.width, state.camera.height);
    if (tx + 1) * TILE > width || (ty + 1) * TILE > height {
        return;
    }
    for r in 0..TS {
        let o = (ty as usize * TS + r) * width as usize + tx as usize * TS;
        let rgb: &[f32; 3 * TS] = cot.v_color[3 * o..3 * (o + TS)].try_into().expect("a row's colours");
        prefetch(rgb);
        let row = o..o + TS;
        prefetch::<[f32; TS]>(state.final_t[row.clone()].try_into().expect("a row"));
        prefetch::<[u32; TS]>(state.n_contrib[row.clone()].try_into().expect("a row"));
        if let Some(d) = cot.v_depth {
            prefetch::<[f32; TS]>(d[row].try_into().expect("a row"));
        }
    }
}

/// One tile's backward; `DEPTH` / `OCCUPANCY`: whether those cotangents are given (else they are zero and
/// their terms are skipped).
fn backward_tile<const DEPTH: bool, const OCCUPANCY: bool>(
    tx: u32,
    ty: u32,
    t: usize,
    state: &RenderState,
    cot: &ImageCotangents,
    out: &mut [MaybeUninit<EntryGrad>],
    out_ids: &mut [MaybeUninit<u32>],
) {
    let bins = &state.bins;
    let (ids, masks) = (bins.tile(t), bins.tile_masks(t));
    let width = state.camera.width as usize;
    let cols = (state.camera.width - tx * TILE).min(TILE) as usize;
    prefetch_tile_inputs(tx + 1, ty, state, cot);
    let rows = (state.camera.height - ty * TILE).min(TILE) as usize;
    let bg = state.settings.background;
    let xs = tile_columns(tx);

    // Per vector (row v % 16, columns 8·(v / 16)..): cotangents (r, g, b, depth, occupancy), n_contrib, and
    // the state T, Q; pixels outside the image keep zero cotangents and n_contrib 0.
    // One spare slot past the tile's vectors, with n_contrib 0: a short batch's padding updates it, and
    // nothing reads it back.
    let mut v = [[f32x8::ZERO; TILE_VECS + 1]; 5];
    let mut n_contrib = [f32x8::ZERO; TILE_VECS + 1];
    let mut t_state = [f32x8::ZERO; TILE_VECS + 1];
    let mut q_state = [f32x8::ZERO; TILE_VECS + 1];
    // Vectors by their largest n_contrib, to switch them on as the walk reaches their last contributor.
    let mut by_last: [(u32, u32); TILE_VECS] = [(0, 0); TILE_VECS];
    for k in 0..TILE_VECS {
        let (r, h) = vector_row_half(k);
        let (mut lanes, mut ft, mut nc) = ([[0f32; 8]; 5], [1f32; 8], [0f32; 8]);
        let mut last = 0;
        if r < rows && 8 * h + 8 <= cols {
            // A whole vector inside the image: its eight pixels are contiguous, read as fixed-size blocks (the
            // pixel-by-pixel loop below took about 6 % of the backward's samples).
            let o = (ty as usize * TS + r) * width + tx as usize * TS + 8 * h;
            let rgb: &[f32; 24] = cot.v_color[3 * o..3 * o + 24].try_into().expect("24 values");
            for ch in 0..3 {
                lanes[ch] = std::array::from_fn(|l| rgb[3 * l + ch]);
            }
            if DEPTH {
                if let Some(d) = cot.v_depth {
                    lanes[3].copy_from_slice(&d[o..o + 8]);
                }
            }
            if OCCUPANCY {
                if let Some(d) = cot.v_occupancy {
                    lanes[4].copy_from_slice(&d[o..o + 8]);
                }
            }
            ft.copy_from_slice(&state.final_t[o..o + 8]);
            let counts: &[u32; 8] = state.n_contrib[o..o + 8].try_into().expect("8 values");
            nc = counts.map(|n| n as f32);
            last = counts.iter().fold(0, |a, &n| a.max(n));
        } else if r < rows {
            for l in 0..8 {
                let c = 8 * h + l;
                if c >= cols {
                    continue;
                }
                let o = (ty as usize * TS + r) * width + tx as usize * TS + c;
                for ch in 0..3 {
                    lanes[ch][l] = cot.v_color[3 * o + ch];
                }
                if DEPTH {
                    lanes[3][l] = cot.v_depth.map_or(0.0, |d| d[o]);
                }
                if OCCUPANCY {
                    lanes[4][l] = cot.v_occupancy.map_or(0.0, |d| d[o]);
                }
                ft[l] = state.final_t[o];
                nc[l] = state.n_contrib[o] as f32;
                last = last.max(state.n_contrib[o]);
            }
        }
        for ch in 0..5 {
            v[ch][k] = f32x8::from(lanes[ch]);
        }
        n_contrib[k] = f32x8::from(nc);
        t_state[k] = f32x8::from(ft);
        let bg_dot = f32x8::splat(bg[0]) * v[0][k] + f32x8::splat(bg[1]) * v[1][k] + f32x8::splat(bg[2]) * v[2][k];
        q_state[k] = t_state[k] * bg_dot;
        by_last[k] = (last, k as u32);
    }
    by_last.sort_unstable_by(|a, b| b.cmp(a));
    let max_n = by_last[0].0 as usize;
    // A hard check: the caller's `assume_written` is sound only if the loop below writes all of `out`.
    assert_eq!(out.len(), max_n, "the tile's share of the entry buffer is its entries up to the last contributor");
    out_ids.write_copy_of_slice(&ids[..max_n]);
    let alpha_max = f32x8::splat(ALPHA_MAX);
    // Pixel-centre y of each tile row (the forward's arithmetic: `(ty·16 + r) + 0.5`).
    let row_y: [f32; TS] = std::array::from_fn(|r| (ty * TILE) as f32 + r as f32 + 0.5);

    let (mut active, mut next) = (0u32, 0);
    for j in (0..max_n).rev() {
        while next < TILE_VECS && by_last[next].0 as usize > j {
            active |= 1 << by_last[next].1;
            next += 1;
        }
        if j >= PREFETCH {
            prefetch(&state.splats[ids[j - PREFETCH] as usize]);
        }
        let mut todo = (masks[j] & active) as u64;
        if todo == 0 {
            out[j].write([0.0; 10]);
            continue;
        }
        let s = &state.splats[ids[j] as usize];
        let [mx, my] = s.mean2d;
        let coefs = exponent_coefs(s.conic);
        let c = [s.color[0], s.color[1], s.color[2], s.depth].map(f32x8::splat);
        let entry = f32x8::splat(j as f32);
        // Lane-wise sums, reduced in a fixed order at the end: the moments Σe, Σe·dx, Σe·dy, Σe·dx², Σe·dx·dy,
        // Σe·dy², then Σ α T v_channel for r, g, b, depth.
        let mut sum = [f32x8::ZERO; 10];
        while todo != 0 {
            // The α of up to BATCH vectors first ([`alpha_terms_x8n`]), then each vector's update in order. A
            // short batch repeats its last vector's offsets for the α.
            let (batch, taken) = take_batch!(todo, BATCH);
            let offsets = batch.map(|k| {
                let (r, h) = vector_row_half(k);
                (xs[h] - f32x8::splat(mx), f32x8::splat(row_y[r] - my))
            });
            let [gs, raws, alphas, counts] =
                alpha_terms_x8n::<BATCH, false>(offsets.map(|(dx, dy)| exponent_x8(coefs, dx, dy)), [s.opacity; BATCH]);
            // The loop runs over the whole batch, so that the compiler keeps its arrays in registers; the
            // padding past `taken` updates the spare slot, where nothing counts (n_contrib 0), so it adds zeros.
            for b in 0..BATCH {
                let k = if b < taken { batch[b] } else { TILE_VECS };
                let (dx, dy) = offsets[b];
                let (g, raw, alpha) = (gs[b], raws[b], alphas[b]);
                let ok = counts[b] & entry.simd_lt(n_contrib[k]);
                let inv = f32x8::ONE / (f32x8::ONE - alpha);
                let t_here = t_state[k] * inv;
                let w = alpha * t_here;
                let mut dot = v[0][k].mul_add(c[0], v[1][k].mul_add(c[1], v[2][k] * c[2]));
                if DEPTH {
                    dot = v[3][k].mul_add(c[3], dot);
                }
                if OCCUPANCY {
                    dot += v[4][k];
                }
                let q = q_state[k];
                // The clamp at 0.99 has zero derivative where it is active; masked lanes become exact zeros.
                let dl_dalpha = t_here.mul_sub(dot, q * inv) & (ok & raw.simd_le(alpha_max));
                let e = g * dl_dalpha;
                let (edx, edy) = (e * dx, e * dy);
                sum[0] += e;
                sum[1] += edx;
                sum[2] += edy;
                sum[3] = edx.mul_add(dx, sum[3]);
                sum[4] = edx.mul_add(dy, sum[4]);
                sum[5] = edy.mul_add(dy, sum[5]);
                let mw = w & ok;
                for ch in 0..3 {
                    sum[6 + ch] = mw.mul_add(v[ch][k], sum[6 + ch]);
                }
                if DEPTH {
                    sum[9] = mw.mul_add(v[3][k], sum[9]);
                }
                // Written as arithmetic, not as selects with the old values (`0·dot + q = q`, `T·1 = T`): LLVM
                // turns such a select into a masked store, which is microcoded and slow on AMD's Zen.
                q_state[k] = mw.mul_add(dot, q);
                t_state[k] *= ok.select(inv, f32x8::ONE);
            }
        }
        let m = sum.map(|lanes| lanes.reduce_add());
        let [a, b, cc] = s.conic;
        let op = s.opacity;
        out[j].write([
            op * (a * m[1] + b * m[2]),
            op * (b * m[1] + cc * m[2]),
            -(op * 0.5 * m[3]),
            -(op * m[4]),
            -(op * 0.5 * m[5]),
            m[0],
            m[6],
            m[7],
            m[8],
            m[9],
        ]);
    }
}

/// Per tile, how many entries of its list its pixels composite: the largest `n_contrib` of its pixels.
fn entries_used(state: &RenderState) -> Vec<u32> {
    let (w, tiles_x) = (state.camera.width as usize, state.bins.tiles_x as usize);
    state
        .n_contrib
        .par_chunks(TS * w)
        .flat_map_iter(|band| {
            let mut most = vec![0u32; tiles_x];
            for row in band.chunks(w) {
                for (m, tile_row) in most.iter_mut().zip(row.chunks(TS)) {
                    *m = tile_row.iter().fold(*m, |a, &n| a.max(n));
                }
            }
            most
        })
        .collect()
}

/// Backward of rasterization for every splat.
pub fn rasterize_backward(state: &RenderState, cot: &ImageCotangents) -> SplatGrads {
    let bins = &state.bins;
    // Only each tile's entries up to its pixels' last contributor have gradients: the rest of its list (half
    // of all entries on a scene whose pixels saturate) is neither stored nor summed. The kept entries' sums
    // and splat ids, tile after tile; not zeroed first, since every tile writes all of its own.
    let used = entries_used(state);
    let total: usize = used.iter().map(|&n| n as usize).sum();
    let (mut entry_grads, mut entry_ids) = (Unwritten::new(total, [f32::NAN; 10]), Unwritten::new(total, u32::MAX));
    let lengths = || used.iter().map(|&n| n as usize);
    let tile_grads = split_lengths(entry_grads.slots(), lengths());
    let tile_ids = split_lengths(entry_ids.slots(), lengths());
    let (depth, occupancy) = (cot.v_depth.is_some(), cot.v_occupancy.is_some());
    tile_grads.into_par_iter().zip(tile_ids).enumerate().for_each(|(t, (out, out_ids))| {
        let (tx, ty) = (t as u32 % bins.tiles_x, t as u32 / bins.tiles_x);
        match (depth, occupancy) {
            (false, false) => backward_tile::<false, false>(tx, ty, t, state, cot, out, out_ids),
            (true, false) => backward_tile::<true, false>(tx, ty, t, state, cot, out, out_ids),
            (false, true) => backward_tile::<false, true>(tx, ty, t, state, cot, out, out_ids),
            (true, true) => backward_tile::<true, true>(tx, ty, t, state, cot, out, out_ids),
        }
    });
    // SAFETY: the tiles' slices cover both buffers, and `backward_tile` wrote all of its own.
    let (entry_grads, entry_ids) = unsafe { (entry_grads.assume_written(), entry_ids.assume_written()) };

    // Each splat's entry sums added in tile order (the order of `ids`). In parallel over ranges of splats,
    // each task streaming through all the kept entries and adding those of its own splats: the entries are
    // read in order, and each splat's additions happen in the same order whatever the split. Leaving out the
    // entries past a tile's last contributor changes no bit: their sums were +0, and a sum that starts at +0
    // is never −0, so adding +0 to it changes nothing.
    let n = state.splats.len();
    // Not zeroed first: the tasks below write every splat's gradients once.
    let (mut v_mean2d, mut v_conic, mut v_opacity) =
        (Unwritten::new(n, [f32::NAN; 2]), Unwritten::new(n, [f32::NAN; 3]), Unwritten::new(n, f32::NAN));
    let (mut v_color, mut v_depth) = (Unwritten::new(n, [f32::NAN; 3]), Unwritten::new(n, f32::NAN));
    // Every task reads all the entries: one per thread, and a few, not one per core, on a large machine.
    let part = n.div_ceil(rayon::current_num_threads().min(8)).max(1);
    v_mean2d
        .slots()
        .par_chunks_mut(part)
        .zip(v_conic.slots().par_chunks_mut(part))
        .zip(v_opacity.slots().par_chunks_mut(part))
        .zip(v_color.slots().par_chunks_mut(part))
        .zip(v_depth.slots().par_chunks_mut(part))
        .enumerate()
        .for_each(|(chunk, ((((v_mean2d, v_conic), v_opacity), v_color), v_depth))| {
            let (first, len) = (chunk * part, v_mean2d.len());
            let mut acc = vec![[0.0f32; 10]; len];
            // Eight entries at a time: which of them are this task's, without a branch per entry (half of
            // them would be mispredicted), then those in order.
            for (ids, grads) in entry_ids.chunks(8).zip(entry_grads.chunks(8)) {
                let mut mine = 0u32;
                for (l, &id) in ids.iter().enumerate() {
                    mine |= u32::from((id as usize).wrapping_sub(first) < len) << l;
                }
                while mine != 0 {
                    let l = mine.trailing_zeros() as usize;
                    mine &= mine - 1;
                    let (sum, g) = (&mut acc[ids[l] as usize - first], &grads[l]);
                    for k in 0..10 {
                        sum[k] += g[k];
                    }
                }
            }
            for (j, acc) in acc.iter().enumerate() {
                v_mean2d[j].write([acc[0], acc[1]]);
                v_conic[j].write([acc[2], acc[3], acc[4]]);
                v_opacity[j].write(acc[5]);
                v_color[j].write([acc[6], acc[7], acc[8]]);
                v_depth[j].write(acc[9]);
            }
        });
    // SAFETY: the chunks cover the splats, and each task wrote every splat of its chunk.
    unsafe {
        SplatGrads {
            v_mean2d: v_mean2d.assume_written(),
            v_conic: v_conic.assume_written(),
            v_opacity: v_opacity.assume_written(),
            v_color: v_color.assume_written(),
            v_depth: v_depth.assume_written(),
        }
    }
}
