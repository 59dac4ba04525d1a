//! A branch-free `atan` that the compiler can vectorise (batch world2cam spends most of its time
//! here). Cephes' `atan` reduction and rational approximation: `|x| > tan(3pi/8)` uses
//! `pi/2 + atan(-1/x)`, `|x| > 0.66` uses `pi/4 + atan((x-1)/(x+1))`, then
//! `atan(t) = t + t z P(z)/Q(z)` with `z = t^2`. The branches are written as selects.

const T3P8: f64 = 2.414_213_562_373_095;
const MOREBITS: f64 = 6.123_233_995_736_766e-17;
const P: [f64; 5] = [
    -8.750_608_600_031_904e-1,
    -1.615_753_718_733_365e1,
    -7.500_855_792_314_705e1,
    -1.228_866_684_490_136e2,
    -6.485_021_904_942_025e1,
];
const Q: [f64; 5] = [
    2.485_846_490_142_306e1,
    1.650_270_098_316_988_5e2,
    4.328_810_604_912_903e2,
    4.853_903_996_359_137e2,
    1.945_506_571_482_614e2,
];

/// Arc tangent in radians, within 2 ulp of the correctly rounded value for finite `x`
/// (`atan(±inf) = ±pi/2`, NaN stays NaN). Branch-free so that loops over it vectorise.
#[inline(always)]
pub fn atan_fast(x: f64) -> f64 {
    let r = atan_of_ratio(x.abs(), 1.0);
    if x.is_sign_negative() { -r } else { r }
}

/// `atan(n / d)` for `n, d >= 0` with Cephes' reduction done on the pair, so that the reduced
/// argument costs one division: `-d/n` above `tan(3pi/8)`, `(n-d)/(n+d)` above `0.66`, `n/d`
/// below.
#[inline(always)]
fn atan_of_ratio(n: f64, d: f64) -> f64 {
    let big = n > T3P8 * d;
    let mid = n > 0.66 * d;
    let num = if big {
        -d
    } else if mid {
        n - d
    } else {
        n
    };
    let den = if big {
        n
    } else if mid {
        n + d
    } else {
        d
    };
    let t = num / den;
    let base = if big {
        core::f64::consts::FRAC_PI_2 + MOREBITS
    } else if mid {
        core::f64::consts::FRAC_PI_4 + 0.5 * MOREBITS
    } else {
        0.0
    };
    let z = t * t;
    let p = (((P[0] * z + P[1]) * z + P[2]) * z + P[3]) * z + P[4];
    let q = ((((z + Q[0]) * z + Q[1]) * z + Q[2]) * z + Q[3]) * z + Q[4];
    base + (t * z * p / q + t)
}

/// `atan2(y, x)` in radians from [`atan_fast`] with the quadrant fixed up, branch-free: within
/// 3 ulp of the correctly rounded value, with the IEEE signed-zero results (`atan2(+0, -1) = pi`,
/// `atan2(-0, -1) = -pi`, `atan2(±0, +0) = ±0`).
#[inline(always)]
pub fn atan2_fast(y: f64, x: f64) -> f64 {
    // atan(|y| / |x|) without forming the quotient first, then the quadrant.
    let t = atan_of_ratio(y.abs(), x.abs());
    let t = if x.is_sign_negative() {
        core::f64::consts::PI - t
    } else {
        t
    };
    let r = if y.is_sign_negative() { -t } else { t };
    // The origin: |y| / |x| is 0 / 0. Its angle is a signed 0 or a signed pi.
    if x == 0.0 && y == 0.0 {
        let zero_or_pi = if x.is_sign_negative() {
            core::f64::consts::PI
        } else {
            0.0
        };
        if y.is_sign_negative() {
            -zero_or_pi
        } else {
            zero_or_pi
        }
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn atan2_special_values() {
        use core::f64::consts::{FRAC_PI_2, PI};
        assert_eq!(atan2_fast(0.0, 1.0), 0.0);
        assert_eq!(atan2_fast(0.0, -1.0), PI);
        assert_eq!(atan2_fast(-0.0, -1.0), -PI);
        assert_eq!(atan2_fast(1.0, 0.0), FRAC_PI_2);
        assert_eq!(atan2_fast(-1.0, 0.0), -FRAC_PI_2);
        assert_eq!(atan2_fast(0.0, 0.0), 0.0);
        assert!(atan2_fast(-0.0, 0.0).is_sign_negative());
        assert_eq!(atan2_fast(0.0, -0.0), PI);
        assert_eq!(atan2_fast(-0.0, -0.0), -PI);
        assert!(atan2_fast(f64::NAN, 1.0).is_nan());
    }

    fn ulps(a: f64, b: f64) -> f64 {
        (a - b).abs() / (f64::EPSILON * b.abs().max(f64::MIN_POSITIVE))
    }

    #[test]
    fn special_values() {
        assert_eq!(atan_fast(0.0), 0.0);
        assert!(atan_fast(-0.0).is_sign_negative());
        assert_eq!(atan_fast(f64::INFINITY), core::f64::consts::FRAC_PI_2);
        assert_eq!(atan_fast(f64::NEG_INFINITY), -core::f64::consts::FRAC_PI_2);
        assert!(atan_fast(f64::NAN).is_nan());
        // Hand value: atan(1) = pi/4.
        assert!(ulps(atan_fast(1.0), core::f64::consts::FRAC_PI_4) <= 1.0);
    }

    #[test]
    fn dense_sweep_against_libm() {
        let mut worst: f64 = 0.0;
        for i in -200_000..=200_000 {
            let x = f64::from(i) * 1e-4;
            let x = x * x.abs(); // denser near zero, reaches +-4e4
            worst = worst.max(ulps(atan_fast(x), libm::atan(x)));
        }
        assert!(worst <= 2.0, "worst {worst} ulp");
    }

    proptest! {
        #[test]
        fn matches_libm(x in -1e6f64..1e6) {
            prop_assert!(ulps(atan_fast(x), libm::atan(x)) <= 2.0);
        }

        #[test]
        fn atan2_matches_libm(y in -1e3f64..1e3, x in -1e3f64..1e3) {
            // Absolute error against pi-sized results: within 3 ulp of pi.
            prop_assert!((atan2_fast(y, x) - libm::atan2(y, x)).abs() <= 3.0 * f64::EPSILON * core::f64::consts::PI);
        }
    }
}
