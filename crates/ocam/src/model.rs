//! Scaramuzza's OCam/Taylor omnidirectional camera model, with the OCamCalib toolbox's exact
//! formulas (`ocam_functions.c`: `cam2world`, `world2cam`).
//!
//! Frames and pixels follow the crate conventions: OCam `[row, col]` with integer = pixel
//! centre; toolbox camera frame x down the rows, y along the columns, front rays `z < 0`.

use alloc::vec::Vec;
use core::fmt;

use glam::DVec3;

use crate::atan::atan_fast;
use core::f64::consts::FRAC_PI_2;

use crate::math::{floor, sqrt};
use crate::poly::{PolyFitError, polyfit, polyval, polyval_deriv};

/// A model that cannot be built from the given numbers.
#[derive(Clone, Debug, PartialEq)]
pub enum ModelError {
    /// The direct polynomial `ss` is empty.
    EmptyDirect,
    /// The inverse polynomial `invpol` is empty.
    EmptyInverse,
    /// A parameter is NaN or infinite.
    NonFinite,
    /// `a0 >= 0`: the centre pixel would not look in front of the lens.
    NonNegativeA0(f64),
    /// The affine matrix `[[c, d], [e, 1]]` is singular (`c - d*e = 0`).
    SingularAffine(f64),
    /// The affine matrix is ill-conditioned: its condition number (given) exceeds
    /// [`MAX_AFFINE_CONDITION`]; a real lens's is within a few percent of 1.
    IllConditionedAffine(f64),
    /// Width or height is zero.
    ZeroSize,
    /// The direct polynomial is not monotonic anywhere near the centre.
    NoValidRange,
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::EmptyDirect => write!(f, "the direct polynomial (ss) is empty"),
            Self::EmptyInverse => write!(f, "the inverse polynomial (invpol) is empty"),
            Self::NonFinite => write!(f, "a parameter is NaN or infinite"),
            Self::NonNegativeA0(a0) => {
                write!(f, "a0 = {a0} must be negative (front rays have z < 0)")
            }
            Self::SingularAffine(det) => {
                write!(f, "singular affine: c - d*e = {det}")
            }
            Self::IllConditionedAffine(k) => write!(
                f,
                "ill-conditioned affine: condition number {k:.3e} above {MAX_AFFINE_CONDITION:e}"
            ),
            Self::ZeroSize => write!(f, "image width and height must be positive"),
            Self::NoValidRange => write!(f, "the direct polynomial has no monotonic range"),
        }
    }
}

impl core::error::Error for ModelError {}

/// The largest condition number `sigma_max / sigma_min` the affine `[[c, d], [e, 1]]` may have.
pub const MAX_AFFINE_CONDITION: f64 = 1e3;

/// The condition number of `[[c, d], [e, 1]]`: with `t = c^2 + d^2 + e^2 + 1` and
/// `q = det^2`, `sigma^2 = (t +- sqrt(t^2 - 4 q)) / 2`, so `kappa = sigma_max / sigma_min`
/// (computed as `(t + s)^2 / (4 q)` under the root, `s = sqrt(t^2 - 4 q)`, which is exact where
/// `t - s` cancels).
fn affine_condition(c: f64, d: f64, e: f64) -> f64 {
    let t = c * c + d * d + e * e + 1.0;
    let det = c - d * e;
    let s = sqrt((t * t - 4.0 * det * det).max(0.0));
    (t + s) / (2.0 * det.abs())
}

/// The OCam/Taylor camera model (Scaramuzza 2006), as exported by OCamCalib.
///
/// - `cam2world`: `[x', y'] = A^-1 ([row, col] - [xc, yc])`, `rho = |[x', y']|`,
///   ray `= normalize(x', y', f(rho))` with `f(rho) = sum_i a_i rho^i` (`ss`).
/// - `world2cam`: `theta = atan(z / sqrt(x^2 + y^2))`, `r = sum_i p_i theta^i` (`invpol`),
///   `[row, col] = A [x, y] r / sqrt(x^2 + y^2) + [xc, yc]`, with `A = [[c, d], [e, 1]]`.
#[derive(Clone, Debug, PartialEq)]
pub struct OcamModel {
    ss: Vec<f64>,
    invpol: Vec<f64>,
    centre: [f64; 2],
    affine: [f64; 3],
    height: u32,
    width: u32,
    inv_det: f64,
    valid_radius: f64,
}

/// The result of [`OcamModel::fit_invpol`].
#[derive(Clone, Debug)]
pub struct InvpolFit {
    /// The same camera with the new inverse polynomial.
    pub model: OcamModel,
    /// Largest pixel error of the new `world2cam` against the exact solver over the range,
    /// checked at four times the fit's sample density.
    pub max_error_px: f64,
    /// Angle range fitted, toolbox `theta = atan(z / sqrt(x^2 + y^2))`, radians.
    pub theta_range: [f64; 2],
}

impl OcamModel {
    /// Builds a model from toolbox parameters: `ss` (ascending powers of rho), `invpol`
    /// (ascending powers of theta), centre `[row, col]`, affine `[c, d, e]`, size
    /// `[height, width]`.
    pub fn new(
        ss: Vec<f64>,
        invpol: Vec<f64>,
        centre: [f64; 2],
        affine: [f64; 3],
        size: [u32; 2],
    ) -> Result<Self, ModelError> {
        if ss.is_empty() {
            return Err(ModelError::EmptyDirect);
        }
        if invpol.is_empty() {
            return Err(ModelError::EmptyInverse);
        }
        if ss
            .iter()
            .chain(&invpol)
            .chain(&centre)
            .chain(&affine)
            .any(|v| !v.is_finite())
        {
            return Err(ModelError::NonFinite);
        }
        if ss[0] >= 0.0 {
            return Err(ModelError::NonNegativeA0(ss[0]));
        }
        let [c, d, e] = affine;
        let det = c - d * e;
        if det == 0.0 || !(1.0 / det).is_finite() {
            return Err(ModelError::SingularAffine(det));
        }
        let kappa = affine_condition(c, d, e);
        if kappa > MAX_AFFINE_CONDITION {
            return Err(ModelError::IllConditionedAffine(kappa));
        }
        let [height, width] = size;
        if height == 0 || width == 0 {
            return Err(ModelError::ZeroSize);
        }
        let mut model = Self {
            ss,
            invpol,
            centre,
            affine,
            height,
            width,
            inv_det: 1.0 / det,
            valid_radius: 0.0,
        };
        model.valid_radius = model.toolbox_radius();
        if model.valid_radius <= 0.0 {
            return Err(ModelError::NoValidRange);
        }
        Ok(model)
    }

    /// Direct polynomial `a_0 .. a_N` (ascending powers of rho; `ocam_model.ss`).
    pub fn ss(&self) -> &[f64] {
        &self.ss
    }
    /// Inverse polynomial `p_0 .. p_M` (ascending powers of theta; `ocam_model.invpol`).
    pub fn invpol(&self) -> &[f64] {
        &self.invpol
    }
    /// Distortion centre `[xc, yc]` = `[row, col]`.
    pub fn centre(&self) -> [f64; 2] {
        self.centre
    }
    /// Affine parameters `[c, d, e]` of `A = [[c, d], [e, 1]]`.
    pub fn affine(&self) -> [f64; 3] {
        self.affine
    }
    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// The same camera with another inverse polynomial.
    pub fn with_invpol(&self, invpol: Vec<f64>) -> Result<Self, ModelError> {
        Self::new(
            self.ss.clone(),
            invpol,
            self.centre,
            self.affine,
            [self.height, self.width],
        )
    }

    /// The same lens seen through the image resized to `width x height` (every ray keeps its
    /// point of the scene). With `s_r = H' / H`, `s_c = W' / W` and pixel centres at
    /// `+ 0.5` (`row' + 0.5 = s_r (row + 0.5)`), the sensor plane is scaled by `s_c` so that
    /// `A` keeps its unit entry:
    /// - centre `xc' = s_r (xc + 0.5) - 0.5`, `yc' = s_c (yc + 0.5) - 0.5`;
    /// - affine `[c s_r / s_c, d s_r / s_c, e]`;
    /// - direct polynomial `a_i' = a_i s_c^(1 - i)` (`f'(rho') = s_c f(rho' / s_c)`);
    /// - inverse polynomial `p_i' = s_c p_i` (the sensor radius of each angle times `s_c`).
    ///
    /// Sensor-plane lengths (an annulus radius) scale by `s_c` = `width / self.width()`.
    pub fn resized(&self, width: u32, height: u32) -> Result<Self, ModelError> {
        if width == 0 || height == 0 {
            return Err(ModelError::ZeroSize);
        }
        let sr = f64::from(height) / f64::from(self.height);
        let sc = f64::from(width) / f64::from(self.width);
        let mut factor = sc; // s_c^(1 - i)
        let ss = self
            .ss
            .iter()
            .map(|a| {
                let scaled = a * factor;
                factor /= sc;
                scaled
            })
            .collect();
        let invpol = self.invpol.iter().map(|p| p * sc).collect();
        let [xc, yc] = self.centre;
        let [c, d, e] = self.affine;
        Self::new(
            ss,
            invpol,
            [sr * (xc + 0.5) - 0.5, sc * (yc + 0.5) - 0.5],
            [c * sr / sc, d * sr / sc, e],
            [height, width],
        )
    }

    /// Sensor-plane point `[x', y'] = A^-1 ([row, col] - [xc, yc])`, in pixels.
    #[inline]
    pub fn undo_affine(&self, row: f64, col: f64) -> [f64; 2] {
        let [c, d, e] = self.affine;
        let (dr, dc) = (row - self.centre[0], col - self.centre[1]);
        [
            self.inv_det * (dr - d * dc),
            self.inv_det * (-e * dr + c * dc),
        ]
    }

    /// Image point `[row, col] = A [x', y'] + [xc, yc]`.
    #[inline]
    pub fn apply_affine(&self, xp: f64, yp: f64) -> [f64; 2] {
        let [c, d, e] = self.affine;
        [
            xp * c + yp * d + self.centre[0],
            xp * e + yp + self.centre[1],
        ]
    }

    /// Radius `rho = |A^-1 ([row, col] - centre)|` of a pixel on the sensor plane.
    #[inline]
    pub fn sensor_radius(&self, row: f64, col: f64) -> f64 {
        let [x, y] = self.undo_affine(row, col);
        sqrt(x * x + y * y)
    }

    /// Largest sensor radius of the image rectangle `[-0.5, H - 0.5] x [-0.5, W - 0.5]`.
    pub fn max_image_radius(&self) -> f64 {
        let (h, w) = (f64::from(self.height) - 0.5, f64::from(self.width) - 0.5);
        [(-0.5, -0.5), (-0.5, w), (h, -0.5), (h, w)]
            .iter()
            .map(|&(r, c)| self.sensor_radius(r, c))
            .fold(0.0, f64::max)
    }

    /// The toolbox's fitting radius. `findinvpoly` fits `invpol` on the angles
    /// `theta_k = -pi/2 + 0.01 k` whose radius is below half the image diagonal
    /// `sqrt((W/2)^2 + (H/2)^2)`; this is the radius of the last such angle, the edge of the
    /// range where the file's `invpol` is trustworthy. Bounded by the monotonic range.
    pub fn toolbox_radius(&self) -> f64 {
        let (h, w) = (f64::from(self.height), f64::from(self.width));
        let half_diagonal = sqrt(0.25 * (w * w + h * h));
        let rho_max = self.monotonic_radius(half_diagonal);
        let theta_max = self.theta_of_radius(rho_max);
        let steps = floor((theta_max + FRAC_PI_2) / 0.01 + 1e-9);
        let theta_last = -FRAC_PI_2 + 0.01 * steps;
        if steps < 1.0 {
            return rho_max;
        }
        self.radius_below(crate::math::tan(theta_last), rho_max)
            .unwrap_or(rho_max)
    }

    /// Sensor radius up to which the model is valid: [`OcamModel::toolbox_radius`], inside
    /// the range where the incidence angle `theta(rho) = atan(f(rho) / rho)` still grows with
    /// rho (`rho f'(rho) - f(rho) > 0`), so that every ray there has exactly one pixel.
    pub fn valid_radius(&self) -> f64 {
        self.valid_radius
    }

    /// Whether `[row, col]` lies in the image rectangle `[-0.5, H - 0.5] x [-0.5, W - 0.5]` and
    /// inside [`OcamModel::valid_radius`]: the model's valid image area.
    pub fn is_valid_pixel(&self, row: f64, col: f64) -> bool {
        let inside = (-0.5..=f64::from(self.height) - 0.5).contains(&row)
            && (-0.5..=f64::from(self.width) - 0.5).contains(&col);
        inside && self.sensor_radius(row, col) <= self.valid_radius
    }

    /// Toolbox incidence angle `theta = atan(f(rho) / rho)` (`-pi/2` at the centre).
    pub fn theta_of_radius(&self, rho: f64) -> f64 {
        crate::math::atan2(polyval(&self.ss, rho), rho)
    }

    fn monotonic_radius(&self, limit: f64) -> f64 {
        // h(rho) = rho f'(rho) - f(rho) is -a0 > 0 at the centre; find its first zero.
        let h = |rho: f64| {
            let (f, df) = polyval_deriv(&self.ss, rho);
            rho * df - f
        };
        const STEPS: usize = 4096;
        let mut lo = 0.0;
        for i in 1..=STEPS {
            let hi = limit * i as f64 / STEPS as f64;
            let hh = h(hi);
            if hh.is_nan() || hh <= 0.0 {
                let mut hi = hi;
                for _ in 0..80 {
                    let mid = 0.5 * (lo + hi);
                    if h(mid) > 0.0 { lo = mid } else { hi = mid }
                }
                return lo;
            }
            lo = hi;
        }
        limit
    }

    /// Unit ray (toolbox camera frame) through pixel `[row, col]`: the toolbox's `cam2world`.
    #[inline]
    pub fn cam2world(&self, row: f64, col: f64) -> DVec3 {
        let [xp, yp] = self.undo_affine(row, col);
        let r = sqrt(xp * xp + yp * yp);
        let zp = polyval(&self.ss, r);
        let inv_norm = 1.0 / sqrt(xp * xp + yp * yp + zp * zp);
        DVec3::new(xp * inv_norm, yp * inv_norm, zp * inv_norm)
    }

    /// Pixel `[row, col]` of a point (toolbox camera frame) through the inverse polynomial: the
    /// toolbox's `world2cam`. A point on the optical axis maps to the centre. `atan` is
    /// [`atan_fast`] (within 2 ulp), the same in the scalar and batch forms.
    #[inline]
    pub fn world2cam(&self, p: DVec3) -> [f64; 2] {
        let norm = sqrt(p.x * p.x + p.y * p.y);
        if norm == 0.0 {
            return self.centre;
        }
        let inv_norm = 1.0 / norm;
        let theta = atan_fast(p.z * inv_norm);
        let rho = polyval(&self.invpol, theta);
        self.apply_affine(p.x * inv_norm * rho, p.y * inv_norm * rho)
    }

    /// `world2cam` and its Jacobian `d[row, col] / d[x, y, z]` (rows: row, col). `None` on the
    /// optical axis, where the map is not differentiable.
    pub fn world2cam_jacobian(&self, p: DVec3) -> Option<([f64; 2], [[f64; 3]; 2])> {
        let n2 = p.x * p.x + p.y * p.y;
        let n = sqrt(n2);
        if n == 0.0 {
            return None;
        }
        let theta = atan_fast(p.z / n);
        let (rho, drho) = polyval_deriv(&self.invpol, theta);
        // theta = atan2(z, n): dtheta/dz = n / (n^2 + z^2), dtheta/dn = -z / (n^2 + z^2).
        let q = 1.0 / (n2 + p.z * p.z);
        let dn = [p.x / n, p.y / n, 0.0];
        let dtheta = [-p.z * q * dn[0], -p.z * q * dn[1], n * q];
        // s = rho / n; ds = rho' dtheta / n - rho dn / n^2.
        let s = rho / n;
        let ds: [f64; 3] = core::array::from_fn(|i| drho * dtheta[i] / n - rho * dn[i] / n2);
        // u = s x, v = s y.
        let du: [f64; 3] = core::array::from_fn(|i| p.x * ds[i] + if i == 0 { s } else { 0.0 });
        let dv: [f64; 3] = core::array::from_fn(|i| p.y * ds[i] + if i == 1 { s } else { 0.0 });
        let [c, d, e] = self.affine;
        let jac = [
            core::array::from_fn(|i| c * du[i] + d * dv[i]),
            core::array::from_fn(|i| e * du[i] + dv[i]),
        ];
        Some((self.world2cam(p), jac))
    }

    /// Sensor radius `rho` in `(0, valid_radius]` with `f(rho) / rho = m` (the ray's
    /// `z / sqrt(x^2 + y^2)`), solving the direct polynomial (safeguarded Newton).
    pub fn radius_for_slope(&self, m: f64) -> Option<f64> {
        self.radius_below(m, self.valid_radius)
    }

    fn radius_below(&self, m: f64, limit: f64) -> Option<f64> {
        let q = |rho: f64| polyval(&self.ss, rho) / rho - m;
        let mut hi = limit;
        let q_hi = q(hi);
        if q_hi.is_nan() || q_hi < 0.0 {
            return None;
        }
        let mut lo = 0.0;
        // Start from the bisection midpoint, then Newton on g(rho) = f(rho) - m rho, falling
        // back to bisection whenever a step leaves the bracket [lo, hi].
        let mut rho = 0.5 * hi;
        for _ in 0..200 {
            let (f, df) = polyval_deriv(&self.ss, rho);
            let g = f - m * rho;
            if g < 0.0 {
                lo = rho
            } else {
                hi = rho
            }
            let dg = df - m;
            let newton = rho - g / dg;
            let next = if newton > lo && newton < hi {
                newton
            } else {
                0.5 * (lo + hi)
            };
            if (next - rho).abs() <= 1e-15 * hi.max(1.0) || hi - lo <= 1e-15 * hi.max(1.0) {
                return Some(next);
            }
            rho = next;
        }
        Some(rho)
    }

    /// Pixel of a point by solving the direct polynomial instead of using `invpol` (for
    /// checking `invpol` and for fitting it). `None` when the ray is outside the valid range.
    pub fn world2cam_exact(&self, p: DVec3) -> Option<[f64; 2]> {
        let norm = sqrt(p.x * p.x + p.y * p.y);
        if norm == 0.0 {
            return (p.z < 0.0).then_some(self.centre);
        }
        let rho = self.radius_for_slope(p.z / norm)?;
        let s = rho / norm;
        Some(self.apply_affine(p.x * s, p.y * s))
    }

    /// Largest singular value of `A`: the most a sensor-plane distance is stretched in pixels.
    pub fn affine_gain(&self) -> f64 {
        let [c, d, e] = self.affine;
        // sigma_max^2 = (t + sqrt(t^2 - 4 det^2)) / 2 with t = |A|_F^2.
        let t = c * c + d * d + e * e + 1.0;
        let det = c - d * e;
        sqrt(0.5 * (t + sqrt((t * t - 4.0 * det * det).max(0.0))))
    }

    /// Fits a new inverse polynomial of `degree` over the whole valid range (sensor radius
    /// `0..valid_radius`, i.e. `theta` from `-pi/2`).
    pub fn fit_invpol(&self, degree: usize) -> Result<InvpolFit, PolyFitError> {
        self.fit_invpol_over(degree, 0.0, self.valid_radius)
    }

    /// Fits a new inverse polynomial `r(theta)` of `degree` by least squares over the angles
    /// seen between sensor radii `rho_min..rho_max` (clipped to the valid range): samples of
    /// the exact inverse (the direct polynomial solved per angle), as the toolbox's
    /// `findinvpoly` does, but denser and with the error measured between the samples too.
    pub fn fit_invpol_over(
        &self,
        degree: usize,
        rho_min: f64,
        rho_max: f64,
    ) -> Result<InvpolFit, PolyFitError> {
        let n = 1000 + 40 * degree;
        let (theta_range, theta, rho) = self.exact_inverse_samples(n, rho_min, rho_max);
        let invpol = polyfit(&theta, &rho, degree)?;
        let model = self
            .with_invpol(invpol)
            .map_err(|_| PolyFitError::NonFinite)?;
        let max_error_px = model.invpol_error_over(4 * n, rho_min, rho_max);
        Ok(InvpolFit {
            max_error_px,
            model,
            theta_range,
        })
    }

    /// Largest pixel error of this model's own `invpol` against the exact solver over the
    /// valid range (4000 angles): how good the file's inverse polynomial is.
    pub fn invpol_error_px(&self) -> f64 {
        self.invpol_error_over(4000, 0.0, self.valid_radius)
    }

    fn invpol_error_over(&self, n: usize, rho_min: f64, rho_max: f64) -> f64 {
        let (_, theta, rho) = self.exact_inverse_samples(n, rho_min, rho_max);
        let max_rho_err = theta
            .iter()
            .zip(&rho)
            .map(|(&t, &r)| (polyval(&self.invpol, t) - r).abs())
            .fold(0.0, f64::max);
        max_rho_err * self.affine_gain()
    }

    /// `n` angles evenly spaced over the incidence angles of sensor radii `rho_min..rho_max`
    /// (clipped to the valid range) and their exact radii: `(theta range, theta, rho)`.
    fn exact_inverse_samples(
        &self,
        n: usize,
        rho_min: f64,
        rho_max: f64,
    ) -> ([f64; 2], Vec<f64>, Vec<f64>) {
        let rho_max = rho_max.min(self.valid_radius);
        let rho_min = rho_min.clamp(0.0, rho_max);
        let t0 = self.theta_of_radius(rho_min);
        let t1 = self.theta_of_radius(rho_max);
        let (theta, rho) = (0..n)
            .filter_map(|i| {
                let t = t0 + (t1 - t0) * i as f64 / (n - 1) as f64;
                let rho = match i {
                    0 => rho_min,
                    _ if i == n - 1 => rho_max,
                    _ => self.radius_for_slope(crate::math::tan(t))?,
                };
                Some((t, rho))
            })
            .unzip();
        ([t0, t1], theta, rho)
    }

    /// [`OcamModel::world2cam`] over a slice (`out[i] = world2cam(points[i])`), written so
    /// that the compiler vectorises it; on x86-64 with `std` it uses AVX-512 or AVX2 when present.
    ///
    /// # Panics
    /// If `points` and `out` have different lengths.
    pub fn world2cam_batch(&self, points: &[DVec3], out: &mut [[f64; 2]]) {
        assert_eq!(points.len(), out.len(), "world2cam_batch: length mismatch");
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512F is present, checked just above.
            return unsafe { self.world2cam_batch_avx512(points, out) };
        }
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is present, checked just above.
            return unsafe { self.world2cam_batch_avx2(points, out) };
        }
        self.world2cam_batch_portable(points, out);
    }

    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    #[target_feature(enable = "avx512f")]
    unsafe fn world2cam_batch_avx512(&self, points: &[DVec3], out: &mut [[f64; 2]]) {
        self.world2cam_batch_portable(points, out);
    }

    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    #[target_feature(enable = "avx2")]
    unsafe fn world2cam_batch_avx2(&self, points: &[DVec3], out: &mut [[f64; 2]]) {
        self.world2cam_batch_portable(points, out);
    }

    #[inline(always)]
    fn world2cam_batch_portable(&self, points: &[DVec3], out: &mut [[f64; 2]]) {
        const LANES: usize = 8;
        let mut pts = points.chunks_exact(LANES);
        let mut outs = out.chunks_exact_mut(LANES);
        for (p, o) in (&mut pts).zip(&mut outs) {
            let p: &[DVec3; LANES] = p.try_into().expect("chunk of LANES");
            let o: &mut [[f64; 2]; LANES] = o.try_into().expect("chunk of LANES");
            self.world2cam_lanes(p, o);
        }
        for (p, o) in pts.remainder().iter().zip(outs.into_remainder()) {
            *o = self.world2cam(*p);
        }
    }

    /// `world2cam` on `L` points at once, lane-wise so that each step is one vector op.
    #[inline(always)]
    fn world2cam_lanes<const L: usize>(&self, p: &[DVec3; L], out: &mut [[f64; 2]; L]) {
        let mut theta = [0.0; L];
        let mut inv_norm = [0.0; L];
        for l in 0..L {
            let n = sqrt(p[l].x * p[l].x + p[l].y * p[l].y);
            inv_norm[l] = 1.0 / n;
            theta[l] = atan_fast(p[l].z * inv_norm[l]);
        }
        let (last, rest) = self.invpol.split_last().expect("invpol is never empty");
        let mut rho = [*last; L];
        for &coef in rest.iter().rev() {
            for l in 0..L {
                rho[l] = rho[l] * theta[l] + coef;
            }
        }
        let [c, d, e] = self.affine;
        let [xc, yc] = self.centre;
        for l in 0..L {
            let (x, y) = (p[l].x * inv_norm[l] * rho[l], p[l].y * inv_norm[l] * rho[l]);
            out[l] = if inv_norm[l].is_finite() {
                [x * c + y * d + xc, x * e + y + yc]
            } else {
                self.centre
            };
        }
    }

    /// [`OcamModel::cam2world`] over a slice of `[row, col]`.
    ///
    /// # Panics
    /// If `pixels` and `out` have different lengths.
    pub fn cam2world_batch(&self, pixels: &[[f64; 2]], out: &mut [DVec3]) {
        assert_eq!(pixels.len(), out.len(), "cam2world_batch: length mismatch");
        for (px, o) in pixels.iter().zip(out) {
            *o = self.cam2world(px[0], px[1]);
        }
    }
}

#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
impl OcamModel {
    /// [`OcamModel::world2cam_batch`] split over the cores of the current rayon pool (the global
    /// one, or the caller's inside `ThreadPool::install`).
    ///
    /// # Panics
    /// If `points` and `out` have different lengths.
    pub fn world2cam_batch_par(&self, points: &[DVec3], out: &mut [[f64; 2]]) {
        assert_eq!(
            points.len(),
            out.len(),
            "world2cam_batch_par: length mismatch"
        );
        crate::host::par_zip(points, out, 4096, |p, o| self.world2cam_batch(p, o));
    }
}
