//! Where a render and a Gauss-Newton iteration spend their time on a real map (not a test): the forward's
//! stages (projection, binning, rasterization) and one level's cost evaluation and normal equations, each the
//! mean of 20 runs after a warm-up, on a PLY seen from one pose.
//!
//! `cargo run --release -p logs-core --example render_stages -- MAP/gaussians.ply "r00 r01 … r22 tx ty tz" W H F`
//! (the 3×3 rotation row by row and the translation of `cam_from_world`; a pinhole camera of focal length `F`
//! pixels at the image centre). The Gauss-Newton part refines against the map's own render at the pose, so its
//! mask is the default one of a perfect query.

use std::path::Path;
use std::time::Instant;

use logs_core::refine::{Level, Objective, Query, RefineOptions};
use logs_core::render::{project, rasterize, render, tiles, RenderSettings};
use logs_core::{jacobian, Camera, Pose};
use nalgebra::{Matrix3, Vector3};

const RUNS: usize = 20;

fn main() {
    if let Err(message) = run() {
        eprintln!("render_stages: error: {message}");
        std::process::exit(2);
    }
}

/// Mean milliseconds of `RUNS` calls of `f`, after one warm-up call.
fn mean_ms<R>(mut f: impl FnMut() -> R) -> f64 {
    std::hint::black_box(f());
    let start = Instant::now();
    for _ in 0..RUNS {
        std::hint::black_box(f());
    }
    start.elapsed().as_secs_f64() * 1e3 / RUNS as f64
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [ply, pose, width, height, focal] = args.as_slice() else {
        return Err("usage: render_stages PLY \"r00 r01 r02 r10 r11 r12 r20 r21 r22 tx ty tz\" W H F".into());
    };
    let g = logs_core::ply::read_ply(Path::new(ply)).map_err(|e| format!("{ply}: {e}"))?;
    let v: Vec<f64> =
        pose.split_whitespace().map(str::parse).collect::<Result<_, _>>().map_err(|e| format!("pose: {e}"))?;
    if v.len() != 12 {
        return Err(format!("pose: 12 numbers expected, got {}", v.len()));
    }
    let pose = Pose::new(Matrix3::from_row_slice(&v[..9]), Vector3::new(v[9], v[10], v[11]))
        .map_err(|e| format!("pose: {e}"))?;
    let parse = |name: &str, text: &str| text.parse::<u32>().map_err(|e| format!("{name}: {e}"));
    let (w, h) = (parse("W", width)?, parse("H", height)?);
    let f: f64 = focal.parse().map_err(|e| format!("F: {e}"))?;
    let camera = Camera::new(f, f, w as f64 / 2.0, h as f64 / 2.0, w, h).map_err(|e| format!("camera: {e}"))?;
    let settings = RenderSettings::default();

    let splats = project::project(&g, &camera, &pose, &settings);
    let bins = tiles::bin(&splats, &camera);
    let visible = splats.iter().filter(|s| s.is_visible()).count();
    let project_ms = mean_ms(|| project::project(&g, &camera, &pose, &settings));
    let bin_ms = mean_ms(|| tiles::bin(&splats, &camera));
    let rasterize_ms = mean_ms(|| rasterize::rasterize(&splats, &bins, &camera, settings.background));
    let prepared = project::Prepared::new(&g);
    let prepare_ms = mean_ms(|| project::Prepared::new(&g));
    let prepared_ms = mean_ms(|| project::project_prepared(&g, &prepared, &camera, &pose, &settings));
    println!(
        "{} Gaussians, {visible} visible, {} tile entries, {w}x{h}: project {project_ms:.2} ms, bin {bin_ms:.2} ms, \
         rasterize {rasterize_ms:.2} ms; project with the view-independent part prepared {prepared_ms:.2} ms \
         (preparing it: {prepare_ms:.2} ms, once per refinement)",
        g.len(),
        bins.ids.len()
    );

    let (query, _) = render(&g, &camera, &pose, &settings);
    let options = RefineOptions::gauss_newton();
    let q = Query { color: &query.color, depth: None, keypoints: None };
    let level = Level::new(&camera, &q, 0, &options.mask).map_err(|e| e.to_string())?;
    let objective = Objective::new(&level, &query.occupancy, &options).map_err(|e| e.to_string())?;
    let (evaluation, state) = objective.evaluate(&g, &pose, 0.0, 0.0);
    let evaluate_ms = mean_ms(|| objective.evaluate(&g, &pose, 0.0, 0.0));
    let normal_ms = mean_ms(|| objective.normal_equations(&g, &evaluation, &state).map(|ne| ne.h));
    // The per-pixel Jacobians alone (the normal equations minus their reduction).
    let jacobians_ms =
        mean_ms(|| jacobian::for_each_tile(&g, &state, Some(&objective.mask), false, |tj| tj.color[0][0]));
    let tangents_ms = mean_ms(|| jacobian::splat_tangents(&g, &state).map(|t| t.len()));
    println!(
        "Gauss-Newton, {} masked pixels: render and cost {evaluate_ms:.2} ms, normal equations {normal_ms:.2} ms \
         (of which the per-pixel Jacobians {jacobians_ms:.2} ms, their per-splat tangents {tangents_ms:.2} ms)",
        objective.count
    );
    Ok(())
}
