//! Output buffers that a pass writes every value of, allocated without zeroing them first.
//!
//! Zeroing a buffer of megabytes that is then overwritten anyway is a serial memset (or first-touch page
//! faults) in front of a parallel pass: a tenth of the raster backward, for one. [`Unwritten`] hands out the
//! uninitialised slots and becomes a `Vec` only when its owner vouches that every slot was written. In builds
//! with debug assertions (the tests) the slots start as a poison value instead, so that a slot a pass fails
//! to write shows as a wrong result, not as whatever the memory held.

use std::mem::MaybeUninit;

/// Room for `len` values, each to be written once before [`Unwritten::assume_written`].
pub(crate) struct Unwritten<T> {
    buf: Vec<T>,
    len: usize,
}

impl<T: Copy> Unwritten<T> {
    /// `poison` is what the slots hold in builds with debug assertions (uninitialised in the others).
    pub(crate) fn new(len: usize, poison: T) -> Self {
        let mut buf = Vec::with_capacity(len);
        if cfg!(debug_assertions) {
            buf.spare_capacity_mut()[..len].fill(MaybeUninit::new(poison));
        }
        Self { buf, len }
    }

    /// The `len` slots, to be written.
    pub(crate) fn slots(&mut self) -> &mut [MaybeUninit<T>] {
        &mut self.buf.spare_capacity_mut()[..self.len]
    }

    /// The values.
    ///
    /// # Safety
    /// Every slot of [`Unwritten::slots`] has been written.
    pub(crate) unsafe fn assume_written(mut self) -> Vec<T> {
        // SAFETY: the caller vouches that the first `len` slots are initialised; the capacity is `len`.
        unsafe { self.buf.set_len(self.len) };
        self.buf
    }
}

/// `slots` all set to `value`, as values: for a task that zeroes its own part of an [`Unwritten`] buffer
/// (in parallel and while that part is in its cache) before writing some of it.
pub(crate) fn filled<T: Copy>(slots: &mut [MaybeUninit<T>], value: T) -> &mut [T] {
    for slot in slots.iter_mut() {
        slot.write(value);
    }
    // SAFETY: every slot was just written, and `MaybeUninit<T>` has the layout of `T`.
    unsafe { &mut *(slots as *mut [MaybeUninit<T>] as *mut [T]) }
}

/// `slots` cut into consecutive parts of the given lengths, one per task of a pass that writes each part (the
/// lengths sum to at most `slots.len()`).
pub(crate) fn split_lengths<T>(mut slots: &mut [T], lengths: impl IntoIterator<Item = usize>) -> Vec<&mut [T]> {
    lengths
        .into_iter()
        .map(|len| {
            let (part, rest) = std::mem::take(&mut slots).split_at_mut(len);
            slots = rest;
            part
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn written_slots_become_the_values_parts_split_in_order_and_debug_builds_poison_the_rest() {
        let mut buf = Unwritten::new(5, f32::NAN);
        for (k, slot) in buf.slots().iter_mut().enumerate() {
            slot.write(k as f32);
        }
        assert_eq!(unsafe { buf.assume_written() }, [0.0, 1.0, 2.0, 3.0, 4.0]);
        let mut buf = Unwritten::new(4, 9u8);
        filled(&mut buf.slots()[1..], 0)[1] = 5;
        buf.slots()[0].write(1);
        assert_eq!(unsafe { buf.assume_written() }, [1, 0, 5, 0]);
        let mut values = [0u8; 6];
        let parts = split_lengths(&mut values, [1, 0, 3]);
        assert_eq!(parts.iter().map(|p| p.len()).collect::<Vec<_>>(), [1, 0, 3]);
        for (k, part) in parts.into_iter().enumerate() {
            part.fill(k as u8 + 1);
        }
        assert_eq!(values, [1, 3, 3, 3, 0, 0]);
        if cfg!(debug_assertions) {
            let mut buf = Unwritten::new(3, 7u32);
            buf.slots()[1].write(1);
            // Not every slot was written, which only a poisoned (debug) build makes safe to look at.
            assert_eq!(unsafe { buf.assume_written() }, [7, 1, 7]);
        }
    }
}
