//! Deterministic synthetic scenes for tests, benchmarks and the demo: a fixed seed gives the same Gaussians on
//! every machine (SplitMix64, no external RNG).

use nalgebra::Vector3;

use crate::camera::Camera;
use crate::gaussians::{num_sh_coeffs, Gaussians};
use crate::rng::Rng;
use crate::se3::Pose;

/// Ranges of a random scene, every Gaussian placed inside the camera's view.
#[derive(Clone, Debug)]
pub struct SceneSpec {
    pub count: usize,
    pub sh_degree: usize,
    /// Camera-space depth range of the means.
    pub depth: (f64, f64),
    pub log_scale: (f64, f64),
    pub raw_opacity: (f64, f64),
    /// Half-range of the SH coefficients above degree 0 (degree 0 gives colours in about [0.1, 0.9]).
    pub sh_rest: f64,
}

/// Gaussians whose means project inside `camera` at `cam_from_world`.
pub fn random_scene(seed: u64, spec: &SceneSpec, camera: &Camera, cam_from_world: &Pose) -> Gaussians {
    let mut rng = Rng::new(seed);
    let world_from_cam = cam_from_world.inverse();
    let k = num_sh_coeffs(spec.sh_degree);
    let mut g = Gaussians { sh_degree: spec.sh_degree, ..Default::default() };
    for _ in 0..spec.count {
        let z = rng.uniform(spec.depth.0, spec.depth.1);
        let u = rng.uniform(0.0, camera.width as f64);
        let v = rng.uniform(0.0, camera.height as f64);
        let p_cam = Vector3::new((u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z);
        let p = world_from_cam.transform_point(&p_cam);
        g.means.push([p.x as f32, p.y as f32, p.z as f32]);
        g.log_scales.push([0; 3].map(|_| rng.uniform(spec.log_scale.0, spec.log_scale.1) as f32));
        g.quats.push([0; 4].map(|_| rng.normal() as f32 + 1e-3));
        g.raw_opacities.push(rng.uniform(spec.raw_opacity.0, spec.raw_opacity.1) as f32);
        for coeff in 0..k {
            for _ in 0..3 {
                let value = if coeff == 0 { rng.uniform(-1.4, 1.4) } else { rng.uniform(-spec.sh_rest, spec.sh_rest) };
                g.sh.push(value as f32);
            }
        }
    }
    g
}

/// A 160×120 camera at the identity and `spec`'s Gaussians spread over a view three times wider than its own:
/// many straddle the image border or lie outside it, and many of those inside project with their `x/z` or `y/z`
/// clamped (the tests of the eight-lane projection paths against the scalar ones).
///
/// Hand-made edge cases follow the random Gaussians: a large one whose mean lies exactly on the clamp limit of
/// `x/z` (and one on that of `y/z`), an axis-aligned one on the principal axis (exact zeros off the diagonals),
/// one so large that its screen covariance overflows (culled by its determinant), and one at the camera centre.
pub fn wide_view_scene(seed: u64, spec: &SceneSpec) -> (Gaussians, Camera) {
    let camera = Camera::new(200.0, 180.0, 80.0, 60.0, 160, 120).expect("a valid camera");
    let wide = Camera::new(200.0 / 3.0, 180.0 / 3.0, 80.0, 60.0, 160, 120).expect("a valid camera");
    let mut g = random_scene(seed, spec, &wide, &Pose::identity());
    let view = crate::render::project::View::<f32>::new(&camera, &Pose::identity());
    let k3 = 3 * num_sh_coeffs(spec.sh_degree);
    let edge_cases: [([f32; 3], f32, [f32; 4]); 5] = [
        ([view.lim_x.1, 0.0, 1.0], -0.5, [0.9, 0.1, -0.2, 0.3]),
        ([0.0, -view.lim_y.0 * 2.0, 2.0], -0.5, [0.8, -0.3, 0.1, 0.2]),
        ([0.0, 0.0, 2.0], -2.0, [1.0, 0.0, 0.0, 0.0]),
        ([0.1, 0.0, 3.0], 30.0, [1.0, 0.0, 0.0, 0.0]),
        ([0.0, 0.0, 0.0], -2.0, [1.0, 0.0, 0.0, 0.0]),
    ];
    for (mean, log_scale, quat) in edge_cases {
        g.means.push(mean);
        g.log_scales.push([log_scale, log_scale - 0.5, log_scale + 0.3]);
        g.quats.push(quat);
        g.raw_opacities.push(3.0);
        g.sh.extend((0..k3).map(|k| if k < 3 { 0.5 } else { 0.1 }));
    }
    (g, camera)
}

/// The ranges of [`frustum_scene`]: depths 2–6, σ about 1–5 cm (a few pixels at VGA), opacities 0.12–0.95,
/// view-dependent colour of amplitude 0.2 per SH coefficient.
pub fn frustum_spec(count: usize, sh_degree: usize) -> SceneSpec {
    SceneSpec { count, sh_degree, depth: (2.0, 6.0), log_scale: (-4.6, -3.0), raw_opacity: (-2.0, 3.0), sh_rest: 0.2 }
}

/// The speed benchmark's scene (issue 13): `count` random Gaussians filling the view frustum of `camera` at
/// `cam_from_world` between depths 2 and 6 ([`frustum_spec`]) — deep overlap, every pixel covered, compositing
/// stopping after a few hundred splats. Fixed `seed`, so the Rust and Python benchmarks time the same scene.
pub fn frustum_scene(seed: u64, count: usize, sh_degree: usize, camera: &Camera, cam_from_world: &Pose) -> Gaussians {
    random_scene(seed, &frustum_spec(count, sh_degree), camera, cam_from_world)
}

/// Half-sizes and centre of the box-shaped room of [`room_scene`], in world units.
pub const ROOM_HALF_SIZE: [f64; 3] = [3.0, 2.0, 3.5];
pub const ROOM_CENTER: [f64; 3] = [0.0, 0.0, 2.5];

/// The benchmarks' two fixed scenes, 100k Gaussians of SH degree 3 seen at 640×480 from the identity pose:
/// `"frustum"` ([`frustum_scene`], fx = 499.2, issue 13's scene) and `"room"` ([`room_scene`], fx = 525), or
/// `None` for another name. The benchmarks and the profiling examples (`stage_times`, `digest`) take them by
/// name, so that they all time the same scenes.
pub fn benchmark_scene(name: &str) -> Option<(Camera, Gaussians)> {
    let pose = Pose::identity();
    let camera = |fx| Camera::new(fx, fx, 320.0, 240.0, 640, 480).expect("a valid camera");
    match name {
        "frustum" => {
            let camera = camera(499.2);
            Some((camera, frustum_scene(42, 100_000, 3, &camera, &pose)))
        }
        "room" => {
            let camera = camera(525.0);
            Some((camera, room_scene(42, 100_000, 3, &camera, &pose)))
        }
        _ => None,
    }
}

/// A textured room the way a trained map looks: flat Gaussians (σ about 1–3 cm in the wall, 2 mm across it),
/// mostly opaque, on the inner walls of a box, placed where rays of `camera` at `cam_from_world` hit them.
/// Colours follow a smooth multi-scale pattern of the wall position, so images have texture at every scale.
pub fn room_scene(seed: u64, count: usize, sh_degree: usize, camera: &Camera, cam_from_world: &Pose) -> Gaussians {
    let mut rng = Rng::new(seed);
    let world_from_cam = cam_from_world.inverse();
    let origin = world_from_cam.translation;
    let k = num_sh_coeffs(sh_degree);
    let mut g = Gaussians { sh_degree, ..Default::default() };
    while g.len() < count {
        // Oversample the view a little so the border of the image is covered too.
        let u = rng.uniform(-0.1, 1.1) * camera.width as f64;
        let v = rng.uniform(-0.1, 1.1) * camera.height as f64;
        let ray_cam = Vector3::new((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0);
        let ray = world_from_cam.rotation * ray_cam.normalize();
        let Some((hit, axis)) = box_exit(&origin, &ray) else { continue };
        let normal = {
            let mut n = Vector3::zeros();
            n[axis] = if hit[axis] > ROOM_CENTER[axis] { -1.0 } else { 1.0 };
            n
        };
        let p = hit + normal * rng.uniform(0.0, 0.004);
        // Local frame (t1, t2, n): the Gaussian's thin axis along the wall normal.
        let t1 = Vector3::from_fn(|r, _| if r == (axis + 1) % 3 { 1.0 } else { 0.0 });
        let t2 = normal.cross(&t1);
        let rot = nalgebra::Matrix3::from_columns(&[t1, t2, normal]);
        let spin = nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Unit::new_normalize(normal),
            rng.uniform(0.0, std::f64::consts::PI),
        );
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
            spin.matrix() * rot,
        ));
        g.means.push([p.x as f32, p.y as f32, p.z as f32]);
        let s = rng.uniform(-4.3, -3.3);
        g.log_scales.push([s as f32, (s + rng.uniform(-0.3, 0.3)) as f32, -6.2]);
        g.quats.push([q.w as f32, q.i as f32, q.j as f32, q.k as f32]);
        g.raw_opacities.push(rng.uniform(0.5, 5.0) as f32);
        let color = wall_color(&p);
        for coeff in 0..k {
            for ch in 0..3 {
                let value = if coeff == 0 { (color[ch] - 0.5) / crate::sh::C0 } else { rng.uniform(-0.05, 0.05) };
                g.sh.push(value as f32);
            }
        }
    }
    g
}

/// Where a ray from inside the room leaves it, and the axis of the wall it hits.
fn box_exit(origin: &Vector3<f64>, ray: &Vector3<f64>) -> Option<(Vector3<f64>, usize)> {
    let mut best: Option<(f64, usize)> = None;
    for axis in 0..3 {
        if ray[axis].abs() < 1e-12 {
            continue;
        }
        let wall = ROOM_CENTER[axis] + ROOM_HALF_SIZE[axis] * ray[axis].signum();
        let t = (wall - origin[axis]) / ray[axis];
        if t > 0.0 && best.is_none_or(|(bt, _)| t < bt) {
            best = Some((t, axis));
        }
    }
    best.map(|(t, axis)| (origin + ray * t, axis))
}

/// A smooth, aperiodic colour pattern of the position (sums of sines at several scales).
pub fn wall_color(p: &Vector3<f64>) -> [f64; 3] {
    let wave = |a: f64, b: f64, c: f64, f: f64| (f * (a * p.x + b * p.y + c * p.z)).sin();
    let r =
        0.5 + 0.22 * wave(1.0, 0.3, 0.7, 2.1) + 0.15 * wave(0.2, 1.0, -0.5, 6.3) + 0.08 * wave(-0.7, 0.4, 1.0, 17.0);
    let g =
        0.5 + 0.22 * wave(0.4, -1.0, 0.2, 1.7) + 0.15 * wave(1.0, 0.1, 0.6, 5.1) + 0.08 * wave(0.3, 0.9, -0.8, 14.0);
    let b =
        0.5 + 0.22 * wave(-0.6, 0.5, 1.0, 2.5) + 0.15 * wave(0.7, -0.6, 0.2, 7.7) + 0.08 * wave(1.0, -0.2, 0.4, 19.0);
    [r.clamp(0.02, 0.98), g.clamp(0.02, 0.98), b.clamp(0.02, 0.98)]
}
