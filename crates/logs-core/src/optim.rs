//! Adam over flat f32 parameter arrays, the 3DGS exponential learning-rate schedule, and optimiser state that
//! follows densification (rows appended, kept by mask, reset).
//!
//! # Contract
//! - A parameter array is a flat `[rows, row_len]` f32 slice (a row per Gaussian: 3 values for the means, 4 for
//!   the quaternions, `K·3` for the SH, …). Each array has its own [`AdamGroup`]: learning rate, optional
//!   per-column learning-rate factors, step count, first and second moments. [`Adam`] is a named set of
//!   groups that all have the same rows (the per-Gaussian arrays of one map), so densification can edit them
//!   together; keep anything else (a pose, an exposure) in its own group or `Adam`.
//! - The update is PyTorch's `torch.optim.Adam` as 3DGS uses it (no weight decay, no AMSGrad), element-wise
//!   with the group's step count `t` after its increment:
//!   `m ← m + (1−β1)(g − m)`, `v ← β2·v + (1−β2)·g²`,
//!   `p ← p − lr/(1−β1ᵗ) · m / (√v / √(1−β2ᵗ) + ε)`; the bias corrections in f64, the rest in f32.
//!   Defaults (3DGS): β1 = 0.9, β2 = 0.999, ε = 1e-15.
//! - The step count belongs to the group and is shared by all its rows, as in PyTorch and the 3DGS
//!   densification code (which concatenates zero moments to the state and keeps `step`): a row appended at step
//!   `t` gets bias corrections for `t`, not for its own age — this is the reference behaviour.
//! - Row edits mirror the 3DGS code: [`AdamGroup::append_rows`] adds zeroed moments (`cat_tensors_to_optimizer`
//!   in densify-and-clone/split), [`AdamGroup::keep_rows`] keeps the rows of a boolean mask in order
//!   (`_prune_optimizer`), [`AdamGroup::reset_rows`] / [`AdamGroup::reset_all`] zero moments
//!   (`replace_tensor_to_optimizer` in the opacity reset zeros the whole state of that array).
//! - A gradient with a non-finite value is an [`crate::Error::Input`] and changes nothing (one NaN would
//!   otherwise spread through the moments for good). Sizes that do not match are errors too.
//! - Element-wise and split in fixed chunks: results do not depend on the number of threads.
//!
//! [`ExponentialLr`] is 3DGS's `get_expon_lr_func` (log-linear from `lr_init` to `lr_final` over `max_steps`,
//! optionally damped by a sine ramp over the first `delay_steps`); [`lr_3dgs`] holds the reference learning
//! rates.

use rayon::prelude::*;

use crate::{input_error, Result};

/// Adam hyper-parameters other than the learning rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for AdamConfig {
    /// The 3DGS values: β1 0.9, β2 0.999, ε 1e-15.
    fn default() -> Self {
        Self { beta1: 0.9, beta2: 0.999, eps: 1e-15 }
    }
}

/// Elements per parallel work item of an update (whole rows).
const CHUNK: usize = 1 << 14;

/// The Adam state of one parameter array of `rows × row_len` f32 values.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamGroup {
    pub name: String,
    /// Learning rate of the next step (set it from a schedule before stepping).
    pub lr: f64,
    pub config: AdamConfig,
    /// Per-column factors on `lr` (e.g. 1 for the SH DC coefficients and 1/20 for the rest), `row_len` long.
    column_scales: Option<Vec<f64>>,
    row_len: usize,
    step: u64,
    exp_avg: Vec<f32>,
    exp_avg_sq: Vec<f32>,
}

impl AdamGroup {
    /// A group for `rows × row_len` parameters with zero moments and step count 0.
    pub fn new(name: impl Into<String>, rows: usize, row_len: usize, lr: f64, config: AdamConfig) -> Result<Self> {
        let name = name.into();
        if row_len == 0 {
            return Err(input_error!("Adam group {name:?}: row_len must be positive"));
        }
        if !(lr.is_finite() && lr >= 0.0) {
            return Err(input_error!("Adam group {name:?}: learning rate must be finite and ≥ 0, got {lr}"));
        }
        let AdamConfig { beta1, beta2, eps } = config;
        if !((0.0..1.0).contains(&beta1) && (0.0..1.0).contains(&beta2) && eps.is_finite() && eps >= 0.0) {
            return Err(input_error!("Adam group {name:?}: need 0 ≤ β1, β2 < 1 and ε ≥ 0, got {config:?}"));
        }
        let n = rows * row_len;
        Ok(Self {
            name,
            lr,
            config,
            column_scales: None,
            row_len,
            step: 0,
            exp_avg: vec![0.0; n],
            exp_avg_sq: vec![0.0; n],
        })
    }

    /// Per-column learning-rate factors (`row_len` finite values ≥ 0): column `j` uses `lr·scales[j]`.
    pub fn with_column_scales(mut self, scales: Vec<f64>) -> Result<Self> {
        if scales.len() != self.row_len || !scales.iter().all(|s| s.is_finite() && *s >= 0.0) {
            return Err(input_error!(
                "Adam group {:?}: column scales must be {} finite values ≥ 0, got {scales:?}",
                self.name,
                self.row_len
            ));
        }
        self.column_scales = Some(scales);
        Ok(self)
    }

    pub fn rows(&self) -> usize {
        self.exp_avg.len() / self.row_len
    }

    pub fn row_len(&self) -> usize {
        self.row_len
    }

    /// Steps taken so far (PyTorch's `state["step"]`).
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// First moments, `[rows, row_len]`.
    pub fn exp_avg(&self) -> &[f32] {
        &self.exp_avg
    }

    /// Second moments, `[rows, row_len]`.
    pub fn exp_avg_sq(&self) -> &[f32] {
        &self.exp_avg_sq
    }

    /// One Adam step: updates the moments and `params` in place from `grads` (both `[rows, row_len]`).
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) -> Result<()> {
        let n = self.exp_avg.len();
        if params.len() != n || grads.len() != n {
            return Err(input_error!(
                "Adam group {:?} has {} rows of {}: got {} parameters and {} gradients, expected {n}",
                self.name,
                self.rows(),
                self.row_len,
                params.len(),
                grads.len()
            ));
        }
        if let Some(k) = first_non_finite(grads) {
            return Err(input_error!("Adam group {:?}: gradient {k} is {}", self.name, grads[k]));
        }
        self.step += 1;
        let AdamConfig { beta1, beta2, eps } = self.config;
        let t = self.step as f64;
        let bias1 = 1.0 - beta1.powf(t);
        let bias2_sqrt = (1.0 - beta2.powf(t)).sqrt();
        let step_size = self.lr / bias1;
        let (one_m_b1, b2, one_m_b2) = ((1.0 - beta1) as f32, beta2 as f32, (1.0 - beta2) as f32);
        let (eps, bias2_sqrt) = (eps as f32, bias2_sqrt as f32);
        let rl = self.row_len;
        let chunk = CHUNK.div_ceil(rl) * rl;
        let scales = self.column_scales.as_deref();
        params
            .par_chunks_mut(chunk)
            .zip(self.exp_avg.par_chunks_mut(chunk))
            .zip(self.exp_avg_sq.par_chunks_mut(chunk))
            .zip(grads.par_chunks(chunk))
            .for_each(|(((p, m), v), g)| {
                let update = |p: &mut f32, m: &mut f32, v: &mut f32, g: f32, step: f32| {
                    *m += one_m_b1 * (g - *m);
                    *v = b2 * *v + one_m_b2 * (g * g);
                    let denom = v.sqrt() / bias2_sqrt + eps;
                    *p -= step * (*m / denom);
                };
                match scales {
                    None => {
                        let step = step_size as f32;
                        for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                            update(p, m, v, g, step);
                        }
                    }
                    Some(scales) => {
                        for (((p, m), v), g) in p
                            .chunks_exact_mut(rl)
                            .zip(m.chunks_exact_mut(rl))
                            .zip(v.chunks_exact_mut(rl))
                            .zip(g.chunks_exact(rl))
                        {
                            for j in 0..rl {
                                update(&mut p[j], &mut m[j], &mut v[j], g[j], (step_size * scales[j]) as f32);
                            }
                        }
                    }
                }
            });
        Ok(())
    }

    /// Append `n` rows of zero moments (new Gaussians go at the end of every parameter array).
    pub fn append_rows(&mut self, n: usize) {
        let len = self.exp_avg.len() + n * self.row_len;
        self.exp_avg.resize(len, 0.0);
        self.exp_avg_sq.resize(len, 0.0);
    }

    /// Keep the rows where `keep` is true, in order (`keep` has one entry per row).
    pub fn keep_rows(&mut self, keep: &[bool]) -> Result<()> {
        self.check_mask(keep)?;
        let rl = self.row_len;
        for buf in [&mut self.exp_avg, &mut self.exp_avg_sq] {
            let mut dst = 0;
            for (src, _) in keep.iter().enumerate().filter(|(_, &k)| k) {
                if src != dst {
                    buf.copy_within(src * rl..(src + 1) * rl, dst * rl);
                }
                dst += 1;
            }
            buf.truncate(dst * rl);
        }
        Ok(())
    }

    /// Zero the moments of the given rows (indices < rows; repeats allowed). The step count is kept.
    pub fn reset_rows(&mut self, rows: &[usize]) -> Result<()> {
        let n = self.rows();
        if let Some(&bad) = rows.iter().find(|&&r| r >= n) {
            return Err(input_error!("Adam group {:?}: row {bad} out of range (rows: {n})", self.name));
        }
        let rl = self.row_len;
        for &r in rows {
            self.exp_avg[r * rl..(r + 1) * rl].fill(0.0);
            self.exp_avg_sq[r * rl..(r + 1) * rl].fill(0.0);
        }
        Ok(())
    }

    /// Zero every moment (the 3DGS opacity reset). The step count is kept.
    pub fn reset_all(&mut self) {
        self.exp_avg.fill(0.0);
        self.exp_avg_sq.fill(0.0);
    }

    fn check_mask(&self, keep: &[bool]) -> Result<()> {
        if keep.len() != self.rows() {
            return Err(input_error!(
                "Adam group {:?}: row mask has {} entries, the group has {} rows",
                self.name,
                keep.len(),
                self.rows()
            ));
        }
        Ok(())
    }
}

fn first_non_finite(values: &[f32]) -> Option<usize> {
    values
        .par_chunks(CHUNK)
        .enumerate()
        .find_first(|(_, c)| c.iter().any(|v| !v.is_finite()))
        .and_then(|(k, c)| c.iter().position(|v| !v.is_finite()).map(|i| k * CHUNK + i))
}

/// A named set of [`AdamGroup`]s over the same rows (the per-Gaussian arrays of one map).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Adam {
    groups: Vec<AdamGroup>,
}

impl Adam {
    pub fn new() -> Self {
        Self { groups: Vec::new() }
    }

    /// Add a group; its name must be new and its row count that of the groups already there.
    pub fn add_group(&mut self, group: AdamGroup) -> Result<()> {
        if self.group(&group.name).is_some() {
            return Err(input_error!("Adam already has a group {:?}", group.name));
        }
        if let Some(first) = self.groups.first() {
            if first.rows() != group.rows() {
                return Err(input_error!(
                    "Adam group {:?} has {} rows, the others {}",
                    group.name,
                    group.rows(),
                    first.rows()
                ));
            }
        }
        self.groups.push(group);
        Ok(())
    }

    pub fn groups(&self) -> &[AdamGroup] {
        &self.groups
    }

    pub fn group(&self, name: &str) -> Option<&AdamGroup> {
        self.groups.iter().find(|g| g.name == name)
    }

    pub fn group_mut(&mut self, name: &str) -> Option<&mut AdamGroup> {
        self.groups.iter_mut().find(|g| g.name == name)
    }

    fn expect_group(&mut self, name: &str) -> Result<&mut AdamGroup> {
        self.group_mut(name).ok_or_else(|| input_error!("Adam has no group {name:?}"))
    }

    /// Rows of every group (0 without groups).
    pub fn rows(&self) -> usize {
        self.groups.first().map_or(0, AdamGroup::rows)
    }

    /// One step of the named group.
    pub fn step(&mut self, name: &str, params: &mut [f32], grads: &[f32]) -> Result<()> {
        self.expect_group(name)?.step(params, grads)
    }

    pub fn set_lr(&mut self, name: &str, lr: f64) -> Result<()> {
        if !(lr.is_finite() && lr >= 0.0) {
            return Err(input_error!("learning rate must be finite and ≥ 0, got {lr}"));
        }
        self.expect_group(name)?.lr = lr;
        Ok(())
    }

    /// Append `n` zero-moment rows to every group.
    pub fn append_rows(&mut self, n: usize) {
        for g in &mut self.groups {
            g.append_rows(n);
        }
    }

    /// Keep the rows where `keep` is true in every group (checked before anything changes).
    pub fn keep_rows(&mut self, keep: &[bool]) -> Result<()> {
        if let Some(g) = self.groups.first() {
            g.check_mask(keep)?;
        }
        for g in &mut self.groups {
            g.keep_rows(keep)?;
        }
        Ok(())
    }

    /// Zero the moments of the given rows in every group (checked before anything changes).
    pub fn reset_rows(&mut self, rows: &[usize]) -> Result<()> {
        let n = self.rows();
        if let Some(&bad) = rows.iter().find(|&&r| r >= n) {
            return Err(input_error!("row {bad} out of range (rows: {n})"));
        }
        for g in &mut self.groups {
            g.reset_rows(rows)?;
        }
        Ok(())
    }
}

/// 3DGS's `get_expon_lr_func`: `lr(step) = delay(step) · exp((1−t)·ln lr_init + t·ln lr_final)` with
/// `t = clamp(step / max_steps, 0, 1)` and, when `delay_steps > 0`,
/// `delay(step) = delay_mult + (1 − delay_mult)·sin(π/2 · clamp(step / delay_steps, 0, 1))` (else 1).
/// `lr_init = lr_final = 0` disables the parameter (always 0). `step` is what 3DGS calls the iteration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExponentialLr {
    pub lr_init: f64,
    pub lr_final: f64,
    pub delay_steps: u64,
    pub delay_mult: f64,
    pub max_steps: u64,
}

impl ExponentialLr {
    /// Both rates > 0 (or both 0), `max_steps > 0`; no delay.
    pub fn new(lr_init: f64, lr_final: f64, max_steps: u64) -> Result<Self> {
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !((ok(lr_init) && ok(lr_final)) || (lr_init == 0.0 && lr_final == 0.0)) || max_steps == 0 {
            return Err(input_error!(
                "exponential schedule needs lr_init, lr_final > 0 (or both 0) and max_steps > 0, got {lr_init}, \
                 {lr_final}, {max_steps}"
            ));
        }
        Ok(Self { lr_init, lr_final, delay_steps: 0, delay_mult: 1.0, max_steps })
    }

    /// The sine warm-up of `get_expon_lr_func` (`lr_delay_steps`, `lr_delay_mult`).
    pub fn with_delay(self, delay_steps: u64, delay_mult: f64) -> Self {
        Self { delay_steps, delay_mult, ..self }
    }

    /// The 3DGS position schedule for a scene of spatial extent `extent` (`spatial_lr_scale`, the radius of
    /// the training cameras ×1.1 in 3DGS): 1.6e-4·extent → 1.6e-6·extent over 30,000 steps,
    /// `lr_delay_mult = 0.01` (inactive: 3DGS leaves `lr_delay_steps = 0` for positions).
    pub fn position_3dgs(extent: f64) -> Result<Self> {
        Ok(Self::new(lr_3dgs::POSITION_INIT * extent, lr_3dgs::POSITION_FINAL * extent, lr_3dgs::POSITION_MAX_STEPS)?
            .with_delay(0, lr_3dgs::POSITION_DELAY_MULT))
    }

    pub fn at(&self, step: u64) -> f64 {
        if self.lr_init == 0.0 && self.lr_final == 0.0 {
            return 0.0;
        }
        let delay = if self.delay_steps > 0 {
            let r = (step as f64 / self.delay_steps as f64).clamp(0.0, 1.0);
            self.delay_mult + (1.0 - self.delay_mult) * (0.5 * std::f64::consts::PI * r).sin()
        } else {
            1.0
        };
        let t = (step as f64 / self.max_steps as f64).clamp(0.0, 1.0);
        delay * (self.lr_init.ln() * (1.0 - t) + self.lr_final.ln() * t).exp()
    }
}

/// The learning rates of the 3DGS reference (`arguments/__init__.py::OptimizationParams`).
pub mod lr_3dgs {
    /// Positions, times the scene extent, decayed exponentially (see [`super::ExponentialLr::position_3dgs`]).
    pub const POSITION_INIT: f64 = 1.6e-4;
    pub const POSITION_FINAL: f64 = 1.6e-6;
    pub const POSITION_DELAY_MULT: f64 = 0.01;
    pub const POSITION_MAX_STEPS: u64 = 30_000;
    /// SH DC coefficients; the higher bands use `FEATURE / 20`.
    pub const FEATURE: f64 = 2.5e-3;
    pub const FEATURE_REST_DIVISOR: f64 = 20.0;
    /// Opacity logits (the original release; later 3DGS versions use 0.025).
    pub const OPACITY: f64 = 0.05;
    /// Log-scales.
    pub const SCALING: f64 = 5e-3;
    /// Quaternions.
    pub const ROTATION: f64 = 1e-3;

    /// Per-column factors for an SH row of `num_coeffs` coefficients × 3 channels (coefficient-major, as in
    /// [`crate::Gaussians`]): 1 for the DC coefficient, 1/20 for the others.
    pub fn sh_column_scales(num_coeffs: usize) -> Vec<f64> {
        (0..num_coeffs * 3).map(|j| if j < 3 { 1.0 } else { 1.0 / FEATURE_REST_DIVISOR }).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The PyTorch Adam update in f64, for one element.
    fn reference_step(p: &mut f64, m: &mut f64, v: &mut f64, g: f64, lr: f64, t: u64, cfg: AdamConfig) {
        *m = cfg.beta1 * *m + (1.0 - cfg.beta1) * g;
        *v = cfg.beta2 * *v + (1.0 - cfg.beta2) * g * g;
        let bc1 = 1.0 - cfg.beta1.powi(t as i32);
        let bc2 = 1.0 - cfg.beta2.powi(t as i32);
        *p -= lr / bc1 * *m / (v.sqrt() / bc2.sqrt() + cfg.eps);
    }

    #[test]
    fn steps_match_the_pytorch_formula() {
        let cfg = AdamConfig::default();
        let mut rng = Rng::new(1);
        let (rows, rl) = (5, 3);
        let mut group = AdamGroup::new("x", rows, rl, 0.01, cfg).unwrap();
        let mut p: Vec<f32> = (0..rows * rl).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let mut p64: Vec<f64> = p.iter().map(|&x| x as f64).collect();
        let (mut m64, mut v64) = (vec![0.0; rows * rl], vec![0.0; rows * rl]);
        for t in 1..=20u64 {
            let g: Vec<f32> = (0..rows * rl).map(|_| rng.uniform(-2.0, 2.0) as f32).collect();
            group.step(&mut p, &g).unwrap();
            for i in 0..rows * rl {
                reference_step(&mut p64[i], &mut m64[i], &mut v64[i], g[i] as f64, 0.01, t, cfg);
            }
            for i in 0..rows * rl {
                assert!((p[i] as f64 - p64[i]).abs() < 1e-6, "t={t} i={i}: {} vs {}", p[i], p64[i]);
                assert!((group.exp_avg()[i] as f64 - m64[i]).abs() < 1e-6);
                assert!((group.exp_avg_sq()[i] as f64 - v64[i]).abs() < 1e-6);
            }
        }
        assert_eq!(group.steps(), 20);
        // The first step of Adam moves every coordinate by lr against the gradient's sign.
        let mut fresh = AdamGroup::new("y", 1, 3, 0.05, cfg).unwrap();
        let mut q = [1.0f32, 2.0, 3.0];
        fresh.step(&mut q, &[0.3, -7.0, 1e-3]).unwrap();
        for (a, b) in q.iter().zip([0.95f32, 2.05, 2.95]) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn quadratic_converges_with_the_exponential_schedule() {
        // f(p) = Σ a_i (p_i − c_i)², two groups, one with per-column rates.
        let mut rng = Rng::new(2);
        let rows = 50;
        let mut adam = Adam::new();
        adam.add_group(AdamGroup::new("a", rows, 3, 0.0, AdamConfig::default()).unwrap()).unwrap();
        let scales = vec![1.0, 0.5, 0.25, 1.0];
        let b = AdamGroup::new("b", rows, 4, 0.0, AdamConfig::default()).unwrap();
        adam.add_group(b.with_column_scales(scales).unwrap()).unwrap();
        let mut params: Vec<Vec<f32>> = [3, 4].iter().map(|&rl| vec![0.0; rows * rl]).collect();
        let targets: Vec<Vec<f64>> =
            [3, 4].iter().map(|&rl| (0..rows * rl).map(|_| rng.uniform(-2.0, 2.0)).collect()).collect();
        let curv: Vec<Vec<f64>> =
            [3, 4].iter().map(|&rl| (0..rows * rl).map(|_| rng.uniform(0.1, 10.0)).collect()).collect();
        let schedule = ExponentialLr::new(0.1, 1e-5, 3000).unwrap();
        for step in 0..3000 {
            for (k, name) in ["a", "b"].iter().enumerate() {
                let g: Vec<f32> = (0..params[k].len())
                    .map(|i| (2.0 * curv[k][i] * (params[k][i] as f64 - targets[k][i])) as f32)
                    .collect();
                adam.set_lr(name, schedule.at(step)).unwrap();
                adam.step(name, &mut params[k], &g).unwrap();
            }
        }
        for k in 0..2 {
            let worst = params[k].iter().zip(&targets[k]).map(|(&p, &c)| (p as f64 - c).abs()).fold(0.0, f64::max);
            assert!(worst < 1e-3, "group {k}: worst error {worst}");
        }
    }

    #[test]
    fn schedule_matches_the_closed_form() {
        let s = ExponentialLr::position_3dgs(2.5).unwrap();
        let (a, b) = (1.6e-4 * 2.5, 1.6e-6 * 2.5);
        assert!((s.at(0) - a).abs() < 1e-18);
        assert!((s.at(30_000) - b).abs() < 1e-18);
        assert!((s.at(15_000) - (a * b).sqrt()).abs() < 1e-15, "midpoint is the geometric mean");
        assert!((s.at(7_500) - a * (b / a).powf(0.25)).abs() < 1e-15);
        assert_eq!(s.at(100_000), s.at(30_000), "clamped after max_steps");
        // With the sine warm-up.
        let d = ExponentialLr::new(1e-2, 1e-4, 1000).unwrap().with_delay(100, 0.01);
        assert!((d.at(0) - 1e-2 * 0.01).abs() < 1e-15);
        let want50 =
            (0.01 + 0.99 * (std::f64::consts::FRAC_PI_4).sin()) * (1e-2f64.ln() * 0.95 + 1e-4f64.ln() * 0.05).exp();
        assert!((d.at(50) - want50).abs() < 1e-15);
        assert!((d.at(100) - (1e-2f64.ln() * 0.9 + 1e-4f64.ln() * 0.1).exp()).abs() < 1e-15);
        // Disabled, and invalid.
        assert_eq!(ExponentialLr::new(0.0, 0.0, 10).unwrap().at(3), 0.0);
        assert!(ExponentialLr::new(1e-3, 0.0, 10).is_err());
        assert!(ExponentialLr::new(1e-3, 1e-4, 0).is_err());
    }

    /// A group whose moments identify their row: row r, column j has m = r + j/10 (after one step from zero
    /// with the gradient chosen accordingly, m = (1−β1)·g).
    fn labelled_group(rows: usize, rl: usize) -> (AdamGroup, Vec<f32>) {
        let mut g = AdamGroup::new("l", rows, rl, 1e-3, AdamConfig::default()).unwrap();
        let grads: Vec<f32> = (0..rows * rl).map(|i| ((i / rl) as f32 + (i % rl) as f32 / 10.0) / 0.1).collect();
        let mut p = vec![0.0; rows * rl];
        g.step(&mut p, &grads).unwrap();
        let m = g.exp_avg().to_vec();
        (g, m)
    }

    #[test]
    fn row_edits_keep_rows_aligned() {
        let (rows, rl) = (7, 3);
        let (mut g, m0) = labelled_group(rows, rl);
        let v0 = g.exp_avg_sq().to_vec();
        let keep = [true, false, false, true, true, false, true];
        g.keep_rows(&keep).unwrap();
        let kept: Vec<usize> = (0..rows).filter(|&r| keep[r]).collect();
        assert_eq!(g.rows(), kept.len());
        for (dst, &src) in kept.iter().enumerate() {
            assert_eq!(g.exp_avg()[dst * rl..(dst + 1) * rl], m0[src * rl..(src + 1) * rl]);
            assert_eq!(g.exp_avg_sq()[dst * rl..(dst + 1) * rl], v0[src * rl..(src + 1) * rl]);
        }
        g.append_rows(2);
        assert_eq!(g.rows(), kept.len() + 2);
        assert!(g.exp_avg()[kept.len() * rl..].iter().all(|&x| x == 0.0));
        assert!(g.exp_avg_sq()[kept.len() * rl..].iter().all(|&x| x == 0.0));
        g.reset_rows(&[1]).unwrap();
        assert!(g.exp_avg()[rl..2 * rl].iter().all(|&x| x == 0.0));
        assert_eq!(g.exp_avg()[2 * rl..3 * rl], m0[kept[2] * rl..(kept[2] + 1) * rl]);
        assert_eq!(g.steps(), 1, "row edits keep the step count");
        assert!(g.keep_rows(&[true; 3]).is_err());
        assert!(g.reset_rows(&[g.rows()]).is_err());

        // A row appended late uses the group's step count (the 3DGS/PyTorch behaviour).
        let cfg = AdamConfig::default();
        let mut params = vec![0.5f32; g.rows() * rl];
        let mut grads = vec![0.0f32; g.rows() * rl];
        let last = g.rows() - 1;
        grads[last * rl] = 0.2;
        g.step(&mut params, &grads).unwrap();
        let (mut p, mut m, mut v) = (0.5, 0.0, 0.0);
        reference_step(&mut p, &mut m, &mut v, 0.2, 1e-3, 2, cfg);
        assert!((params[last * rl] as f64 - p).abs() < 1e-7);
    }

    #[test]
    fn adam_edits_every_group_or_none() {
        let mut adam = Adam::new();
        adam.add_group(AdamGroup::new("means", 4, 3, 1e-3, AdamConfig::default()).unwrap()).unwrap();
        adam.add_group(AdamGroup::new("opacity", 4, 1, 5e-2, AdamConfig::default()).unwrap()).unwrap();
        assert!(adam.add_group(AdamGroup::new("means", 4, 3, 1e-3, AdamConfig::default()).unwrap()).is_err());
        assert!(adam.add_group(AdamGroup::new("other", 5, 3, 1e-3, AdamConfig::default()).unwrap()).is_err());
        let mut means = vec![0.0f32; 12];
        let mut opac = vec![0.0f32; 4];
        adam.step("means", &mut means, &[1.0; 12]).unwrap();
        adam.step("opacity", &mut opac, &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!(adam.step("nope", &mut opac, &[0.0; 4]).is_err());
        let before = adam.clone();
        assert!(adam.keep_rows(&[true, false]).is_err());
        assert!(adam.reset_rows(&[4]).is_err());
        assert_eq!(adam, before, "failed edits change nothing");
        adam.keep_rows(&[false, true, true, false]).unwrap();
        adam.append_rows(3);
        assert!(adam.groups().iter().all(|g| g.rows() == 5));
        let o = adam.group("opacity").unwrap().exp_avg();
        let m = 0.1f32; // (1 − β1)·g
        assert_eq!(o, &[2.0 * m, 3.0 * m, 0.0, 0.0, 0.0]);
        // NaN gradients are rejected before anything changes.
        let snapshot = adam.clone();
        let mut p = vec![0.0f32; 5];
        assert!(adam.step("opacity", &mut p, &[0.0, f32::NAN, 0.0, 0.0, 0.0]).is_err());
        assert_eq!(adam, snapshot);
        assert!(p.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn sh_column_scales_split_dc_from_the_rest() {
        let s = lr_3dgs::sh_column_scales(16);
        assert_eq!(s.len(), 48);
        assert_eq!(&s[..3], &[1.0; 3]);
        assert!(s[3..].iter().all(|&x| x == 0.05));
    }
}
