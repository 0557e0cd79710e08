//! Stage 2 of rendering: bin splats into 16×16 tiles, each tile's list sorted front to back, with the part of
//! the tile each entry can reach.
//!
//! Contract: `offsets[t]..offsets[t+1]` indexes `ids` and `masks`. `ids` are the splats that can reach
//! `α ≥ 1/255` at a pixel centre of tile `t` (row-major tiles), in increasing `(depth, index)` order — a total
//! order, so the lists do not depend on the thread count. `masks` says where in the tile: bit `16·h + r` is set
//! when the splat may reach `α ≥ 1/255` on the pixel centres of row `r`, columns `8h..8h+8` (one eight-lane
//! vector of the rasterizer) inside the image. Both are conservative and exact up to a margin: a splat is left
//! out of a tile, or a bit cleared, only where the rasterizer's own f32 evaluation of `α` stays below 1/255
//! (the ellipse `qᵀ conic q ≤ 2 ln(255·opacity)`, widened for rounding, intersected with each row's pixel
//! centres — the "exact ellipse–tile overlap" of gsplat / StopThePop rather than the bounding box), so
//! dropping them changes no pixel.
//!
//! Done as a radix sort of the visible splats by depth (stable, so ties keep index order); then, in parallel
//! over chunks of that order, each splat tested against the tiles of its bounding box, its hits appended to
//! the chunk's list for their tile row; then, in parallel over tile rows, the chunks' lists in chunk order
//! counting-sorted into the tiles. After one gather of the splats in depth order, every pass reads its input
//! in order (a test compares the result with the contract read plainly).

use rayon::prelude::*;
use wide::f32x8;

use super::project::{Splat, ALPHA_MIN, TILE};
use crate::camera::Camera;
use crate::unwritten::{split_lengths, Unwritten};

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TileBins {
    pub tiles_x: u32,
    pub tiles_y: u32,
    /// `[tiles_x·tiles_y + 1]` start of each tile's list in `ids`.
    pub offsets: Vec<u32>,
    /// Splat indices, tile by tile, front to back.
    pub ids: Vec<u32>,
    /// Per entry of `ids`: the tile's eight-pixel row segments the splat may reach (bit `16·h + r`: row `r`,
    /// columns `8h..8h+8`).
    pub masks: Vec<u32>,
}

impl TileBins {
    pub fn num_tiles(&self) -> usize {
        (self.tiles_x * self.tiles_y) as usize
    }

    pub fn tile(&self, t: usize) -> &[u32] {
        &self.ids[self.offsets[t] as usize..self.offsets[t + 1] as usize]
    }

    /// The row-segment masks of tile `t`'s entries (aligned with [`TileBins::tile`]).
    pub fn tile_masks(&self, t: usize) -> &[u32] {
        &self.masks[self.offsets[t] as usize..self.offsets[t + 1] as usize]
    }
}

/// A depth as a `u32` whose unsigned order is the float order (negative depths included).
#[inline]
fn depth_key(z: f32) -> u32 {
    let bits = z.to_bits();
    if bits >> 31 == 1 {
        !bits
    } else {
        bits | 0x8000_0000
    }
}

/// Splats per task when the sort keys are made.
const KEY_CHUNK: usize = 8192;

/// The visible splats in increasing `(depth, index)` order: LSD radix sort, stable, of the keys less their
/// least, in as few passes of at most 12 bits as their range needs (two on a scene at depths 2–6, three at
/// most), the keys made in parallel.
fn depth_order(splats: &[Splat]) -> Vec<u32> {
    // The keys in parallel, straight into one buffer: each chunk's visible count first, then its keys into
    // its part. (A rayon `collect` of the filtered keys made the allocator hand pages back and fault them in
    // again on every render of the room scene: 4k page faults per forward.)
    let visible: Vec<usize> =
        splats.par_chunks(KEY_CHUNK).map(|chunk| chunk.iter().filter(|s| s.is_visible()).count()).collect();
    let mut keys = Unwritten::new(visible.iter().sum(), (u32::MAX, u32::MAX));
    let parts = split_lengths(keys.slots(), visible.iter().copied());
    splats.par_chunks(KEY_CHUNK).zip(parts).enumerate().for_each(|(c, (chunk, part))| {
        let visible = chunk.iter().enumerate().filter(|(_, s)| s.is_visible());
        for (slot, (i, s)) in part.iter_mut().zip(visible) {
            slot.write((depth_key(s.depth), (c * KEY_CHUNK + i) as u32));
        }
    });
    // SAFETY: the parts cover the buffer, and each chunk wrote one key per visible splat into its own part.
    let mut keys = unsafe { keys.assume_written() };
    let (least, most) = keys.iter().fold((u32::MAX, 0), |(lo, hi), &(k, _)| (lo.min(k), hi.max(k)));
    let bits = 32 - most.saturating_sub(least).leading_zeros();
    let passes = bits.div_ceil(12);
    let width = if passes == 0 { 0 } else { bits.div_ceil(passes) };
    let digit_mask = (1u32 << width) - 1;
    for key in &mut keys {
        key.0 -= least;
    }
    let mut other = vec![(0u32, 0u32); keys.len()];
    let mut counts = vec![0u32; 1 << width];
    for pass in 0..passes {
        let shift = width * pass;
        counts.fill(0);
        for &(k, _) in &keys {
            counts[((k >> shift) & digit_mask) as usize] += 1;
        }
        let mut sum = 0;
        for c in counts.iter_mut() {
            let n = *c;
            *c = sum;
            sum += n;
        }
        for &(k, i) in &keys {
            let slot = &mut counts[((k >> shift) & digit_mask) as usize];
            other[*slot as usize] = (k, i);
            *slot += 1;
        }
        std::mem::swap(&mut keys, &mut other);
    }
    keys.into_iter().map(|(_, i)| i).collect()
}

/// What the tile test needs of a splat (relative to its mean): the ellipse `a dx² + 2b dx dy + c dy² ≤ L'`
/// row by row, `dx ∈ −(b/a)·dy ± √(a·L' − det·dy²)/a`, with `det = ac − b²` and `L'` the level of
/// `α = 1/255` widened by the rasterizer's worst f32 rounding.
#[derive(Clone, Copy)]
pub(crate) struct Footprint {
    mean: [f32; 2],
    inv_a: f32,
    b_over_a: f32,
    a_level: f32,
    det: f32,
}

impl Footprint {
    pub(crate) fn new(s: &Splat) -> Self {
        let [a, b, c] = s.conic.map(|v| v as f64);
        // α = opacity·exp(−q/2) ≥ 1/255  ⇔  q ≤ 2 ln(255·opacity).
        let level = 2.0 * (s.opacity as f64 / ALPHA_MIN as f64).ln();
        // The rasterizer evaluates q in f32 on terms bounded by `scale` over any tile the bounding box
        // reaches (|dx| ≤ extent_x + 16, |dy| ≤ extent_y + 16); a few roundings of them and the relative
        // error of its exp (< 1e-6) stay far inside this margin.
        let (xm, ym) = (s.extent[0] as f64 + 16.0, s.extent[1] as f64 + 16.0);
        let scale = (a + b.abs()) * xm * xm + (c + b.abs()) * ym * ym;
        let level = level * (1.0 + 1e-4) + 1e-4 + 1e-6 * scale;
        // Products of f32 values are exact in f64: `det` is the exact determinant, rounded down.
        let det = ((a * c - b * b) * (1.0 - 1e-6)).max(0.0);
        Self {
            mean: s.mean2d,
            inv_a: (1.0 / a) as f32,
            b_over_a: (b / a) as f32,
            a_level: (a * level * (1.0 + 1e-6)) as f32,
            det: det as f32,
        }
    }

    /// The pixel-centre x range `[lo, hi]` (widened for rounding) of each of the 16 rows of tile row `ty`
    /// where the splat may reach `α ≥ 1/255`; empty (`lo > hi`) on rows it misses and on the `rows_in`.. rows
    /// below the image.
    #[inline]
    pub(crate) fn row_spans(&self, ty: u32, rows_in: u32) -> RowSpans {
        let [mx, my] = self.mean;
        let top = (ty * TILE) as f32 + 0.5 - my;
        let (mut lo, mut hi) = ([f32x8::ZERO; 2], [f32x8::ZERO; 2]);
        for half_rows in 0..2 {
            let r = f32x8::from(std::array::from_fn::<f32, 8, _>(|l| (8 * half_rows + l) as f32));
            let dy = f32x8::splat(top) + r;
            let disc = f32x8::splat(self.a_level) - f32x8::splat(self.det) * dy * dy;
            let valid = disc.simd_ge(f32x8::ZERO) & r.simd_lt(f32x8::splat(rows_in as f32));
            let hw = disc.fast_max(f32x8::ZERO).sqrt() * f32x8::splat(self.inv_a);
            let centre = f32x8::splat(mx) - f32x8::splat(self.b_over_a) * dy;
            let margin = f32x8::splat(0.01) + f32x8::splat(1e-5) * (centre.abs() + hw);
            lo[half_rows] = valid.select(centre - hw - margin, f32x8::splat(f32::INFINITY));
            hi[half_rows] = valid.select(centre + hw + margin, f32x8::splat(f32::NEG_INFINITY));
        }
        RowSpans { lo, hi }
    }
}

/// Per-row pixel-centre x ranges of a splat over one tile row (rows 0–7, 8–15).
pub(crate) struct RowSpans {
    lo: [f32x8; 2],
    hi: [f32x8; 2],
}

impl RowSpans {
    /// The row segments of a tile the spans reach (see [`TileBins::masks`]), given the pixel-centre x of
    /// the first and last column of each of its two segments ([`segment_bounds`]).
    #[inline(always)]
    pub(crate) fn tile_mask(&self, bounds: &[[f32; 2]; 2]) -> u32 {
        let mut mask = 0;
        for (h, [x0, x1]) in bounds.iter().enumerate() {
            let (x0, x1) = (f32x8::splat(*x0), f32x8::splat(*x1));
            for half_rows in 0..2 {
                let hit = self.lo[half_rows].simd_le(x1) & self.hi[half_rows].simd_ge(x0);
                mask |= hit.to_bitmask() << (16 * h + 8 * half_rows);
            }
        }
        mask
    }
}

/// Per tile column: the pixel-centre x of the first and last column inside the image of its two eight-pixel
/// segments (`[+∞, −∞]` for a segment outside the image, which no span reaches).
pub(crate) fn segment_bounds(camera: &Camera) -> Vec<[[f32; 2]; 2]> {
    (0..camera.width.div_ceil(TILE))
        .map(|tx| {
            let cols = (camera.width - tx * TILE).min(TILE);
            let left = (tx * TILE) as f32 + 0.5;
            std::array::from_fn(|h| {
                let h = h as u32;
                if 8 * h < cols {
                    [left + (8 * h) as f32, left + ((8 * h + 8).min(cols) - 1) as f32]
                } else {
                    [f32::INFINITY, f32::NEG_INFINITY]
                }
            })
        })
        .collect()
}

/// Splats in depth order per task of the first binning pass.
const BIN_CHUNK: usize = 4096;

pub fn bin(splats: &[Splat], camera: &Camera) -> TileBins {
    let tiles_x = camera.width.div_ceil(TILE);
    let tiles_y = camera.height.div_ceil(TILE) as usize;
    let order = depth_order(splats);
    let bounds = segment_bounds(camera);

    // Pass 1, over the splats in depth order, a chunk per task: each splat against the tiles of its bounding
    // box, its hits `(tile column, splat, mask)` appended to the chunk's list for the tile row. The splats are
    // read in depth order, a cache miss each: they are copied first in a loop that does nothing else, whose
    // independent loads the CPU overlaps (the footprints' f64 arithmetic between them kept one miss at a time
    // in flight). Every later read streams.
    let chunk_hits: Vec<Vec<Vec<(u32, u32, u32)>>> = order
        .par_chunks(BIN_CHUNK)
        .map(|chunk| {
            let gathered: Vec<Splat> = chunk.iter().map(|&i| splats[i as usize]).collect();
            // Room for every tile of the boxes, so that the lists never grow by copying.
            let mut room = vec![0usize; tiles_y];
            for s in &gathered {
                let [x0, y0, x1, y1] = s.tiles;
                for r in &mut room[y0 as usize..y1 as usize] {
                    *r += (x1 - x0) as usize;
                }
            }
            let mut rows: Vec<Vec<(u32, u32, u32)>> = room.into_iter().map(Vec::with_capacity).collect();
            for (s, &id) in gathered.iter().zip(chunk) {
                let footprint = Footprint::new(s);
                let [x0, y0, x1, y1] = s.tiles;
                for ty in y0..y1 {
                    let rows_in = (camera.height - ty * TILE).min(TILE);
                    let spans = footprint.row_spans(ty, rows_in);
                    // Written through the row's spare room (reserved above for every box tile), its length
                    // kept in a register: a `push` stored it back per hit.
                    let row = &mut rows[ty as usize];
                    let len = row.len();
                    let room = &mut row.spare_capacity_mut()[..(x1 - x0) as usize];
                    let mut n = 0;
                    for (slot_bounds, tx) in bounds[x0 as usize..x1 as usize].iter().zip(x0..) {
                        let mask = spans.tile_mask(slot_bounds);
                        room[n].write((tx, id, mask));
                        n += usize::from(mask != 0);
                    }
                    // SAFETY: the first `n` slots of the spare room were written just above.
                    unsafe { row.set_len(len + n) };
                }
            }
            rows
        })
        .collect();

    // Pass 2, per tile row: its hits from every chunk in chunk order (so in depth order), counting-sorted by
    // column (stable: depth order within each tile), straight into the row's part of the output.
    let row_len: Vec<usize> = (0..tiles_y).map(|ty| chunk_hits.iter().map(|c| c[ty].len()).sum()).collect();
    let total: usize = row_len.iter().sum();
    // Not zeroed first: the counting sort writes every slot of every row once.
    let (mut ids, mut masks) = (Unwritten::new(total, u32::MAX), Unwritten::new(total, 0));
    let (row_ids, row_masks) =
        (split_lengths(ids.slots(), row_len.iter().copied()), split_lengths(masks.slots(), row_len.iter().copied()));
    let row_counts: Vec<Vec<u32>> = row_ids
        .into_par_iter()
        .zip(row_masks)
        .enumerate()
        .map(|(ty, (row_ids, row_masks))| {
            let hits = || chunk_hits.iter().flat_map(|c| c[ty].iter());
            let mut counts = vec![0u32; tiles_x as usize + 1];
            for &(tx, _, _) in hits() {
                counts[tx as usize + 1] += 1;
            }
            for tx in 0..tiles_x as usize {
                counts[tx + 1] += counts[tx];
            }
            let mut cursor = counts.clone();
            for &(tx, id, mask) in hits() {
                let slot = &mut cursor[tx as usize];
                row_ids[*slot as usize].write(id);
                row_masks[*slot as usize].write(mask);
                *slot += 1;
            }
            counts
        })
        .collect();

    drop(chunk_hits);
    let mut offsets = Vec::with_capacity(tiles_x as usize * tiles_y + 1);
    let mut base = 0;
    for (counts, len) in row_counts.iter().zip(&row_len) {
        offsets.extend(counts[..tiles_x as usize].iter().map(|&c| base + c));
        base += *len as u32;
    }
    offsets.push(total as u32);
    // SAFETY: row `ty`'s part holds exactly its hits (`row_len`), and the counting sort put each in its own slot.
    let (ids, masks) = unsafe { (ids.assume_written(), masks.assume_written()) };
    TileBins { tiles_x, tiles_y: tiles_y as u32, offsets, ids, masks }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::project::{project, RenderSettings};
    use crate::se3::Pose;
    use crate::synthetic::{random_scene, SceneSpec};

    /// The contract read plainly: every tile, every visible splat whose box reaches it in `(depth, index)`
    /// order, with its mask there when that is not empty.
    fn bin_plain(splats: &[Splat], camera: &Camera) -> TileBins {
        let (tiles_x, tiles_y) = (camera.width.div_ceil(TILE), camera.height.div_ceil(TILE));
        let mut order: Vec<u32> = (0..splats.len() as u32).filter(|&i| splats[i as usize].is_visible()).collect();
        order.sort_by(|&a, &b| splats[a as usize].depth.total_cmp(&splats[b as usize].depth).then(a.cmp(&b)));
        let bounds = segment_bounds(camera);
        let mut bins = TileBins { tiles_x, tiles_y, offsets: vec![0], ..Default::default() };
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                for &i in &order {
                    let s = &splats[i as usize];
                    let [x0, y0, x1, y1] = s.tiles;
                    if !(x0..x1).contains(&tx) || !(y0..y1).contains(&ty) {
                        continue;
                    }
                    let rows_in = (camera.height - ty * TILE).min(TILE);
                    let mask = Footprint::new(s).row_spans(ty, rows_in).tile_mask(&bounds[tx as usize]);
                    if mask != 0 {
                        bins.ids.push(i);
                        bins.masks.push(mask);
                    }
                }
                bins.offsets.push(bins.ids.len() as u32);
            }
        }
        bins
    }

    #[test]
    fn depth_order_is_the_stable_sort_by_depth() {
        // Many splats sharing a depth (ties keep index order), negative depths and ±0 among them, keys that
        // differ in every 11-bit digit, and some splats not visible.
        let mut rng = crate::rng::Rng::new(5);
        let splats: Vec<Splat> = (0..50_000)
            .map(|i| {
                let depth = match i % 5 {
                    0 => 2.0,
                    1 => -0.0,
                    2 => 0.0,
                    _ => rng.uniform(-1.0, 50.0) as f32,
                };
                let visible = i % 7 != 3;
                Splat { depth, tiles: [0, 0, u32::from(visible), 1], ..Default::default() }
            })
            .collect();
        let stable_sort = |splats: &[Splat]| {
            let mut order: Vec<u32> = (0..splats.len() as u32).filter(|&i| splats[i as usize].is_visible()).collect();
            order.sort_by(|&a, &b| splats[a as usize].depth.total_cmp(&splats[b as usize].depth).then(a.cmp(&b)));
            order
        };
        let with_depth = |depth: &dyn Fn(usize, &Splat) -> f32| -> Vec<Splat> {
            splats.iter().enumerate().map(|(i, s)| Splat { depth: depth(i, s), ..*s }).collect()
        };
        // Keys of the full range (three passes), of depths 2–6 (two), of a few hundred values (one), of one
        // value (none); and no visible splat at all.
        for case in [
            splats.clone(),
            with_depth(&|_, s| 2.0 + s.depth.abs() % 4.0),
            with_depth(&|i, _| f32::from_bits(2.0f32.to_bits() + (i % 300) as u32)),
            with_depth(&|_, _| 3.0),
        ] {
            assert_eq!(depth_order(&case), stable_sort(&case));
        }
        let hidden: Vec<Splat> = splats.iter().map(|s| Splat { tiles: [0, 0, 0, 1], ..*s }).collect();
        assert!(depth_order(&hidden).is_empty());
    }

    #[test]
    fn binning_gives_the_plain_tile_lists_and_masks() {
        // An image of partial tiles; splats from pixel-sized to larger than the image, many sharing a depth
        // (ties keep index order) and more than one pass-1 chunk of them.
        let camera = Camera::new(150.0, 150.0, 70.0, 50.0, 150, 100).unwrap();
        let spec = SceneSpec {
            count: 3 * BIN_CHUNK,
            sh_degree: 0,
            depth: (0.5, 6.0),
            log_scale: (-6.0, -0.5),
            raw_opacity: (-5.0, 4.0),
            sh_rest: 0.0,
        };
        let g = random_scene(3, &spec, &camera, &Pose::identity());
        let mut splats = project(&g, &camera, &Pose::identity(), &RenderSettings::default());
        for s in splats.iter_mut().step_by(7) {
            s.depth = 2.0;
        }
        let fast = bin(&splats, &camera);
        assert!(fast.ids.len() > 5 * splats.len(), "the test needs splats over many tiles: {}", fast.ids.len());
        assert_eq!(fast, bin_plain(&splats, &camera));
    }
}
