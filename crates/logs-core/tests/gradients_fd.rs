//! Every analytic gradient of the renderer — all five Gaussian parameter arrays and the six pose components —
//! agrees with central finite differences of the f64 reference renderer on random scenes with random
//! cotangents on colour, depth and occupancy.
//!
//! Bound, per component: `|analytic − fd| ≤ 1e-3·|fd| + 1e-4·max_k |fd_k|` over the array. The relative part is
//! the required 1e-3; the small absolute floor covers components that are sums of many f32 terms cancelling to
//! nearly zero, where f32 rounding of the backward pass (~1e-6 of the largest terms) cannot be relative to the
//! tiny total. Finite differences straddling a discontinuity of the renderer (a pixel crossing α = 1/255 or the
//! early stop) are detected through the reference's contribution signature and retried with a smaller step.

mod common;

use common::{fd_scene, random_cotangent, random_pose, small_camera};
use logs_core::grad::{backward, backward_pose, ImageCotangents};
use logs_core::render::reference::{render_reference, ReferenceImages};
use logs_core::render::{render, RenderSettings};
use logs_core::{Camera, GaussianSet};
use nalgebra::Vector6;

struct Problem {
    settings: RenderSettings,
    v_color: Vec<f32>,
    v_depth: Vec<f32>,
    v_occupancy: Vec<f32>,
}

impl Problem {
    fn loss(&self, img: &ReferenceImages) -> f64 {
        let dot = |a: &[f64], b: &[f32]| a.iter().zip(b).map(|(x, y)| x * *y as f64).sum::<f64>();
        dot(&img.color, &self.v_color) + dot(&img.depth, &self.v_depth) + dot(&img.occupancy, &self.v_occupancy)
    }

    /// Central difference of the loss along `perturb(h)`; `None` when no step keeps both sides on the smooth
    /// piece of the unperturbed render.
    fn central_difference(&self, mut eval: impl FnMut(f64) -> ReferenceImages, h0: f64) -> Option<f64> {
        let base = eval(0.0).signature;
        let mut h = h0;
        for _ in 0..6 {
            let (plus, minus) = (eval(h), eval(-h));
            if plus.signature == base && minus.signature == base {
                return Some((self.loss(&plus) - self.loss(&minus)) / (2.0 * h));
            }
            h /= 8.0;
        }
        None
    }
}

/// Compare an analytic gradient array with finite differences of each component.
fn check(name: &str, analytic: &[f32], fd: &[Option<f64>]) -> usize {
    let scale = fd.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(scale > 0.0, "{name}: every finite difference is zero, the test checks nothing");
    let mut checked = 0;
    for (k, (a, f)) in analytic.iter().zip(fd).enumerate() {
        let Some(f) = f else { continue };
        let bound = 1e-3 * f.abs() + 1e-4 * scale;
        assert!((*a as f64 - f).abs() <= bound, "{name}[{k}]: analytic {a:.6e} vs finite difference {f:.6e}");
        checked += 1;
    }
    assert!(
        checked * 10 >= analytic.len() * 9,
        "{name}: only {checked} of {} components were checkable",
        analytic.len()
    );
    checked
}

fn perturbed(g: &GaussianSet<f64>, array: usize, k: usize, h: f64) -> GaussianSet<f64> {
    let mut g = g.clone();
    match array {
        0 => g.means.as_flattened_mut()[k] += h,
        1 => g.log_scales.as_flattened_mut()[k] += h,
        2 => g.quats.as_flattened_mut()[k] += h,
        3 => g.raw_opacities[k] += h,
        _ => g.sh[k] += h,
    }
    g
}

fn check_scene(seed: u64, sh_degree: usize) {
    let camera = small_camera();
    let pose = random_pose(seed);
    let gaussians = fd_scene(seed, 10, sh_degree, &camera, &pose);
    let n = camera.num_pixels();
    let problem = Problem {
        settings: RenderSettings { background: [0.3, 0.6, 0.1], ..Default::default() },
        v_color: random_cotangent(seed, 3 * n),
        v_depth: random_cotangent(seed + 1, n),
        v_occupancy: random_cotangent(seed + 2, n),
    };
    let (_, state) = render(&gaussians, &camera, &pose, &problem.settings);
    let cot = ImageCotangents {
        v_color: &problem.v_color,
        v_depth: Some(&problem.v_depth),
        v_occupancy: Some(&problem.v_occupancy),
    };
    let (grads, v_pose) = backward(&gaussians, &state, &cot).unwrap();

    let g64 = gaussians.to_f64();
    let render64 = |g: &GaussianSet<f64>| render_reference(g, &camera, &pose, &problem.settings);
    let arrays: [(&str, &[f32]); 5] = [
        ("v_means", grads.v_means.as_flattened()),
        ("v_log_scales", grads.v_log_scales.as_flattened()),
        ("v_quats", grads.v_quats.as_flattened()),
        ("v_raw_opacities", &grads.v_raw_opacities),
        ("v_sh", &grads.v_sh),
    ];
    for (array, (name, analytic)) in arrays.iter().enumerate() {
        let fd: Vec<Option<f64>> = (0..analytic.len())
            .map(|k| problem.central_difference(|h| render64(&perturbed(&g64, array, k, h)), 1e-5))
            .collect();
        check(&format!("seed {seed} degree {sh_degree} {name}"), analytic, &fd);
    }

    let fd_pose: Vec<Option<f64>> = (0..6)
        .map(|k| {
            problem.central_difference(
                |h| {
                    render_reference(
                        &g64,
                        &camera,
                        &pose.perturbed(&Vector6::from_fn(|r, _| if r == k { h } else { 0.0 })),
                        &problem.settings,
                    )
                },
                1e-6,
            )
        })
        .collect();
    let v_pose32 = v_pose.map(|v| v as f32);
    check(&format!("seed {seed} degree {sh_degree} v_pose"), &v_pose32, &fd_pose);

    let pose_only = backward_pose(&gaussians, &state, &cot).unwrap();
    assert_eq!(pose_only, v_pose, "the pose-only path must give the full path's pose gradient");
}

#[test]
fn gradients_match_finite_differences_sh_degree_0() {
    check_scene(1, 0);
    check_scene(2, 0);
}

#[test]
fn gradients_match_finite_differences_sh_degree_1() {
    check_scene(3, 1);
}

#[test]
fn gradients_match_finite_differences_sh_degree_2() {
    check_scene(4, 2);
}

#[test]
fn gradients_match_finite_differences_sh_degree_3() {
    check_scene(5, 3);
    check_scene(6, 3);
}

#[test]
fn backward_is_identical_for_any_thread_count() {
    let camera = Camera::new(200.0, 200.0, 100.0, 80.0, 200, 160).unwrap();
    let pose = random_pose(21);
    let gaussians = fd_scene(21, 3000, 3, &camera, &pose);
    let v_color = random_cotangent(1, 3 * camera.num_pixels());
    let cot = ImageCotangents { v_color: &v_color, v_depth: None, v_occupancy: None };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let (_, state) = render(&gaussians, &camera, &pose, &RenderSettings::default());
            backward(&gaussians, &state, &cot).unwrap()
        })
    };
    let one = run(1);
    for threads in [2, 5] {
        assert!(run(threads) == one, "{threads} threads changed the gradients");
    }
}

#[test]
fn pose_gradient_matches_finite_differences_on_thin_room_gaussians() {
    // Flat Gaussians (2 mm across, 1–4 cm along the wall) seen at grazing angles near the room's corners.
    let camera = Camera::new(40.0, 40.0, 20.0, 15.0, 40, 30).unwrap();
    let pose = random_pose(2).perturbed(&Vector6::zeros());
    let pose = logs_core::se3::Pose { translation: pose.translation * 0.1, ..pose };
    let gaussians = logs_core::synthetic::room_scene(8, 300, 2, &camera, &pose);
    let n = camera.num_pixels();
    let problem = Problem {
        settings: RenderSettings::default(),
        v_color: random_cotangent(8, 3 * n),
        v_depth: random_cotangent(9, n),
        v_occupancy: random_cotangent(10, n),
    };
    let (_, state) = render(&gaussians, &camera, &pose, &problem.settings);
    let cot = ImageCotangents {
        v_color: &problem.v_color,
        v_depth: Some(&problem.v_depth),
        v_occupancy: Some(&problem.v_occupancy),
    };
    let v_pose = backward_pose(&gaussians, &state, &cot).unwrap();
    let g64 = gaussians.to_f64();
    let fd_pose: Vec<Option<f64>> = (0..6)
        .map(|k| {
            let step = |h: f64| Vector6::from_fn(|r, _| if r == k { h } else { 0.0 });
            problem.central_difference(
                |h| render_reference(&g64, &camera, &pose.perturbed(&step(h)), &problem.settings),
                1e-6,
            )
        })
        .collect();
    check("room v_pose", &v_pose.map(|v| v as f32), &fd_pose);
}
