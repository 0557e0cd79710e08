//! Stage 3 of rendering: front-to-back alpha compositing of each tile's splats.
//!
//! Contract, per pixel with centre `q` (3DGS semantics): walk the tile's list front to back; for splat `i`
//! let `d = q − mean`, `power = −½ dᵀ conic d`, `α = min(0.99, opacity·exp(power))`; skip it when `power > 0`
//! or `α < 1/255`; stop *before* a splat that would make the transmittance `T·(1 − α) < 1e-4`; otherwise add
//! `c·α·T` and set `T ← T·(1 − α)`. Outputs colour `Σ c α T + T_final·background`, depth `Σ z α T`
//! (not normalised), occupancy `1 − T_final`, and for the backward pass `T_final` and `n_contrib` — the
//! number of list entries up to and including the last one that contributed.
//!
//! Layout for speed: a tile is 256 pixels held as 32 eight-lane vectors (`wide::f32x8`, vector `v` = row
//! `v % 16`, columns `8·(v / 16)..+8`). The list is taken [`CHUNK`] entries at a time (their parameters
//! gathered as structure-of-arrays); each vector still compositing then walks, front to back with its state
//! in registers, the chunk's entries whose row-segment mask ([`TileBins::masks`]) reaches it, branch-free
//! over its lanes, and drops out for good once its last lane stopped. Segments outside an entry's mask
//! cannot reach α ≥ 1/255, so skipping them changes nothing: every pixel sees exactly the operations of the
//! plain per-pixel loop above, in the same order.
//! Tile rows are rendered in parallel; every pixel is written by exactly one task.
//!
//! [`rasterize_only`] renders the pixels of a mask and leaves the others unrendered (as if no splat reached
//! them: background colour, zero depth and occupancy, `T_final = 1`, no contributor). A lane outside the mask
//! never composites, and a vector or tile without a masked pixel is not walked at all; the masked pixels are
//! those of [`rasterize`], bit for bit (each lane's compositing depends on its own pixel only).

use rayon::prelude::*;

use super::project::{Splat, ALPHA_MAX, ALPHA_MIN, TILE, T_MIN};
use super::tiles::TileBins;
use crate::camera::Camera;
use crate::fastmath::{exp_neg, exp_neg_x8};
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

/// The scalar twin of [`splat_alpha_x8`]: splat `s`'s α at pixel centre `(x, y)` (the same operations, so
/// the same bits), or `None` where the rasterizer skips it (`power > 0` or `α < 1/255`).
pub fn splat_alpha(s: &Splat, x: f32, y: f32) -> Option<f32> {
    let (dx, dy) = (x - s.mean2d[0], y - s.mean2d[1]);
    let [a, b, c] = s.conic;
    let power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy;
    let alpha = (s.opacity * exp_neg(power)).min(ALPHA_MAX);
    (power <= 0.0 && alpha >= ALPHA_MIN).then_some(alpha)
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

/// Entries of a tile list gathered at a time (their parameters as structure-of-arrays).
pub(crate) const CHUNK: usize = 64;

/// The compositing parameters of up to [`CHUNK`] consecutive entries of a tile list.
pub(crate) struct ChunkParams {
    pub mx: [f32; CHUNK],
    pub my: [f32; CHUNK],
    pub conic: [[f32; CHUNK]; 3],
    pub opacity: [f32; CHUNK],
    pub color: [[f32; CHUNK]; 3],
    pub depth: [f32; CHUNK],
}

impl ChunkParams {
    pub(crate) fn new() -> Self {
        Self {
            mx: [0.0; CHUNK],
            my: [0.0; CHUNK],
            conic: [[0.0; CHUNK]; 3],
            opacity: [0.0; CHUNK],
            color: [[0.0; CHUNK]; 3],
            depth: [0.0; CHUNK],
        }
    }

    #[inline]
    pub(crate) fn gather(&mut self, ids: &[u32], splats: &[Splat]) {
        for (e, &id) in ids.iter().enumerate() {
            let s = &splats[id as usize];
            self.mx[e] = s.mean2d[0];
            self.my[e] = s.mean2d[1];
            for k in 0..3 {
                self.conic[k][e] = s.conic[k];
                self.color[k][e] = s.color[k];
            }
            self.opacity[e] = s.opacity;
            self.depth[e] = s.depth;
        }
    }
}

/// `cover[v]`: bit `e` set when entry `e` of the chunk may reach vector `v` (bit `v` of its mask), for the
/// vectors in `wanted`.
#[inline]
pub(crate) fn transpose_masks(masks: &[u32], wanted: u32, cover: &mut [u64; TILE_VECS]) {
    *cover = [0; TILE_VECS];
    for (e, &m) in masks.iter().enumerate() {
        let mut m = m & wanted;
        while m != 0 {
            let v = m.trailing_zeros() as usize;
            cover[v] |= 1 << e;
            m &= m - 1;
        }
    }
}

/// The `(row, half)` of tile vector `v` (mask bit `16·h + r`).
#[inline(always)]
pub(crate) fn vector_row_half(v: usize) -> (usize, usize) {
    (v % TS, v / TS)
}

/// The per-lane terms of entry `e` of a chunk at eight pixels, as [`splat_alpha_x8`] computes them for the
/// splat (the same operations, so the same bits).
#[inline(always)]
pub(crate) fn chunk_alpha_x8(p: &ChunkParams, e: usize, dx: f32x8, dy: f32x8) -> (f32x8, f32x8, f32x8, f32x8) {
    let (a, b, c) = (f32x8::splat(p.conic[0][e]), f32x8::splat(p.conic[1][e]), f32x8::splat(p.conic[2][e]));
    let power = f32x8::splat(-0.5) * (a * dx * dx + c * dy * dy) - b * dx * dy;
    let g = exp_neg_x8(power);
    let raw = f32x8::splat(p.opacity[e]) * g;
    let alpha = raw.fast_min(f32x8::splat(ALPHA_MAX));
    let counts = power.simd_le(f32x8::ZERO) & alpha.simd_ge(f32x8::splat(ALPHA_MIN));
    (g, raw, alpha, counts)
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
        params.gather(&ids[j0..j1], splats);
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
            while entries != 0 {
                let e = entries.trailing_zeros() as usize;
                entries &= entries - 1;
                let dx = x - f32x8::splat(params.mx[e]);
                let dy = f32x8::splat(y - params.my[e]);
                let (_, _, alpha, counts) = chunk_alpha_x8(&params, e, dx, dy);
                let next_t = tv * (f32x8::ONE - alpha);
                let ok = av & counts;
                let stop = ok & next_t.simd_lt(t_min);
                let contrib = ok & !stop;
                let w = (alpha * tv) & contrib;
                rv += w * f32x8::splat(params.color[0][e]);
                gv += w * f32x8::splat(params.color[1][e]);
                bv += w * f32x8::splat(params.color[2][e]);
                dv += w * f32x8::splat(params.depth[e]);
                tv = contrib.select(next_t, tv);
                nv = contrib.select(f32x8::splat((j0 + e + 1) as f32), nv);
                av &= !stop;
                if stop.any() && !av.any() {
                    live &= !(1 << v);
                    break;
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
                rasterize_tile(tx, ty, bins.tile(t), bins.tile_masks(t), splats, only, &mut tile_out);
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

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
            let (_, _, alpha, counts) =
                splat_alpha_x8(&s, xs - f32x8::splat(s.mean2d[0]), f32x8::splat(y - s.mean2d[1]));
            let (alpha, counts) = (alpha.to_array(), counts.to_bitmask());
            for l in 0..8 {
                let want = splat_alpha(&s, x0 + l as f32, y);
                let got = (counts >> l & 1 == 1).then_some(alpha[l]);
                assert_eq!(got.map(f32::to_bits), want.map(f32::to_bits), "{s:?} at ({}, {y})", x0 + l as f32);
            }
        }
    }
}
