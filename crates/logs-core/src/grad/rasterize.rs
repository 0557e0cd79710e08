//! Backward of stage 3 (rasterization): cotangents of colour, depth and occupancy → per-splat gradients of
//! the 2-D mean, conic, opacity, colour and depth.
//!
//! Contract: the vector-Jacobian product of [`crate::render::rasterize`] at the state it left, treating the
//! tile lists, the skip decisions (`α < 1/255`, `power > 0`) and the early stop as fixed (they are piecewise
//! constant). Unlike the reference 3DGS code, the gradient through `min(0.99, ·)` is zero where the clamp is
//! active. Walks each pixel's list back to front, recovering `T_i = T_{i+1} / (1 − α_i)` and the colour
//! behind each splat as 3DGS does; occupancy is the channel whose colour is 1 and depth the channel whose
//! colour is `z`.
//!
//! Per-entry sums go to a buffer aligned with the tile lists and are then added per splat in tile order, so
//! the result does not depend on the thread count.

use rayon::prelude::*;

use crate::render::project::{Splat, ALPHA_MAX, TILE};
use crate::render::rasterize::{splat_alpha_x8, splat_rows, tile_columns, ROW_VECS, TILE_PIXELS, TILE_VECS};
use crate::render::RenderState;
use wide::f32x8;

const TS: usize = TILE as usize;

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

fn backward_tile(tx: u32, ty: u32, ids: &[u32], state: &RenderState, cot: &ImageCotangents, out: &mut [EntryGrad]) {
    let width = state.camera.width as usize;
    let cols = (state.camera.width - tx * TILE).min(TILE) as usize;
    let rows = (state.camera.height - ty * TILE).min(TILE) as usize;
    let bg = state.settings.background;
    let xs = tile_columns(tx);

    // Per pixel, as 32 eight-lane vectors: cotangents (r, g, b, depth, occupancy), T_final, n_contrib.
    let mut v = [[0.0f32; TILE_PIXELS]; 5];
    let mut final_t = [1.0f32; TILE_PIXELS];
    let mut n_contrib = [0.0f32; TILE_PIXELS];
    let mut row_max = [0u32; TS];
    for r in 0..rows {
        for c in 0..cols {
            let p = r * TS + c;
            let o = (ty * TILE) as usize * width + r * width + (tx * TILE) as usize + c;
            for (ch, v_ch) in v.iter_mut().take(3).enumerate() {
                v_ch[p] = cot.v_color[3 * o + ch];
            }
            v[3][p] = cot.v_depth.map_or(0.0, |d| d[o]);
            v[4][p] = cot.v_occupancy.map_or(0.0, |d| d[o]);
            final_t[p] = state.final_t[o];
            n_contrib[p] = state.n_contrib[o] as f32;
            row_max[r] = row_max[r].max(state.n_contrib[o]);
        }
    }
    let vecs = |a: &[f32; TILE_PIXELS]| -> [f32x8; TILE_VECS] {
        std::array::from_fn(|k| f32x8::from(<[f32; 8]>::try_from(&a[8 * k..8 * k + 8]).unwrap()))
    };
    let v = [vecs(&v[0]), vecs(&v[1]), vecs(&v[2]), vecs(&v[3]), vecs(&v[4])];
    let final_t = vecs(&final_t);
    let n_contrib = vecs(&n_contrib);
    let bg_dot: [f32x8; TILE_VECS] = std::array::from_fn(|k| {
        f32x8::splat(bg[0]) * v[0][k] + f32x8::splat(bg[1]) * v[1][k] + f32x8::splat(bg[2]) * v[2][k]
    });
    let mut t = final_t;
    let mut acc = [[f32x8::ZERO; TILE_VECS]; 5];
    let mut last_c = [[f32x8::ZERO; TILE_VECS]; 5];
    let mut last_alpha = [f32x8::ZERO; TILE_VECS];
    let alpha_max = f32x8::splat(ALPHA_MAX);
    let half = f32x8::splat(0.5);

    let max_n = row_max.iter().copied().max().unwrap_or(0) as usize;
    for j in (0..max_n).rev() {
        let s: &Splat = &state.splats[ids[j] as usize];
        let (r0, r1) = splat_rows(s, ty);
        let [mx, my] = s.mean2d;
        let [ca, cb, cc] = s.conic.map(f32x8::splat);
        let opacity = f32x8::splat(s.opacity);
        let c = [s.color[0], s.color[1], s.color[2], s.depth, 1.0].map(f32x8::splat);
        let entry = f32x8::splat(j as f32);
        // Lane-wise partial sums, reduced in a fixed order at the end.
        let mut sum = [f32x8::ZERO; 10];
        for r in r0..r1 {
            if j as u32 >= row_max[r] {
                continue;
            }
            let dy = f32x8::splat((ty * TILE) as f32 + r as f32 + 0.5 - my);
            for (h, x) in xs.iter().enumerate() {
                let k = r * ROW_VECS + h;
                let dx = *x - f32x8::splat(mx);
                let (g, raw, alpha, counts) = splat_alpha_x8(s, dx, dy);
                let ok = counts & entry.simd_lt(n_contrib[k]);
                let one_minus = f32x8::ONE - alpha;
                let t_here = t[k] / one_minus;
                let w = alpha * t_here;
                let la = last_alpha[k];
                let mut dl_dalpha = f32x8::ZERO;
                let mut acc_new = [f32x8::ZERO; 5];
                for ch in 0..5 {
                    acc_new[ch] = la * last_c[ch][k] + (f32x8::ONE - la) * acc[ch][k];
                    dl_dalpha += (c[ch] - acc_new[ch]) * v[ch][k];
                }
                dl_dalpha = dl_dalpha * t_here - final_t[k] / one_minus * bg_dot[k];
                // The clamp at 0.99 has zero derivative where it is active; masked lanes become exact zeros.
                let dl_dalpha = dl_dalpha & (ok & raw.simd_le(alpha_max));
                let dl_dg = opacity * dl_dalpha;
                let (gdx, gdy) = (g * dx, g * dy);
                let dg_ddx = -(gdx * ca) - gdy * cb;
                let dg_ddy = -(gdy * cc) - gdx * cb;
                sum[0] -= dl_dg * dg_ddx;
                sum[1] -= dl_dg * dg_ddy;
                sum[2] -= half * gdx * dx * dl_dg;
                sum[3] -= gdx * dy * dl_dg;
                sum[4] -= half * gdy * dy * dl_dg;
                sum[5] += g * dl_dalpha;
                let mw = w & ok;
                for ch in 0..4 {
                    sum[6 + ch] += mw * v[ch][k];
                }
                t[k] = ok.select(t_here, t[k]);
                for ch in 0..5 {
                    acc[ch][k] = ok.select(acc_new[ch], acc[ch][k]);
                    last_c[ch][k] = ok.select(c[ch], last_c[ch][k]);
                }
                last_alpha[k] = ok.select(alpha, la);
            }
        }
        out[j] = sum.map(|lanes| lanes.reduce_add());
    }
}

/// Backward of rasterization for every splat.
pub fn rasterize_backward(state: &RenderState, cot: &ImageCotangents) -> SplatGrads {
    let bins = &state.bins;
    let mut entry_grads = vec![[0.0f32; 10]; bins.ids.len()];
    let mut per_tile: Vec<&mut [EntryGrad]> = Vec::with_capacity(bins.num_tiles());
    let mut rest = entry_grads.as_mut_slice();
    for t in 0..bins.num_tiles() {
        let (head, tail) = rest.split_at_mut((bins.offsets[t + 1] - bins.offsets[t]) as usize);
        per_tile.push(head);
        rest = tail;
    }
    per_tile.into_par_iter().enumerate().for_each(|(t, out)| {
        let (tx, ty) = (t as u32 % bins.tiles_x, t as u32 / bins.tiles_x);
        backward_tile(tx, ty, bins.tile(t), state, cot, out);
    });

    let n = state.splats.len();
    let mut grads = SplatGrads {
        v_mean2d: vec![[0.0; 2]; n],
        v_conic: vec![[0.0; 3]; n],
        v_opacity: vec![0.0; n],
        v_color: vec![[0.0; 3]; n],
        v_depth: vec![0.0; n],
    };
    for (&id, e) in bins.ids.iter().zip(&entry_grads) {
        let i = id as usize;
        grads.v_mean2d[i][0] += e[0];
        grads.v_mean2d[i][1] += e[1];
        for k in 0..3 {
            grads.v_conic[i][k] += e[2 + k];
            grads.v_color[i][k] += e[6 + k];
        }
        grads.v_opacity[i] += e[5];
        grads.v_depth[i] += e[9];
    }
    grads
}
