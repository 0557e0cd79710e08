//! What a refinement reports: how it ended ([`Status`]), one [`IterationRecord`] per step tried (also the
//! event a progress observer receives) and the [`RefineResult`].
//!
//! # Contract
//! - `history` holds every step tried, in order, over all pyramid levels; `iterations == history.len()`.
//! - The pose is `cam_from_world`; the covariance is over the tangent `[ρ; φ]` of the crate convention.

use nalgebra::Matrix6;

use crate::se3::Pose;

/// How the optimisation ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// A stopping rule of the optimiser fired at full resolution.
    Converged,
    /// The iteration budget of the full-resolution level ran out.
    MaxIterations,
    /// No pixel survived the mask at the initial pose: nothing was refined.
    EmptyMask,
    /// The observer of [`super::refine_observed`] stopped the refinement.
    Cancelled,
}

impl Status {
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Converged => "converged",
            Status::MaxIterations => "max_iterations",
            Status::EmptyMask => "empty_mask",
            Status::Cancelled => "cancelled",
        }
    }
}

/// One step tried.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IterationRecord {
    /// Pyramid level (0 = full resolution).
    pub level: usize,
    /// Cost of the iterate the step started from (on the level's mask).
    pub cost: f64,
    /// `‖Δ_pose‖` of the step (tangent units).
    pub step_norm: f64,
    /// Whether the step was taken (Adam takes every step).
    pub accepted: bool,
    /// Levenberg–Marquardt's `μ` for the step (Adam: the learning rate).
    pub damping: f64,
}

/// What [`refine`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct RefineResult {
    /// The refined pose, or the initial one when not `accepted`.
    pub cam_from_world: Pose,
    pub a: f64,
    pub b: f64,
    pub accepted: bool,
    pub status: Status,
    /// Steps tried over all levels (`history.len()`).
    pub iterations: usize,
    /// Costs of the initial and the returned pose at full resolution on the common mask (NaN for an empty mask).
    pub initial_cost: f64,
    pub final_cost: f64,
    /// Pixels of the common full-resolution mask.
    pub mask_pixels: usize,
    /// Gauss-Newton: the 6×6 pose covariance `[ρ; φ]` of the returned pose (see the module contract).
    pub covariance: Option<Matrix6<f64>>,
    pub history: Vec<IterationRecord>,
    /// Wall time of the call.
    pub seconds: f64,
}
