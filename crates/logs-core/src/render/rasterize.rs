//! Stage 3 of rendering: front-to-back alpha compositing of each tile's splats.
//!
//! Contract, per pixel with centre `q` (3DGS semantics): walk the tile's list front to back; for splat `i`
//! let `d = q − mean`, `power = −½ dᵀ conic d`, `α = min(0.99, opacity·exp(power))`; skip it when `power > 0`
//! or `α < 1/255`; stop *before* a splat that would make the transmittance `T·(1 − α) < 1e-4`; otherwise add
//! `c·α·T` and set `T ← T·(1 − α)`. Outputs colour `Σ c α T + T_final·background`, depth `Σ z α T`
//! (not normalised), occupancy `1 − T_final`, and for the backward pass `T_final` and `n_contrib` — the
//! number of list entries up to and including the last one that contributed.
//!
//! Layout for speed: a tile is 256 pixels held as 32 eight-lane vectors per quantity (`wide::f32x8`); for
//! each splat the loop runs over all pixels of the rows its bounding box touches, branch-free with lane
//! masks. Rows outside the box cannot reach α ≥ 1/255, so skipping them changes nothing.
//! Tile rows are rendered in parallel; every pixel is written by exactly one task.

use rayon::prelude::*;

use super::project::{Splat, ALPHA_MAX, ALPHA_MIN, TILE, T_MIN};
use super::tiles::TileBins;
use crate::camera::Camera;
use crate::fastmath::exp_neg_x8;
use wide::f32x8;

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

/// A splat's per-pixel terms on 8 lanes: `G = exp(power)`, the raw `opacity·G`, the clamped α, and the mask
/// of lanes where it counts (`power ≤ 0` and `α ≥ 1/255`). Shared by the forward and backward passes so
/// both see the same α.
#[inline(always)]
pub(crate) fn splat_alpha_x8(s: &Splat, dx: f32x8, dy: f32x8) -> (f32x8, f32x8, f32x8, f32x8) {
    let [a, b, c] = s.conic.map(f32x8::splat);
    let power = f32x8::splat(-0.5) * (a * dx * dx + c * dy * dy) - b * dx * dy;
    let g = exp_neg_x8(power);
    let raw = f32x8::splat(s.opacity) * g;
    let alpha = raw.fast_min(f32x8::splat(ALPHA_MAX));
    let counts = power.simd_le(f32x8::ZERO) & alpha.simd_ge(f32x8::splat(ALPHA_MIN));
    (g, raw, alpha, counts)
}

struct TileOut<'a> {
    width: u32,
    height: u32,
    background: [f32; 3],
    color: &'a mut [f32],
    depth: &'a mut [f32],
    occupancy: &'a mut [f32],
    final_t: &'a mut [f32],
    n_contrib: &'a mut [u32],
}

fn rasterize_tile(tx: u32, ty: u32, ids: &[u32], splats: &[Splat], out: &mut TileOut) {
    let (width, height, background) = (out.width, out.height, out.background);
    let xs = tile_columns(tx);
    let cols = (width - tx * TILE).min(TILE) as usize;
    let rows = (height - ty * TILE).min(TILE) as usize;
    let mut t = [f32x8::ONE; TILE_VECS];
    let mut rgb = [[f32x8::ZERO; TILE_VECS]; 3];
    let mut dep = [f32x8::ZERO; TILE_VECS];
    // Entry counts as f32 (exact below 2^24), so every per-lane select stays in one vector type.
    let mut n_contrib = [f32x8::ZERO; TILE_VECS];
    // All-ones lanes while a pixel still composites; zero once it stopped or lies outside the image.
    let mut alive = [f32x8::ZERO; TILE_VECS];
    for r in 0..rows {
        for h in 0..ROW_VECS {
            let inside: [f32; 8] = std::array::from_fn(|l| if 8 * h + l < cols { 1.0 } else { 0.0 });
            alive[r * ROW_VECS + h] = f32x8::from(inside).simd_gt(f32x8::ZERO);
        }
    }
    let t_min = f32x8::splat(T_MIN);

    for (j, &id) in ids.iter().enumerate() {
        if j % 16 == 0 && !alive.iter().fold(f32x8::ZERO, |acc, &a| acc | a).any() {
            break;
        }
        let s = &splats[id as usize];
        let (r0, r1) = splat_rows(s, ty);
        let [mx, my] = s.mean2d;
        let color = s.color.map(f32x8::splat);
        let z = f32x8::splat(s.depth);
        let entry = f32x8::splat((j + 1) as f32);
        for r in r0..r1 {
            let dy = f32x8::splat((ty * TILE) as f32 + r as f32 + 0.5 - my);
            for (h, x) in xs.iter().enumerate() {
                let k = r * ROW_VECS + h;
                let (_, _, alpha, counts) = splat_alpha_x8(s, *x - f32x8::splat(mx), dy);
                let next_t = t[k] * (f32x8::ONE - alpha);
                let ok = alive[k] & counts;
                let stop = ok & next_t.simd_lt(t_min);
                let contrib = ok & !stop;
                let w = (alpha * t[k]) & contrib;
                for ch in 0..3 {
                    rgb[ch][k] += w * color[ch];
                }
                dep[k] += w * z;
                t[k] = contrib.select(next_t, t[k]);
                n_contrib[k] = contrib.select(entry, n_contrib[k]);
                alive[k] &= !stop;
            }
        }
    }

    for r in 0..rows {
        let row = |v: &[f32x8; TILE_VECS]| -> [f32; TS] {
            let mut out = [0.0; TS];
            for h in 0..ROW_VECS {
                out[8 * h..8 * h + 8].copy_from_slice(&v[r * ROW_VECS + h].to_array());
            }
            out
        };
        let (tr, dr, nr) = (row(&t), row(&dep), row(&n_contrib));
        let rgb_r = [row(&rgb[0]), row(&rgb[1]), row(&rgb[2])];
        for c in 0..cols {
            let o = r * width as usize + (tx * TILE) as usize + c;
            for ch in 0..3 {
                out.color[3 * o + ch] = rgb_r[ch][c] + tr[c] * background[ch];
            }
            out.depth[o] = dr[c];
            out.occupancy[o] = 1.0 - tr[c];
            out.final_t[o] = tr[c];
            out.n_contrib[o] = nr[c] as u32;
        }
    }
}

pub fn rasterize(splats: &[Splat], bins: &TileBins, camera: &Camera, background: [f32; 3]) -> Rendered {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut out = Rendered {
        color: vec![0.0; w * h * 3],
        depth: vec![0.0; w * h],
        occupancy: vec![0.0; w * h],
        final_t: vec![0.0; w * h],
        n_contrib: vec![0; w * h],
    };
    let band = TS * w;
    out.color
        .par_chunks_mut(3 * band)
        .zip(out.depth.par_chunks_mut(band))
        .zip(out.occupancy.par_chunks_mut(band))
        .zip(out.final_t.par_chunks_mut(band))
        .zip(out.n_contrib.par_chunks_mut(band))
        .enumerate()
        .for_each(|(ty, ((((color, depth), occupancy), final_t), n_contrib))| {
            let ty = ty as u32;
            let (width, height) = (camera.width, camera.height);
            let mut tile_out = TileOut { width, height, background, color, depth, occupancy, final_t, n_contrib };
            for tx in 0..bins.tiles_x {
                let t = (ty * bins.tiles_x + tx) as usize;
                rasterize_tile(tx, ty, bins.tile(t), splats, &mut tile_out);
            }
        });
    out
}
