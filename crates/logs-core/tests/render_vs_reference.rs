//! The tiled, vectorised renderer agrees with the plain per-pixel reference renderer, and does not depend on
//! the number of threads.

mod common;

use common::{random_pose, small_camera};
use logs_core::render::rasterize::splat_alpha;
use logs_core::render::reference::render_reference;
use logs_core::render::{render, RenderSettings};
use logs_core::synthetic::{random_scene, SceneSpec};
use logs_core::Camera;

fn max_abs_diff(a: &[f32], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (*x as f64 - y).abs()).fold(0.0, f64::max)
}

fn check_scene(seed: u64, spec: &SceneSpec, camera: &Camera, settings: &RenderSettings) {
    let pose = random_pose(seed);
    let g = random_scene(seed, spec, camera, &pose);
    let (fast, _) = render(&g, camera, &pose, settings);
    let reference = render_reference(&g.to_f64(), camera, &pose, settings);
    let dc = max_abs_diff(&fast.color, &reference.color);
    // Depth is in scene units and not normalised: f32 resolves a depth of 6 to about 5e-7 only, so depth is
    // compared relative to the deepest mean (an error of 1e-5 of the scene depth).
    let dd = max_abs_diff(&fast.depth, &reference.depth) / spec.depth.1.max(1.0);
    let doc = max_abs_diff(&fast.occupancy, &reference.occupancy);
    assert!(
        dc <= 1e-5 && dd <= 1e-5 && doc <= 1e-5,
        "seed {seed}: colour {dc:.2e}, depth {dd:.2e}, occupancy {doc:.2e}"
    );
    let covered = fast.occupancy.iter().filter(|&&o| o > 0.5).count();
    assert!(covered > camera.num_pixels() / 10, "seed {seed}: the scene covers too little of the image to test much");
}

#[test]
fn tiled_render_matches_reference_on_random_scenes() {
    let camera = small_camera();
    let settings = RenderSettings { background: [0.2, 0.5, 0.9], ..Default::default() };
    for seed in 0..6 {
        let spec = SceneSpec {
            count: 40 + 20 * seed as usize,
            sh_degree: (seed % 4) as usize,
            depth: (1.5, 6.0),
            log_scale: (-3.0, -1.0),
            raw_opacity: (-2.0, 4.0),
            sh_rest: 0.4,
        };
        check_scene(seed, &spec, &camera, &settings);
    }
}

#[test]
fn tiled_render_matches_reference_with_saturated_opacity_and_early_stop() {
    // Opaque, large Gaussians: the 0.99 clamp binds and most pixels stop early at T < 1e-4.
    let camera = Camera::new(80.0, 80.0, 40.0, 30.0, 70, 50).unwrap();
    let spec = SceneSpec {
        count: 120,
        sh_degree: 1,
        depth: (1.0, 4.0),
        log_scale: (-1.5, -0.5),
        raw_opacity: (4.0, 8.0),
        sh_rest: 0.2,
    };
    check_scene(11, &spec, &camera, &RenderSettings::default());
}

#[test]
fn tiled_render_matches_reference_with_gaussians_off_screen_and_near_plane() {
    // Gaussians partly behind the camera and beyond the image border exercise culling and the frustum clamp.
    let camera = Camera::new(50.0, 50.0, 20.0, 16.0, 40, 32).unwrap();
    let pose = random_pose(3);
    let spec = SceneSpec {
        count: 150,
        sh_degree: 2,
        depth: (0.02, 3.0),
        log_scale: (-2.5, -0.8),
        raw_opacity: (-1.0, 3.0),
        sh_rest: 0.3,
    };
    let mut g = random_scene(5, &spec, &camera, &pose);
    // Push a third of the means far outside the image laterally.
    let world_from_cam = pose.inverse();
    for i in (0..g.len()).step_by(3) {
        let m = g.means[i];
        let p_cam = pose.transform_point(&nalgebra::Vector3::new(m[0] as f64, m[1] as f64, m[2] as f64));
        let moved = world_from_cam.transform_point(&nalgebra::Vector3::new(p_cam.x + 1.5 * p_cam.z, p_cam.y, p_cam.z));
        g.means[i] = [moved.x as f32, moved.y as f32, moved.z as f32];
    }
    let settings = RenderSettings { near: 0.1, ..Default::default() };
    let (fast, _) = render(&g, &camera, &pose, &settings);
    let reference = render_reference(&g.to_f64(), &camera, &pose, &settings);
    assert!(max_abs_diff(&fast.color, &reference.color) <= 1e-5);
    assert!(max_abs_diff(&fast.depth, &reference.depth) / spec.depth.1 <= 1e-5);
}

#[test]
fn render_is_identical_for_any_thread_count() {
    let camera = Camera::new(300.0, 300.0, 160.0, 120.0, 320, 240).unwrap();
    let pose = random_pose(7);
    let spec = SceneSpec {
        count: 5000,
        sh_degree: 3,
        depth: (1.0, 8.0),
        log_scale: (-4.0, -2.0),
        raw_opacity: (-2.0, 3.0),
        sh_rest: 0.3,
    };
    let g = random_scene(9, &spec, &camera, &pose);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| render(&g, &camera, &pose, &RenderSettings::default()).0)
    };
    let one = run(1);
    for threads in [2, 3, 8] {
        assert!(run(threads) == one, "{threads} threads changed the image");
    }
}

#[test]
fn tile_lists_and_masks_cover_every_pixel_a_splat_reaches() {
    // Round, elongated (up to 1000:1), huge and tiny splats, partly off screen, on an odd-sized image.
    let camera = Camera::new(70.0, 66.0, 37.3, 21.1, 75, 53).unwrap();
    for seed in 0..6 {
        let pose = random_pose(seed);
        let spec = SceneSpec {
            count: 300,
            sh_degree: 0,
            depth: (0.3, 6.0),
            log_scale: (-5.0, 0.5),
            raw_opacity: (-5.0, 8.0),
            sh_rest: 0.0,
        };
        let mut g = random_scene(seed + 40, &spec, &camera, &pose);
        for i in (0..g.len()).step_by(4) {
            g.log_scales[i] = [-6.0, 0.9, -6.0];
        }
        let (_, state) = render(&g, &camera, &pose, &RenderSettings::default());
        let bins = &state.bins;
        let (mut listed, mut reached) = (0, 0);
        for t in 0..bins.num_tiles() {
            let (tx, ty) = (t as u32 % bins.tiles_x, t as u32 / bins.tiles_x);
            let entries: std::collections::HashMap<u32, u32> =
                bins.tile(t).iter().copied().zip(bins.tile_masks(t).iter().copied()).collect();
            listed += entries.len();
            for (i, s) in state.splats.iter().enumerate() {
                if !s.is_visible() {
                    continue;
                }
                for r in 0..16 {
                    for col in 0..16 {
                        let (px, py) = (tx * 16 + col, ty * 16 + r);
                        if px >= camera.width || py >= camera.height {
                            continue;
                        }
                        if splat_alpha(s, px as f32 + 0.5, py as f32 + 0.5).is_some() {
                            reached += 1;
                            let bit = 16 * (col / 8) + r;
                            let mask = entries.get(&(i as u32)).copied().unwrap_or(0);
                            assert!(
                                mask >> bit & 1 == 1,
                                "seed {seed}: splat {i} reaches pixel ({px}, {py}) of tile {t}"
                            );
                        }
                    }
                }
            }
        }
        assert!(reached > 10_000 && listed > 1_000, "seed {seed}: {reached} pixel hits, {listed} entries");
    }
}
