//! The equirectangular (ER) camera: pixel <-> direction in the grid frame for any azimuth /
//! elevation band (the crate docs' conventions).
//!
//! Azimuth `az` is measured to the RIGHT of forward (+X) about +Z, elevation `el` up from the
//! XY plane, so the grid-frame direction is `(cos el cos az, -cos el sin az, sin el)` (Y is
//! left). Continuous pixel `(u, v)`: `u = (az - az_min) / (az_max - az_min) * W`,
//! `v = (el_max - el) / (el_max - el_min) * H`; pixel `(c, r)` covers `[c, c+1) x [r, r+1)`.
//! For the full sphere this is supplementary Eq. 11-12 (`theta = 2 pi u / W - pi`,
//! `phi = pi v / H`) in the camera frame (Y right), seen in the grid frame (Eq. 13, Y flipped).

use core::f64::consts::{FRAC_PI_2, PI, TAU};
use core::fmt;

use glam::{DVec2, DVec3};

use crate::atan::atan2_fast;
use crate::math::{floor, sin_cos, sqrt};

/// Tolerance for "the band is a full turn" and for whole-column crops.
const EPS: f64 = 1e-9;

/// An equirectangular image geometry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Equirect {
    width: u32,
    height: u32,
    az: [f64; 2],
    el: [f64; 2],
}

/// An impossible equirectangular geometry or crop.
#[derive(Clone, Debug, PartialEq)]
pub enum EquirectError {
    /// Width or height is zero.
    ZeroSize,
    /// Azimuth range empty, reversed, wider than a full turn, or not finite.
    BadAzimuth([f64; 2]),
    /// Elevation range empty, reversed, outside `[-pi/2, pi/2]`, or not finite.
    BadElevation([f64; 2]),
    /// A FoV crop that is not a whole, forward-centred set of columns of this image.
    BadCrop {
        /// Requested horizontal field of view, radians.
        fov: f64,
        /// Why.
        reason: &'static str,
    },
}

impl fmt::Display for EquirectError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let deg = |r: f64| r.to_degrees();
        match self {
            Self::ZeroSize => write!(f, "equirectangular width and height must be positive"),
            Self::BadAzimuth([a, b]) => {
                write!(
                    f,
                    "azimuth range [{}, {}] deg is not a band of at most 360 deg",
                    deg(*a),
                    deg(*b)
                )
            }
            Self::BadElevation([a, b]) => {
                write!(
                    f,
                    "elevation range [{}, {}] deg is not a band inside [-90, 90] deg",
                    deg(*a),
                    deg(*b)
                )
            }
            Self::BadCrop { fov, reason } => write!(f, "FoV crop of {} deg: {reason}", deg(*fov)),
        }
    }
}

impl core::error::Error for EquirectError {}

impl Equirect {
    /// An ER image of `width x height` pixels over azimuth `[az_min, az_max]` and elevation
    /// `[el_min, el_max]` (radians).
    pub fn new(width: u32, height: u32, az: [f64; 2], el: [f64; 2]) -> Result<Self, EquirectError> {
        if width == 0 || height == 0 {
            return Err(EquirectError::ZeroSize);
        }
        let span = az[1] - az[0];
        if !(span.is_finite() && span > 0.0 && span <= TAU + EPS) {
            return Err(EquirectError::BadAzimuth(az));
        }
        if !(el[0] < el[1] && el[0] >= -FRAC_PI_2 - EPS && el[1] <= FRAC_PI_2 + EPS) {
            return Err(EquirectError::BadElevation(el));
        }
        Ok(Self {
            width,
            height,
            az,
            el,
        })
    }

    /// The full sphere: azimuth `[-pi, pi]`, elevation `[-pi/2, pi/2]` (supplementary Eq. 11).
    pub fn full_sphere(width: u32, height: u32) -> Result<Self, EquirectError> {
        Self::new(width, height, [-PI, PI], [-FRAC_PI_2, FRAC_PI_2])
    }

    /// A full turn of azimuth over an elevation band (e.g. the PAL unwrap, -50..+10 deg).
    pub fn panorama(width: u32, height: u32, el: [f64; 2]) -> Result<Self, EquirectError> {
        Self::new(width, height, [-PI, PI], el)
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Azimuth range `[az_min, az_max]`, radians, positive to the right of forward.
    pub fn azimuth_range(&self) -> [f64; 2] {
        self.az
    }
    /// Elevation range `[el_min, el_max]`, radians.
    pub fn elevation_range(&self) -> [f64; 2] {
        self.el
    }
    /// Whether the azimuth band is a full turn, so that columns wrap around.
    pub fn is_full_turn(&self) -> bool {
        (self.az[1] - self.az[0] - TAU).abs() <= EPS
    }

    /// Azimuth of continuous column `u`.
    #[inline]
    pub fn azimuth(&self, u: f64) -> f64 {
        self.az[0] + (self.az[1] - self.az[0]) * u / f64::from(self.width)
    }

    /// Elevation of continuous row `v`.
    #[inline]
    pub fn elevation(&self, v: f64) -> f64 {
        self.el[1] - (self.el[1] - self.el[0]) * v / f64::from(self.height)
    }

    /// Centre `(c + 0.5, r + 0.5)` of pixel `(c, r)`.
    #[inline]
    pub fn pixel_centre(col: u32, row: u32) -> DVec2 {
        DVec2::new(f64::from(col) + 0.5, f64::from(row) + 0.5)
    }

    /// Unit direction (grid frame) of continuous pixel `(u, v)`.
    #[inline]
    pub fn direction(&self, uv: DVec2) -> DVec3 {
        let (sa, ca) = sin_cos(self.azimuth(uv.x));
        let (se, ce) = sin_cos(self.elevation(uv.y));
        DVec3::new(ce * ca, -ce * sa, se)
    }

    /// The ER formulas for one direction: the continuous pixel without the band test (a full
    /// turn wraps `u` into `[0, W)`; otherwise the azimuth nearest the band centre, `u`
    /// unclipped), whether it lies in the band (edges included), and whether the direction is
    /// non-zero. Shared by the scalar and batch forms so that they agree bit for bit.
    #[inline(always)]
    fn raw_pixel(&self, dir: DVec3) -> (DVec2, bool, bool) {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        let horizontal = sqrt(dir.x * dir.x + dir.y * dir.y);
        let az = atan2_fast(-dir.y, dir.x);
        let el = atan2_fast(dir.z, horizontal);
        let v = (self.el[1] - el) / (self.el[1] - self.el[0]) * h;
        let full = self.is_full_turn();
        let turns = (az - self.az[0]) / TAU;
        let u_full = (turns - floor(turns)) * w;
        let u_full = if u_full >= w { 0.0 } else { u_full };
        let centre = 0.5 * (self.az[0] + self.az[1]);
        let az_near = az - TAU * floor((az - centre) / TAU + 0.5);
        let u_band = (az_near - self.az[0]) / (self.az[1] - self.az[0]) * w;
        let u = if full { u_full } else { u_band };
        let in_band = v >= 0.0 && v <= h && (full || (u_band >= 0.0 && u_band <= w));
        (DVec2::new(u, v), in_band, horizontal != 0.0 || dir.z != 0.0)
    }

    /// Continuous pixel `(u, v)` of a grid-frame direction (any length > 0). A full turn wraps
    /// to `u` in `[0, W)`; otherwise `None` outside the band (edges included). Angles come
    /// from [`atan2_fast`] (within 3 ulp), so tables of many directions vectorise.
    #[inline]
    pub fn pixel(&self, dir: DVec3) -> Option<DVec2> {
        let (uv, in_band, nonzero) = self.raw_pixel(dir);
        (in_band && nonzero).then_some(uv)
    }

    /// The same formulas as [`Equirect::pixel`] without the band test: where a direction
    /// outside the band would land (azimuth taken nearest the band centre, `u` and `v`
    /// unclipped); `None` only for the zero vector.
    #[inline]
    pub fn pixel_unbanded(&self, dir: DVec3) -> Option<DVec2> {
        let (uv, _, nonzero) = self.raw_pixel(dir);
        nonzero.then_some(uv)
    }

    /// Both forms over a slice: `out[i]` is [`Equirect::pixel_unbanded`] of `dirs[i]` (NaN for
    /// the zero vector) and `in_band[i]` whether [`Equirect::pixel`] is `Some`. Branch-free,
    /// so the compiler vectorises it; on x86-64 with `std` it uses AVX-512 or AVX2 when present.
    ///
    /// # Panics
    /// If the three slices differ in length.
    pub fn pixels(&self, dirs: &[DVec3], out: &mut [DVec2], in_band: &mut [bool]) {
        assert!(
            dirs.len() == out.len() && dirs.len() == in_band.len(),
            "Equirect::pixels: length mismatch"
        );
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512F is present, checked just above.
            return unsafe { self.pixels_avx512(dirs, out, in_band) };
        }
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is present, checked just above.
            return unsafe { self.pixels_avx2(dirs, out, in_band) };
        }
        self.pixels_portable(dirs, out, in_band);
    }

    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    #[target_feature(enable = "avx512f")]
    unsafe fn pixels_avx512(&self, dirs: &[DVec3], out: &mut [DVec2], in_band: &mut [bool]) {
        self.pixels_portable(dirs, out, in_band);
    }

    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    #[target_feature(enable = "avx2")]
    unsafe fn pixels_avx2(&self, dirs: &[DVec3], out: &mut [DVec2], in_band: &mut [bool]) {
        self.pixels_portable(dirs, out, in_band);
    }

    #[inline(always)]
    fn pixels_portable(&self, dirs: &[DVec3], out: &mut [DVec2], in_band: &mut [bool]) {
        for ((d, o), ok) in dirs.iter().zip(out.iter_mut()).zip(in_band.iter_mut()) {
            let (uv, band, nonzero) = self.raw_pixel(*d);
            *o = if nonzero { uv } else { DVec2::NAN };
            *ok = band && nonzero;
        }
    }

    /// The forward-centred crop of horizontal field of view `fov` (radians; 90/180/270/360 deg
    /// in the paper's protocol) and the first column it keeps. The crop is a whole number of
    /// columns centred on forward (+X), so it must exist in this image exactly.
    pub fn crop_fov(&self, fov: f64) -> Result<(Self, u32), EquirectError> {
        let span = self.az[1] - self.az[0];
        let bad = |reason| EquirectError::BadCrop { fov, reason };
        if fov.is_nan() || fov <= 0.0 || fov > span + EPS {
            return Err(bad("wider than the image or not positive"));
        }
        let w = f64::from(self.width);
        let cols = fov / span * w;
        let forward = -self.az[0] / span * w;
        let first = forward - 0.5 * cols;
        let (cols_r, first_r) = (libm::round(cols), libm::round(first));
        if (cols - cols_r).abs() > 1e-6 || (first - first_r).abs() > 1e-6 {
            return Err(bad("not a whole number of columns centred on forward"));
        }
        if first_r < 0.0 || first_r + cols_r > w || cols_r < 1.0 {
            return Err(bad("forward-centred band leaves the image"));
        }
        let az = [self.azimuth(first_r), self.azimuth(first_r + cols_r)];
        Ok((
            Self {
                width: cols_r as u32,
                az,
                ..*self
            },
            first_r as u32,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_column_looks_forward_and_right_is_minus_y() {
        let er = Equirect::full_sphere(2048, 1024).unwrap();
        let d = er.direction(DVec2::new(1024.0, 512.0));
        assert!((d - DVec3::X).length() < 1e-12, "{d}");
        // A quarter turn to the right is the grid's -Y; the top edge is +Z.
        let right = er.direction(DVec2::new(1536.0, 512.0));
        assert!((right + DVec3::Y).length() < 1e-12, "{right}");
        assert!((er.direction(DVec2::new(10.0, 0.0)) - DVec3::Z).length() < 1e-12);
    }

    #[test]
    fn matches_supplementary_eq_11_12() {
        // Eq. 11-12 (camera frame, Y right): theta = 2 pi u / W - pi, phi = pi v / H,
        // p = (sin phi cos theta, sin phi sin theta, cos phi). Grid = camera with Y flipped.
        let er = Equirect::full_sphere(640, 320).unwrap();
        for &(u, v) in &[(0.5, 0.5), (100.25, 37.0), (639.5, 319.5), (320.0, 160.0)] {
            let (theta, phi) = (TAU * u / 640.0 - PI, PI * v / 320.0);
            let cam = DVec3::new(phi.sin() * theta.cos(), phi.sin() * theta.sin(), phi.cos());
            let grid = DVec3::new(cam.x, -cam.y, cam.z);
            assert!((er.direction(DVec2::new(u, v)) - grid).length() < 1e-12);
        }
    }

    #[test]
    fn crops() {
        let er = Equirect::full_sphere(1024, 512).unwrap();
        let (c90, first) = er.crop_fov(90f64.to_radians()).unwrap();
        assert_eq!((c90.width(), first), (256, 384));
        assert!((c90.azimuth_range()[0] + PI / 4.0).abs() < 1e-12);
        assert!(!c90.is_full_turn());
        let (c360, first360) = er.crop_fov(TAU).unwrap();
        assert_eq!((c360.width(), first360), (1024, 0));
        assert!(c360.is_full_turn());
        assert!(er.crop_fov(100f64.to_radians()).is_err());
        assert!(
            Equirect::full_sphere(1022, 512)
                .unwrap()
                .crop_fov(90f64.to_radians())
                .is_err()
        );
        // The same direction has the same pixel, shifted by the crop's first column.
        let d = DVec3::new(1.0, 0.3, -0.2);
        let full = er.pixel(d).unwrap();
        let crop = c90.pixel(d).unwrap();
        assert!(
            (full.x - f64::from(first) - crop.x).abs() < 1e-9 && (full.y - crop.y).abs() < 1e-9,
            "{full} {crop}"
        );
        assert_eq!(c90.pixel(-DVec3::X), None);
    }

    #[test]
    fn batch_pixels_equal_scalar_pixels() {
        let dirs: alloc::vec::Vec<DVec3> = (0..500)
            .map(|i| {
                let t = f64::from(i) * 0.731;
                DVec3::new(t.cos(), (1.3 * t).sin(), (0.7 * t).sin() * 1.5)
            })
            .chain([
                DVec3::ZERO,
                -DVec3::X,
                DVec3::Z,
                DVec3::new(-1.0, -0.0, 0.0),
            ])
            .collect();
        for er in [
            Equirect::full_sphere(1024, 512).unwrap(),
            Equirect::panorama(360, 60, [-0.8, 0.2]).unwrap(),
            Equirect::new(100, 50, [-1.0, 1.2], [-0.5, 0.5]).unwrap(),
        ] {
            let mut out = alloc::vec![DVec2::ZERO; dirs.len()];
            let mut valid = alloc::vec![false; dirs.len()];
            er.pixels(&dirs, &mut out, &mut valid);
            for (i, d) in dirs.iter().enumerate() {
                assert_eq!(valid[i], er.pixel(*d).is_some(), "{d}");
                match er.pixel_unbanded(*d) {
                    Some(px) => assert_eq!(out[i], px, "{d}"),
                    None => assert!(out[i].is_nan() && *d == DVec3::ZERO, "{d}"),
                }
                if let Some(px) = er.pixel(*d) {
                    assert_eq!(px, out[i]);
                }
            }
        }
    }

    #[test]
    fn bad_geometry_is_refused() {
        assert_eq!(Equirect::full_sphere(0, 4), Err(EquirectError::ZeroSize));
        assert!(Equirect::new(4, 4, [1.0, 0.0], [-1.0, 1.0]).is_err());
        assert!(Equirect::new(4, 4, [0.0, 7.0], [-1.0, 1.0]).is_err());
        assert!(Equirect::new(4, 4, [0.0, 1.0], [-2.0, 1.0]).is_err());
        assert!(Equirect::new(4, 4, [0.0, f64::NAN], [-1.0, 1.0]).is_err());
    }
}
