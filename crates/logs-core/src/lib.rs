//! `logs-core`: the numeric core of `logs` — Gaussian-splatting rendering, gradients, map I/O — on the CPU.
//!
//! # Conventions (the whole crate keeps them)
//! - Poses are named `a_from_b`; a camera's pose is `cam_from_world` (world → camera), f64.
//! - Camera axes are OpenCV's: x right, y down, z forward. A pixel `(i, j)` (column, row) has its centre at
//!   `(i + 0.5, j + 0.5)` in the coordinates where the pinhole projection is `u = fx·x/z + cx`.
//! - Pose perturbation is on the left, in the camera frame: `cam_from_world ← Exp(δ)·cam_from_world` with
//!   `δ = [ρ; φ]` (translation first). Pose gradients are 6-vectors on that tangent.
//! - Quaternions are wxyz and may be unnormalised; they are normalised where used.
//! - Gaussians are structure-of-arrays in their optimised spaces: `means [N,3]`, `log_scales [N,3]`,
//!   `quats [N,4]`, `raw_opacities [N]` (logits), `sh [N,(d+1)²,3]`. Gradients are named `v_<name>`.
//! - f32 for Gaussians, images and per-Gaussian gradients; f64 for poses, intrinsics and pose-gradient sums.
//! - Results do not depend on the number of threads: reductions run per tile / per fixed-size chunk and are
//!   combined in a fixed order.
//! - Images are row-major `[H, W, C]` flat `Vec<f32>`.

// Index loops over several parallel arrays read more clearly than zipped iterators in the numeric kernels.
#![allow(clippy::needless_range_loop)]

pub mod camera;
pub mod error;
pub mod fastmath;
pub mod gaussians;
pub mod grad;
pub mod icp;
pub mod image;
pub mod jacobian;
pub mod loss;
pub mod mask;
pub mod mvs;
pub mod optim;
pub mod ply;
pub mod refine;
pub mod render;
pub mod rng;
pub mod se3;
pub mod sh;
pub mod synthetic;
pub mod train;
mod unwritten;

pub use camera::Camera;
pub use error::{Error, Result};
pub use gaussians::{GaussianSet, Gaussians};
pub use se3::Pose;
