//! Deterministic pseudo-random numbers: SplitMix64 (Steele, Lea and Flood 2014) for sequences
//! and a stateless 64-bit hash for per-position noise. The same seed gives the same world on
//! every machine (no platform RNG, no floating-point transcendental in the generator).

/// The SplitMix64 finaliser: a bijective avalanche mix of 64 bits.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A stateless hash of a seed and a few integers (cell coordinates, indices).
#[inline]
pub fn hash(seed: u64, values: &[i64]) -> u64 {
    values.iter().fold(mix64(seed), |h, &v| {
        mix64(h ^ (v as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
    })
}

/// `hash` mapped to `[0, 1)` with 53 bits.
#[inline]
pub fn hash01(seed: u64, values: &[i64]) -> f64 {
    (hash(seed, values) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A SplitMix64 generator.
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            state: mix64(seed ^ 0x5851_f42d_4c95_7f2d),
        }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix64(self.state)
    }

    /// Uniform in `[0, 1)`.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// Uniform integer in `0..n` (`n > 0`; 0 for `n = 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        if n == 0 { 0 } else { self.next_u64() % n }
    }

    /// `true` with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.next_f64() < p
    }

    /// An independent generator for a named sub-stream (e.g. one per sequence).
    pub fn fork(&mut self, stream: u64) -> Self {
        Self::new(self.next_u64() ^ mix64(stream))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_in_range() {
        let (mut a, mut b) = (Rng::new(7), Rng::new(7));
        for _ in 0..100 {
            let x = a.next_f64();
            assert_eq!(x, b.next_f64());
            assert!((0.0..1.0).contains(&x));
        }
        assert_ne!(Rng::new(1).next_u64(), Rng::new(2).next_u64());
        assert_eq!(hash(3, &[1, 2]), hash(3, &[1, 2]));
        assert_ne!(hash(3, &[1, 2]), hash(3, &[2, 1]));
    }
}
