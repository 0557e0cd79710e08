//! Rendering benchmarks on fixed-seed synthetic scenes: 100k Gaussians, 640×480, SH degree 3.
//! `cargo bench -p logs-core --bench render`; medians are what the issues quote. `python -m logs bench
//! --synthetic 100000 --width 640 --height 480 --fx 499.2` times the same frustum scene and cases through the
//! Python API (the refinement iterations are in `benches/refine.rs`).

use criterion::{criterion_group, criterion_main, Criterion};
use logs_core::grad::{backward, backward_pose, ImageCotangents};
use logs_core::render::{project, rasterize, render, tiles, RenderSettings};
use logs_core::rng::Rng;
use logs_core::se3::Pose;
use logs_core::synthetic::{benchmark_scene, room_scene};
use logs_core::{Camera, Gaussians};

/// "room": 100k flat, mostly opaque Gaussians on the walls of a textured room — what a trained indoor map
/// looks like (compositing stops after a few dozen splats). "frustum": 100k Gaussians filling the view
/// frustum at depths 2–6 (`benchmark_scene("frustum")`, fx = 499.2, the scene of issue 13) — deep overlap,
/// compositing stops after a few hundred splats. "room-part": the room's walls seen by a camera 2.5× wider
/// (about 6 in 7 Gaussians outside the view), rendered by the room's camera — a map of which one view sees a
/// part, where culling what is outside the image matters.
fn scenes() -> Vec<(&'static str, Gaussians, Camera, Pose)> {
    let pose = Pose::identity();
    let (room_camera, room) = benchmark_scene("room").expect("a benchmark scene");
    let wide_camera = Camera::new(210.0, 210.0, 320.0, 240.0, 640, 480).unwrap();
    let (frustum_camera, frustum) = benchmark_scene("frustum").expect("a benchmark scene");
    vec![
        ("room", room, room_camera, pose),
        ("room-part", room_scene(42, 100_000, 3, &wide_camera, &pose), room_camera, pose),
        ("frustum", frustum, frustum_camera, pose),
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
    // The forward pass's stages: projection, binning into tiles, rasterization.
    let splats = project::project(g, &camera, &pose, &settings);
    let bins = tiles::bin(&splats, &camera);
    group.bench_function("forward_project", |b| b.iter(|| project::project(g, &camera, &pose, &settings)));
    group.bench_function("forward_bin", |b| b.iter(|| tiles::bin(&splats, &camera)));
    group.bench_function("forward_rasterize", |b| {
        b.iter(|| rasterize::rasterize(&splats, &bins, &camera, settings.background))
    });
    group.bench_function("backward_full", |b| b.iter(|| backward(g, &state, &cot).unwrap()));
    group.bench_function("backward_pose_only", |b| b.iter(|| backward_pose(g, &state, &cot).unwrap()));
    group.bench_function("forward_plus_backward_full", |b| {
        b.iter(|| {
            let (_, state) = render(g, &camera, &pose, &settings);
            backward(g, &state, &cot).unwrap()
        })
    });
    group.bench_function("forward_plus_backward_pose", |b| {
        b.iter(|| {
            let (_, state) = render(g, &camera, &pose, &settings);
            backward_pose(g, &state, &cot).unwrap()
        })
    });
    group.finish();
}

criterion_group!(render_benches, benches);
criterion_main!(render_benches);
