//! The projection tables of one camera set-up: for every view, grid, level and scale the
//! index-space sample positions of the voxel centroids, the FoV masks, and the cross-grid
//! index `J` per level; and the safetensors file of `docs/network.md` section 4 that hands
//! them to the PyTorch reference (the geometry lives in Rust only).
//!
//! Sample position of centroid `p` at scale `s`: `P = uv(p) / s - 0.5` (index space,
//! `grid_sample(align_corners=False)`), `uv` the view's continuous projection
//! ([`lift::ProjectionTable`]). Conventions: the crate docs'.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use glam::DAffine3;
use lift::{ErView, LevelTables, RawView, View};
use ocam::OcamModel;
use voxel::CrossIndex;

use crate::config::{GridName, ModelConfig, ViewName};
use crate::error::{Error, Result};

/// The raw camera of a set-up: its calibration and an optional annulus `[r_inner, r_outer]`
/// (sensor-radius pixels) outside which the image is black (a PAL).
#[derive(Clone, Debug, PartialEq)]
pub struct RawCamera {
    /// The OCam/Taylor model (`calib_results.txt`).
    pub model: OcamModel,
    /// The annulus, if any.
    pub annulus: Option<[f64; 2]>,
}

impl RawCamera {
    /// The camera seen through its image resized to `width x height`
    /// ([`OcamModel::resized`]; the annulus radii scale with the columns). The same camera
    /// when the size is already that.
    pub fn resized(&self, width: u32, height: u32) -> Result<Self> {
        if (self.model.width(), self.model.height()) == (width, height) {
            return Ok(self.clone());
        }
        let sc = f64::from(width) / f64::from(self.model.width());
        Ok(Self {
            model: self
                .model
                .resized(width, height)
                .map_err(|e| Error::Tables {
                    problem: format!("cannot resize the calibration: {e}"),
                })?,
            annulus: self.annulus.map(|a| a.map(|r| r * sc)),
        })
    }
}

/// The tables of one view.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewTables {
    /// Which view.
    pub view: ViewName,
    /// Whether its columns wrap (a full-turn ER panorama).
    pub wrap: bool,
    /// Feature-map size `[h, w]` of each entry of the config's `scales`.
    pub feature_sizes: Vec<[u32; 2]>,
    /// Per lifted grid, levels `0..3` (each with its sample positions at every scale).
    pub grids: Vec<(GridName, Vec<LevelTables>)>,
}

/// Everything the network samples with, built once per camera set-up.
#[derive(Clone, Debug, PartialEq)]
pub struct Tables {
    /// One entry per lifted view (config order: `er`, then `raw`).
    pub views: Vec<ViewTables>,
    /// `[X, Y, Z]` of the Cartesian levels.
    pub cart_dims: Vec<[usize; 3]>,
    /// `[N_rho, N_phi, N_z]` of the polar levels (empty when no polar grid is lifted).
    pub polar_dims: Vec<[usize; 3]>,
    /// `J_l`, Cartesian voxel -> polar voxel, per level (empty when no polar grid is lifted).
    pub cross: Vec<CrossIndex>,
}

impl Tables {
    /// Builds the tables of `config` for its views: the ER view (its azimuth and elevation
    /// bands; a full turn wraps), the raw camera (`raw`, posed by the config's
    /// `raw_mount`, needed for the raw / dual projections; a calibration of another image
    /// size is resized to the config's raw size, as the image is); for each lifted grid the tables of levels `0..3` at the config's scales; and
    /// `J` per level when a polar grid is lifted.
    pub fn build(config: &ModelConfig, raw: Option<&RawCamera>) -> Result<Self> {
        let fail = |problem: String| Error::Tables { problem };
        let cart = config.cartesian_grid()?;
        let levels = config.grid.levels;
        let polar = match config.grids().contains(&GridName::Polar) {
            true => Some(config.polar_grid()?),
            false => None,
        };
        let mut views = Vec::new();
        for v in config.views() {
            let view: View = match v {
                ViewName::Er => ErView::new(config.er.equirect()?).into(),
                ViewName::Raw => {
                    let cam = raw.ok_or_else(|| {
                        fail(format!(
                            "projection `{}` needs the raw camera's calibration",
                            if config.views().len() == 2 {
                                "dual"
                            } else {
                                "raw"
                            }
                        ))
                    })?;
                    let [w, h] = config.image_size(ViewName::Raw).unwrap_or([0, 0]);
                    let cam = cam
                        .resized(w, h)
                        .map_err(|e| fail(format!("raw camera: {e}")))?;
                    let pose = DAffine3::from_mat3(config.raw_mount.rotation());
                    RawView::new(cam.model, pose, cam.annulus)
                        .map_err(|e| fail(format!("raw view: {e}")))?
                        .into()
                }
            };
            let mut grids = Vec::new();
            for g in config.grids() {
                let t = match (g, &polar) {
                    (GridName::Polar, Some(p)) => {
                        lift::for_levels(p, levels, &view, &config.scales)
                    }
                    _ => lift::for_levels(&cart, levels, &view, &config.scales),
                }
                .map_err(|e| fail(format!("{} view, {} grid: {e}", v.as_str(), g.as_str())))?;
                grids.push((g, t));
            }
            let feature_sizes = grids[0].1[0]
                .samples
                .iter()
                .map(|s| s.feature_size)
                .collect();
            views.push(ViewTables {
                view: v,
                wrap: view.wraps(),
                feature_sizes,
                grids,
            });
        }
        let level_dims = |f: &dyn Fn(u32) -> core::result::Result<[usize; 3], voxel::GridError>| {
            (0..levels)
                .map(|l| f(l).map_err(|e| fail(format!("level {l}: {e}"))))
                .collect::<Result<Vec<_>>>()
        };
        let cart_dims = level_dims(&|l| cart.level(l).map(|g| g.dims()))?;
        let (polar_dims, cross) = match &polar {
            Some(p) => (
                level_dims(&|l| p.level(l).map(|g| g.dims()))?,
                p.cross_indices(&cart, levels)
                    .map_err(|e| fail(format!("cross-grid index: {e}")))?,
            ),
            None => (Vec::new(), Vec::new()),
        };
        Ok(Self {
            views,
            cart_dims,
            polar_dims,
            cross,
        })
    }

    /// The tables of `view`, if it is lifted.
    pub fn view(&self, view: ViewName) -> Option<&ViewTables> {
        self.views.iter().find(|t| t.view == view)
    }

    /// Level `level` of `grid` in `view`, if lifted.
    pub fn level(&self, view: ViewName, grid: GridName, level: usize) -> Option<&LevelTables> {
        self.view(view)?
            .grids
            .iter()
            .find(|(g, _)| *g == grid)?
            .1
            .get(level)
    }

    /// `[X, Y, Z]` of level `level` of `grid`.
    pub fn dims(&self, grid: GridName, level: usize) -> Option<[usize; 3]> {
        match grid {
            GridName::Cart => self.cart_dims.get(level).copied(),
            GridName::Polar => self.polar_dims.get(level).copied(),
        }
    }

    /// The tables file of `docs/network.md` section 4 as bytes: tensors
    /// `{v}.{g}.{l}.{i}.positions` f32 `[N, 2]`, `{v}.{g}.{l}.mask` u8 `[N]`, `j.{l}` i32
    /// `[N_cart]` (-1 = outside the polar grid); metadata `wrap.{v}`, `dims.{g}.{l}`
    /// (`X,Y,Z`), `feature_size.{v}.{i}` (`h,w`).
    pub fn to_safetensors(&self) -> Result<Vec<u8>> {
        let mut tensors: Vec<(String, Owned)> = Vec::new();
        let mut meta = HashMap::new();
        let join = |d: &[usize]| {
            d.iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(",")
        };
        for vt in &self.views {
            let v = vt.view.as_str();
            meta.insert(format!("wrap.{v}"), vt.wrap.to_string());
            for (i, [h, w]) in vt.feature_sizes.iter().enumerate() {
                meta.insert(format!("feature_size.{v}.{i}"), format!("{h},{w}"));
            }
            for (g, levels) in &vt.grids {
                let g = g.as_str();
                for lt in levels {
                    let l = lt.level;
                    let n = lt.table.len();
                    for (i, s) in lt.samples.iter().enumerate() {
                        let bytes = s
                            .positions
                            .iter()
                            .flat_map(|p| p.iter().flat_map(|c| c.to_le_bytes()))
                            .collect();
                        tensors.push((
                            format!("{v}.{g}.{l}.{i}.positions"),
                            Owned::new(safetensors::Dtype::F32, vec![n, 2], bytes),
                        ));
                    }
                    let mask = lt.table.mask().iter().map(|&m| u8::from(m)).collect();
                    tensors.push((
                        format!("{v}.{g}.{l}.mask"),
                        Owned::new(safetensors::Dtype::U8, vec![n], mask),
                    ));
                }
            }
        }
        for (l, d) in self.cart_dims.iter().enumerate() {
            meta.insert(format!("dims.cart.{l}"), join(d));
        }
        for (l, d) in self.polar_dims.iter().enumerate() {
            meta.insert(format!("dims.polar.{l}"), join(d));
        }
        for (l, j) in self.cross.iter().enumerate() {
            let bytes = j
                .as_slice()
                .iter()
                .flat_map(|&p| {
                    let v = if p == CrossIndex::NONE { -1 } else { p as i32 };
                    v.to_le_bytes()
                })
                .collect();
            tensors.push((
                format!("j.{l}"),
                Owned::new(safetensors::Dtype::I32, vec![j.as_slice().len()], bytes),
            ));
        }
        safetensors::serialize(tensors, Some(meta)).map_err(|e| Error::Tables {
            problem: format!("cannot serialise the tables: {e}"),
        })
    }

    /// Writes [`Tables::to_safetensors`] to `path` atomically (a temporary file in the same
    /// folder, then a rename: `path` is the old file or the complete new one).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let bytes = self.to_safetensors()?;
        staging::write_atomic(path, &bytes).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            action: "write",
            source,
        })
    }
}

/// An owned tensor for the safetensors writer.
pub(crate) struct Owned {
    dtype: safetensors::Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl Owned {
    /// A tensor of `dtype` and `shape` holding `bytes` (little endian, row-major).
    pub(crate) fn new(dtype: safetensors::Dtype, shape: Vec<usize>, bytes: Vec<u8>) -> Self {
        Self {
            dtype,
            shape,
            bytes,
        }
    }
}

impl safetensors::View for Owned {
    fn dtype(&self) -> safetensors::Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}
