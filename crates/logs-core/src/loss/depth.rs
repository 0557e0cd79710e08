//! Depth losses: [`depth_l1`] over the pixels where the sensor depth is valid (finite, > 0) and
//! [`pearson_depth`] (`1 − corr(D, D̂)` where the prior is valid: finite, ≠ 0), invariant to affine maps of
//! the prior; gradients exact for the values returned.

use super::*;
use crate::Result;

pub(super) fn check_depth<T>(width: usize, height: usize, rendered: &[T], reference: &[T], what: &str) -> Result<Dims> {
    let dims = Dims::new(width, height, 1);
    dims.check()?;
    dims.check_len("the rendered depth", rendered.len(), dims.num_pixels())?;
    dims.check_len(what, reference.len(), dims.num_pixels())?;
    Ok(dims)
}

#[inline(always)]
pub(super) fn valid_sensor<T: Real>(d: T) -> bool {
    d.is_finite() && d > T::default()
}

#[inline(always)]
pub(super) fn valid_prior<T: Real>(d: T) -> bool {
    d.is_finite() && d != T::default()
}

/// `mean |rendered − sensor|` over the pixels where the sensor depth is valid (finite and > 0; 0 marks a
/// missing measurement). 0 with a zero gradient when no pixel is valid. `[H, W]` maps.
pub fn depth_l1<T: Real>(width: usize, height: usize, rendered: &[T], sensor: &[T], grad: Grad<'_, T>) -> Result<f64> {
    let dims = check_depth(width, height, rendered, sensor, "the sensor depth")?;
    let sink = grad.into_sink(&dims, dims.num_pixels())?;
    let count = sensor.iter().filter(|&&d| valid_sensor(d)).count();
    if count == 0 {
        sink.zero_gradient();
        return Ok(0.0);
    }
    let inv = T::from_f64(1.0 / count as f64);
    let (scale, add) = (sink.scale, sink.add);
    let sums = par_rows(sink.buf, width, height, |r, out| {
        let (dr, sr) = (&rendered[r * width..(r + 1) * width], &sensor[r * width..(r + 1) * width]);
        abs_row(dr, sr, |i| valid_sensor(sr[i]), inv, out, scale, add)
    });
    Ok(sums.iter().sum::<f64>() / count as f64)
}

/// `1 − corr(rendered, prior)`, the Pearson correlation over the pixels where the prior is valid (finite and
/// ≠ 0), in `[0, 2]`. Invariant to `prior ↦ a·prior + b` with `a > 0`; a prior that is inverse depth (disparity)
/// anti-correlates, so negate it first. Degenerate cases — fewer than two valid pixels, or a rendered depth or
/// prior constant over them (relative variance ≤ 1e-12, below f32 rounding) — give 1 (no correlation) and a
/// zero gradient. All sums in f64, centred (two passes). `[H, W]` maps.
pub fn pearson_depth<T: Real>(
    width: usize,
    height: usize,
    rendered: &[T],
    prior: &[T],
    grad: Grad<'_, T>,
) -> Result<f64> {
    let dims = check_depth(width, height, rendered, prior, "the depth prior")?;
    let sink = grad.into_sink(&dims, dims.num_pixels())?;
    let rows = |r: usize| (&rendered[r * width..(r + 1) * width], &prior[r * width..(r + 1) * width]);

    let firsts = par_rows::<T, _, _>(None, width, height, |r, _| {
        let (dr, pr) = rows(r);
        let mut s = (0usize, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for (&d, &p) in dr.iter().zip(pr).filter(|(_, &p)| valid_prior(p)) {
            let (d, p): (f64, f64) = (d.into(), p.into());
            s = (s.0 + 1, s.1 + d, s.2 + p, s.3 + d * d, s.4 + p * p);
        }
        s
    });
    let (n, sd, sp, sdd, spp) =
        firsts.iter().fold((0, 0.0, 0.0, 0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3, a.4 + b.4));
    if n < 2 {
        sink.zero_gradient();
        return Ok(1.0);
    }
    let (mean_d, mean_p) = (sd / n as f64, sp / n as f64);
    let seconds = par_rows::<T, _, _>(None, width, height, |r, _| {
        let (dr, pr) = rows(r);
        let mut s = (0.0f64, 0.0f64, 0.0f64);
        for (&d, &p) in dr.iter().zip(pr).filter(|(_, &p)| valid_prior(p)) {
            let (a, b) = (d.into() - mean_d, p.into() - mean_p);
            s = (s.0 + a * a, s.1 + b * b, s.2 + a * b);
        }
        s
    });
    let (saa, sbb, sab) = seconds.iter().fold((0.0, 0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2));
    if saa <= 1e-12 * sdd || sbb <= 1e-12 * spp {
        sink.zero_gradient();
        return Ok(1.0);
    }
    let inv_norm = 1.0 / (saa * sbb).sqrt();
    let corr = sab * inv_norm;
    // ∂corr/∂D_i = b_i/√(Saa·Sbb) − corr·a_i/Saa (Σ b = 0 removes the mean's contribution).
    let corr_over_saa = corr / saa;
    if sink.buf.is_some() {
        let (scale, add) = (sink.scale, sink.add);
        par_rows(sink.buf, width, height, |r, out| {
            let (dr, pr) = rows(r);
            let o = out.expect("a gradient row");
            for i in 0..width {
                let g = if valid_prior(pr[i]) {
                    let (a, b) = (dr[i].into() - mean_d, pr[i].into() - mean_p);
                    T::from_f64(-(b * inv_norm - corr_over_saa * a))
                } else {
                    T::default()
                };
                put(&mut o[i], g, scale, add);
            }
        });
    }
    Ok(1.0 - corr)
}
