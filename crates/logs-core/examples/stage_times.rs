//! Median time of each rendering stage and of the composite passes the benchmarks time, on the benchmarks'
//! fixed-seed scenes (a profiling aid, not a benchmark):
//! `cargo run --release -p logs-core --example stage_times [frustum|room] [runs] [only]` (default `frustum 9`;
//! `only` times just the case of that name, or with a trailing `*` those starting with it, e.g. for instruction counts under callgrind).
//! Lines are `name  milliseconds`, so two builds can be run alternately and compared.

use std::hint::black_box;
use std::time::Instant;

use logs_core::grad::{backward, backward_pose, project, rasterize::rasterize_backward, ImageCotangents};
use logs_core::refine::{damped_step, Level, Objective, Query, RefineOptions};
use logs_core::render::{self, render, tiles, RenderSettings};
use logs_core::rng::Rng;
use logs_core::se3::{exp, Pose};
use logs_core::synthetic::benchmark_scene;
use nalgebra::Vector6;

fn median_ms<R>(runs: usize, mut f: impl FnMut() -> R) -> f64 {
    black_box(f());
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            black_box(f());
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let scene = args.first().map_or("frustum", |s| s.as_str());
    let runs: usize = args.get(1).map_or(9, |s| s.parse().expect("runs must be a number"));
    let only = args.get(2).cloned().unwrap_or_default();
    let pose = Pose::identity();
    let (camera, g) = benchmark_scene(scene).unwrap_or_else(|| panic!("unknown scene {scene:?} (frustum or room)"));
    let settings = RenderSettings::default();
    let mut rng = Rng::new(7);
    let v_color: Vec<f32> = (0..3 * camera.num_pixels()).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    let v_depth: Vec<f32> = (0..camera.num_pixels()).map(|_| rng.uniform(-0.1, 0.1) as f32).collect();
    let cot = ImageCotangents { v_color: &v_color, v_depth: Some(&v_depth), v_occupancy: None };
    let (_, state) = render(&g, &camera, &pose, &settings);
    let sg = rasterize_backward(&state, &cot);
    println!(
        "# scene {scene}, {} Gaussians, {} tile entries, {} threads",
        g.len(),
        state.bins.ids.len(),
        rayon::current_num_threads()
    );

    let selected = |name: &str| match only.strip_suffix('*') {
        Some(prefix) => name.starts_with(prefix),
        None => only.is_empty() || name == only,
    };
    let report = |name: &str, ms: f64| println!("{name:<22} {ms:8.2}");
    if selected("project") {
        report("project", median_ms(runs, || black_box(render::project::project(&g, &camera, &pose, &settings))));
    }
    let prepared = render::project::Prepared::new(&g);
    if selected("project_prepared") {
        report(
            "project_prepared",
            median_ms(runs, || black_box(render::project::project_prepared(&g, &prepared, &camera, &pose, &settings))),
        );
    }
    if selected("bin") {
        report("bin", median_ms(runs, || black_box(tiles::bin(&state.splats, &camera))));
    }
    if selected("rasterize") {
        report(
            "rasterize",
            median_ms(runs, || black_box(render::rasterize::rasterize(&state.splats, &state.bins, &camera, [0.0; 3]))),
        );
    }
    if selected("raster_bwd") {
        report("raster_bwd", median_ms(runs, || black_box(rasterize_backward(&state, &cot))));
    }
    if selected("project_bwd") {
        report("project_bwd", median_ms(runs, || black_box(project::project_backward(&g, &state, &sg))));
    }
    if selected("project_bwd_pose") {
        report("project_bwd_pose", median_ms(runs, || black_box(project::project_backward_pose(&g, &state, &sg))));
    }
    if selected("forward") {
        report("forward", median_ms(runs, || black_box(render(&g, &camera, &pose, &settings))));
    }
    if selected("forward_prepared") {
        report(
            "forward_prepared",
            median_ms(runs, || black_box(render::render_prepared(&g, &prepared, &camera, &pose, &settings, None))),
        );
    }
    if selected("forward_backward") {
        report(
            "forward_backward",
            median_ms(runs, || {
                let (_, state) = render(&g, &camera, &pose, &settings);
                black_box(backward(&g, &state, &cot).unwrap())
            }),
        );
    }
    if selected("forward_backward_pose") {
        report(
            "forward_backward_pose",
            median_ms(runs, || {
                let (_, state) = render(&g, &camera, &pose, &settings);
                black_box(backward_pose(&g, &state, &cot).unwrap())
            }),
        );
    }

    if !selected("gauss_newton_iteration") && !selected("adam_iteration") {
        return;
    }
    // One refinement iteration of each optimiser from 2 cm / 1° off the pose the query was rendered at.
    let (query, _) = render(&g, &camera, &pose, &settings);
    let (t, r) = (0.02, 1f64.to_radians());
    let init = exp(&Vector6::new(0.6 * t, -0.48 * t, 0.64 * t, 0.48 * r, -0.6 * r, 0.64 * r)).compose(&pose);
    let q = Query { color: &query.color, depth: None, keypoints: None };
    let gn = RefineOptions::gauss_newton();
    let level = Level::new(&camera, &q, 0, &gn.mask).unwrap();
    let (images, _) = render(&g, &camera, &init, &gn.settings);
    let objective = Objective::new(&level, &images.occupancy, &gn).unwrap();
    let adam = RefineOptions::adam();
    let objective_l1 = Objective::new(&level, &images.occupancy, &adam).unwrap();
    if selected("gauss_newton_iteration") {
        report(
            "gauss_newton_iteration",
            median_ms(runs, || {
                let (e, s) = objective.evaluate(&g, &init, 0.0, 0.0);
                let ne = objective.normal_equations(&g, &e, &s).unwrap();
                let inv = 1.0 / objective.count as f64;
                black_box(damped_step(&(ne.h * inv), &(ne.g * inv), 1e-4, 8))
            }),
        );
    }
    if selected("adam_iteration") {
        report(
            "adam_iteration",
            median_ms(runs, || {
                let (e, s) = objective_l1.evaluate(&g, &init, 0.0, 0.0);
                black_box(objective_l1.gradient(&g, &e, &s).unwrap())
            }),
        );
    }
}
