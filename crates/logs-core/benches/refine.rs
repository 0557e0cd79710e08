//! Pose-refinement benchmarks on the fixed-seed room (100k Gaussians, 640×480, SH degree 3), the query rendered
//! at the true pose and the iterate 2 cm / 1° away, the default mask (Scharr > 1.1 × median, occupancy > 0.99).
//! `cargo bench -p logs-core --bench refine`. The two iterations are also timed on the frustum scene of
//! `benches/render.rs` (what `python -m logs bench` reports as `refine_iteration_ms`).
//!
//! - `gauss_newton_iteration`: what one accepted Levenberg–Marquardt step costs — render the candidate and its
//!   cost, the per-pixel Jacobians reduced to the 8×8 normal equations, the damped solve.
//! - `adam_iteration`: one step of the authors' optimiser — render and cost, `backward_pose` of the cost's
//!   cotangents, the Adam update (negligible).
//! - The parts: `render_and_cost`, `normal_equations` (Jacobians + reduction), `gradient` (cotangents +
//!   `backward_pose`), `pose_jacobians` (full-image Jacobians, unmasked, written out).

use criterion::{criterion_group, criterion_main, Criterion};
use logs_core::jacobian::pose_jacobians;
use logs_core::refine::{damped_step, Level, Objective, Query, RefineOptions};
use logs_core::render::{render, RenderSettings};
use logs_core::se3::{exp, Pose};
use logs_core::synthetic::benchmark_scene;
use logs_core::{Camera, Gaussians};
use nalgebra::Vector6;

fn benches(c: &mut Criterion) {
    // The benchmark scenes are seen from the identity pose, which is the truth the refinements start near.
    let truth = Pose::identity();
    let (camera, g) = benchmark_scene("room").expect("a benchmark scene");
    bench_scene(c, "room", &g, &camera, &truth, true);
    let (camera, g) = benchmark_scene("frustum").expect("a benchmark scene");
    bench_scene(c, "frustum", &g, &camera, &truth, false);
}

fn bench_scene(c: &mut Criterion, name: &str, g: &Gaussians, camera: &Camera, truth: &Pose, parts: bool) {
    let (camera, truth) = (*camera, *truth);
    let (query, _) = render(g, &camera, &truth, &RenderSettings::default());
    let (t, r) = (0.02, 1f64.to_radians());
    let init = exp(&Vector6::new(0.6 * t, -0.48 * t, 0.64 * t, 0.48 * r, -0.6 * r, 0.64 * r)).compose(&truth);
    let options = RefineOptions::gauss_newton();
    let q = Query { color: &query.color, depth: None, keypoints: None };
    let level = Level::new(&camera, &q, 0, &options.mask).unwrap();
    let (images, _) = render(g, &camera, &init, &options.settings);
    let objective = Objective::new(&level, &images.occupancy, &options).unwrap();
    let adam = RefineOptions::adam();
    let objective_l1 = Objective::new(&level, &images.occupancy, &adam).unwrap();
    let (eval, state) = objective.evaluate(g, &init, 0.0, 0.0);
    eprintln!(
        "{name} 100k 640x480: {} masked pixels of {}, {} tile intersections, {} threads",
        objective.count,
        camera.num_pixels(),
        state.bins.ids.len(),
        rayon::current_num_threads()
    );

    let mut group = c.benchmark_group(format!("refine_{name}_100k_640x480_sh3"));
    group.sample_size(10);
    group.bench_function("gauss_newton_iteration", |b| {
        b.iter(|| {
            let (e, s) = objective.evaluate(g, &init, 0.0, 0.0);
            let ne = objective.normal_equations(g, &e, &s).unwrap();
            let inv = 1.0 / objective.count as f64;
            damped_step(&(ne.h * inv), &(ne.g * inv), 1e-4, 8).unwrap()
        })
    });
    group.bench_function("adam_iteration", |b| {
        b.iter(|| {
            let (e, s) = objective_l1.evaluate(g, &init, 0.0, 0.0);
            let grad = objective_l1.gradient(g, &e, &s).unwrap();
            let step = Vector6::from_fn(|k, _| -1e-3 * grad[k].signum());
            exp(&step).compose(&e.pose)
        })
    });
    if !parts {
        group.finish();
        return;
    }
    group.bench_function("render_and_cost", |b| b.iter(|| objective.evaluate(g, &init, 0.0, 0.0)));
    group.bench_function("normal_equations", |b| b.iter(|| objective.normal_equations(g, &eval, &state).unwrap()));
    group.bench_function("gradient", |b| b.iter(|| objective_l1.gradient(g, &eval, &state).unwrap()));
    group.bench_function("pose_jacobians", |b| b.iter(|| pose_jacobians(g, &state).unwrap()));
    group.finish();
}

criterion_group!(refine_benches, benches);
criterion_main!(refine_benches);
