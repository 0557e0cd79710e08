//! `DepthViews` and `IcpResult`: the mapping views' sampled depth held once in the core, and the point-to-plane
//! ICP of `logs_core::icp` against them (`logs.depth_icp` builds one per map and aligns each query with it).

use numpy::PyArrayDyn;
use pyo3::prelude::*;

use crate::arrays::{array, finite_f32, rows};
use crate::convert::{pose_from_numpy, pose_to_numpy, PyCamera};
use crate::error::{input_error, IntoPyResult};
use crate::pool;
use logs_core::icp::{align, DepthView, IcpOptions, IcpResult, IcpStatus};
use nalgebra::Vector3;

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyDepthViews>()?;
    m.add_class::<PyIcpResult>()?;
    Ok(())
}

/// Mapping views' depth [h,w] (float32 metres, 0 = none) and unit normals [h,w,3] (float32, camera frame) at
/// every `stride`-th pixel (`stride·i + stride // 2`) of their colour images, with those images' cameras and
/// the views' `cam_from_world` [4,4].
#[pyclass(name = "DepthViews", module = "logs._core", frozen)]
pub struct PyDepthViews {
    views: Vec<DepthView>,
}

#[pymethods]
impl PyDepthViews {
    #[new]
    fn new(
        py: Python<'_>,
        depths: Vec<Bound<'_, PyAny>>,
        normals: Vec<Bound<'_, PyAny>>,
        cameras: Vec<Bound<'_, PyCamera>>,
        poses: Vec<Bound<'_, PyAny>>,
        stride: u32,
    ) -> PyResult<Self> {
        let n = depths.len();
        if normals.len() != n || cameras.len() != n || poses.len() != n {
            return Err(input_error(
                py,
                format!(
                    "{n} depths, {} normals, {} cameras and {} poses given; need one of each per view",
                    normals.len(),
                    cameras.len(),
                    poses.len()
                ),
            ));
        }
        let mut views = Vec::with_capacity(n);
        for v in 0..n {
            let (depth, shape) = finite_f32(&depths[v], &format!("depth {v}"), &[None, None])?;
            let (normal, _) =
                finite_f32(&normals[v], &format!("normals {v}"), &[Some(shape[0]), Some(shape[1]), Some(3)])?;
            let pose = pose_from_numpy(&poses[v])?;
            let view =
                DepthView::new(pose, cameras[v].get().inner, stride, shape[0], shape[1], depth, rows::<3>(normal))
                    .map_err(|e| input_error(py, format!("view {v}: {e}")))?;
            views.push(view);
        }
        Ok(Self { views })
    }

    fn __len__(&self) -> usize {
        self.views.len()
    }

    /// ICP of `points` [N,3] (float64, the query's camera frame) from `cam_from_world` [4,4]; see
    /// `logs_core::icp` for what the settings mean.
    #[pyo3(signature = (
        points, cam_from_world, *, views, gates, iterations_per_gate, min_correspondences, huber,
        converged_translation, converged_rotation
    ))]
    #[allow(clippy::too_many_arguments)]
    fn align(
        &self,
        py: Python<'_>,
        points: &Bound<'_, PyAny>,
        cam_from_world: &Bound<'_, PyAny>,
        views: usize,
        gates: Vec<f64>,
        iterations_per_gate: usize,
        min_correspondences: usize,
        huber: f64,
        converged_translation: f64,
        converged_rotation: f64,
    ) -> PyResult<PyIcpResult> {
        let (flat, _) = array::<f64>(points, "points", "float64", &[None, Some(3)])?;
        let points: Vec<Vector3<f64>> = flat.chunks_exact(3).map(|p| Vector3::new(p[0], p[1], p[2])).collect();
        let pose = pose_from_numpy(cam_from_world)?;
        let options = IcpOptions {
            views,
            gates,
            iterations_per_gate,
            min_correspondences,
            huber,
            converged_translation,
            converged_rotation,
        };
        let result = py.detach(|| pool::install(|| align(&self.views, &points, &pose, &options))).py_err(py)?;
        Ok(PyIcpResult { inner: result })
    }
}

/// What `DepthViews.align` found.
#[pyclass(name = "IcpResult", module = "logs._core", frozen)]
pub struct PyIcpResult {
    inner: IcpResult,
}

#[pymethods]
impl PyIcpResult {
    /// "aligned", "too_little_overlap" or "too_few_correspondences".
    #[getter]
    fn status(&self) -> &'static str {
        match self.inner.status {
            IcpStatus::Aligned => "aligned",
            IcpStatus::TooLittleOverlap => "too_little_overlap",
            IcpStatus::TooFewCorrespondences { .. } => "too_few_correspondences",
        }
    }

    /// With "too_few_correspondences": how many the iteration found, and within which gate.
    #[getter]
    fn found(&self) -> Option<usize> {
        match self.inner.status {
            IcpStatus::TooFewCorrespondences { found, .. } => Some(found),
            _ => None,
        }
    }

    #[getter]
    fn gate(&self) -> Option<f64> {
        match self.inner.status {
            IcpStatus::TooFewCorrespondences { gate, .. } => Some(gate),
            _ => None,
        }
    }

    /// [4,4] float64: the aligned pose, or the start pose when not aligned.
    #[getter]
    fn cam_from_world<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        pose_to_numpy(py, &self.inner.cam_from_world)
    }

    /// Indices of the views used, most overlap first.
    #[getter]
    fn views(&self) -> Vec<usize> {
        self.inner.views.clone()
    }

    #[getter]
    fn iterations(&self) -> usize {
        self.inner.iterations
    }

    #[getter]
    fn correspondences(&self) -> usize {
        self.inner.correspondences
    }

    #[getter]
    fn rms_residual(&self) -> f64 {
        self.inner.rms_residual
    }
}
