//! The Adam solver of one level, as the authors' code (the module contract of [`super`]): PyTorch Adam with
//! bias correction on `(δ, a, b)`, `δ` reset to 0 after each applied step, moments restarting per level.
//!
//! # Contract
//! - The level ends on the lowest-cost iterate evaluated (best-iterate tracking).
//! - Every step tried is recorded and shown to the observer; a `Stop` ends the level after that step.

use crate::gaussians::Gaussians;
use crate::render::RenderState;
use crate::se3::exp;
use crate::Result;

use super::objective::{tangent, Evaluation, Objective, Vector8};
use super::{IterationRecord, LevelRun, RefineOptions, Steps};

pub(super) fn run_adam(
    gaussians: &Gaussians,
    objective: &Objective,
    start: Evaluation,
    start_state: RenderState,
    options: &RefineOptions,
    steps: &mut Steps,
) -> Result<LevelRun> {
    let ad = &options.adam;
    let (mut m, mut v) = ([0.0f64; 8], [0.0f64; 8]);
    let (mut current, mut state) = (start, start_state);
    let mut best: Option<Evaluation> = None;
    let mut converged = false;
    for t in 1..=steps.budget(options.max_iterations) {
        let grad = objective.gradient(gaussians, &current, &state)?;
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
        let go_on = steps.record(IterationRecord {
            level: objective.level.index,
            cost: current.cost,
            step_norm,
            accepted: true,
            damping: ad.lr,
        });
        let pose = exp(&tangent(&step)).compose(&current.pose);
        let (next, next_state) = objective.evaluate(gaussians, &pose, current.a + step[6], current.b + step[7]);
        if best.as_ref().is_none_or(|b| current.cost < b.cost) {
            best = Some(current);
        }
        (current, state) = (next, next_state);
        if step_norm < ad.min_step {
            converged = true;
            break;
        }
        if !go_on {
            break;
        }
    }
    let best = match best {
        Some(b) if b.cost <= current.cost => b,
        _ => current,
    };
    Ok(LevelRun { best, converged, normal_equations: None })
}
