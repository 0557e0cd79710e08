//! [`dssim`] / [`ssim`]: the 3DGS SSIM (11×11 Gaussian window, σ = 1.5, `C1 = 0.01²`, `C2 = 0.03²`, zero
//! padding, per channel) and the analytic D-SSIM backward of the module header, on 16-lane register blocks
//! with the maps in a reusable [`SsimWorkspace`]. No FMA contraction: the same results with and without
//! `target-cpu=native`.

use rayon::prelude::*;

use super::*;
use crate::Result;

/// Side of the SSIM window.
pub const SSIM_WINDOW: usize = 11;
/// Standard deviation of the SSIM window (pixels).
pub const SSIM_SIGMA: f64 = 1.5;
pub const SSIM_C1: f64 = 0.01 * 0.01;
pub const SSIM_C2: f64 = 0.03 * 0.03;

pub(super) const RADIUS: usize = SSIM_WINDOW / 2;

/// The 1-D window `g`, `g[k] ∝ exp(−(k − 5)²/(2σ²))`, `Σ g = 1`; the 2-D window is `g gᵀ`.
pub fn ssim_window() -> [f64; SSIM_WINDOW] {
    let mut g = [0.0; SSIM_WINDOW];
    for (k, v) in g.iter_mut().enumerate() {
        let d = k as f64 - RADIUS as f64;
        *v = (-d * d / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let sum: f64 = g.iter().sum();
    g.map(|v| v / sum)
}

/// Buffers of D-SSIM, reused across calls (resized when the image size changes): `5·H·W·C` values for the
/// horizontally blurred maps and `3·H·W·C` for the backward coefficients.
#[derive(Clone, Debug, Default)]
pub struct SsimWorkspace<T> {
    /// `[H][5][W·C]`: per row, the five horizontally blurred maps (x, y, x², y², xy); reused by the backward
    /// for the three blurred coefficient maps.
    pub(super) horiz: Vec<T>,
    /// `[H][3][W·C]`: `∂L/∂μx`, `∂L/∂Sxx`, `∂L/∂Sxy`.
    pub(super) coef: Vec<T>,
}

impl<T: Real> SsimWorkspace<T> {
    pub fn new() -> Self {
        Self { horiz: Vec::new(), coef: Vec::new() }
    }

    pub(super) fn prepare(&mut self, dims: &Dims) {
        let n = dims.num_values();
        self.horiz.resize(5 * n, T::default());
        self.coef.resize(3 * n, T::default());
    }
}

/// `1 − SSIM(rendered, target)` (the 3DGS definition, see the module header), averaged over all pixels and
/// channels, or over the pixels where `mask` is true (× channels). `workspace` holds the intermediate maps.
pub fn dssim<T: Real>(
    workspace: &mut SsimWorkspace<T>,
    dims: Dims,
    rendered: &[T],
    target: &[T],
    mask: Option<&[bool]>,
    grad: Grad<'_, T>,
) -> Result<f64> {
    check_color(&dims, rendered, target, mask)?;
    let sink = grad.into_sink(&dims, dims.num_values())?;
    Ok(dssim_impl(workspace, &dims, rendered, target, mask, sink))
}

/// SSIM of two images (1 for identical images), the 3DGS definition; no gradient.
pub fn ssim<T: Real>(dims: Dims, a: &[T], b: &[T]) -> Result<f64> {
    Ok(1.0 - dssim(&mut SsimWorkspace::new(), dims, a, b, None, Grad::Skip)?)
}

pub(super) fn window<T: Real>() -> [T; SSIM_WINDOW] {
    ssim_window().map(T::from_f64)
}

/// Horizontal blur of one row of `x`, `y` into the five maps `out = [x, y, x², y², xy]` (each one row long).
pub(super) fn hblur_stats<T: Real>(x: &[T], y: &[T], c: usize, g: &[T; SSIM_WINDOW], out: &mut [T]) {
    let rl = x.len();
    let rc = RADIUS * c;
    let (o0, rest) = out.split_at_mut(rl);
    let (o1, rest) = rest.split_at_mut(rl);
    let (o2, rest) = rest.split_at_mut(rl);
    let (o3, o4) = rest.split_at_mut(rl);
    let mut i = 0;
    while i < rl {
        if i >= rc && i + BLOCK + rc <= rl {
            // Every tap inside the row.
            let mut acc = [[T::default(); BLOCK]; 5];
            for (t, &gt) in g.iter().enumerate() {
                let s = i + t * c - rc;
                let xs: &[T; BLOCK] = x[s..s + BLOCK].try_into().expect("block");
                let ys: &[T; BLOCK] = y[s..s + BLOCK].try_into().expect("block");
                for l in 0..BLOCK {
                    let (a, b) = (xs[l], ys[l]);
                    acc[0][l] += gt * a;
                    acc[1][l] += gt * b;
                    acc[2][l] += gt * (a * a);
                    acc[3][l] += gt * (b * b);
                    acc[4][l] += gt * (a * b);
                }
            }
            for (o, a) in [&mut *o0, &mut *o1, &mut *o2, &mut *o3, &mut *o4].into_iter().zip(&acc) {
                o[i..i + BLOCK].copy_from_slice(a);
            }
            i += BLOCK;
        } else {
            // Near the ends: the taps outside the row read zeros (skipped).
            let mut acc = [T::default(); 5];
            for (t, &gt) in g.iter().enumerate() {
                let Some(s) = (i + t * c).checked_sub(rc).filter(|&s| s < rl) else { continue };
                let (a, b) = (x[s], y[s]);
                acc[0] += gt * a;
                acc[1] += gt * b;
                acc[2] += gt * (a * a);
                acc[3] += gt * (b * b);
                acc[4] += gt * (a * b);
            }
            (o0[i], o1[i], o2[i], o3[i], o4[i]) = (acc[0], acc[1], acc[2], acc[3], acc[4]);
            i += 1;
        }
    }
}

/// Horizontal blur of one row of each of `K` maps (several at once: independent accumulators hide the
/// latency of the additions).
pub(super) fn hblur<T: Real, const K: usize>(src: [&[T]; K], c: usize, g: &[T; SSIM_WINDOW], mut out: [&mut [T]; K]) {
    let rl = src[0].len();
    let rc = RADIUS * c;
    let mut i = 0;
    while i < rl {
        if i >= rc && i + BLOCK + rc <= rl {
            let mut acc = [[T::default(); BLOCK]; K];
            for (t, &gt) in g.iter().enumerate() {
                let s = i + t * c - rc;
                for (a, src) in acc.iter_mut().zip(&src) {
                    let v: &[T; BLOCK] = src[s..s + BLOCK].try_into().expect("block");
                    for l in 0..BLOCK {
                        a[l] += gt * v[l];
                    }
                }
            }
            for (o, a) in out.iter_mut().zip(&acc) {
                o[i..i + BLOCK].copy_from_slice(a);
            }
            i += BLOCK;
        } else {
            for (o, src) in out.iter_mut().zip(&src) {
                let mut acc = T::default();
                for (t, &gt) in g.iter().enumerate() {
                    let Some(s) = (i + t * c).checked_sub(rc).filter(|&s| s < rl) else { continue };
                    acc += gt * src[s];
                }
                o[i] = acc;
            }
            i += 1;
        }
    }
}

/// Everything the vertical passes of one D-SSIM evaluation read.
pub(super) struct SsimPass<'a, T> {
    /// `[H][5][W·C]` horizontally blurred maps (forward: x, y, x², y², xy; backward: the first three are the
    /// blurred coefficient maps).
    pub(super) horiz: &'a [T],
    pub(super) x: &'a [T],
    pub(super) y: &'a [T],
    pub(super) mask: Option<&'a [bool]>,
    pub(super) g: [T; SSIM_WINDOW],
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) channels: usize,
    /// `∂L/∂S` at a masked-in pixel: `−1/count`.
    pub(super) d_scale: T,
}

impl<'a, T: Real> SsimPass<'a, T> {
    pub(super) fn new(
        horiz: &'a [T],
        x: &'a [T],
        y: &'a [T],
        mask: Option<&'a [bool]>,
        dims: &Dims,
        count: usize,
    ) -> Self {
        Self {
            horiz,
            x,
            y,
            mask,
            g: window(),
            width: dims.width,
            height: dims.height,
            channels: dims.channels,
            d_scale: T::from_f64(-1.0 / count as f64),
        }
    }

    pub(super) fn row_len(&self) -> usize {
        self.width * self.channels
    }

    /// Vertical blur of the first `K` maps at lanes `i0..i0+L` of row `r`.
    #[inline(always)]
    pub(super) fn vblur<const K: usize, const L: usize>(&self, r: usize, i0: usize) -> [[T; L]; K] {
        let rl = self.row_len();
        let mut acc = [[T::default(); L]; K];
        for rr in r.saturating_sub(RADIUS)..=(r + RADIUS).min(self.height - 1) {
            let gt = self.g[rr + RADIUS - r];
            for (k, a) in acc.iter_mut().enumerate() {
                let off = (rr * 5 + k) * rl + i0;
                let v: &[T; L] = self.horiz[off..off + L].try_into().expect("block");
                for l in 0..L {
                    a[l] += gt * v[l];
                }
            }
        }
        acc
    }

    /// 1 for the lanes of masked-in pixels, 0 for the others.
    #[inline(always)]
    pub(super) fn lanes_on<const L: usize>(&self, r: usize, i0: usize) -> [T; L] {
        let one = T::from_f64(1.0);
        let Some(m) = self.mask else { return [one; L] };
        let c = self.channels;
        let (mut p, mut ch) = (r * self.width + i0 / c, i0 % c);
        let mut on = [one; L];
        for v in on.iter_mut() {
            if !m[p] {
                *v = T::default();
            }
            ch += 1;
            if ch == c {
                (p, ch) = (p + 1, 0);
            }
        }
        on
    }

    /// Forward at lanes `i0..i0+L` of row `r`: adds `S` of the masked-in lanes to `sums` and, when `coef` is
    /// given (the row's `[3][W·C]` block), writes `∂L/∂μx`, `∂L/∂Sxx`, `∂L/∂Sxy`.
    #[inline(always)]
    pub(super) fn forward_block<const L: usize>(
        &self,
        r: usize,
        i0: usize,
        coef: Option<&mut [T]>,
        sums: &mut [f64; BLOCK],
    ) {
        let [mx, my, sxx, syy, sxy] = self.vblur::<5, L>(r, i0);
        let on = self.lanes_on::<L>(r, i0);
        let (c1, c2) = (T::from_f64(SSIM_C1), T::from_f64(SSIM_C2));
        let (one, two) = (T::from_f64(1.0), T::from_f64(2.0));
        let mut out = [[T::default(); L]; 3];
        for l in 0..L {
            let (mx, my) = (mx[l], my[l]);
            let vx = sxx[l] - mx * mx;
            let vy = syy[l] - my * my;
            let cxy = sxy[l] - mx * my;
            let a1 = two * mx * my + c1;
            let a2 = two * cxy + c2;
            let b1 = mx * mx + my * my + c1;
            let b2 = vx + vy + c2;
            let den = b1 * b2;
            // A quotient, not a product with 1/den: SSIM(x, x) is then exactly 1.
            let s = (a1 * a2) / den;
            sums[l % BLOCK] += (s * on[l]).into();
            let d = self.d_scale * on[l];
            let inv_den = one / den;
            // S/A1, S/A2, S/B1, S/B2.
            let (s_a1, s_a2) = (a2 * inv_den, a1 * inv_den);
            let (s_b1, s_b2) = (s * b2 * inv_den, s * b1 * inv_den);
            out[0][l] = d * (two * my * (s_a1 - s_a2) + two * mx * (s_b2 - s_b1));
            out[1][l] = -(d * s_b2);
            out[2][l] = two * d * s_a2;
        }
        if let Some(co) = coef {
            let rl = self.row_len();
            for (k, o) in out.iter().enumerate() {
                co[k * rl + i0..k * rl + i0 + L].copy_from_slice(o);
            }
        }
    }

    /// Backward at lanes `i0..i0+L` of row `r` (`horiz` holding the blurred coefficients):
    /// `o = scale·(G∗c_μ + 2x·G∗c_xx + y·G∗c_xy)`, written or added.
    #[inline(always)]
    pub(super) fn backward_block<const L: usize>(&self, r: usize, i0: usize, o: &mut [T], scale: T, add: bool) {
        let [b_mu, b_xx, b_xy] = self.vblur::<3, L>(r, i0);
        let rl = self.row_len();
        let (x, y) = (&self.x[r * rl + i0..r * rl + i0 + L], &self.y[r * rl + i0..r * rl + i0 + L]);
        let two = T::from_f64(2.0);
        let o = &mut o[i0..i0 + L];
        for l in 0..L {
            put(&mut o[l], b_mu[l] + two * x[l] * b_xx[l] + y[l] * b_xy[l], scale, add);
        }
    }
}

pub(super) fn dssim_impl<T: Real>(
    ws: &mut SsimWorkspace<T>,
    dims: &Dims,
    x: &[T],
    y: &[T],
    mask: Option<&[bool]>,
    mut sink: Sink<'_, T>,
) -> f64 {
    let count = mean_count(dims, mask);
    if count == 0 {
        sink.zero_gradient();
        return 0.0;
    }
    ws.prepare(dims);
    let g = window::<T>();
    let (h, c, rl) = (dims.height, dims.channels, dims.row_len());
    let SsimWorkspace { horiz, coef } = ws;

    // Forward 1: horizontal blurs of x, y, x², y², xy, per row.
    horiz.par_chunks_mut(5 * rl).enumerate().for_each(|(r, out)| {
        hblur_stats(&x[r * rl..(r + 1) * rl], &y[r * rl..(r + 1) * rl], c, &g, out);
    });

    // Forward 2: vertical blurs fused with the SSIM map and the backward coefficients.
    let pass = SsimPass::new(horiz, x, y, mask, dims, count);
    let forward_row = |r: usize, mut co: Option<&mut [T]>| -> f64 {
        let mut sums = [0.0f64; BLOCK];
        let mut i0 = 0;
        while i0 + BLOCK <= rl {
            pass.forward_block::<BLOCK>(r, i0, co.as_deref_mut(), &mut sums);
            i0 += BLOCK;
        }
        for i in i0..rl {
            pass.forward_block::<1>(r, i, co.as_deref_mut(), &mut sums);
        }
        sums.iter().sum()
    };
    let sums: Vec<f64> = if sink.buf.is_some() {
        coef.par_chunks_mut(3 * rl).enumerate().map(|(r, co)| forward_row(r, Some(co))).collect()
    } else {
        (0..h).into_par_iter().map(|r| forward_row(r, None)).collect()
    };
    let loss = 1.0 - sums.iter().sum::<f64>() / count as f64;

    // Backward: blur the three coefficient maps (G is self-adjoint), then combine per pixel.
    if let Some(buf) = sink.buf.take() {
        let coef_ro: &[T] = coef;
        horiz.par_chunks_mut(5 * rl).enumerate().for_each(|(r, out)| {
            let co = &coef_ro[3 * r * rl..3 * (r + 1) * rl];
            let (o0, rest) = out.split_at_mut(rl);
            let (o1, rest) = rest.split_at_mut(rl);
            let o2 = &mut rest[..rl];
            hblur([&co[..rl], &co[rl..2 * rl], &co[2 * rl..]], c, &g, [o0, o1, o2]);
        });
        let pass = SsimPass::new(horiz, x, y, mask, dims, count);
        let (scale, add) = (sink.scale, sink.add);
        buf.par_chunks_mut(rl).enumerate().for_each(|(r, o)| {
            let mut i0 = 0;
            while i0 + BLOCK <= rl {
                pass.backward_block::<BLOCK>(r, i0, o, scale, add);
                i0 += BLOCK;
            }
            for i in i0..rl {
                pass.backward_block::<1>(r, i, o, scale, add);
            }
        });
    }
    loss
}

// ---------------------------------------------------------------------------------------------------------
// Combined colour loss
// ---------------------------------------------------------------------------------------------------------
