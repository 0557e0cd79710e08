//! [`color_loss`]: `w_l1·L1 + w_ssim·D-SSIM` (3DGS weights 0.8 / 0.2 by default), both terms' gradients
//! summed into one cotangent.

use super::*;
use crate::Result;

/// Weights of [`color_loss`]; the default is the 3DGS `0.8·L1 + 0.2·D-SSIM` (`lambda_dssim = 0.2`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorWeights {
    pub l1: f64,
    pub dssim: f64,
}

impl Default for ColorWeights {
    fn default() -> Self {
        Self { l1: 0.8, dssim: 0.2 }
    }
}

/// The parts of [`color_loss`]: `total = weights.l1·l1 + weights.dssim·dssim`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorLoss {
    pub l1: f64,
    pub dssim: f64,
    pub total: f64,
}

/// `weights.l1·L1 + weights.dssim·D-SSIM` of the rendered colour against the target, both averaged as in
/// [`l1`] and [`dssim`] (same mask); the gradient is that of `total`.
pub fn color_loss<T: Real>(
    workspace: &mut SsimWorkspace<T>,
    dims: Dims,
    rendered: &[T],
    target: &[T],
    mask: Option<&[bool]>,
    weights: ColorWeights,
    grad: Grad<'_, T>,
) -> Result<ColorLoss> {
    check_color(&dims, rendered, target, mask)?;
    let mut sink = grad.into_sink(&dims, dims.num_values())?;
    let l1 = l1_impl(&dims, rendered, target, mask, sink.reborrow(T::from_f64(weights.l1), false));
    let dssim = dssim_impl(workspace, &dims, rendered, target, mask, sink.reborrow(T::from_f64(weights.dssim), true));
    Ok(ColorLoss { l1, dssim, total: weights.l1 * l1 + weights.dssim * dssim })
}

// ---------------------------------------------------------------------------------------------------------
// Depth losses
// ---------------------------------------------------------------------------------------------------------
