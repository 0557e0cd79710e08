//! Where a loss puts its gradient ([`Grad`]: nowhere, into a buffer, or added with a weight) and the row
//! machinery every loss shares: rows split over rayon with one f64 partial per row, summed in row order (so
//! values do not depend on the thread count), mask checks and the count a mean divides by.

use rayon::prelude::*;

use super::*;
use crate::Result;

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
pub(super) struct Sink<'a, T> {
    pub(super) buf: Option<&'a mut [T]>,
    pub(super) scale: T,
    pub(super) add: bool,
}

impl<'a, T: Real> Grad<'a, T> {
    pub(super) fn into_sink(self, dims: &Dims, len: usize) -> Result<Sink<'a, T>> {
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
    pub(super) fn zero_gradient(self) {
        if let (Some(buf), false) = (self.buf, self.add) {
            buf.fill(T::default());
        }
    }

    pub(super) fn reborrow(&mut self, weight: T, add: bool) -> Sink<'_, T> {
        Sink { buf: self.buf.as_deref_mut(), scale: self.scale * weight, add: self.add || add }
    }
}

/// Lanes of a register block: the kernels work on `BLOCK` consecutive values of a row at once (the
/// compiler keeps the accumulators in vector registers), with a shorter tail. 16 f32 = two AVX or four SSE
/// registers per accumulated map.
pub(super) const BLOCK: usize = 16;

#[inline(always)]
pub(super) fn put<T: Real>(slot: &mut T, g: T, scale: T, add: bool) {
    if add {
        *slot += scale * g;
    } else {
        *slot = scale * g;
    }
}

/// Run `f(row, gradient row)` over the rows in parallel and return the per-row results in row order.
pub(super) fn par_rows<T: Real, R: Send, F>(out: Option<&mut [T]>, row_len: usize, rows: usize, f: F) -> Vec<R>
where
    F: Fn(usize, Option<&mut [T]>) -> R + Sync + Send,
{
    match out {
        Some(o) => o.par_chunks_mut(row_len).enumerate().map(|(r, o)| f(r, Some(o))).collect(),
        None => (0..rows).into_par_iter().map(|r| f(r, None)).collect(),
    }
}

pub(super) fn check_mask(dims: &Dims, mask: Option<&[bool]>) -> Result<()> {
    if let Some(m) = mask {
        dims.check_len("the mask", m.len(), dims.num_pixels())?;
    }
    Ok(())
}

/// Number of values the mean runs over: masked pixels × channels, or all values.
pub(super) fn mean_count(dims: &Dims, mask: Option<&[bool]>) -> usize {
    match mask {
        Some(m) => m.iter().filter(|&&b| b).count() * dims.channels,
        None => dims.num_values(),
    }
}

// ---------------------------------------------------------------------------------------------------------
// L1
// ---------------------------------------------------------------------------------------------------------
