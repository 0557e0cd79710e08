//! Deterministic synthetic scenes for tests, benchmarks and the demo: a fixed seed gives the same Gaussians on
//! every machine (SplitMix64, no external RNG).

use nalgebra::Vector3;

use crate::camera::Camera;
use crate::gaussians::{num_sh_coeffs, Gaussians};
use crate::se3::Pose;

/// SplitMix64: tiny, fast, and the same sequence everywhere.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9E37_79B9_7F4A_7C15)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u = self.unit().max(1e-300);
        let v = self.unit();
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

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
