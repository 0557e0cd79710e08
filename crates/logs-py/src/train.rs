//! `Trainer` (map optimisation in the core, driven in chunks from Python so progress bars update and Ctrl-C
//! is honoured between chunks) and the pseudo-view helpers.

use std::sync::Arc;

use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::finite_f32;
use crate::error::{input_error, IntoPyResult};
use crate::gaussians::PyGaussians;
use crate::render::{pose_from_numpy, PyCamera};
use logs_core::train::{pseudo_views, PseudoTarget, TrainConfig, TrainView, Trainer};

fn image(obj: &Bound<'_, PyAny>, name: &str, camera: &logs_core::Camera, channels: usize) -> PyResult<Vec<f32>> {
    let (h, w) = (camera.height as usize, camera.width as usize);
    let shape: Vec<Option<usize>> =
        if channels == 1 { vec![Some(h), Some(w)] } else { vec![Some(h), Some(w), Some(channels)] };
    Ok(finite_f32(obj, name, &shape)?.0)
}

fn optional(obj: Option<Bound<'_, PyAny>>) -> Option<Bound<'_, PyAny>> {
    obj.filter(|o| !o.is_none())
}

/// A training view from a dict `{camera, cam_from_world, color [H,W,3], depth [H,W]?, depth_prior [H,W]?}`.
fn train_view(k: usize, d: &Bound<'_, PyDict>) -> PyResult<TrainView> {
    let py = d.py();
    let get = |key: &str| d.get_item(key);
    let camera = get("camera")?
        .ok_or_else(|| input_error(py, format!("view {k}: missing 'camera'")))?
        .extract::<PyRef<PyCamera>>()?
        .inner;
    let pose = pose_from_numpy(&get("cam_from_world")?.ok_or_else(|| input_error(py, format!("view {k}: no pose")))?)?;
    let color = get("color")?.ok_or_else(|| input_error(py, format!("view {k}: missing 'color'")))?;
    let color = image(&color, &format!("view {k} color"), &camera, 3)?;
    let depth = optional(get("depth")?).map(|o| image(&o, &format!("view {k} depth"), &camera, 1)).transpose()?;
    let depth_prior =
        optional(get("depth_prior")?).map(|o| image(&o, &format!("view {k} depth_prior"), &camera, 1)).transpose()?;
    Ok(TrainView { camera, cam_from_world: pose, color, depth, depth_prior })
}

fn pseudo_target(k: usize, d: &Bound<'_, PyDict>) -> PyResult<PseudoTarget> {
    let py = d.py();
    let missing = |what: &str| input_error(py, format!("pseudo view {k}: missing '{what}'"));
    let camera = d.get_item("camera")?.ok_or_else(|| missing("camera"))?.extract::<PyRef<PyCamera>>()?.inner;
    let pose = pose_from_numpy(&d.get_item("cam_from_world")?.ok_or_else(|| missing("cam_from_world"))?)?;
    let prior = d.get_item("depth_prior")?.ok_or_else(|| missing("depth_prior"))?;
    let depth_prior = image(&prior, &format!("pseudo view {k} depth_prior"), &camera, 1)?;
    Ok(PseudoTarget { camera, cam_from_world: pose, depth_prior })
}

/// Optimises a Gaussian map on training views (see `logs_core::train`). `config` keys: iterations,
/// lambda_dssim, lambda_depth, lambda_pearson, pseudo_every, densify_from, densify_until, densify_every,
/// opacity_reset_every, sh_increase_every, grad_threshold, max_gaussians, seed, background, start_iteration.
#[pyclass(name = "Trainer", module = "logs._core")]
pub struct PyTrainer {
    inner: Trainer,
}

fn apply_config(py: Python<'_>, config: Option<&Bound<'_, PyDict>>) -> PyResult<(TrainConfig, u64)> {
    let mut c = TrainConfig::default();
    let mut start = 0;
    let Some(config) = config else { return Ok((c, start)) };
    for (key, value) in config.iter() {
        let key: String = key.extract()?;
        match key.as_str() {
            "iterations" => c.iterations = value.extract()?,
            "lambda_dssim" => c.lambda_dssim = value.extract()?,
            "lambda_depth" => c.lambda_depth = value.extract()?,
            "lambda_pearson" => c.lambda_pearson = value.extract()?,
            "pseudo_every" => c.pseudo_every = value.extract()?,
            "densify_from" => c.densify_from = value.extract()?,
            "densify_until" => c.densify_until = value.extract()?,
            "densify_every" => c.densify_every = value.extract()?,
            "opacity_reset_every" => c.opacity_reset_every = value.extract()?,
            "sh_increase_every" => c.sh_increase_every = value.extract()?,
            "grad_threshold" => c.densify.grad_threshold = value.extract()?,
            "max_gaussians" => c.densify.max_gaussians = value.extract()?,
            "seed" => c.seed = value.extract()?,
            "background" => c.background = value.extract()?,
            "start_iteration" => start = value.extract()?,
            other => return Err(input_error(py, format!("unknown training option {other:?}"))),
        }
    }
    Ok((c, start))
}

#[pymethods]
impl PyTrainer {
    #[new]
    #[pyo3(signature = (gaussians, views, pseudo_views=None, config=None))]
    fn new(
        py: Python<'_>,
        gaussians: &PyGaussians,
        views: Vec<Bound<'_, PyDict>>,
        pseudo_views: Option<Vec<Bound<'_, PyDict>>>,
        config: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let views = views.iter().enumerate().map(|(k, d)| train_view(k, d)).collect::<PyResult<Vec<_>>>()?;
        let pseudo = pseudo_views
            .unwrap_or_default()
            .iter()
            .enumerate()
            .map(|(k, d)| pseudo_target(k, d))
            .collect::<PyResult<Vec<_>>>()?;
        let (config, start) = apply_config(py, config)?;
        let mut inner = Trainer::new((*gaussians.inner).clone(), views, pseudo, config).py_err(py)?;
        inner.iteration = start;
        Ok(Self { inner })
    }

    /// Run up to `n` iterations (stopping at the configured total) with the GIL released; returns a list of
    /// per-iteration dicts (iteration, view, loss, l1, num_gaussians, and densify / opacity_reset events).
    fn run<'py>(&mut self, py: Python<'py>, n: u64) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let remaining = self.inner.config.iterations.saturating_sub(self.inner.iteration);
        let trainer = &mut self.inner;
        let reports = py
            .detach(|| {
                crate::pool::install(|| {
                    (0..n.min(remaining)).map(|_| trainer.step()).collect::<logs_core::Result<Vec<_>>>()
                })
            })
            .py_err(py)?;
        reports
            .iter()
            .map(|r| {
                let d = PyDict::new(py);
                d.set_item("iteration", r.iteration)?;
                d.set_item("view", r.view)?;
                d.set_item("loss", r.loss)?;
                d.set_item("l1", r.l1)?;
                d.set_item("num_gaussians", r.num_gaussians)?;
                d.set_item("opacity_reset", r.opacity_reset)?;
                if let Some(x) = r.densified {
                    d.set_item("densify", (x.cloned, x.split, x.pruned))?;
                }
                Ok(d)
            })
            .collect()
    }

    /// A snapshot of the current map.
    #[getter]
    fn gaussians(&self) -> PyGaussians {
        PyGaussians { inner: Arc::new(self.inner.gaussians.clone()) }
    }

    #[getter]
    fn iteration(&self) -> u64 {
        self.inner.iteration
    }

    #[getter]
    fn iterations(&self) -> u64 {
        self.inner.config.iterations
    }

    #[getter]
    fn extent(&self) -> f64 {
        self.inner.extent
    }
}

/// `(cam_from_world [4,4], from, to, alpha)`.
type PseudoViewTuple = (Vec<Vec<f64>>, usize, usize, f64);

/// Pseudo views for few-shot training: the mapping poses `[N,4,4]` ordered along the shortest open path
/// through their camera centres, then `k` poses between each consecutive pair (cosine-spaced α, centres
/// interpolated linearly, rotations by SLERP). Returns a list of `(cam_from_world [4,4], from, to, alpha)`.
#[pyfunction]
pub fn make_pseudo_views(py: Python<'_>, poses: Vec<Bound<'_, PyAny>>, k: usize) -> PyResult<Vec<PseudoViewTuple>> {
    let poses = poses.iter().map(pose_from_numpy).collect::<PyResult<Vec<_>>>()?;
    let views = pseudo_views::pseudo_views(&poses, k).py_err(py)?;
    Ok(views
        .iter()
        .map(|v| {
            let m = v.cam_from_world.to_matrix();
            ((0..4).map(|r| (0..4).map(|c| m[(r, c)]).collect()).collect(), v.from, v.to, v.alpha)
        })
        .collect())
}

/// PSNR (dB) of an image in [0, 1] (clamped) against a reference of the same shape.
#[pyfunction]
pub fn psnr(image: &Bound<'_, PyAny>, reference: &Bound<'_, PyAny>) -> PyResult<f64> {
    let (a, shape) = finite_f32(image, "image", &[None, None, None])?;
    let (b, _) = finite_f32(reference, "reference", &[Some(shape[0]), Some(shape[1]), Some(shape[2])])?;
    Ok(logs_core::train::psnr(&a, &b))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTrainer>()?;
    m.add_function(wrap_pyfunction!(make_pseudo_views, m)?)?;
    m.add_function(wrap_pyfunction!(psnr, m)?)?;
    Ok(())
}
