//! Mapping: optimising a Gaussian map on posed images (METHOD.md §1.3–1.4).
//!
//! [`Trainer`] runs the reference 3DGS schedule on the CPU: each iteration renders one training view (a fixed
//! shuffled order per epoch, seeded), applies `0.8·L1 + 0.2·D-SSIM` on colour, `+ λ_depth·L1(D, D̄)` where the
//! view has sensor depth and `+ λ_pearson·(1 − Pearson(D, D̂))` where it has a depth prior, back-propagates,
//! and takes one Adam step per parameter array (positions on the exponential schedule scaled by the scene
//! extent). Every `pseudo_every` iterations one pseudo view (an interpolated pose with a depth prior) adds
//! the Pearson loss only. Density control runs every `densify_every` iterations inside
//! `[densify_from, densify_until)`, opacities are reset every `opacity_reset_every`, and the evaluated SH
//! degree rises by one every `sh_increase_every` up to the map's degree. D is `Σ z·α·T` as rendered. With
//! `exposure_lr > 0` each view's colour loss compares `e^{a_k}·C + b_k` of the render, its `(a_k, b_k)`
//! optimised along ([`exposure`]); with 0 (the default) the render itself, as 3DGS.
//!
//! - [`densify`]: clone / split / prune and opacity reset.
//! - [`exposure`]: per-view exposure compensation.
//! - [`pseudo_views`]: the shortest-path ordering of the mapping poses and the interpolated pseudo views.

pub mod densify;
pub mod exposure;
pub mod pseudo_views;

use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::grad::{backward, GaussianGrads, ImageCotangents};
use crate::loss::{color_loss, depth_l1, pearson_depth, ColorWeights, Dims, Grad, SsimWorkspace};
use crate::optim::{lr_3dgs, Adam, AdamConfig, AdamGroup, ExponentialLr};
use crate::render::{render, RenderSettings};
use crate::rng::Rng;
use crate::se3::Pose;
use crate::{input_error, Result};
use densify::{densify_and_prune, reset_opacity, DensifyConfig, DensifyReport, DensifyStats};
use exposure::Exposures;

/// One posed training image. Images are `[H, W, 3]` in [0, 1]; depths `[H, W]` in metres, 0 = invalid.
#[derive(Clone, Debug)]
pub struct TrainView {
    pub camera: Camera,
    pub cam_from_world: Pose,
    pub color: Vec<f32>,
    pub depth: Option<Vec<f32>>,
    pub depth_prior: Option<Vec<f32>>,
}

/// A pseudo view: a pose between mapping views with a depth prior for the Pearson loss.
#[derive(Clone, Debug)]
pub struct PseudoTarget {
    pub camera: Camera,
    pub cam_from_world: Pose,
    pub depth_prior: Vec<f32>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    pub iterations: u64,
    pub lambda_dssim: f64,
    pub lambda_depth: f64,
    pub lambda_pearson: f64,
    pub pseudo_every: u64,
    pub densify_from: u64,
    pub densify_until: u64,
    pub densify_every: u64,
    pub opacity_reset_every: u64,
    pub sh_increase_every: u64,
    pub densify: DensifyConfig,
    pub background: [f32; 3],
    /// Position learning rates (before scaling by the extent) and the other rates, per parameter array.
    pub position_lr: (f64, f64),
    pub sh_lr: f64,
    pub opacity_lr: f64,
    pub scaling_lr: f64,
    pub rotation_lr: f64,
    /// Learning rate of the per-view exposures `(a, b)` (0 = no exposure compensation).
    pub exposure_lr: f64,
    pub seed: u64,
}

impl Default for TrainConfig {
    /// The reference 3DGS schedule (30k iterations) with the LoGS loss weights.
    fn default() -> Self {
        Self {
            iterations: 30_000,
            lambda_dssim: 0.2,
            lambda_depth: 0.05,
            lambda_pearson: 0.01,
            pseudo_every: 20,
            densify_from: 500,
            densify_until: 15_000,
            densify_every: 100,
            opacity_reset_every: 3000,
            sh_increase_every: 1000,
            densify: DensifyConfig::default(),
            background: [0.0; 3],
            position_lr: (lr_3dgs::POSITION_INIT, lr_3dgs::POSITION_FINAL),
            sh_lr: lr_3dgs::FEATURE,
            opacity_lr: lr_3dgs::OPACITY,
            scaling_lr: lr_3dgs::SCALING,
            rotation_lr: lr_3dgs::ROTATION,
            exposure_lr: 0.0,
            seed: 0,
        }
    }
}

/// What one iteration did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepReport {
    pub iteration: u64,
    pub view: usize,
    pub loss: f64,
    pub l1: f64,
    pub num_gaussians: usize,
    pub densified: Option<DensifyReport>,
    pub opacity_reset: bool,
}

pub struct Trainer {
    pub gaussians: Gaussians,
    pub config: TrainConfig,
    /// Iterations done so far (a resumed run starts from its checkpoint's count).
    pub iteration: u64,
    /// 1.1 × the largest distance of a camera centre from their mean (3DGS `cameras_extent`).
    pub extent: f64,
    views: Vec<TrainView>,
    pseudo: Vec<PseudoTarget>,
    adam: Adam,
    stats: DensifyStats,
    position_lr: ExponentialLr,
    rng: Rng,
    order: Vec<usize>,
    ssim: SsimWorkspace<f32>,
    /// With `exposure_lr > 0`.
    exposures: Option<Exposures>,
}

/// 3DGS's scene extent from the camera centres.
pub fn camera_extent(poses: &[Pose]) -> f64 {
    let centers: Vec<_> = poses.iter().map(|p| p.camera_center()).collect();
    let mean = centers.iter().fold(nalgebra::Vector3::zeros(), |a, c| a + c) / centers.len().max(1) as f64;
    let radius = centers.iter().map(|c| (c - mean).norm()).fold(0.0, f64::max);
    // A single view (or coincident centres) still needs a positive scale.
    1.1 * radius.max(1e-2)
}

fn check_view(k: usize, camera: &Camera, color_len: usize, depth: &[Option<&Vec<f32>>]) -> Result<()> {
    let n = camera.num_pixels();
    if color_len != 3 * n {
        return Err(input_error!("training view {k}: colour has {color_len} values, expected {} (H·W·3)", 3 * n));
    }
    for d in depth.iter().flatten() {
        if d.len() != n {
            return Err(input_error!("training view {k}: a depth map has {} values, expected {n} (H·W)", d.len()));
        }
    }
    Ok(())
}

impl Trainer {
    pub fn new(
        gaussians: Gaussians,
        views: Vec<TrainView>,
        pseudo: Vec<PseudoTarget>,
        config: TrainConfig,
    ) -> Result<Self> {
        gaussians.validate()?;
        if views.is_empty() {
            return Err(input_error!("training needs at least one view"));
        }
        if gaussians.is_empty() {
            return Err(input_error!("training needs at least one initial Gaussian"));
        }
        for (name, value) in [
            ("lambda_depth", config.lambda_depth),
            ("lambda_pearson", config.lambda_pearson),
            ("lambda_dssim", config.lambda_dssim),
            ("exposure_lr", config.exposure_lr),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(input_error!("{name} must be a finite number >= 0, got {value}"));
            }
        }
        if config.lambda_dssim > 1.0 {
            return Err(input_error!("lambda_dssim must be at most 1, got {}", config.lambda_dssim));
        }
        for (k, v) in views.iter().enumerate() {
            check_view(k, &v.camera, v.color.len(), &[v.depth.as_ref(), v.depth_prior.as_ref()])?;
        }
        for (k, p) in pseudo.iter().enumerate() {
            if p.depth_prior.len() != p.camera.num_pixels() {
                return Err(input_error!("pseudo view {k}: the depth prior does not match its camera"));
            }
        }
        let extent = camera_extent(&views.iter().map(|v| v.cam_from_world).collect::<Vec<_>>());
        let n = gaussians.len();
        let k3 = gaussians.num_sh_coeffs() * 3;
        let cfg = AdamConfig::default();
        let mut adam = Adam::new();
        adam.add_group(AdamGroup::new("means", n, 3, config.position_lr.0 * extent, cfg)?)?;
        adam.add_group(AdamGroup::new("log_scales", n, 3, config.scaling_lr, cfg)?)?;
        adam.add_group(AdamGroup::new("quats", n, 4, config.rotation_lr, cfg)?)?;
        adam.add_group(AdamGroup::new("raw_opacities", n, 1, config.opacity_lr, cfg)?)?;
        let sh_scales = lr_3dgs::sh_column_scales(gaussians.num_sh_coeffs());
        adam.add_group(AdamGroup::new("sh", n, k3, config.sh_lr, cfg)?.with_column_scales(sh_scales)?)?;
        let position_lr =
            ExponentialLr::new(config.position_lr.0 * extent, config.position_lr.1 * extent, config.iterations.max(1))?;
        let exposures = (config.exposure_lr > 0.0)
            .then(|| Exposures::new(vec![[0.0; 2]; views.len()], config.exposure_lr))
            .transpose()?;
        Ok(Self {
            stats: DensifyStats::new(n),
            rng: Rng::new(config.seed),
            gaussians,
            iteration: 0,
            extent,
            views,
            pseudo,
            adam,
            position_lr,
            order: Vec::new(),
            ssim: SsimWorkspace::new(),
            exposures,
            config,
        })
    }

    /// Start the views' exposures at `values` (one `(a, b)` per view: a resumed run); an input error without
    /// exposure compensation or for another number of views.
    pub fn with_exposures(mut self, values: Vec<[f32; 2]>) -> Result<Self> {
        if self.exposures.is_none() {
            return Err(input_error!("exposures given, but exposure compensation is off (exposure_lr = 0)"));
        }
        if values.len() != self.views.len() {
            return Err(input_error!("{} exposures given for {} training views", values.len(), self.views.len()));
        }
        self.exposures = Some(Exposures::new(values, self.config.exposure_lr)?);
        Ok(self)
    }

    /// The views' `(a, b)`, when exposure compensation is on.
    pub fn exposures(&self) -> Option<&[[f32; 2]]> {
        self.exposures.as_ref().map(Exposures::values)
    }

    fn next_view(&mut self) -> usize {
        if self.order.is_empty() {
            self.order = (0..self.views.len()).collect();
            // Fisher–Yates with the seeded generator: a fixed order per epoch.
            for i in (1..self.order.len()).rev() {
                let j = (self.rng.next_u64() % (i as u64 + 1)) as usize;
                self.order.swap(i, j);
            }
        }
        self.order.pop().expect("refilled above")
    }

    fn settings(&self) -> RenderSettings {
        let sh_degree_limit = match self.config.sh_increase_every {
            0 => 3,
            every => (self.iteration / every) as usize,
        };
        RenderSettings { background: self.config.background, sh_degree_limit, ..Default::default() }
    }

    /// Render view `k` (a training view) and return its loss terms, the parameter gradients and those of the
    /// view's exposure (when on).
    fn view_gradients(&mut self, k: usize) -> Result<(f64, f64, GaussianGrads, Option<[f64; 2]>)> {
        let settings = self.settings();
        let view = &self.views[k];
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let (images, state) = render(&self.gaussians, &view.camera, &view.cam_from_world, &settings);
        let weights = ColorWeights { l1: 1.0 - self.config.lambda_dssim, dssim: self.config.lambda_dssim };
        let mut v_color = vec![0.0f32; 3 * w * h];
        let exposure = self.exposures.as_ref().map(|e| e.of(k));
        let exposed = exposure.map(|ab| exposure::apply(&images.color, ab));
        let color = color_loss(
            &mut self.ssim,
            Dims::new(w, h, 3),
            exposed.as_deref().unwrap_or(&images.color),
            &view.color,
            None,
            weights,
            Grad::Set(&mut v_color),
        )?;
        let v_exposure = exposure.map(|ab| exposure::backward(&images.color, &mut v_color, ab));
        let mut loss = color.total;
        let mut v_depth = vec![0.0f32; w * h];
        let mut has_depth = false;
        if let Some(sensor) = &view.depth {
            let lambda = self.config.lambda_depth as f32;
            loss += lambda as f64 * depth_l1(w, h, &images.depth, sensor, Grad::Add(&mut v_depth, lambda))?;
            has_depth = true;
        }
        if let Some(prior) = &view.depth_prior {
            let lambda = self.config.lambda_pearson as f32;
            loss += lambda as f64 * pearson_depth(w, h, &images.depth, prior, Grad::Add(&mut v_depth, lambda))?;
            has_depth = true;
        }
        let cot = ImageCotangents {
            v_color: &v_color,
            v_depth: if has_depth { Some(&v_depth) } else { None },
            v_occupancy: None,
        };
        let sg = crate::grad::rasterize::rasterize_backward(&state, &cot);
        self.stats.add_view(&state.splats, &sg.v_mean2d, view.camera.width, view.camera.height);
        let (grads, _) = crate::grad::project::project_backward(&self.gaussians, &state, &sg);
        Ok((loss, color.l1, grads, v_exposure))
    }

    /// Gradients of the Pearson loss on one pseudo view.
    fn pseudo_gradients(&mut self) -> Result<Option<GaussianGrads>> {
        if self.pseudo.is_empty() {
            return Ok(None);
        }
        let k = (self.rng.next_u64() % self.pseudo.len() as u64) as usize;
        let settings = self.settings();
        let p = &self.pseudo[k];
        let (w, h) = (p.camera.width as usize, p.camera.height as usize);
        let (images, state) = render(&self.gaussians, &p.camera, &p.cam_from_world, &settings);
        let lambda = self.config.lambda_pearson as f32;
        let mut v_depth = vec![0.0f32; w * h];
        pearson_depth(w, h, &images.depth, &p.depth_prior, Grad::Add(&mut v_depth, lambda))?;
        let v_color = vec![0.0f32; 3 * w * h];
        let cot = ImageCotangents { v_color: &v_color, v_depth: Some(&v_depth), v_occupancy: None };
        Ok(Some(backward(&self.gaussians, &state, &cot)?.0))
    }

    /// One training iteration.
    pub fn step(&mut self) -> Result<StepReport> {
        let k = self.next_view();
        let (loss, l1, mut grads, v_exposure) = self.view_gradients(k)?;
        let it = self.iteration + 1;
        if it.is_multiple_of(self.config.pseudo_every) {
            if let Some(extra) = self.pseudo_gradients()? {
                add_grads(&mut grads, &extra);
            }
        }
        self.adam.set_lr("means", self.position_lr.at(self.iteration))?;
        let g = &mut self.gaussians;
        self.adam.step("means", g.means.as_flattened_mut(), grads.v_means.as_flattened())?;
        self.adam.step("log_scales", g.log_scales.as_flattened_mut(), grads.v_log_scales.as_flattened())?;
        self.adam.step("quats", g.quats.as_flattened_mut(), grads.v_quats.as_flattened())?;
        self.adam.step("raw_opacities", &mut g.raw_opacities, &grads.v_raw_opacities)?;
        self.adam.step("sh", &mut g.sh, &grads.v_sh)?;
        if let (Some(exposures), Some(v)) = (self.exposures.as_mut(), v_exposure) {
            exposures.step(k, v)?;
        }
        self.iteration = it;

        let cfg = &self.config;
        let mut report = StepReport { iteration: it, view: k, loss, l1, ..Default::default() };
        if it < cfg.densify_until {
            if it > cfg.densify_from && it.is_multiple_of(cfg.densify_every) {
                let prune_large = it > cfg.opacity_reset_every;
                report.densified = Some(densify_and_prune(
                    &mut self.gaussians,
                    &mut self.adam,
                    &mut self.stats,
                    self.extent as f32,
                    &cfg.densify,
                    prune_large,
                    &mut self.rng,
                )?);
            }
            if it.is_multiple_of(cfg.opacity_reset_every) {
                reset_opacity(&mut self.gaussians, &mut self.adam)?;
                report.opacity_reset = true;
            }
        }
        report.num_gaussians = self.gaussians.len();
        Ok(report)
    }
}

fn add_grads(acc: &mut GaussianGrads, extra: &GaussianGrads) {
    let add = |a: &mut [f32], b: &[f32]| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
    add(acc.v_means.as_flattened_mut(), extra.v_means.as_flattened());
    add(acc.v_log_scales.as_flattened_mut(), extra.v_log_scales.as_flattened());
    add(acc.v_quats.as_flattened_mut(), extra.v_quats.as_flattened());
    add(&mut acc.v_raw_opacities, &extra.v_raw_opacities);
    add(&mut acc.v_sh, &extra.v_sh);
}

/// Peak signal-to-noise ratio (dB) of an image in [0, 1] against a reference.
pub fn psnr(image: &[f32], reference: &[f32]) -> f64 {
    let mse = image.iter().zip(reference).map(|(a, b)| ((a.clamp(0.0, 1.0) - b) as f64).powi(2)).sum::<f64>()
        / image.len().max(1) as f64;
    -10.0 * mse.max(1e-20).log10()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::exp;
    use crate::synthetic::room_scene;
    use nalgebra::Vector6;

    #[test]
    fn training_improves_the_training_views_of_a_synthetic_room() {
        let camera = Camera::new(60.0, 60.0, 32.0, 24.0, 64, 48).unwrap();
        let poses: Vec<Pose> = (0..4)
            .map(|k| exp(&Vector6::new(0.1 * k as f64, -0.05 * k as f64, 0.0, 0.0, 0.08 * k as f64, 0.0)))
            .collect();
        // Ground truth: a dense room; start: a sparse, blurred version of it (colours and positions off).
        let truth = room_scene(1, 12_000, 1, &camera, &poses[0]);
        let settings = RenderSettings::default();
        let views: Vec<TrainView> = poses
            .iter()
            .map(|p| TrainView {
                camera,
                cam_from_world: *p,
                color: render(&truth, &camera, p, &settings).0.color,
                depth: None,
                depth_prior: None,
            })
            .collect();
        let mut init = room_scene(2, 3000, 1, &camera, &poses[0]);
        let mut rng = Rng::new(5);
        for (m, s) in init.means.iter_mut().zip(init.sh.chunks_exact_mut(12)) {
            m.iter_mut().for_each(|v| *v += 0.02 * rng.normal() as f32);
            s[..3].iter_mut().for_each(|v| *v = 0.0);
        }
        let before: f64 =
            views.iter().map(|v| psnr(&render(&init, &camera, &v.cam_from_world, &settings).0.color, &v.color)).sum();
        let config = TrainConfig { iterations: 300, densify_from: 50, densify_until: 250, ..Default::default() };
        let mut trainer = Trainer::new(init, views.clone(), Vec::new(), config).unwrap();
        let mut densified = 0;
        for _ in 0..300 {
            let report = trainer.step().unwrap();
            densified += report.densified.map_or(0, |d| d.cloned + d.split);
        }
        let after: f64 = views
            .iter()
            .map(|v| psnr(&render(&trainer.gaussians, &camera, &v.cam_from_world, &settings).0.color, &v.color))
            .sum();
        assert!(after > before + 4.0 * 3.0, "mean PSNR {:.2} dB → {:.2} dB", before / 4.0, after / 4.0);
        assert!(densified > 0, "density control never added a Gaussian");
        trainer.gaussians.validate().unwrap();
    }

    #[test]
    fn extent_is_scaled_camera_spread() {
        let poses = [Pose::identity(), exp(&Vector6::new(2.0, 0.0, 0.0, 0.0, 0.0, 0.0))];
        assert!((camera_extent(&poses) - 1.1).abs() < 1e-12);
    }

    #[test]
    fn loss_weights_must_be_finite_and_non_negative() {
        let camera = Camera::new(60.0, 60.0, 32.0, 24.0, 64, 48).unwrap();
        let pose = Pose::identity();
        let scene = room_scene(1, 500, 0, &camera, &pose);
        let color = render(&scene, &camera, &pose, &RenderSettings::default()).0.color;
        let view = || TrainView { camera, cam_from_world: pose, color: color.clone(), depth: None, depth_prior: None };
        let bad = [
            TrainConfig { lambda_depth: -0.5, ..TrainConfig::default() },
            TrainConfig { lambda_pearson: f64::NAN, ..TrainConfig::default() },
            TrainConfig { lambda_dssim: 1.5, ..TrainConfig::default() },
        ];
        for (config, name) in bad.into_iter().zip(["lambda_depth", "lambda_pearson", "lambda_dssim"]) {
            let err = Trainer::new(scene.clone(), vec![view()], vec![], config).err().expect("accepted a bad weight");
            assert!(err.to_string().contains(name), "{err}");
        }
        assert!(Trainer::new(scene, vec![view()], vec![], TrainConfig { lambda_depth: 0.5, ..TrainConfig::default() })
            .is_ok());
    }
}
