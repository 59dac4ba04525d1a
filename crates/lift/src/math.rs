//! `floor`: `std`'s intrinsic where `std` is on, `libm` otherwise.

#[cfg(feature = "std")]
#[inline(always)]
pub fn floor(x: f64) -> f64 {
    x.floor()
}

#[cfg(not(feature = "std"))]
#[inline(always)]
pub fn floor(x: f64) -> f64 {
    libm::floor(x)
}
