//! The per-pixel pose Jacobians of `jacobian.rs`:
//! - against central finite differences of the f64 reference renderer, per pixel and per tangent component,
//!   for colour, depth and occupancy (FD steps whose two sides land on another smooth piece of the renderer at
//!   that pixel — a different contribution signature — are retried smaller, as in `gradients_fd.rs`);
//!   bound `|analytic − fd| ≤ 1e-3·|fd| + 1e-4·max|fd|` over the image and component, the f32 rounding of the
//!   forward-mode sums relative to the largest entries;
//! - `Jᵀv == backward_pose(v)` for random cotangents on colour, depth and occupancy, including scenes where the
//!   0.99 clamp and the early stop are active: both are f32 sums of the same terms in different orders, so
//!   they agree to f32 rounding of the summed magnitudes (bound `1e-6·Σ|v_p·J_p|` per component; measured ≤ 2e-8);
//! - a mask only zeroes the pixels outside it, and results do not depend on the thread count.

mod common;

use common::{fd_scene, random_cotangent, random_pose, small_camera};
use logs_core::grad::{backward_pose, ImageCotangents};
use logs_core::jacobian::{for_each_tile, for_each_tile_prepared, pose_jacobians, PoseJacobians};
use logs_core::render::project::Prepared;
use logs_core::render::reference::{render_reference, ReferenceImages};
use logs_core::render::{render, RenderSettings};
use logs_core::se3::Pose;
use logs_core::synthetic::{random_scene, room_scene, SceneSpec};
use logs_core::{Camera, Gaussians};
use nalgebra::Vector6;

fn step(k: usize, h: f64) -> Vector6<f64> {
    Vector6::from_fn(|r, _| if r == k { h } else { 0.0 })
}

/// Per pixel and component: the central difference of every channel (colour ×3, depth, occupancy), or `None`
/// where no step keeps both sides on the unperturbed render's smooth piece at that pixel.
fn finite_differences(g: &Gaussians, camera: &Camera, pose: &Pose, settings: &RenderSettings) -> Vec<Option<[f64; 5]>> {
    let g64 = g.to_f64();
    let n = camera.num_pixels();
    let base = render_reference(&g64, camera, pose, settings);
    let mut out = vec![None; 6 * n];
    for k in 0..6 {
        let mut h = 1e-6;
        for _ in 0..6 {
            let plus = render_reference(&g64, camera, &pose.perturbed(&step(k, h)), settings);
            let minus = render_reference(&g64, camera, &pose.perturbed(&step(k, -h)), settings);
            let values = |img: &ReferenceImages, o: usize| {
                [img.color[3 * o], img.color[3 * o + 1], img.color[3 * o + 2], img.depth[o], img.occupancy[o]]
            };
            for o in 0..n {
                if out[6 * o + k].is_none()
                    && plus.signature[o] == base.signature[o]
                    && minus.signature[o] == base.signature[o]
                {
                    let (p, m) = (values(&plus, o), values(&minus, o));
                    out[6 * o + k] = Some(std::array::from_fn(|c| (p[c] - m[c]) / (2.0 * h)));
                }
            }
            h /= 8.0;
        }
    }
    out
}

fn analytic(j: &PoseJacobians, o: usize, k: usize) -> [f64; 5] {
    [
        j.color[18 * o + k] as f64,
        j.color[18 * o + 6 + k] as f64,
        j.color[18 * o + 12 + k] as f64,
        j.depth[6 * o + k] as f64,
        j.occupancy[6 * o + k] as f64,
    ]
}

fn check_against_fd(name: &str, g: &Gaussians, camera: &Camera, pose: &Pose, settings: &RenderSettings) {
    let (_, state) = render(g, camera, pose, settings);
    let jac = pose_jacobians(g, &state).unwrap();
    let fd = finite_differences(g, camera, pose, settings);
    let n = camera.num_pixels();
    let names = ["red", "green", "blue", "depth", "occupancy"];
    for c in 0..5 {
        for k in 0..6 {
            let scale = (0..n).filter_map(|o| fd[6 * o + k].map(|f| f[c].abs())).fold(0.0f64, f64::max);
            assert!(scale > 0.0, "{name} {}[{k}]: every finite difference is zero", names[c]);
            let mut checked = 0;
            for o in 0..n {
                let Some(f) = fd[6 * o + k] else { continue };
                let a = analytic(&jac, o, k)[c];
                let bound = 1e-3 * f[c].abs() + 1e-4 * scale;
                assert!(
                    (a - f[c]).abs() <= bound,
                    "{name} {}[{k}] pixel {o}: analytic {a:.6e} vs finite difference {:.6e}",
                    names[c],
                    f[c]
                );
                checked += 1;
            }
            assert!(checked * 10 >= n * 9, "{name}: only {checked} of {n} pixels checkable");
        }
    }
}

#[test]
fn jacobians_match_finite_differences() {
    let camera = small_camera();
    for (seed, degree) in [(1, 0), (3, 1), (4, 2), (5, 3)] {
        let pose = random_pose(seed);
        let g = fd_scene(seed, 10, degree, &camera, &pose);
        let settings = RenderSettings { background: [0.3, 0.6, 0.1], ..Default::default() };
        check_against_fd(&format!("seed {seed} degree {degree}"), &g, &camera, &pose, &settings);
    }
}

#[test]
fn jacobians_match_finite_differences_when_rendering_below_the_maps_sh_degree() {
    // The colour's tangents must use the degree the render evaluates (`RenderSettings::sh_degree`), not the map's.
    let camera = small_camera();
    let pose = random_pose(6);
    let g = fd_scene(6, 10, 3, &camera, &pose);
    let settings = RenderSettings { background: [0.3, 0.6, 0.1], sh_degree_limit: 1, ..Default::default() };
    check_against_fd("seed 6 degree 3 rendered at 1", &g, &camera, &pose, &settings);
}

#[test]
fn jacobians_match_finite_differences_on_thin_room_gaussians() {
    let camera = Camera::new(40.0, 40.0, 20.0, 15.0, 40, 30).unwrap();
    let pose = random_pose(2);
    let pose = Pose { translation: pose.translation * 0.1, ..pose };
    let g = room_scene(8, 300, 2, &camera, &pose);
    check_against_fd("room", &g, &camera, &pose, &RenderSettings::default());
}

/// `Jᵀv` in f64 and the bound `Σ_p |v_p|·|J_p|` per component.
fn jt_v(j: &PoseJacobians, vc: &[f32], vd: &[f32], vo: &[f32]) -> ([f64; 6], [f64; 6]) {
    let (mut sum, mut mass) = ([0.0; 6], [0.0; 6]);
    for o in 0..vd.len() {
        for k in 0..6 {
            let terms = [
                vc[3 * o] * j.color[18 * o + k],
                vc[3 * o + 1] * j.color[18 * o + 6 + k],
                vc[3 * o + 2] * j.color[18 * o + 12 + k],
                vd[o] * j.depth[6 * o + k],
                vo[o] * j.occupancy[6 * o + k],
            ];
            for t in terms {
                sum[k] += t as f64;
                mass[k] += t.abs() as f64;
            }
        }
    }
    (sum, mass)
}

fn check_transpose(name: &str, g: &Gaussians, camera: &Camera, pose: &Pose, settings: &RenderSettings, seed: u64) {
    let n = camera.num_pixels();
    let (vc, vd, vo) = (random_cotangent(seed, 3 * n), random_cotangent(seed + 1, n), random_cotangent(seed + 2, n));
    let (_, state) = render(g, camera, pose, settings);
    let jac = pose_jacobians(g, &state).unwrap();
    let (sum, mass) = jt_v(&jac, &vc, &vd, &vo);
    let cot = ImageCotangents { v_color: &vc, v_depth: Some(&vd), v_occupancy: Some(&vo) };
    let vjp = backward_pose(g, &state, &cot).unwrap();
    let mut worst = 0.0f64;
    for k in 0..6 {
        let err = (sum[k] - vjp[k]).abs();
        worst = worst.max(err / mass[k]);
        assert!(
            err <= 1e-6 * mass[k],
            "{name}[{k}]: Jᵀv {:.9e} vs backward_pose {:.9e} (Σ|terms| {:.3e})",
            sum[k],
            vjp[k],
            mass[k]
        );
    }
    eprintln!("{name}: worst |Jᵀv − vjp| / Σ|terms| = {worst:.2e}");
}

#[test]
fn transpose_matches_backward_pose() {
    let camera = small_camera();
    for (seed, degree) in [(11, 0), (12, 3)] {
        let pose = random_pose(seed);
        let g = fd_scene(seed, 40, degree, &camera, &pose);
        let settings = RenderSettings { background: [0.2, 0.5, 0.9], ..Default::default() };
        check_transpose(&format!("fd scene {seed}"), &g, &camera, &pose, &settings, seed);
    }
    // Dense, mostly saturated opacities: the 0.99 clamp and the early stop are active at many pixels.
    let camera = Camera::new(80.0, 80.0, 33.0, 27.5, 64, 52).unwrap();
    let pose = random_pose(13);
    let spec = SceneSpec {
        count: 600,
        sh_degree: 3,
        depth: (2.0, 6.0),
        log_scale: (-2.5, -1.5),
        raw_opacity: (2.0, 8.0),
        sh_rest: 0.3,
    };
    let g = random_scene(13, &spec, &camera, &pose);
    let (_, state) = render(&g, &camera, &pose, &RenderSettings::default());
    let stopped = state.final_t.iter().filter(|&&t| t < 1e-3).count();
    assert!(stopped > camera.num_pixels() / 4, "the scene must exercise the early stop ({stopped} pixels)");
    check_transpose("saturated", &g, &camera, &pose, &RenderSettings::default(), 13);
    // The textured room the refinement tests use.
    let camera = Camera::new(130.0, 130.0, 80.0, 60.0, 160, 120).unwrap();
    let pose = Pose::identity();
    let g = room_scene(5, 20_000, 3, &camera, &pose);
    check_transpose("room", &g, &camera, &pose, &RenderSettings::default(), 14);
}

#[test]
fn mask_zeroes_only_outside_pixels_and_threads_do_not_matter() {
    let camera = Camera::new(130.0, 130.0, 80.0, 60.0, 100, 70).unwrap();
    let pose = Pose::identity();
    let g = room_scene(6, 8000, 3, &camera, &pose);
    let (_, state) = render(&g, &camera, &pose, &RenderSettings::default());
    let full = pose_jacobians(&g, &state).unwrap();
    let n = camera.num_pixels();
    let mask: Vec<bool> = (0..n).map(|o| (o * 7919) % 5 < 2 && o % camera.width as usize > 40).collect();
    let w = camera.width as usize;
    let tiles = for_each_tile(&g, &state, Some(&mask), true, |tj| {
        let mut px = vec![];
        for r in 0..tj.rows {
            for c in 0..tj.cols {
                let p = r * 16 + c;
                px.push((tj.image_index(r, c, w), tj.color(p, 1), tj.depth(p)));
            }
        }
        px
    })
    .unwrap();
    assert!(tiles.iter().any(|t| t.is_none()), "tiles without a masked pixel are skipped");
    let mut seen = 0;
    for (o, color, depth) in tiles.into_iter().flatten().flatten() {
        for k in 0..6 {
            if mask[o] {
                assert_eq!(color[k], full.color[18 * o + 6 + k]);
                assert_eq!(depth[k], full.depth[6 * o + k]);
            } else {
                assert_eq!((color[k], depth[k]), (0.0, 0.0));
            }
        }
        seen += mask[o] as usize;
    }
    assert_eq!(seen, mask.iter().filter(|&&m| m).count());
    // Without depth: the same colour and occupancy Jacobians, zero depth Jacobians.
    let no_depth = for_each_tile(&g, &state, Some(&mask), false, |tj| {
        let mut px = vec![];
        for r in 0..tj.rows {
            for c in 0..tj.cols {
                let p = r * 16 + c;
                px.push((tj.image_index(r, c, w), tj.color(p, 2), tj.depth(p), tj.occupancy(p)));
            }
        }
        px
    })
    .unwrap();
    for (o, color, depth, occupancy) in no_depth.into_iter().flatten().flatten() {
        let m = if mask[o] { 1.0 } else { 0.0 };
        for k in 0..6 {
            assert_eq!(color[k], m * full.color[18 * o + 12 + k]);
            assert_eq!(occupancy[k], m * full.occupancy[6 * o + k]);
            assert_eq!(depth[k], 0.0);
        }
    }

    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| pose_jacobians(&g, &state).unwrap())
    };
    let one = run(1);
    assert!(run(3) == one && one == full, "the thread count changed the Jacobians");
}

#[test]
fn tangents_from_the_prepared_projection_give_the_same_jacobians() {
    let camera = Camera::new(130.0, 130.0, 80.0, 60.0, 100, 70).unwrap();
    let pose = random_pose(4);
    let g = room_scene(6, 8000, 3, &camera, &pose);
    let (_, state) = render(&g, &camera, &pose, &RenderSettings::default());
    let planes = |tj: &logs_core::jacobian::TileJacobians| (tj.color, tj.depth, tj.occupancy);
    let plain = for_each_tile(&g, &state, None, true, planes).unwrap();
    let prepared = Prepared::new(&g);
    let reused = for_each_tile_prepared(&g, Some(&prepared), &state, None, true, planes).unwrap();
    assert!(plain == reused, "the Jacobians differ");
    let other = Prepared::new(&room_scene(6, 100, 3, &camera, &pose));
    assert!(for_each_tile_prepared(&g, Some(&other), &state, None, true, planes).is_err());
}
