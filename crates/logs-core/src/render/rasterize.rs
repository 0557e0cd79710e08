//! Stage 3 of rendering: front-to-back alpha compositing of each tile's splats.
//!
//! Contract, per pixel with centre `q` (3DGS semantics): walk the tile's list front to back; for splat `i`
//! let `d = q − mean`, `power = −½ dᵀ conic d`, `α = min(0.99, opacity·exp(power))`; skip it when `power > 0`
//! or `α < 1/255`; stop *before* a splat that would make the transmittance `T·(1 − α) < 1e-4`; otherwise add
//! `c·α·T` and set `T ← T·(1 − α)`. Outputs colour `Σ c α T + T_final·background`, depth `Σ z α T`
//! (not normalised), occupancy `1 − T_final`, and for the backward pass `T_final` and `n_contrib` — the
//! number of list entries up to and including the last one that contributed.
//!
//! Layout for speed: a tile is 256 pixels processed as one array per quantity; for each splat the loop runs
//! over all pixels of the rows its bounding box touches, branch-free, so the compiler vectorises it (hence
//! `fastmath::exp_neg`). Rows outside the box cannot reach α ≥ 1/255, so skipping them changes nothing.
//! Tile rows are rendered in parallel; every pixel is written by exactly one task.

use rayon::prelude::*;

use super::project::{Splat, ALPHA_MAX, ALPHA_MIN, TILE, T_MIN};
use super::tiles::TileBins;
use crate::camera::Camera;
use crate::fastmath::exp_neg;

pub(crate) const TILE_PIXELS: usize = (TILE * TILE) as usize;
const TS: usize = TILE as usize;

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

/// Pixel-centre coordinates of a tile's 256 pixels, row-major within the tile.
#[inline]
pub(crate) fn tile_pixel_centers(tx: u32, ty: u32) -> ([f32; TILE_PIXELS], [f32; TILE_PIXELS]) {
    let mut px = [0.0f32; TILE_PIXELS];
    let mut py = [0.0f32; TILE_PIXELS];
    for p in 0..TILE_PIXELS {
        px[p] = (tx * TILE) as f32 + (p % TS) as f32 + 0.5;
        py[p] = (ty * TILE) as f32 + (p / TS) as f32 + 0.5;
    }
    (px, py)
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

/// Per-pixel alpha of a splat at offsets `(dx, dy)`, and whether the splat counts there (power ≤ 0 and
/// α ≥ 1/255). Shared by the forward and backward passes so both see the same α.
#[inline(always)]
pub(crate) fn splat_alpha(s: &Splat, dx: f32, dy: f32) -> (f32, f32, bool) {
    let [a, b, c] = s.conic;
    let power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy;
    let g = exp_neg(power);
    let alpha = (s.opacity * g).min(ALPHA_MAX);
    (g, alpha, power <= 0.0 && alpha >= ALPHA_MIN)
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
    let (px, py) = tile_pixel_centers(tx, ty);
    let mut t = [1.0f32; TILE_PIXELS];
    let mut rgb = [[0.0f32; TILE_PIXELS]; 3];
    let mut dep = [0.0f32; TILE_PIXELS];
    let mut n_contrib = [0u32; TILE_PIXELS];
    let mut alive = [false; TILE_PIXELS];
    let cols = (width - tx * TILE).min(TILE) as usize;
    let rows = (height - ty * TILE).min(TILE) as usize;
    for r in 0..rows {
        alive[r * TS..r * TS + cols].fill(true);
    }

    for (j, &id) in ids.iter().enumerate() {
        if j % 16 == 0 && !alive.iter().any(|&a| a) {
            break;
        }
        let s = &splats[id as usize];
        let (r0, r1) = splat_rows(s, ty);
        let [mx, my] = s.mean2d;
        let [cr, cg, cb] = s.color;
        let z = s.depth;
        let entry = j as u32 + 1;
        for p in r0 * TS..r1 * TS {
            let (_, alpha, counts) = splat_alpha(s, px[p] - mx, py[p] - my);
            let next_t = t[p] * (1.0 - alpha);
            let ok = alive[p] & counts;
            let stop = ok & (next_t < T_MIN);
            let contrib = ok & !stop;
            let w = if contrib { alpha * t[p] } else { 0.0 };
            rgb[0][p] += w * cr;
            rgb[1][p] += w * cg;
            rgb[2][p] += w * cb;
            dep[p] += w * z;
            t[p] = if contrib { next_t } else { t[p] };
            n_contrib[p] = if contrib { entry } else { n_contrib[p] };
            alive[p] &= !stop;
        }
    }

    for r in 0..rows {
        for c in 0..cols {
            let p = r * TS + c;
            let o = r * width as usize + (tx * TILE) as usize + c;
            for ch in 0..3 {
                out.color[3 * o + ch] = rgb[ch][p] + t[p] * background[ch];
            }
            out.depth[o] = dep[p];
            out.occupancy[o] = 1.0 - t[p];
            out.final_t[o] = t[p];
            out.n_contrib[o] = n_contrib[p];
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
