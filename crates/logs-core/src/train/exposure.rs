//! Per-view exposure compensation in training: view `k` is compared with `e^{a_k}·C + b_k` of its render `C`
//! (the refiner's brightness model, METHOD.md §2.4, applied to the mapping views), so that the map's colours
//! need not absorb each view's auto-exposure and white level — which a few-shot map would otherwise show, as
//! wrong colours, between its views.
//!
//! # Contract
//! - [`apply`]: `e^a·C + b` per value (every channel shares `a`, `b`).
//! - [`backward`]: from `∂L/∂(e^a·C + b)` (in place) to `∂L/∂C = e^a·∂L/∂(e^a·C + b)`, and returns
//!   `(∂L/∂a, ∂L/∂b) = (Σ e^a·C·v, Σ v)`, summed in f64 in index order (no dependence on threads).
//! - [`Exposures`]: one `(a, b)` per view, each stepped by its own Adam (bias-corrected, as the map's
//!   parameters) only when its view is trained; after each step the mean over the views is subtracted again,
//!   which fixes the one direction the loss cannot see (all views brighter, the map's colours darker).

use crate::optim::{AdamConfig, AdamGroup};
use crate::{input_error, Result};

/// `e^a·color + b` per value.
pub fn apply(color: &[f32], [a, b]: [f32; 2]) -> Vec<f32> {
    let gain = a.exp();
    color.iter().map(|&c| gain * c + b).collect()
}

/// `v` (`∂L/∂(e^a·C + b)`) becomes `∂L/∂C` in place; returns `(∂L/∂a, ∂L/∂b)` (see the module contract).
pub fn backward(color: &[f32], v: &mut [f32], [a, _]: [f32; 2]) -> [f64; 2] {
    let gain = a.exp();
    let (mut ga, mut gb) = (0.0f64, 0.0f64);
    for (vi, &c) in v.iter_mut().zip(color) {
        ga += (*vi as f64) * (gain as f64) * (c as f64);
        gb += *vi as f64;
        *vi *= gain;
    }
    [ga, gb]
}

/// The views' `(a, b)` and their optimisers.
#[derive(Clone, Debug)]
pub struct Exposures {
    values: Vec<[f32; 2]>,
    adams: Vec<AdamGroup>,
}

impl Exposures {
    /// `values.len()` views starting at `values` (zeros for a new run), learning rate `lr` (> 0).
    pub fn new(values: Vec<[f32; 2]>, lr: f64) -> Result<Self> {
        if let Some(k) = values.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
            return Err(input_error!("exposure of view {k} is not finite: {:?}", values[k]));
        }
        let adams = (0..values.len())
            .map(|k| AdamGroup::new(format!("exposure {k}"), 1, 2, lr, AdamConfig::default()))
            .collect::<Result<_>>()?;
        Ok(Self { values, adams })
    }

    pub fn values(&self) -> &[[f32; 2]] {
        &self.values
    }

    pub fn of(&self, view: usize) -> [f32; 2] {
        self.values[view]
    }

    /// One Adam step of view `view`'s `(a, b)` from their gradient, then the mean over the views removed.
    pub fn step(&mut self, view: usize, grad: [f64; 2]) -> Result<()> {
        let grad = grad.map(|g| g as f32);
        self.adams[view].step(&mut self.values[view], &grad)?;
        let n = self.values.len() as f32;
        let mean = self.values.iter().fold([0.0f32; 2], |m, v| [m[0] + v[0], m[1] + v[1]]).map(|s| s / n);
        for v in &mut self.values {
            *v = [v[0] - mean[0], v[1] - mean[1]];
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::{color_loss, ColorWeights, Dims, Grad, SsimWorkspace};

    /// The 3DGS colour loss of `e^a·C + b` against a target.
    fn loss(color: &[f32], target: &[f32], ab: [f32; 2], v: Option<&mut [f32]>) -> f64 {
        let exposed = apply(color, ab);
        let dims = Dims::new(6, 5, 3);
        let weights = ColorWeights { l1: 0.8, dssim: 0.2 };
        let grad = match v {
            Some(v) => Grad::Set(v),
            None => Grad::Skip,
        };
        color_loss(&mut SsimWorkspace::new(), dims, &exposed, target, None, weights, grad).unwrap().total
    }

    #[test]
    fn exposure_gradients_match_finite_differences() {
        let n = 6 * 5 * 3;
        let color: Vec<f32> = (0..n).map(|i| 0.2 + 0.6 * ((i * 37 % 23) as f32 / 23.0)).collect();
        let target: Vec<f32> = (0..n).map(|i| 0.1 + 0.7 * ((i * 11 % 17) as f32 / 17.0)).collect();
        let ab = [0.07f32, -0.03];
        let mut v = vec![0.0f32; n];
        loss(&color, &target, ab, Some(&mut v));
        let [ga, gb] = backward(&color, &mut v, ab);
        let h = 1e-3f32;
        let fd = |d: [f32; 2]| {
            let plus = loss(&color, &target, [ab[0] + d[0], ab[1] + d[1]], None);
            let minus = loss(&color, &target, [ab[0] - d[0], ab[1] - d[1]], None);
            (plus - minus) / (2.0 * h as f64)
        };
        let (fa, fb) = (fd([h, 0.0]), fd([0.0, h]));
        assert!((fa - ga).abs() < 2e-3 * fa.abs().max(1e-2), "∂L/∂a {ga} vs {fa}");
        assert!((fb - gb).abs() < 2e-3 * fb.abs().max(1e-2), "∂L/∂b {gb} vs {fb}");
        // ∂L/∂C: perturb one value of the render.
        let k = 17;
        let mut up = color.clone();
        up[k] += h;
        let mut down = color.clone();
        down[k] -= h;
        let fc = (loss(&up, &target, ab, None) - loss(&down, &target, ab, None)) / (2.0 * h as f64);
        assert!((fc - v[k] as f64).abs() < 2e-3 * fc.abs().max(1e-3), "∂L/∂C {} vs {fc}", v[k]);
    }

    #[test]
    fn views_exposed_differently_get_their_gains_back_with_a_zero_mean() {
        // Three views show the same render at gains e^−0.05, 1, e^0.05: with the mean fixed at zero, the only
        // exposures that match all three exactly are a = (−0.05, 0, 0.05), b = 0.
        let color: Vec<f32> = (0..90).map(|i| 0.2 + 0.5 * ((i * 7 % 13) as f32 / 13.0)).collect();
        let gains = [-0.05f32, 0.0, 0.05];
        let targets: Vec<Vec<f32>> = gains.iter().map(|g| color.iter().map(|c| g.exp() * c).collect()).collect();
        let mut exposures = Exposures::new(vec![[0.0; 2]; 3], 2e-3).unwrap();
        for it in 0..1500 {
            let k = it % 3;
            let mut v = vec![0.0f32; 90];
            loss(&color, &targets[k], exposures.of(k), Some(&mut v));
            let g = backward(&color, &mut v, exposures.of(k));
            exposures.step(k, g).unwrap();
        }
        for (k, gain) in gains.iter().enumerate() {
            let [a, b] = exposures.of(k);
            assert!((a - gain).abs() < 0.01 && b.abs() < 0.01, "view {k}: ({a}, {b}), gain {gain}");
        }
        let sum = exposures.values().iter().fold([0.0f32; 2], |s, v| [s[0] + v[0], s[1] + v[1]]);
        assert!(sum[0].abs() < 1e-5 && sum[1].abs() < 1e-5, "{sum:?}");
    }

    #[test]
    fn a_non_finite_exposure_is_an_input_error() {
        assert!(Exposures::new(vec![[0.0, f32::NAN]], 1e-3).is_err());
    }
}
