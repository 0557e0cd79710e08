//! Pose refinement on the synthetic textured room: a query rendered at a known pose, a start perturbed by a few
//! cm and degrees, and both optimisers must find the pose again.
//!
//! Scene: 160×120 pixels (f = 140, a 60° field of view), 40k Gaussians, SH degree 3. The room's Gaussians are
//! about a pixel wide at this size, so with 20k of them only 27 % of the pixels reach the occupancy 0.99 of
//! `M_occ` (and, edges being where coverage is thin, 2 % of the gradient mask); 40k cover 82 %, the way a trained
//! map covers its views.
//!
//! Thresholds. The query is rendered by the same renderer at the true pose, so the true pose is the exact
//! optimum up to f32 rendering noise: Gauss-Newton converges to micrometres (measured: < 0.01 mm, < 0.001°),
//! and is held to 0.5 mm and 0.01°. Adam with the paper's learning rate (1e-3) moves each tangent component by
//! at most about 1e-3 per step (1 mm, 0.057°) and oscillates on that scale around the optimum; its bar is the
//! brief's 5 mm and 0.1°, with 100 iterations (50 are not enough to cover 2 cm at 1 mm per step).

use logs_core::mask::MaskOptions;
use std::ops::ControlFlow;

use logs_core::refine::{
    refine, refine_prepared, AdamOptions, Level, Objective, Query, RefineOptions, RefineResult, Status,
};
use logs_core::render::project::Prepared;
use logs_core::render::{render, Images, RenderSettings};
use logs_core::se3::{exp, Pose};
use logs_core::synthetic::room_scene;
use logs_core::{Camera, Gaussians};
use nalgebra::Vector6;

struct Scene {
    camera: Camera,
    truth: Pose,
    gaussians: Gaussians,
    query: Images,
}

fn scene() -> Scene {
    let camera = Camera::new(140.0, 140.0, 80.0, 60.0, 160, 120).unwrap();
    let truth = exp(&Vector6::new(0.1, -0.05, 0.2, 0.05, 0.1, -0.03));
    let gaussians = room_scene(7, 40_000, 3, &camera, &truth);
    let (query, _) = render(&gaussians, &camera, &truth, &RenderSettings::default());
    Scene { camera, truth, gaussians, query }
}

/// Distance between camera centres and the angle of `R_a R_bᵀ` (degrees).
fn errors(a: &Pose, b: &Pose) -> (f64, f64) {
    let t = (a.camera_center() - b.camera_center()).norm();
    let r = a.rotation * b.rotation.transpose();
    (t, ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees())
}

/// The truth perturbed by `cm` centimetres and `deg` degrees along fixed unit directions.
fn perturbed(truth: &Pose, cm: f64, deg: f64, flip: f64) -> Pose {
    let (t, r) = (cm / 100.0, deg.to_radians());
    let delta = Vector6::new(0.6 * t, -0.48 * t * flip, 0.64 * t, 0.48 * r * flip, -0.6 * r, 0.64 * r);
    let pose = truth.perturbed(&delta);
    let (et, er) = errors(&pose, truth);
    assert!((et - t).abs() < 0.2 * t && (er - deg).abs() < 0.2 * deg, "perturbation {et} m, {er}°");
    pose
}

fn report(name: &str, s: &Scene, init: &Pose, r: &RefineResult) -> (f64, f64) {
    let (t0, r0) = errors(init, &s.truth);
    let (t1, r1) = errors(&r.cam_from_world, &s.truth);
    eprintln!(
        "{name}: {:.2} mm {:.4}° -> {:.4} mm {:.5}°, {} iterations, {:?}, cost {:.5} -> {:.3e}, a {:.4} b {:.4}, {} px, {:.2} s",
        t0 * 1e3,
        r0,
        t1 * 1e3,
        r1,
        r.iterations,
        r.status,
        r.initial_cost,
        r.final_cost,
        r.a,
        r.b,
        r.mask_pixels,
        r.seconds
    );
    (t1, r1)
}

fn assert_improved(r: &RefineResult) {
    assert!(r.accepted, "the refined pose must be accepted");
    assert!(r.final_cost < 0.5 * r.initial_cost, "cost {} -> {}", r.initial_cost, r.final_cost);
    assert_eq!(r.iterations, r.history.len());
}

#[test]
fn gauss_newton_recovers_perturbed_poses() {
    let s = scene();
    let q = Query { color: &s.query.color, depth: None, keypoints: None };
    for (cm, deg, flip) in [(3.0, 1.5, 1.0), (5.0, 3.0, -1.0)] {
        let init = perturbed(&s.truth, cm, deg, flip);
        let r = refine(&s.gaussians, &s.camera, &init, &q, &RefineOptions::gauss_newton()).unwrap();
        let (t, rot) = report(&format!("GN {cm} cm {deg}°"), &s, &init, &r);
        assert!(t < 5e-4 && rot < 0.01, "GN: {t} m, {rot}°");
        assert_improved(&r);
        assert!(r.iterations <= 20, "{} iterations", r.iterations);
        assert!(r.a.abs() < 1e-3 && r.b.abs() < 1e-3);
        let cov = r.covariance.expect("Gauss-Newton reports a covariance");
        assert!((cov - cov.transpose()).abs().max() <= 1e-12 * cov.abs().max());
        assert!(cov.cholesky().is_some(), "covariance must be positive definite");
    }
}

#[test]
fn gauss_newton_with_query_depth() {
    let s = scene();
    // The sensor depth of the synthetic query: the rendered depth normalised by the occupancy.
    let depth: Vec<f32> = s.query.depth.iter().zip(&s.query.occupancy).map(|(d, o)| d / o.max(1e-6)).collect();
    let q = Query { color: &s.query.color, depth: Some(&depth), keypoints: None };
    let init = perturbed(&s.truth, 4.0, 2.0, 1.0);
    let options = RefineOptions { lambda_geo: 0.01, ..RefineOptions::gauss_newton() };
    let r = refine(&s.gaussians, &s.camera, &init, &q, &options).unwrap();
    let (t, rot) = report("GN with depth", &s, &init, &r);
    assert!(t < 5e-4 && rot < 0.01, "GN with depth: {t} m, {rot}°");
    assert_improved(&r);
}

#[test]
fn adam_recovers_a_perturbed_pose() {
    let s = scene();
    let q = Query { color: &s.query.color, depth: None, keypoints: None };
    let init = perturbed(&s.truth, 2.0, 1.0, 1.0);
    let options = RefineOptions { max_iterations: 100, ..RefineOptions::adam() };
    let r = refine(&s.gaussians, &s.camera, &init, &q, &options).unwrap();
    let (t, rot) = report("Adam 2 cm 1°", &s, &init, &r);
    assert!(t < 5e-3 && rot < 0.1, "Adam: {t} m, {rot}°");
    assert_improved(&r);
    assert!(r.covariance.is_none());
    assert!(r.history.iter().all(|h| h.accepted && h.damping == 1e-3));
    // Best-iterate tracking: the returned cost is the lowest of every iterate (the history holds the costs
    // of the iterates steps started from; the last iterate's cost is the best or not smaller than it).
    let best_seen = r.history.iter().map(|h| h.cost).fold(f64::INFINITY, f64::min);
    assert!(r.final_cost <= best_seen * 1.05 + 1e-9, "{} vs best seen {best_seen}", r.final_cost);
}

#[test]
fn brightness_is_recovered_with_a_keypoint_mask() {
    let s = scene();
    let (a_true, b_true) = (-0.2f64, 0.05f64);
    let color: Vec<f32> = s.query.color.iter().map(|&c| (a_true.exp() * c as f64 + b_true) as f32).collect();
    // M_fea only: 11×11 windows around a grid of "keypoints".
    let keypoints: Vec<[f64; 2]> =
        (0..8).flat_map(|i| (0..6).map(move |j| [10.0 + 20.0 * i as f64, 10.0 + 20.0 * j as f64])).collect();
    let q = Query { color: &color, depth: None, keypoints: Some(&keypoints) };
    let options = RefineOptions {
        mask: MaskOptions { gradient: None, feature_radius: 5, ..Default::default() },
        ..Default::default()
    };
    let init = perturbed(&s.truth, 3.0, 1.5, -1.0);
    let r = refine(&s.gaussians, &s.camera, &init, &q, &options).unwrap();
    let (t, rot) = report("GN brightness", &s, &init, &r);
    assert!(t < 5e-4 && rot < 0.01, "GN brightness: {t} m, {rot}°");
    assert!((r.a - a_true).abs() < 1e-3 && (r.b - b_true).abs() < 1e-3, "a {} b {}", r.a, r.b);
    assert_improved(&r);
    assert!(r.mask_pixels <= 48 * 121 && r.mask_pixels > 48 * 121 / 2, "{} mask pixels", r.mask_pixels);
}

#[test]
fn empty_mask_returns_the_initial_pose() {
    let s = scene();
    let flat = vec![0.4f32; 3 * s.camera.num_pixels()];
    let init = perturbed(&s.truth, 3.0, 1.5, 1.0);
    for options in [RefineOptions::gauss_newton(), RefineOptions::adam()] {
        let q = Query { color: &flat, depth: None, keypoints: None };
        let r = refine(&s.gaussians, &s.camera, &init, &q, &options).unwrap();
        assert_eq!(r.status, Status::EmptyMask);
        assert_eq!(r.status.as_str(), "empty_mask");
        assert!(!r.accepted && r.cam_from_world == init && r.iterations == 0 && r.covariance.is_none());
        assert!(r.initial_cost.is_nan() && r.final_cost.is_nan() && r.mask_pixels == 0);
    }
    // Occupancy can empty it too: no Gaussian in view.
    let q = Query { color: &s.query.color, depth: None, keypoints: None };
    let r = refine(&Gaussians::default(), &s.camera, &init, &q, &RefineOptions::default()).unwrap();
    assert_eq!(r.status, Status::EmptyMask);
}

#[test]
fn a_refinement_that_does_not_lower_the_cost_is_rejected() {
    let s = scene();
    let q = Query { color: &s.query.color, depth: None, keypoints: None };
    let init = perturbed(&s.truth, 1.0, 0.5, 1.0);
    // Learning rate 0.3: every step jumps 30 cm / 17°, far worse than the start.
    let options = RefineOptions {
        max_iterations: 2,
        adam: AdamOptions { lr: 0.3, ..Default::default() },
        ..RefineOptions::adam()
    };
    let r = refine(&s.gaussians, &s.camera, &init, &q, &options).unwrap();
    assert!(!r.accepted);
    assert_eq!(r.cam_from_world, init);
    assert_eq!((r.a, r.b), (0.0, 0.0));
    assert_eq!(r.final_cost, r.initial_cost);
    assert_eq!(r.iterations, 2);
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let s = scene();
    let q = Query { color: &s.query.color, depth: None, keypoints: None };
    let init = perturbed(&s.truth, 2.0, 1.0, 1.0);
    let options = RefineOptions { max_iterations: 3, pyramid_levels: 1, ..RefineOptions::gauss_newton() };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| refine(&s.gaussians, &s.camera, &init, &q, &options).unwrap())
    };
    let (one, three) = (run(1), run(3));
    assert_eq!(one.cam_from_world, three.cam_from_world);
    assert_eq!(one.covariance, three.covariance);
    assert_eq!(
        one.history.iter().map(|h| h.cost).collect::<Vec<_>>(),
        three.history.iter().map(|h| h.cost).collect::<Vec<_>>()
    );
}

#[test]
fn bad_inputs_are_errors() {
    let s = scene();
    let init = s.truth;
    let short = vec![0.5f32; 10];
    let q = Query { color: &short, depth: None, keypoints: None };
    assert!(refine(&s.gaussians, &s.camera, &init, &q, &RefineOptions::default()).is_err());
    let depth = vec![1.0f32; 7];
    let q = Query { color: &s.query.color, depth: Some(&depth), keypoints: None };
    assert!(refine(&s.gaussians, &s.camera, &init, &q, &RefineOptions::default()).is_err());
    let q = Query { color: &s.query.color, depth: None, keypoints: Some(&[[f64::NAN, 3.0]]) };
    assert!(refine(&s.gaussians, &s.camera, &init, &q, &RefineOptions::default()).is_err());
    let q = Query { color: &s.query.color, depth: None, keypoints: None };
    for bad in [
        RefineOptions { pyramid_levels: 0, ..Default::default() },
        RefineOptions { lambda_geo: -1.0, ..Default::default() },
        RefineOptions { adam: AdamOptions { lr: 0.0, ..Default::default() }, ..RefineOptions::adam() },
    ] {
        assert!(refine(&s.gaussians, &s.camera, &init, &q, &bad).is_err(), "{bad:?}");
    }
}

#[test]
fn the_covariance_is_that_of_the_returned_pose() {
    // H comes from the last linearisation point, one stopping step from the returned pose, and σ² from the
    // returned pose: both must agree with the normal equations made at the returned pose itself. Without
    // noise the misfit at the returned pose is small, and σ² of the point before it would be far larger;
    // with noise the residuals have a floor, as a real map's misfit does.
    let s = scene();
    for noise in [0.0f32, 0.05] {
        let noisy: Vec<f32> = s
            .query
            .color
            .iter()
            .enumerate()
            .map(|(k, &c)| c + noise * (((k as u64 * 2_654_435_761) % 1000) as f32 / 500.0 - 1.0))
            .collect();
        let q = Query { color: &noisy, depth: None, keypoints: None };
        // One level: its mask is that of the initial pose's render, which the reference below makes again.
        let options = RefineOptions { pyramid_levels: 1, ..RefineOptions::gauss_newton() };
        let init = perturbed(&s.truth, 2.0, 1.0, 1.0);
        let r = refine(&s.gaussians, &s.camera, &init, &q, &options).unwrap();
        assert!(r.accepted && r.status == Status::Converged);
        let cov = r.covariance.expect("Gauss-Newton reports a covariance");

        let level = Level::new(&s.camera, &q, 0, &options.mask).unwrap();
        let (at_init, _) = render(&s.gaussians, &s.camera, &init, &RenderSettings::default());
        let objective = Objective::new(&level, &at_init.occupancy, &options).unwrap();
        let (eval, state) = objective.evaluate(&s.gaussians, &r.cam_from_world, r.a, r.b);
        let ne = objective.normal_equations(&s.gaussians, &eval, &state).unwrap();
        let sigma2 = ne.weighted_squares / (ne.residuals - 8) as f64;
        let reference = ne.h.cholesky().unwrap().inverse().fixed_view::<6, 6>(0, 0) * sigma2;
        for k in 0..6 {
            let ratio = cov[(k, k)] / reference[(k, k)];
            assert!((ratio - 1.0).abs() < 0.02, "noise {noise}, variance {k}: {ratio} × that at the returned pose");
        }
    }
}

#[test]
fn a_prepared_projection_made_once_gives_the_same_refinements() {
    let s = scene();
    let q = Query { color: &s.query.color, depth: None, keypoints: None };
    let options = RefineOptions { max_iterations: 3, ..RefineOptions::gauss_newton() };
    let prepared = Prepared::new(&s.gaussians);
    for (cm, deg) in [(2.0, 1.0), (3.0, 1.5)] {
        let init = perturbed(&s.truth, cm, deg, 1.0);
        let plain = refine(&s.gaussians, &s.camera, &init, &q, &options).unwrap();
        let reused =
            refine_prepared(&s.gaussians, &prepared, &s.camera, &init, &q, &options, |_| ControlFlow::Continue(()))
                .unwrap();
        assert_eq!((plain.cam_from_world, plain.covariance), (reused.cam_from_world, reused.covariance));
        assert_eq!(plain.history, reused.history);
    }
    let other = Prepared::new(&room_scene(8, 1000, 3, &s.camera, &s.truth));
    let err = refine_prepared(&s.gaussians, &other, &s.camera, &s.truth, &q, &options, |_| ControlFlow::Continue(()))
        .unwrap_err();
    assert!(err.to_string().contains("prepared projection is of 1000 Gaussians"), "{err}");
}
