//! Projection tables: for every voxel centroid of a grid level, its continuous position in a
//! view and its FoV mask, and from them the index-space sample positions of each feature scale.

use alloc::vec;
use alloc::vec::Vec;

use glam::{DVec2, DVec3};
use voxel::{CartesianGrid, CylindricalGrid, GridError};

use crate::error::LiftError;
use crate::view::{ErView, View};

/// The feature scales of the 2D decoder (OneOcc's 2D decoder): `s = H / h` in `{4, 8, 16}`.
pub const FEATURE_SCALES: [u32; 3] = [4, 8, 16];

/// A voxel grid whose levels and centroids can be projected (both grid kinds of `voxel`).
pub trait VoxelGrid: Sized {
    /// Level `l` of the grid (every axis halved `l` times, same bounds).
    fn grid_level(&self, level: u32) -> Result<Self, GridError>;
    /// Dimensions `[N0, N1, N2]`.
    fn grid_dims(&self) -> [usize; 3];
    /// All voxel centroids (grid frame) in C-order linear-index order.
    fn grid_centroids(&self) -> Vec<DVec3>;
}

/// Both grids of `voxel` have the three inherent methods [`VoxelGrid`] names.
macro_rules! voxel_grid {
    ($($grid:ty),*) => {$(
        impl VoxelGrid for $grid {
            fn grid_level(&self, level: u32) -> Result<Self, GridError> {
                self.level(level)
            }
            fn grid_dims(&self) -> [usize; 3] {
                self.dims()
            }
            fn grid_centroids(&self) -> Vec<DVec3> {
                self.centroids()
            }
        }
    )*};
}

voxel_grid!(CartesianGrid, CylindricalGrid);

/// Index-space sample position of continuous image point `uv` in a feature map of scale `s`
/// (`h x w` covering the `H x W` image, `s = H / h`): `(u / s - 0.5, v / s - 0.5)`, exactly
/// where `torch.grid_sample(align_corners=False)` samples. The GDC offset is added later.
#[inline]
pub fn feature_index(uv: DVec2, scale: u32) -> DVec2 {
    uv / f64::from(scale) - 0.5
}

/// Per point (voxel centroid) of a list, its continuous position in a view and its FoV mask.
///
/// Positions are stored in `f64` so that noise and crops stay exact. A masked point's
/// position is its projection brought into the image by [`View::clip`], or `(0, 0)` where it
/// has no projection; masked points lift to zeros whatever their position.
#[derive(Clone, Debug, PartialEq)]
pub struct ProjectionTable {
    view: View,
    dims: [usize; 3],
    positions: Vec<DVec2>,
    mask: Vec<bool>,
}

impl ProjectionTable {
    /// The table of `points` (grid frame, in the order given) in `view`; dims `[n, 1, 1]`.
    pub fn from_points(points: &[DVec3], view: &View) -> Self {
        Self::build(points, [points.len(), 1, 1], view)
    }

    /// The table of level `level` of `grid` (its centroids in linear-index order) in `view`.
    pub fn for_grid<G: VoxelGrid>(grid: &G, level: u32, view: &View) -> Result<Self, LiftError> {
        let g = grid.grid_level(level)?;
        Ok(Self::build(&g.grid_centroids(), g.grid_dims(), view))
    }

    fn build(points: &[DVec3], dims: [usize; 3], view: &View) -> Self {
        let mut positions = vec![DVec2::ZERO; points.len()];
        let mut mask = vec![false; points.len()];
        let fill = |pts: &[DVec3], pos: &mut [DVec2], msk: &mut [bool]| match view {
            // The batch form of the same formulas: vectorised, bit-identical to `project`.
            View::Er(er) => {
                er.equirect().pixels(pts, pos, msk);
                for o in pos.iter_mut() {
                    *o = if o.is_nan() {
                        DVec2::ZERO
                    } else {
                        view.clip(*o)
                    };
                }
            }
            View::Raw(_) => {
                for ((p, o), m) in pts.iter().zip(pos).zip(msk) {
                    let proj = view.project(*p);
                    *o = proj.uv.map_or(DVec2::ZERO, |uv| view.clip(uv));
                    *m = proj.in_fov;
                }
            }
        };
        #[cfg(feature = "std")]
        {
            // On the current rayon pool (the caller's inside `ThreadPool::install`).
            use rayon::prelude::*;
            const MIN_CHUNK: usize = 2048;
            let chunk = points
                .len()
                .div_ceil(rayon::current_num_threads())
                .max(MIN_CHUNK);
            points
                .par_chunks(chunk)
                .zip(positions.par_chunks_mut(chunk))
                .zip(mask.par_chunks_mut(chunk))
                .for_each(|((pts, pos), msk)| fill(pts, pos, msk));
        }
        #[cfg(not(feature = "std"))]
        fill(points, &mut positions, &mut mask);
        Self {
            view: view.clone(),
            dims,
            positions,
            mask,
        }
    }

    pub(crate) fn from_parts(
        view: View,
        dims: [usize; 3],
        positions: Vec<DVec2>,
        mask: Vec<bool>,
    ) -> Self {
        Self {
            view,
            dims,
            positions,
            mask,
        }
    }

    /// The view.
    pub fn view(&self) -> &View {
        &self.view
    }
    /// Grid dimensions of the points (`[n, 1, 1]` for a plain point list).
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }
    /// Whether the table holds no point.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
    /// Continuous image positions `(u, v)`, one per point.
    pub fn positions(&self) -> &[DVec2] {
        &self.positions
    }
    /// FoV mask, one per point.
    pub fn mask(&self) -> &[bool] {
        &self.mask
    }
    /// Number of points in the FoV.
    pub fn visible(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }

    /// Feature-map size `[h, w] = [H / s, W / s]` of scale `s`, which must divide both sides.
    pub fn feature_size(&self, scale: u32) -> Result<[u32; 2], LiftError> {
        let (w, h) = (self.view.width(), self.view.height());
        if scale == 0 || w % scale != 0 || h % scale != 0 {
            return Err(LiftError::BadScale {
                scale,
                width: w,
                height: h,
            });
        }
        Ok([h / scale, w / scale])
    }

    /// Index-space sample positions [`feature_index`] of every point at scale `s`, `f32`
    /// `[x, y]` (computed in `f64`), for a sampler that reads zeros where the mask is false.
    pub fn sample_positions(&self, scale: u32) -> Result<Vec<[f32; 2]>, LiftError> {
        self.feature_size(scale)?;
        Ok(self
            .positions
            .iter()
            .map(|&uv| {
                let q = feature_index(uv, scale);
                [q.x as f32, q.y as f32]
            })
            .collect())
    }

    /// The table of the forward-centred crop of horizontal FoV `fov` (radians) of this ER
    /// table's image ([`ocam::Equirect::crop_fov`], first kept column `c0`): `u' = u - c0`,
    /// `v' = v`, masked unless already visible and inside the crop (`u'` in `[0, W']`, or any
    /// `u'` for a full-turn crop), positions clipped to the crop. Equal, up to rounding of the
    /// azimuth formula, to the table built on the cropped image directly.
    pub fn crop_fov(&self, fov: f64) -> Result<Self, LiftError> {
        let View::Er(er) = &self.view else {
            return Err(LiftError::NotEquirect);
        };
        let (cropped, first) = er.equirect().crop_fov(fov)?;
        let view = View::Er(ErView::new(cropped));
        let shift = DVec2::new(f64::from(first), 0.0);
        let (positions, mask) = self
            .positions
            .iter()
            .zip(&self.mask)
            .map(|(&uv, &m)| {
                let q = uv - shift;
                (view.clip(q), m && view.in_image(q))
            })
            .unzip();
        Ok(Self::from_parts(view, self.dims, positions, mask))
    }
}

/// The sample positions of one feature scale.
#[derive(Clone, Debug, PartialEq)]
pub struct ScaleSamples {
    /// The scale `s = H / h`.
    pub scale: u32,
    /// Feature-map size `[h, w]`.
    pub feature_size: [u32; 2],
    /// [`ProjectionTable::sample_positions`] at this scale.
    pub positions: Vec<[f32; 2]>,
}

/// The table of one grid level and its sample positions at several feature scales.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelTables {
    /// The grid level.
    pub level: u32,
    /// Positions and FoV mask of the level's centroids.
    pub table: ProjectionTable,
    /// One entry per scale, in the order asked for.
    pub samples: Vec<ScaleSamples>,
}

impl LevelTables {
    /// `table` (of level `level`) with its sample positions at `scales`; use it again after a
    /// crop or calibration noise to refresh the samples.
    pub fn from_table(
        level: u32,
        table: ProjectionTable,
        scales: &[u32],
    ) -> Result<Self, LiftError> {
        let samples = scales
            .iter()
            .map(|&scale| {
                Ok(ScaleSamples {
                    scale,
                    feature_size: table.feature_size(scale)?,
                    positions: table.sample_positions(scale)?,
                })
            })
            .collect::<Result<_, LiftError>>()?;
        Ok(Self {
            level,
            table,
            samples,
        })
    }
}

/// Tables for levels `0..levels` of `grid` in `view`, each with its sample positions at
/// `scales` (usually [`FEATURE_SCALES`]).
pub fn for_levels<G: VoxelGrid>(
    grid: &G,
    levels: u32,
    view: &View,
    scales: &[u32],
) -> Result<Vec<LevelTables>, LiftError> {
    (0..levels)
        .map(|l| LevelTables::from_table(l, ProjectionTable::for_grid(grid, l, view)?, scales))
        .collect()
}
