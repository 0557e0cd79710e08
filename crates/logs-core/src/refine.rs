//! Photometric pose refinement by analysis-by-synthesis (METHOD.md §2.4): from an initial `cam_from_world`,
//! minimise over the pose `T ∈ SE(3)` and an affine brightness `(a, b)`
//!
//! `F(T, a, b) = (1/|M|) Σ_{p ∈ M} [ Σ_ch ρ_c(e^a·C_ch(p) + b − C̄_ch(p)) + λgeo·ρ_d(D(p) − D̄(p)) ]`
//!
//! # Contract
//! - `C` is the rendered colour, `C̄` the query `[H, W, 3]` (same units, `[0, 1]`); `a`, `b` are scalars shared
//!   by the three channels (the paper's `e^a·C + b`). The depth term is present only where the query has a
//!   depth (finite and > 0; pass `None` for an RGB query); λgeo = 0.01 by default.
//! - Rendered depth: `D = Σ zαT / O`, the raw depth **normalised by the occupancy** `O = 1 − T_final`. The
//!   renderer's raw `Σ zαT` (METHOD §3, not normalised) is short of the surface depth by the factor `O`; with
//!   the `O > 0.99` mask the two differ by less than 1 %, but 1 % of 3 m is 3 cm — more than the accuracy the
//!   refinement is after — and the normalised depth is what a depth sensor measures. Its Jacobian follows from
//!   those of the raw depth and the occupancy: `dD = (dΣzαT − D·dO)/O`.
//! - `ρ` ([`Loss`]): `L1`, `|r|` (the paper), or `Huber{k}` scaled to match L1 in the tails,
//!   `r²/(2k)` for `|r| ≤ k` and `|r| − k/2` beyond (separate `k` for colour and depth). Costs are per masked
//!   pixel (divided by `|M|`), so costs at different resolutions are comparable.
//! - The mask `M = (M_grad ∪ M_fea) ∩ M_occ` ([`crate::mask`]). `M_grad ∪ M_fea` is computed once per pyramid
//!   level from that level's query; `M_occ` from the render at the pose each level **starts** from, and then
//!   held fixed for the level: the objective of a level is one fixed function, so costs of its iterates are
//!   comparable (best-iterate tracking, the Levenberg–Marquardt gain ratio and the step acceptance need that),
//!   while a recomputed mask would change the function under the optimiser. Pixels that lose occupancy during a
//!   level keep their (now background-coloured) residual, which the robust loss caps.
//! - Pose updates are on the left, in the camera frame: `T ← Exp(δ)·T`, `δ = [ρ; φ]` (the crate convention).
//!
//! # Optimisers ([`Optimizer`])
//! - `Adam`, as the authors' code: the tangent `δ` and `(a, b)` are Adam parameters with one learning rate
//!   (1e-3), the gradient is [`crate::grad::backward_pose`] of `F` at `δ = 0` (plus the analytic `∂F/∂a`,
//!   `∂F/∂b`), each step applies `T ← Exp(δ)·T` and resets `δ` to 0 while the moments are kept (PyTorch Adam
//!   with bias correction, β = (0.9, 0.999), ε = 1e-8), at most 50 iterations, stopping when the norm of the
//!   applied pose step `‖δ‖` falls below 1e-4. Moments restart at each pyramid level (gradient scales differ).
//! - `GaussNewton`: Levenberg–Marquardt on the 8 parameters `(δ, a, b)` with the per-pixel Jacobians of
//!   [`crate::jacobian`]: robust weights by IRLS (`w = ρ'(r)/r`; for L1, `1/max(|r|, 1e-4)`), normal
//!   equations `H = Σ w JᵀJ`, `g = Σ w Jᵀr` in f64, reduced per tile and the tiles summed in tile order (the
//!   result does not depend on the thread count); the step solves `(H + μ·diag H)Δ = −g` (Cholesky), is taken
//!   when the actual decrease is positive, and `μ` follows the gain ratio `ϱ = ΔF / (−gᵀΔ − ½ΔᵀHΔ)` (Nielsen:
//!   `μ ← μ·max(1/3, 1 − (2ϱ−1)³)` on success, `μ ← μ·ν, ν ← 2ν` on failure). Stops when `‖Δ_pose‖` falls below
//!   `min_step`, the relative decrease below `min_relative_decrease`, after `max_rejections` failed steps in a
//!   row, or at `max_iterations` (per level).
//! - Both: an optional coarse-to-fine pyramid (level `l` renders at `camera.scaled(2^−l)` against the query
//!   area-averaged to that size; keypoints and the `M_fea` radius scale along), best-iterate tracking (each
//!   level continues from, and the result is, the lowest-cost iterate evaluated), and accept/reject: at full
//!   resolution the initial `(T₀, 0, 0)` and the refined `(T, a, b)` are compared on one common mask
//!   `(M_grad ∪ M_fea) ∩ M_occ(T₀) ∩ M_occ(T)`, which must keep at least half of the initial mask; the refined
//!   pose is returned (`accepted`) only when its cost there
//!   is lower, otherwise the initial pose with `a = b = 0`. `initial_cost` / `final_cost` are those two costs.
//!   A coarse level is a biased objective when the map's Gaussians are much smaller than its pixels (rendering
//!   a tiny Gaussian at low resolution, with the 0.3 px² dilation, is not the box filter of rendering it at full
//!   resolution): its optimum can lie a little off the full-resolution one. The full-resolution level
//!   therefore starts from the better (on the common mask) of the coarse result and the initial pose, and the
//!   default pyramid has 2 levels (half resolution, then full).
//! - Gauss-Newton also returns the 6×6 pose covariance at the returned pose: `σ²·[H⁻¹]_pose`, the pose block of
//!   the inverse of the full 8×8 `H = Σ w JᵀJ` (unnormalised sums, so `(a, b)` are marginalised, not held fixed),
//!   with `σ² = Σ w r² / (m − n)`, `m` the number of residuals (3 per masked pixel plus the depth residuals), `n`
//!   the number of parameters (8, or 6 without brightness). It treats residuals as independent; neighbouring
//!   pixels are correlated (the map's blur, the camera's), so it is optimistic by roughly the number of pixels
//!   per independent sample — use it to compare queries and directions, not as calibrated absolute variance.
//! - An empty mask (at full resolution, at the initial pose) returns the initial pose with
//!   [`Status::EmptyMask`] and no iteration.

use std::time::Instant;

use nalgebra::{Matrix6, SMatrix, SVector, Vector6};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::grad::{backward_pose, ImageCotangents};
use crate::jacobian::for_each_tile;
use crate::mask::{selection_mask, MaskOptions};
use crate::render::project::TILE;
use crate::render::{render, Images, RenderSettings, RenderState};
use crate::se3::{exp, Pose};
use crate::{input_error, Result};

type Matrix8 = SMatrix<f64, 8, 8>;
type Vector8 = SVector<f64, 8>;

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
        Self { initial_damping: 1e-4, min_step: 1e-6, min_relative_decrease: 1e-4, max_rejections: 4 }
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
            loss: Loss::Huber { color: 0.1, depth: 0.1 },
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

    fn validate(&self) -> Result<()> {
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

/// How the optimisation ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// A stopping rule of the optimiser fired at full resolution.
    Converged,
    /// The iteration budget of the full-resolution level ran out.
    MaxIterations,
    /// No pixel survived the mask at the initial pose: nothing was refined.
    EmptyMask,
}

impl Status {
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Converged => "converged",
            Status::MaxIterations => "max_iterations",
            Status::EmptyMask => "empty_mask",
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
    /// Gauss-Newton: the 6×6 pose covariance `[ρ; φ]` at the returned pose (see the module contract).
    pub covariance: Option<Matrix6<f64>>,
    pub history: Vec<IterationRecord>,
    /// Wall time of the call.
    pub seconds: f64,
}

/// Area-weighted resampling of `[h, w, channels]` to `[out_h, out_w, channels]`: each output pixel is the mean
/// of the input area it covers (an exact box filter for integer factors; for other ratios partial pixels count
/// by their covered fraction). Meant for shrinking.
pub fn downsample_area(
    image: &[f32],
    width: usize,
    height: usize,
    channels: usize,
    out_width: usize,
    out_height: usize,
) -> Vec<f32> {
    assert_eq!(image.len(), width * height * channels, "image size");
    let weights = |n_in: usize, n_out: usize| -> Vec<Vec<(usize, f64)>> {
        let scale = n_in as f64 / n_out as f64;
        (0..n_out)
            .map(|i| {
                let (lo, hi) = (i as f64 * scale, (i + 1) as f64 * scale);
                let (s0, s1) = (lo.floor() as usize, (hi.ceil() as usize).min(n_in));
                (s0..s1)
                    .filter_map(|s| {
                        let overlap = hi.min(s as f64 + 1.0) - lo.max(s as f64);
                        (overlap > 1e-12).then_some((s, overlap / scale))
                    })
                    .collect()
            })
            .collect()
    };
    let (wx, wy) = (weights(width, out_width), weights(height, out_height));
    // Horizontal pass (f64), then vertical.
    let mut tmp = vec![0.0f64; height * out_width * channels];
    tmp.par_chunks_mut(out_width * channels).enumerate().for_each(|(r, row)| {
        for (i, taps) in wx.iter().enumerate() {
            for &(s, w) in taps {
                for ch in 0..channels {
                    row[i * channels + ch] += w * image[(r * width + s) * channels + ch] as f64;
                }
            }
        }
    });
    let mut out = vec![0.0f32; out_height * out_width * channels];
    out.par_chunks_mut(out_width * channels).enumerate().for_each(|(r, row)| {
        let mut acc = vec![0.0f64; out_width * channels];
        for &(s, w) in &wy[r] {
            for (a, t) in acc.iter_mut().zip(&tmp[s * out_width * channels..(s + 1) * out_width * channels]) {
                *a += w * t;
            }
        }
        for (o, a) in row.iter_mut().zip(&acc) {
            *o = *a as f32;
        }
    });
    out
}

/// [`downsample_area`] of a depth map `[h, w]` over its valid pixels (finite, > 0): an output pixel is the mean
/// of the valid depths it covers, or 0 (invalid) when valid pixels cover less than half of it.
pub fn downsample_depth(depth: &[f32], width: usize, height: usize, out_width: usize, out_height: usize) -> Vec<f32> {
    let both: Vec<f32> =
        depth.iter().flat_map(|&d| if d.is_finite() && d > 0.0 { [d, 1.0] } else { [0.0, 0.0] }).collect();
    let small = downsample_area(&both, width, height, 2, out_width, out_height);
    small.chunks_exact(2).map(|v| if v[1] >= 0.5 { v[0] / v[1] } else { 0.0 }).collect()
}

/// One pyramid level: its camera, query and the pose-independent mask `M_grad ∪ M_fea`.
#[derive(Clone, Debug)]
pub struct Level {
    /// 0 = full resolution.
    pub index: usize,
    pub camera: Camera,
    /// `[h, w, 3]`.
    pub color: Vec<f32>,
    /// `[h, w]`, 0 where invalid.
    pub depth: Option<Vec<f32>>,
    /// `[h, w]`.
    pub selection: Vec<bool>,
}

impl Level {
    /// Level `index` of the pyramid of `query` seen by `camera` (full resolution).
    pub fn new(camera: &Camera, query: &Query, index: usize, mask: &MaskOptions) -> Result<Self> {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let cam = if index == 0 { *camera } else { camera.scaled(0.5f64.powi(index as i32))? };
        let (lw, lh) = (cam.width as usize, cam.height as usize);
        let (sx, sy) = (lw as f64 / w as f64, lh as f64 / h as f64);
        let color = if index == 0 { query.color.to_vec() } else { downsample_area(query.color, w, h, 3, lw, lh) };
        let depth = query.depth.map(|d| {
            if index == 0 {
                d.iter().map(|&v| if v.is_finite() && v > 0.0 { v } else { 0.0 }).collect()
            } else {
                downsample_depth(d, w, h, lw, lh)
            }
        });
        let keypoints: Option<Vec<[f64; 2]>> =
            query.keypoints.map(|k| k.iter().map(|p| [p[0] * sx, p[1] * sy]).collect());
        let radius = mask.feature_radius as f64 * 0.5f64.powi(index as i32);
        let radius = if mask.feature_radius == 0 { 0 } else { (radius.round() as u32).max(1) };
        let level_mask = MaskOptions { feature_radius: radius, ..*mask };
        let selection = selection_mask(&color, lw, lh, keypoints.as_deref(), &level_mask)?;
        Ok(Self { index, camera: cam, color, depth, selection })
    }
}

/// A rendered iterate and its cost on an [`Objective`].
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub pose: Pose,
    pub a: f64,
    pub b: f64,
    pub images: Images,
    pub state: RenderState,
    pub cost: f64,
}

/// Unnormalised normal equations at an iterate: `H = Σ w JᵀJ`, `g = Σ w Jᵀr` over the masked residuals
/// (parameters `[ρ; φ; a; b]`), `Σ ρ(r)`, `Σ w r²` and the number of residuals.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalEquations {
    pub h: Matrix8,
    pub g: Vector8,
    pub cost_sum: f64,
    pub weighted_squares: f64,
    pub residuals: usize,
}

/// One level's objective with its fixed mask.
#[derive(Clone, Debug)]
pub struct Objective<'a> {
    pub level: &'a Level,
    /// `[h, w]` the fixed mask `M`.
    pub mask: Vec<bool>,
    /// `|M|`.
    pub count: usize,
    loss: Loss,
    lambda_geo: f64,
    settings: RenderSettings,
    optimize_brightness: bool,
}

/// `ρ(r)`, `ρ'(r)` and the IRLS weight `ρ'(r)/r`.
#[inline]
fn robust(r: f64, huber: Option<f64>) -> (f64, f64, f64) {
    match huber {
        None => {
            let s = if r > 0.0 {
                1.0
            } else if r < 0.0 {
                -1.0
            } else {
                0.0
            };
            (r.abs(), s, 1.0 / r.abs().max(1e-4))
        }
        Some(k) => {
            if r.abs() <= k {
                (r * r / (2.0 * k), r / k, 1.0 / k)
            } else {
                (r.abs() - 0.5 * k, r.signum(), 1.0 / r.abs())
            }
        }
    }
}

/// Per-pixel residual terms shared by the cost, the gradient and the normal equations.
struct PixelTerms {
    ea: f64,
    b: f64,
    huber_c: Option<f64>,
    huber_d: Option<f64>,
    lambda: f64,
}

impl<'a> Objective<'a> {
    /// The objective of `level` with `M = selection ∩ (occupancy > min)`, the occupancy `[h, w]` of the render
    /// the level starts from.
    pub fn new(level: &'a Level, occupancy: &[f32], options: &RefineOptions) -> Result<Self> {
        let mask = crate::mask::with_occupancy(&level.selection, occupancy, options.mask.min_occupancy)?;
        let count = mask.iter().filter(|&&m| m).count();
        Ok(Self {
            level,
            mask,
            count,
            loss: options.loss,
            lambda_geo: options.lambda_geo,
            settings: options.settings,
            optimize_brightness: options.optimize_brightness,
        })
    }

    /// The same objective with another mask (`[h, w]`).
    pub fn with_mask(&self, mask: Vec<bool>) -> Self {
        let count = mask.iter().filter(|&&m| m).count();
        Self { mask, count, ..self.clone() }
    }

    fn terms(&self, a: f64, b: f64) -> PixelTerms {
        let (huber_c, huber_d) = match self.loss {
            Loss::L1 => (None, None),
            Loss::Huber { color, depth } => (Some(color), Some(depth)),
        };
        PixelTerms { ea: a.exp(), b, huber_c, huber_d, lambda: self.lambda_geo }
    }

    /// The query depth at pixel `o` and the normalised rendered depth, when the depth term applies there.
    #[inline]
    fn depth_pair(&self, images: &Images, o: usize) -> Option<(f64, f64)> {
        let qd = self.level.depth.as_ref()?[o];
        let occ = images.occupancy[o] as f64;
        if qd > 0.0 && occ > 1e-6 && self.lambda_geo > 0.0 {
            Some((qd as f64, images.depth[o] as f64 / occ))
        } else {
            None
        }
    }

    /// `F` of rendered images at brightness `(a, b)`.
    pub fn cost(&self, images: &Images, a: f64, b: f64) -> f64 {
        if self.count == 0 {
            return f64::NAN;
        }
        let t = self.terms(a, b);
        let w = self.level.camera.width as usize;
        let rows: Vec<f64> = (0..self.level.camera.height as usize)
            .into_par_iter()
            .map(|r| {
                let mut sum = 0.0;
                for o in r * w..(r + 1) * w {
                    if !self.mask[o] {
                        continue;
                    }
                    for ch in 0..3 {
                        let res = t.ea * images.color[3 * o + ch] as f64 + t.b - self.level.color[3 * o + ch] as f64;
                        sum += robust(res, t.huber_c).0;
                    }
                    if let Some((qd, d)) = self.depth_pair(images, o) {
                        sum += t.lambda * robust(d - qd, t.huber_d).0;
                    }
                }
                sum
            })
            .collect();
        rows.iter().sum::<f64>() / self.count as f64
    }

    /// Render `pose` at this level and evaluate `F`.
    pub fn evaluate(&self, gaussians: &Gaussians, pose: &Pose, a: f64, b: f64) -> Evaluation {
        let (images, state) = render(gaussians, &self.level.camera, pose, &self.settings);
        let cost = self.cost(&images, a, b);
        Evaluation { pose: *pose, a, b, images, state, cost }
    }

    /// `∇F` with respect to `[ρ; φ; a; b]` (the pose part through [`backward_pose`]).
    pub fn gradient(&self, gaussians: &Gaussians, eval: &Evaluation) -> Result<[f64; 8]> {
        let n = self.level.camera.num_pixels();
        let t = self.terms(eval.a, eval.b);
        let inv = 1.0 / self.count.max(1) as f64;
        let mut v_color = vec![0.0f32; 3 * n];
        let has_depth = self.level.depth.is_some() && self.lambda_geo > 0.0;
        let (mut v_depth, mut v_occ) = (vec![0.0f32; n], vec![0.0f32; n]);
        let (mut ga, mut gb) = (0.0f64, 0.0f64);
        for o in 0..n {
            if !self.mask[o] {
                continue;
            }
            for ch in 0..3 {
                let c = eval.images.color[3 * o + ch] as f64;
                let res = t.ea * c + t.b - self.level.color[3 * o + ch] as f64;
                let d = robust(res, t.huber_c).1 * inv;
                v_color[3 * o + ch] = (d * t.ea) as f32;
                ga += d * t.ea * c;
                gb += d;
            }
            if let Some((qd, d)) = self.depth_pair(&eval.images, o) {
                // D = Σzαt / O: ∂D/∂Σzαt = 1/O, ∂D/∂O = −D/O.
                let g = t.lambda * robust(d - qd, t.huber_d).1 * inv;
                let occ = eval.images.occupancy[o] as f64;
                v_depth[o] = (g / occ) as f32;
                v_occ[o] = (-g * d / occ) as f32;
            }
        }
        let cot = ImageCotangents {
            v_color: &v_color,
            v_depth: has_depth.then_some(&v_depth[..]),
            v_occupancy: has_depth.then_some(&v_occ[..]),
        };
        let p = backward_pose(gaussians, &eval.state, &cot)?;
        let (ga, gb) = if self.optimize_brightness { (ga, gb) } else { (0.0, 0.0) };
        Ok([p[0], p[1], p[2], p[3], p[4], p[5], ga, gb])
    }

    /// The normal equations at `eval` from the per-pixel Jacobians (see [`NormalEquations`]).
    pub fn normal_equations(&self, gaussians: &Gaussians, eval: &Evaluation) -> Result<NormalEquations> {
        #[derive(Clone, Copy)]
        struct Sums {
            h: [[f64; 8]; 8],
            g: [f64; 8],
            cost: f64,
            wrr: f64,
            m: usize,
        }
        fn add(s: &mut Sums, j: &[f64; 8], r: f64, w: f64, rho: f64, len: usize) {
            for p in 0..len {
                let wj = w * j[p];
                s.g[p] += wj * r;
                for q in p..len {
                    s.h[p][q] += wj * j[q];
                }
            }
            s.cost += rho;
            s.wrr += w * r * r;
            s.m += 1;
        }
        let t = self.terms(eval.a, eval.b);
        let width = self.level.camera.width as usize;
        let images = &eval.images;
        let brightness = self.optimize_brightness;
        let depth = self.level.depth.is_some() && self.lambda_geo > 0.0;
        let tiles = for_each_tile(gaussians, &eval.state, Some(&self.mask), depth, |tj| {
            let mut s = Sums { h: [[0.0; 8]; 8], g: [0.0; 8], cost: 0.0, wrr: 0.0, m: 0 };
            for r in 0..tj.rows {
                for c in 0..tj.cols {
                    let o = tj.image_index(r, c, width);
                    if !self.mask[o] {
                        continue;
                    }
                    let p = r * TILE as usize + c;
                    for ch in 0..3 {
                        let col = images.color[3 * o + ch] as f64;
                        let res = t.ea * col + t.b - self.level.color[3 * o + ch] as f64;
                        let (rho, _, w) = robust(res, t.huber_c);
                        let d = tj.color(p, ch);
                        let j: [f64; 8] = std::array::from_fn(|k| match k {
                            0..6 => t.ea * d[k] as f64,
                            6 => t.ea * col,
                            _ => 1.0,
                        });
                        add(&mut s, &j, res, w, rho, if brightness { 8 } else { 6 });
                    }
                    if let Some((qd, dn)) = self.depth_pair(images, o) {
                        let res = dn - qd;
                        let (rho, _, w) = robust(res, t.huber_d);
                        let occ = images.occupancy[o] as f64;
                        let (dd, d_occ) = (tj.depth(p), tj.occupancy(p));
                        let j: [f64; 8] =
                            std::array::from_fn(
                                |k| if k < 6 { (dd[k] as f64 - dn * d_occ[k] as f64) / occ } else { 0.0 },
                            );
                        add(&mut s, &j, res, t.lambda * w, t.lambda * rho, 6);
                    }
                }
            }
            s
        })?;
        let mut ne = NormalEquations {
            h: Matrix8::zeros(),
            g: Vector8::zeros(),
            cost_sum: 0.0,
            weighted_squares: 0.0,
            residuals: 0,
        };
        for s in tiles.into_iter().flatten() {
            for p in 0..8 {
                ne.g[p] += s.g[p];
                for q in p..8 {
                    ne.h[(p, q)] += s.h[p][q];
                }
            }
            ne.cost_sum += s.cost;
            ne.weighted_squares += s.wrr;
            ne.residuals += s.m;
        }
        for p in 0..8 {
            for q in 0..p {
                ne.h[(p, q)] = ne.h[(q, p)];
            }
        }
        Ok(ne)
    }
}

/// Solve the damped system `(H + μ·diag H)Δ = −g` over the first `n` parameters (6 or 8); the rest of `Δ` is 0.
/// `diag H` is floored at `1e-12·max diag` so an unconstrained direction does not make the system singular.
pub fn damped_step(h: &Matrix8, g: &Vector8, mu: f64, n: usize) -> Option<Vector8> {
    let max_diag = (0..n).map(|k| h[(k, k)]).fold(0.0f64, f64::max);
    if !(max_diag > 0.0 && max_diag.is_finite()) {
        return None;
    }
    let mut a = Matrix8::identity();
    let mut rhs = Vector8::zeros();
    for p in 0..n {
        rhs[p] = -g[p];
        for q in 0..n {
            a[(p, q)] = h[(p, q)];
        }
        a[(p, p)] += mu * h[(p, p)].max(1e-12 * max_diag);
    }
    let x = a.cholesky()?.solve(&rhs);
    x.iter().all(|v| v.is_finite()).then_some(x)
}

fn tangent(step: &Vector8) -> Vector6<f64> {
    Vector6::from_fn(|k, _| step[k])
}

/// Outcome of one level.
struct LevelRun {
    best: Evaluation,
    converged: bool,
    normal_equations: Option<NormalEquations>,
}

fn run_gauss_newton(
    gaussians: &Gaussians,
    objective: &Objective,
    start: Evaluation,
    options: &RefineOptions,
    history: &mut Vec<IterationRecord>,
) -> Result<LevelRun> {
    let gn = &options.gauss_newton;
    let n = if options.optimize_brightness { 8 } else { 6 };
    let inv = 1.0 / objective.count as f64;
    let mut current = start;
    let mut ne = objective.normal_equations(gaussians, &current)?;
    let (mut mu, mut nu) = (gn.initial_damping, 2.0);
    let mut rejections = 0;
    let mut converged = false;
    for _ in 0..options.max_iterations {
        // Normalised like the cost.
        let (h, g) = (ne.h * inv, ne.g * inv);
        let Some(step) = damped_step(&h, &g, mu, n) else {
            converged = true;
            break;
        };
        let step_norm = tangent(&step).norm();
        let predicted = -(g.dot(&step) + 0.5 * step.dot(&(h * step)));
        let pose = exp(&tangent(&step)).compose(&current.pose);
        let candidate = objective.evaluate(gaussians, &pose, current.a + step[6], current.b + step[7]);
        let decrease = current.cost - candidate.cost;
        let accepted = decrease > 0.0 && candidate.cost.is_finite();
        history.push(IterationRecord {
            level: objective.level.index,
            cost: current.cost,
            step_norm,
            accepted,
            damping: mu,
        });
        if accepted {
            let gain = if predicted > 0.0 { decrease / predicted } else { 0.0 };
            mu *= (1.0 - (2.0 * gain - 1.0).powi(3)).max(1.0 / 3.0);
            nu = 2.0;
            rejections = 0;
            let relative = decrease / current.cost.abs().max(1e-300);
            current = candidate;
            ne = objective.normal_equations(gaussians, &current)?;
            if step_norm < gn.min_step || relative < gn.min_relative_decrease {
                converged = true;
                break;
            }
        } else {
            mu *= nu;
            nu *= 2.0;
            rejections += 1;
            if step_norm < gn.min_step || rejections >= gn.max_rejections {
                converged = true;
                break;
            }
        }
    }
    // Levenberg–Marquardt only takes decreasing steps: the current iterate is the best one.
    Ok(LevelRun { best: current, converged, normal_equations: Some(ne) })
}

fn run_adam(
    gaussians: &Gaussians,
    objective: &Objective,
    start: Evaluation,
    options: &RefineOptions,
    history: &mut Vec<IterationRecord>,
) -> Result<LevelRun> {
    let ad = &options.adam;
    let (mut m, mut v) = ([0.0f64; 8], [0.0f64; 8]);
    let mut current = start;
    let mut best: Option<Evaluation> = None;
    let mut converged = false;
    for t in 1..=options.max_iterations {
        let grad = objective.gradient(gaussians, &current)?;
        let mut step = Vector8::zeros();
        let (c1, c2) = (1.0 - ad.beta1.powi(t as i32), 1.0 - ad.beta2.powi(t as i32));
        for k in 0..8 {
            m[k] = ad.beta1 * m[k] + (1.0 - ad.beta1) * grad[k];
            v[k] = ad.beta2 * v[k] + (1.0 - ad.beta2) * grad[k] * grad[k];
            step[k] = -ad.lr * (m[k] / c1) / ((v[k] / c2).sqrt() + ad.eps);
        }
        if !options.optimize_brightness {
            step[6] = 0.0;
            step[7] = 0.0;
        }
        let step_norm = tangent(&step).norm();
        history.push(IterationRecord {
            level: objective.level.index,
            cost: current.cost,
            step_norm,
            accepted: true,
            damping: ad.lr,
        });
        let pose = exp(&tangent(&step)).compose(&current.pose);
        let next = objective.evaluate(gaussians, &pose, current.a + step[6], current.b + step[7]);
        if best.as_ref().is_none_or(|b| current.cost < b.cost) {
            best = Some(current);
        }
        current = next;
        if step_norm < ad.min_step {
            converged = true;
            break;
        }
    }
    let best = match best {
        Some(b) if b.cost <= current.cost => b,
        _ => current,
    };
    Ok(LevelRun { best, converged, normal_equations: None })
}

/// The pose covariance `σ²·[H⁻¹]_pose` from unnormalised normal equations.
fn covariance(ne: &NormalEquations, n: usize) -> Option<Matrix6<f64>> {
    if ne.residuals <= n {
        return None;
    }
    let sigma2 = ne.weighted_squares / (ne.residuals - n) as f64;
    let inv = if n == 8 {
        ne.h.cholesky()?.inverse()
    } else {
        let mut h6 = Matrix8::identity();
        h6.fixed_view_mut::<6, 6>(0, 0).copy_from(&ne.h.fixed_view::<6, 6>(0, 0));
        h6.cholesky()?.inverse()
    };
    let cov: Matrix6<f64> = inv.fixed_view::<6, 6>(0, 0) * sigma2;
    cov.iter().all(|v| v.is_finite()).then_some(cov)
}

/// `(M_grad ∪ M_fea) ∩ M_occ(T₀)` (the initial full-resolution mask) `∩ M_occ` of another render.
fn common_mask(init_mask: &[bool], occupancy: &[f32], options: &RefineOptions) -> Vec<bool> {
    init_mask.iter().zip(occupancy).map(|(&m, &o)| m && o > options.mask.min_occupancy).collect()
}

/// Refine `init` (`cam_from_world`) against `query` seen by `camera` (see the module contract).
pub fn refine(
    gaussians: &Gaussians,
    camera: &Camera,
    init: &Pose,
    query: &Query,
    options: &RefineOptions,
) -> Result<RefineResult> {
    let started = Instant::now();
    options.validate()?;
    let n_px = camera.num_pixels();
    if query.color.len() != 3 * n_px {
        return Err(input_error!("query colour has {} values, expected {} (H·W·3)", query.color.len(), 3 * n_px));
    }
    if let Some(k) = query.color.iter().position(|v| !v.is_finite()) {
        return Err(input_error!("query colour has a non-finite value at flat index {k}"));
    }
    if let Some(d) = query.depth {
        if d.len() != n_px {
            return Err(input_error!("query depth has {} values, expected {n_px} (H·W)", d.len()));
        }
    }
    let n_params = if options.optimize_brightness { 8 } else { 6 };

    // Full resolution, initial pose: the mask must not be empty.
    let full = Level::new(camera, query, 0, &options.mask)?;
    let (init_images, init_state) = render(gaussians, camera, init, &options.settings);
    let init_objective = Objective::new(&full, &init_images.occupancy, options)?;
    let mut result = RefineResult {
        cam_from_world: *init,
        a: 0.0,
        b: 0.0,
        accepted: false,
        status: Status::EmptyMask,
        iterations: 0,
        initial_cost: f64::NAN,
        final_cost: f64::NAN,
        mask_pixels: 0,
        covariance: None,
        history: vec![],
        seconds: 0.0,
    };
    if init_objective.count == 0 {
        result.seconds = started.elapsed().as_secs_f64();
        return Ok(result);
    }

    let mut history = vec![];
    let (mut pose, mut a, mut b) = (*init, 0.0, 0.0);
    let mut last: Option<LevelRun> = None;
    for index in (0..options.pyramid_levels).rev() {
        let level = if index == 0 { full.clone() } else { Level::new(camera, query, index, &options.mask)? };
        let (mut images, mut state) = if index == 0 && pose == *init {
            (init_images.clone(), init_state.clone())
        } else {
            render(gaussians, &level.camera, &pose, &options.settings)
        };
        if index == 0 && pose != *init {
            // Coarse levels optimise a biased objective (Gaussians much smaller than a coarse pixel render
            // differently from the box-filtered query): start the full resolution from the better of the
            // coarse result and the initial pose, compared on their common mask.
            let judge = init_objective.with_mask(common_mask(&init_objective.mask, &images.occupancy, options));
            if judge.count > 0 && judge.cost(&init_images, 0.0, 0.0) <= judge.cost(&images, a, b) {
                (pose, a, b) = (*init, 0.0, 0.0);
                (images, state) = (init_images.clone(), init_state.clone());
            }
        }
        let objective = Objective::new(&level, &images.occupancy, options)?;
        let cost = objective.cost(&images, a, b);
        let start = Evaluation { pose, a, b, images, state, cost };
        if objective.count == 0 {
            // The coarse levels moved the view off the map: nothing to optimise here; accept/reject decides.
            if index == 0 {
                last = Some(LevelRun { best: start, converged: false, normal_equations: None });
            }
            continue;
        }
        let run = match options.optimizer {
            Optimizer::GaussNewton => run_gauss_newton(gaussians, &objective, start, options, &mut history)?,
            Optimizer::Adam => run_adam(gaussians, &objective, start, options, &mut history)?,
        };
        (pose, a, b) = (run.best.pose, run.best.a, run.best.b);
        last = (index == 0).then_some(run);
    }
    let last = last.expect("the loop ends with level 0");

    // Accept/reject at full resolution on the common mask.
    let judge = init_objective.with_mask(common_mask(&init_objective.mask, &last.best.images.occupancy, options));
    result.mask_pixels = judge.count;
    result.iterations = history.len();
    result.history = history;
    result.status = if last.converged { Status::Converged } else { Status::MaxIterations };
    if judge.count > 0 {
        result.initial_cost = judge.cost(&init_images, 0.0, 0.0);
        result.final_cost = judge.cost(&last.best.images, last.best.a, last.best.b);
        // A pose that kept less than half of the initial mask in view moved off the map: its cost on the few
        // pixels left says nothing, so it is rejected.
        let kept_in_view = 2 * judge.count >= init_objective.count;
        result.accepted = kept_in_view && result.final_cost < result.initial_cost;
    }
    if result.accepted {
        result.cam_from_world = last.best.pose;
        (result.a, result.b) = (last.best.a, last.best.b);
    } else if judge.count > 0 {
        result.final_cost = result.initial_cost;
    }
    if options.optimizer == Optimizer::GaussNewton {
        let ne = if result.accepted {
            last.normal_equations
        } else {
            let start =
                Evaluation { pose: *init, a: 0.0, b: 0.0, images: init_images, state: init_state, cost: f64::NAN };
            Some(init_objective.normal_equations(gaussians, &start)?)
        };
        result.covariance = ne.and_then(|ne| covariance(&ne, n_params));
    }
    result.seconds = started.elapsed().as_secs_f64();
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsample_is_a_box_filter_for_integer_factors_and_keeps_the_mean() {
        let (w, h) = (6, 4);
        let img: Vec<f32> = (0..w * h * 2).map(|k| (k * 37 % 11) as f32).collect();
        let small = downsample_area(&img, w, h, 2, 3, 2);
        for r in 0..2 {
            for c in 0..3 {
                for ch in 0..2 {
                    let mut want = 0.0;
                    for (dr, dc) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        want += img[((2 * r + dr) * w + 2 * c + dc) * 2 + ch] / 4.0;
                    }
                    assert!((small[(r * 3 + c) * 2 + ch] - want).abs() < 1e-5);
                }
            }
        }
        // Fractional ratio (7 → 3, 5 → 2): constants stay constant and the mean is kept.
        let img: Vec<f32> = (0..35).map(|k| (k * 13 % 7) as f32).collect();
        let small = downsample_area(&img, 7, 5, 1, 3, 2);
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        assert!((mean(&small) - mean(&img)).abs() < 1e-4);
        assert!(downsample_area(&[2.5; 35], 7, 5, 1, 3, 2).iter().all(|&v| (v - 2.5).abs() < 1e-6));
    }

    #[test]
    fn depth_downsample_ignores_invalid_pixels() {
        let d = [2.0, 0.0, 4.0, 4.0, 1.0, f32::NAN, 0.0, 0.0];
        // 4×2 → 2×1: left block {2, 0, 1, NaN} has 2 valid of 4 → 1.5; right {4, 4, 0, 0} → 4.
        assert_eq!(downsample_depth(&d, 4, 2, 2, 1), vec![1.5, 4.0]);
        // 4×2 → 1×1 with 4 valid of 8 pixels → mean of valid.
        assert_eq!(downsample_depth(&d, 4, 2, 1, 1), vec![11.0 / 4.0]);
        assert_eq!(downsample_depth(&[0.0, 0.0, 0.0, 3.0], 2, 2, 1, 1), vec![0.0]);
    }

    #[test]
    fn robust_losses_are_consistent() {
        for huber in [None, Some(0.1)] {
            for r in [-0.5, -0.05, 0.02, 0.3] {
                let (rho, d, w) = robust(r, huber);
                let h = 1e-7;
                let fd = (robust(r + h, huber).0 - robust(r - h, huber).0) / (2.0 * h);
                assert!((fd - d).abs() < 1e-6, "{huber:?} {r}: {fd} vs {d}");
                assert!((w * r - d).abs() < 1e-12);
                assert!(rho >= 0.0);
            }
        }
        // Huber matches L1 in the tails up to the constant k/2.
        assert!((robust(2.0, Some(0.1)).0 - (2.0 - 0.05)).abs() < 1e-12);
    }

    #[test]
    fn damped_step_solves_the_system() {
        let mut h = Matrix8::zeros();
        for p in 0..8 {
            for q in 0..8 {
                h[(p, q)] = 1.0 / (1.0 + p as f64 + q as f64) + if p == q { 1.0 } else { 0.0 };
            }
        }
        let g = Vector8::from_fn(|k, _| k as f64 - 3.0);
        let x = damped_step(&h, &g, 0.0, 8).unwrap();
        assert!((h * x + g).norm() < 1e-10);
        let x6 = damped_step(&h, &g, 0.5, 6).unwrap();
        assert_eq!((x6[6], x6[7]), (0.0, 0.0));
        let mut a = h.fixed_view::<6, 6>(0, 0).into_owned();
        for k in 0..6 {
            a[(k, k)] *= 1.5;
        }
        let r = a * x6.fixed_rows::<6>(0) + g.fixed_rows::<6>(0);
        assert!(r.norm() < 1e-10);
        assert!(damped_step(&Matrix8::zeros(), &g, 1.0, 8).is_none());
    }
}
