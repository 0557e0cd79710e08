//! The Levenberg–Marquardt solver of one level (the module contract of [`super`]: IRLS weights, damped normal
//! equations, Nielsen's damping update, the stopping rules) and the pose covariance from its normal equations.
//!
//! # Contract
//! - Only decreasing steps are taken, so the iterate a level ends on is its best one.
//! - Every step tried is recorded and shown to the observer; a `Stop` ends the level after that step.
//! - A level returns the normal equations of its last linearisation point: the iterate its final step was
//!   taken from, or the iterate it ends on when that step was rejected. They are not made again after a final
//!   accepted step (a full Jacobian pass): the next level makes its own, and for the pose covariance the
//!   change of `H` over that step (a stopping step: ≤ 1 mm / 0.06° by default) is far below the
//!   covariance's own approximation (residuals treated as independent). Their `weighted_squares` and
//!   `residuals` (which give `σ²`) are those of the iterate returned.

use nalgebra::Matrix6;

use crate::gaussians::Gaussians;
use crate::render::RenderState;
use crate::se3::exp;
use crate::Result;

use super::objective::{tangent, Evaluation, Matrix8, NormalEquations, Objective, Vector8};
use super::{IterationRecord, LevelRun, RefineOptions, Steps};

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

pub(super) fn run_gauss_newton(
    gaussians: &Gaussians,
    objective: &Objective,
    start: Evaluation,
    start_state: RenderState,
    options: &RefineOptions,
    steps: &mut Steps,
) -> Result<LevelRun> {
    let gn = &options.gauss_newton;
    let n = if options.optimize_brightness { 8 } else { 6 };
    let inv = 1.0 / objective.count as f64;
    let mut current = start;
    // A render state is needed only for the normal equations: each is dropped once they are made.
    let mut ne = objective.normal_equations(gaussians, &current, &start_state)?;
    drop(start_state);
    let (mut mu, mut nu) = (gn.initial_damping, 2.0);
    let mut rejections = 0;
    let mut converged = false;
    let budget = steps.budget(options.max_iterations);
    for k in 0..budget {
        // Normalised like the cost.
        let (h, g) = (ne.h * inv, ne.g * inv);
        let Some(step) = damped_step(&h, &g, mu, n) else {
            converged = true;
            break;
        };
        let step_norm = tangent(&step).norm();
        let predicted = -(g.dot(&step) + 0.5 * step.dot(&(h * step)));
        let pose = exp(&tangent(&step)).compose(&current.pose);
        let (candidate, candidate_state) =
            objective.evaluate(gaussians, &pose, current.a + step[6], current.b + step[7]);
        let decrease = current.cost - candidate.cost;
        let accepted = decrease > 0.0 && candidate.cost.is_finite();
        let go_on = steps.record(IterationRecord {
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
            let done = step_norm < gn.min_step || relative < gn.min_relative_decrease;
            if done || !go_on || k + 1 == budget {
                // `H` of the iterate this step was taken from (see the contract), `Σ w r²` of the one reached:
                // the misfit that step removed would otherwise inflate `σ²` where the map fits the query well.
                let (weighted_squares, residuals) = objective.weighted_squares(&current.images, current.a, current.b);
                let ne = NormalEquations { weighted_squares, residuals, ..ne };
                return Ok(LevelRun { best: current, converged: done, normal_equations: Some(ne) });
            }
            ne = objective.normal_equations(gaussians, &current, &candidate_state)?;
            if done {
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
        if !go_on {
            break;
        }
    }
    // Levenberg–Marquardt only takes decreasing steps: the current iterate is the best one.
    Ok(LevelRun { best: current, converged, normal_equations: Some(ne) })
}

/// The pose covariance `σ²·[H⁻¹]_pose` from unnormalised normal equations.
pub(super) fn covariance(ne: &NormalEquations, n: usize) -> Option<Matrix6<f64>> {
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

#[cfg(test)]
mod tests {
    use super::*;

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
