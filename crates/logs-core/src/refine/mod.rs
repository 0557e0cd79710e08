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
//! - Gauss-Newton also returns the 6×6 pose covariance of the returned pose: `σ²·[H⁻¹]_pose`, the pose block of
//!   the inverse of the full 8×8 `H = Σ w JᵀJ` (unnormalised sums, so `(a, b)` are marginalised, not held fixed),
//!   with `σ² = Σ w r² / (m − n)`, `m` the number of residuals (3 per masked pixel plus the depth residuals), `n`
//!   the number of parameters (8, or 6 without brightness). It treats residuals as independent; neighbouring
//!   pixels are correlated (the map's blur, the camera's), so it is optimistic by roughly the number of pixels
//!   per independent sample — use it to compare queries and directions, not as calibrated absolute variance.
//!   `σ²` is the returned pose's; `H` that of the full-resolution level's last linearisation point, the
//!   iterate its final step was taken from (a stopping step, ≤ `min_step`, unless the level ran out of
//!   iterations), so that the covariance costs no Jacobian pass beyond the steps'; both are the initial
//!   pose's own when refinement is rejected.
//! - An empty mask (at full resolution, at the initial pose) returns the initial pose with
//!   [`Status::EmptyMask`] and no iteration.
//!
//! # Files
//! - [`options`]: [`RefineOptions`] and its presets, [`Query`]; [`result`]: [`RefineResult`], [`Status`],
//!   [`IterationRecord`]; [`pyramid`]: the levels; [`objective`]: one level's cost, gradient and normal
//!   equations; [`gauss_newton`] and [`adam`]: the two solvers; this file: the driver [`refine`].

mod adam;
mod gauss_newton;
pub mod objective;
pub mod options;
pub mod pyramid;
pub mod result;

use std::ops::ControlFlow;
use std::time::Instant;

use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::render::project::Prepared;
use crate::render::{render_prepared, Images, RenderState};
use crate::se3::Pose;
use crate::{input_error, Result};
use adam::run_adam;
use gauss_newton::{covariance, run_gauss_newton};

pub use crate::image::{downsample_area, downsample_depth};
pub use gauss_newton::damped_step;
pub use objective::{Evaluation, NormalEquations, Objective};
pub use options::{AdamOptions, GaussNewtonOptions, Loss, Optimizer, Query, RefineOptions};
pub use pyramid::Level;
pub use result::{IterationRecord, RefineResult, Status};

/// Outcome of one level.
struct LevelRun {
    best: Evaluation,
    converged: bool,
    normal_equations: Option<NormalEquations>,
}

/// The initial pose's full-resolution render: the state made at the start while it is unused (it is moved out
/// once, to the level that starts there), else the same render made again by `render` (rendering is
/// deterministic).
fn take_init_render(
    init_state: &mut Option<RenderState>,
    init_images: &Images,
    render: impl Fn() -> (Images, RenderState),
) -> (Images, RenderState) {
    match init_state.take() {
        Some(state) => (init_images.clone(), state),
        None => render(),
    }
}

/// `(M_grad ∪ M_fea) ∩ M_occ(T₀)` (the initial full-resolution mask) `∩ M_occ` of another render.
fn common_mask(init_mask: &[bool], occupancy: &[f32], options: &RefineOptions) -> Vec<bool> {
    init_mask.iter().zip(occupancy).map(|(&m, &o)| m && o > options.mask.min_occupancy).collect()
}

/// The steps tried so far and the observer shown each of them. Once the observer has said `Break`, no level
/// tries another step (the solvers finish the step at hand and return their best iterate).
struct Steps<'o> {
    history: Vec<IterationRecord>,
    observer: &'o mut dyn FnMut(&IterationRecord) -> ControlFlow<()>,
    cancelled: bool,
}

impl Steps<'_> {
    /// Record a step tried and show it to the observer; false once the observer asked to stop.
    fn record(&mut self, record: IterationRecord) -> bool {
        self.history.push(record);
        if (self.observer)(&record).is_break() {
            self.cancelled = true;
        }
        !self.cancelled
    }

    /// The iteration budget of a level: none after a cancellation.
    fn budget(&self, max_iterations: usize) -> usize {
        if self.cancelled {
            0
        } else {
            max_iterations
        }
    }
}

/// Refine `init` (`cam_from_world`) against `query` seen by `camera` (see the module contract).
pub fn refine(
    gaussians: &Gaussians,
    camera: &Camera,
    init: &Pose,
    query: &Query,
    options: &RefineOptions,
) -> Result<RefineResult> {
    refine_observed(gaussians, camera, init, query, options, |_| ControlFlow::Continue(()))
}

/// [`refine`], showing each step tried to `observer` as it happens. `ControlFlow::Break` cancels: no further
/// step is tried at any level, the remaining levels only evaluate where the refinement stands, and the usual
/// full-resolution accept/reject decides on the best iterate so far; the status is [`Status::Cancelled`].
/// With an observer that always continues the result is that of [`refine`], bit for bit.
pub fn refine_observed(
    gaussians: &Gaussians,
    camera: &Camera,
    init: &Pose,
    query: &Query,
    options: &RefineOptions,
    observer: impl FnMut(&IterationRecord) -> ControlFlow<()>,
) -> Result<RefineResult> {
    // Every render of this refinement sees the same map: its view-independent projection is made once.
    refine_prepared(gaussians, &Prepared::new(gaussians), camera, init, query, options, observer)
}

/// [`refine_observed`] with the map's view-independent projection made by the caller (once for all the
/// queries of one map: [`Prepared::new`] of the same `gaussians`), the same result bit for bit.
pub fn refine_prepared(
    gaussians: &Gaussians,
    prepared: &Prepared,
    camera: &Camera,
    init: &Pose,
    query: &Query,
    options: &RefineOptions,
    mut observer: impl FnMut(&IterationRecord) -> ControlFlow<()>,
) -> Result<RefineResult> {
    let started = Instant::now();
    options.validate()?;
    if prepared.len() != gaussians.len() {
        return Err(input_error!(
            "the prepared projection is of {} Gaussians, the map has {}",
            prepared.len(),
            gaussians.len()
        ));
    }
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
    // Every render is made at its level's selection `M_grad ∪ M_fea` only: no mask, cost or derivative
    // looks at another pixel.
    let render_init = || render_prepared(gaussians, prepared, camera, init, &options.settings, Some(&full.selection));
    let (init_images, init_state) = render_init();
    let mut init_state = Some(init_state);
    let init_objective = Objective::new(&full, &init_images.occupancy, options)?.with_prepared(prepared);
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

    let mut steps = Steps { history: vec![], observer: &mut observer, cancelled: false };
    let (mut pose, mut a, mut b) = (*init, 0.0, 0.0);
    let mut last: Option<LevelRun> = None;
    for index in (0..options.pyramid_levels).rev() {
        let level = if index == 0 { full.clone() } else { Level::new(camera, query, index, &options.mask)? };
        let (mut images, mut state) = if index == 0 && pose == *init {
            take_init_render(&mut init_state, &init_images, render_init)
        } else {
            render_prepared(gaussians, prepared, &level.camera, &pose, &options.settings, Some(&level.selection))
        };
        if index == 0 && pose != *init {
            // Coarse levels optimise a biased objective (Gaussians much smaller than a coarse pixel render
            // differently from the box-filtered query): start the full resolution from the better of the
            // coarse result and the initial pose, compared on their common mask.
            let judge = init_objective.with_mask(common_mask(&init_objective.mask, &images.occupancy, options));
            if judge.count > 0 && judge.cost(&init_images, 0.0, 0.0) <= judge.cost(&images, a, b) {
                (pose, a, b) = (*init, 0.0, 0.0);
                (images, state) = take_init_render(&mut init_state, &init_images, render_init);
            }
        }
        let objective = Objective::new(&level, &images.occupancy, options)?.with_prepared(prepared);
        let cost = objective.cost(&images, a, b);
        let start = Evaluation { pose, a, b, images, cost };
        if objective.count == 0 {
            // The coarse levels moved the view off the map: nothing to optimise here; accept/reject decides.
            if index == 0 {
                last = Some(LevelRun { best: start, converged: false, normal_equations: None });
            }
            continue;
        }
        let run = match options.optimizer {
            Optimizer::GaussNewton => run_gauss_newton(gaussians, &objective, start, state, options, &mut steps)?,
            Optimizer::Adam => run_adam(gaussians, &objective, start, state, options, &mut steps)?,
        };
        (pose, a, b) = (run.best.pose, run.best.a, run.best.b);
        last = (index == 0).then_some(run);
    }
    let last = last.expect("the loop ends with level 0");

    // Accept/reject at full resolution on the common mask.
    let judge = init_objective.with_mask(common_mask(&init_objective.mask, &last.best.images.occupancy, options));
    result.mask_pixels = judge.count;
    result.status = if steps.cancelled {
        Status::Cancelled
    } else if last.converged {
        Status::Converged
    } else {
        Status::MaxIterations
    };
    result.history = steps.history;
    result.iterations = result.history.len();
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
            let (images, state) = take_init_render(&mut init_state, &init_images, render_init);
            let start = Evaluation { pose: *init, a: 0.0, b: 0.0, images, cost: f64::NAN };
            Some(init_objective.normal_equations(gaussians, &start, &state)?)
        };
        result.covariance = ne.and_then(|ne| covariance(&ne, n_params));
    }
    result.seconds = started.elapsed().as_secs_f64();
    Ok(result)
}
