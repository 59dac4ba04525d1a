//! The H3O ground-truth pipeline (supplementary Sec. 5.2-5.5, defaults of Sec. 5.7).
//!
//! For each reference frame `tau` of a sequence:
//! 1. **Depth to points** (Eq. 11-12): pixel centre `(u, v) = (c + 0.5, r + 0.5)`,
//!    `theta = 2 pi u / W - pi`, `phi = pi v / H`, `p_c = r (sin phi cos theta,
//!    sin phi sin theta, cos phi)` in the camera frame (X forward, Y right, Z up). Pixels
//!    with no return (range 0, inf, or outside `depth_range`) and sky (class 0) are skipped.
//! 2. **Grid frame** (Eq. 13-14): `T_g<-w = (T_w<-c(tau) F_y)^-1`, `p_g = T_g<-w T_w<-c(t) p_c`.
//! 3. **Window** of `T` frames centred at `tau` (`tau - T/2 .. tau + T - T/2 - 1`), clipped
//!    at the sequence ends.
//! 4. **OBB transport** (Eq. 15): a point of a dynamic class (car, truck, bus, two-wheeler,
//!    person) inside the scaled OBB `|T_box(t)^-1 p_w| <= e s + m` of an actor at its frame
//!    `t` (an actor of its own class first) moves with that actor:
//!    `p_w' = T_box(tau) T_box(t)^-1 p_w`; a dynamic point in no box is kept only from the
//!    reference frame itself (the paper's "remove dynamic points from non-reference frames"
//!    fall-back); static classes follow Eq. 14.
//! 5. **Majority with minimum support** (Eq. 16-18): `tau_min = max(N_min, ceil(rho_min
//!    V_vox))`, `N_min = 4`; voxels below it are empty.
//! 6. **OBB painting** (Eq. 19, mode *keep*): every actor box of frame `tau` is filled with
//!    its class where the voxel is empty; actors that do not move over the window (parked
//!    vehicles, the paper's "environment objects") with a tighter ROI.
//! 7. **Noise removal**: singletons, then 6-connected components below `min_component`.
//!
//! Both resolutions (the native grid of `sequence_meta.json` and the same bounds at half the
//! voxel size) come from the same points.

use std::path::{Path, PathBuf};

use glam::{Affine3A, DAffine3, DVec3, Vec3};
use ocam::Equirect;
use voxel::gt::{
    Obb, PaintMode, VoteAccumulator, min_support, paint_obb, remove_singletons,
    remove_small_components,
};
use voxel::{CartesianGrid, EMPTY, LabelVolume, npy};

use crate::class::Taxonomy;
use crate::dataset::{self, DatasetError, FrameTruth, SequenceMeta, Staged, err, frame_name};
use crate::parallel::{par_chunks, par_frames};
use crate::pcd::{self, PcdEncoding};
use crate::world::flip_y;

/// Which resolutions to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Resolution {
    /// The native grid (64 x 64 x 8 at 0.4 m): `occupancy_gt/`.
    Native,
    /// Half the voxel size (128 x 128 x 16 at 0.2 m): `occupancy_gt_NXxNYxNZ/`.
    Fine,
    /// Both.
    Both,
}

/// Settings of the H3O pipeline (defaults: supplementary Sec. 5.7).
#[derive(Clone, Debug, PartialEq)]
pub struct H3oGtConfig {
    /// Window `T` in frames (centred at the reference frame).
    pub window: usize,
    /// Resolutions to build.
    pub resolution: Resolution,
    /// `N_min` of Eq. 18.
    pub n_min: usize,
    /// Optional density floor `rho_min` of Eq. 18, points / m^3.
    pub rho_min: Option<f64>,
    /// Valid ranges `(min, max)`, metres; others are "too near / too far" (Sec. 5.2).
    pub depth_range: [f32; 2],
    /// OBB transport of dynamic actors (Eq. 15); off = plain Eq. 14 for every point.
    pub transport: bool,
    /// Transport ROI scale `s` and margin `m` (Eq. 15).
    pub transport_roi: (f64, DVec3),
    /// OBB painting (Eq. 19).
    pub paint: bool,
    /// Paint ROI of moving actors.
    pub paint_roi: (f64, DVec3),
    /// Paint ROI of actors that stand still over the window (tighter).
    pub static_paint_roi: (f64, DVec3),
    /// Smallest 6-connected component kept, voxels.
    pub min_component: usize,
    /// Coloured voxel-centre PCDs of the native volume (`occupancy_pcd/`).
    pub pcd: Option<PcdEncoding>,
    /// Appended to the output folder names (e.g. `_t1` for a degraded copy).
    pub tag: String,
}

impl Default for H3oGtConfig {
    fn default() -> Self {
        Self {
            window: 50,
            resolution: Resolution::Both,
            n_min: 4,
            rho_min: None,
            depth_range: [0.1, 200.0],
            transport: true,
            transport_roi: (1.2, DVec3::splat(0.2)),
            paint: true,
            paint_roi: (1.0, DVec3::ZERO),
            static_paint_roi: (0.9, DVec3::ZERO),
            min_component: 3,
            pcd: None,
            tag: String::new(),
        }
    }
}

/// A point with its H3O label, f32 coordinates in the frame its owner says.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// Position.
    pub p: Vec3,
    /// H3O class id.
    pub label: u8,
}

/// One frame, decoded and back-projected.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedFrame {
    /// Its `ground_truth/*.json`.
    pub truth: FrameTruth,
    /// Static-class points, camera frame (Eq. 12).
    pub statics: Vec<Point>,
    /// Dynamic-class points inside an actor's transport ROI: box-frame coordinates and the
    /// actor id.
    pub boxed: Vec<(Point, u32)>,
    /// Dynamic-class points in no box, camera frame.
    pub loose: Vec<Point>,
}

/// A sequence loaded for the pipeline.
#[derive(Clone, Debug)]
pub struct H3oSequence {
    /// The folder.
    pub dir: PathBuf,
    /// Its `sequence_meta.json`.
    pub meta: SequenceMeta,
    /// All frames.
    pub frames: Vec<LoadedFrame>,
}

/// The window of reference frame `tau`: `T` frames centred at `tau`, clipped to `0..n`.
pub fn window(tau: usize, t: usize, n: usize) -> std::ops::Range<usize> {
    let t = t.max(1);
    let lo = tau.saturating_sub(t / 2);
    let hi = tau.saturating_add(t - t / 2).min(n);
    lo..hi
}

/// `T_g<-w` of Eq. 13 for a frame: `(T_w<-c F_y)^-1`.
pub fn grid_from_world(truth: &FrameTruth) -> DAffine3 {
    (truth.t_world_cam * flip_y()).inverse()
}

fn f32_affine(a: &DAffine3) -> Affine3A {
    Affine3A::from_mat3_translation(a.matrix3.as_mat3(), a.translation.as_vec3())
}

/// Loads one sequence: checks every file, back-projects every frame (Eq. 11-12) and sorts
/// the dynamic points into actor boxes (Eq. 15). Nothing is written.
pub fn load_sequence(dir: &Path, cfg: &H3oGtConfig) -> Result<H3oSequence, DatasetError> {
    let meta = SequenceMeta::load(dir)?;
    let [w, h] = meta.image_size;
    let meta_path = dir.join("sequence_meta.json");
    if u64::from(w) * u64::from(h) > 1 << 28 {
        return Err(err(&meta_path, format!("image_size {w}x{h} is too large")));
    }
    let er = Equirect::new(
        w,
        h,
        [-core::f64::consts::PI, core::f64::consts::PI],
        meta.elevation,
    )
    .map_err(|e| err(&meta_path, format!("bad image geometry: {e}")))?;
    // Camera-frame (Eq. 11-12: Y right) unit ray of every pixel centre.
    let rays: Vec<Vec3> = (0..h)
        .flat_map(|r| (0..w).map(move |c| (c, r)))
        .map(|(c, r)| {
            let d = er.direction(Equirect::pixel_centre(c, r));
            DVec3::new(d.x, -d.y, d.z).as_vec3()
        })
        .collect();
    let n = meta.frames;
    let truths: Vec<FrameTruth> = (0..n)
        .map(|i| FrameTruth::load(&dir.join("ground_truth").join(frame_name(i, "json"))))
        .collect::<Result<_, _>>()?;
    // How far any point could still matter: the farthest grid corner plus the camera travel
    // within the windows that use the frame.
    let grid_reach = meta.grid.min().abs().max(meta.grid.max().abs()).length() + 1.0;
    let centres: Vec<DVec3> = truths.iter().map(|t| t.t_world_cam.translation).collect();
    let mut frames: Vec<Option<Result<LoadedFrame, DatasetError>>> = (0..n).map(|_| None).collect();
    par_chunks(&mut frames, 1, |first, chunk| {
        for (k, slot) in chunk.iter_mut().enumerate() {
            let i = first + k;
            let travel = window(i, cfg.window.saturating_mul(2).saturating_add(1), n)
                .map(|j| (centres[j] - centres[i]).length())
                .fold(0.0, f64::max);
            *slot = Some(load_frame(
                dir,
                i,
                &meta,
                &rays,
                &truths[i],
                cfg,
                (grid_reach + travel) as f32,
            ));
        }
    });
    let frames = frames
        .into_iter()
        .map(|f| f.unwrap_or_else(|| Err(err(dir, "frame not loaded"))))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(H3oSequence {
        dir: dir.to_path_buf(),
        meta,
        frames,
    })
}

fn load_frame(
    dir: &Path,
    i: usize,
    meta: &SequenceMeta,
    rays: &[Vec3],
    truth: &FrameTruth,
    cfg: &H3oGtConfig,
    reach: f32,
) -> Result<LoadedFrame, DatasetError> {
    let [w, h] = meta.image_size;
    let depth_path = dir.join("depth").join(frame_name(i, "npy"));
    let depth = dataset::read_f32_map(&depth_path, w, h)?;
    let labels = dataset::read_png_labels(
        &dir.join("semantic").join(frame_name(i, "png")),
        w,
        h,
        (voxel::H3O.len() - 1) as u8,
    )?;
    if let Some(bad) = depth.iter().find(|d| d.is_nan() || **d < 0.0) {
        return Err(err(
            &depth_path,
            format!("range {bad} is not a distance (use 0 or inf for no return)"),
        ));
    }
    let boxes: Vec<(Obb, f64, u8, u32)> = truth
        .actors
        .iter()
        .map(|a| {
            let obb = Obb {
                pose: a.t_world_box,
                half_extent: a.extent,
            };
            let reach = (a.extent * cfg.transport_roi.0 + cfg.transport_roi.1).length();
            (obb, reach, a.class, a.id)
        })
        .collect();
    let cam = truth.t_world_cam;
    let [near, far] = cfg.depth_range;
    let far = far.min(reach);
    let mut frame = LoadedFrame {
        truth: truth.clone(),
        statics: Vec::new(),
        boxed: Vec::new(),
        loose: Vec::new(),
    };
    for ((&r, &label), &ray) in depth.iter().zip(&labels).zip(rays) {
        if label == 0 || !(r > near && r < far) {
            continue;
        }
        let point = Point { p: ray * r, label };
        if !Taxonomy::H3o.is_dynamic(label) {
            frame.statics.push(point);
            continue;
        }
        let pw = cam.transform_point3(point.p.as_dvec3());
        let (s, m) = cfg.transport_roi;
        let inside = |b: &&(Obb, f64, u8, u32)| {
            (pw - b.0.pose.translation).length() <= b.1 && b.0.contains_scaled(pw, s, m)
        };
        let owner = boxes
            .iter()
            .filter(|b| b.2 == label)
            .find(inside)
            .or_else(|| boxes.iter().find(inside));
        match owner {
            Some((obb, _, _, id)) => frame.boxed.push((
                Point {
                    p: obb.pose.inverse().transform_point3(pw).as_vec3(),
                    label,
                },
                *id,
            )),
            None => frame.loose.push(point),
        }
    }
    Ok(frame)
}

/// The grids of `resolution` over the native grid `native`, with their output folder names.
pub fn grids(
    native: &CartesianGrid,
    resolution: Resolution,
    tag: &str,
) -> Result<Vec<(CartesianGrid, String)>, String> {
    let mut out = Vec::new();
    if resolution != Resolution::Fine {
        out.push((*native, format!("occupancy_gt{tag}")));
    }
    if resolution != Resolution::Native {
        let fine = CartesianGrid::new(native.min(), native.max(), native.voxel_size() / 2.0)
            .map_err(|e| e.to_string())?;
        let [a, b, c] = fine.dims();
        out.push((fine, format!("occupancy_gt_{a}x{b}x{c}{tag}")));
    }
    Ok(out)
}

/// The ground-truth volumes of reference frame `tau` on each grid (steps 2-7 of the module
/// docs).
pub fn reference_volumes(
    seq: &H3oSequence,
    tau: usize,
    grids: &[CartesianGrid],
    cfg: &H3oGtConfig,
) -> Result<Vec<LabelVolume>, DatasetError> {
    let n_classes = Taxonomy::H3o.n_classes();
    let bad = |e: voxel::gt::GtError| err(&seq.dir, format!("frame {tau}: {e}"));
    let mut votes: Vec<VoteAccumulator> = grids
        .iter()
        .map(|g| VoteAccumulator::new(*g, n_classes))
        .collect::<Result<_, _>>()
        .map_err(bad)?;
    let reference = &seq.frames[tau].truth;
    let g_from_w = grid_from_world(reference);
    let g_from_w32 = f32_affine(&g_from_w);
    let actor_now: std::collections::HashMap<u32, &dataset::ActorBox> =
        reference.actors.iter().map(|a| (a.id, a)).collect();
    let span = window(tau, cfg.window, seq.frames.len());
    let mut add = |p: Vec3, label: u8| -> Result<(), voxel::gt::GtError> {
        let p = p.as_dvec3();
        for v in votes.iter_mut() {
            v.add(p, label)?;
        }
        Ok(())
    };
    for t in span.clone() {
        let frame = &seq.frames[t];
        let m = f32_affine(&(g_from_w * frame.truth.t_world_cam));
        for pt in &frame.statics {
            add(m.transform_point3(pt.p), pt.label).map_err(bad)?;
        }
        if !cfg.transport {
            let cam_from_world = frame.truth.t_world_cam.inverse();
            for (pt, id) in &frame.boxed {
                let Some(a) = frame.truth.actors.iter().find(|a| a.id == *id) else {
                    continue;
                };
                let pw = a.t_world_box.transform_point3(pt.p.as_dvec3());
                let pc = cam_from_world.transform_point3(pw).as_vec3();
                add(m.transform_point3(pc), pt.label).map_err(bad)?;
            }
            for pt in &frame.loose {
                add(m.transform_point3(pt.p), pt.label).map_err(bad)?;
            }
            continue;
        }
        let mut last: Option<(u32, Affine3A)> = None;
        for (pt, id) in &frame.boxed {
            let to_grid = match last {
                Some((k, a)) if k == *id => a,
                _ => {
                    let Some(a) = actor_now.get(id) else {
                        continue;
                    };
                    let a = g_from_w32 * f32_affine(&a.t_world_box);
                    last = Some((*id, a));
                    a
                }
            };
            add(to_grid.transform_point3(pt.p), pt.label).map_err(bad)?;
        }
        if t == tau {
            for pt in &frame.loose {
                add(m.transform_point3(pt.p), pt.label).map_err(bad)?;
            }
        }
    }
    let mut out = Vec::with_capacity(grids.len());
    for (grid, votes) in grids.iter().zip(&votes) {
        let tau_min = min_support(cfg.n_min, cfg.rho_min, grid.voxel_volume());
        let mut volume = votes.majority(tau_min, EMPTY);
        if cfg.paint {
            for a in &reference.actors {
                let still = span.clone().all(|t| {
                    seq.frames[t]
                        .truth
                        .actors
                        .iter()
                        .find(|b| b.id == a.id)
                        .is_none_or(|b| {
                            (b.t_world_box.translation - a.t_world_box.translation).length() < 1e-6
                                && b.t_world_box
                                    .matrix3
                                    .abs_diff_eq(a.t_world_box.matrix3, 1e-9)
                        })
                });
                let (s, m) = if still {
                    cfg.static_paint_roi
                } else {
                    cfg.paint_roi
                };
                let obb = Obb {
                    pose: g_from_w * a.t_world_box,
                    half_extent: a.extent,
                };
                paint_obb(&mut volume, grid, &obb, s, m, a.class, PaintMode::Keep).map_err(bad)?;
            }
        }
        remove_singletons(&mut volume, EMPTY);
        remove_small_components(&mut volume, cfg.min_component, EMPTY);
        out.push(volume);
    }
    Ok(out)
}

/// Coloured voxel centres (H3O palette) of the occupied voxels of `volume`.
pub fn voxel_centres_pcd(
    volume: &LabelVolume,
    grid: &CartesianGrid,
    encoding: PcdEncoding,
) -> Vec<u8> {
    let pts: Vec<([f32; 3], [u8; 3])> = volume
        .as_slice()
        .iter()
        .enumerate()
        .filter(|&(_, &l)| l != EMPTY && usize::from(l) < voxel::H3O.len())
        .map(|(n, &l)| {
            (
                grid.centroid(grid.unlinear(n)).as_vec3().to_array(),
                voxel::H3O.palette[usize::from(l)],
            )
        })
        .collect();
    pcd::write_xyzrgb(&pts, encoding)
}

/// Runs the pipeline over one sequence folder and stages `occupancy_gt*/%06d.npy` (and the
/// PCDs) for it in `out` (they land when the caller commits `out`); `progress` is called once
/// per reference frame (from worker threads). Every input is read and checked before the
/// first output is staged.
pub fn run_sequence(
    dir: &Path,
    cfg: &H3oGtConfig,
    progress: &(dyn Fn() + Sync),
    out: &Staged,
) -> Result<usize, DatasetError> {
    let seq = load_sequence(dir, cfg)?;
    let named = grids(&seq.meta.grid, cfg.resolution, &cfg.tag)
        .map_err(|e| err(&dir.join("sequence_meta.json"), e))?;
    let only: Vec<CartesianGrid> = named.iter().map(|g| g.0).collect();
    let n = seq.frames.len();
    par_frames(
        n,
        |tau| {
            reference_volumes(&seq, tau, &only, cfg).and_then(|volumes| {
                for ((grid, name), volume) in named.iter().zip(&volumes) {
                    dataset::write_file(
                        out,
                        &dir.join(name).join(frame_name(tau, "npy")),
                        &npy::write_label_volume(volume),
                    )?;
                    if let (Some(enc), true) = (
                        cfg.pcd,
                        name.starts_with("occupancy_gt") && *grid == seq.meta.grid,
                    ) {
                        let pcd_dir = format!("occupancy_pcd{}", cfg.tag);
                        dataset::write_file(
                            out,
                            &dir.join(pcd_dir).join(frame_name(tau, "pcd")),
                            &voxel_centres_pcd(volume, grid, enc),
                        )?;
                    }
                }
                Ok(())
            })
        },
        progress,
    )
    .map(|done| done.len())
}
