//! Polynomials with ascending coefficients (`c[0]` is the constant term, as in the toolbox's
//! `calib_results.txt`), and a least-squares fit by Householder QR.

use alloc::vec;
use alloc::vec::Vec;
use core::fmt;

/// `p(x) = sum_i c[i] x^i` by Horner's rule.
#[inline]
pub fn polyval(coeffs: &[f64], x: f64) -> f64 {
    coeffs.iter().rev().fold(0.0, |acc, &c| acc * x + c)
}

/// `(p(x), p'(x))` by Horner's rule.
#[inline]
pub(crate) fn polyval_deriv(coeffs: &[f64], x: f64) -> (f64, f64) {
    let mut p = 0.0;
    let mut dp = 0.0;
    for &c in coeffs.iter().rev() {
        dp = dp * x + p;
        p = p * x + c;
    }
    (p, dp)
}

/// Why a polynomial fit failed.
#[derive(Clone, Debug, PartialEq)]
pub enum PolyFitError {
    /// `x` and `y` have different lengths.
    LengthMismatch,
    /// Fewer samples than coefficients.
    TooFewSamples {
        /// Samples given.
        samples: usize,
        /// Coefficients asked for (degree + 1).
        coefficients: usize,
    },
    /// A sample is NaN or infinite.
    NonFinite,
    /// The samples do not determine the polynomial (repeated abscissae).
    RankDeficient,
}

impl fmt::Display for PolyFitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::LengthMismatch => write!(f, "x and y have different lengths"),
            Self::TooFewSamples {
                samples,
                coefficients,
            } => {
                write!(
                    f,
                    "{samples} samples cannot determine {coefficients} coefficients"
                )
            }
            Self::NonFinite => write!(f, "a sample is NaN or infinite"),
            Self::RankDeficient => write!(f, "the samples do not determine the polynomial"),
        }
    }
}

impl core::error::Error for PolyFitError {}

/// Least-squares polynomial of `degree` through `(x, y)`: minimises `sum_j (p(x_j) - y_j)^2`.
///
/// Returns ascending coefficients. Solved by Householder QR of the column-equilibrated
/// Vandermonde matrix (backward stable; no normal equations).
pub fn polyfit(x: &[f64], y: &[f64], degree: usize) -> Result<Vec<f64>, PolyFitError> {
    let m = x.len();
    let n = degree + 1;
    if y.len() != m {
        return Err(PolyFitError::LengthMismatch);
    }
    if m < n {
        return Err(PolyFitError::TooFewSamples {
            samples: m,
            coefficients: n,
        });
    }
    if x.iter().chain(y).any(|v| !v.is_finite()) {
        return Err(PolyFitError::NonFinite);
    }
    // Column-major Vandermonde a[col * m + row] = x_row^col.
    let mut a = vec![0.0; m * n];
    for (row, &xr) in x.iter().enumerate() {
        let mut p = 1.0;
        for col in 0..n {
            a[col * m + row] = p;
            p *= xr;
        }
    }
    let mut scale = vec![0.0; n];
    for col in 0..n {
        let norm = crate::math::sqrt(a[col * m..(col + 1) * m].iter().map(|v| v * v).sum::<f64>());
        if norm == 0.0 {
            return Err(PolyFitError::RankDeficient);
        }
        scale[col] = norm;
        a[col * m..(col + 1) * m]
            .iter_mut()
            .for_each(|v| *v /= norm);
    }
    let mut b = y.to_vec();
    let mut r_diag = vec![0.0; n];
    for k in 0..n {
        let (done, rest) = a.split_at_mut((k + 1) * m);
        let colk = &mut done[k * m..];
        let alpha = {
            let norm = crate::math::sqrt(colk[k..].iter().map(|v| v * v).sum::<f64>());
            if colk[k] > 0.0 { -norm } else { norm }
        };
        if alpha.abs() < 1e-13 {
            return Err(PolyFitError::RankDeficient);
        }
        // Householder vector v = colk[k..] - alpha e_1, stored in place.
        colk[k] -= alpha;
        let vnorm2: f64 = colk[k..].iter().map(|v| v * v).sum();
        r_diag[k] = alpha;
        let reflect = |target: &mut [f64]| {
            let dot: f64 = colk[k..].iter().zip(&target[k..]).map(|(v, t)| v * t).sum();
            let f = 2.0 * dot / vnorm2;
            target[k..]
                .iter_mut()
                .zip(&colk[k..])
                .for_each(|(t, v)| *t -= f * v);
        };
        for j in 0..(n - k - 1) {
            reflect(&mut rest[j * m..(j + 1) * m]);
        }
        reflect(&mut b);
    }
    // Back substitution R c = Q^T b; R's strict upper part sits in a[col * m + row], row < col.
    let mut c = vec![0.0; n];
    for k in (0..n).rev() {
        let mut s = b[k];
        for (j, cj) in c.iter().enumerate().skip(k + 1) {
            s -= a[j * m + k] * cj;
        }
        c[k] = s / r_diag[k];
    }
    c.iter_mut().zip(&scale).for_each(|(ci, s)| *ci /= s);
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn horner_matches_hand_value() {
        // 1 + 2x + 3x^2 at x = 2 is 17; derivative 2 + 6x = 14.
        assert_eq!(polyval(&[1.0, 2.0, 3.0], 2.0), 17.0);
        assert_eq!(polyval_deriv(&[1.0, 2.0, 3.0], 2.0), (17.0, 14.0));
        assert_eq!(polyval(&[], 2.0), 0.0);
    }

    #[test]
    fn fit_recovers_exact_polynomial() {
        let truth = [976.0, 423.8, -71.0, 109.8, 14.9, -10.6];
        let x: Vec<f64> = (0..200).map(|i| -1.57 + 2.77 * i as f64 / 199.0).collect();
        let y: Vec<f64> = x.iter().map(|&t| polyval(&truth, t)).collect();
        let c = polyfit(&x, &y, 5).unwrap();
        for (ci, ti) in c.iter().zip(&truth) {
            assert!((ci - ti).abs() < 1e-8 * ti.abs().max(1.0), "{ci} vs {ti}");
        }
    }

    #[test]
    fn fit_is_least_squares_for_a_line() {
        // Hand-computed: points (0,0), (1,1), (2,3) -> y = -1/6 + 3/2 x.
        let c = polyfit(&[0.0, 1.0, 2.0], &[0.0, 1.0, 3.0], 1).unwrap();
        assert!(
            (c[0] + 1.0 / 6.0).abs() < 1e-14 && (c[1] - 1.5).abs() < 1e-14,
            "{c:?}"
        );
    }

    #[test]
    fn fit_rejects_bad_input() {
        assert_eq!(
            polyfit(&[1.0], &[1.0, 2.0], 0),
            Err(PolyFitError::LengthMismatch)
        );
        assert!(matches!(
            polyfit(&[1.0, 2.0], &[1.0, 2.0], 3),
            Err(PolyFitError::TooFewSamples { .. })
        ));
        assert_eq!(
            polyfit(&[1.0, f64::NAN], &[1.0, 2.0], 1),
            Err(PolyFitError::NonFinite)
        );
        assert_eq!(
            polyfit(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0], 1),
            Err(PolyFitError::RankDeficient)
        );
    }
}
