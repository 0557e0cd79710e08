//! Image losses of the mapping stage (METHOD.md §1.3) and their gradients with respect to the rendered image.
//!
//! # Contract
//! - Colour images are row-major `[H, W, C]` flat slices described by [`Dims`]; masks, depth maps and priors
//!   are `[H, W]`. `rendered` is what the rasterizer produced, `target` the reference it is compared with.
//! - Every loss returns its value as f64 and puts `∂L/∂rendered` where its [`Grad`] argument says: nowhere
//!   ([`Grad::Skip`], value only), into a buffer ([`Grad::Set`], overwritten, zeros where the loss does not
//!   depend on the pixel) or added with a weight ([`Grad::Add`]: `buf += w·∂L/∂rendered`, to sum several
//!   weighted losses into one cotangent). Gradients are exact for the value returned (no surrogate), except at
//!   the kinks of `|·|`, where the gradient taken is 0 (PyTorch's choice).
//! - Values are reduced in f64 per image row and the row sums added in row order, so results do not depend
//!   on the number of threads. Work is split over rows with rayon; the per-pixel loops do not allocate
//!   (D-SSIM keeps its maps in a reusable [`SsimWorkspace`]).
//! - Generic over f32 (training) and f64 (finite-difference tests, references) through [`Real`].
//! - Sizes that do not match are an [`crate::Error::Input`], never a panic.
//!
//! # The losses
//! - [`l1`]: `mean |x − y|` over pixels × channels; with a mask, over the masked pixels × channels only.
//! - [`dssim`]: `1 − SSIM` with the 3DGS definition (`utils/loss_utils.py::ssim`): 11×11 Gaussian window,
//!   σ = 1.5, normalised to sum 1; `C1 = 0.01²`, `C2 = 0.03²`; each channel separately; the five local
//!   statistics are 'same'-size blurs with zero padding (what `F.conv2d(padding=5)` does), so near the border
//!   the window weights sum to less than 1, exactly as in the reference; the SSIM map is averaged over all
//!   pixels and channels (with a mask: over the masked pixels × channels; the windows still see the unmasked
//!   neighbours).
//! - [`color_loss`]: `w_l1·L1 + w_ssim·D-SSIM`, 3DGS weights 0.8 / 0.2 by default.
//! - [`depth_l1`]: `mean |D − D̄|` over the pixels where the sensor depth `D̄` is valid (finite and > 0).
//! - [`pearson_depth`]: `1 − corr(D, D̂)` over the pixels where the prior `D̂` is valid (finite and ≠ 0):
//!   invariant to `D̂ ↦ a·D̂ + b` for `a > 0` (and to the same map of `D`).
//!
//! # D-SSIM backward
//! With `μx = G∗x`, `μy = G∗y`, `Sxx = G∗x²`, `Syy = G∗y²`, `Sxy = G∗(xy)` (G the blur),
//! `σx² = Sxx − μx²`, `σy² = Syy − μy²`, `σxy = Sxy − μxμy`, `A1 = 2μxμy + C1`, `A2 = 2σxy + C2`,
//! `B1 = μx² + μy² + C1`, `B2 = σx² + σy² + C2` and `S = A1·A2 / (B1·B2)`, the map `S` depends on `x` only
//! through `μx`, `Sxx`, `Sxy`:
//! `∂S/∂μx = S·(2μy/A1 − 2μx/B1 − 2μy/A2 + 2μx/B2)`, `∂S/∂Sxx = −S/B2`, `∂S/∂Sxy = 2S/A2`.
//! With `d = ∂L/∂S` per pixel the gradient is `Gᵀ∗(d·∂S/∂μx) + 2x·Gᵀ∗(d·∂S/∂Sxx) + y·Gᵀ∗(d·∂S/∂Sxy)`, and
//! `Gᵀ = G` because the kernel is symmetric and the padding is zero. The forward pass is five separable
//! 11-tap blurs (horizontal pass over the products, vertical pass fused with the per-pixel formulas), the
//! backward three more; every kernel works on 16-lane register blocks (enough independent accumulators to
//! hide the add latency with SSE2 and AVX2 alike). Measured on a 640×480×3 f32 image, this 2-core Xeon:
//! forward ≈ 10–14 ms, forward + backward ≈ 19–25 ms on one core, ≈ 10–12 ms on two. No FMA contraction
//! happens (Rust does not fuse `a·b + c`), so results are the same with and without `target-cpu=native`.
//!
//! # Files
//! [`sink`]: the gradient destinations and the shared row reduction; [`l1`]; [`ssim`] (D-SSIM forward and
//! backward); [`color`] (L1 + D-SSIM); [`depth`] (depth L1, Pearson); this file: [`Real`] and [`Dims`].

use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

use crate::{input_error, Result};

mod color;
mod depth;
mod l1;
mod sink;
mod ssim;
#[cfg(test)]
mod tests;

pub use color::*;
pub use depth::*;
pub use l1::*;
pub use sink::*;
pub use ssim::*;

/// The float types the losses run in (f32 and f64).
pub trait Real:
    Copy
    + Send
    + Sync
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + Into<f64>
    + 'static
{
    fn from_f64(x: f64) -> Self;
    fn abs(self) -> Self;
    fn is_finite(self) -> bool;
    /// −1, 0 or 1 (0 at ±0: the subgradient PyTorch takes for `|x|`), branch-free.
    fn sign(self) -> Self;
}

impl Real for f32 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
    #[inline(always)]
    fn sign(self) -> Self {
        ((self > 0.0) as i32 - (self < 0.0) as i32) as f32
    }
}

impl Real for f64 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
    #[inline(always)]
    fn sign(self) -> Self {
        ((self > 0.0) as i32 - (self < 0.0) as i32) as f64
    }
}

/// The shape of a row-major `[H, W, C]` image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
}

impl Dims {
    pub fn new(width: usize, height: usize, channels: usize) -> Self {
        Self { width, height, channels }
    }

    pub fn num_pixels(&self) -> usize {
        self.width * self.height
    }

    /// `H·W·C`, the length of the flat image.
    pub fn num_values(&self) -> usize {
        self.num_pixels() * self.channels
    }

    fn row_len(&self) -> usize {
        self.width * self.channels
    }

    fn check(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 || self.channels == 0 {
            return Err(input_error!("image dimensions must be positive, got {self:?}"));
        }
        Ok(())
    }

    fn check_len(&self, name: &str, len: usize, want: usize) -> Result<()> {
        if len != want {
            return Err(input_error!("{name} has {len} values, expected {want} for an image of {self:?}"));
        }
        Ok(())
    }
}
