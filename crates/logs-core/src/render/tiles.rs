//! Stage 2 of rendering: bin splats into 16×16 tiles, each tile's list sorted front to back.
//!
//! Contract: `offsets[t]..offsets[t+1]` indexes `ids`, the splats whose tile range covers tile `t`
//! (row-major tiles), in increasing `(depth, index)` order — a total order, so the lists do not depend on the
//! thread count. Done as one parallel depth sort of the visible splats followed by a counting sort into tiles,
//! which keeps each bucket in depth order without per-tile sorts.

use rayon::prelude::*;

use super::project::{Splat, TILE};
use crate::camera::Camera;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TileBins {
    pub tiles_x: u32,
    pub tiles_y: u32,
    /// `[tiles_x·tiles_y + 1]` start of each tile's list in `ids`.
    pub offsets: Vec<u32>,
    /// Splat indices, tile by tile, front to back.
    pub ids: Vec<u32>,
}

impl TileBins {
    pub fn num_tiles(&self) -> usize {
        (self.tiles_x * self.tiles_y) as usize
    }

    pub fn tile(&self, t: usize) -> &[u32] {
        &self.ids[self.offsets[t] as usize..self.offsets[t + 1] as usize]
    }
}

pub fn bin(splats: &[Splat], camera: &Camera) -> TileBins {
    let tiles_x = camera.width.div_ceil(TILE);
    let tiles_y = camera.height.div_ceil(TILE);
    let num_tiles = (tiles_x * tiles_y) as usize;

    let mut order: Vec<u32> = (0..splats.len() as u32).filter(|&i| splats[i as usize].is_visible()).collect();
    order.par_sort_unstable_by(|&a, &b| splats[a as usize].depth.total_cmp(&splats[b as usize].depth).then(a.cmp(&b)));

    let mut counts = vec![0u32; num_tiles + 1];
    for &i in &order {
        let [x0, y0, x1, y1] = splats[i as usize].tiles;
        for ty in y0..y1 {
            for tx in x0..x1 {
                counts[(ty * tiles_x + tx) as usize + 1] += 1;
            }
        }
    }
    for t in 0..num_tiles {
        counts[t + 1] += counts[t];
    }
    let offsets = counts;
    let mut cursor = offsets.clone();
    let mut ids = vec![0u32; offsets[num_tiles] as usize];
    for &i in &order {
        let [x0, y0, x1, y1] = splats[i as usize].tiles;
        for ty in y0..y1 {
            for tx in x0..x1 {
                let slot = &mut cursor[(ty * tiles_x + tx) as usize];
                ids[*slot as usize] = i;
                *slot += 1;
            }
        }
    }
    TileBins { tiles_x, tiles_y, offsets, ids }
}
