//! `Trainer` (map optimisation in the core, driven in chunks from Python so progress bars update and Ctrl-C
//! is honoured between chunks) with its typed inputs and reports (`TrainView`, `PseudoTarget`, `TrainConfig`,
//! `StepReport`), and the pseudo-view helpers. No string-keyed dicts cross the boundary.

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::arrays::{finite_f32, to_numpy};
use crate::convert::{pose_from_numpy, pose_to_numpy, PyCamera, Shown};
use crate::error::IntoPyResult;
use crate::gaussians::PyGaussians;
use crate::refine::Callback;
use logs_core::train::{pseudo_views, PseudoTarget, StepReport, TrainConfig, TrainView, Trainer};

fn image(obj: &Bound<'_, PyAny>, name: &str, camera: &logs_core::Camera, channels: usize) -> PyResult<Vec<f32>> {
    let (h, w) = (camera.height as usize, camera.width as usize);
    let shape: Vec<Option<usize>> =
        if channels == 1 { vec![Some(h), Some(w)] } else { vec![Some(h), Some(w), Some(channels)] };
    Ok(finite_f32(obj, name, &shape)?.0)
}

/// A posed training image: `color` [H,W,3] float32 in 0..1 of the camera's size, optional sensor `depth`
/// [H,W] (metres, 0 = invalid, for the depth L1) and `depth_prior` [H,W] (for the Pearson loss). Validated
/// (shapes, finite values, a rigid pose) when built.
#[pyclass(name = "TrainView", module = "logs._core", frozen)]
pub struct PyTrainView {
    inner: TrainView,
}

#[pymethods]
impl PyTrainView {
    #[new]
    #[pyo3(signature = (camera, cam_from_world, color, depth=None, depth_prior=None))]
    fn new(
        camera: &PyCamera,
        cam_from_world: &Bound<'_, PyAny>,
        color: &Bound<'_, PyAny>,
        depth: Option<&Bound<'_, PyAny>>,
        depth_prior: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let camera = camera.inner;
        let cam_from_world = pose_from_numpy(cam_from_world)?;
        let color = image(color, "color", &camera, 3)?;
        let depth = depth.filter(|o| !o.is_none()).map(|o| image(o, "depth", &camera, 1)).transpose()?;
        let depth_prior =
            depth_prior.filter(|o| !o.is_none()).map(|o| image(o, "depth_prior", &camera, 1)).transpose()?;
        Ok(Self { inner: TrainView { camera, cam_from_world, color, depth, depth_prior } })
    }

    #[getter]
    fn camera(&self) -> PyCamera {
        PyCamera { inner: self.inner.camera }
    }
    #[getter]
    fn cam_from_world<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        pose_to_numpy(py, &self.inner.cam_from_world)
    }
    #[getter]
    fn color<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let (h, w) = hw(&self.inner.camera);
        to_numpy(py, self.inner.color.clone(), &[h, w, 3])
    }
    #[getter]
    fn depth<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f32>>>> {
        let (h, w) = hw(&self.inner.camera);
        self.inner.depth.clone().map(|d| to_numpy(py, d, &[h, w])).transpose()
    }
    #[getter]
    fn depth_prior<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f32>>>> {
        let (h, w) = hw(&self.inner.camera);
        self.inner.depth_prior.clone().map(|d| to_numpy(py, d, &[h, w])).transpose()
    }
}

fn hw(camera: &logs_core::Camera) -> (usize, usize) {
    (camera.height as usize, camera.width as usize)
}

/// A pseudo view: a pose between mapping views with a depth prior [H,W] for the Pearson loss.
#[pyclass(name = "PseudoTarget", module = "logs._core", frozen)]
pub struct PyPseudoTarget {
    inner: PseudoTarget,
}

#[pymethods]
impl PyPseudoTarget {
    #[new]
    fn new(camera: &PyCamera, cam_from_world: &Bound<'_, PyAny>, depth_prior: &Bound<'_, PyAny>) -> PyResult<Self> {
        let camera = camera.inner;
        let cam_from_world = pose_from_numpy(cam_from_world)?;
        let depth_prior = image(depth_prior, "depth_prior", &camera, 1)?;
        Ok(Self { inner: PseudoTarget { camera, cam_from_world, depth_prior } })
    }

    #[getter]
    fn camera(&self) -> PyCamera {
        PyCamera { inner: self.inner.camera }
    }
    #[getter]
    fn cam_from_world<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        pose_to_numpy(py, &self.inner.cam_from_world)
    }
    #[getter]
    fn depth_prior<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let (h, w) = hw(&self.inner.camera);
        to_numpy(py, self.inner.depth_prior.clone(), &[h, w])
    }
}

/// The training settings (`logs_core::train::TrainConfig`; its `Default` is the one place the defaults are
/// written: the reference 3DGS 30k schedule with the LoGS loss weights). `TrainConfig(iterations=...)`
/// overrides single settings; `print(TrainConfig())` shows them all; every setting can be assigned.
/// `grad_threshold` .. `max_gaussians` are the densification settings.
#[pyclass(name = "TrainConfig", module = "logs._core", eq)]
#[derive(Clone, Debug, PartialEq)]
pub struct PyTrainConfig {
    pub inner: TrainConfig,
}

/// Getters, setters, the keyword constructor, `__repr__` and `as_dict` of every `TrainConfig` field from one
/// list (`name: type => path`).
macro_rules! train_config {
    ($($name:ident, $setter:ident : $ty:ty => $($path:ident).+ ;)+) => {
        #[pymethods]
        impl PyTrainConfig {
            $(
                #[getter]
                fn $name(&self) -> <$ty as Shown>::Out {
                    self.inner.$($path).+.shown()
                }
                #[setter]
                fn $setter(&mut self, value: $ty) {
                    self.inner.$($path).+ = value;
                }
            )+

            #[new]
            #[pyo3(signature = (*, $($name = None),+))]
            #[allow(clippy::too_many_arguments)] // one keyword per setting: Python's keyword constructor
            fn new($($name: Option<$ty>),+) -> Self {
                let mut inner = TrainConfig::default();
                $(if let Some(v) = $name { inner.$($path).+ = v; })+
                Self { inner }
            }

            fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                let d = PyDict::new(py);
                $(d.set_item(stringify!($name), self.inner.$($path).+.shown())?;)+
                Ok(d)
            }

            fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
                let mut parts = vec![];
                $(parts.push(format!(
                    "{}={}", stringify!($name), self.inner.$($path).+.shown().into_pyobject(py)?.into_any().repr()?
                ));)+
                Ok(format!("TrainConfig({})", parts.join(", ")))
            }

            fn __copy__(&self) -> Self {
                self.clone()
            }

            fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
                self.clone()
            }

            /// Pickling: rebuilt from `as_dict()`.
            fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
                let py = slf.py();
                let partial = py.import("functools")?.getattr("partial")?;
                let rebuild = partial.call((slf.get_type(),), Some(&slf.borrow().as_dict(py)?))?;
                Ok((rebuild, PyTuple::empty(py)))
            }
        }
    };
}

train_config! {
    iterations, set_iterations: u64=> iterations;
    lambda_dssim, set_lambda_dssim: f64=> lambda_dssim;
    lambda_depth, set_lambda_depth: f64=> lambda_depth;
    lambda_pearson, set_lambda_pearson: f64=> lambda_pearson;
    pseudo_every, set_pseudo_every: u64=> pseudo_every;
    densify_from, set_densify_from: u64=> densify_from;
    densify_until, set_densify_until: u64=> densify_until;
    densify_every, set_densify_every: u64=> densify_every;
    opacity_reset_every, set_opacity_reset_every: u64=> opacity_reset_every;
    sh_increase_every, set_sh_increase_every: u64=> sh_increase_every;
    grad_threshold, set_grad_threshold: f32=> densify.grad_threshold;
    percent_dense, set_percent_dense: f32=> densify.percent_dense;
    min_opacity, set_min_opacity: f32=> densify.min_opacity;
    max_screen_size, set_max_screen_size: f32=> densify.max_screen_size;
    max_world_fraction, set_max_world_fraction: f32=> densify.max_world_fraction;
    max_gaussians, set_max_gaussians: usize=> densify.max_gaussians;
    background, set_background: [f32; 3]=> background;
    position_lr, set_position_lr: (f64, f64)=> position_lr;
    sh_lr, set_sh_lr: f64=> sh_lr;
    opacity_lr, set_opacity_lr: f64=> opacity_lr;
    scaling_lr, set_scaling_lr: f64=> scaling_lr;
    rotation_lr, set_rotation_lr: f64=> rotation_lr;
    exposure_lr, set_exposure_lr: f64=> exposure_lr;
    seed, set_seed: u64=> seed;
}

/// What one training iteration did.
#[pyclass(name = "StepReport", module = "logs._core", frozen)]
pub struct PyStepReport {
    inner: StepReport,
}

#[pymethods]
impl PyStepReport {
    /// The iteration count after this step (1-based).
    #[getter]
    fn iteration(&self) -> u64 {
        self.inner.iteration
    }
    /// Index of the training view of the step.
    #[getter]
    fn view(&self) -> usize {
        self.inner.view
    }
    /// The total loss of the step.
    #[getter]
    fn loss(&self) -> f64 {
        self.inner.loss
    }
    /// Its L1 colour term.
    #[getter]
    fn l1(&self) -> f64 {
        self.inner.l1
    }
    #[getter]
    fn num_gaussians(&self) -> usize {
        self.inner.num_gaussians
    }
    /// (cloned, split, pruned) when the step densified, else None.
    #[getter]
    fn densified(&self) -> Option<(usize, usize, usize)> {
        self.inner.densified.map(|x| (x.cloned, x.split, x.pruned))
    }
    #[getter]
    fn opacity_reset(&self) -> bool {
        self.inner.opacity_reset
    }
    fn __repr__(&self) -> String {
        let r = &self.inner;
        format!(
            "StepReport(iteration={}, view={}, loss={:?}, l1={:?}, num_gaussians={}, densified={}, opacity_reset={})",
            r.iteration,
            r.view,
            r.loss,
            r.l1,
            r.num_gaussians,
            r.densified.map_or("None".to_string(), |x| format!("({}, {}, {})", x.cloned, x.split, x.pruned)),
            if r.opacity_reset { "True" } else { "False" }
        )
    }
}

/// Optimises a Gaussian map on training views (see `logs_core::train`), driven in chunks (`run`) so progress
/// shows and Ctrl-C is honoured between chunks. `start_iteration`: the count a resumed run continues from;
/// `exposures`: its views' `(a, b)` (with `exposure_lr > 0`).
#[pyclass(name = "Trainer", module = "logs._core")]
pub struct PyTrainer {
    inner: Trainer,
}

#[pymethods]
impl PyTrainer {
    #[new]
    #[pyo3(signature = (gaussians, views, pseudo_views=None, config=None, *, start_iteration=0, exposures=None))]
    fn new(
        py: Python<'_>,
        gaussians: &PyGaussians,
        views: Vec<PyRef<'_, PyTrainView>>,
        pseudo_views: Option<Vec<PyRef<'_, PyPseudoTarget>>>,
        config: Option<PyRef<'_, PyTrainConfig>>,
        start_iteration: u64,
        exposures: Option<Vec<[f32; 2]>>,
    ) -> PyResult<Self> {
        let views = views.iter().map(|v| v.inner.clone()).collect();
        let pseudo = pseudo_views.unwrap_or_default().iter().map(|v| v.inner.clone()).collect();
        let config = config.map_or_else(TrainConfig::default, |c| c.inner.clone());
        let mut inner = Trainer::new((*gaussians.inner).clone(), views, pseudo, config).py_err(py)?;
        if let Some(values) = exposures {
            inner = inner.with_exposures(values).py_err(py)?;
        }
        inner.iteration = start_iteration;
        Ok(Self { inner })
    }

    /// Run up to `n` iterations (stopping at the configured total) with the GIL released; returns one
    /// StepReport per iteration run. `callback(report: StepReport)` is called after each iteration; returning
    /// False stops the chunk there (the iterations done are kept), raising stops it and re-raises.
    #[pyo3(signature = (n, callback=None))]
    fn run(&mut self, py: Python<'_>, n: u64, callback: Option<Bound<'_, PyAny>>) -> PyResult<Vec<PyStepReport>> {
        let remaining = self.inner.config.iterations.saturating_sub(self.inner.iteration);
        let mut callback = Callback::new(callback)?;
        let trainer = &mut self.inner;
        let reports = py
            .detach(|| {
                crate::pool::install(|| {
                    let mut reports = vec![];
                    for _ in 0..n.min(remaining) {
                        let report = trainer.step()?;
                        reports.push(report);
                        if callback.call(|| PyStepReport { inner: report }).is_break() {
                            break;
                        }
                    }
                    Ok::<_, logs_core::Error>(reports)
                })
            })
            .py_err(py)?;
        callback.finish()?;
        Ok(reports.into_iter().map(|inner| PyStepReport { inner }).collect())
    }

    /// A snapshot of the current map.
    #[getter]
    fn gaussians(&self) -> PyGaussians {
        PyGaussians::from_gaussians(self.inner.gaussians.clone())
    }

    /// Iterations done so far.
    #[getter]
    fn iteration(&self) -> u64 {
        self.inner.iteration
    }

    /// The configured total.
    #[getter]
    fn iterations(&self) -> u64 {
        self.inner.config.iterations
    }

    /// The settings the trainer runs with (a copy).
    #[getter]
    fn config(&self) -> PyTrainConfig {
        PyTrainConfig { inner: self.inner.config.clone() }
    }

    /// 1.1 × the largest distance of a camera centre from their mean (3DGS `cameras_extent`).
    #[getter]
    fn extent(&self) -> f64 {
        self.inner.extent
    }

    /// Each training view's exposure `(a, b)` (its loss compares `e^a·render + b`), or None when exposure
    /// compensation is off.
    #[getter]
    fn exposures(&self) -> Option<Vec<(f32, f32)>> {
        self.inner.exposures().map(|e| e.iter().map(|&[a, b]| (a, b)).collect())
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
    m.add_class::<PyTrainView>()?;
    m.add_class::<PyPseudoTarget>()?;
    m.add_class::<PyTrainConfig>()?;
    m.add_class::<PyStepReport>()?;
    m.add_class::<PyTrainer>()?;
    m.add_function(wrap_pyfunction!(make_pseudo_views, m)?)?;
    m.add_function(wrap_pyfunction!(psnr, m)?)?;
    Ok(())
}
