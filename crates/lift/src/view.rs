//! The two camera views a voxel centroid is projected into: the equirectangular (ER) panorama
//! and the raw OCam/Taylor image (PAL annulus or fisheye).
//!
//! Both answer, for a grid-frame point, its continuous image position `(u, v)`
//! (`u` along the columns, pixel `(c, r)` covers `[c, c+1) x [r, r+1)`) and whether it is in the
//! view's field of view. Nothing is rounded.

use alloc::boxed::Box;

use glam::{DAffine3, DVec2, DVec3};
use ocam::{Equirect, OcamModel, SyntheticPal, continuous_to_ocam, ocam_to_continuous};

use crate::error::LiftError;
use crate::math::floor;

/// Largest `|R^T R - I|` entry accepted for a pose's rotation.
const ROTATION_TOL: f64 = 1e-6;

/// Where a point lands in a view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// Continuous image position `(u, v)`; `None` where the point has no image at all (the
    /// camera centre itself, or a ray outside the lens's valid range). Outside the FoV it is
    /// where the view's formula puts the point, possibly outside the image.
    pub uv: Option<DVec2>,
    /// Whether the point is in the view's field of view (see [`View::project`]).
    pub in_fov: bool,
}

/// An equirectangular view: an [`Equirect`] image whose camera sits at the grid origin and
/// whose directions are grid-frame directions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErView {
    er: Equirect,
}

impl ErView {
    /// The view of ER image `er`, camera at the grid origin.
    pub fn new(er: Equirect) -> Self {
        Self { er }
    }

    /// The ER image geometry.
    pub fn equirect(&self) -> &Equirect {
        &self.er
    }

    /// Projection of grid-frame point `p`: `(u, v) = Equirect::pixel(p)` where that exists
    /// (in the azimuth / elevation band, edges included; a full turn wraps `u` into `[0, W)`).
    /// Outside the band the same formulas unclipped, `u = (az - az_min) / (az_max - az_min) W`
    /// (azimuth taken nearest the band centre), `v = (el_max - el) / (el_max - el_min) H`.
    pub fn project(&self, p: DVec3) -> Projection {
        if let Some(uv) = self.er.pixel(p) {
            return Projection {
                uv: Some(uv),
                in_fov: true,
            };
        }
        Projection {
            uv: self.er.pixel_unbanded(p),
            in_fov: false,
        }
    }
}

/// A raw camera view: an OCam/Taylor model placed in the grid frame by `T_grid<-cam`, with an
/// optional annulus `[r_inner, r_outer]` (sensor radius, pixels) outside which the image is
/// black (a PAL).
#[derive(Clone, Debug, PartialEq)]
pub struct RawView {
    model: OcamModel,
    pose: DAffine3,
    cam_from_grid: DAffine3,
    annulus: Option<[f64; 2]>,
}

impl RawView {
    /// The view of `model` at pose `T_grid<-cam` (a rotation plus a translation: the camera
    /// centre may be offset from the grid origin), with an optional annulus in sensor-radius
    /// pixels ([`OcamModel::sensor_radius`]).
    pub fn new(
        model: OcamModel,
        pose: DAffine3,
        annulus: Option<[f64; 2]>,
    ) -> Result<Self, LiftError> {
        let r = pose.matrix3;
        let orthonormal = (r.transpose() * r - glam::DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .all(|e| e.abs() <= ROTATION_TOL);
        if !(pose.is_finite() && orthonormal && r.determinant() > 0.0) {
            return Err(LiftError::BadPose);
        }
        if let Some([a, b]) = annulus
            && !(a.is_finite() && b.is_finite() && a >= 0.0 && a < b)
        {
            return Err(LiftError::BadAnnulus([a, b]));
        }
        Ok(Self {
            model,
            pose,
            cam_from_grid: pose.inverse(),
            annulus,
        })
    }

    /// A synthetic PAL at the grid origin: its model, its mount rotation and its annulus.
    pub fn from_pal(pal: &SyntheticPal) -> Self {
        Self {
            model: pal.model.clone(),
            pose: DAffine3::from_mat3(pal.rotation),
            cam_from_grid: DAffine3::from_mat3(pal.rotation.transpose()),
            annulus: Some([pal.params.r_inner, pal.params.r_outer]),
        }
    }

    /// The camera model.
    pub fn model(&self) -> &OcamModel {
        &self.model
    }
    /// The pose `T_grid<-cam`.
    pub fn pose(&self) -> DAffine3 {
        self.pose
    }
    /// The annulus `[r_inner, r_outer]`, sensor-radius pixels, if any.
    pub fn annulus(&self) -> Option<[f64; 2]> {
        self.annulus
    }

    /// Projection of grid-frame point `p`: `q = T_cam<-grid p`; no image unless
    /// `world2cam_exact(q)` exists (in front of the lens, inside its valid range); then
    /// `(u, v) = ocam_to_continuous(world2cam(q))` (the inverse polynomial, as `ocam`'s unwarp
    /// map does), in the FoV when inside the image rectangle `[0, W] x [0, H]` and the annulus.
    pub fn project(&self, p: DVec3) -> Projection {
        let q = self.cam_from_grid.transform_point3(p);
        if self.model.world2cam_exact(q).is_none() {
            return Projection {
                uv: None,
                in_fov: false,
            };
        }
        let uv = ocam_to_continuous(self.model.world2cam(q));
        Projection {
            uv: Some(uv),
            in_fov: self.in_image(uv),
        }
    }

    fn in_image(&self, uv: DVec2) -> bool {
        let (w, h) = (
            f64::from(self.model.width()),
            f64::from(self.model.height()),
        );
        let inside = (0.0..=w).contains(&uv.x) && (0.0..=h).contains(&uv.y);
        inside
            && self.annulus.is_none_or(|[a, b]| {
                let [row, col] = continuous_to_ocam(uv);
                (a..=b).contains(&self.model.sensor_radius(row, col))
            })
    }
}

/// One of the two views.
#[derive(Clone, Debug, PartialEq)]
pub enum View {
    /// The equirectangular panorama.
    Er(ErView),
    /// The raw camera image (boxed: it is much larger than an ER view).
    Raw(Box<RawView>),
}

impl From<ErView> for View {
    fn from(v: ErView) -> Self {
        Self::Er(v)
    }
}

impl From<RawView> for View {
    fn from(v: RawView) -> Self {
        Self::Raw(Box::new(v))
    }
}

impl View {
    /// Image width `W`, pixels.
    pub fn width(&self) -> u32 {
        match self {
            Self::Er(v) => v.er.width(),
            Self::Raw(v) => v.model.width(),
        }
    }

    /// Image height `H`, pixels.
    pub fn height(&self) -> u32 {
        match self {
            Self::Er(v) => v.er.height(),
            Self::Raw(v) => v.model.height(),
        }
    }

    /// Whether the image wraps horizontally (a full-turn ER panorama, ring continuity).
    pub fn wraps(&self) -> bool {
        matches!(self, Self::Er(v) if v.er.is_full_turn())
    }

    /// Projection of grid-frame point `p` ([`ErView::project`], [`RawView::project`]).
    pub fn project(&self, p: DVec3) -> Projection {
        match self {
            Self::Er(v) => v.project(p),
            Self::Raw(v) => v.project(p),
        }
    }

    /// Whether continuous position `uv` lies in the image domain: `v in [0, H]` and, unless
    /// the image wraps, `u in [0, W]`; for a raw view also inside the annulus when given.
    pub fn in_image(&self, uv: DVec2) -> bool {
        match self {
            Self::Er(_) => {
                let (w, h) = (f64::from(self.width()), f64::from(self.height()));
                (0.0..=h).contains(&uv.y) && (self.wraps() || (0.0..=w).contains(&uv.x))
            }
            Self::Raw(v) => v.in_image(uv),
        }
    }

    /// `uv` brought into the image: `v` clipped to `[0, H]`; `u` wrapped into `[0, W)` when the
    /// image wraps, clipped to `[0, W]` otherwise. Identity on positions already there.
    pub fn clip(&self, uv: DVec2) -> DVec2 {
        let (w, h) = (f64::from(self.width()), f64::from(self.height()));
        let u = if self.wraps() {
            wrap(uv.x, w)
        } else {
            uv.x.clamp(0.0, w)
        };
        DVec2::new(u, uv.y.clamp(0.0, h))
    }
}

/// `u` wrapped into `[0, w)` (identity there; NaN stays NaN).
fn wrap(u: f64, w: f64) -> f64 {
    if (0.0..w).contains(&u) || u.is_nan() {
        return u;
    }
    let t = u - w * floor(u / w);
    if (0.0..w).contains(&t) { t } else { 0.0 }
}
