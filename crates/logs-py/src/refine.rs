//! `refine_pose` (photometric pose refinement, `logs_core::refine`) and `pose_jacobian` (the per-pixel pose
//! Jacobians of `logs_core::jacobian`).

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{array, finite_f32, to_numpy};
use crate::error::{input_error, IntoPyResult};
use crate::gaussians::PyGaussians;
use crate::render::{pose_from_numpy, PyCamera};
use logs_core::mask::GradientThreshold;
use logs_core::refine::{refine, Loss, Query, RefineOptions};
use logs_core::render::{render, RenderSettings};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(refine_pose, m)?)?;
    m.add_function(wrap_pyfunction!(pose_jacobian, m)?)?;
    Ok(())
}

fn settings(py: Python<'_>, background: Option<[f32; 3]>) -> PyResult<RenderSettings> {
    let background = background.unwrap_or([0.0; 3]);
    if !background.iter().all(|b| b.is_finite()) {
        return Err(input_error(py, format!("background must be finite, got {background:?}")));
    }
    Ok(RenderSettings { background, ..Default::default() })
}

fn pose_to_numpy<'py>(py: Python<'py>, pose: &logs_core::Pose) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let m = pose.to_matrix();
    to_numpy(py, (0..16).map(|k| m[(k / 4, k % 4)]).collect(), &[4, 4])
}

/// Refine `init_cam_from_world` [4,4] against the query `query_color` [H,W,3] (float32, the map's colour units,
/// 0..1) seen by `camera` (H, W of the camera). Returns a dict: `cam_from_world` [4,4] (also under `pose`), `a`,
/// `b` (affine brightness `e^a·C + b`), `accepted` (False: refinement did not lower the cost at full
/// resolution and the initial pose is returned), `status` ("converged" | "max_iterations" | "empty_mask"),
/// `iterations`, `initial_cost`, `final_cost` (NaN for an empty mask), `mask_pixels`, `covariance` [6,6] of
/// `[ρ; φ]` (Gauss-Newton) or None, `history` (list of dicts: level, cost, step_norm, accepted, damping),
/// `seconds`. Options left at None take the optimiser's preset (Gauss-Newton: Huber, 2 levels, 10 iterations
/// per level; Adam: L1, 1 level, 50 iterations, lr 1e-3). `gradient_mask`: "median" (threshold = factor ×
/// median Scharr magnitude, factor 1.1 by default), "absolute" (threshold in units of the unnormalised Scharr
/// magnitude of 0..1 grey, default 1/255 = the paper's τ = 1 on 0..255) or "none". `keypoints` [K,2] (x, y)
/// pixels give `M_fea` windows of half-width `feature_radius`. `query_depth` [H,W] (≤ 0 or non-finite: none).
#[pyfunction]
#[pyo3(signature = (
    gaussians, camera, query_color, init_cam_from_world, *, query_depth=None, keypoints=None,
    optimizer="gauss-newton", max_iterations=None, pyramid_levels=None, loss=None, huber_color=0.1,
    huber_depth=0.1, lambda_geo=0.01, optimize_brightness=true, gradient_mask="median",
    gradient_threshold=None, feature_radius=10, min_occupancy=0.99, lr=None, min_step=None,
    initial_damping=None, background=None
))]
#[allow(clippy::too_many_arguments)]
pub fn refine_pose<'py>(
    py: Python<'py>,
    gaussians: &PyGaussians,
    camera: &PyCamera,
    query_color: &Bound<'py, PyAny>,
    init_cam_from_world: &Bound<'py, PyAny>,
    query_depth: Option<&Bound<'py, PyAny>>,
    keypoints: Option<&Bound<'py, PyAny>>,
    optimizer: &str,
    max_iterations: Option<usize>,
    pyramid_levels: Option<usize>,
    loss: Option<&str>,
    huber_color: f64,
    huber_depth: f64,
    lambda_geo: f64,
    optimize_brightness: bool,
    gradient_mask: &str,
    gradient_threshold: Option<f32>,
    feature_radius: u32,
    min_occupancy: f32,
    lr: Option<f64>,
    min_step: Option<f64>,
    initial_damping: Option<f64>,
    background: Option<[f32; 3]>,
) -> PyResult<Bound<'py, PyDict>> {
    let cam = camera.inner;
    let (h, w) = (cam.height as usize, cam.width as usize);
    let (color, _) = finite_f32(query_color, "query_color", &[Some(h), Some(w), Some(3)])?;
    let init = pose_from_numpy(init_cam_from_world)?;
    let depth = query_depth
        .filter(|d| !d.is_none())
        .map(|d| array::<f32>(d, "query_depth", "float32", &[Some(h), Some(w)]).map(|(v, _)| v))
        .transpose()?;
    let keypoints: Option<Vec<[f64; 2]>> = keypoints
        .filter(|k| !k.is_none())
        .map(|k| {
            array::<f64>(k, "keypoints", "float64", &[None, Some(2)])
                .map(|(v, _)| v.chunks_exact(2).map(|p| [p[0], p[1]]).collect())
        })
        .transpose()?;

    let mut options = match optimizer {
        "gauss-newton" | "gauss_newton" | "gn" => RefineOptions::gauss_newton(),
        "adam" => RefineOptions::adam(),
        other => return Err(input_error(py, format!("optimizer must be \"gauss-newton\" or \"adam\", got {other:?}"))),
    };
    if let Some(n) = max_iterations {
        options.max_iterations = n;
    }
    if let Some(n) = pyramid_levels {
        options.pyramid_levels = n;
    }
    match loss {
        None => {
            if let Loss::Huber { .. } = options.loss {
                options.loss = Loss::Huber { color: huber_color, depth: huber_depth };
            }
        }
        Some("l1") => options.loss = Loss::L1,
        Some("huber") => options.loss = Loss::Huber { color: huber_color, depth: huber_depth },
        Some(other) => return Err(input_error(py, format!("loss must be \"l1\" or \"huber\", got {other:?}"))),
    }
    options.lambda_geo = lambda_geo;
    options.optimize_brightness = optimize_brightness;
    options.mask.gradient = match gradient_mask {
        "median" => Some(GradientThreshold::MedianFactor(gradient_threshold.unwrap_or(1.1))),
        "absolute" => Some(GradientThreshold::Absolute(gradient_threshold.unwrap_or(1.0 / 255.0))),
        "none" => None,
        other => {
            return Err(input_error(
                py,
                format!("gradient_mask must be \"median\", \"absolute\" or \"none\", got {other:?}"),
            ))
        }
    };
    options.mask.feature_radius = feature_radius;
    options.mask.min_occupancy = min_occupancy;
    if let Some(lr) = lr {
        options.adam.lr = lr;
    }
    if let Some(s) = min_step {
        options.adam.min_step = s;
        options.gauss_newton.min_step = s;
    }
    if let Some(d) = initial_damping {
        options.gauss_newton.initial_damping = d;
    }
    options.settings = settings(py, background)?;

    let g = gaussians.inner.clone();
    let result = py
        .detach(|| {
            let query = Query { color: &color, depth: depth.as_deref(), keypoints: keypoints.as_deref() };
            crate::pool::install(|| refine(&g, &cam, &init, &query, &options))
        })
        .py_err(py)?;

    let out = PyDict::new(py);
    let pose = pose_to_numpy(py, &result.cam_from_world)?;
    out.set_item("cam_from_world", &pose)?;
    out.set_item("pose", pose)?;
    out.set_item("a", result.a)?;
    out.set_item("b", result.b)?;
    out.set_item("accepted", result.accepted)?;
    out.set_item("status", result.status.as_str())?;
    out.set_item("iterations", result.iterations)?;
    out.set_item("initial_cost", result.initial_cost)?;
    out.set_item("final_cost", result.final_cost)?;
    out.set_item("mask_pixels", result.mask_pixels)?;
    match result.covariance {
        Some(c) => out.set_item("covariance", to_numpy(py, (0..36).map(|k| c[(k / 6, k % 6)]).collect(), &[6, 6])?)?,
        None => out.set_item("covariance", py.None())?,
    }
    let history = PyList::empty(py);
    for rec in &result.history {
        let d = PyDict::new(py);
        d.set_item("level", rec.level)?;
        d.set_item("cost", rec.cost)?;
        d.set_item("step_norm", rec.step_norm)?;
        d.set_item("accepted", rec.accepted)?;
        d.set_item("damping", rec.damping)?;
        history.append(d)?;
    }
    out.set_item("history", history)?;
    out.set_item("seconds", result.seconds)?;
    Ok(out)
}

/// Per-pixel Jacobians of the images rendered at `cam_from_world` [4,4] with respect to the pose tangent
/// `[ρ; φ]` (`cam_from_world ← Exp(δ)·cam_from_world`): a dict with `color` [H,W,3,6], `depth` [H,W,6] (of the raw
/// Σ z·α·T) and `occupancy` [H,W,6], float32.
#[pyfunction]
#[pyo3(signature = (gaussians, camera, cam_from_world, background=None))]
pub fn pose_jacobian<'py>(
    py: Python<'py>,
    gaussians: &PyGaussians,
    camera: &PyCamera,
    cam_from_world: &Bound<'py, PyAny>,
    background: Option<[f32; 3]>,
) -> PyResult<Bound<'py, PyDict>> {
    let pose = pose_from_numpy(cam_from_world)?;
    let settings = settings(py, background)?;
    let (g, cam) = (gaussians.inner.clone(), camera.inner);
    let jac = py
        .detach(|| {
            crate::pool::install(|| {
                let (_, state) = render(&g, &cam, &pose, &settings);
                logs_core::jacobian::pose_jacobians(&g, &state)
            })
        })
        .py_err(py)?;
    let (h, w) = (cam.height as usize, cam.width as usize);
    let out = PyDict::new(py);
    out.set_item("color", to_numpy(py, jac.color, &[h, w, 3, 6])?)?;
    out.set_item("depth", to_numpy(py, jac.depth, &[h, w, 6])?)?;
    out.set_item("occupancy", to_numpy(py, jac.occupancy, &[h, w, 6])?)?;
    Ok(out)
}
