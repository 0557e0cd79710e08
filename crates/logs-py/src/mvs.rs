//! `mvs_depth`, `mvs_depth_all` and `mvs_filter`: the multi-view-stereo depth prior of `logs_core::mvs` (plane
//! sweep of a reference view against source views, and the consistency filter across views). Images are
//! [H,W] grey or [H,W,3] colour float32 (colour is turned into grey `0.299 R + 0.587 G + 0.114 B`), each the
//! size of its camera; poses are `cam_from_world` [4,4]. Options left at None take the core's defaults.

use numpy::PyArrayDyn;
use pyo3::prelude::*;

use crate::arrays::{finite_f32, to_numpy};
use crate::error::{input_error, IntoPyResult};
use crate::render::{pose_from_numpy, PyCamera};
use logs_core::mvs::{self, ConsistencyOptions, DepthMap, PosedImage, SweepOptions};
use logs_core::{Camera, Pose};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(mvs_depth, m)?)?;
    m.add_function(wrap_pyfunction!(mvs_depth_all, m)?)?;
    m.add_function(wrap_pyfunction!(mvs_filter, m)?)?;
    Ok(())
}

type Array<'py> = Bound<'py, PyArrayDyn<f32>>;
/// Grey images and `(camera, cam_from_world)` of a list of views.
type Views = (Vec<Vec<f32>>, Vec<(Camera, Pose)>);

/// A grey image [H,W] (or colour [H,W,3], converted) of `camera`'s size.
fn grey_image(obj: &Bound<'_, PyAny>, name: &str, camera: &Camera) -> PyResult<Vec<f32>> {
    let (h, w) = (camera.height as usize, camera.width as usize);
    let py = obj.py();
    let ndim: usize = py.import("numpy")?.call_method1("ndim", (obj,))?.extract()?;
    let (data, shape) = match ndim {
        2 => finite_f32(obj, name, &[None, None])?,
        3 => finite_f32(obj, name, &[None, None, Some(3)])?,
        _ => {
            return Err(input_error(py, format!("{name} must be an image [H, W] or [H, W, 3], got {ndim} dimensions")))
        }
    };
    if shape[0] != h || shape[1] != w {
        return Err(input_error(obj.py(), format!("{name} is {}x{} but its camera is {w}x{h}", shape[1], shape[0])));
    }
    if shape.len() == 3 {
        return logs_core::mask::grey(&data, w, h).py_err(obj.py());
    }
    Ok(data)
}

/// A `cam_from_world` pose, its errors naming the argument.
fn pose(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Pose> {
    pose_from_numpy(obj).map_err(|e| input_error(obj.py(), format!("{name}: {}", e.value(obj.py()))))
}

/// Grey images, cameras and poses of one list of views, checked for equal lengths.
fn posed_images(
    py: Python<'_>,
    what: &str,
    images: &[Bound<'_, PyAny>],
    cameras: &[Bound<'_, PyCamera>],
    poses: &[Bound<'_, PyAny>],
) -> PyResult<Views> {
    if images.len() != cameras.len() || images.len() != poses.len() {
        return Err(input_error(
            py,
            format!(
                "{what}: {} images, {} cameras and {} poses given; need one camera and one pose per image",
                images.len(),
                cameras.len(),
                poses.len()
            ),
        ));
    }
    let mut greys = Vec::with_capacity(images.len());
    let mut geometry = Vec::with_capacity(images.len());
    for (i, ((image, camera), p)) in images.iter().zip(cameras).zip(poses).enumerate() {
        let camera = camera.get().inner;
        greys.push(grey_image(image, &format!("{what} image {i}"), &camera)?);
        geometry.push((camera, pose(p, &format!("{what} pose {i}"))?));
    }
    Ok((greys, geometry))
}

fn views<'a>(greys: &'a [Vec<f32>], geometry: &[(Camera, Pose)]) -> Vec<PosedImage<'a>> {
    greys.iter().zip(geometry).map(|(g, (c, p))| PosedImage { camera: *c, cam_from_world: *p, grey: g }).collect()
}

#[allow(clippy::too_many_arguments)]
fn sweep_options(
    depth_min: f64,
    depth_max: f64,
    num_planes: Option<usize>,
    window: Option<usize>,
    best_k: Option<usize>,
    min_texture: Option<f32>,
    min_ncc: Option<f32>,
) -> SweepOptions {
    let d = SweepOptions::default();
    SweepOptions {
        depth_min,
        depth_max,
        num_planes: num_planes.unwrap_or(d.num_planes),
        window: window.unwrap_or(d.window),
        best_k: best_k.unwrap_or(d.best_k),
        min_texture: min_texture.unwrap_or(d.min_texture),
        min_ncc: min_ncc.unwrap_or(d.min_ncc),
    }
}

fn consistency_options(
    max_relative_depth_error: Option<f32>,
    max_reprojection_error: Option<f32>,
    min_consistent_views: Option<usize>,
    min_support: Option<usize>,
    support_relative_depth: Option<f32>,
) -> ConsistencyOptions {
    let d = ConsistencyOptions::default();
    ConsistencyOptions {
        max_relative_depth_error: max_relative_depth_error.unwrap_or(d.max_relative_depth_error),
        max_reprojection_error: max_reprojection_error.unwrap_or(d.max_reprojection_error),
        min_consistent_views: min_consistent_views.unwrap_or(d.min_consistent_views),
        min_support: min_support.unwrap_or(d.min_support),
        support_relative_depth: support_relative_depth.unwrap_or(d.support_relative_depth),
    }
}

fn map_to_numpy<'py>(py: Python<'py>, map: DepthMap) -> PyResult<(Array<'py>, Array<'py>)> {
    let shape = [map.height, map.width];
    Ok((to_numpy(py, map.depth, &shape)?, to_numpy(py, map.confidence, &shape)?))
}

/// A bound given once for all views (a float) or per view (a sequence of floats).
fn per_view(obj: &Bound<'_, PyAny>, name: &str, num_views: usize) -> PyResult<Vec<f64>> {
    if let Ok(v) = obj.extract::<f64>() {
        return Ok(vec![v; num_views]);
    }
    let values: Vec<f64> = obj
        .extract()
        .map_err(|_| input_error(obj.py(), format!("{name} must be a float or a sequence of floats, one per view")))?;
    if values.len() != num_views {
        return Err(input_error(obj.py(), format!("{name} has {} values for {num_views} views", values.len())));
    }
    Ok(values)
}

/// Depth [H,W] (float32 metres, camera z; 0 = none) and confidence [H,W] (float32 in [0,1]; 0 where there is no
/// depth) of the reference view by a plane sweep against the source views (no consistency filter).
#[pyfunction]
#[pyo3(signature = (
    ref_image, ref_camera, ref_cam_from_world, src_images, src_cameras, src_poses, *, depth_min, depth_max,
    num_planes=None, window=None, best_k=None, min_texture=None, min_ncc=None
))]
#[allow(clippy::too_many_arguments)]
pub fn mvs_depth<'py>(
    py: Python<'py>,
    ref_image: &Bound<'py, PyAny>,
    ref_camera: &PyCamera,
    ref_cam_from_world: &Bound<'py, PyAny>,
    src_images: Vec<Bound<'py, PyAny>>,
    src_cameras: Vec<Bound<'py, PyCamera>>,
    src_poses: Vec<Bound<'py, PyAny>>,
    depth_min: f64,
    depth_max: f64,
    num_planes: Option<usize>,
    window: Option<usize>,
    best_k: Option<usize>,
    min_texture: Option<f32>,
    min_ncc: Option<f32>,
) -> PyResult<(Array<'py>, Array<'py>)> {
    let ref_grey = grey_image(ref_image, "ref_image", &ref_camera.inner)?;
    let ref_pose = pose(ref_cam_from_world, "ref_cam_from_world")?;
    let (src_greys, src_geometry) = posed_images(py, "source", &src_images, &src_cameras, &src_poses)?;
    let options = sweep_options(depth_min, depth_max, num_planes, window, best_k, min_texture, min_ncc);
    let map = py
        .detach(|| {
            let reference = PosedImage { camera: ref_camera.inner, cam_from_world: ref_pose, grey: &ref_grey };
            crate::pool::install(|| mvs::sweep(&reference, &views(&src_greys, &src_geometry), &options))
        })
        .py_err(py)?;
    map_to_numpy(py, map)
}

/// Depth maps of all views at once: each view is swept against its `neighbours[v]` (indices into the views),
/// then every map is filtered by consistency with its neighbours' maps. `depth_min` / `depth_max` are floats
/// or one value per view. Returns a list of `(depth [H,W], confidence [H,W])`, one per view.
#[pyfunction]
#[pyo3(signature = (
    images, cameras, poses, neighbours, *, depth_min, depth_max, num_planes=None, window=None, best_k=None,
    min_texture=None, min_ncc=None, max_relative_depth_error=None, max_reprojection_error=None,
    min_consistent_views=None, min_support=None, support_relative_depth=None
))]
#[allow(clippy::too_many_arguments)]
pub fn mvs_depth_all<'py>(
    py: Python<'py>,
    images: Vec<Bound<'py, PyAny>>,
    cameras: Vec<Bound<'py, PyCamera>>,
    poses: Vec<Bound<'py, PyAny>>,
    neighbours: Vec<Vec<usize>>,
    depth_min: &Bound<'py, PyAny>,
    depth_max: &Bound<'py, PyAny>,
    num_planes: Option<usize>,
    window: Option<usize>,
    best_k: Option<usize>,
    min_texture: Option<f32>,
    min_ncc: Option<f32>,
    max_relative_depth_error: Option<f32>,
    max_reprojection_error: Option<f32>,
    min_consistent_views: Option<usize>,
    min_support: Option<usize>,
    support_relative_depth: Option<f32>,
) -> PyResult<Vec<(Array<'py>, Array<'py>)>> {
    let (greys, geometry) = posed_images(py, "view", &images, &cameras, &poses)?;
    let n = greys.len();
    let ranges: Vec<(f64, f64)> =
        per_view(depth_min, "depth_min", n)?.into_iter().zip(per_view(depth_max, "depth_max", n)?).collect();
    // The per-view ranges replace these bounds in the sweep of each view.
    let (lo, hi) = ranges.first().copied().unwrap_or((1.0, 2.0));
    let options = sweep_options(lo, hi, num_planes, window, best_k, min_texture, min_ncc);
    let consistency = consistency_options(
        max_relative_depth_error,
        max_reprojection_error,
        min_consistent_views,
        min_support,
        support_relative_depth,
    );
    let (filtered, _) = py
        .detach(|| {
            crate::pool::install(|| {
                mvs::depth_all(&views(&greys, &geometry), &neighbours, Some(&ranges), &options, &consistency)
            })
        })
        .py_err(py)?;
    filtered.into_iter().map(|m| map_to_numpy(py, m)).collect()
}

/// The consistency filter alone, on depth maps computed before (e.g. by `mvs_depth`): `depths[v]` and
/// `confidences[v]` [H,W] of view `v` (camera `cameras[v]`, pose `poses[v]`), checked against the maps of its
/// `neighbours[v]`. Returns a list of `(depth [H,W], confidence [H,W])`, one per view.
#[pyfunction]
#[pyo3(signature = (
    depths, confidences, cameras, poses, neighbours, *, max_relative_depth_error=None, max_reprojection_error=None,
    min_consistent_views=None, min_support=None, support_relative_depth=None
))]
#[allow(clippy::too_many_arguments)]
pub fn mvs_filter<'py>(
    py: Python<'py>,
    depths: Vec<Bound<'py, PyAny>>,
    confidences: Vec<Bound<'py, PyAny>>,
    cameras: Vec<Bound<'py, PyCamera>>,
    poses: Vec<Bound<'py, PyAny>>,
    neighbours: Vec<Vec<usize>>,
    max_relative_depth_error: Option<f32>,
    max_reprojection_error: Option<f32>,
    min_consistent_views: Option<usize>,
    min_support: Option<usize>,
    support_relative_depth: Option<f32>,
) -> PyResult<Vec<(Array<'py>, Array<'py>)>> {
    let n = cameras.len();
    if depths.len() != n || confidences.len() != n || poses.len() != n {
        return Err(input_error(
            py,
            format!(
                "{} depth maps, {} confidence maps, {n} cameras and {} poses given; need one of each per view",
                depths.len(),
                confidences.len(),
                poses.len()
            ),
        ));
    }
    let mut maps = Vec::with_capacity(n);
    let mut geometry = Vec::with_capacity(n);
    for v in 0..n {
        let camera = cameras[v].get().inner;
        let shape = [Some(camera.height as usize), Some(camera.width as usize)];
        let (depth, _) = finite_f32(&depths[v], &format!("depths[{v}]"), &shape)?;
        let (confidence, _) = finite_f32(&confidences[v], &format!("confidences[{v}]"), &shape)?;
        maps.push(DepthMap { width: camera.width as usize, height: camera.height as usize, depth, confidence });
        geometry.push((camera, pose(&poses[v], &format!("poses[{v}]"))?));
    }
    let consistency = consistency_options(
        max_relative_depth_error,
        max_reprojection_error,
        min_consistent_views,
        min_support,
        support_relative_depth,
    );
    let filtered =
        py.detach(|| crate::pool::install(|| mvs::filter(&geometry, &maps, &neighbours, &consistency))).py_err(py)?;
    filtered.into_iter().map(|m| map_to_numpy(py, m)).collect()
}
