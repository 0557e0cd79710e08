//! What configures a refinement and what it is given: [`RefineOptions`] (optimiser, robust loss, pyramid,
//! mask, the two optimisers' settings) with its two presets, and the [`Query`].
//!
//! # Contract
//! - The presets are the one place the refinement defaults are written: [`RefineOptions::gauss_newton`]
//!   (the default) and [`RefineOptions::adam`] (the authors' refinement). Bindings and tools start from them.
//! - [`RefineOptions::validate`] turns every value a user can get wrong into an [`crate::Error::Input`] naming
//!   the setting; [`super::refine`] calls it before any work.

use crate::mask::MaskOptions;
use crate::render::RenderSettings;
use crate::{input_error, Result};

/// Which optimiser refines the pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Optimizer {
    GaussNewton,
    Adam,
}

/// The robust function `ρ` of the residuals (see the module contract).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Loss {
    L1,
    /// Thresholds for the colour residuals (colour units) and the depth residuals (depth units).
    Huber {
        color: f64,
        depth: f64,
    },
}

impl Loss {
    /// Huber with the default thresholds: 0.1 colour units, 0.1 depth units (the Gauss-Newton preset).
    pub const DEFAULT_HUBER: Loss = Loss::Huber { color: 0.1, depth: 0.1 };
}

/// Adam's settings (the authors' code).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamOptions {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Stop when the applied pose step `‖δ‖` is below this.
    pub min_step: f64,
}

impl Default for AdamOptions {
    fn default() -> Self {
        Self { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, min_step: 1e-4 }
    }
}

/// Levenberg–Marquardt's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaussNewtonOptions {
    /// Initial damping `μ` (relative to `diag H`).
    pub initial_damping: f64,
    /// Stop when the pose step `‖Δ_pose‖` is below this (tangent units: m and rad).
    pub min_step: f64,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub min_relative_decrease: f64,
    /// Stop after this many rejected steps in a row.
    pub max_rejections: usize,
}

impl Default for GaussNewtonOptions {
    fn default() -> Self {
        // Stopping at a 1 mm / 0.06° step or a 0.3 % decrease: on the redkitchen validation queries
        // (scripts/bench_localize.py --depth, frames 10 mod 40) 1.92 -> 1.77 cm / 0.60 -> 0.59° on the 10-frame
        // map and 0.78 / 0.25 unchanged on the 50-frame one, with 9 -> 6 and 8 -> 6 iterations (median; the
        // steps shrink geometrically, each about half the one before, so the last ones polish far below the
        // maps' own error). Before: 1e-4 / 1e-3 (and 1e-6 / 1e-4 before that).
        Self { initial_damping: 1e-4, min_step: 1e-3, min_relative_decrease: 3e-3, max_rejections: 4 }
    }
}

/// Everything that configures [`refine`]; start from [`RefineOptions::gauss_newton`] or
/// [`RefineOptions::adam`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineOptions {
    pub optimizer: Optimizer,
    pub loss: Loss,
    /// Iterations (steps tried) per pyramid level.
    pub max_iterations: usize,
    /// Number of pyramid levels (1 = full resolution only); level `l` is `2^−l` of the full size.
    pub pyramid_levels: usize,
    pub lambda_geo: f64,
    /// Optimise the affine brightness `(a, b)` (else they stay 0).
    pub optimize_brightness: bool,
    pub mask: MaskOptions,
    pub settings: RenderSettings,
    pub adam: AdamOptions,
    pub gauss_newton: GaussNewtonOptions,
}

impl RefineOptions {
    /// Levenberg–Marquardt, Huber (0.1 colour, 0.1 depth units), 2 pyramid levels, 10 iterations per level.
    pub fn gauss_newton() -> Self {
        Self {
            optimizer: Optimizer::GaussNewton,
            loss: Loss::DEFAULT_HUBER,
            max_iterations: 10,
            pyramid_levels: 2,
            lambda_geo: 0.01,
            optimize_brightness: true,
            mask: MaskOptions::default(),
            settings: RenderSettings::default(),
            adam: AdamOptions::default(),
            gauss_newton: GaussNewtonOptions::default(),
        }
    }

    /// The authors' refinement: Adam (lr 1e-3), L1, ≤ 50 iterations, full resolution only.
    pub fn adam() -> Self {
        Self {
            optimizer: Optimizer::Adam,
            loss: Loss::L1,
            max_iterations: 50,
            pyramid_levels: 1,
            ..Self::gauss_newton()
        }
    }

    /// An [`crate::Error::Input`] naming the first setting out of range.
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &str, v: f64| -> Result<()> {
            if !(v.is_finite() && v > 0.0) {
                return Err(input_error!("{name} must be positive and finite, got {v}"));
            }
            Ok(())
        };
        if self.pyramid_levels == 0 || self.pyramid_levels > 8 {
            return Err(input_error!("pyramid_levels must be 1..=8, got {}", self.pyramid_levels));
        }
        if !(self.lambda_geo.is_finite() && self.lambda_geo >= 0.0) {
            return Err(input_error!("lambda_geo must be finite and ≥ 0, got {}", self.lambda_geo));
        }
        if let Loss::Huber { color, depth } = self.loss {
            positive("Huber colour threshold", color)?;
            positive("Huber depth threshold", depth)?;
        }
        if !self.mask.min_occupancy.is_finite() {
            return Err(input_error!("min_occupancy must be finite"));
        }
        match self.optimizer {
            Optimizer::Adam => {
                positive("lr", self.adam.lr)?;
                positive("eps", self.adam.eps)?;
                for (name, beta) in [("beta1", self.adam.beta1), ("beta2", self.adam.beta2)] {
                    if !(0.0..1.0).contains(&beta) {
                        return Err(input_error!("{name} must be in [0, 1), got {beta}"));
                    }
                }
                if self.adam.min_step.is_nan() || self.adam.min_step < 0.0 {
                    return Err(input_error!("min_step must be ≥ 0, got {}", self.adam.min_step));
                }
            }
            Optimizer::GaussNewton => {
                positive("initial_damping", self.gauss_newton.initial_damping)?;
                if !(self.gauss_newton.min_step >= 0.0 && self.gauss_newton.min_relative_decrease >= 0.0) {
                    return Err(input_error!("min_step and min_relative_decrease must be ≥ 0"));
                }
            }
        }
        Ok(())
    }
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self::gauss_newton()
    }
}

/// The query: colour `[H, W, 3]` (in `[0, 1]`, the map's colour units), optional depth `[H, W]` (the map's
/// units; ≤ 0 or non-finite = no depth), optional keypoints `[K]` `(x, y)` pixels for `M_fea`.
#[derive(Clone, Copy, Debug)]
pub struct Query<'a> {
    pub color: &'a [f32],
    pub depth: Option<&'a [f32]>,
    pub keypoints: Option<&'a [[f64; 2]]>,
}
