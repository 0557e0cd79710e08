//! Image resampling shared by the stages: area-weighted shrinking of images `[H, W, C]` and of depth maps
//! `[H, W]` with invalid pixels (the refinement's coarse-to-fine pyramid uses both).
//!
//! # Contract
//! - [`downsample_area`] is an exact box filter for integer factors and keeps the mean for any ratio (partial
//!   pixels count by their covered fraction); sums in f64, rows in parallel, results independent of the thread
//!   count (each output value is computed by one thread in a fixed order).
//! - [`downsample_depth`] averages the valid depths (finite, > 0) only and marks an output pixel invalid (0)
//!   when valid pixels cover less than half of it.

use rayon::prelude::*;

/// Area-weighted resampling of `[h, w, channels]` to `[out_h, out_w, channels]`: each output pixel is the mean
/// of the input area it covers (an exact box filter for integer factors; for other ratios partial pixels count
/// by their covered fraction). Meant for shrinking.
pub fn downsample_area(
    image: &[f32],
    width: usize,
    height: usize,
    channels: usize,
    out_width: usize,
    out_height: usize,
) -> Vec<f32> {
    assert_eq!(image.len(), width * height * channels, "image size");
    let weights = |n_in: usize, n_out: usize| -> Vec<Vec<(usize, f64)>> {
        let scale = n_in as f64 / n_out as f64;
        (0..n_out)
            .map(|i| {
                let (lo, hi) = (i as f64 * scale, (i + 1) as f64 * scale);
                let (s0, s1) = (lo.floor() as usize, (hi.ceil() as usize).min(n_in));
                (s0..s1)
                    .filter_map(|s| {
                        let overlap = hi.min(s as f64 + 1.0) - lo.max(s as f64);
                        (overlap > 1e-12).then_some((s, overlap / scale))
                    })
                    .collect()
            })
            .collect()
    };
    let (wx, wy) = (weights(width, out_width), weights(height, out_height));
    // Horizontal pass (f64), then vertical.
    let mut tmp = vec![0.0f64; height * out_width * channels];
    tmp.par_chunks_mut(out_width * channels).enumerate().for_each(|(r, row)| {
        for (i, taps) in wx.iter().enumerate() {
            for &(s, w) in taps {
                for ch in 0..channels {
                    row[i * channels + ch] += w * image[(r * width + s) * channels + ch] as f64;
                }
            }
        }
    });
    let mut out = vec![0.0f32; out_height * out_width * channels];
    out.par_chunks_mut(out_width * channels).enumerate().for_each(|(r, row)| {
        let mut acc = vec![0.0f64; out_width * channels];
        for &(s, w) in &wy[r] {
            for (a, t) in acc.iter_mut().zip(&tmp[s * out_width * channels..(s + 1) * out_width * channels]) {
                *a += w * t;
            }
        }
        for (o, a) in row.iter_mut().zip(&acc) {
            *o = *a as f32;
        }
    });
    out
}

/// [`downsample_area`] of a depth map `[h, w]` over its valid pixels (finite, > 0): an output pixel is the mean
/// of the valid depths it covers, or 0 (invalid) when valid pixels cover less than half of it.
pub fn downsample_depth(depth: &[f32], width: usize, height: usize, out_width: usize, out_height: usize) -> Vec<f32> {
    let both: Vec<f32> =
        depth.iter().flat_map(|&d| if d.is_finite() && d > 0.0 { [d, 1.0] } else { [0.0, 0.0] }).collect();
    let small = downsample_area(&both, width, height, 2, out_width, out_height);
    small.chunks_exact(2).map(|v| if v[1] >= 0.5 { v[0] / v[1] } else { 0.0 }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsample_is_a_box_filter_for_integer_factors_and_keeps_the_mean() {
        let (w, h) = (6, 4);
        let img: Vec<f32> = (0..w * h * 2).map(|k| (k * 37 % 11) as f32).collect();
        let small = downsample_area(&img, w, h, 2, 3, 2);
        for r in 0..2 {
            for c in 0..3 {
                for ch in 0..2 {
                    let mut want = 0.0;
                    for (dr, dc) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        want += img[((2 * r + dr) * w + 2 * c + dc) * 2 + ch] / 4.0;
                    }
                    assert!((small[(r * 3 + c) * 2 + ch] - want).abs() < 1e-5);
                }
            }
        }
        // Fractional ratio (7 → 3, 5 → 2): constants stay constant and the mean is kept.
        let img: Vec<f32> = (0..35).map(|k| (k * 13 % 7) as f32).collect();
        let small = downsample_area(&img, 7, 5, 1, 3, 2);
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        assert!((mean(&small) - mean(&img)).abs() < 1e-4);
        assert!(downsample_area(&[2.5; 35], 7, 5, 1, 3, 2).iter().all(|&v| (v - 2.5).abs() < 1e-6));
    }

    #[test]
    fn depth_downsample_ignores_invalid_pixels() {
        let d = [2.0, 0.0, 4.0, 4.0, 1.0, f32::NAN, 0.0, 0.0];
        // 4×2 → 2×1: left block {2, 0, 1, NaN} has 2 valid of 4 → 1.5; right {4, 4, 0, 0} → 4.
        assert_eq!(downsample_depth(&d, 4, 2, 2, 1), vec![1.5, 4.0]);
        // 4×2 → 1×1 with 4 valid of 8 pixels → mean of valid.
        assert_eq!(downsample_depth(&d, 4, 2, 1, 1), vec![11.0 / 4.0]);
        assert_eq!(downsample_depth(&[0.0, 0.0, 0.0, 3.0], 2, 2, 1, 1), vec![0.0]);
    }
}
