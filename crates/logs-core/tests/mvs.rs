//! Multi-view stereo: the fast cost against its reference twin, depth recovered on an analytic textured scene
//! with known geometry (an occluder and an untextured patch included), thread-count independence, bad inputs.

use logs_core::mvs::{self, reference, ConsistencyOptions, DepthMap, PosedImage, SweepOptions};
use logs_core::rng::Rng;
use logs_core::se3::{exp, Pose};
use logs_core::Camera;
use nalgebra::{Vector3, Vector6};

// ---------------------------------------------------------------------------------------------------------
// An analytic scene: a textured room x ∈ [−2, 2], y ∈ [−1.5, 1.5], z ∈ [−1, 4], an untextured patch on the
// back wall, and a textured square hanging at z = 1.5 in front of it.

const ROOM_MIN: [f64; 3] = [-2.0, -1.5, -1.0];
const ROOM_MAX: [f64; 3] = [2.0, 1.5, 4.0];
/// The untextured patch of the back wall (x, y ranges).
const FLAT: ([f64; 2], [f64; 2]) = ([0.3, 1.3], [-0.9, 0.1]);
/// The occluder: a square at z = 1.5 (x, y ranges).
const OCCLUDER_Z: f64 = 1.5;
const OCCLUDER: ([f64; 2], [f64; 2]) = ([-0.7, -0.2], [-0.35, 0.15]);

fn hash01(a: i64, b: i64, c: i64) -> f64 {
    let mut rng = Rng::new((a as u64).wrapping_mul(0x9E37_79B9) ^ (b as u64).wrapping_mul(0x85EB_CA6B) ^ (c as u64));
    rng.unit()
}

/// Bilinear value noise of cell size `cell` at surface coordinates (s, t).
fn value_noise(s: f64, t: f64, cell: f64, seed: i64) -> f64 {
    let (x, y) = (s / cell, t / cell);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (i, j) = (x0 as i64, y0 as i64);
    let v = |di, dj| hash01(i + di, j + dj, seed);
    let top = v(0, 0) * (1.0 - fx) + v(1, 0) * fx;
    let bottom = v(0, 1) * (1.0 - fx) + v(1, 1) * fx;
    top * (1.0 - fy) + bottom * fy
}

fn texture(s: f64, t: f64, seed: i64) -> f64 {
    0.15 + 0.45 * value_noise(s, t, 0.03, seed) + 0.4 * value_noise(s, t, 0.11, seed + 100)
}

/// Nearest hit of a world ray: (distance along the ray, grey).
fn cast(origin: &Vector3<f64>, ray: &Vector3<f64>) -> Option<(f64, f64)> {
    let mut best: Option<(f64, f64)> = None;
    for axis in 0..3 {
        if ray[axis].abs() < 1e-12 {
            continue;
        }
        let wall = if ray[axis] > 0.0 { ROOM_MAX[axis] } else { ROOM_MIN[axis] };
        let t = (wall - origin[axis]) / ray[axis];
        if t <= 0.0 || best.is_some_and(|(bt, _)| t >= bt) {
            continue;
        }
        let p = origin + ray * t;
        let (s, u) = (p[(axis + 1) % 3], p[(axis + 2) % 3]);
        let on_flat =
            axis == 2 && ray[2] > 0.0 && (FLAT.0[0]..FLAT.0[1]).contains(&p.x) && (FLAT.1[0]..FLAT.1[1]).contains(&p.y);
        let grey = if on_flat { 0.5 } else { texture(s, u, axis as i64 * 2 + (ray[axis] > 0.0) as i64) };
        best = Some((t, grey));
    }
    if ray.z.abs() > 1e-12 {
        let t = (OCCLUDER_Z - origin.z) / ray.z;
        let p = origin + ray * t;
        let inside = (OCCLUDER.0[0]..OCCLUDER.0[1]).contains(&p.x) && (OCCLUDER.1[0]..OCCLUDER.1[1]).contains(&p.y);
        if t > 0.0 && inside && best.is_none_or(|(bt, _)| t < bt) {
            best = Some((t, texture(p.x, p.y, 77)));
        }
    }
    best
}

/// Grey (3×3 supersampled) and true z-depth (at the pixel centre) of a view.
fn render(camera: &Camera, cam_from_world: &Pose) -> (Vec<f32>, Vec<f32>) {
    let world_from_cam = cam_from_world.inverse();
    let origin = world_from_cam.translation;
    let (w, h) = (camera.width as usize, camera.height as usize);
    let ray_at = |u: f64, v: f64| {
        world_from_cam.rotation * Vector3::new((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0)
    };
    let mut grey = vec![0.0f32; w * h];
    let mut depth = vec![0.0f32; w * h];
    for row in 0..h {
        for col in 0..w {
            let mut sum = 0.0;
            for sy in 0..3 {
                for sx in 0..3 {
                    let (u, v) = (col as f64 + (sx as f64 + 0.5) / 3.0, row as f64 + (sy as f64 + 0.5) / 3.0);
                    sum += cast(&origin, &ray_at(u, v)).map_or(0.0, |(_, g)| g);
                }
            }
            grey[row * w + col] = (sum / 9.0) as f32;
            // The ray has camera z = 1, so its parameter is the z-depth.
            depth[row * w + col] =
                cast(&origin, &ray_at(col as f64 + 0.5, row as f64 + 0.5)).map_or(0.0, |(t, _)| t) as f32;
        }
    }
    (grey, depth)
}

struct Scene {
    camera: Camera,
    poses: Vec<Pose>,
    greys: Vec<Vec<f32>>,
    depths: Vec<Vec<f32>>,
}

/// Four views around the origin looking down +z, 20–40 cm apart, slightly rotated.
fn scene() -> Scene {
    let camera = Camera::new(130.0, 130.0, 80.0, 60.0, 160, 120).unwrap();
    let poses: Vec<Pose> = [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [-0.25, 0.05, 0.0, 0.01, -0.03, 0.0],
        [0.22, -0.08, 0.05, -0.02, 0.04, 0.01],
        [0.05, 0.2, -0.05, 0.03, 0.0, -0.02],
    ]
    .iter()
    .map(|d| exp(&Vector6::from_column_slice(d)))
    .collect();
    let (greys, depths) = poses.iter().map(|p| render(&camera, p)).unzip();
    Scene { camera, poses, greys, depths }
}

fn views(scene: &Scene) -> Vec<PosedImage<'_>> {
    scene
        .poses
        .iter()
        .zip(&scene.greys)
        .map(|(p, g)| PosedImage { camera: scene.camera, cam_from_world: *p, grey: g })
        .collect()
}

fn all_neighbours(n: usize) -> Vec<Vec<usize>> {
    (0..n).map(|v| (0..n).filter(|&u| u != v).collect()).collect()
}

fn scene_options() -> SweepOptions {
    SweepOptions { depth_min: 0.8, depth_max: 8.0, num_planes: 96, ..Default::default() }
}

/// Pixels within 4 px of a depth discontinuity of the truth (a jump of more than 5 %): a window there straddles
/// two surfaces and takes the nearer one's depth (the "fattening" of window-based stereo).
fn near_discontinuity(truth: &[f32], width: usize) -> Vec<bool> {
    let height = truth.len() / width;
    (0..truth.len())
        .map(|o| {
            let (c, r) = (o % width, o / width);
            (r.saturating_sub(4)..(r + 5).min(height)).any(|rr| {
                (c.saturating_sub(4)..(c + 5).min(width))
                    .any(|cc| (truth[rr * width + cc] - truth[o]).abs() > 0.05 * truth[o])
            })
        })
        .collect()
}

/// Depth errors of the pixels of `map` with confidence ≥ `min_confidence`.
#[derive(Debug)]
struct Errors {
    valid: usize,
    /// Fraction within 3 % of the truth.
    within_3pc: f64,
    median_relative: f64,
    /// Off by more than 10 %: all, and away from discontinuities.
    wrong: usize,
    wrong_away_from_edges: usize,
}

fn depth_errors(map: &DepthMap, truth: &[f32], edges: &[bool], min_confidence: f32) -> Errors {
    let mut rel = Vec::new();
    let (mut wrong, mut wrong_away_from_edges) = (0, 0);
    for (o, &d) in map.depth.iter().enumerate() {
        if d > 0.0 && map.confidence[o] >= min_confidence {
            let e = ((d - truth[o]).abs() / truth[o]) as f64;
            rel.push(e);
            wrong += (e > 0.1) as usize;
            wrong_away_from_edges += (e > 0.1 && !edges[o]) as usize;
        }
    }
    let valid = rel.len();
    let within_3pc = rel.iter().filter(|&&e| e <= 0.03).count() as f64 / valid.max(1) as f64;
    rel.sort_by(f64::total_cmp);
    let median_relative = rel.get(valid / 2).copied().unwrap_or(f64::NAN);
    Errors { valid, within_3pc, median_relative, wrong, wrong_away_from_edges }
}

// ---------------------------------------------------------------------------------------------------------

/// Random images with overlapping random cameras: a flat block in the reference exercises "no window".
fn random_views(seed: u64, n_sources: usize) -> (Vec<Camera>, Vec<Pose>, Vec<Vec<f32>>) {
    let mut rng = Rng::new(seed);
    let mut cameras = vec![Camera::new(50.0, 48.0, 20.3, 15.6, 41, 31).unwrap()];
    let mut poses = vec![Pose::identity()];
    for _ in 0..n_sources {
        cameras.push(Camera::new(rng.uniform(45.0, 55.0), rng.uniform(45.0, 55.0), 19.0, 16.0, 38, 33).unwrap());
        let d = Vector6::from_fn(|k, _| if k < 3 { rng.uniform(-0.3, 0.3) } else { rng.uniform(-0.05, 0.05) });
        poses.push(exp(&d));
    }
    let greys = cameras
        .iter()
        .enumerate()
        .map(|(i, c)| {
            (0..c.num_pixels())
                .map(|o| {
                    let (col, row) = (o % c.width as usize, o / c.width as usize);
                    if i == 0 && (5..12).contains(&col) && (4..13).contains(&row) {
                        0.4
                    } else {
                        rng.uniform(0.0, 1.0) as f32
                    }
                })
                .collect()
        })
        .collect();
    (cameras, poses, greys)
}

#[test]
fn mvs_fast_cost_matches_the_reference_twin() {
    for (seed, n_sources, window, best_k) in [(1, 3, 5, 2), (2, 2, 3, 1), (3, 4, 7, 3), (4, 1, 5, 2)] {
        let (cameras, poses, greys) = random_views(seed, n_sources);
        let imgs: Vec<PosedImage> = (0..cameras.len())
            .map(|i| PosedImage { camera: cameras[i], cam_from_world: poses[i], grey: &greys[i] })
            .collect();
        let options =
            SweepOptions { depth_min: 1.0, depth_max: 10.0, num_planes: 9, window, best_k, ..Default::default() };
        let fast = mvs::cost_volume(&imgs[0], &imgs[1..], &options).unwrap();
        let slow = reference::cost_volume(&imgs[0], &imgs[1..], &options).unwrap();
        assert_eq!(fast.len(), slow.len());
        let (mut worst, mut finite, mut supported) = (0.0f32, 0, 0);
        for (k, (a, b)) in fast.iter().zip(&slow).enumerate() {
            assert_eq!(a.is_nan(), b.is_nan(), "seed {seed}: index {k}: {a} vs {b}");
            if a.is_nan() {
                continue;
            }
            finite += 1;
            supported += (*b < 1.99) as usize;
            worst = worst.max((a - b).abs());
        }
        eprintln!("seed {seed}: {finite} costs compared, {supported} supported, worst difference {worst:.2e}");
        assert!(worst < 1e-5, "seed {seed}: worst difference {worst}");
        // The comparison covers pixels and hypotheses the sources see, and the flat block has no window.
        assert!(supported > finite / 4, "seed {seed}: {supported} of {finite} supported");
        assert!(fast[8 * 41 + 8].is_nan(), "a pixel of the flat block has a window");
    }
}

#[test]
fn mvs_recovers_the_depth_of_a_textured_scene_and_the_filter_removes_wrong_pixels() {
    let scene = scene();
    let imgs = views(&scene);
    let neighbours = all_neighbours(imgs.len());
    let (filtered, swept) =
        mvs::depth_all(&imgs, &neighbours, None, &scene_options(), &ConsistencyOptions::default()).unwrap();
    let n = scene.camera.num_pixels();
    let (mut wrong_before, mut wrong_after) = (0, 0);
    for v in 0..imgs.len() {
        let truth = &scene.depths[v];
        let edges = near_discontinuity(truth, 160);
        let before = depth_errors(&swept[v], truth, &edges, 0.0);
        let after = depth_errors(&filtered[v], truth, &edges, 0.0);
        let confident = depth_errors(&filtered[v], truth, &edges, 0.3);
        eprintln!("view {v}:\n  swept    {before:?}\n  filtered {after:?}\n  conf≥0.3 {confident:?}");
        assert!(after.valid as f64 > 0.5 * n as f64, "view {v}: only {} of {n} pixels have a depth", after.valid);
        assert!(after.within_3pc > 0.97 && after.median_relative < 0.01, "view {v}: {after:?}");
        assert!(after.wrong_away_from_edges as f64 <= 1e-3 * after.valid as f64, "view {v}: {after:?}");
        assert!(confident.valid as f64 > 0.4 * n as f64, "view {v}: {confident:?}");
        assert!(confident.wrong as f64 <= 5e-3 * confident.valid as f64, "view {v}: {confident:?}");
        wrong_before += before.wrong;
        wrong_after += after.wrong;
        // Valid means depth > 0 and confidence > 0; invalid means both are 0.
        for map in [&swept[v], &filtered[v]] {
            assert!(map
                .depth
                .iter()
                .zip(&map.confidence)
                .all(|(&d, &c)| (d > 0.0) == (c > 0.0) && (0.0..=1.0).contains(&c)));
        }
    }
    assert!(wrong_after * 4 < wrong_before, "filter kept {wrong_after} of {wrong_before} wrong pixels");

    // The untextured patch of the back wall gets no depth in the reference view (away from its edges).
    let camera = scene.camera;
    let (mut inside, mut with_depth) = (0, 0);
    for o in 0..n {
        let (u, v) = ((o % 160) as f64 + 0.5, (o / 160) as f64 + 0.5);
        let z = scene.depths[0][o] as f64;
        let (x, y) = ((u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z);
        let margin = 0.1;
        if z > 3.9
            && x > FLAT.0[0] + margin
            && x < FLAT.0[1] - margin
            && y > FLAT.1[0] + margin
            && y < FLAT.1[1] - margin
        {
            inside += 1;
            with_depth += (filtered[0].depth[o] > 0.0) as usize;
        }
    }
    assert!(inside > 200, "{inside}");
    assert_eq!(with_depth, 0, "{with_depth} of {inside} untextured pixels have a depth");
}

#[test]
fn mvs_results_do_not_depend_on_the_thread_count() {
    let scene = scene();
    let imgs = views(&scene);
    let neighbours = all_neighbours(imgs.len());
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let options = SweepOptions { num_planes: 48, ..scene_options() };
            let single = mvs::sweep(&imgs[1], &[imgs[0], imgs[2]], &options).unwrap();
            let all = mvs::depth_all(&imgs, &neighbours, None, &options, &ConsistencyOptions::default()).unwrap();
            let volume = mvs::cost_volume(&imgs[2], &imgs[..2], &options).unwrap();
            (single, all, volume.iter().map(|c| c.to_bits()).collect::<Vec<_>>())
        })
    };
    let (a, b) = (run(1), run(2));
    assert!(a.0.num_valid() > 1000);
    assert!(a == b, "results differ between 1 and 2 threads");
}

#[test]
fn mvs_bad_inputs_are_errors_not_panics() {
    let (cameras, poses, greys) = random_views(9, 2);
    let img = |i: usize| PosedImage { camera: cameras[i], cam_from_world: poses[i], grey: &greys[i] };
    let ok = SweepOptions { depth_min: 1.0, depth_max: 10.0, num_planes: 8, window: 5, ..Default::default() };
    assert!(mvs::sweep(&img(0), &[img(1), img(2)], &ok).is_ok());
    let cases: Vec<(&str, SweepOptions)> = vec![
        ("depth_min = depth_max", SweepOptions { depth_min: 10.0, ..ok }),
        ("depth_min > depth_max", SweepOptions { depth_min: 11.0, ..ok }),
        ("depth_min = 0", SweepOptions { depth_min: 0.0, ..ok }),
        ("infinite far", SweepOptions { depth_max: f64::INFINITY, ..ok }),
        ("two planes", SweepOptions { num_planes: 2, ..ok }),
        ("even window", SweepOptions { window: 4, ..ok }),
        ("window 1", SweepOptions { window: 1, ..ok }),
        ("best_k 0", SweepOptions { best_k: 0, ..ok }),
        ("negative texture", SweepOptions { min_texture: -1.0, ..ok }),
        ("ncc above 1", SweepOptions { min_ncc: 1.5, ..ok }),
    ];
    for (what, options) in cases {
        assert!(mvs::sweep(&img(0), &[img(1)], &options).is_err(), "{what}");
    }
    // No sources; a grey image of the wrong size; a non-finite pixel; an image smaller than the window.
    assert!(mvs::sweep(&img(0), &[], &ok).is_err());
    let short = &greys[1][1..];
    assert!(mvs::sweep(&img(0), &[PosedImage { grey: short, ..img(1) }], &ok).is_err());
    assert!(mvs::sweep(&PosedImage { grey: short, ..img(1) }, &[img(0)], &ok).is_err());
    let mut nan = greys[1].clone();
    nan[17] = f32::NAN;
    assert!(mvs::sweep(&img(0), &[PosedImage { grey: &nan, ..img(1) }], &ok).is_err());
    let tiny_camera = Camera::new(5.0, 5.0, 2.0, 2.0, 4, 4).unwrap();
    let tiny = vec![0.5; 16];
    assert!(mvs::sweep(&img(0), &[PosedImage { camera: tiny_camera, grey: &tiny, ..img(1) }], &ok).is_err());
    // A cost curve that would not fit in memory.
    let wide_camera = Camera::new(5000.0, 5000.0, 8000.0, 4.0, 16000, 8).unwrap();
    let wide = vec![0.5; 16000 * 8];
    let huge = SweepOptions { num_planes: 4096, ..ok };
    let wide_img = PosedImage { camera: wide_camera, grey: &wide, ..img(1) };
    assert!(mvs::sweep(&wide_img, &[img(0)], &huge).is_err());
    // A source at the reference's own pose has no parallax: no depth, no panic.
    let same =
        mvs::sweep(&img(0), &[PosedImage { cam_from_world: poses[0], camera: cameras[0], grey: &greys[0] }], &ok);
    assert_eq!(same.unwrap().num_valid(), 0);

    // depth_all: neighbour lists, ranges, views.
    let all = [img(0), img(1), img(2)];
    let c = ConsistencyOptions::default();
    let good = vec![vec![1, 2], vec![0], vec![0, 1]];
    assert!(mvs::depth_all(&all, &good, None, &ok, &c).is_ok());
    assert!(mvs::depth_all(&all, &good, Some(&[(1.0, 5.0), (1.0, 5.0), (1.0, 5.0)]), &ok, &c).is_ok());
    assert!(mvs::depth_all(&all, &good, Some(&[(1.0, 5.0), (1.0, 5.0)]), &ok, &c).is_err());
    assert!(mvs::depth_all(&all, &good, Some(&[(1.0, 5.0), (5.0, 1.0), (1.0, 5.0)]), &ok, &c).is_err());
    assert!(mvs::depth_all(&all, &[vec![1], vec![0]], None, &ok, &c).is_err());
    assert!(mvs::depth_all(&all, &[vec![1], vec![], vec![0]], None, &ok, &c).is_err());
    assert!(mvs::depth_all(&all, &[vec![0], vec![0], vec![0]], None, &ok, &c).is_err());
    assert!(mvs::depth_all(&all, &[vec![3], vec![0], vec![0]], None, &ok, &c).is_err());
    assert!(mvs::depth_all(&all[..1], &[vec![0]], None, &ok, &c).is_err());
    let bad = ConsistencyOptions { min_support: 9, ..c };
    assert!(mvs::depth_all(&all, &good, None, &ok, &bad).is_err());
}
