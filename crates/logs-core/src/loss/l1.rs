//! [`l1`]: `mean |x − y|` over pixels × channels (with a mask: the masked pixels × channels), its gradient
//! exact except at `x = y`, where 0 is taken (PyTorch's choice); 16-lane blocks, no allocation per pixel.

use super::*;
use crate::Result;

/// `mean |rendered − target|` over pixels × channels (over the pixels where `mask` is true, × channels, when a
/// `[H, W]` mask is given; 0 with a zero gradient when the mask is empty).
pub fn l1<T: Real>(dims: Dims, rendered: &[T], target: &[T], mask: Option<&[bool]>, grad: Grad<'_, T>) -> Result<f64> {
    check_color(&dims, rendered, target, mask)?;
    let sink = grad.into_sink(&dims, dims.num_values())?;
    Ok(l1_impl(&dims, rendered, target, mask, sink))
}

pub(super) fn check_color<T>(dims: &Dims, rendered: &[T], target: &[T], mask: Option<&[bool]>) -> Result<()> {
    dims.check()?;
    dims.check_len("the rendered image", rendered.len(), dims.num_values())?;
    dims.check_len("the target image", target.len(), dims.num_values())?;
    check_mask(dims, mask)
}

/// One row of an L1 loss: returns `Σ_{on(i)} |x_i − y_i|` and puts `g_i = sign(x_i − y_i)·inv` where `on(i)`,
/// 0 elsewhere, into `out` (selects, not products: values that do not count may be NaN). Blocks of [`BLOCK`] lanes with per-lane
/// partial sums, so the loop vectorises; the order of the additions is fixed.
#[inline(always)]
pub(super) fn abs_row<T: Real>(
    x: &[T],
    y: &[T],
    on: impl Fn(usize) -> bool,
    inv: T,
    mut out: Option<&mut [T]>,
    scale: T,
    add: bool,
) -> f64 {
    let mut part = [0.0f64; BLOCK];
    let full = x.len() / BLOCK * BLOCK;
    for i0 in (0..full).step_by(BLOCK) {
        abs_block::<T, BLOCK>(x, y, &on, inv, out.as_deref_mut(), scale, add, i0, &mut part);
    }
    for i0 in full..x.len() {
        abs_block::<T, 1>(x, y, &on, inv, out.as_deref_mut(), scale, add, i0, &mut part);
    }
    part.iter().sum()
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn abs_block<T: Real, const L: usize>(
    x: &[T],
    y: &[T],
    on: &impl Fn(usize) -> bool,
    inv: T,
    out: Option<&mut [T]>,
    scale: T,
    add: bool,
    i0: usize,
    part: &mut [f64; BLOCK],
) {
    let (x, y): (&[T; L], &[T; L]) =
        (x[i0..i0 + L].try_into().expect("block"), y[i0..i0 + L].try_into().expect("block"));
    let mut g = [T::default(); L];
    for l in 0..L {
        let d = x[l] - y[l];
        let (a, gl) = if on(i0 + l) { (d.abs(), d.sign() * inv) } else { (T::default(), T::default()) };
        part[l] += a.into();
        g[l] = gl;
    }
    if let Some(o) = out {
        for (o, &g) in o[i0..i0 + L].iter_mut().zip(&g) {
            put(o, g, scale, add);
        }
    }
}

pub(super) fn l1_impl<T: Real>(dims: &Dims, x: &[T], y: &[T], mask: Option<&[bool]>, sink: Sink<'_, T>) -> f64 {
    let count = mean_count(dims, mask);
    if count == 0 {
        sink.zero_gradient();
        return 0.0;
    }
    let inv = T::from_f64(1.0 / count as f64);
    let (w, c, rl) = (dims.width, dims.channels, dims.row_len());
    let (scale, add) = (sink.scale, sink.add);
    let sums = par_rows(sink.buf, rl, dims.height, |r, out| {
        let (xr, yr) = (&x[r * rl..(r + 1) * rl], &y[r * rl..(r + 1) * rl]);
        match mask {
            None => abs_row(xr, yr, |_| true, inv, out, scale, add),
            Some(m) => {
                let m = &m[r * w..(r + 1) * w];
                abs_row(xr, yr, |i| m[i / c], inv, out, scale, add)
            }
        }
    });
    sums.iter().sum::<f64>() / count as f64
}

// ---------------------------------------------------------------------------------------------------------
// D-SSIM
// ---------------------------------------------------------------------------------------------------------
