//! The thread pool the core runs on: rayon's global pool (`RAYON_NUM_THREADS` at import, else one thread per
//! core) unless `set_num_threads(n)` installed a pool of `n` threads. Every binding runs its numeric work
//! through [`install`], so the setting covers rendering, gradients, refinement and training alike. Results do
//! not depend on the thread count (a core convention), only the speed does.

use std::sync::{Arc, RwLock};

use pyo3::prelude::*;

use crate::error::input_error;

static POOL: RwLock<Option<Arc<rayon::ThreadPool>>> = RwLock::new(None);

fn current() -> Option<Arc<rayon::ThreadPool>> {
    POOL.read().unwrap_or_else(|e| e.into_inner()).clone()
}

/// Run `f` on the configured pool (the caller has released the GIL).
pub fn install<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    match current() {
        Some(pool) => pool.install(f),
        None => f(),
    }
}

/// Number of threads the core uses: the pool set by `set_num_threads`, else rayon's global pool (set
/// RAYON_NUM_THREADS before import to change that one).
#[pyfunction]
pub fn num_threads() -> usize {
    current().map_or_else(rayon::current_num_threads, |p| p.current_num_threads())
}

/// Run the core on `threads` threads from now on (a pool of its own); `None` returns to the global pool.
/// Returns the previous setting (`None`: the global pool), so a caller can restore it.
#[pyfunction]
#[pyo3(signature = (threads))]
pub fn set_num_threads(py: Python<'_>, threads: Option<usize>) -> PyResult<Option<usize>> {
    let pool = match threads {
        None => None,
        Some(0) => return Err(input_error(py, "the thread count must be at least 1, got 0".to_string())),
        Some(n) => Some(Arc::new(
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .thread_name(|k| format!("logs-core-{k}"))
                .build()
                .map_err(|e| input_error(py, format!("cannot start {n} threads: {e}")))?,
        )),
    };
    let previous = std::mem::replace(&mut *POOL.write().unwrap_or_else(|e| e.into_inner()), pool);
    Ok(previous.map(|p| p.current_num_threads()))
}
