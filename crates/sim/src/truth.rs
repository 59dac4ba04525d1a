//! The simulator's own answer: occupancy voxelised straight from the true surfaces, to check
//! what the ground-truth pipelines build from rendered data.
//!
//! Every surface (shapes and the ground) is sampled about `spacing` metres apart (each
//! sample standing for its share of the area); a sample counts when it is **visible** from
//! at least one of the given camera centres (the first hit along the ray from the camera
//! is the sample itself, within `1 cm + 0.2%` of the distance); a voxel is occupied when
//! the visible surface area inside it reaches `min_area`, and takes the class with the most
//! visible area (H3O ids).

use glam::{DAffine3, DVec3, Vec3};
use voxel::{CartesianGrid, EMPTY, LabelVolume};

use crate::geom::{Aabb, Ray};
use crate::parallel::par_chunks;
use crate::world::Snapshot;

/// How finely to sample the true surfaces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthConfig {
    /// Sample spacing, metres.
    pub spacing: f32,
    /// Least visible area (m^2) that makes a voxel occupied.
    pub min_area: f32,
}

impl Default for TruthConfig {
    /// 5 cm samples; 0.02 m^2 (an eighth of a 0.4 m voxel face).
    fn default() -> Self {
        Self {
            spacing: 0.05,
            min_area: 0.02,
        }
    }
}

/// The world box of the grid seen through `t_world_grid`.
fn grid_world_aabb(grid: &CartesianGrid, t_world_grid: &DAffine3) -> Aabb {
    let (lo, hi) = (
        grid.min(),
        grid.min() + grid.voxel_size() * DVec3::from_array(grid.dims().map(|n| n as f64)),
    );
    let mut b = Aabb::EMPTY;
    for k in 0..8 {
        let c = DVec3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        );
        let p = t_world_grid.transform_point3(c).as_vec3();
        b = b.union(Aabb { min: p, max: p });
    }
    b
}

/// The visible-surface occupancy of `snap` in `grid` (placed in the world by
/// `t_world_grid`), seen from the world points `cameras` (module docs).
pub fn visible_surface_volume(
    snap: &Snapshot,
    grid: &CartesianGrid,
    t_world_grid: &DAffine3,
    cameras: &[Vec3],
    cfg: &TruthConfig,
) -> LabelVolume {
    let region = grid_world_aabb(grid, t_world_grid);
    // (point, area, H3O id)
    let mut samples: Vec<(Vec3, f32, u8)> = Vec::new();
    let mut buf = Vec::new();
    for (shape, tag) in snap.shapes.iter().zip(&snap.tags) {
        let b = shape.aabb();
        if b.max.cmplt(region.min).any() || b.min.cmpgt(region.max).any() {
            continue;
        }
        buf.clear();
        shape.surface_samples(cfg.spacing, &mut buf);
        let id = tag.class.h3o_id();
        samples.extend(
            buf.iter()
                .filter(|(p, _)| p.cmpge(region.min).all() && p.cmple(region.max).all())
                .map(|&(p, a)| (p, a, id)),
        );
    }
    if region.min.z <= 0.0 && region.max.z >= 0.0 {
        let s = cfg.spacing;
        let (nx, ny) = (
            ((region.max.x - region.min.x) / s).ceil() as usize,
            ((region.max.y - region.min.y) / s).ceil() as usize,
        );
        for a in 0..nx {
            for b in 0..ny {
                let (x, y) = (
                    region.min.x + s * (a as f32 + 0.5),
                    region.min.y + s * (b as f32 + 0.5),
                );
                let id = snap.ground.class_at(f64::from(x), f64::from(y)).h3o_id();
                samples.push((Vec3::new(x, y, 0.0), s * s, id));
            }
        }
    }
    let t_grid_world = t_world_grid.inverse();
    // Voxel of each visible sample (usize::MAX when hidden or outside).
    let mut voxel_of = vec![usize::MAX; samples.len()];
    let visible = |p: Vec3| {
        cameras.iter().any(|&c| {
            let to = p - c;
            let d = to.length();
            if d < 0.05 {
                return true;
            }
            let ray = Ray {
                origin: c,
                dir: to / d,
            };
            let tol = 0.01 + 0.002 * d;
            snap.trace(&ray, d + tol).is_none_or(|h| h.t >= d - tol)
        })
    };
    par_chunks(&mut voxel_of, 1, |first, chunk| {
        for (k, out) in chunk.iter_mut().enumerate() {
            let (p, _, _) = samples[first + k];
            if let Some(ijk) = grid.index(t_grid_world.transform_point3(p.as_dvec3()))
                && visible(p)
            {
                *out = grid.linear(ijk);
            }
        }
    });
    let classes = voxel::H3O.len();
    let mut area = vec![0f32; grid.len() * classes];
    for ((_, a, id), &v) in samples.iter().zip(&voxel_of) {
        if v != usize::MAX {
            area[v * classes + usize::from(*id)] += a;
        }
    }
    let mut volume = LabelVolume::filled(grid.dims(), EMPTY);
    for (v, out) in volume.as_mut_slice().iter_mut().enumerate() {
        let h = &area[v * classes..(v + 1) * classes];
        if h.iter().sum::<f32>() >= cfg.min_area {
            let mut best = 0;
            for c in 1..classes {
                if h[c] > h[best] {
                    best = c;
                }
            }
            *out = best as u8;
        }
    }
    volume
}
