//! Image losses of the mapping stage (METHOD.md §1.3) and their gradients with respect to the rendered image.
//!
//! # Contract
//! - Colour images are row-major `[H, W, C]` flat slices described by [`Dims`]; masks, depth maps and priors
//!   are `[H, W]`. `rendered` is what the rasterizer produced, `target` the reference it is compared with.
//! - Every loss returns its value as f64 and puts `∂L/∂rendered` where its [`Grad`] argument says: nowhere
//!   ([`Grad::Skip`], value only), into a buffer ([`Grad::Set`], overwritten, zeros where the loss does not
//!   depend on the pixel) or added with a weight ([`Grad::Add`]: `buf += w·∂L/∂rendered`, to sum several
//!   weighted losses into one cotangent). Gradients are exact for the value returned (no surrogate), except at
//!   the kinks of `|·|`, where the gradient taken is 0 (PyTorch's choice).
//! - Values are reduced in f64 per image row and the row sums added in row order, so results do not depend
//!   on the number of threads. Work is split over rows with rayon; the per-pixel loops do not allocate
//!   (D-SSIM keeps its maps in a reusable [`SsimWorkspace`]).
//! - Generic over f32 (training) and f64 (finite-difference tests, references) through [`Real`].
//! - Sizes that do not match are an [`crate::Error::Input`], never a panic.
//!
//! # The losses
//! - [`l1`]: `mean |x − y|` over pixels × channels; with a mask, over the masked pixels × channels only.
//! - [`dssim`]: `1 − SSIM` with the 3DGS definition (`utils/loss_utils.py::ssim`): 11×11 Gaussian window,
//!   σ = 1.5, normalised to sum 1; `C1 = 0.01²`, `C2 = 0.03²`; each channel separately; the five local
//!   statistics are 'same'-size blurs with zero padding (what `F.conv2d(padding=5)` does), so near the border
//!   the window weights sum to less than 1, exactly as in the reference; the SSIM map is averaged over all
//!   pixels and channels (with a mask: over the masked pixels × channels; the windows still see the unmasked
//!   neighbours).
//! - [`color_loss`]: `w_l1·L1 + w_ssim·D-SSIM`, 3DGS weights 0.8 / 0.2 by default.
//! - [`depth_l1`]: `mean |D − D̄|` over the pixels where the sensor depth `D̄` is valid (finite and > 0).
//! - [`pearson_depth`]: `1 − corr(D, D̂)` over the pixels where the prior `D̂` is valid (finite and ≠ 0):
//!   invariant to `D̂ ↦ a·D̂ + b` for `a > 0` (and to the same map of `D`).
//!
//! # D-SSIM backward
//! With `μx = G∗x`, `μy = G∗y`, `Sxx = G∗x²`, `Syy = G∗y²`, `Sxy = G∗(xy)` (G the blur),
//! `σx² = Sxx − μx²`, `σy² = Syy − μy²`, `σxy = Sxy − μxμy`, `A1 = 2μxμy + C1`, `A2 = 2σxy + C2`,
//! `B1 = μx² + μy² + C1`, `B2 = σx² + σy² + C2` and `S = A1·A2 / (B1·B2)`, the map `S` depends on `x` only
//! through `μx`, `Sxx`, `Sxy`:
//! `∂S/∂μx = S·(2μy/A1 − 2μx/B1 − 2μy/A2 + 2μx/B2)`, `∂S/∂Sxx = −S/B2`, `∂S/∂Sxy = 2S/A2`.
//! With `d = ∂L/∂S` per pixel the gradient is `Gᵀ∗(d·∂S/∂μx) + 2x·Gᵀ∗(d·∂S/∂Sxx) + y·Gᵀ∗(d·∂S/∂Sxy)`, and
//! `Gᵀ = G` because the kernel is symmetric and the padding is zero. The forward pass is five separable
//! 11-tap blurs (horizontal pass over the products, vertical pass fused with the per-pixel formulas), the
//! backward three more; every kernel works on 16-lane register blocks (enough independent accumulators to
//! hide the add latency with SSE2 and AVX2 alike). Measured on a 640×480×3 f32 image, this 2-core Xeon:
//! forward ≈ 10–14 ms, forward + backward ≈ 19–25 ms on one core, ≈ 10–12 ms on two. No FMA contraction
//! happens (Rust does not fuse `a·b + c`), so results are the same with and without `target-cpu=native`.

use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

use rayon::prelude::*;

use crate::{input_error, Result};

/// The float types the losses run in (f32 and f64).
pub trait Real:
    Copy
    + Send
    + Sync
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + Into<f64>
    + 'static
{
    fn from_f64(x: f64) -> Self;
    fn abs(self) -> Self;
    fn is_finite(self) -> bool;
    /// −1, 0 or 1 (0 at ±0: the subgradient PyTorch takes for `|x|`), branch-free.
    fn sign(self) -> Self;
}

impl Real for f32 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
    #[inline(always)]
    fn sign(self) -> Self {
        ((self > 0.0) as i32 - (self < 0.0) as i32) as f32
    }
}

impl Real for f64 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
    #[inline(always)]
    fn sign(self) -> Self {
        ((self > 0.0) as i32 - (self < 0.0) as i32) as f64
    }
}

/// The shape of a row-major `[H, W, C]` image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
}

impl Dims {
    pub fn new(width: usize, height: usize, channels: usize) -> Self {
        Self { width, height, channels }
    }

    pub fn num_pixels(&self) -> usize {
        self.width * self.height
    }

    /// `H·W·C`, the length of the flat image.
    pub fn num_values(&self) -> usize {
        self.num_pixels() * self.channels
    }

    fn row_len(&self) -> usize {
        self.width * self.channels
    }

    fn check(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 || self.channels == 0 {
            return Err(input_error!("image dimensions must be positive, got {self:?}"));
        }
        Ok(())
    }

    fn check_len(&self, name: &str, len: usize, want: usize) -> Result<()> {
        if len != want {
            return Err(input_error!("{name} has {len} values, expected {want} for an image of {self:?}"));
        }
        Ok(())
    }
}

/// Where a loss puts its gradient with respect to the rendered image (same length as the rendered image).
#[derive(Debug)]
pub enum Grad<'a, T> {
    /// Value only; D-SSIM then skips its backward blurs.
    Skip,
    /// `buf = ∂L/∂rendered`.
    Set(&'a mut [T]),
    /// `buf += w · ∂L/∂rendered`.
    Add(&'a mut [T], T),
}

/// The resolved form of a [`Grad`]: `buf (=|+=) scale · g`.
struct Sink<'a, T> {
    buf: Option<&'a mut [T]>,
    scale: T,
    add: bool,
}

impl<'a, T: Real> Grad<'a, T> {
    fn into_sink(self, dims: &Dims, len: usize) -> Result<Sink<'a, T>> {
        let sink = match self {
            Grad::Skip => Sink { buf: None, scale: T::from_f64(1.0), add: false },
            Grad::Set(buf) => Sink { buf: Some(buf), scale: T::from_f64(1.0), add: false },
            Grad::Add(buf, w) => Sink { buf: Some(buf), scale: w, add: true },
        };
        if let Some(buf) = &sink.buf {
            dims.check_len("the gradient buffer", buf.len(), len)?;
        }
        Ok(sink)
    }
}

impl<T: Real> Sink<'_, T> {
    /// The loss does not depend on the image at all: `Set` writes zeros, `Add` leaves the buffer alone.
    fn zero_gradient(self) {
        if let (Some(buf), false) = (self.buf, self.add) {
            buf.fill(T::default());
        }
    }

    fn reborrow(&mut self, weight: T, add: bool) -> Sink<'_, T> {
        Sink { buf: self.buf.as_deref_mut(), scale: self.scale * weight, add: self.add || add }
    }
}

/// Lanes of a register block: the kernels work on `BLOCK` consecutive values of a row at once (the
/// compiler keeps the accumulators in vector registers), with a shorter tail. 16 f32 = two AVX or four SSE
/// registers per accumulated map.
const BLOCK: usize = 16;

#[inline(always)]
fn put<T: Real>(slot: &mut T, g: T, scale: T, add: bool) {
    if add {
        *slot += scale * g;
    } else {
        *slot = scale * g;
    }
}

/// Run `f(row, gradient row)` over the rows in parallel and return the per-row results in row order.
fn par_rows<T: Real, R: Send, F>(out: Option<&mut [T]>, row_len: usize, rows: usize, f: F) -> Vec<R>
where
    F: Fn(usize, Option<&mut [T]>) -> R + Sync + Send,
{
    match out {
        Some(o) => o.par_chunks_mut(row_len).enumerate().map(|(r, o)| f(r, Some(o))).collect(),
        None => (0..rows).into_par_iter().map(|r| f(r, None)).collect(),
    }
}

fn check_mask(dims: &Dims, mask: Option<&[bool]>) -> Result<()> {
    if let Some(m) = mask {
        dims.check_len("the mask", m.len(), dims.num_pixels())?;
    }
    Ok(())
}

/// Number of values the mean runs over: masked pixels × channels, or all values.
fn mean_count(dims: &Dims, mask: Option<&[bool]>) -> usize {
    match mask {
        Some(m) => m.iter().filter(|&&b| b).count() * dims.channels,
        None => dims.num_values(),
    }
}

// ---------------------------------------------------------------------------------------------------------
// L1
// ---------------------------------------------------------------------------------------------------------

/// `mean |rendered − target|` over pixels × channels (over the pixels where `mask` is true, × channels, when a
/// `[H, W]` mask is given; 0 with a zero gradient when the mask is empty).
pub fn l1<T: Real>(dims: Dims, rendered: &[T], target: &[T], mask: Option<&[bool]>, grad: Grad<'_, T>) -> Result<f64> {
    check_color(&dims, rendered, target, mask)?;
    let sink = grad.into_sink(&dims, dims.num_values())?;
    Ok(l1_impl(&dims, rendered, target, mask, sink))
}

fn check_color<T>(dims: &Dims, rendered: &[T], target: &[T], mask: Option<&[bool]>) -> Result<()> {
    dims.check()?;
    dims.check_len("the rendered image", rendered.len(), dims.num_values())?;
    dims.check_len("the target image", target.len(), dims.num_values())?;
    check_mask(dims, mask)
}

/// One row of an L1 loss: returns `Σ_{on(i)} |x_i − y_i|` and puts `g_i = sign(x_i − y_i)·inv` where `on(i)`,
/// 0 elsewhere, into `out` (selects, not products: values that do not count may be NaN). Blocks of [`BLOCK`] lanes with per-lane
/// partial sums, so the loop vectorises; the order of the additions is fixed.
#[inline(always)]
fn abs_row<T: Real>(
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
fn abs_block<T: Real, const L: usize>(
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

fn l1_impl<T: Real>(dims: &Dims, x: &[T], y: &[T], mask: Option<&[bool]>, sink: Sink<'_, T>) -> f64 {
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

/// Side of the SSIM window.
pub const SSIM_WINDOW: usize = 11;
/// Standard deviation of the SSIM window (pixels).
pub const SSIM_SIGMA: f64 = 1.5;
pub const SSIM_C1: f64 = 0.01 * 0.01;
pub const SSIM_C2: f64 = 0.03 * 0.03;

const RADIUS: usize = SSIM_WINDOW / 2;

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
    horiz: Vec<T>,
    /// `[H][3][W·C]`: `∂L/∂μx`, `∂L/∂Sxx`, `∂L/∂Sxy`.
    coef: Vec<T>,
}

impl<T: Real> SsimWorkspace<T> {
    pub fn new() -> Self {
        Self { horiz: Vec::new(), coef: Vec::new() }
    }

    fn prepare(&mut self, dims: &Dims) {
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

fn window<T: Real>() -> [T; SSIM_WINDOW] {
    ssim_window().map(T::from_f64)
}

/// Horizontal blur of one row of `x`, `y` into the five maps `out = [x, y, x², y², xy]` (each one row long).
fn hblur_stats<T: Real>(x: &[T], y: &[T], c: usize, g: &[T; SSIM_WINDOW], out: &mut [T]) {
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
fn hblur<T: Real, const K: usize>(src: [&[T]; K], c: usize, g: &[T; SSIM_WINDOW], mut out: [&mut [T]; K]) {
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
struct SsimPass<'a, T> {
    /// `[H][5][W·C]` horizontally blurred maps (forward: x, y, x², y², xy; backward: the first three are the
    /// blurred coefficient maps).
    horiz: &'a [T],
    x: &'a [T],
    y: &'a [T],
    mask: Option<&'a [bool]>,
    g: [T; SSIM_WINDOW],
    width: usize,
    height: usize,
    channels: usize,
    /// `∂L/∂S` at a masked-in pixel: `−1/count`.
    d_scale: T,
}

impl<'a, T: Real> SsimPass<'a, T> {
    fn new(horiz: &'a [T], x: &'a [T], y: &'a [T], mask: Option<&'a [bool]>, dims: &Dims, count: usize) -> Self {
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

    fn row_len(&self) -> usize {
        self.width * self.channels
    }

    /// Vertical blur of the first `K` maps at lanes `i0..i0+L` of row `r`.
    #[inline(always)]
    fn vblur<const K: usize, const L: usize>(&self, r: usize, i0: usize) -> [[T; L]; K] {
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
    fn lanes_on<const L: usize>(&self, r: usize, i0: usize) -> [T; L] {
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
    fn forward_block<const L: usize>(&self, r: usize, i0: usize, coef: Option<&mut [T]>, sums: &mut [f64; BLOCK]) {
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
    fn backward_block<const L: usize>(&self, r: usize, i0: usize, o: &mut [T], scale: T, add: bool) {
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

fn dssim_impl<T: Real>(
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

/// Weights of [`color_loss`]; the default is the 3DGS `0.8·L1 + 0.2·D-SSIM` (`lambda_dssim = 0.2`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorWeights {
    pub l1: f64,
    pub dssim: f64,
}

impl Default for ColorWeights {
    fn default() -> Self {
        Self { l1: 0.8, dssim: 0.2 }
    }
}

/// The parts of [`color_loss`]: `total = weights.l1·l1 + weights.dssim·dssim`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorLoss {
    pub l1: f64,
    pub dssim: f64,
    pub total: f64,
}

/// `weights.l1·L1 + weights.dssim·D-SSIM` of the rendered colour against the target, both averaged as in
/// [`l1`] and [`dssim`] (same mask); the gradient is that of `total`.
pub fn color_loss<T: Real>(
    workspace: &mut SsimWorkspace<T>,
    dims: Dims,
    rendered: &[T],
    target: &[T],
    mask: Option<&[bool]>,
    weights: ColorWeights,
    grad: Grad<'_, T>,
) -> Result<ColorLoss> {
    check_color(&dims, rendered, target, mask)?;
    let mut sink = grad.into_sink(&dims, dims.num_values())?;
    let l1 = l1_impl(&dims, rendered, target, mask, sink.reborrow(T::from_f64(weights.l1), false));
    let dssim = dssim_impl(workspace, &dims, rendered, target, mask, sink.reborrow(T::from_f64(weights.dssim), true));
    Ok(ColorLoss { l1, dssim, total: weights.l1 * l1 + weights.dssim * dssim })
}

// ---------------------------------------------------------------------------------------------------------
// Depth losses
// ---------------------------------------------------------------------------------------------------------

fn check_depth<T>(width: usize, height: usize, rendered: &[T], reference: &[T], what: &str) -> Result<Dims> {
    let dims = Dims::new(width, height, 1);
    dims.check()?;
    dims.check_len("the rendered depth", rendered.len(), dims.num_pixels())?;
    dims.check_len(what, reference.len(), dims.num_pixels())?;
    Ok(dims)
}

#[inline(always)]
fn valid_sensor<T: Real>(d: T) -> bool {
    d.is_finite() && d > T::default()
}

#[inline(always)]
fn valid_prior<T: Real>(d: T) -> bool {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn random_image(seed: u64, n: usize) -> Vec<f64> {
        let mut rng = Rng::new(seed);
        (0..n).map(|_| rng.unit()).collect()
    }

    fn to_f32(v: &[f64]) -> Vec<f32> {
        v.iter().map(|&x| x as f32).collect()
    }

    fn random_mask(seed: u64, n: usize, p_on: f64) -> Vec<bool> {
        let mut rng = Rng::new(seed);
        (0..n).map(|_| rng.unit() < p_on).collect()
    }

    /// Central differences of `f` at `x`, step `h`, for every coordinate.
    fn finite_differences(x: &[f64], h: f64, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
        let mut xp = x.to_vec();
        (0..x.len())
            .map(|i| {
                xp[i] = x[i] + h;
                let fp = f(&xp);
                xp[i] = x[i] - h;
                let fm = f(&xp);
                xp[i] = x[i];
                (fp - fm) / (2.0 * h)
            })
            .collect()
    }

    /// `max |a − b| / max |b|`.
    fn rel_err(a: &[f64], b: &[f64]) -> f64 {
        let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
    }

    fn f32_to_f64(v: &[f32]) -> Vec<f64> {
        v.iter().map(|&x| x as f64).collect()
    }

    /// A plain 2-D implementation of the 3DGS SSIM map (121-tap window, explicit zero padding), f64.
    fn ssim_map_reference(dims: Dims, x: &[f64], y: &[f64]) -> Vec<f64> {
        let g = ssim_window();
        let (w, h, c) = (dims.width as isize, dims.height as isize, dims.channels);
        let at = |img: &[f64], r: isize, q: isize, ch: usize| {
            if r < 0 || q < 0 || r >= h || q >= w {
                0.0
            } else {
                img[(r * w + q) as usize * c + ch]
            }
        };
        let mut out = vec![0.0; dims.num_values()];
        for r in 0..h {
            for q in 0..w {
                for ch in 0..c {
                    let (mut mx, mut my, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                    for a in 0..11isize {
                        for b in 0..11isize {
                            let wgt = g[a as usize] * g[b as usize];
                            let (u, v) = (at(x, r + a - 5, q + b - 5, ch), at(y, r + a - 5, q + b - 5, ch));
                            mx += wgt * u;
                            my += wgt * v;
                            sxx += wgt * u * u;
                            syy += wgt * v * v;
                            sxy += wgt * u * v;
                        }
                    }
                    let (vx, vy, cxy) = (sxx - mx * mx, syy - my * my, sxy - mx * my);
                    out[(r * w + q) as usize * c + ch] = ((2.0 * mx * my + SSIM_C1) * (2.0 * cxy + SSIM_C2))
                        / ((mx * mx + my * my + SSIM_C1) * (vx + vy + SSIM_C2));
                }
            }
        }
        out
    }

    // Tolerances. The f64 analytic gradients are compared with f64 central differences (h = 1e-6): the
    // truncation error h²/6·|f‴| is ≈ 1e-12·O(10), the rounding error ε·|f|/h ≈ 1e-16/1e-6 = 1e-10, against
    // largest gradient entries of ≈ 5e-3 (≈ 1/(H·W·C) times O(1)), i.e. ≈ 2e-8 relative — what is measured
    // (1e-8…2e-8). 1e-7 keeps a 5× margin while any wrong term (O(1) relative) fails by orders of magnitude.
    // The f32 gradients are compared with the f64 ones at 1e-5 relative (measured ≤ 8e-7): f32 rounding is
    // 6e-8 per operation, amplified by the cancellation in σ² = E[x²] − μ² (the reference computes it the same
    // way) and by the 1/B2 factors.
    const FD_TOL: f64 = 1e-7;
    const F32_TOL: f64 = 1e-5;

    #[test]
    fn ssim_window_is_normalised_and_symmetric() {
        let g = ssim_window();
        assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        for k in 0..11 {
            assert_eq!(g[k], g[10 - k]);
        }
        // exp(−25/4.5) relative to the centre.
        assert!((g[0] / g[5] - (-25.0f64 / 4.5).exp()).abs() < 1e-15);
    }

    #[test]
    fn ssim_matches_plain_2d_reference() {
        for (dims, seed) in
            [(Dims::new(13, 11, 3), 1), (Dims::new(4, 17, 1), 2), (Dims::new(23, 6, 2), 3), (Dims::new(40, 30, 3), 4)]
        {
            let x = random_image(seed, dims.num_values());
            let y = random_image(seed + 100, dims.num_values());
            let map = ssim_map_reference(dims, &x, &y);
            let want = 1.0 - map.iter().sum::<f64>() / map.len() as f64;
            let got = dssim(&mut SsimWorkspace::new(), dims, &x, &y, None, Grad::Skip).unwrap();
            assert!((got - want).abs() < 1e-13, "{dims:?}: {got} vs {want}");
            let got32 = dssim(&mut SsimWorkspace::new(), dims, &to_f32(&x), &to_f32(&y), None, Grad::Skip).unwrap();
            assert!((got32 - want).abs() < 1e-5, "{dims:?} f32: {got32} vs {want}");
            // Masked mean: the same map, averaged over the masked pixels.
            let mask = random_mask(seed + 7, dims.num_pixels(), 0.4);
            let c = dims.channels;
            let (mut s, mut n) = (0.0, 0);
            for (p, &on) in mask.iter().enumerate() {
                if on {
                    s += map[p * c..(p + 1) * c].iter().sum::<f64>();
                    n += c;
                }
            }
            let got = dssim(&mut SsimWorkspace::new(), dims, &x, &y, Some(&mask), Grad::Skip).unwrap();
            assert!((got - (1.0 - s / n as f64)).abs() < 1e-13);
        }
    }

    #[test]
    fn ssim_of_image_with_itself_is_one() {
        let dims = Dims::new(13, 11, 3);
        let x = random_image(5, dims.num_values());
        let mut g = vec![1.0; dims.num_values()];
        let loss = dssim(&mut SsimWorkspace::new(), dims, &x, &x, None, Grad::Set(&mut g)).unwrap();
        assert_eq!(loss, 0.0);
        assert!(g.iter().all(|v| v.abs() < 1e-12), "SSIM is maximal: zero gradient");
        let x32 = to_f32(&x);
        assert_eq!(ssim(dims, &x32, &x32).unwrap(), 1.0);
        let mut g32 = vec![1.0f32; dims.num_values()];
        assert_eq!(dssim(&mut SsimWorkspace::new(), dims, &x32, &x32, None, Grad::Set(&mut g32)).unwrap(), 0.0);
        assert!(g32.iter().all(|&v| v == 0.0), "exactly zero in f32 too");
        assert!(ssim(dims, &x32, &to_f32(&random_image(6, dims.num_values()))).unwrap() < 0.5);
    }

    #[test]
    fn dssim_gradient_matches_finite_differences() {
        for (dims, masked) in
            [(Dims::new(13, 11, 3), false), (Dims::new(13, 11, 3), true), (Dims::new(9, 12, 1), false)]
        {
            let n = dims.num_values();
            let x = random_image(11, n);
            // A target correlated with x, so SSIM is neither ≈ 0 nor ≈ 1.
            let y: Vec<f64> = random_image(12, n).iter().zip(&x).map(|(r, v)| 0.6 * v + 0.4 * r).collect();
            let mask = random_mask(13, dims.num_pixels(), 0.5);
            let mask = masked.then_some(&mask[..]);
            let mut ws = SsimWorkspace::new();
            let mut g = vec![0.0; n];
            dssim(&mut ws, dims, &x, &y, mask, Grad::Set(&mut g)).unwrap();
            let fd = finite_differences(&x, 1e-6, |xp| {
                dssim(&mut SsimWorkspace::new(), dims, xp, &y, mask, Grad::Skip).unwrap()
            });
            let err = rel_err(&g, &fd);
            assert!(err < FD_TOL, "{dims:?} masked={masked}: relative error {err:e}");
            if masked {
                // Pixels farther than the window radius from every masked pixel do not matter.
                let m = mask.unwrap();
                for p in 0..dims.num_pixels() {
                    let (r, q) = ((p / dims.width) as isize, (p % dims.width) as isize);
                    let near = (0..dims.num_pixels()).any(|o| {
                        m[o] && ((o / dims.width) as isize - r).abs() <= 5 && ((o % dims.width) as isize - q).abs() <= 5
                    });
                    if !near {
                        assert!(g[p * dims.channels..(p + 1) * dims.channels].iter().all(|&v| v == 0.0));
                    }
                }
            }
            // f32 against f64.
            let mut g32 = vec![0.0f32; n];
            let mut ws32 = SsimWorkspace::new();
            let l32 = dssim(&mut ws32, dims, &to_f32(&x), &to_f32(&y), mask, Grad::Set(&mut g32)).unwrap();
            let l64 = dssim(&mut ws, dims, &x, &y, mask, Grad::Skip).unwrap();
            assert!((l32 - l64).abs() < 1e-5);
            let err32 = rel_err(&f32_to_f64(&g32), &g);
            assert!(err32 < F32_TOL, "{dims:?} f32 gradient: relative error {err32:e}");
        }
    }

    #[test]
    fn dssim_directional_derivative_on_a_larger_image() {
        // Exercises the interior register blocks of both passes (the 13×11 images are mostly border).
        let dims = Dims::new(64, 48, 3);
        let n = dims.num_values();
        let x = random_image(71, n);
        let y: Vec<f64> = random_image(72, n).iter().zip(&x).map(|(r, v)| 0.5 * v + 0.5 * r).collect();
        let v = random_image(73, n).iter().map(|r| r - 0.5).collect::<Vec<_>>();
        let mask = random_mask(74, dims.num_pixels(), 0.7);
        for mask in [None, Some(&mask[..])] {
            let mut ws = SsimWorkspace::new();
            let mut g = vec![0.0; n];
            let loss = dssim(&mut ws, dims, &x, &y, mask, Grad::Set(&mut g)).unwrap();
            assert_eq!(loss, dssim(&mut ws, dims, &x, &y, mask, Grad::Skip).unwrap());
            let h = 1e-5;
            let at = |s: f64| {
                let xs: Vec<f64> = x.iter().zip(&v).map(|(a, b)| a + s * b).collect();
                dssim(&mut SsimWorkspace::new(), dims, &xs, &y, mask, Grad::Skip).unwrap()
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            let an: f64 = g.iter().zip(&v).map(|(a, b)| a * b).sum();
            assert!((fd - an).abs() < 1e-7 * an.abs().max(1e-3), "{fd} vs {an}");
        }
    }

    #[test]
    fn workspace_is_reused_across_sizes() {
        let mut ws = SsimWorkspace::<f32>::new();
        for (w, h) in [(30, 20), (7, 5), (30, 20)] {
            let dims = Dims::new(w, h, 3);
            let x = to_f32(&random_image(w as u64, dims.num_values()));
            let y = to_f32(&random_image(h as u64, dims.num_values()));
            let mut g = vec![0.0; dims.num_values()];
            let mut g_fresh = vec![0.0; dims.num_values()];
            let a = dssim(&mut ws, dims, &x, &y, None, Grad::Set(&mut g)).unwrap();
            let b = dssim(&mut SsimWorkspace::new(), dims, &x, &y, None, Grad::Set(&mut g_fresh)).unwrap();
            assert_eq!(a, b);
            assert_eq!(g, g_fresh);
        }
    }

    #[test]
    fn l1_gradient_and_mask() {
        let dims = Dims::new(13, 11, 3);
        let n = dims.num_values();
        let x = random_image(21, n);
        // Keep every |x − y| ≥ 0.01 so the finite differences never cross a kink.
        let y: Vec<f64> =
            random_image(22, n).iter().zip(&x).map(|(r, v)| if (r - v).abs() < 0.01 { v + 0.02 } else { *r }).collect();
        let mask = random_mask(23, dims.num_pixels(), 0.3);
        for mask in [None, Some(&mask[..])] {
            let mut g = vec![0.0; n];
            let loss = l1(dims, &x, &y, mask, Grad::Set(&mut g)).unwrap();
            let fd = finite_differences(&x, 1e-6, |xp| l1(dims, xp, &y, mask, Grad::Skip).unwrap());
            assert!(rel_err(&g, &fd) < FD_TOL);
            let (mut s, mut cnt) = (0.0, 0);
            for i in 0..n {
                if mask.is_none_or(|m| m[i / 3]) {
                    s += (x[i] - y[i]).abs();
                    cnt += 1;
                } else {
                    assert_eq!(g[i], 0.0);
                }
            }
            assert!((loss - s / cnt as f64).abs() < 1e-15);
        }
        // Empty mask: 0, zero gradient for Set, untouched buffer for Add.
        let none = vec![false; dims.num_pixels()];
        let mut g = vec![5.0; n];
        assert_eq!(l1(dims, &x, &y, Some(&none), Grad::Set(&mut g)).unwrap(), 0.0);
        assert!(g.iter().all(|&v| v == 0.0));
        let mut g = vec![5.0; n];
        l1(dims, &x, &y, Some(&none), Grad::Add(&mut g, 2.0)).unwrap();
        assert!(g.iter().all(|&v| v == 5.0));
        // Wrong sizes are errors.
        assert!(l1(dims, &x[1..], &y, None, Grad::Skip).is_err());
        assert!(l1(dims, &x, &y, Some(&none[1..]), Grad::Skip).is_err());
        assert!(l1(dims, &x, &y, None, Grad::Set(&mut [0.0; 3])).is_err());
    }

    #[test]
    fn color_loss_combines_and_accumulates() {
        let dims = Dims::new(13, 11, 3);
        let n = dims.num_values();
        let x = random_image(31, n);
        let y: Vec<f64> =
            random_image(32, n).iter().zip(&x).map(|(r, v)| if (r - v).abs() < 0.01 { v + 0.02 } else { *r }).collect();
        let weights = ColorWeights::default();
        let mut ws = SsimWorkspace::new();
        let mut g = vec![0.0; n];
        let parts = color_loss(&mut ws, dims, &x, &y, None, weights, Grad::Set(&mut g)).unwrap();
        assert!((parts.total - (0.8 * parts.l1 + 0.2 * parts.dssim)).abs() < 1e-15);
        let fd = finite_differences(&x, 1e-6, |xp| {
            color_loss(&mut SsimWorkspace::new(), dims, xp, &y, None, weights, Grad::Skip).unwrap().total
        });
        assert!(rel_err(&g, &fd) < FD_TOL);
        // Add with a weight on top of an existing cotangent.
        let base = random_image(33, n);
        let mut acc = base.clone();
        color_loss(&mut ws, dims, &x, &y, None, weights, Grad::Add(&mut acc, 0.5)).unwrap();
        for i in 0..n {
            assert!((acc[i] - (base[i] + 0.5 * g[i])).abs() < 1e-15);
        }
    }

    fn random_depth(seed: u64, n: usize, invalid_every: usize) -> Vec<f64> {
        let mut rng = Rng::new(seed);
        (0..n).map(|i| if i % invalid_every == 3 { 0.0 } else { rng.uniform(1.0, 4.0) }).collect()
    }

    #[test]
    fn depth_l1_gradient_and_validity() {
        let (w, h) = (13, 11);
        let d = random_depth(41, w * h, 1000);
        let mut sensor = random_depth(42, w * h, 5);
        sensor[7] = f64::NAN;
        for (s, v) in sensor.iter_mut().zip(&d) {
            if *s > 0.0 && (*s - v).abs() < 0.01 {
                *s += 0.05;
            }
        }
        let mut g = vec![0.0; w * h];
        let loss = depth_l1(w, h, &d, &sensor, Grad::Set(&mut g)).unwrap();
        let fd = finite_differences(&d, 1e-6, |dp| depth_l1(w, h, dp, &sensor, Grad::Skip).unwrap());
        assert!(rel_err(&g, &fd) < FD_TOL);
        let valid: Vec<usize> = (0..w * h).filter(|&i| sensor[i] > 0.0).collect();
        let want = valid.iter().map(|&i| (d[i] - sensor[i]).abs()).sum::<f64>() / valid.len() as f64;
        assert!((loss - want).abs() < 1e-14);
        for i in 0..w * h {
            if !valid_sensor(sensor[i]) {
                assert_eq!(g[i], 0.0);
            }
        }
        let mut g = vec![1.0; w * h];
        assert_eq!(depth_l1(w, h, &d, &vec![0.0; w * h], Grad::Set(&mut g)).unwrap(), 0.0);
        assert!(g.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn pearson_gradient_matches_finite_differences() {
        let (w, h) = (13, 11);
        let prior = random_depth(51, w * h, 6);
        // A rendered depth partly correlated with the prior.
        let d: Vec<f64> = random_depth(52, w * h, 1000).iter().zip(&prior).map(|(r, p)| 0.5 * r + 0.7 * p).collect();
        let mut g = vec![0.0; w * h];
        let loss = pearson_depth(w, h, &d, &prior, Grad::Set(&mut g)).unwrap();
        assert!(loss > 0.05 && loss < 0.95, "{loss}");
        let fd = finite_differences(&d, 1e-6, |dp| pearson_depth(w, h, dp, &prior, Grad::Skip).unwrap());
        let err = rel_err(&g, &fd);
        assert!(err < FD_TOL, "{err:e}");
        for i in 0..w * h {
            if prior[i] == 0.0 {
                assert_eq!(g[i], 0.0);
            }
        }
        // f32.
        let mut g32 = vec![0.0f32; w * h];
        let l32 = pearson_depth(w, h, &to_f32(&d), &to_f32(&prior), Grad::Set(&mut g32)).unwrap();
        assert!((l32 - loss).abs() < 1e-6);
        assert!(rel_err(&f32_to_f64(&g32), &g) < F32_TOL);
    }

    #[test]
    fn pearson_is_invariant_to_affine_priors() {
        let (w, h) = (13, 11);
        let prior = random_depth(61, w * h, 6);
        let d: Vec<f64> = random_depth(62, w * h, 1000).iter().zip(&prior).map(|(r, p)| 0.5 * r + 0.7 * p).collect();
        let mut g0 = vec![0.0; w * h];
        let l0 = pearson_depth(w, h, &d, &prior, Grad::Set(&mut g0)).unwrap();
        for (a, b) in [(3.0, 0.5), (0.01, -7.0), (250.0, 1e3)] {
            // Invalid pixels stay invalid (0).
            let p2: Vec<f64> = prior.iter().map(|&p| if p == 0.0 { 0.0 } else { a * p + b }).collect();
            let mut g = vec![0.0; w * h];
            let l = pearson_depth(w, h, &d, &p2, Grad::Set(&mut g)).unwrap();
            assert!((l - l0).abs() < 1e-12, "a={a} b={b}: {l} vs {l0}");
            assert!(rel_err(&g, &g0) < 1e-9);
            // A negated prior anti-correlates: 1 − (−corr).
            let p3: Vec<f64> = p2.iter().map(|&p| -p).collect();
            assert!((pearson_depth(w, h, &d, &p3, Grad::Skip).unwrap() - (2.0 - l0)).abs() < 1e-12);
        }
        // A rendered depth that is an affine map of the prior on the valid pixels is perfect: loss 0, and
        // whatever it is on the invalid pixels does not matter.
        let d2: Vec<f64> =
            prior.iter().enumerate().map(|(i, &p)| if p == 0.0 { i as f64 } else { 2.0 * p + 1.0 }).collect();
        let mut g = vec![0.0; w * h];
        let l = pearson_depth(w, h, &d2, &prior, Grad::Set(&mut g)).unwrap();
        assert!(l.abs() < 1e-14, "{l}");
        assert!(g.iter().all(|v| v.abs() < 1e-12));
        // Degenerate: a constant rendered depth.
        let mut g = vec![1.0; w * h];
        assert_eq!(pearson_depth(w, h, &vec![2.0; w * h], &prior, Grad::Set(&mut g)).unwrap(), 1.0);
        assert!(g.iter().all(|&v| v == 0.0));
    }
}
