//! The plain reference renderer: for every pixel, every Gaussian, sorted front to back — no tiles, no bounding
//! boxes, no vectorisation, f64 throughout. It defines what the fast path must compute, and the
//! finite-difference gradient tests differentiate it.

use super::project::{intermediates, RenderSettings, View, ALPHA_MAX, ALPHA_MIN, T_MIN};
use crate::camera::Camera;
use crate::gaussians::GaussianSet;
use crate::se3::Pose;

/// f64 images: colour `[H, W, 3]`, depth `[H, W]`, occupancy `[H, W]`.
#[derive(Clone, Debug, Default)]
pub struct ReferenceImages {
    pub color: Vec<f64>,
    pub depth: Vec<f64>,
    pub occupancy: Vec<f64>,
    /// `[H, W]` a hash of which Gaussians contributed and where compositing stopped: equal signatures mean two
    /// renders lie on the same smooth piece of the renderer (finite differences must not straddle a jump).
    pub signature: Vec<u64>,
}

/// Render f64 parameters (use [`crate::Gaussians::to_f64`] for a map).
pub fn render_reference(
    gaussians: &GaussianSet<f64>,
    camera: &Camera,
    cam_from_world: &Pose,
    settings: &RenderSettings,
) -> ReferenceImages {
    let view = View::<f64>::new(camera, cam_from_world);
    struct Projected {
        mean: [f64; 2],
        conic: [f64; 3],
        depth: f64,
        opacity: f64,
        color: [f64; 3],
    }
    let mut visible: Vec<(f64, usize, Projected)> = (0..gaussians.len())
        .filter_map(|i| {
            let it = intermediates::<f64>(gaussians, i, &view, settings)?;
            let p = Projected {
                mean: it.view.mean2d,
                conic: [it.view.conic[(0, 0)], it.view.conic[(0, 1)], it.view.conic[(1, 1)]],
                depth: it.p_cam.z,
                opacity: it.opacity,
                color: it.view.color_unclamped.map(|c| c.max(0.0)),
            };
            Some((it.p_cam.z, i, p))
        })
        .collect();
    visible.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));

    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut out = ReferenceImages {
        color: vec![0.0; 3 * w * h],
        depth: vec![0.0; w * h],
        occupancy: vec![0.0; w * h],
        signature: vec![0; w * h],
    };
    let bg = settings.background.map(|b| b as f64);
    for row in 0..h {
        for col in 0..w {
            let (qx, qy) = (col as f64 + 0.5, row as f64 + 0.5);
            let mut t = 1.0;
            let mut color = [0.0; 3];
            let mut depth = 0.0;
            let mut signature = 0u64;
            for (_, index, g) in &visible {
                let (dx, dy) = (qx - g.mean[0], qy - g.mean[1]);
                let power = -0.5 * (g.conic[0] * dx * dx + g.conic[2] * dy * dy) - g.conic[1] * dx * dy;
                if power > 0.0 {
                    continue;
                }
                let alpha = (g.opacity * power.exp()).min(ALPHA_MAX as f64);
                if alpha < ALPHA_MIN as f64 {
                    continue;
                }
                let next_t = t * (1.0 - alpha);
                if next_t < T_MIN as f64 {
                    signature = signature.wrapping_add(0xDEAD_BEEF ^ *index as u64);
                    break;
                }
                signature = signature.wrapping_add((*index as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
                for (acc, c) in color.iter_mut().zip(g.color) {
                    *acc += c * alpha * t;
                }
                depth += g.depth * alpha * t;
                t = next_t;
            }
            let o = row * w + col;
            for ch in 0..3 {
                out.color[3 * o + ch] = color[ch] + t * bg[ch];
            }
            out.depth[o] = depth;
            out.occupancy[o] = 1.0 - t;
            out.signature[o] = signature;
        }
    }
    out
}
