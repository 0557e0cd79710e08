//! `Gaussians`: a Gaussian map owned by Rust (numpy copies in and out), PLY load/save, and the synthetic room.

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use numpy::PyArrayDyn;
use pyo3::prelude::*;

use crate::arrays::{finite_f32, rows, to_numpy};
use crate::convert::{pose_from_numpy, PyCamera};
use crate::error::{input_error, IntoPyResult};
use logs_core::render::project::Prepared;
use logs_core::Gaussians;

/// A Gaussian map: means [N,3], log_scales [N,3], quats [N,4] (wxyz), raw_opacities [N] (logits),
/// sh [N,K,3] with K = (degree+1)².
#[pyclass(name = "Gaussians", module = "logs._core", frozen)]
pub struct PyGaussians {
    pub inner: Arc<Gaussians>,
    /// The view-independent part of the projection, made on first use by a render or a refinement and kept
    /// for the next ones (the map is immutable): 4-6 ms of every query on a 150k-Gaussian map otherwise.
    prepared: OnceLock<Prepared>,
}

impl PyGaussians {
    pub fn from_gaussians(g: Gaussians) -> Self {
        Self { inner: Arc::new(g), prepared: OnceLock::new() }
    }

    /// [`Prepared`] of the map, made on first use (call without the GIL: it runs on the rayon pool).
    pub fn prepared(&self) -> &Prepared {
        self.prepared.get_or_init(|| Prepared::new(&self.inner))
    }
}

#[pymethods]
impl PyGaussians {
    #[new]
    fn new(
        py: Python<'_>,
        means: &Bound<'_, PyAny>,
        log_scales: &Bound<'_, PyAny>,
        quats: &Bound<'_, PyAny>,
        raw_opacities: &Bound<'_, PyAny>,
        sh: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        let (means, shape) = finite_f32(means, "means", &[None, Some(3)])?;
        let n = shape[0];
        let (log_scales, _) = finite_f32(log_scales, "log_scales", &[Some(n), Some(3)])?;
        let (quats, _) = finite_f32(quats, "quats", &[Some(n), Some(4)])?;
        let (raw_opacities, _) = finite_f32(raw_opacities, "raw_opacities", &[Some(n)])?;
        let (sh, sh_shape) = finite_f32(sh, "sh", &[Some(n), None, Some(3)])?;
        let degree = match sh_shape[1] {
            1 => 0,
            4 => 1,
            9 => 2,
            16 => 3,
            k => return Err(input_error(py, format!("sh must have 1, 4, 9 or 16 coefficients per channel, got {k}"))),
        };
        let g = Gaussians::new(rows(means), rows(log_scales), rows(quats), raw_opacities, sh, degree).py_err(py)?;
        Ok(Self::from_gaussians(g))
    }

    /// Read a map in the reference 3DGS PLY layout.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let g = py.detach(|| logs_core::ply::read_ply(&path)).py_err(py)?;
        Ok(Self::from_gaussians(g))
    }

    /// Write the map in the reference 3DGS PLY layout (atomically).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let g = self.inner.clone();
        py.detach(|| logs_core::ply::write_ply(&path, &g)).py_err(py)
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    fn __repr__(&self) -> String {
        format!("Gaussians(n={}, sh_degree={})", self.inner.len(), self.inner.sh_degree)
    }

    #[getter]
    fn sh_degree(&self) -> usize {
        self.inner.sh_degree
    }

    #[getter]
    fn means<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        to_numpy(py, self.inner.means.as_flattened().to_vec(), &[self.inner.len(), 3])
    }

    #[getter]
    fn log_scales<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        to_numpy(py, self.inner.log_scales.as_flattened().to_vec(), &[self.inner.len(), 3])
    }

    #[getter]
    fn quats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        to_numpy(py, self.inner.quats.as_flattened().to_vec(), &[self.inner.len(), 4])
    }

    #[getter]
    fn raw_opacities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        to_numpy(py, self.inner.raw_opacities.clone(), &[self.inner.len()])
    }

    #[getter]
    fn sh<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        to_numpy(py, self.inner.sh.clone(), &[self.inner.len(), self.inner.num_sh_coeffs(), 3])
    }
}

/// A deterministic textured room (flat, mostly opaque Gaussians on the walls of a box) as seen by `camera`
/// at `cam_from_world` [4,4]: the built-in scene of the demo, tests and benchmarks.
#[pyfunction]
#[pyo3(signature = (count, sh_degree, camera, cam_from_world, seed=0))]
pub fn synthetic_room(
    py: Python<'_>,
    count: usize,
    sh_degree: usize,
    camera: &PyCamera,
    cam_from_world: &Bound<'_, PyAny>,
    seed: u64,
) -> PyResult<PyGaussians> {
    synthetic_scene(py, logs_core::synthetic::room_scene, seed, count, sh_degree, camera, cam_from_world)
}

/// The fixed-seed scene of the speed benchmarks (`logs_core::synthetic::frustum_scene`): `count` random
/// Gaussians filling the view frustum of `camera` at `cam_from_world` [4,4] between depths 2 and 6.
#[pyfunction]
#[pyo3(signature = (count, sh_degree, camera, cam_from_world, seed=42))]
pub fn synthetic_frustum(
    py: Python<'_>,
    count: usize,
    sh_degree: usize,
    camera: &PyCamera,
    cam_from_world: &Bound<'_, PyAny>,
    seed: u64,
) -> PyResult<PyGaussians> {
    synthetic_scene(py, logs_core::synthetic::frustum_scene, seed, count, sh_degree, camera, cam_from_world)
}

/// One of the core's synthetic scenes (`build`), its degree checked and the pose converted, GIL released.
fn synthetic_scene(
    py: Python<'_>,
    build: fn(u64, usize, usize, &logs_core::Camera, &logs_core::Pose) -> Gaussians,
    seed: u64,
    count: usize,
    sh_degree: usize,
    camera: &PyCamera,
    cam_from_world: &Bound<'_, PyAny>,
) -> PyResult<PyGaussians> {
    if sh_degree > 3 {
        return Err(input_error(py, format!("sh_degree must be 0..=3, got {sh_degree}")));
    }
    let pose = pose_from_numpy(cam_from_world)?;
    let cam = camera.inner;
    let g = py.detach(|| build(seed, count, sh_degree, &cam, &pose));
    Ok(PyGaussians::from_gaussians(g))
}
