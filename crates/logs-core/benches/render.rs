//! Rendering benchmarks on a fixed-seed synthetic scene: 100k Gaussians, 640×480, SH degree 3.
//! `cargo bench -p logs-core --bench render`; medians are what the issues quote.

use criterion::{criterion_group, criterion_main, Criterion};
use logs_core::grad::{backward, backward_pose, ImageCotangents};
use logs_core::render::{render, RenderSettings};
use logs_core::se3::Pose;
use logs_core::synthetic::{random_scene, room_scene, Rng, SceneSpec};
use logs_core::{Camera, Gaussians};

/// "room": 100k flat, mostly opaque Gaussians on the walls of a textured room — what a trained indoor map
/// looks like (compositing stops after a few dozen splats). "volume": 100k Gaussians filling the view
/// frustum at depths 1–8 m — a worst case with deep overlap and little early termination.
fn scenes() -> Vec<(&'static str, Gaussians, Camera, Pose)> {
    let camera = Camera::new(525.0, 525.0, 320.0, 240.0, 640, 480).unwrap();
    let pose = Pose::identity();
    let spec = SceneSpec {
        count: 100_000,
        sh_degree: 3,
        depth: (1.0, 8.0),
        log_scale: (-4.6, -3.0),
        raw_opacity: (-2.0, 3.0),
        sh_rest: 0.2,
    };
    vec![
        ("room", room_scene(42, 100_000, 3, &camera, &pose), camera, pose),
        ("volume", random_scene(42, &spec, &camera, &pose), camera, pose),
    ]
}

fn benches(c: &mut Criterion) {
    for (name, g, camera, pose) in scenes() {
        bench_scene(c, name, &g, &camera, &pose);
    }
}

fn bench_scene(c: &mut Criterion, name: &str, g: &Gaussians, camera: &Camera, pose: &Pose) {
    let (g, camera, pose) = (g, *camera, *pose);
    let settings = RenderSettings::default();
    let mut rng = Rng::new(7);
    let v_color: Vec<f32> = (0..3 * camera.num_pixels()).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    let v_depth: Vec<f32> = (0..camera.num_pixels()).map(|_| rng.uniform(-0.1, 0.1) as f32).collect();
    let cot = ImageCotangents { v_color: &v_color, v_depth: Some(&v_depth), v_occupancy: None };
    let (_, state) = render(g, &camera, &pose, &settings);
    eprintln!(
        "scene {name}: {} Gaussians, {} visible, {} tile intersections",
        g.len(),
        state.splats.iter().filter(|s| s.is_visible()).count(),
        state.bins.ids.len()
    );

    let mut group = c.benchmark_group(format!("{name}_100k_640x480_sh3"));
    group.sample_size(20);
    group.bench_function("forward", |b| b.iter(|| render(g, &camera, &pose, &settings)));
    group.bench_function("backward_full", |b| b.iter(|| backward(g, &state, &cot).unwrap()));
    group.bench_function("backward_pose_only", |b| b.iter(|| backward_pose(g, &state, &cot).unwrap()));
    group.bench_function("forward_plus_backward_full", |b| {
        b.iter(|| {
            let (_, state) = render(g, &camera, &pose, &settings);
            backward(g, &state, &cot).unwrap()
        })
    });
    group.finish();
}

criterion_group!(render_benches, benches);
criterion_main!(render_benches);
