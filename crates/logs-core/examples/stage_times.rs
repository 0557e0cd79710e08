//! Prints the median time of each rendering stage on the benchmark's room scene (a profiling aid, not a
//! benchmark: `cargo run --release -p logs-core --example stage_times`).

use std::time::Instant;

use logs_core::grad::{project::project_backward, rasterize::rasterize_backward, ImageCotangents};
use logs_core::render::{project, rasterize, render, tiles, RenderSettings};
use logs_core::se3::Pose;
use logs_core::synthetic::room_scene;
use logs_core::Camera;

fn median_ms(mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..9)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() {
    let camera = Camera::new(525.0, 525.0, 320.0, 240.0, 640, 480).unwrap();
    let pose = Pose::identity();
    let g = room_scene(42, 100_000, 3, &camera, &pose);
    let settings = RenderSettings::default();
    let splats = project::project(&g, &camera, &pose, &settings);
    let bins = tiles::bin(&splats, &camera);
    let (_, state) = render(&g, &camera, &pose, &settings);
    let v_color = vec![0.1f32; 3 * camera.num_pixels()];
    let cot = ImageCotangents { v_color: &v_color, v_depth: None, v_occupancy: None };
    let sg = rasterize_backward(&state, &cot);
    println!("threads        {}", rayon::current_num_threads());
    let mut pixel_evals = 0usize;
    for t in 0..bins.num_tiles() {
        let ty = t as u32 / bins.tiles_x;
        for &id in bins.tile(t) {
            let s = &splats[id as usize];
            let top = (ty * 16) as f32 + 0.5;
            let r0 = (s.mean2d[1] - s.extent[1] - top).ceil().max(0.0);
            let r1 = ((s.mean2d[1] + s.extent[1] - top).floor() + 1.0).min(16.0);
            pixel_evals += ((r1 - r0).max(0.0) * 16.0) as usize;
        }
    }
    println!("pixel evals    {pixel_evals} (upper bound, no early stop)");
    println!("project        {:8.2} ms", median_ms(|| drop(project::project(&g, &camera, &pose, &settings))));
    println!("bin            {:8.2} ms", median_ms(|| drop(tiles::bin(&splats, &camera))));
    println!("rasterize      {:8.2} ms", median_ms(|| drop(rasterize::rasterize(&splats, &bins, &camera, [0.0; 3]))));
    println!("raster bwd     {:8.2} ms", median_ms(|| drop(rasterize_backward(&state, &cot))));
    println!("project bwd    {:8.2} ms", median_ms(|| drop(project_backward(&g, &state, &sg))));
}
