//! `Camera`, `render` and `RenderResult` (images plus the state its `backward` differentiates).

use std::sync::Arc;

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{IntoPyDict, PyDict};

use crate::arrays::{finite_f32, to_numpy};
use crate::convert::{pose_from_numpy, PyCamera};
use crate::error::{input_error, IntoPyResult};
use crate::gaussians::PyGaussians;
use crate::pool;
use logs_core::grad::{backward, backward_pose, ImageCotangents};
use logs_core::render::{RenderSettings, RenderState};
use logs_core::Gaussians;

/// The images of one render and what its backward pass needs.
#[pyclass(name = "RenderResult", module = "logs._core", frozen)]
pub struct PyRenderResult {
    gaussians: Arc<Gaussians>,
    /// The images as read-only NumPy arrays over the render's own buffers, made once without a copy (reading
    /// the three images of a 640×480 render took 0.65–0.67 ms when each access copied, 0.004 ms now).
    color: Py<PyArrayDyn<f32>>,
    depth: Py<PyArrayDyn<f32>>,
    occupancy: Py<PyArrayDyn<f32>>,
    state: RenderState,
}

/// `data` as a read-only array of `shape`, without a copy: the result's images are shared by every access,
/// so a caller that writes into one must copy it first (NumPy refuses the write otherwise).
fn read_only<'py>(py: Python<'py>, data: Vec<f32>, shape: &[usize]) -> PyResult<Py<PyArrayDyn<f32>>> {
    let array = to_numpy(py, data, shape)?;
    array.call_method("setflags", (), Some(&[("write", false)].into_py_dict(py)?))?;
    Ok(array.unbind())
}

fn optional_image(obj: Option<&Bound<'_, PyAny>>, name: &str, h: usize, w: usize) -> PyResult<Option<Vec<f32>>> {
    obj.filter(|o| !o.is_none()).map(|o| finite_f32(o, name, &[Some(h), Some(w)]).map(|(d, _)| d)).transpose()
}

/// Owned cotangent images: colour, optional depth, optional occupancy.
type Cotangents = (Vec<f32>, Option<Vec<f32>>, Option<Vec<f32>>);

impl PyRenderResult {
    fn cotangents(
        &self,
        v_color: &Bound<'_, PyAny>,
        v_depth: Option<&Bound<'_, PyAny>>,
        v_occupancy: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Cotangents> {
        let (h, w) = (self.state.camera.height as usize, self.state.camera.width as usize);
        let (v_color, _) = finite_f32(v_color, "v_color", &[Some(h), Some(w), Some(3)])?;
        Ok((v_color, optional_image(v_depth, "v_depth", h, w)?, optional_image(v_occupancy, "v_occupancy", h, w)?))
    }
}

#[pymethods]
impl PyRenderResult {
    /// [H, W, 3] float32 colour (with the background added by the final transmittance). Like `depth` and
    /// `occupancy`, a read-only array that every access shares: copy it to write into it.
    #[getter]
    fn color<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        self.color.bind(py).clone()
    }

    /// [H, W] float32 Σ z·α·T (not normalised by the occupancy).
    #[getter]
    fn depth<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        self.depth.bind(py).clone()
    }

    /// [H, W] float32 1 − T_final.
    #[getter]
    fn occupancy<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        self.occupancy.bind(py).clone()
    }

    /// Number of (tile, Gaussian) pairs composited: a measure of the render's cost.
    #[getter]
    fn num_intersections(&self) -> usize {
        self.state.bins.ids.len()
    }

    /// Gradients of `Σ v_color·color + Σ v_depth·depth + Σ v_occupancy·occupancy`: a dict with
    /// `v_means` [N,3], `v_log_scales` [N,3], `v_quats` [N,4], `v_raw_opacities` [N], `v_sh` [N,K,3] (float32)
    /// and `v_pose` [6] (float64, tangent [ρ; φ] of `cam_from_world ← Exp(δ)·cam_from_world`).
    #[pyo3(signature = (v_color, v_depth=None, v_occupancy=None))]
    fn backward<'py>(
        &self,
        py: Python<'py>,
        v_color: &Bound<'py, PyAny>,
        v_depth: Option<&Bound<'py, PyAny>>,
        v_occupancy: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (vc, vd, vo) = self.cotangents(v_color, v_depth, v_occupancy)?;
        let (grads, v_pose) = py
            .detach(|| {
                let cot = ImageCotangents { v_color: &vc, v_depth: vd.as_deref(), v_occupancy: vo.as_deref() };
                pool::install(|| backward(&self.gaussians, &self.state, &cot))
            })
            .py_err(py)?;
        let n = self.gaussians.len();
        let out = PyDict::new(py);
        out.set_item("v_means", to_numpy(py, grads.v_means.as_flattened().to_vec(), &[n, 3])?)?;
        out.set_item("v_log_scales", to_numpy(py, grads.v_log_scales.as_flattened().to_vec(), &[n, 3])?)?;
        out.set_item("v_quats", to_numpy(py, grads.v_quats.as_flattened().to_vec(), &[n, 4])?)?;
        out.set_item("v_raw_opacities", to_numpy(py, grads.v_raw_opacities, &[n])?)?;
        out.set_item("v_sh", to_numpy(py, grads.v_sh, &[n, self.gaussians.num_sh_coeffs(), 3])?)?;
        out.set_item("v_pose", to_numpy(py, v_pose.to_vec(), &[6])?)?;
        Ok(out)
    }

    /// The pose gradient [6] (float64, [ρ; φ]) alone, skipping every per-Gaussian parameter gradient.
    #[pyo3(signature = (v_color, v_depth=None, v_occupancy=None))]
    fn backward_pose<'py>(
        &self,
        py: Python<'py>,
        v_color: &Bound<'py, PyAny>,
        v_depth: Option<&Bound<'py, PyAny>>,
        v_occupancy: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (vc, vd, vo) = self.cotangents(v_color, v_depth, v_occupancy)?;
        let v_pose = py
            .detach(|| {
                let cot = ImageCotangents { v_color: &vc, v_depth: vd.as_deref(), v_occupancy: vo.as_deref() };
                pool::install(|| backward_pose(&self.gaussians, &self.state, &cot))
            })
            .py_err(py)?;
        to_numpy(py, v_pose.to_vec(), &[6])
    }
}

/// Render `gaussians` seen by `camera` at `cam_from_world` [4,4] (float64, world → camera, OpenCV axes).
#[pyfunction]
#[pyo3(signature = (gaussians, camera, cam_from_world, background=None, near=0.01, far=1e10))]
pub fn render(
    py: Python<'_>,
    gaussians: &PyGaussians,
    camera: &PyCamera,
    cam_from_world: &Bound<'_, PyAny>,
    background: Option<[f32; 3]>,
    near: f32,
    far: f32,
) -> PyResult<PyRenderResult> {
    let pose = pose_from_numpy(cam_from_world)?;
    let background = background.unwrap_or([0.0; 3]);
    if !(background.iter().all(|b| b.is_finite()) && near.is_finite() && near > 0.0 && far > near) {
        return Err(input_error(
            py,
            format!("need finite background and 0 < near < far, got {background:?}, {near}, {far}"),
        ));
    }
    let settings = RenderSettings { background, near, far, ..Default::default() };
    let g = gaussians.inner.clone();
    let cam = camera.inner;
    // Through the map's prepared projection (the same images and state, bit for bit): 1.2–1.5 ms of every
    // render of a 100k-Gaussian map.
    let (images, state) = py.detach(|| {
        pool::install(|| logs_core::render::render_prepared(&g, gaussians.prepared(), &cam, &pose, &settings, None))
    });
    let (h, w) = (cam.height as usize, cam.width as usize);
    Ok(PyRenderResult {
        gaussians: g,
        color: read_only(py, images.color, &[h, w, 3])?,
        depth: read_only(py, images.depth, &[h, w])?,
        occupancy: read_only(py, images.occupancy, &[h, w])?,
        state,
    })
}
