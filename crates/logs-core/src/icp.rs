//! Point-to-plane ICP of a query's depth points against the sampled sensor depth of mapping views: the loop of
//! `logs.depth_icp.refine_with_depth` (which samples the query's depth, checks the result's size and reports).
//!
//! # Contract
//! - A [`DepthView`] is a mapping view's depth and unit normals (its camera frame) at the pixels
//!   `(stride·j + stride/2, stride·i + stride/2)` of its colour image (`camera`), 0 where it has none, with its
//!   given `cam_from_world`.
//! - Association is projective (KinectFusion): a world point goes into a view, its pixel is rounded to the
//!   nearest grid sample (ties to even), and the view's surface point there, back-projected from the sample's
//!   pixel centre, is its correspondence when the two are closer than the gate; the normal is the sample's.
//! - [`align`]: the views are ranked by how many of the query's points (placed with the start pose) they
//!   associate at the widest gate, most first, ties by index; the first `views` of them with any are used.
//!   Then, for each gate in turn, up to `iterations_per_gate` Gauss-Newton steps on the point-to-plane
//!   residuals `(p − q)·n` with Huber weights `1 / max(1, |r| / (huber·σ))`, `σ = 1.4826·median|r|` (at least
//!   `1e-6·gate`), the step on the left of `world_from_cam` (`p ← Exp(ω)·p + τ`), stopping at a gate when the
//!   step is below `converged_translation` and `converged_rotation` (radians). It stops short with
//!   [`IcpStatus::TooLittleOverlap`] when the ranked views together associate fewer than
//!   `min_correspondences` points, and with [`IcpStatus::TooFewCorrespondences`] when an iteration finds fewer.
//! - f64 throughout. The views are ranked in parallel (each view's count on its own); the iterations run on one
//!   thread (a query has a few thousand points). The result does not depend on the thread count.
//!   `tests/test_depth_icp.py` holds the numpy twin this is compared with.

use nalgebra::{Matrix6, Rotation3, Vector3, Vector6};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::se3::Pose;
use crate::{input_error, Result};

/// One mapping view's sampled depth and normals (see the module contract).
#[derive(Clone, Debug)]
pub struct DepthView {
    pub cam_from_world: Pose,
    pub camera: Camera,
    pub stride: u32,
    rows: usize,
    cols: usize,
    depth: Vec<f32>,
    normals: Vec<[f32; 3]>,
}

/// The grid of `stride` over `size` pixels: `len(range(stride // 2, size, stride))`.
fn samples(size: u32, stride: u32) -> usize {
    size.saturating_sub(stride / 2).div_ceil(stride) as usize
}

impl DepthView {
    /// A view of `rows × cols` samples (`depth` row-major, metres, 0 = none; `normals` unit, camera frame),
    /// checked against the grid that `stride` gives on `camera`'s image.
    pub fn new(
        cam_from_world: Pose,
        camera: Camera,
        stride: u32,
        rows: usize,
        cols: usize,
        depth: Vec<f32>,
        normals: Vec<[f32; 3]>,
    ) -> Result<Self> {
        if stride == 0 {
            return Err(input_error!("the depth grid's stride must be at least 1"));
        }
        let expected = (samples(camera.height, stride), samples(camera.width, stride));
        if (rows, cols) != expected {
            return Err(input_error!(
                "the depth grid is {rows}x{cols} samples, its {}x{} image at stride {stride} gives {}x{}",
                camera.width,
                camera.height,
                expected.0,
                expected.1
            ));
        }
        if depth.len() != rows * cols || normals.len() != rows * cols {
            return Err(input_error!(
                "the depth grid has {} depths and {} normals for {rows}x{cols} samples",
                depth.len(),
                normals.len()
            ));
        }
        if depth.iter().any(|d| !d.is_finite() || *d < 0.0) || normals.iter().flatten().any(|v| !v.is_finite()) {
            return Err(input_error!("the depth grid has a negative or non-finite depth, or a non-finite normal"));
        }
        Ok(Self { cam_from_world, camera, stride, rows, cols, depth, normals })
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct IcpOptions {
    /// Views aligned against: the ones that see the most of the query.
    pub views: usize,
    /// Correspondence distance gates, widest first (map units).
    pub gates: Vec<f64>,
    pub iterations_per_gate: usize,
    pub min_correspondences: usize,
    /// Huber threshold in robust standard deviations of the residuals.
    pub huber: f64,
    /// A gate's iterations stop at a step below both (map units, radians).
    pub converged_translation: f64,
    pub converged_rotation: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum IcpStatus {
    Aligned,
    /// The ranked views together associate fewer than `min_correspondences` of the query's points.
    TooLittleOverlap,
    /// An iteration found `found` correspondences within `gate`, fewer than `min_correspondences`.
    TooFewCorrespondences {
        found: usize,
        gate: f64,
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct IcpResult {
    pub status: IcpStatus,
    /// The aligned pose; the start pose unless `status` is [`IcpStatus::Aligned`].
    pub cam_from_world: Pose,
    /// Indices of the views used, best first.
    pub views: Vec<usize>,
    pub iterations: usize,
    /// Correspondences of the last iteration.
    pub correspondences: usize,
    /// Weighted point-to-plane RMS of the last iteration (map units).
    pub rms_residual: f64,
}

/// The correspondences of `world` points in `view` within `gate`: appended to `out` as (point index, surface
/// point, normal), both in the world; returns how many.
fn associate(view: &DepthView, world: &[Vector3<f64>], gate: f64, out: Option<&mut Vec<Match>>) -> usize {
    let r = view.cam_from_world.rotation;
    let t = view.cam_from_world.translation;
    let k = &view.camera;
    let s = view.stride as f64;
    let half = (view.stride / 2) as f64;
    let (mut count, mut out) = (0, out);
    for (index, p) in world.iter().enumerate() {
        let cam = r * p + t;
        if cam.z <= 1e-9 {
            continue;
        }
        // Pixel-centre coordinates are index + 0.5; the grid's samples sit at index stride·i + stride/2.
        let u = k.fx * cam.x / cam.z + k.cx - 0.5;
        let v = k.fy * cam.y / cam.z + k.cy - 0.5;
        let j = ((u - half) / s).round_ties_even();
        let i = ((v - half) / s).round_ties_even();
        if !(j >= 0.0 && j < view.cols as f64 && i >= 0.0 && i < view.rows as f64) {
            continue;
        }
        let sample = i as usize * view.cols + j as usize;
        let zq = view.depth[sample] as f64;
        if zq <= 0.0 {
            continue;
        }
        let (px, py) = (j * s + half + 0.5, i * s + half + 0.5);
        let q_cam = Vector3::new((px - k.cx) / k.fx * zq, (py - k.cy) / k.fy * zq, zq);
        if (cam - q_cam).norm() >= gate {
            continue;
        }
        count += 1;
        if let Some(out) = out.as_deref_mut() {
            let n_cam = Vector3::from(view.normals[sample].map(|v| v as f64));
            out.push(Match { index, q: r.transpose() * (q_cam - t), n: r.transpose() * n_cam });
        }
    }
    count
}

struct Match {
    index: usize,
    q: Vector3<f64>,
    n: Vector3<f64>,
}

/// `median` of a non-empty slice as numpy takes it (the mean of the two middle values of an even count).
fn median(values: &mut [f64]) -> f64 {
    let n = values.len();
    let (_, &mut upper, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        return upper;
    }
    let lower = values[..n / 2].iter().copied().fold(f64::NEG_INFINITY, f64::max);
    0.5 * (lower + upper)
}

/// Point-to-plane ICP of `points_cam` (the query's depth points, its camera frame) from `cam_from_world`
/// against `views` (see the module contract).
pub fn align(
    views: &[DepthView],
    points_cam: &[Vector3<f64>],
    cam_from_world: &Pose,
    options: &IcpOptions,
) -> Result<IcpResult> {
    if options.gates.is_empty() || options.gates.iter().any(|g| !(g.is_finite() && *g > 0.0)) {
        return Err(input_error!("the ICP gates must be positive and finite, got {:?}", options.gates));
    }
    if !(options.huber.is_finite() && options.huber > 0.0) {
        return Err(input_error!("the ICP Huber threshold must be positive, got {}", options.huber));
    }
    if points_cam.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(input_error!("the query's depth points must be finite"));
    }
    let mut world_from_cam = cam_from_world.inverse();
    let mut world: Vec<Vector3<f64>> = points_cam.iter().map(|p| world_from_cam.transform_point(p)).collect();
    // Ranking projects every point into every view (a map's worth of views): in parallel, each count its own.
    let counts: Vec<usize> = views.par_iter().map(|v| associate(v, &world, options.gates[0], None)).collect();
    let mut order: Vec<usize> = (0..views.len()).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(counts[i]), i));
    order.truncate(options.views);
    let overlap: usize = order.iter().map(|&i| counts[i]).sum();
    order.retain(|&i| counts[i] > 0);
    let mut result = IcpResult {
        status: IcpStatus::Aligned,
        cam_from_world: *cam_from_world,
        views: order.clone(),
        iterations: 0,
        correspondences: 0,
        rms_residual: 0.0,
    };
    if overlap < options.min_correspondences {
        result.status = IcpStatus::TooLittleOverlap;
        return Ok(result);
    }
    let mut matches: Vec<Match> = Vec::with_capacity(points_cam.len() * order.len());
    let (mut residuals, mut scratch) = (Vec::new(), Vec::new());
    for &gate in &options.gates {
        for _ in 0..options.iterations_per_gate {
            for (w, p) in world.iter_mut().zip(points_cam) {
                *w = world_from_cam.transform_point(p);
            }
            matches.clear();
            for &v in &order {
                associate(&views[v], &world, gate, Some(&mut matches));
            }
            if matches.len() < options.min_correspondences {
                result.status = IcpStatus::TooFewCorrespondences { found: matches.len(), gate };
                return Ok(result);
            }
            residuals.clear();
            residuals.extend(matches.iter().map(|m| (world[m.index] - m.q).dot(&m.n)));
            scratch.clear();
            scratch.extend(residuals.iter().map(|r: &f64| r.abs()));
            let sigma = (1.4826 * median(&mut scratch)).max(1e-6 * gate);
            let (mut hess, mut grad) = (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros());
            let (mut weighted_squares, mut weights) = (0.0, 0.0);
            for (m, &r) in matches.iter().zip(&residuals) {
                let weight = 1.0 / (r.abs() / (options.huber * sigma)).max(1.0);
                let p = world[m.index];
                // d(residual)/d(ω, τ) = (p × n, n) for p ← Exp(ω)·p + τ.
                let a = p.cross(&m.n);
                let jac = Vector6::new(a.x, a.y, a.z, m.n.x, m.n.y, m.n.z);
                hess.ger(weight, &jac, &jac, 1.0);
                grad.axpy(weight * r, &jac, 1.0);
                weighted_squares += weight * r * r;
                weights += weight;
            }
            hess += Matrix6::identity() * (1e-9 * hess.trace());
            let Some(step) = hess.lu().solve(&(-grad)) else {
                result.status = IcpStatus::TooFewCorrespondences { found: matches.len(), gate };
                return Ok(result);
            };
            let rotation = Rotation3::new(Vector3::new(step[0], step[1], step[2])).into_inner();
            let translation = Vector3::new(step[3], step[4], step[5]);
            world_from_cam = Pose { rotation, translation }.compose(&world_from_cam);
            result.iterations += 1;
            result.correspondences = matches.len();
            result.rms_residual = (weighted_squares / weights).sqrt();
            if translation.norm() < options.converged_translation
                && Vector3::new(step[0], step[1], step[2]).norm() < options.converged_rotation
            {
                break;
            }
        }
    }
    let aligned = world_from_cam.inverse();
    result.cam_from_world = Pose::new(aligned.rotation, aligned.translation)?; // refuses a non-finite result
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::exp;

    /// The inside of a box, `(normal, offset)` with `normal·X = offset` on each face, normals pointing in.
    const ROOM: [([f64; 3], f64); 6] = [
        ([1.0, 0.0, 0.0], -1.5),
        ([-1.0, 0.0, 0.0], -1.2),
        ([0.0, 1.0, 0.0], -1.0),
        ([0.0, -1.0, 0.0], -0.8),
        ([0.0, 0.0, 1.0], -0.5),
        ([0.0, 0.0, -1.0], -3.0),
    ];

    /// The camera-frame point and normal of the room's surface seen through pixel `(u, v)` (centres at +0.5).
    fn raycast(camera: &Camera, cam_from_world: &Pose, u: f64, v: f64) -> (Vector3<f64>, Vector3<f64>) {
        let world_from_cam = cam_from_world.inverse();
        let dir_cam = Vector3::new((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0);
        let (origin, dir) = (world_from_cam.translation, world_from_cam.rotation * dir_cam);
        let (mut best, mut normal) = (f64::INFINITY, Vector3::zeros());
        for (n, d) in ROOM {
            let n = Vector3::from(n);
            let along = n.dot(&dir);
            let s = (d - n.dot(&origin)) / along;
            if along < 0.0 && s > 0.0 && s < best {
                (best, normal) = (s, n);
            }
        }
        (dir_cam * best, cam_from_world.rotation * normal)
    }

    fn view(camera: Camera, cam_from_world: Pose, stride: u32) -> DepthView {
        let (rows, cols) = (samples(camera.height, stride), samples(camera.width, stride));
        let (mut depth, mut normals) = (vec![], vec![]);
        for i in 0..rows {
            for j in 0..cols {
                let (u, v) =
                    ((j as u32 * stride + stride / 2) as f64 + 0.5, (i as u32 * stride + stride / 2) as f64 + 0.5);
                let (p, n) = raycast(&camera, &cam_from_world, u, v);
                depth.push(p.z as f32);
                normals.push([n.x as f32, n.y as f32, n.z as f32]);
            }
        }
        DepthView::new(cam_from_world, camera, stride, rows, cols, depth, normals).unwrap()
    }

    fn setup() -> (Camera, Vec<DepthView>, Pose, Vec<Vector3<f64>>) {
        let camera = Camera::new(260.0, 260.0, 160.0, 120.0, 320, 240).unwrap();
        let mapping = [
            exp(&Vector6::new(0.2, 0.0, 0.0, 0.0, 0.15, 0.0)),
            exp(&Vector6::new(-0.3, 0.1, 0.1, 0.05, -0.2, 0.0)),
            // Looks away from the query (sees the wall behind it): ranked last.
            exp(&Vector6::new(0.0, 0.0, 0.0, 0.0, 3.0, 0.0)),
        ];
        let views: Vec<DepthView> = mapping.iter().map(|p| view(camera, *p, 4)).collect();
        let truth = exp(&Vector6::new(-0.05, 0.05, 0.2, 0.03, 0.05, -0.02));
        let mut points = vec![];
        for v in (4..240).step_by(8) {
            for u in (4..320).step_by(8) {
                points.push(raycast(&camera, &truth, u as f64 + 0.5, v as f64 + 0.5).0);
            }
        }
        (camera, views, truth, points)
    }

    fn options() -> IcpOptions {
        IcpOptions {
            views: 2,
            gates: vec![0.10, 0.05, 0.03],
            iterations_per_gate: 10,
            min_correspondences: 200,
            huber: 1.5,
            converged_translation: 5e-5,
            converged_rotation: 5e-5,
        }
    }

    #[test]
    fn a_pose_two_centimetres_off_comes_back_to_the_truth() {
        let (_, views, truth, points) = setup();
        let (t, r) = (0.02, 1f64.to_radians());
        let start = exp(&Vector6::new(0.6 * t, -0.48 * t, 0.64 * t, 0.48 * r, -0.6 * r, 0.64 * r)).compose(&truth);
        let result = align(&views, &points, &start, &options()).unwrap();
        assert_eq!(result.status, IcpStatus::Aligned);
        assert_eq!(result.views, vec![0, 1], "the two views facing the query's surfaces");
        let error = result.cam_from_world.compose(&truth.inverse());
        let angle = Rotation3::from_matrix_unchecked(error.rotation).angle();
        assert!(error.translation.norm() < 1e-4 && angle < 1e-4, "{error:?}");
        assert!(result.rms_residual < 1e-3 && result.correspondences > 1000, "{result:?}");
    }

    #[test]
    fn too_little_overlap_and_too_few_correspondences_are_reported() {
        let (_, views, truth, points) = setup();
        let only_behind = [views[2].clone()];
        let result = align(&only_behind, &points, &truth, &options()).unwrap();
        assert_eq!((result.status, result.cam_from_world), (IcpStatus::TooLittleOverlap, truth));
        let few = IcpOptions { min_correspondences: points.len() * 3, ..options() };
        assert_eq!(align(&views, &points, &truth, &few).unwrap().status, IcpStatus::TooLittleOverlap);
        // Enough overlap at the widest gate, but not within a gate below the sensor's noise.
        let tight = IcpOptions { gates: vec![0.10, 1e-9], min_correspondences: 100, ..options() };
        let far = exp(&Vector6::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.0)).compose(&truth);
        let result = align(&views, &points, &far, &tight).unwrap();
        assert!(matches!(result.status, IcpStatus::TooFewCorrespondences { gate, .. } if gate == 1e-9));
        assert_eq!(result.cam_from_world, far);
        assert!(result.iterations > 0);
    }

    #[test]
    fn a_grid_of_the_wrong_size_or_bad_options_are_refused() {
        let camera = Camera::new(260.0, 260.0, 160.0, 120.0, 320, 240).unwrap();
        let pose = Pose::identity();
        assert!(DepthView::new(pose, camera, 4, 60, 79, vec![1.0; 60 * 79], vec![[0.0; 3]; 60 * 79]).is_err());
        assert!(DepthView::new(pose, camera, 4, 60, 80, vec![-1.0; 4800], vec![[0.0; 3]; 4800]).is_err());
        let (_, views, truth, points) = setup();
        assert!(align(&views, &points, &truth, &IcpOptions { gates: vec![], ..options() }).is_err());
        assert!(align(&views, &points, &truth, &IcpOptions { huber: 0.0, ..options() }).is_err());
    }

    #[test]
    fn the_median_is_numpys() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [5.0]), 5.0);
    }
}
