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
    let ax = x.abs();
    let big = ax > T3P8;
    let mid = ax > 0.66;
    // One division for all three reductions: -1/ax, (ax-1)/(ax+1) or ax/1.
    let num = if big {
        -1.0
    } else if mid {
        ax - 1.0
    } else {
        ax
    };
    let den = if big {
        ax
    } else if mid {
        ax + 1.0
    } else {
        1.0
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
    let r = base + (t * z * p / q + t);
    if x.is_sign_negative() { -r } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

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
    }
}
