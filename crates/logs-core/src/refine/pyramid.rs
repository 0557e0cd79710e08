//! The coarse-to-fine pyramid: level `l` of a query is its camera `scaled(2^−l)`, the query colour (and depth)
//! area-averaged to that size ([`crate::image`]), keypoints and the `M_fea` radius scaled along, and the
//! pose-independent mask `M_grad ∪ M_fea` of that level's query.
//!
//! # Contract
//! - Level 0 is the full resolution: the query colour as given and the depth with invalid values set to 0.
//! - A non-zero feature radius stays at least 1 pixel at every level.

use crate::camera::Camera;
use crate::image::{downsample_area, downsample_depth};
use crate::mask::{selection_mask, MaskOptions};
use crate::Result;

use super::Query;

/// One pyramid level: its camera, query and the pose-independent mask `M_grad ∪ M_fea`.
#[derive(Clone, Debug)]
pub struct Level {
    /// 0 = full resolution.
    pub index: usize,
    pub camera: Camera,
    /// `[h, w, 3]`.
    pub color: Vec<f32>,
    /// `[h, w]`, 0 where invalid.
    pub depth: Option<Vec<f32>>,
    /// `[h, w]`.
    pub selection: Vec<bool>,
}

impl Level {
    /// Level `index` of the pyramid of `query` seen by `camera` (full resolution).
    pub fn new(camera: &Camera, query: &Query, index: usize, mask: &MaskOptions) -> Result<Self> {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let cam = if index == 0 { *camera } else { camera.scaled(0.5f64.powi(index as i32))? };
        let (lw, lh) = (cam.width as usize, cam.height as usize);
        let (sx, sy) = (lw as f64 / w as f64, lh as f64 / h as f64);
        let color = if index == 0 { query.color.to_vec() } else { downsample_area(query.color, w, h, 3, lw, lh) };
        let depth = query.depth.map(|d| {
            if index == 0 {
                d.iter().map(|&v| if v.is_finite() && v > 0.0 { v } else { 0.0 }).collect()
            } else {
                downsample_depth(d, w, h, lw, lh)
            }
        });
        let keypoints: Option<Vec<[f64; 2]>> =
            query.keypoints.map(|k| k.iter().map(|p| [p[0] * sx, p[1] * sy]).collect());
        let radius = mask.feature_radius as f64 * 0.5f64.powi(index as i32);
        let radius = if mask.feature_radius == 0 { 0 } else { (radius.round() as u32).max(1) };
        let level_mask = MaskOptions { feature_radius: radius, ..*mask };
        let selection = selection_mask(&color, lw, lh, keypoints.as_deref(), &level_mask)?;
        Ok(Self { index, camera: cam, color, depth, selection })
    }
}
