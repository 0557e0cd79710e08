//! `refine_pose` (photometric pose refinement, `logs_core::refine`) with its typed options and result
//! (`RefineOptions`, `RefineResult`, `IterationRecord`, the enums `Optimizer`, `Loss`, `GradientMask`), and
//! `pose_jacobian` (the per-pixel pose Jacobians of `logs_core::jacobian`).
//!
//! The defaults are those of the core presets (`logs_core::refine::RefineOptions::{gauss_newton, adam}`,
//! `Loss::DEFAULT_HUBER`, `GradientThreshold::DEFAULT_*`): nothing here writes a default value of its own.

use std::ops::ControlFlow;

use numpy::PyArrayDyn;
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString, PyTuple};

use crate::arrays::{array, finite_f32, to_numpy};
use crate::convert::{decimal, pose_from_numpy, pose_to_numpy, PyCamera};
use crate::error::{input_error, IntoPyResult};
use crate::gaussians::PyGaussians;
use logs_core::mask::GradientThreshold;
use logs_core::refine::{refine_prepared, IterationRecord, Loss, Optimizer, Query, RefineOptions, RefineResult};
use logs_core::render::{render, RenderSettings};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyOptimizer>()?;
    m.add_class::<PyLoss>()?;
    m.add_class::<PyGradientMask>()?;
    m.add_class::<PyRefineOptions>()?;
    m.add_class::<PyIterationRecord>()?;
    m.add_class::<PyRefineResult>()?;
    m.add_function(wrap_pyfunction!(refine_pose, m)?)?;
    m.add_function(wrap_pyfunction!(pose_jacobian, m)?)?;
    Ok(())
}

/// A Python enum whose members also have a string value (`Optimizer.ADAM.value == "adam"`); arguments accept
/// the member or its value.
trait StrEnum: Sized + Copy + 'static {
    const WHAT: &'static str;
    const CLASS: &'static str;
    const ALL: &'static [Self];
    fn value(self) -> &'static str;
    /// Other spellings accepted for a member.
    fn alias(_text: &str) -> Option<Self> {
        None
    }

    fn parse(py: Python<'_>, text: &str) -> PyResult<Self> {
        if let Some(m) = Self::ALL.iter().copied().find(|m| m.value() == text).or_else(|| Self::alias(text)) {
            return Ok(m);
        }
        let choices: Vec<String> = Self::ALL.iter().map(|m| format!("{:?}", m.value())).collect();
        Err(input_error(py, format!("{} must be one of {}, got {text:?}", Self::WHAT, choices.join(", "))))
    }
}

/// The member from an argument: the enum itself or its string value.
fn str_enum<E: StrEnum + pyo3::PyClass>(obj: &Bound<'_, PyAny>) -> PyResult<E> {
    if let Ok(s) = obj.cast::<PyString>() {
        return E::parse(obj.py(), s.to_str()?);
    }
    match obj.cast::<E>() {
        Ok(member) => Ok(*member.borrow()),
        Err(_) => Err(PyTypeError::new_err(format!(
            "{} must be a {} member or a str, got {}",
            E::WHAT,
            E::CLASS,
            obj.get_type().name().map(|n| n.to_string()).unwrap_or_default()
        ))),
    }
}

/// Which optimiser refines the pose (values "gauss-newton", "adam").
#[pyclass(name = "Optimizer", module = "logs._core", eq, frozen, hash)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PyOptimizer {
    #[pyo3(name = "GAUSS_NEWTON")]
    GaussNewton,
    #[pyo3(name = "ADAM")]
    Adam,
}

impl StrEnum for PyOptimizer {
    const WHAT: &'static str = "optimizer";
    const CLASS: &'static str = "Optimizer";
    const ALL: &'static [Self] = &[Self::GaussNewton, Self::Adam];
    fn value(self) -> &'static str {
        match self {
            Self::GaussNewton => "gauss-newton",
            Self::Adam => "adam",
        }
    }
    fn alias(text: &str) -> Option<Self> {
        matches!(text, "gauss_newton" | "gn").then_some(Self::GaussNewton)
    }
}

impl PyOptimizer {
    fn core(self) -> Optimizer {
        match self {
            Self::GaussNewton => Optimizer::GaussNewton,
            Self::Adam => Optimizer::Adam,
        }
    }
    fn of(o: Optimizer) -> Self {
        match o {
            Optimizer::GaussNewton => Self::GaussNewton,
            Optimizer::Adam => Self::Adam,
        }
    }
}

/// The robust function of the residuals (values "l1", "huber").
#[pyclass(name = "Loss", module = "logs._core", eq, frozen, hash)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PyLoss {
    L1,
    #[pyo3(name = "HUBER")]
    Huber,
}

impl StrEnum for PyLoss {
    const WHAT: &'static str = "loss";
    const CLASS: &'static str = "Loss";
    const ALL: &'static [Self] = &[Self::L1, Self::Huber];
    fn value(self) -> &'static str {
        match self {
            Self::L1 => "l1",
            Self::Huber => "huber",
        }
    }
}

/// How the gradient mask `M_grad` thresholds the Scharr magnitude (values "median", "absolute", "none").
#[pyclass(name = "GradientMask", module = "logs._core", eq, frozen, hash)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PyGradientMask {
    #[pyo3(name = "MEDIAN")]
    Median,
    #[pyo3(name = "ABSOLUTE")]
    Absolute,
    #[pyo3(name = "NONE")]
    Off,
}

impl StrEnum for PyGradientMask {
    const WHAT: &'static str = "gradient_mask";
    const CLASS: &'static str = "GradientMask";
    const ALL: &'static [Self] = &[Self::Median, Self::Absolute, Self::Off];
    fn value(self) -> &'static str {
        match self {
            Self::Median => "median",
            Self::Absolute => "absolute",
            Self::Off => "none",
        }
    }
}

impl PyGradientMask {
    fn of(g: Option<GradientThreshold>) -> Self {
        match g {
            Some(GradientThreshold::MedianFactor(_)) => Self::Median,
            Some(GradientThreshold::Absolute(_)) => Self::Absolute,
            None => Self::Off,
        }
    }
    /// The mode with its default threshold (or `threshold`).
    fn threshold(self, threshold: Option<f32>) -> Option<GradientThreshold> {
        match self {
            Self::Median => {
                Some(GradientThreshold::MedianFactor(threshold.unwrap_or(GradientThreshold::DEFAULT_MEDIAN_FACTOR)))
            }
            Self::Absolute => {
                Some(GradientThreshold::Absolute(threshold.unwrap_or(GradientThreshold::DEFAULT_ABSOLUTE)))
            }
            Self::Off => None,
        }
    }
}

macro_rules! enum_methods {
    ($t:ty) => {
        #[pymethods]
        impl $t {
            /// The string value ("gauss-newton", "l1", "median", ...).
            #[getter]
            fn value(&self) -> &'static str {
                StrEnum::value(*self)
            }
            fn __str__(&self) -> &'static str {
                StrEnum::value(*self)
            }
        }
    };
}
enum_methods!(PyOptimizer);
enum_methods!(PyLoss);
enum_methods!(PyGradientMask);

/// Everything that configures `refine_pose`. `RefineOptions(optimizer=...)` starts from that optimiser's
/// preset in the core (Gauss-Newton: Huber, 2 pyramid levels, 10 iterations per level; Adam: L1, 1 level,
/// 50 iterations, lr 1e-3); every other keyword overrides one setting. `print(RefineOptions())` shows them.
/// The optimiser is fixed at construction (it selects the preset); every other setting can be assigned,
/// and is validated when set. `min_step` is the active optimiser's stopping step; `lr`, `beta1`, `beta2`,
/// `eps` are Adam's, `initial_damping`, `min_relative_decrease`, `max_rejections` Gauss-Newton's.
#[pyclass(name = "RefineOptions", module = "logs._core", eq)]
#[derive(Clone, Debug, PartialEq)]
pub struct PyRefineOptions {
    pub inner: RefineOptions,
    /// The Huber thresholds (colour, depth), kept while the loss is L1.
    huber: (f64, f64),
}

impl PyRefineOptions {
    fn preset(optimizer: Optimizer) -> Self {
        let inner = match optimizer {
            Optimizer::GaussNewton => RefineOptions::gauss_newton(),
            Optimizer::Adam => RefineOptions::adam(),
        };
        let huber = match (inner.loss, Loss::DEFAULT_HUBER) {
            (Loss::Huber { color, depth }, _) | (_, Loss::Huber { color, depth }) => (color, depth),
            _ => unreachable!("DEFAULT_HUBER is Huber"),
        };
        Self { inner, huber }
    }

    fn sync_loss(&mut self) {
        if let Loss::Huber { .. } = self.inner.loss {
            self.inner.loss = Loss::Huber { color: self.huber.0, depth: self.huber.1 };
        }
    }

    /// Apply one change to a copy, validate it, keep it.
    fn update(&mut self, py: Python<'_>, change: impl FnOnce(&mut Self) -> PyResult<()>) -> PyResult<()> {
        let mut next = self.clone();
        change(&mut next)?;
        next.sync_loss();
        next.inner.validate().py_err(py)?;
        *self = next;
        Ok(())
    }

    fn set(&mut self, py: Python<'_>, change: impl FnOnce(&mut Self)) -> PyResult<()> {
        self.update(py, |o| {
            change(o);
            Ok(())
        })
    }

    fn optimizer_value(&self) -> PyOptimizer {
        PyOptimizer::of(self.inner.optimizer)
    }

    fn loss_value(&self) -> PyLoss {
        match self.inner.loss {
            Loss::L1 => PyLoss::L1,
            Loss::Huber { .. } => PyLoss::Huber,
        }
    }

    fn threshold_value(&self) -> Option<f32> {
        match self.inner.mask.gradient {
            Some(GradientThreshold::MedianFactor(f)) | Some(GradientThreshold::Absolute(f)) => Some(f),
            None => None,
        }
    }

    fn min_step_value(&self) -> f64 {
        match self.inner.optimizer {
            Optimizer::GaussNewton => self.inner.gauss_newton.min_step,
            Optimizer::Adam => self.inner.adam.min_step,
        }
    }

    /// `(name, value)` of every setting, in the order of the constructor.
    fn fields<'py>(&self, py: Python<'py>) -> PyResult<Vec<(&'static str, Bound<'py, PyAny>)>> {
        let o = &self.inner;
        Ok(vec![
            ("optimizer", self.optimizer_value().value().into_pyobject(py)?.into_any()),
            ("loss", self.loss_value().value().into_pyobject(py)?.into_any()),
            ("huber_color", self.huber.0.into_pyobject(py)?.into_any()),
            ("huber_depth", self.huber.1.into_pyobject(py)?.into_any()),
            ("max_iterations", o.max_iterations.into_pyobject(py)?.into_any()),
            ("pyramid_levels", o.pyramid_levels.into_pyobject(py)?.into_any()),
            ("lambda_geo", o.lambda_geo.into_pyobject(py)?.into_any()),
            ("optimize_brightness", o.optimize_brightness.into_pyobject(py)?.to_owned().into_any()),
            ("gradient_mask", PyGradientMask::of(o.mask.gradient).value().into_pyobject(py)?.into_any()),
            ("gradient_threshold", self.threshold_value().map(decimal).into_pyobject(py)?.into_any()),
            ("feature_radius", o.mask.feature_radius.into_pyobject(py)?.into_any()),
            ("min_occupancy", decimal(o.mask.min_occupancy).into_pyobject(py)?.into_any()),
            ("min_step", self.min_step_value().into_pyobject(py)?.into_any()),
            ("lr", o.adam.lr.into_pyobject(py)?.into_any()),
            ("beta1", o.adam.beta1.into_pyobject(py)?.into_any()),
            ("beta2", o.adam.beta2.into_pyobject(py)?.into_any()),
            ("eps", o.adam.eps.into_pyobject(py)?.into_any()),
            ("initial_damping", o.gauss_newton.initial_damping.into_pyobject(py)?.into_any()),
            ("min_relative_decrease", o.gauss_newton.min_relative_decrease.into_pyobject(py)?.into_any()),
            ("max_rejections", o.gauss_newton.max_rejections.into_pyobject(py)?.into_any()),
            ("background", PyTuple::new(py, o.settings.background.map(decimal))?.into_any()),
        ])
    }
}

fn check_background(py: Python<'_>, background: [f32; 3]) -> PyResult<[f32; 3]> {
    if !background.iter().all(|b| b.is_finite()) {
        return Err(input_error(py, format!("background must be finite, got {background:?}")));
    }
    Ok(background)
}

#[pymethods]
impl PyRefineOptions {
    #[new]
    #[pyo3(signature = (
        *, optimizer=None, loss=None, huber_color=None, huber_depth=None, max_iterations=None,
        pyramid_levels=None, lambda_geo=None, optimize_brightness=None, gradient_mask=None,
        gradient_threshold=None, feature_radius=None, min_occupancy=None, min_step=None, lr=None, beta1=None,
        beta2=None, eps=None, initial_damping=None, min_relative_decrease=None, max_rejections=None,
        background=None
    ))]
    #[allow(clippy::too_many_arguments)] // one keyword per setting: Python's keyword constructor
    fn new(
        py: Python<'_>,
        optimizer: Option<&Bound<'_, PyAny>>,
        loss: Option<&Bound<'_, PyAny>>,
        huber_color: Option<f64>,
        huber_depth: Option<f64>,
        max_iterations: Option<usize>,
        pyramid_levels: Option<usize>,
        lambda_geo: Option<f64>,
        optimize_brightness: Option<bool>,
        gradient_mask: Option<&Bound<'_, PyAny>>,
        gradient_threshold: Option<f32>,
        feature_radius: Option<u32>,
        min_occupancy: Option<f32>,
        min_step: Option<f64>,
        lr: Option<f64>,
        beta1: Option<f64>,
        beta2: Option<f64>,
        eps: Option<f64>,
        initial_damping: Option<f64>,
        min_relative_decrease: Option<f64>,
        max_rejections: Option<usize>,
        background: Option<[f32; 3]>,
    ) -> PyResult<Self> {
        let optimizer = optimizer.map(str_enum::<PyOptimizer>).transpose()?.unwrap_or(PyOptimizer::GaussNewton);
        let mut out = Self::preset(optimizer.core());
        let loss = loss.map(str_enum::<PyLoss>).transpose()?;
        let gradient_mask = gradient_mask.map(str_enum::<PyGradientMask>).transpose()?;
        out.update(py, |o| {
            if let Some(c) = huber_color {
                check_positive(py, "huber_color", c)?;
                o.huber.0 = c;
            }
            if let Some(d) = huber_depth {
                check_positive(py, "huber_depth", d)?;
                o.huber.1 = d;
            }
            match loss {
                Some(PyLoss::L1) => o.inner.loss = Loss::L1,
                Some(PyLoss::Huber) => o.inner.loss = Loss::Huber { color: o.huber.0, depth: o.huber.1 },
                None => {}
            }
            let i = &mut o.inner;
            i.max_iterations = max_iterations.unwrap_or(i.max_iterations);
            i.pyramid_levels = pyramid_levels.unwrap_or(i.pyramid_levels);
            i.lambda_geo = lambda_geo.unwrap_or(i.lambda_geo);
            i.optimize_brightness = optimize_brightness.unwrap_or(i.optimize_brightness);
            let mode = gradient_mask.unwrap_or(PyGradientMask::of(i.mask.gradient));
            if mode == PyGradientMask::Off && gradient_threshold.is_some() {
                return Err(input_error(py, "gradient_threshold is given but gradient_mask is \"none\"".into()));
            }
            if gradient_mask.is_some() || gradient_threshold.is_some() {
                i.mask.gradient = mode.threshold(gradient_threshold);
            }
            i.mask.feature_radius = feature_radius.unwrap_or(i.mask.feature_radius);
            i.mask.min_occupancy = min_occupancy.unwrap_or(i.mask.min_occupancy);
            if let Some(s) = min_step {
                match i.optimizer {
                    Optimizer::GaussNewton => i.gauss_newton.min_step = s,
                    Optimizer::Adam => i.adam.min_step = s,
                }
            }
            i.adam.lr = lr.unwrap_or(i.adam.lr);
            i.adam.beta1 = beta1.unwrap_or(i.adam.beta1);
            i.adam.beta2 = beta2.unwrap_or(i.adam.beta2);
            i.adam.eps = eps.unwrap_or(i.adam.eps);
            i.gauss_newton.initial_damping = initial_damping.unwrap_or(i.gauss_newton.initial_damping);
            i.gauss_newton.min_relative_decrease =
                min_relative_decrease.unwrap_or(i.gauss_newton.min_relative_decrease);
            i.gauss_newton.max_rejections = max_rejections.unwrap_or(i.gauss_newton.max_rejections);
            if let Some(b) = background {
                i.settings = RenderSettings { background: check_background(py, b)?, ..i.settings };
            }
            Ok(())
        })?;
        Ok(out)
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let parts = self
            .fields(py)?
            .into_iter()
            .map(|(k, v)| Ok(format!("{k}={}", v.repr()?)))
            .collect::<PyResult<Vec<_>>>()?;
        Ok(format!("RefineOptions({})", parts.join(", ")))
    }

    /// The settings as a plain dict (enum members as their string values): JSON-ready, and
    /// `RefineOptions(**options.as_dict()) == options`.
    fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, v) in self.fields(py)? {
            d.set_item(k, v)?;
        }
        Ok(d)
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    /// Pickling: rebuilt from `as_dict()` (for multiprocessing and Ray workers).
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let partial = py.import("functools")?.getattr("partial")?;
        let rebuild = partial.call((slf.get_type(),), Some(&slf.borrow().as_dict(py)?))?;
        Ok((rebuild, PyTuple::empty(py)))
    }

    #[getter]
    fn optimizer(&self) -> PyOptimizer {
        self.optimizer_value()
    }
    #[getter]
    fn loss(&self) -> PyLoss {
        self.loss_value()
    }
    #[setter]
    fn set_loss(&mut self, py: Python<'_>, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let loss = str_enum::<PyLoss>(value)?;
        self.update(py, |o| {
            o.inner.loss = match loss {
                PyLoss::L1 => Loss::L1,
                PyLoss::Huber => Loss::Huber { color: o.huber.0, depth: o.huber.1 },
            };
            Ok(())
        })
    }
    #[getter]
    fn huber_color(&self) -> f64 {
        self.huber.0
    }
    #[setter]
    fn set_huber_color(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.update(py, |o| {
            o.huber.0 = value;
            check_positive(py, "huber_color", value)
        })
    }
    #[getter]
    fn huber_depth(&self) -> f64 {
        self.huber.1
    }
    #[setter]
    fn set_huber_depth(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.update(py, |o| {
            o.huber.1 = value;
            check_positive(py, "huber_depth", value)
        })
    }
    /// Iterations (steps tried) per pyramid level.
    #[getter]
    fn max_iterations(&self) -> usize {
        self.inner.max_iterations
    }
    #[setter]
    fn set_max_iterations(&mut self, py: Python<'_>, value: usize) -> PyResult<()> {
        self.set(py, |o| o.inner.max_iterations = value)
    }
    /// Pyramid levels (1 = full resolution only; level l is 2^-l of the full size).
    #[getter]
    fn pyramid_levels(&self) -> usize {
        self.inner.pyramid_levels
    }
    #[setter]
    fn set_pyramid_levels(&mut self, py: Python<'_>, value: usize) -> PyResult<()> {
        self.set(py, |o| o.inner.pyramid_levels = value)
    }
    /// Weight of the depth residuals (used where the query has depth).
    #[getter]
    fn lambda_geo(&self) -> f64 {
        self.inner.lambda_geo
    }
    #[setter]
    fn set_lambda_geo(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.set(py, |o| o.inner.lambda_geo = value)
    }
    /// Optimise the affine brightness `e^a·C + b` (else a = b = 0).
    #[getter]
    fn optimize_brightness(&self) -> bool {
        self.inner.optimize_brightness
    }
    #[setter]
    fn set_optimize_brightness(&mut self, py: Python<'_>, value: bool) -> PyResult<()> {
        self.set(py, |o| o.inner.optimize_brightness = value)
    }
    /// Assigning a mode resets `gradient_threshold` to that mode's default.
    #[getter]
    fn gradient_mask(&self) -> PyGradientMask {
        PyGradientMask::of(self.inner.mask.gradient)
    }
    #[setter]
    fn set_gradient_mask(&mut self, py: Python<'_>, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let mode = str_enum::<PyGradientMask>(value)?;
        self.set(py, |o| o.inner.mask.gradient = mode.threshold(None))
    }
    /// median: the factor on the median Scharr magnitude (default 1.1); absolute: the threshold in units of
    /// the unnormalised Scharr magnitude of 0..1 grey (default 1/255); none: None.
    #[getter]
    fn gradient_threshold(&self) -> Option<f64> {
        self.threshold_value().map(decimal)
    }
    #[setter]
    fn set_gradient_threshold(&mut self, py: Python<'_>, value: f32) -> PyResult<()> {
        self.update(py, |o| {
            let mode = PyGradientMask::of(o.inner.mask.gradient);
            if mode == PyGradientMask::Off {
                return Err(input_error(py, "gradient_threshold needs a gradient_mask other than \"none\"".into()));
            }
            o.inner.mask.gradient = mode.threshold(Some(value));
            Ok(())
        })
    }
    /// Half-width of the `M_fea` windows around keypoints, pixels.
    #[getter]
    fn feature_radius(&self) -> u32 {
        self.inner.mask.feature_radius
    }
    #[setter]
    fn set_feature_radius(&mut self, py: Python<'_>, value: u32) -> PyResult<()> {
        self.set(py, |o| o.inner.mask.feature_radius = value)
    }
    /// `M_occ`: rendered occupancy above this.
    #[getter]
    fn min_occupancy(&self) -> f64 {
        decimal(self.inner.mask.min_occupancy)
    }
    #[setter]
    fn set_min_occupancy(&mut self, py: Python<'_>, value: f32) -> PyResult<()> {
        self.set(py, |o| o.inner.mask.min_occupancy = value)
    }
    /// The active optimiser's stopping step (tangent units).
    #[getter]
    fn min_step(&self) -> f64 {
        self.min_step_value()
    }
    #[setter]
    fn set_min_step(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.update(py, |o| {
            match o.inner.optimizer {
                Optimizer::GaussNewton => o.inner.gauss_newton.min_step = value,
                Optimizer::Adam => o.inner.adam.min_step = value,
            }
            Ok(())
        })
    }
    #[getter]
    fn lr(&self) -> f64 {
        self.inner.adam.lr
    }
    #[setter]
    fn set_lr(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.set(py, |o| o.inner.adam.lr = value)
    }
    #[getter]
    fn beta1(&self) -> f64 {
        self.inner.adam.beta1
    }
    #[setter]
    fn set_beta1(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.set(py, |o| o.inner.adam.beta1 = value)
    }
    #[getter]
    fn beta2(&self) -> f64 {
        self.inner.adam.beta2
    }
    #[setter]
    fn set_beta2(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.set(py, |o| o.inner.adam.beta2 = value)
    }
    #[getter]
    fn eps(&self) -> f64 {
        self.inner.adam.eps
    }
    #[setter]
    fn set_eps(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.set(py, |o| o.inner.adam.eps = value)
    }
    #[getter]
    fn initial_damping(&self) -> f64 {
        self.inner.gauss_newton.initial_damping
    }
    #[setter]
    fn set_initial_damping(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.set(py, |o| o.inner.gauss_newton.initial_damping = value)
    }
    #[getter]
    fn min_relative_decrease(&self) -> f64 {
        self.inner.gauss_newton.min_relative_decrease
    }
    #[setter]
    fn set_min_relative_decrease(&mut self, py: Python<'_>, value: f64) -> PyResult<()> {
        self.set(py, |o| o.inner.gauss_newton.min_relative_decrease = value)
    }
    #[getter]
    fn max_rejections(&self) -> usize {
        self.inner.gauss_newton.max_rejections
    }
    #[setter]
    fn set_max_rejections(&mut self, py: Python<'_>, value: usize) -> PyResult<()> {
        self.set(py, |o| o.inner.gauss_newton.max_rejections = value)
    }
    /// Background colour of the renders, (r, g, b).
    #[getter]
    fn background(&self) -> (f64, f64, f64) {
        let b = self.inner.settings.background.map(decimal);
        (b[0], b[1], b[2])
    }
    #[setter]
    fn set_background(&mut self, py: Python<'_>, value: [f32; 3]) -> PyResult<()> {
        let value = check_background(py, value)?;
        self.set(py, |o| o.inner.settings.background = value)
    }
}

/// The core validates the Huber thresholds while the loss is Huber; they are checked when set too, so L1
/// options never hold thresholds a later switch to Huber would refuse.
fn check_positive(py: Python<'_>, name: &str, value: f64) -> PyResult<()> {
    if !(value.is_finite() && value > 0.0) {
        return Err(input_error(py, format!("{name} must be positive and finite, got {value}")));
    }
    Ok(())
}

/// One step the refinement tried (also what a `refine_pose` callback receives).
#[pyclass(name = "IterationRecord", module = "logs._core", frozen, eq)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PyIterationRecord {
    inner: IterationRecord,
}

#[pymethods]
impl PyIterationRecord {
    /// Pyramid level (0 = full resolution).
    #[getter]
    fn level(&self) -> usize {
        self.inner.level
    }
    /// Cost of the iterate the step started from (on the level's mask).
    #[getter]
    fn cost(&self) -> f64 {
        self.inner.cost
    }
    /// Norm of the pose step (tangent units).
    #[getter]
    fn step_norm(&self) -> f64 {
        self.inner.step_norm
    }
    /// Whether the step was taken (Adam takes every step).
    #[getter]
    fn accepted(&self) -> bool {
        self.inner.accepted
    }
    /// Levenberg–Marquardt's damping for the step (Adam: the learning rate).
    #[getter]
    fn damping(&self) -> f64 {
        self.inner.damping
    }
    fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = &self.inner;
        let d = PyDict::new(py);
        d.set_item("level", r.level)?;
        d.set_item("cost", r.cost)?;
        d.set_item("step_norm", r.step_norm)?;
        d.set_item("accepted", r.accepted)?;
        d.set_item("damping", r.damping)?;
        Ok(d)
    }
    fn __repr__(&self) -> String {
        let r = &self.inner;
        format!(
            "IterationRecord(level={}, cost={:?}, step_norm={:?}, accepted={}, damping={:?})",
            r.level,
            r.cost,
            r.step_norm,
            if r.accepted { "True" } else { "False" },
            r.damping
        )
    }
}

/// What `refine_pose` found.
#[pyclass(name = "RefineResult", module = "logs._core", frozen)]
pub struct PyRefineResult {
    inner: RefineResult,
}

#[pymethods]
impl PyRefineResult {
    /// The refined `cam_from_world` [4,4] float64, or the initial pose when not `accepted`.
    #[getter]
    fn cam_from_world<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        pose_to_numpy(py, &self.inner.cam_from_world)
    }
    /// Affine brightness `e^a·C + b`.
    #[getter]
    fn a(&self) -> f64 {
        self.inner.a
    }
    #[getter]
    fn b(&self) -> f64 {
        self.inner.b
    }
    /// False: refinement did not lower the cost at full resolution and the initial pose is returned.
    #[getter]
    fn accepted(&self) -> bool {
        self.inner.accepted
    }
    /// "converged" | "max_iterations" | "empty_mask" | "cancelled" (the callback stopped it).
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status.as_str()
    }
    /// Steps tried over all levels (`len(history)`).
    #[getter]
    fn iterations(&self) -> usize {
        self.inner.iterations
    }
    /// Cost of the initial pose at full resolution on the common mask (NaN for an empty mask).
    #[getter]
    fn initial_cost(&self) -> f64 {
        self.inner.initial_cost
    }
    /// Cost of the returned pose there.
    #[getter]
    fn final_cost(&self) -> f64 {
        self.inner.final_cost
    }
    /// Pixels of the common full-resolution mask.
    #[getter]
    fn mask_pixels(&self) -> usize {
        self.inner.mask_pixels
    }
    /// Gauss-Newton: the [6,6] covariance of `[ρ; φ]` of the returned pose (`H` of the last linearisation
    /// point, `σ²` of the returned pose; see the core's refine contract); Adam: None.
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        self.inner.covariance.map(|c| to_numpy(py, (0..36).map(|k| c[(k / 6, k % 6)]).collect(), &[6, 6])).transpose()
    }
    /// Every step tried, in order.
    #[getter]
    fn history(&self) -> Vec<PyIterationRecord> {
        self.inner.history.iter().map(|&inner| PyIterationRecord { inner }).collect()
    }
    /// Wall time of the call, seconds.
    #[getter]
    fn seconds(&self) -> f64 {
        self.inner.seconds
    }
    /// A plain dict of the fields (`history` as a list of dicts), e.g. for a JSON record.
    fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        out.set_item("cam_from_world", self.cam_from_world(py)?)?;
        out.set_item("a", self.inner.a)?;
        out.set_item("b", self.inner.b)?;
        out.set_item("accepted", self.inner.accepted)?;
        out.set_item("status", self.status())?;
        out.set_item("iterations", self.inner.iterations)?;
        out.set_item("initial_cost", self.inner.initial_cost)?;
        out.set_item("final_cost", self.inner.final_cost)?;
        out.set_item("mask_pixels", self.inner.mask_pixels)?;
        out.set_item("covariance", self.covariance(py)?)?;
        let history = PyList::empty(py);
        for &inner in &self.inner.history {
            history.append(PyIterationRecord { inner }.as_dict(py)?)?;
        }
        out.set_item("history", history)?;
        out.set_item("seconds", self.inner.seconds)?;
        Ok(out)
    }
    fn __repr__(&self) -> String {
        let r = &self.inner;
        format!(
            "RefineResult(status={:?}, accepted={}, iterations={}, initial_cost={:?}, final_cost={:?}, a={:?}, b={:?})",
            r.status.as_str(),
            if r.accepted { "True" } else { "False" },
            r.iterations,
            r.initial_cost,
            r.final_cost,
            r.a,
            r.b
        )
    }
}

/// Calls a Python progress callback from the core's observer (on a worker thread, GIL re-acquired): a
/// callback returning False stops the work; one that raises stops it too, and the exception is kept to be
/// raised once the core has returned.
pub struct Callback {
    callback: Option<Py<PyAny>>,
    pub error: Option<PyErr>,
}

impl Callback {
    pub fn new(callback: Option<Bound<'_, PyAny>>) -> PyResult<Self> {
        if let Some(c) = &callback {
            if !c.is_callable() {
                return Err(PyTypeError::new_err("callback must be callable or None"));
            }
        }
        Ok(Self { callback: callback.filter(|c| !c.is_none()).map(Bound::unbind), error: None })
    }

    /// Show `make()` to the callback; `Break` when it returned False or raised.
    pub fn call<T>(&mut self, make: impl FnOnce() -> T) -> ControlFlow<()>
    where
        T: for<'py> IntoPyObject<'py>,
    {
        let Some(callback) = &self.callback else { return ControlFlow::Continue(()) };
        let outcome = Python::attach(|py| {
            let returned = callback.bind(py).call1((make(),))?;
            if returned.is_none() {
                Ok(true)
            } else {
                returned.is_truthy()
            }
        });
        match outcome {
            Ok(true) => ControlFlow::Continue(()),
            Ok(false) => ControlFlow::Break(()),
            Err(err) => {
                self.error = Some(err);
                ControlFlow::Break(())
            }
        }
    }

    /// After the core returned: the callback's exception, if it raised.
    pub fn finish(self) -> PyResult<()> {
        self.error.map_or(Ok(()), Err)
    }
}

/// Refine `init_cam_from_world` [4,4] against the query `query_color` [H,W,3] (float32, the map's colour units,
/// 0..1) seen by `camera` (H, W of the camera) with `options` (None: `RefineOptions()`, Gauss-Newton).
/// `keypoints` [K,2] (x, y) pixels give `M_fea` windows of half-width `options.feature_radius`.
/// `query_depth` [H,W] (≤ 0 or non-finite: none). `callback(record: IterationRecord)` is called after each
/// step tried; returning False (or raising) stops the refinement: the best iterate so far is judged at full
/// resolution as usual and the status is "cancelled" (an exception is re-raised after that).
#[pyfunction]
#[pyo3(signature = (gaussians, camera, query_color, init_cam_from_world, *, options=None, query_depth=None,
    keypoints=None, callback=None))]
// Eight inputs of the Python signature (four positional, four keyword-only; the settings are one typed
// `options`), plus `py`: the count is the signature's, not a settings list.
#[allow(clippy::too_many_arguments)]
pub fn refine_pose<'py>(
    py: Python<'py>,
    gaussians: &PyGaussians,
    camera: &PyCamera,
    query_color: &Bound<'py, PyAny>,
    init_cam_from_world: &Bound<'py, PyAny>,
    options: Option<PyRef<'py, PyRefineOptions>>,
    query_depth: Option<&Bound<'py, PyAny>>,
    keypoints: Option<&Bound<'py, PyAny>>,
    callback: Option<Bound<'py, PyAny>>,
) -> PyResult<PyRefineResult> {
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
    let options = options.map_or_else(RefineOptions::default, |o| o.inner);
    let mut callback = Callback::new(callback)?;

    let g = gaussians.inner.clone();
    let result = py
        .detach(|| {
            let query = Query { color: &color, depth: depth.as_deref(), keypoints: keypoints.as_deref() };
            crate::pool::install(|| {
                refine_prepared(&g, gaussians.prepared(), &cam, &init, &query, &options, |r| {
                    callback.call(|| PyIterationRecord { inner: *r })
                })
            })
        })
        .py_err(py)?;
    callback.finish()?;
    Ok(PyRefineResult { inner: result })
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
    let settings =
        RenderSettings { background: check_background(py, background.unwrap_or([0.0; 3]))?, ..Default::default() };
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
