//! Multi-view-stereo depth prior (METHOD.md §1.3): a metric depth map with a confidence for each mapping view,
//! from its neighbouring mapping views and their known poses — the product's depth prior where the dataset
//! has no sensor depth.
//!
//! # Contract
//! - Inputs are [`PosedImage`]s: a grey image `[H, W]` (row-major f32, finite, any units — NCC is invariant to
//!   gain and offset; `min_texture` is in those units, i.e. of 0..1 grey for this crate's images), its
//!   [`Camera`] (whose size must be the image's) and its `cam_from_world`.
//! - [`sweep`] (one reference view, N ≥ 1 source views): plane sweep over the reference camera's
//!   fronto-parallel planes `z = 1/ρ`, `ρ` uniform between `1/depth_min` and `1/depth_max`
//!   ([`plane_inverse_depths`]). A source pixel of plane `ρ` is `A·p̃ + ρ·b` (homogeneous, `A = K_s R K_r⁻¹`,
//!   `b = K_s t`, `(R, t) = s_from_r`; see [`sweep::PairGeometry`]), sampled bilinearly. The photometric cost
//!   of a source is `1 − NCC` (zero-mean normalised cross-correlation over a `window × window` patch, in
//!   `[0, 2]`), or [`MAX_COST`] = 2 when a patch sample falls outside the source image or behind it, or the
//!   warped patch is flatter than `min_texture` (standard deviation). Sources are aggregated by the mean of
//!   the best `best_k` of the N costs (occlusion-robust). Winner-take-all over the planes, then a parabola
//!   through the winner and its two neighbours in `ρ` gives a sub-plane inverse depth.
//!   Depth is the camera-frame `z` (as sensor depth), f32 metres (the poses' units).
//! - A reference pixel has no depth (depth 0, confidence 0) when its window leaves the image (a border of
//!   `window / 2` pixels), its window's standard deviation is below `min_texture`, the winning plane is the
//!   first or last one (the surface is likely outside the bounds), or the winner's mean NCC is below
//!   `min_ncc`.
//! - Confidence of a sweep, in `[0, 1]`: `match · uniqueness`, with `match = clamp(1 − c₁, 0, 1)` (the winner's
//!   mean NCC) and `uniqueness = (c₂ − c₁) / c₂`, `c₂` the lowest cost outside the winner's basin (the planes
//!   reached from the winner while the cost does not decrease; `c₂ = 2` when the basin is the whole curve).
//! - [`consistency::filter`] (all views at once): the depth of a reference pixel is reprojected into each of its
//!   neighbours; it agrees with a neighbour when the neighbour's depth at that place (nearest pixel) matches
//!   the reprojected `z` within `max_relative_depth_error` and the neighbour's point, projected back into the
//!   reference, lands within `max_reprojection_error` pixels of the pixel. Pixels agreeing with fewer than
//!   `min_consistent_views` neighbours are dropped; then (optionally) pixels with fewer than `min_support` of
//!   their 8 neighbours valid at a depth within `support_relative_depth` are dropped (speckles). The filtered
//!   confidence is the sweep's times `agreeing / neighbours`. Every view is checked against the *unfiltered*
//!   maps of its neighbours, so the result does not depend on the order of the views.
//! - [`depth_all`] = [`sweep`] of every view against its neighbours, then [`consistency::filter`].
//! - Results do not depend on the number of threads: rows are processed in fixed bands, each band on its own.
//! - Bad inputs (sizes, bounds, options, neighbour lists) are an [`crate::Error::Input`], never a panic.
//!
//! [`reference`] is the plain per-pixel twin of the cost the fast path is tested against.

pub mod consistency;
pub mod reference;
pub mod sweep;

pub use consistency::{filter, ConsistencyOptions};
pub use sweep::{cost_volume, plane_inverse_depths, sweep};

use crate::camera::Camera;
use crate::se3::Pose;
use crate::{input_error, Result};

/// The cost of a hypothesis no source supports (outside or behind a source, or a flat warped patch): the
/// largest `1 − NCC`.
pub const MAX_COST: f32 = 2.0;
/// More sources than this are refused (the best-`k` network is unrolled over them per pixel).
pub const MAX_SOURCES: usize = 32;

/// A grey image with its camera and pose.
#[derive(Clone, Copy, Debug)]
pub struct PosedImage<'a> {
    pub camera: Camera,
    pub cam_from_world: Pose,
    /// `[H, W]` row-major, finite.
    pub grey: &'a [f32],
}

/// How a reference view is swept.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepOptions {
    /// Nearest depth swept (metres, > 0).
    pub depth_min: f64,
    /// Farthest depth swept (> `depth_min`).
    pub depth_max: f64,
    /// Number of fronto-parallel planes, uniform in inverse depth (≥ 3).
    pub num_planes: usize,
    /// NCC window side in pixels (odd, 3..=31).
    pub window: usize,
    /// Mean of the best `best_k` source costs (clamped to the number of sources; ≥ 1).
    pub best_k: usize,
    /// Windows whose grey standard deviation is below this are untextured: no depth (reference) or
    /// [`MAX_COST`] (warped source patch).
    pub min_texture: f32,
    /// A winner whose mean NCC is below this gives no depth.
    pub min_ncc: f32,
}

impl Default for SweepOptions {
    /// 0.3–6 m (an indoor room), 96 planes, 7×7 NCC, best 2 sources.
    fn default() -> Self {
        Self { depth_min: 0.3, depth_max: 6.0, num_planes: 96, window: 7, best_k: 2, min_texture: 0.005, min_ncc: 0.3 }
    }
}

impl SweepOptions {
    pub fn validate(&self) -> Result<()> {
        let (lo, hi) = (self.depth_min, self.depth_max);
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo) {
            return Err(input_error!("depth bounds must be finite with 0 < depth_min < depth_max, got {lo}, {hi}"));
        }
        if !(3..=4096).contains(&self.num_planes) {
            return Err(input_error!("num_planes must be between 3 and 4096, got {}", self.num_planes));
        }
        if self.window.is_multiple_of(2) || !(3..=31).contains(&self.window) {
            return Err(input_error!("window must be odd and between 3 and 31, got {}", self.window));
        }
        if self.best_k == 0 {
            return Err(input_error!("best_k must be at least 1"));
        }
        if !(self.min_texture.is_finite() && self.min_texture >= 0.0) {
            return Err(input_error!("min_texture must be finite and ≥ 0, got {}", self.min_texture));
        }
        if !(-1.0..=1.0).contains(&self.min_ncc) {
            return Err(input_error!("min_ncc must be in [-1, 1], got {}", self.min_ncc));
        }
        Ok(())
    }
}

/// A depth map and its confidence, `[H, W]` each; depth 0 and confidence 0 where there is no depth.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DepthMap {
    pub width: usize,
    pub height: usize,
    /// Camera-frame z, metres; 0 = none.
    pub depth: Vec<f32>,
    /// In `[0, 1]`; 0 where depth is 0.
    pub confidence: Vec<f32>,
}

impl DepthMap {
    /// An empty (all-invalid) map.
    pub fn empty(width: usize, height: usize) -> Self {
        Self { width, height, depth: vec![0.0; width * height], confidence: vec![0.0; width * height] }
    }

    /// Number of pixels with a depth.
    pub fn num_valid(&self) -> usize {
        self.depth.iter().filter(|&&d| d > 0.0).count()
    }
}

/// Checks an image against its camera: size, finiteness, and at least `min_side` pixels on each side.
pub(crate) fn check_image(name: &str, image: &PosedImage, min_side: usize) -> Result<()> {
    let (w, h) = (image.camera.width as usize, image.camera.height as usize);
    if image.grey.len() != w * h {
        return Err(input_error!("{name} has {} values, its camera is {w}x{h}", image.grey.len()));
    }
    if w < min_side || h < min_side {
        return Err(input_error!("{name} is {w}x{h}, smaller than the {min_side}x{min_side} window"));
    }
    if let Some(k) = image.grey.iter().position(|v| !v.is_finite()) {
        return Err(input_error!("{name} has a non-finite value at flat index {k}"));
    }
    Ok(())
}

/// Checks neighbour lists of `num_views` views: indices in range, not the view itself, no repeats, none empty.
pub(crate) fn check_neighbours(neighbours: &[Vec<usize>], num_views: usize) -> Result<()> {
    if neighbours.len() != num_views {
        return Err(input_error!("need one neighbour list per view: {} lists for {num_views} views", neighbours.len()));
    }
    for (v, list) in neighbours.iter().enumerate() {
        if list.is_empty() {
            return Err(input_error!("view {v} has no neighbours"));
        }
        if list.len() > MAX_SOURCES {
            return Err(input_error!("view {v} has {} neighbours, at most {MAX_SOURCES} are supported", list.len()));
        }
        for (i, &n) in list.iter().enumerate() {
            if n >= num_views {
                return Err(input_error!("view {v}: neighbour {n} is out of range (there are {num_views} views)"));
            }
            if n == v {
                return Err(input_error!("view {v} lists itself as a neighbour"));
            }
            if list[..i].contains(&n) {
                return Err(input_error!("view {v} lists neighbour {n} twice"));
            }
        }
    }
    Ok(())
}

/// Depth maps of every view swept against its `neighbours[v]` with `ranges[v] = (depth_min, depth_max)` (or
/// `options`' bounds for all when `ranges` is `None`), then filtered by mutual consistency. Returns the
/// unfiltered sweeps too (index-aligned with `views`), for diagnostics.
pub fn depth_all(
    views: &[PosedImage],
    neighbours: &[Vec<usize>],
    ranges: Option<&[(f64, f64)]>,
    options: &SweepOptions,
    consistency: &ConsistencyOptions,
) -> Result<(Vec<DepthMap>, Vec<DepthMap>)> {
    if views.len() < 2 {
        return Err(input_error!("multi-view stereo needs at least 2 views, got {}", views.len()));
    }
    check_neighbours(neighbours, views.len())?;
    if let Some(r) = ranges {
        if r.len() != views.len() {
            return Err(input_error!("need one depth range per view: {} ranges for {} views", r.len(), views.len()));
        }
    }
    consistency.validate()?;
    let mut swept = Vec::with_capacity(views.len());
    for (v, view) in views.iter().enumerate() {
        let mut opts = *options;
        if let Some(r) = ranges {
            (opts.depth_min, opts.depth_max) = r[v];
        }
        let sources: Vec<PosedImage> = neighbours[v].iter().map(|&n| views[n]).collect();
        swept.push(sweep(view, &sources, &opts).map_err(|e| input_error!("view {v}: {e}"))?);
    }
    let geometry: Vec<(Camera, Pose)> = views.iter().map(|v| (v.camera, v.cam_from_world)).collect();
    let filtered = filter(&geometry, &swept, neighbours, consistency)?;
    Ok((filtered, swept))
}
