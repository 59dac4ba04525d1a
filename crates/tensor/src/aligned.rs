//! [`AlignedF32`]: a growable `[f32]` buffer that starts on a cache line.

use alloc::vec;
use alloc::vec::Vec;
use core::fmt;
use core::ops::{Deref, DerefMut};

/// Bytes of the alignment: a cache line, and one AVX-512 vector.
const ALIGN: usize = AlignedF32::ALIGN;

/// Floats of slack before the first element: enough to reach a line from any `f32` address.
const SLACK: usize = ALIGN / 4 - 1;

/// A growable `[f32]` whose first element starts a 64-byte cache line ([`Self::ALIGN`]), so
/// vector loads at multiples of 16 elements (rows of 16, 32, 64 ... channels) never straddle
/// two lines, as they would in a `Vec<f32>` (which the system allocator aligns to 16 bytes).
/// It derefs to `[f32]` and resizes as a `Vec<f32>` does (new elements take the given value).
///
/// A `Vec<f32>` with [`Self::ALIGN`]` / 4 - 1` floats of slack holds it, the elements starting
/// at the first line inside; so new zero buffers come from zeroed memory (`calloc`: large ones
/// stay unmapped until written), which an allocation with a raised alignment would not give.
#[derive(Default)]
pub struct AlignedF32 {
    buf: Vec<f32>,
    /// Index in `buf` of element 0 (on a line).
    start: usize,
    len: usize,
}

/// The index of the first element of `buf` that starts a line (`<= SLACK`).
fn line_start(buf: &[f32]) -> usize {
    let misaligned = buf.as_ptr() as usize % ALIGN;
    if misaligned == 0 {
        0
    } else {
        (ALIGN - misaligned) / 4
    }
}

impl AlignedF32 {
    /// Bytes of the alignment of element 0: a cache line, and one AVX-512 vector.
    pub const ALIGN: usize = 64;

    /// An empty buffer (allocates nothing).
    pub const fn new() -> Self {
        Self {
            buf: Vec::new(),
            start: 0,
            len: 0,
        }
    }

    /// `len` zeros.
    pub fn zeros(len: usize) -> Self {
        let buf = vec![0.0; len + SLACK];
        let start = line_start(&buf);
        Self { buf, start, len }
    }

    /// A copy of `data` (each element written once: no zeroing first).
    pub fn from_slice(data: &[f32]) -> Self {
        let mut buf = Vec::with_capacity(data.len() + SLACK);
        let start = line_start(&buf);
        buf.resize(start, 0.0);
        buf.extend_from_slice(data);
        Self {
            buf,
            start,
            len: data.len(),
        }
    }

    /// Sets the length to `len`; elements past the old length are `value`.
    pub fn resize(&mut self, len: usize, value: f32) {
        let old = self.len;
        if len > old {
            if self.start + len > self.buf.len() {
                // the vector may move: its elements then go to the new allocation's line
                self.buf.resize(len + SLACK, value);
                let start = line_start(&self.buf);
                self.buf.copy_within(self.start..self.start + old, start);
                self.start = start;
            }
            self.len = len;
            self[old..].fill(value);
        } else {
            self.len = len;
        }
    }

    /// Sets the length to 0, keeping the allocation.
    pub fn clear(&mut self) {
        self.len = 0;
    }
}

impl Clone for AlignedF32 {
    fn clone(&self) -> Self {
        Self::from_slice(self)
    }
}

impl Deref for AlignedF32 {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        &self.buf[self.start..self.start + self.len]
    }
}

impl DerefMut for AlignedF32 {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

impl PartialEq for AlignedF32 {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

impl fmt::Debug for AlignedF32 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every buffer starts a line, whatever its length, and resizing keeps `Vec<f32>`'s
    /// values (the kept prefix, then the new value, also over a tail left by a shrink), the
    /// elements moved to the new line when growing moves the allocation.
    #[test]
    fn starts_a_line_and_resizes_as_a_vec() {
        for len in [0usize, 1, 15, 16, 17, 1000, 40_000, 1 << 20] {
            let v = AlignedF32::zeros(len);
            assert_eq!(v.len(), len);
            assert!(v.iter().all(|&x| x.to_bits() == 0));
            assert_eq!(v.as_ptr() as usize % ALIGN, 0, "len {len}");
        }
        let mut v = AlignedF32::from_slice(&[1.0, 2.0, 3.0]);
        let mut want = vec![1.0f32, 2.0, 3.0];
        let steps = [
            (40, 7.0),
            (2, 0.0),
            (20, -1.0),
            (0, 5.0),
            (33, 4.0),
            (5000, 2.0),
        ];
        for (len, value) in steps.into_iter().chain((1..60).map(|k| (k * 97, k as f32))) {
            v.resize(len, value);
            want.resize(len, value);
            assert_eq!(&v[..], &want[..], "resize({len}, {value})");
            assert_eq!(v.as_ptr() as usize % ALIGN, 0);
        }
        let c = v.clone();
        assert_eq!(c, v);
        assert_eq!(c.as_ptr() as usize % ALIGN, 0);
        v.clear();
        assert!(v.is_empty());
    }
}
