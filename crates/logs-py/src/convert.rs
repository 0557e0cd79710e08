//! Camera and pose conversion at the boundary: the `Camera` class (a validated `logs_core::Camera`) and
//! `cam_from_world` poses to and from numpy `[4, 4]` float64. Every other binding file takes cameras and
//! poses from here; this file depends on nothing else of the crate but `arrays` and `error`, so the binding
//! modules form no import cycle.

use numpy::PyArrayDyn;
use pyo3::prelude::*;

use crate::arrays::{array, to_numpy};
use crate::error::{input_error, IntoPyResult};
use logs_core::{Camera, Pose};

/// A pinhole camera: focal lengths and principal point in pixels, image size. Pixel centres at +0.5.
#[pyclass(name = "Camera", module = "logs._core", frozen)]
#[derive(Clone)]
pub struct PyCamera {
    pub inner: Camera,
}

#[pymethods]
impl PyCamera {
    #[new]
    fn new(py: Python<'_>, fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> PyResult<Self> {
        Ok(Self { inner: Camera::new(fx, fy, cx, cy, width, height).py_err(py)? })
    }

    /// The camera of the image resized by `factor` (0.5 = half size).
    fn scaled(&self, py: Python<'_>, factor: f64) -> PyResult<Self> {
        Ok(Self { inner: self.inner.scaled(factor).py_err(py)? })
    }

    #[getter]
    fn fx(&self) -> f64 {
        self.inner.fx
    }
    #[getter]
    fn fy(&self) -> f64 {
        self.inner.fy
    }
    #[getter]
    fn cx(&self) -> f64 {
        self.inner.cx
    }
    #[getter]
    fn cy(&self) -> f64 {
        self.inner.cy
    }
    #[getter]
    fn width(&self) -> u32 {
        self.inner.width
    }
    #[getter]
    fn height(&self) -> u32 {
        self.inner.height
    }

    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!("Camera(fx={}, fy={}, cx={}, cy={}, width={}, height={})", c.fx, c.fy, c.cx, c.cy, c.width, c.height)
    }
}

/// A `cam_from_world` pose from a [4,4] or [3,4] float64 array (rotation must be orthonormal).
pub fn pose_from_numpy(obj: &Bound<'_, PyAny>) -> PyResult<Pose> {
    let py = obj.py();
    let (data, shape) = array::<f64>(obj, "cam_from_world", "float64", &[None, Some(4)])?;
    if shape[0] != 3 && shape[0] != 4 {
        return Err(input_error(py, format!("cam_from_world must have shape [4, 4] or [3, 4], got {shape:?}")));
    }
    let rows: Vec<[f64; 4]> = data.chunks_exact(4).map(|r| [r[0], r[1], r[2], r[3]]).collect();
    Pose::from_rows(&rows).map_err(|e| input_error(py, format!("cam_from_world: {e}")))
}

/// A pose as a numpy `[4, 4]` float64 array.
pub fn pose_to_numpy<'py>(py: Python<'py>, pose: &Pose) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let m = pose.to_matrix();
    to_numpy(py, (0..16).map(|k| m[(k / 4, k % 4)]).collect(), &[4, 4])
}

/// An f32 setting as the f64 of its shortest decimal form, so Python shows what was written (0.99f32 as 0.99,
/// not 0.9900000095367432); converting it back to f32 gives the same f32.
pub fn decimal(v: f32) -> f64 {
    v.to_string().parse().unwrap_or(v as f64)
}

/// Settings as Python sees them: f32 values through [`decimal`], everything else unchanged.
pub trait Shown {
    type Out;
    fn shown(self) -> Self::Out;
}

impl Shown for f32 {
    type Out = f64;
    fn shown(self) -> f64 {
        decimal(self)
    }
}

impl Shown for [f32; 3] {
    type Out = [f64; 3];
    fn shown(self) -> [f64; 3] {
        self.map(decimal)
    }
}

macro_rules! shown_as_is {
    ($($t:ty),+) => {
        $(impl Shown for $t {
            type Out = $t;
            fn shown(self) -> $t {
                self
            }
        })+
    };
}
shown_as_is!(f64, u64, usize, (f64, f64));
