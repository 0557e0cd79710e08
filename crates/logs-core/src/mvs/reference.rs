//! The plain per-pixel twin of the sweep's cost: for one reference pixel and plane, each source's window is
//! sampled sample by sample and its NCC computed by the textbook two-pass formula in f64, then the best `k`
//! are averaged after a sort. Slow (`window²` samples per pixel, plane and source) and obviously right; the
//! fast path ([`super::sweep`]) must agree with it. It samples through the same [`super::sweep::sample`] so
//! both see the same warped values and the same "unseen" decisions at image borders.

use super::sweep::{plane_inverse_depths, row_terms, sample, PairGeometry};
use super::{check_image, PosedImage, SweepOptions, MAX_COST};
use crate::{input_error, Result};

/// The aggregated cost of reference pixel `(col, row)` on plane `plane`; NaN when the pixel has no reference
/// window (border or untextured).
pub fn pixel_cost(
    reference: &PosedImage,
    sources: &[PosedImage],
    options: &SweepOptions,
    col: usize,
    row: usize,
    plane: usize,
) -> f32 {
    let (w, h) = (reference.camera.width as usize, reference.camera.height as usize);
    let r = options.window / 2;
    if col < r || row < r || col + r >= w || row + r >= h {
        return f32::NAN;
    }
    let patch = |get: &dyn Fn(usize, usize) -> f32| -> Vec<f64> {
        let mut values = Vec::new();
        for rr in row - r..=row + r {
            for cc in col - r..=col + r {
                values.push(get(cc, rr) as f64);
            }
        }
        values
    };
    let mean_var = |x: &[f64]| {
        let mean = x.iter().sum::<f64>() / x.len() as f64;
        (mean, x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / x.len() as f64)
    };
    let ref_patch = patch(&|c, r| reference.grey[r * w + c]);
    let (ref_mean, ref_var) = mean_var(&ref_patch);
    let min_var = (options.min_texture as f64).powi(2);
    if ref_var < min_var || ref_var <= 0.0 {
        return f32::NAN;
    }
    let rho = plane_inverse_depths(options)[plane];
    let mut costs: Vec<f64> = sources
        .iter()
        .map(|src| {
            let hom = PairGeometry::new(reference, src).homography(rho);
            let (sw, sh) = (src.camera.width as usize, src.camera.height as usize);
            let warped =
                patch(&|c, r| sample(&hom, &row_terms(&hom, r as f32 + 0.5), c as f32 + 0.5, src.grey, sw, sh));
            if warped.iter().any(|v| v.is_nan()) {
                return MAX_COST as f64;
            }
            let (src_mean, src_var) = mean_var(&warped);
            if src_var <= min_var {
                return MAX_COST as f64;
            }
            let cov = ref_patch.iter().zip(&warped).map(|(a, b)| (a - ref_mean) * (b - src_mean)).sum::<f64>()
                / ref_patch.len() as f64;
            1.0 - (cov / (ref_var * src_var).sqrt()).clamp(-1.0, 1.0)
        })
        .collect();
    costs.sort_by(f64::total_cmp);
    let k = options.best_k.min(sources.len());
    (costs[..k].iter().sum::<f64>() / k as f64) as f32
}

/// The cost volume `[P, H, W]` by [`pixel_cost`] (same layout as [`super::cost_volume`]).
pub fn cost_volume(reference: &PosedImage, sources: &[PosedImage], options: &SweepOptions) -> Result<Vec<f32>> {
    options.validate()?;
    if sources.is_empty() {
        return Err(input_error!("multi-view stereo needs at least one source view"));
    }
    check_image("reference image", reference, options.window)?;
    for (s, src) in sources.iter().enumerate() {
        check_image(&format!("source image {s}"), src, options.window)?;
    }
    let (w, h) = (reference.camera.width as usize, reference.camera.height as usize);
    let mut volume = Vec::with_capacity(options.num_planes * w * h);
    for plane in 0..options.num_planes {
        for row in 0..h {
            for col in 0..w {
                volume.push(pixel_cost(reference, sources, options, col, row, plane));
            }
        }
    }
    Ok(volume)
}
