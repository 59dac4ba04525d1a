//! A synthetic panoramic annular lens (PAL) looking up, as an ordinary OCam/Taylor model.
//!
//! The lens sees the elevation band `[el_min, el_max]` all around: `el_max` on the inner
//! circle of the annulus (radius `r_inner`), `el_min` on the outer one (`r_outer`). The direct
//! polynomial is `f(rho) = a0 + a2 rho^2`, the two coefficients set so that both circles see
//! exactly their elevation. With the mount [`mount_up`] the toolbox angle is
//! `theta = atan(z_cam / |xy_cam|) = -el`, so the conditions are
//! `f(r_inner) = r_inner tan(-el_max)` and `f(r_outer) = r_outer tan(-el_min)`.
//! The incidence angle grows monotonically with rho (`rho f' - f = a2 rho^2 - a0 > 0`).

use alloc::vec;
use alloc::vec::Vec;
use core::fmt;

use glam::{DMat3, DVec3};

use crate::math::tan;
use crate::model::{ModelError, OcamModel};
use crate::mount::mount_up;
use crate::poly::PolyFitError;

/// How to build a [`SyntheticPal`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SyntheticPalParams {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Lowest elevation seen (outer circle), radians.
    pub el_min: f64,
    /// Highest elevation seen (inner circle), radians.
    pub el_max: f64,
    /// Inner annulus radius, pixels.
    pub r_inner: f64,
    /// Outer annulus radius, pixels.
    pub r_outer: f64,
    /// Largest fit error accepted for the inverse polynomial, pixels.
    pub invpol_tolerance_px: f64,
}

impl Default for SyntheticPalParams {
    /// 1024 x 1024, elevation -50..+10 deg (the public QuadOcc unwrap), radii 160 and 500 px.
    fn default() -> Self {
        Self {
            width: 1024,
            height: 1024,
            el_min: (-50f64).to_radians(),
            el_max: 10f64.to_radians(),
            r_inner: 160.0,
            r_outer: 500.0,
            invpol_tolerance_px: 1e-4,
        }
    }
}

/// Why a synthetic PAL could not be built.
#[derive(Clone, Debug, PartialEq)]
pub enum PalError {
    /// Elevations not inside (-90, 90) deg with `el_min < el_max`.
    BadElevation,
    /// Radii not `0 < r_inner < r_outer`, or the annulus leaves the image.
    BadRadii,
    /// The band cannot be a Taylor model with `a0 < 0` (needs
    /// `r_outer tan(-el_max) < r_inner tan(-el_min)`).
    Unphysical,
    /// The model itself is invalid.
    Model(ModelError),
    /// No inverse polynomial up to degree 24 meets the tolerance.
    Invpol(Option<PolyFitError>),
}

impl fmt::Display for PalError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadElevation => write!(
                f,
                "PAL elevations must satisfy -90 < el_min < el_max < 90 deg"
            ),
            Self::BadRadii => write!(
                f,
                "PAL radii must satisfy 0 < r_inner < r_outer inside the image"
            ),
            Self::Unphysical => write!(f, "this elevation band and these radii give a0 >= 0"),
            Self::Model(e) => write!(f, "{e}"),
            Self::Invpol(Some(e)) => write!(f, "inverse polynomial fit failed: {e}"),
            Self::Invpol(None) => write!(
                f,
                "no inverse polynomial up to degree 24 is accurate enough"
            ),
        }
    }
}

impl core::error::Error for PalError {}

/// A synthetic PAL: its OCam model, mount and annulus.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticPal {
    /// The camera model (toolbox conventions), with a fitted `invpol`.
    pub model: OcamModel,
    /// Rotation `R_grid<-cam` (camera at the grid origin).
    pub rotation: DMat3,
    /// The build parameters.
    pub params: SyntheticPalParams,
    /// Largest pixel error of the fitted `invpol` over the annulus.
    pub invpol_error_px: f64,
}

impl SyntheticPal {
    /// Builds the lens: centre at the image centre, identity affine, mount [`mount_up`],
    /// and the lowest-degree `invpol` whose error over the annulus is within tolerance.
    pub fn new(params: SyntheticPalParams) -> Result<Self, PalError> {
        let p = params;
        let quarter = core::f64::consts::FRAC_PI_2;
        if !(p.el_min > -quarter && p.el_min < p.el_max && p.el_max < quarter) {
            return Err(PalError::BadElevation);
        }
        let (h, w) = (f64::from(p.height), f64::from(p.width));
        let half_extent = 0.5 * h.min(w);
        if !(p.r_inner > 0.0 && p.r_inner < p.r_outer && p.r_outer <= half_extent) {
            return Err(PalError::BadRadii);
        }
        let (t_in, t_out) = (tan(-p.el_max), tan(-p.el_min));
        let (ri, ro) = (p.r_inner, p.r_outer);
        let a2 = (ro * t_out - ri * t_in) / (ro * ro - ri * ri);
        let a0 = ri * t_in - a2 * ri * ri;
        if a0.is_nan() || a0 >= 0.0 {
            return Err(PalError::Unphysical);
        }
        let centre = [0.5 * (h - 1.0), 0.5 * (w - 1.0)];
        // A placeholder invpol (the constant radius) until the fit below replaces it.
        let model = OcamModel::new(
            vec![a0, 0.0, a2],
            vec![ri],
            centre,
            [1.0, 0.0, 0.0],
            [p.height, p.width],
        )
        .map_err(PalError::Model)?;
        let mut last_err = None;
        for degree in 2..=24 {
            match model.fit_invpol_over(degree, ri, ro) {
                Ok(fit) if fit.max_error_px <= p.invpol_tolerance_px => {
                    return Ok(Self {
                        model: fit.model,
                        rotation: mount_up(),
                        params,
                        invpol_error_px: fit.max_error_px,
                    });
                }
                Ok(_) => {}
                Err(e) => last_err = Some(e),
            }
        }
        Err(PalError::Invpol(last_err))
    }

    /// Whether pixel `[row, col]` lies in the annulus `r_inner <= rho <= r_outer`.
    pub fn in_annulus(&self, row: f64, col: f64) -> bool {
        let rho = self.model.sensor_radius(row, col);
        (self.params.r_inner..=self.params.r_outer).contains(&rho)
    }

    /// Grid-frame unit ray of pixel `[row, col]`.
    pub fn ray(&self, row: f64, col: f64) -> DVec3 {
        self.rotation * self.model.cam2world(row, col)
    }

    /// Pixel `[row, col]` of a grid-frame direction, `None` outside the annulus.
    pub fn pixel(&self, dir: DVec3) -> Option<[f64; 2]> {
        let px = self.model.world2cam(self.rotation.transpose() * dir);
        self.in_annulus(px[0], px[1]).then_some(px)
    }

    /// Renders an RGB8 annulus image (`height x width x 3`, row-major): each pixel in the
    /// annulus gets `colour(ray)` of its centre's grid-frame ray, the rest stays black.
    pub fn render_rgb8(&self, colour: impl Fn(DVec3) -> [u8; 3] + Sync) -> Vec<u8> {
        let (w, h) = (self.params.width as usize, self.params.height as usize);
        let mut img = vec![0u8; w * h * 3];
        let shade_rows = |first_row: usize, rows: &mut [u8]| {
            for (i, px) in rows.chunks_exact_mut(3).enumerate() {
                let (row, col) = ((first_row + i / w) as f64, (i % w) as f64);
                if self.in_annulus(row, col) {
                    px.copy_from_slice(&colour(self.ray(row, col)));
                }
            }
        };
        #[cfg(feature = "std")]
        crate::host::par_rows(&mut img, w * 3, shade_rows);
        #[cfg(not(feature = "std"))]
        shade_rows(0, &mut img);
        img
    }
}
