//! Shared scene builders for the integration tests.
#![allow(dead_code)]

use logs_core::rng::Rng;
use logs_core::se3::{exp, Pose};
use logs_core::synthetic::{random_scene, SceneSpec};
use logs_core::{Camera, Gaussians};
use nalgebra::Vector6;

/// A small odd-sized camera (partial edge tiles in both directions).
pub fn small_camera() -> Camera {
    Camera::new(60.0, 58.0, 23.7, 19.2, 45, 37).unwrap()
}

/// A random, non-trivial camera pose.
pub fn random_pose(seed: u64) -> Pose {
    let mut rng = Rng::new(seed ^ 0xABCD);
    let delta = Vector6::from_fn(|k, _| if k < 3 { rng.uniform(-2.0, 2.0) } else { rng.uniform(-1.0, 1.0) });
    exp(&delta)
}

/// A well-conditioned scene for finite differences: opacities ≤ 0.8 (the 0.99 clamp never binds), Gaussians
/// a few pixels wide.
pub fn fd_scene(seed: u64, count: usize, sh_degree: usize, camera: &Camera, pose: &Pose) -> Gaussians {
    let spec = SceneSpec {
        count,
        sh_degree,
        depth: (2.0, 5.0),
        log_scale: (-2.6, -1.6),
        raw_opacity: (-1.5, 1.4),
        sh_rest: 0.3,
    };
    random_scene(seed, &spec, camera, pose)
}

/// Random cotangent image of `len` values in [-1, 1].
pub fn random_cotangent(seed: u64, len: usize) -> Vec<f32> {
    let mut rng = Rng::new(seed ^ 0x5EED);
    (0..len).map(|_| rng.uniform(-1.0, 1.0) as f32).collect()
}
