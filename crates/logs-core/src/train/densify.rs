//! 3DGS adaptive density control: clone small Gaussians and split large ones where the view-space positional
//! gradient is high, prune transparent and oversized ones, and reset opacities periodically.
//!
//! Contract (the reference 3DGS `densify_and_prune`, `reset_opacity`):
//! - The statistic is the mean over the views a Gaussian was visible in of `‖∂L/∂mean2d‖` in NDC units
//!   (pixel gradient × (W/2, H/2), as the reference rasterizer reports it).
//! - Clone where that mean ≥ `grad_threshold` and `max scale ≤ percent_dense · extent`: an exact copy.
//! - Split where it is ≥ `grad_threshold` and `max scale > percent_dense · extent`: two samples drawn from the
//!   Gaussian itself, each with scales divided by 1.6 (`0.8·N`, N = 2); the original is removed.
//! - Prune opacity < `min_opacity`, and (after the first opacity reset) Gaussians wider than
//!   `max_screen_size` pixels on screen or than `max_world_fraction · extent` in the world.
//! - The optimiser's rows follow every edit (new rows start with zero moments); the statistics are reset.
//! - `max_gaussians` caps growth (the highest-gradient candidates are kept), so memory stays bounded.

use nalgebra::Vector3;

use crate::gaussians::Gaussians;
use crate::optim::Adam;
use crate::render::project::quat_to_rotation;
use crate::render::Splat;
use crate::rng::Rng;
use crate::Result;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DensifyConfig {
    pub grad_threshold: f32,
    pub percent_dense: f32,
    pub min_opacity: f32,
    pub max_screen_size: f32,
    pub max_world_fraction: f32,
    pub max_gaussians: usize,
}

impl Default for DensifyConfig {
    fn default() -> Self {
        Self {
            grad_threshold: 2e-4,
            percent_dense: 0.01,
            min_opacity: 0.005,
            max_screen_size: 20.0,
            max_world_fraction: 0.1,
            max_gaussians: 3_000_000,
        }
    }
}

/// Per-Gaussian statistics gathered between densifications, `[N]` each.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DensifyStats {
    pub grad_accum: Vec<f32>,
    pub visible_count: Vec<u32>,
    pub max_screen_radius: Vec<f32>,
}

impl DensifyStats {
    pub fn new(n: usize) -> Self {
        Self { grad_accum: vec![0.0; n], visible_count: vec![0; n], max_screen_radius: vec![0.0; n] }
    }

    /// Add one training view: its splats and the pixel-space gradients of their means.
    pub fn add_view(&mut self, splats: &[Splat], v_mean2d: &[[f32; 2]], width: u32, height: u32) {
        let (sx, sy) = (0.5 * width as f32, 0.5 * height as f32);
        for (i, (s, g)) in splats.iter().zip(v_mean2d).enumerate() {
            if s.is_visible() {
                self.grad_accum[i] += ((g[0] * sx).powi(2) + (g[1] * sy).powi(2)).sqrt();
                self.visible_count[i] += 1;
                self.max_screen_radius[i] = self.max_screen_radius[i].max(s.extent[0].max(s.extent[1]));
            }
        }
    }
}

/// What one densification did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DensifyReport {
    pub cloned: usize,
    pub split: usize,
    pub pruned: usize,
    pub total: usize,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn max_scale(g: &Gaussians, i: usize) -> f32 {
    g.log_scales[i].iter().fold(f32::MIN, |m, &s| m.max(s)).exp()
}

/// Append row `i` of every parameter array (a copy), returning the new row's index.
fn push_copy(g: &mut Gaussians, i: usize) -> usize {
    g.means.push(g.means[i]);
    g.log_scales.push(g.log_scales[i]);
    g.quats.push(g.quats[i]);
    g.raw_opacities.push(g.raw_opacities[i]);
    let k3 = g.num_sh_coeffs() * 3;
    g.sh.extend_from_within(i * k3..(i + 1) * k3);
    g.means.len() - 1
}

/// Keep the rows where `keep` is true, in order.
pub fn keep_rows(g: &mut Gaussians, keep: &[bool]) {
    let k3 = g.num_sh_coeffs() * 3;
    let mut it = keep.iter();
    g.means.retain(|_| *it.next().unwrap());
    let mut it = keep.iter();
    g.log_scales.retain(|_| *it.next().unwrap());
    let mut it = keep.iter();
    g.quats.retain(|_| *it.next().unwrap());
    let mut it = keep.iter();
    g.raw_opacities.retain(|_| *it.next().unwrap());
    let mut sh = Vec::with_capacity(g.sh.len());
    for (i, &k) in keep.iter().enumerate() {
        if k {
            sh.extend_from_slice(&g.sh[i * k3..(i + 1) * k3]);
        }
    }
    g.sh = sh;
}

/// Clone, split and prune as the module header says; `prune_large` enables the screen/world size pruning.
pub fn densify_and_prune(
    g: &mut Gaussians,
    adam: &mut Adam,
    stats: &mut DensifyStats,
    extent: f32,
    config: &DensifyConfig,
    prune_large: bool,
    rng: &mut Rng,
) -> Result<DensifyReport> {
    let n = g.len();
    let mean_grad: Vec<f32> = (0..n)
        .map(|i| if stats.visible_count[i] > 0 { stats.grad_accum[i] / stats.visible_count[i] as f32 } else { 0.0 })
        .collect();
    let mut candidates: Vec<usize> = (0..n).filter(|&i| mean_grad[i] >= config.grad_threshold).collect();
    // Bounded growth: a clone adds one Gaussian, a split adds one net; keep the strongest candidates.
    let room = config.max_gaussians.saturating_sub(n);
    if candidates.len() > room {
        candidates.sort_by(|&a, &b| mean_grad[b].total_cmp(&mean_grad[a]).then(a.cmp(&b)));
        candidates.truncate(room);
        candidates.sort_unstable();
    }
    let dense_limit = config.percent_dense * extent;
    let mut report = DensifyReport::default();
    let mut remove = vec![false; n];
    for &i in &candidates {
        if max_scale(g, i) <= dense_limit {
            push_copy(g, i);
            report.cloned += 1;
        } else {
            let q = g.quats[i];
            let norm = q.iter().map(|x| x * x).sum::<f32>().sqrt();
            let rot = quat_to_rotation(q.map(|x| x / norm));
            let scales = Vector3::from(g.log_scales[i].map(f32::exp));
            for _ in 0..2 {
                let sample = Vector3::from_fn(|k, _| rng.normal() as f32 * scales[k]);
                let j = push_copy(g, i);
                let m = Vector3::from(g.means[i]) + rot * sample;
                g.means[j] = [m.x, m.y, m.z];
                g.log_scales[j] = g.log_scales[i].map(|s| s - 1.6f32.ln());
            }
            remove[i] = true;
            report.split += 1;
        }
    }
    let added = g.len() - n;
    adam.append_rows(added);

    let mut keep = vec![true; g.len()];
    for i in 0..g.len() {
        let transparent = sigmoid(g.raw_opacities[i]) < config.min_opacity;
        let large = prune_large
            && ((i < n && stats.max_screen_radius[i] > config.max_screen_size)
                || max_scale(g, i) > config.max_world_fraction * extent);
        keep[i] = !((i < n && remove[i]) || transparent || large);
    }
    report.pruned = keep.iter().filter(|k| !**k).count() - report.split;
    keep_rows(g, &keep);
    adam.keep_rows(&keep)?;
    *stats = DensifyStats::new(g.len());
    report.total = g.len();
    Ok(report)
}

/// 3DGS opacity reset: opacities above 0.01 are set to 0.01 and their optimiser moments zeroed.
pub fn reset_opacity(g: &mut Gaussians, adam: &mut Adam) -> Result<()> {
    let cap = (0.01f32 / 0.99).ln();
    for o in &mut g.raw_opacities {
        *o = o.min(cap);
    }
    if let Some(group) = adam.group_mut("raw_opacities") {
        group.reset_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::{AdamConfig, AdamGroup};

    fn toy() -> (Gaussians, Adam) {
        // 0: small, high gradient → clone. 1: large, high gradient → split. 2: transparent → pruned.
        // 3: ordinary, low gradient → kept as is.
        let g = Gaussians::new(
            vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]],
            vec![[-6.0; 3], [-1.0, -2.0, -2.0], [-5.0; 3], [-5.0; 3]],
            vec![[1.0, 0.0, 0.0, 0.0]; 4],
            vec![2.0, 2.0, -8.0, 0.0],
            (0..4 * 3).map(|v| v as f32).collect(),
            0,
        )
        .unwrap();
        let mut adam = Adam::new();
        adam.add_group(AdamGroup::new("means", 4, 3, 1e-3, AdamConfig::default()).unwrap()).unwrap();
        adam.add_group(AdamGroup::new("raw_opacities", 4, 1, 1e-3, AdamConfig::default()).unwrap()).unwrap();
        (g, adam)
    }

    #[test]
    fn clones_small_splits_large_prunes_transparent() {
        let (mut g, mut adam) = toy();
        let mut stats = DensifyStats::new(4);
        stats.grad_accum = vec![1e-3, 1e-3, 0.0, 1e-5];
        stats.visible_count = vec![1, 1, 1, 1];
        let cfg = DensifyConfig::default();
        let report = densify_and_prune(&mut g, &mut adam, &mut stats, 10.0, &cfg, false, &mut Rng::new(1)).unwrap();
        assert_eq!(report, DensifyReport { cloned: 1, split: 1, pruned: 1, total: 5 });
        assert_eq!(g.len(), 5);
        assert_eq!(adam.rows(), 5);
        g.validate().unwrap();
        // Survivors in order: 0, 3, clone of 0, two halves of 1.
        assert_eq!(g.means[0], [0.0; 3]);
        assert_eq!(g.means[1], [3.0, 0.0, 0.0]);
        assert_eq!(g.means[2], [0.0; 3]);
        for j in [3, 4] {
            assert!((g.log_scales[j][0] - (-1.0 - 1.6f32.ln())).abs() < 1e-6);
            assert!((g.means[j][0] - 1.0).abs() < 2.0, "split samples stay near the parent");
            assert_eq!(&g.sh[3 * j..3 * j + 3], &[3.0, 4.0, 5.0], "SH travel with the row");
        }
        assert_eq!(stats.grad_accum.len(), 5);
    }

    #[test]
    fn growth_is_capped() {
        let (mut g, mut adam) = toy();
        let mut stats = DensifyStats::new(4);
        stats.grad_accum = vec![1e-3, 2e-3, 0.0, 0.0];
        stats.visible_count = vec![1; 4];
        let cfg = DensifyConfig { max_gaussians: 5, ..Default::default() };
        let report = densify_and_prune(&mut g, &mut adam, &mut stats, 10.0, &cfg, false, &mut Rng::new(1)).unwrap();
        assert_eq!((report.cloned, report.split), (0, 1), "only the strongest candidate (1) is densified");
    }

    #[test]
    fn large_gaussians_are_pruned_once_enabled() {
        let (mut g, mut adam) = toy();
        let mut stats = DensifyStats::new(4);
        stats.visible_count = vec![1; 4];
        stats.max_screen_radius = vec![1.0, 1.0, 1.0, 50.0];
        let cfg = DensifyConfig::default();
        let report = densify_and_prune(&mut g, &mut adam, &mut stats, 3.0, &cfg, true, &mut Rng::new(1)).unwrap();
        // 1 is larger than 0.1·extent in the world, 2 is transparent, 3 is too wide on screen.
        assert_eq!(report.pruned, 3);
        assert_eq!(g.len(), 1);
    }

    #[test]
    fn opacity_reset_caps_at_one_percent() {
        let (mut g, mut adam) = toy();
        reset_opacity(&mut g, &mut adam).unwrap();
        for &o in &g.raw_opacities {
            assert!(sigmoid(o) <= 0.010001);
        }
        assert!((sigmoid(g.raw_opacities[2]) - sigmoid(-8.0)).abs() < 1e-9, "lower opacities are kept");
    }
}
