//! Backward passes: the vector-Jacobian products of [`crate::render`] with respect to the Gaussian parameters
//! and the camera pose. Each stage's backward sits beside the stage it differentiates:
//! [`rasterize`] undoes the compositing, [`project`] the projection.

pub mod project;
pub mod rasterize;

pub use project::GaussianGrads;
pub use rasterize::{ImageCotangents, SplatGrads};

use crate::gaussians::Gaussians;
use crate::render::RenderState;
use crate::{input_error, Result};

fn check_cotangents(state: &RenderState, cot: &ImageCotangents) -> Result<()> {
    let n = state.camera.num_pixels();
    if cot.v_color.len() != 3 * n {
        return Err(input_error!("v_color has {} values, expected {} (H·W·3)", cot.v_color.len(), 3 * n));
    }
    for (name, v) in [("v_depth", cot.v_depth), ("v_occupancy", cot.v_occupancy)] {
        if let Some(v) = v {
            if v.len() != n {
                return Err(input_error!("{name} has {} values, expected {n} (H·W)", v.len()));
            }
        }
    }
    Ok(())
}

/// The render state must come from these Gaussians (same count; the state holds one splat per Gaussian).
pub(crate) fn check_gaussians(gaussians: &Gaussians, state: &RenderState) -> Result<()> {
    if gaussians.len() != state.splats.len() {
        return Err(input_error!(
            "the render state was made from {} Gaussians, not {}",
            state.splats.len(),
            gaussians.len()
        ));
    }
    Ok(())
}

/// Full backward: gradients of every Gaussian parameter array and of the pose (`[ρ; φ]`, f64).
pub fn backward(
    gaussians: &Gaussians,
    state: &RenderState,
    cot: &ImageCotangents,
) -> Result<(GaussianGrads, [f64; 6])> {
    check_gaussians(gaussians, state)?;
    check_cotangents(state, cot)?;
    let sg = rasterize::rasterize_backward(state, cot);
    Ok(project::project_backward(gaussians, state, &sg))
}

/// Pose-only backward: the pose gradient `[ρ; φ]`, skipping per-Gaussian parameter gradients.
pub fn backward_pose(gaussians: &Gaussians, state: &RenderState, cot: &ImageCotangents) -> Result<[f64; 6]> {
    check_gaussians(gaussians, state)?;
    check_cotangents(state, cot)?;
    let sg = rasterize::rasterize_backward(state, cot);
    Ok(project::project_backward_pose(gaussians, state, &sg))
}
