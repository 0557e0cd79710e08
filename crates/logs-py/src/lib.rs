//! `logs._core`: the thin PyO3 layer over `logs-core`. numpy in and out (copied, validated), core errors
//! mapped onto the exception classes of `logs.errors`, the GIL released around all numeric work. Options and
//! results cross as typed classes backed by the core's types (defaults are the core's), never string-keyed
//! dicts; `python/logs/_core.pyi` describes the module and `mypy.stubtest` holds it to the build.
//!
//! Files, each using only files before it here (no import cycles): `arrays`, `error` (numpy, exceptions);
//! `convert` (`Camera`, poses); `pool` (threads); `gaussians`; `render`; `refine` (with the progress
//! `Callback` that `train` shares); `train`; `mvs`; `icp`.

use pyo3::prelude::*;

mod arrays;
mod convert;
mod error;
mod gaussians;
mod icp;
mod mvs;
mod pool;
mod refine;
mod render;
mod train;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<gaussians::PyGaussians>()?;
    m.add_class::<convert::PyCamera>()?;
    m.add_class::<render::PyRenderResult>()?;
    m.add_function(wrap_pyfunction!(render::render, m)?)?;
    m.add_function(wrap_pyfunction!(pool::num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(pool::set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(gaussians::synthetic_frustum, m)?)?;
    m.add_function(wrap_pyfunction!(gaussians::synthetic_room, m)?)?;
    train::register(m)?;
    refine::register(m)?;
    mvs::register(m)?;
    icp::register(m)?;
    Ok(())
}
