//! Multi-view-stereo benchmarks: one 320×240 reference view swept against 3 sources over 96 planes (7×7 and
//! 5×5 NCC), and the consistency filter of 4 views, on grey images rendered from the fixed-seed textured room
//! (100k Gaussians). `cargo bench -p logs-core --bench mvs`; medians are what the issues quote.

use criterion::{criterion_group, criterion_main, Criterion};
use logs_core::mask::grey;
use logs_core::mvs::{self, ConsistencyOptions, PosedImage, SweepOptions};
use logs_core::render::{render, RenderSettings};
use logs_core::se3::{exp, Pose};
use logs_core::synthetic::room_scene;
use logs_core::Camera;
use nalgebra::Vector6;

fn benches(c: &mut Criterion) {
    let camera = Camera::new(262.5, 262.5, 160.0, 120.0, 320, 240).unwrap();
    // Gaussians placed for a wider view, so the walls are covered for every camera below.
    let wide = Camera::new(150.0, 150.0, 160.0, 120.0, 320, 240).unwrap();
    let g = room_scene(42, 100_000, 0, &wide, &Pose::identity());
    let poses: Vec<Pose> = [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [-0.25, 0.05, 0.0, 0.01, -0.03, 0.0],
        [0.22, -0.08, 0.05, -0.02, 0.04, 0.01],
        [0.05, 0.2, -0.05, 0.03, 0.0, -0.02],
    ]
    .iter()
    .map(|d| exp(&Vector6::from_column_slice(d)))
    .collect();
    let greys: Vec<Vec<f32>> = poses
        .iter()
        .map(|p| grey(&render(&g, &camera, p, &RenderSettings::default()).0.color, 320, 240).unwrap())
        .collect();
    let views: Vec<PosedImage> =
        poses.iter().zip(&greys).map(|(p, g)| PosedImage { camera, cam_from_world: *p, grey: g }).collect();
    let options = SweepOptions { depth_min: 0.5, depth_max: 10.0, num_planes: 96, window: 7, ..Default::default() };
    let swept = mvs::sweep(&views[0], &views[1..], &options).unwrap();
    eprintln!(
        "room 320x240, 3 sources, 96 planes: {} of {} pixels with a depth, {} threads",
        swept.num_valid(),
        camera.num_pixels(),
        rayon::current_num_threads()
    );

    let mut group = c.benchmark_group("mvs_320x240_3src_96planes");
    group.sample_size(10);
    group.bench_function("sweep_window7", |b| b.iter(|| mvs::sweep(&views[0], &views[1..], &options).unwrap()));
    let w5 = SweepOptions { window: 5, ..options };
    group.bench_function("sweep_window5", |b| b.iter(|| mvs::sweep(&views[0], &views[1..], &w5).unwrap()));
    let neighbours: Vec<Vec<usize>> = (0..4).map(|v| (0..4).filter(|&u| u != v).collect()).collect();
    let maps: Vec<_> = (0..4)
        .map(|v| {
            let sources: Vec<PosedImage> = neighbours[v].iter().map(|&n| views[n]).collect();
            mvs::sweep(&views[v], &sources, &options).unwrap()
        })
        .collect();
    let geometry: Vec<(Camera, Pose)> = poses.iter().map(|p| (camera, *p)).collect();
    let consistency = ConsistencyOptions::default();
    group.bench_function("filter_4_views", |b| {
        b.iter(|| mvs::filter(&geometry, &maps, &neighbours, &consistency).unwrap())
    });
    group.finish();
}

criterion_group!(mvs_benches, benches);
criterion_main!(mvs_benches);
