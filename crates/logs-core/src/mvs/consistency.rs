//! Geometric consistency of the swept depth maps across views, and the speckle filter (the contract is in
//! [`crate::mvs`]).
//!
//! A reference pixel `p` with depth `d` is the point `X = d·K_r⁻¹p̃`; in a neighbour it is `X_s` at `z_s`,
//! projecting to `q`. The neighbour's own depth `d_s` at `q` (the pixel containing `q`) gives its point
//! `X'_s = d_s·K_s⁻¹q̃`, which projects back into the reference at `p'`. The two agree when
//! `|z_s − d_s| ≤ max_relative_depth_error·d_s` and `‖p − p'‖ ≤ max_reprojection_error` (COLMAP's
//! forward-backward check; the depth test alone is blind at grazing angles, the reprojection test alone at
//! short baselines).

use nalgebra::Vector3;
use rayon::prelude::*;

use super::{check_neighbours, DepthMap};
use crate::camera::Camera;
use crate::se3::Pose;
use crate::{input_error, Result};

/// How the swept maps are filtered by mutual consistency.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConsistencyOptions {
    /// Relative depth agreement `|z_s − d_s| / d_s`.
    pub max_relative_depth_error: f32,
    /// Forward-backward reprojection error, pixels.
    pub max_reprojection_error: f32,
    /// A pixel is kept when it agrees with at least this many of its neighbours (≥ 1).
    pub min_consistent_views: usize,
    /// Speckle filter: a kept pixel also needs this many of its 8 neighbours kept at a similar depth
    /// (0 = no speckle filter).
    pub min_support: usize,
    /// "Similar depth" of the speckle filter, relative.
    pub support_relative_depth: f32,
}

impl Default for ConsistencyOptions {
    fn default() -> Self {
        Self {
            max_relative_depth_error: 0.02,
            max_reprojection_error: 2.0,
            min_consistent_views: 1,
            min_support: 3,
            support_relative_depth: 0.05,
        }
    }
}

impl ConsistencyOptions {
    pub fn validate(&self) -> Result<()> {
        let positive = |x: f32| x.is_finite() && x > 0.0;
        if !positive(self.max_relative_depth_error) || !positive(self.max_reprojection_error) {
            return Err(input_error!(
                "consistency thresholds must be positive, got relative depth {} and reprojection {} px",
                self.max_relative_depth_error,
                self.max_reprojection_error
            ));
        }
        if self.min_consistent_views == 0 {
            return Err(input_error!("min_consistent_views must be at least 1"));
        }
        if self.min_support > 8 {
            return Err(input_error!("min_support counts the 8 neighbours of a pixel, got {}", self.min_support));
        }
        if !positive(self.support_relative_depth) {
            return Err(input_error!("support_relative_depth must be positive, got {}", self.support_relative_depth));
        }
        Ok(())
    }
}

/// What one (reference, neighbour) check needs, in f64.
struct Link<'a> {
    s_from_r: Pose,
    r_from_s: Pose,
    camera: Camera,
    depth: &'a DepthMap,
}

fn back_project(camera: &Camera, u: f64, v: f64, depth: f64) -> Vector3<f64> {
    Vector3::new((u - camera.cx) / camera.fx * depth, (v - camera.cy) / camera.fy * depth, depth)
}

fn project(camera: &Camera, x: &Vector3<f64>) -> (f64, f64) {
    (camera.fx * x.x / x.z + camera.cx, camera.fy * x.y / x.z + camera.cy)
}

/// Whether the reference point `x_r` (pixel centre `(u, v)`) agrees with the link's depth map.
fn agrees(link: &Link, reference: &Camera, x_r: &Vector3<f64>, u: f64, v: f64, options: &ConsistencyOptions) -> bool {
    let x_s = link.s_from_r.transform_point(x_r);
    if x_s.z <= 0.0 {
        return false;
    }
    let (qu, qv) = project(&link.camera, &x_s);
    let (col, row) = (qu.floor(), qv.floor());
    let map = link.depth;
    if !(col >= 0.0 && row >= 0.0 && col < map.width as f64 && row < map.height as f64) {
        return false;
    }
    let d_s = map.depth[row as usize * map.width + col as usize] as f64;
    if d_s <= 0.0 || (x_s.z - d_s).abs() > options.max_relative_depth_error as f64 * d_s {
        return false;
    }
    let back = link.r_from_s.transform_point(&back_project(&link.camera, qu, qv, d_s));
    if back.z <= 0.0 {
        return false;
    }
    let (pu, pv) = project(reference, &back);
    let limit = options.max_reprojection_error as f64;
    (pu - u).powi(2) + (pv - v).powi(2) <= limit * limit
}

/// Keep only the pixels whose depth agrees with enough neighbours; `views[v] = (camera, cam_from_world)`,
/// `maps[v]` its sweep, `neighbours[v]` the views it is checked against. Returns the filtered maps.
pub fn filter(
    views: &[(Camera, Pose)],
    maps: &[DepthMap],
    neighbours: &[Vec<usize>],
    options: &ConsistencyOptions,
) -> Result<Vec<DepthMap>> {
    options.validate()?;
    if maps.len() != views.len() {
        return Err(input_error!("need one depth map per view: {} maps for {} views", maps.len(), views.len()));
    }
    check_neighbours(neighbours, views.len())?;
    for (v, ((camera, _), map)) in views.iter().zip(maps).enumerate() {
        let (w, h) = (camera.width as usize, camera.height as usize);
        if map.width != w || map.height != h || map.depth.len() != w * h || map.confidence.len() != w * h {
            return Err(input_error!(
                "depth map {v} is {}x{} with {} depths and {} confidences, its camera is {w}x{h}",
                map.width,
                map.height,
                map.depth.len(),
                map.confidence.len()
            ));
        }
        if let Some(k) = map.depth.iter().position(|d| !(d.is_finite() && *d >= 0.0)) {
            return Err(input_error!("depth map {v} has a negative or non-finite depth at flat index {k}"));
        }
        if let Some(k) = map.confidence.iter().position(|c| !(0.0..=1.0).contains(c)) {
            return Err(input_error!("confidence map {v} has a value outside [0, 1] at flat index {k}"));
        }
    }
    Ok((0..views.len()).map(|v| filter_view(v, views, maps, &neighbours[v], options)).collect())
}

fn filter_view(
    v: usize,
    views: &[(Camera, Pose)],
    maps: &[DepthMap],
    neighbours: &[usize],
    options: &ConsistencyOptions,
) -> DepthMap {
    let (camera, pose) = views[v];
    let links: Vec<Link> = neighbours
        .iter()
        .map(|&n| {
            let s_from_r = views[n].1.compose(&pose.inverse());
            Link { s_from_r, r_from_s: s_from_r.inverse(), camera: views[n].0, depth: &maps[n] }
        })
        .collect();
    let map = &maps[v];
    let w = map.width;
    let mut kept = DepthMap::empty(w, map.height);
    let fraction = 1.0 / neighbours.len() as f32;
    kept.depth.par_chunks_mut(w).zip(kept.confidence.par_chunks_mut(w)).enumerate().for_each(
        |(row, (depth, confidence))| {
            for col in 0..w {
                let d = map.depth[row * w + col];
                if d <= 0.0 {
                    continue;
                }
                let (u, vv) = (col as f64 + 0.5, row as f64 + 0.5);
                let x_r = back_project(&camera, u, vv, d as f64);
                let count = links.iter().filter(|l| agrees(l, &camera, &x_r, u, vv, options)).count();
                if count >= options.min_consistent_views {
                    depth[col] = d;
                    confidence[col] = map.confidence[row * w + col] * count as f32 * fraction;
                }
            }
        },
    );
    if options.min_support > 0 {
        kept = remove_speckles(&kept, options.min_support, options.support_relative_depth);
    }
    kept
}

/// Drops valid pixels with fewer than `min_support` of their 8 neighbours valid within `relative` of their
/// depth (reads the input, writes a copy: the result does not depend on the scan order).
pub fn remove_speckles(map: &DepthMap, min_support: usize, relative: f32) -> DepthMap {
    let (w, h) = (map.width, map.height);
    let mut out = map.clone();
    out.depth.par_chunks_mut(w).zip(out.confidence.par_chunks_mut(w)).enumerate().for_each(
        |(row, (depth, confidence))| {
            for col in 0..w {
                let d = map.depth[row * w + col];
                if d <= 0.0 {
                    continue;
                }
                let mut support = 0;
                for rr in row.saturating_sub(1)..(row + 2).min(h) {
                    for cc in col.saturating_sub(1)..(col + 2).min(w) {
                        let n = map.depth[rr * w + cc];
                        if (rr, cc) != (row, col) && n > 0.0 && (n - d).abs() <= relative * d {
                            support += 1;
                        }
                    }
                }
                if support < min_support {
                    depth[col] = 0.0;
                    confidence[col] = 0.0;
                }
            }
        },
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::exp;
    use nalgebra::Vector6;

    /// Exact depth maps of the plane z_world = 3 seen by two cameras.
    fn plane_views() -> (Vec<(Camera, Pose)>, Vec<DepthMap>) {
        let camera = Camera::new(60.0, 60.0, 20.0, 15.0, 40, 30).unwrap();
        let poses = [Pose::identity(), exp(&Vector6::new(-0.3, 0.05, 0.0, 0.0, 0.04, 0.0))];
        let views: Vec<(Camera, Pose)> = poses.iter().map(|p| (camera, *p)).collect();
        let maps = poses
            .iter()
            .map(|pose| {
                let world_from_cam = pose.inverse();
                let mut map = DepthMap::empty(40, 30);
                for o in 0..40 * 30 {
                    let (u, v) = ((o % 40) as f64 + 0.5, (o / 40) as f64 + 0.5);
                    let ray = world_from_cam.rotation * back_project(&camera, u, v, 1.0);
                    let centre = world_from_cam.translation;
                    let t = (3.0 - centre.z) / ray.z;
                    map.depth[o] = t as f32; // z in the camera: the ray was built with z = 1
                    map.confidence[o] = 0.5;
                }
                map
            })
            .collect();
        (views, maps)
    }

    #[test]
    fn exact_maps_agree_and_a_wrong_blob_is_removed() {
        let (views, mut maps) = plane_views();
        let neighbours = vec![vec![1], vec![0]];
        let options = ConsistencyOptions { min_support: 0, ..Default::default() };
        let out = filter(&views, &maps, &neighbours, &options).unwrap();
        // Every pixel of view 0 that lands inside view 1 is kept, with confidence 0.5 · 1/1.
        let kept = out[0].num_valid();
        assert!(kept > 40 * 30 * 8 / 10, "{kept}");
        assert!(out[0].depth.iter().zip(&maps[0].depth).all(|(a, b)| *a == 0.0 || a == b));
        assert!(out[0].confidence.iter().all(|&c| c == 0.0 || c == 0.5));
        // A 10 % depth error in a blob of view 0 is rejected there; view 1 then loses the matching pixels.
        for row in 10..14 {
            for col in 10..14 {
                maps[0].depth[row * 40 + col] *= 1.1;
            }
        }
        let out = filter(&views, &maps, &neighbours, &options).unwrap();
        for row in 10..14 {
            for col in 10..14 {
                assert_eq!(out[0].depth[row * 40 + col], 0.0);
            }
        }
        assert!(out[0].num_valid() >= kept - 16 && out[0].num_valid() < kept);
        assert!(out[1].num_valid() < filter(&views, &plane_views().1, &neighbours, &options).unwrap()[1].num_valid());
    }

    #[test]
    fn speckles_go_and_surfaces_stay() {
        let mut map = DepthMap::empty(8, 6);
        for o in 0..48 {
            if o % 8 < 5 {
                map.depth[o] = 2.0;
                map.confidence[o] = 1.0;
            }
        }
        map.depth[7] = 2.0; // an isolated pixel
        map.depth[2 * 8 + 2] = 3.0; // an outlier inside the surface
        let out = remove_speckles(&map, 3, 0.05);
        assert_eq!(out.depth[7], 0.0);
        assert_eq!(out.depth[2 * 8 + 2], 0.0);
        // Corners of the surface keep 3 supporting neighbours.
        assert_eq!(out.depth[0], 2.0);
        assert_eq!(out.depth[5 * 8 + 4], 2.0);
        assert_eq!(out.num_valid(), 5 * 6 - 1);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let (views, maps) = plane_views();
        let ok = ConsistencyOptions::default();
        assert!(filter(&views, &maps, &[vec![1], vec![0]], &ok).is_ok());
        assert!(filter(&views, &maps[..1], &[vec![1], vec![0]], &ok).is_err());
        assert!(filter(&views, &maps, &[vec![1]], &ok).is_err());
        assert!(filter(&views, &maps, &[vec![0], vec![0]], &ok).is_err());
        assert!(filter(&views, &maps, &[vec![2], vec![0]], &ok).is_err());
        assert!(filter(&views, &maps, &[vec![], vec![0]], &ok).is_err());
        assert!(filter(&views, &maps, &[vec![1, 1], vec![0]], &ok).is_err());
        let bad = ConsistencyOptions { min_consistent_views: 0, ..ok };
        assert!(filter(&views, &maps, &[vec![1], vec![0]], &bad).is_err());
        let bad = ConsistencyOptions { max_reprojection_error: f32::NAN, ..ok };
        assert!(filter(&views, &maps, &[vec![1], vec![0]], &bad).is_err());
        let mut wrong = maps.clone();
        wrong[1].depth.pop();
        assert!(filter(&views, &wrong, &[vec![1], vec![0]], &ok).is_err());
        let mut wrong = maps.clone();
        wrong[0].depth[3] = f32::NAN;
        assert!(filter(&views, &wrong, &[vec![1], vec![0]], &ok).is_err());
    }
}
