//! Pixel masks of the pose refinement (METHOD.md §2.4): `M = (M_grad ∪ M_fea) ∩ M_occ`.
//!
//! # Contract
//! - Images are row-major `[H, W, 3]` (colour) or `[H, W]` flat slices; masks are `[H, W]` `bool`.
//! - `M_grad` ([`gradient_mask`]): the Scharr gradient magnitude of the grey query above a threshold. Grey is
//!   `0.299 R + 0.587 G + 0.114 B` (OpenCV's `RGB2GRAY`) in the image's own units — `[0, 1]` for the float
//!   images of this crate. The Scharr kernels are OpenCV's unnormalised ones (`[[−3, 0, 3], [−10, 0, 10],
//!   [−3, 0, 3]]` and its transpose, borders reflected without repeating the edge pixel, `BORDER_REFLECT_101`),
//!   so a unit step between two columns gives a magnitude of 16 on both sides of the step. The magnitude is
//!   `sqrt(gx² + gy²)`. Thresholds ([`GradientThreshold`]): `Absolute(τ)` in those units (the paper's τ = 1
//!   on a 0..255 grey image is `Absolute(1/255)` here), or `MedianFactor(f)`: `f ×` the median magnitude over
//!   the image (the authors' code: `f = 1.1`; the median is the lower middle value for an even count, as
//!   `torch.median`). A pixel is in the mask when its magnitude is strictly above the threshold, so a flat image
//!   gives an empty `M_grad` under either rule.
//! - `M_fea` ([`feature_mask`]): the `(2τ+1)²` window of pixels around each keypoint (paper τ = 10), clipped
//!   at the image border. Keypoints are `(x, y)` in pixels with pixel centres at +0.5 (the crate convention,
//!   and COLMAP's), so a keypoint lies in pixel `(⌊x⌋, ⌊y⌋)`. Which keypoints (all, or PnP inliers) is the
//!   caller's choice.
//! - `M_occ` ([`occupancy_mask`]): rendered occupancy strictly above a threshold (0.99).
//! - [`selection_mask`] is the pose-independent part `M_grad ∪ M_fea`; with neither part enabled (no gradient
//!   threshold and no keypoints) it selects every pixel. [`with_occupancy`] intersects it with `M_occ`.
//! - Sizes that do not match and non-finite keypoints are an [`crate::Error::Input`].

use rayon::prelude::*;

use crate::{input_error, Result};

/// The threshold of `M_grad`, in units of the unnormalised Scharr magnitude of the grey image (see the module
/// contract).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GradientThreshold {
    /// Magnitude `> τ`.
    Absolute(f32),
    /// Magnitude `> factor × median magnitude` (authors' code: 1.1).
    MedianFactor(f32),
}

impl GradientThreshold {
    /// The default factor of [`GradientThreshold::MedianFactor`] (the authors' code).
    pub const DEFAULT_MEDIAN_FACTOR: f32 = 1.1;
    /// The default `τ` of [`GradientThreshold::Absolute`]: 1/255, the paper's τ = 1 on 0..255 grey.
    pub const DEFAULT_ABSOLUTE: f32 = 1.0 / 255.0;
}

/// How the refinement mask is built.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MaskOptions {
    /// `M_grad`'s threshold; `None` leaves `M_grad` out.
    pub gradient: Option<GradientThreshold>,
    /// `M_fea`'s half-width τ in pixels (window `(2τ+1)²`); used when keypoints are given.
    pub feature_radius: u32,
    /// `M_occ`: occupancy `>` this.
    pub min_occupancy: f32,
}

impl Default for MaskOptions {
    /// The authors' code: gradient above 1.1 × median, τ_fea = 10, occupancy > 0.99.
    fn default() -> Self {
        Self {
            gradient: Some(GradientThreshold::MedianFactor(GradientThreshold::DEFAULT_MEDIAN_FACTOR)),
            feature_radius: 10,
            min_occupancy: 0.99,
        }
    }
}

fn check_len(name: &str, got: usize, want: usize, what: &str) -> Result<()> {
    if got != want {
        return Err(input_error!("{name} has {got} values, expected {want} ({what})"));
    }
    Ok(())
}

/// Grey `[H, W]` of a colour image `[H, W, 3]`: `0.299 R + 0.587 G + 0.114 B`.
pub fn grey(color: &[f32], width: usize, height: usize) -> Result<Vec<f32>> {
    check_len("colour image", color.len(), 3 * width * height, "H·W·3")?;
    Ok(color.chunks_exact(3).map(|c| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]).collect())
}

/// `BORDER_REFLECT_101` index (`−1 → 1`, `n → n − 2`); sizes of 1 replicate.
#[inline]
fn reflect(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let n = n as isize;
    let i = if i < 0 { -i } else { i };
    (if i >= n { 2 * (n - 1) - i } else { i }) as usize
}

/// Scharr gradient magnitude `[H, W]` of a grey image `[H, W]` (unnormalised OpenCV kernels, reflect-101).
pub fn scharr_magnitude(grey: &[f32], width: usize, height: usize) -> Result<Vec<f32>> {
    check_len("grey image", grey.len(), width * height, "H·W")?;
    let mut out = vec![0.0f32; width * height];
    if width == 0 || height == 0 {
        return Ok(out);
    }
    out.par_chunks_mut(width).enumerate().for_each(|(r, row)| {
        let rows = [-1isize, 0, 1].map(|d| &grey[reflect(r as isize + d, height) * width..][..width]);
        for (c, out) in row.iter_mut().enumerate() {
            let (cl, cr) = (reflect(c as isize - 1, width), reflect(c as isize + 1, width));
            let px = |k: usize, col: usize| rows[k][col];
            let gx = 3.0 * (px(0, cr) - px(0, cl)) + 10.0 * (px(1, cr) - px(1, cl)) + 3.0 * (px(2, cr) - px(2, cl));
            let gy = 3.0 * (px(2, cl) - px(0, cl)) + 10.0 * (px(2, c) - px(0, c)) + 3.0 * (px(2, cr) - px(0, cr));
            *out = (gx * gx + gy * gy).sqrt();
        }
    });
    Ok(out)
}

/// The lower median of `values` (`torch.median`); 0 for an empty slice.
pub fn lower_median(values: &[f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let mut v = values.to_vec();
    let k = (v.len() - 1) / 2;
    *v.select_nth_unstable_by(k, f32::total_cmp).1
}

/// `M_grad` of a colour image `[H, W, 3]`.
pub fn gradient_mask(color: &[f32], width: usize, height: usize, threshold: GradientThreshold) -> Result<Vec<bool>> {
    let magnitude = scharr_magnitude(&grey(color, width, height)?, width, height)?;
    let tau = match threshold {
        GradientThreshold::Absolute(t) => t,
        GradientThreshold::MedianFactor(f) => f * lower_median(&magnitude),
    };
    if !tau.is_finite() {
        return Err(input_error!("gradient threshold must be finite, got {threshold:?}"));
    }
    Ok(magnitude.iter().map(|&m| m > tau).collect())
}

/// `M_fea`: the `(2·radius+1)²` windows around `keypoints` (`(x, y)` pixels, centres at +0.5), clipped.
pub fn feature_mask(width: usize, height: usize, keypoints: &[[f64; 2]], radius: u32) -> Result<Vec<bool>> {
    let mut mask = vec![false; width * height];
    let r = radius as i64;
    for (k, kp) in keypoints.iter().enumerate() {
        if !(kp[0].is_finite() && kp[1].is_finite()) {
            return Err(input_error!("keypoint {k} is not finite: {kp:?}"));
        }
        let (x, y) = (kp[0].floor().clamp(-1e9, 1e9) as i64, kp[1].floor().clamp(-1e9, 1e9) as i64);
        let (c0, c1) = ((x - r).max(0), (x + r).min(width as i64 - 1));
        let (r0, r1) = ((y - r).max(0), (y + r).min(height as i64 - 1));
        for row in r0..=r1 {
            for col in c0..=c1 {
                mask[row as usize * width + col as usize] = true;
            }
        }
    }
    Ok(mask)
}

/// `M_occ`: `occupancy > min_occupancy`.
pub fn occupancy_mask(occupancy: &[f32], min_occupancy: f32) -> Vec<bool> {
    occupancy.iter().map(|&o| o > min_occupancy).collect()
}

/// The pose-independent part `M_grad ∪ M_fea` for a query `[H, W, 3]` (every pixel when neither is enabled).
pub fn selection_mask(
    color: &[f32],
    width: usize,
    height: usize,
    keypoints: Option<&[[f64; 2]]>,
    options: &MaskOptions,
) -> Result<Vec<bool>> {
    check_len("query image", color.len(), 3 * width * height, "H·W·3")?;
    let grad = options.gradient.map(|t| gradient_mask(color, width, height, t)).transpose()?;
    let fea = keypoints.map(|k| feature_mask(width, height, k, options.feature_radius)).transpose()?;
    Ok(match (grad, fea) {
        (None, None) => vec![true; width * height],
        (Some(g), None) => g,
        (None, Some(f)) => f,
        (Some(g), Some(f)) => g.iter().zip(&f).map(|(a, b)| *a || *b).collect(),
    })
}

/// `selection ∩ M_occ`.
pub fn with_occupancy(selection: &[bool], occupancy: &[f32], min_occupancy: f32) -> Result<Vec<bool>> {
    check_len("occupancy", occupancy.len(), selection.len(), "the mask's H·W")?;
    Ok(selection.iter().zip(occupancy).map(|(&s, &o)| s && o > min_occupancy).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rgb(grey: &[f32]) -> Vec<f32> {
        grey.iter().flat_map(|&g| [g, g, g]).collect()
    }

    #[test]
    fn scharr_of_a_vertical_step_is_16_on_both_sides_of_it() {
        let (w, h) = (8, 5);
        let img: Vec<f32> = (0..w * h).map(|o| if o % w >= 4 { 1.0 } else { 0.0 }).collect();
        let m = scharr_magnitude(&img, w, h).unwrap();
        for r in 0..h {
            for c in 0..w {
                let want = if c == 3 || c == 4 { 16.0 } else { 0.0 };
                assert_eq!(m[r * w + c], want, "row {r} col {c}");
            }
        }
        // The transposed image gives the same along rows; a ramp of slope s gives 32·s in the interior.
        let ramp: Vec<f32> = (0..w * h).map(|o| 0.1 * (o / w) as f32).collect();
        let m = scharr_magnitude(&ramp, w, h).unwrap();
        assert!((m[2 * w + 3] - 3.2).abs() < 1e-5, "{}", m[2 * w + 3]);
        // Reflect-101 makes the border rows of a ramp flat in y.
        assert_eq!(m[3], 0.0);
    }

    #[test]
    fn gradient_mask_thresholds() {
        let (w, h) = (10, 6);
        // A faint ramp (0.2 + 0.001·col) in columns 0..=6, then 0.8: rows are equal, so gx = 16·(g[c+1] − g[c−1]).
        let g: Vec<f32> = (0..w * h).map(|o| if o % w >= 7 { 0.8 } else { 0.2 + 0.001 * (o % w) as f32 }).collect();
        let color = rgb(&g);
        let abs = gradient_mask(&color, w, h, GradientThreshold::Absolute(1.0)).unwrap();
        for o in 0..w * h {
            assert_eq!(abs[o], o % w == 6 || o % w == 7, "pixel {o}");
        }
        // Per row: 0 at columns 0, 8, 9 (reflected borders, flat part), ≈0.032 at 1..=5 (ramp), ≈9.5 at 6, 7 (the
        // step): the lower median is the ramp's 0.032, so 1.1 × median keeps the step only.
        let med = gradient_mask(&color, w, h, GradientThreshold::MedianFactor(1.1)).unwrap();
        assert_eq!(med, abs);
        // The paper's τ = 1 on 0..255 grey is 1/255 here: it keeps the ramp (0.032 > 0.0039) too.
        let paper = gradient_mask(&color, w, h, GradientThreshold::Absolute(1.0 / 255.0)).unwrap();
        for o in 0..w * h {
            assert_eq!(paper[o], (1..=7).contains(&(o % w)), "pixel {o}");
        }
        let flat = rgb(&vec![0.5; w * h]);
        assert!(!gradient_mask(&flat, w, h, GradientThreshold::MedianFactor(1.1)).unwrap().iter().any(|&b| b));
        assert!(gradient_mask(&color, w, h + 1, GradientThreshold::Absolute(1.0)).is_err());
    }

    #[test]
    fn feature_windows_are_clipped_squares() {
        let (w, h) = (20, 12);
        let m = feature_mask(w, h, &[[5.5, 6.2], [19.9, 0.1], [-3.0, 5.0]], 2).unwrap();
        // Around pixel (5, 6); around (19, 0), clipped; around (−3, 5) the columns −5..−1 are all outside.
        let want = |c: usize, r: usize| (3..=7).contains(&c) && (4..=8).contains(&r) || c >= 17 && r <= 2;
        for r in 0..h {
            for c in 0..w {
                assert_eq!(m[r * w + c], want(c, r), "({c}, {r})");
            }
        }
        assert_eq!(m.iter().filter(|&&b| b).count(), 25 + 9);
        assert!(feature_mask(w, h, &[[f64::NAN, 1.0]], 2).is_err());
        let m = feature_mask(w, h, &[[0.5, 0.5]], 0).unwrap();
        assert_eq!(m.iter().filter(|&&b| b).count(), 1);
    }

    #[test]
    fn selection_and_occupancy_combine() {
        let (w, h) = (10, 6);
        let g: Vec<f32> = (0..w * h).map(|o| if o % w >= 5 { 0.8 } else { 0.2 }).collect();
        let color = rgb(&g);
        let opts = MaskOptions { gradient: Some(GradientThreshold::Absolute(1.0)), ..Default::default() };
        let opts = MaskOptions { feature_radius: 1, ..opts };
        let sel = selection_mask(&color, w, h, Some(&[[1.5, 1.5]]), &opts).unwrap();
        for o in 0..w * h {
            let (c, r) = (o % w, o / w);
            assert_eq!(sel[o], c == 4 || c == 5 || (c <= 2 && r <= 2), "pixel {o}");
        }
        let occupancy: Vec<f32> = (0..w * h).map(|o| if o / w < 3 { 0.995 } else { 0.99 }).collect();
        let m = with_occupancy(&sel, &occupancy, 0.99).unwrap();
        for o in 0..w * h {
            assert_eq!(m[o], sel[o] && o / w < 3, "pixel {o}");
        }
        assert_eq!(occupancy_mask(&occupancy, 0.99), (0..w * h).map(|o| o / w < 3).collect::<Vec<_>>());
        let all = MaskOptions { gradient: None, ..opts };
        assert!(selection_mask(&color, w, h, None, &all).unwrap().iter().all(|&b| b));
        assert!(with_occupancy(&sel, &occupancy[1..], 0.99).is_err());
    }

    #[test]
    fn lower_median_matches_torch() {
        assert_eq!(lower_median(&[3.0, 1.0, 2.0, 4.0]), 2.0);
        assert_eq!(lower_median(&[5.0, 1.0, 3.0]), 3.0);
        assert_eq!(lower_median(&[]), 0.0);
    }
}
