//! The QuadOcc ground-truth pipeline (supplementary Sec. 4.3-4.6).
//!
//! For each current frame `t` of a sequence:
//! 1. **Label transfer** (Eq. 3): a LiDAR point `p_L` goes to the camera by `T_cam<-lidar`,
//!    through the PAL model (`world2cam`, inside the annulus) to a raw pixel, back to its
//!    ray (`cam2world`) and into the ER unwrap where `S_t` and `Q_t` live:
//!    `l(p) = S_t(u)`, `w(p) = Q_t(u)`; points outside the lens band or on label 0 keep no
//!    label (they still carve free space).
//! 2. **Semantic-guided dynamic mapping** (Sec. 4.4): vehicle and pedestrian points are used
//!    from the current frame only (the synthetic data carries no tubes); static classes from
//!    the whole window `[t - n, t + n]`.
//! 3. **Temporal transport** (Eq. 5): `P_cur = T_cur<-tau P_tau`,
//!    `T_cur<-tau = T_world<-grid(t)^-1 T_world<-grid(tau)`.
//! 4. **Weighted vote per frame** (Eq. 4) in the current grid, each voxel's winner
//!    de-voxelised to its centroid, then **temporal majority** (Eq. 6, one vote per frame and
//!    voxel, re-voxelised) giving `V_agg`.
//! 5. **Free space**: voxels a LiDAR ray crossed before its hit and that no point voted for
//!    become empty (0); everything without any observation stays `U = 255`.
//! 6. **Gated mode filter** (Eq. 7-9, `k = 5`, ties kept, nearest-neighbour fallback
//!    `r_max = 5`, constant-`U` border) only where nothing was observed (`M_q`, Eq. 7, taken
//!    over class votes and free-space observations), giving `V_ref`.
//! 7. **Review flags** (Sec. 4.8): voxels of the current frame with `conf < conf_threshold`
//!    (Eq. 4) or a temporal agreement (frames voting the winner / frames voting) below
//!    `agreement_threshold`.

use std::path::{Path, PathBuf};

use glam::{DAffine3, DMat3, DVec3, Vec3};
use ocam::{Equirect, OcamModel};
use serde_json::json;
use voxel::gt::{
    Frame, LabelledPoint, ModeFilter, WeightedPoint, temporal_aggregate, weighted_vote,
};
use voxel::{CartesianGrid, EMPTY, LabelVolume, UNKNOWN, npy};

use crate::class::Taxonomy;
use crate::dataset::{self, DatasetError, SequenceMeta, Staged, err, frame_name};
use crate::parallel::par_frames;
use crate::pcd;
use crate::render::er_pixel_index;

/// Settings of the QuadOcc pipeline.
#[derive(Clone, Debug, PartialEq)]
pub struct QuadOccGtConfig {
    /// `n` of the window `[t - n, t + n]`.
    pub half_window: usize,
    /// Eq. 4 confidence below which a voxel is flagged.
    pub conf_threshold: f32,
    /// Temporal agreement below which a voxel is flagged.
    pub agreement_threshold: f32,
    /// Free-space carving along the LiDAR rays.
    pub carve: bool,
    /// The gated mode filter (Eq. 7-9).
    pub mode_filter: ModeFilter,
    /// Label written for voxels still unobserved after the filter: `U = 255` for ground
    /// truth (ignored by the metrics), 0 for a prediction-style copy.
    pub unknown_label: u8,
    /// Appended to the output folder names.
    pub tag: String,
}

impl Default for QuadOccGtConfig {
    fn default() -> Self {
        Self {
            half_window: 5,
            conf_threshold: 0.6,
            agreement_threshold: 0.6,
            carve: true,
            mode_filter: ModeFilter::default(),
            unknown_label: UNKNOWN,
            tag: String::new(),
        }
    }
}

/// The sensor geometry of a QuadOcc sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    /// The PAL (`calib_results.txt`).
    pub model: OcamModel,
    /// Annulus radii `[inner, outer]`, pixels.
    pub annulus: [f64; 2],
    /// `T_cam<-lidar` (OCam toolbox camera frame).
    pub t_cam_lidar: DAffine3,
    /// `R_grid<-cam`: toolbox camera frame to the body/grid frame.
    pub r_grid_cam: DMat3,
    /// The ER unwrap that holds `S_t` and `Q_t`.
    pub er: Equirect,
}

impl Rig {
    /// Eq. 3 for one LiDAR point: `(S_t(u), Q_t(u))` at the ER pixel `u` of the point seen
    /// through the PAL, `None` outside the lens band / annulus or on label 0.
    pub fn transfer(
        &self,
        p_lidar: DVec3,
        semantic: &[u8],
        confidence: &[f32],
    ) -> Option<(u8, f32)> {
        let p_cam = self.t_cam_lidar.transform_point3(p_lidar);
        let dir = self.r_grid_cam * p_cam;
        let el = dir.z.atan2(dir.x.hypot(dir.y));
        let [lo, hi] = self.er.elevation_range();
        if !(lo..=hi).contains(&el) {
            return None;
        }
        let [row, col] = self.model.world2cam(p_cam);
        let rho = self.model.sensor_radius(row, col);
        if !(self.annulus[0]..=self.annulus[1]).contains(&rho) {
            return None;
        }
        let ray = self.r_grid_cam * self.model.cam2world(row, col);
        let (c, r) = er_pixel_index(&self.er, ray)?;
        let n = r * self.er.width() as usize + c;
        let label = *semantic.get(n)?;
        (label != 0).then(|| (label, confidence.get(n).copied().unwrap_or(0.0)))
    }

    /// The LiDAR origin in the grid frame.
    pub fn lidar_origin(&self) -> DVec3 {
        self.r_grid_cam * self.t_cam_lidar.translation
    }

    /// A LiDAR point in the grid frame.
    pub fn to_grid(&self, p_lidar: DVec3) -> DVec3 {
        self.r_grid_cam * self.t_cam_lidar.transform_point3(p_lidar)
    }
}

/// One frame after label transfer, in its own grid frame.
#[derive(Clone, Debug, PartialEq)]
pub struct QuadOccFrame {
    /// Every LiDAR return, grid frame.
    pub returns: Vec<Vec3>,
    /// The labelled ones: point (grid frame), label, weight.
    pub labelled: Vec<(Vec3, u8, f32)>,
}

/// A loaded QuadOcc sequence.
#[derive(Clone, Debug)]
pub struct QuadOccSequence {
    /// The folder.
    pub dir: PathBuf,
    /// Its `sequence_meta.json`.
    pub meta: SequenceMeta,
    /// The sensors.
    pub rig: Rig,
    /// `T_world<-grid` per frame.
    pub poses: Vec<DAffine3>,
    /// The frames.
    pub frames: Vec<QuadOccFrame>,
}

fn json_pair(v: &serde_json::Value, path: &Path, what: &str) -> Result<[f64; 2], DatasetError> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 2)
        .ok_or_else(|| err(path, format!("{what} must be [a, b]")))?;
    let num = |x: &serde_json::Value| {
        x.as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| err(path, format!("{what} must hold finite numbers")))
    };
    Ok([num(&a[0])?, num(&a[1])?])
}

/// Reads the rig of a sequence folder: `calib_results.txt`, `lidar_to_camera.json` and the
/// unwrap geometry of `sequence_meta.json`.
pub fn load_rig(dir: &Path, meta: &SequenceMeta) -> Result<Rig, DatasetError> {
    let calib = dir.join("calib_results.txt");
    let model = OcamModel::load(&calib).map_err(|e| err(&calib, e.source_message()))?;
    let meta_path = dir.join("sequence_meta.json");
    let annulus = json_pair(&meta.json["annulus_px"], &meta_path, "annulus_px")?;
    let ext_path = dir.join("lidar_to_camera.json");
    let (t_cam_lidar, r_grid_cam) =
        parse_extrinsics(&dataset::read_text_file(&ext_path)?, &ext_path)?;
    let [w, h] = meta.image_size;
    let er = Equirect::panorama(w, h, meta.elevation)
        .map_err(|e| err(&meta_path, format!("bad unwrap geometry: {e}")))?;
    Ok(Rig {
        model,
        annulus,
        t_cam_lidar,
        r_grid_cam,
        er,
    })
}

/// Parses the bytes of a `lidar_to_camera.json`: `T_cam_lidar` (LiDAR to the OCam camera
/// frame) and the rotation of `T_grid_cam` (camera to grid frame), both checked rigid; errors
/// name `path`.
pub fn parse_extrinsics(bytes: &[u8], path: &Path) -> Result<(DAffine3, DMat3), DatasetError> {
    let v: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| err(path, format!("not valid JSON: {e}")))?;
    let rigid =
        |what: &str| dataset::rigid_of(dataset::parse_mat4(&v[what], path, what)?, path, what);
    Ok((rigid("T_cam_lidar")?, rigid("T_grid_cam")?.matrix3))
}

trait SourceMessage {
    fn source_message(&self) -> String;
}

impl SourceMessage for ocam::LoadError {
    fn source_message(&self) -> String {
        match &self.source {
            ocam::LoadErrorSource::Io(e) => e.to_string(),
            ocam::LoadErrorSource::Parse(e) => e.to_string(),
        }
    }
}

/// Loads and label-transfers every frame of a sequence folder (nothing is written).
pub fn load_sequence(dir: &Path) -> Result<QuadOccSequence, DatasetError> {
    let meta = SequenceMeta::load(dir)?;
    let rig = load_rig(dir, &meta)?;
    let poses = dataset::read_poses(&dir.join("poses.txt"), meta.frames)?;
    let [w, h] = meta.image_size;
    let n = meta.frames;
    let max_id = Taxonomy::QuadOcc.n_classes() as u8;
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let sem = dataset::read_png_labels(
            &dir.join("semantic").join(frame_name(i, "png")),
            w,
            h,
            max_id,
        )?;
        let conf_path = dir.join("confidence").join(frame_name(i, "npy"));
        let conf = dataset::read_f32_map(&conf_path, w, h)?;
        if let Some(bad) = conf.iter().find(|q| !(0.0..=1.0).contains(*q)) {
            return Err(err(
                &conf_path,
                format!("confidence {bad} is outside [0, 1]"),
            ));
        }
        let lidar_path = dir.join("lidar").join(frame_name(i, "pcd"));
        let scan =
            pcd::read_xyzi(&dataset::read_file(&lidar_path)?).map_err(|e| err(&lidar_path, e))?;
        let mut frame = QuadOccFrame {
            returns: Vec::with_capacity(scan.len()),
            labelled: Vec::with_capacity(scan.len()),
        };
        for p in &scan {
            let pl = DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            if !pl.is_finite() {
                return Err(err(&lidar_path, "a point has a non-finite coordinate"));
            }
            let pg = rig.to_grid(pl).as_vec3();
            frame.returns.push(pg);
            if let Some((label, weight)) = rig.transfer(pl, &sem, &conf) {
                frame.labelled.push((pg, label, weight));
            }
        }
        frames.push(frame);
    }
    Ok(QuadOccSequence {
        dir: dir.to_path_buf(),
        meta,
        rig,
        poses,
        frames,
    })
}

/// Everything the pipeline computed for one current frame.
#[derive(Clone, Debug, PartialEq)]
pub struct QuadOccResult {
    /// `V_agg` after free-space marking (classes, 0 empty, 255 unobserved).
    pub v_agg: LabelVolume,
    /// The gate `M_q` (unobserved voxels).
    pub gate: Vec<bool>,
    /// `V_ref` (Eq. 9).
    pub v_ref: LabelVolume,
    /// Flagged voxels: linear index, Eq. 4 confidence (current frame, 0 if it saw none),
    /// temporal agreement.
    pub flagged: Vec<(usize, f32, f32)>,
}

/// Marks the voxels a segment `o -> p` crosses before the voxel of `p` (3D DDA, Amanatides
/// and Woo 1987).
fn carve(grid: &CartesianGrid, o: DVec3, p: DVec3, free: &mut [u32]) {
    let d = grid.voxel_size();
    let dims = grid.dims();
    let lo = grid.min();
    let hi = lo + d * DVec3::new(dims[0] as f64, dims[1] as f64, dims[2] as f64);
    let dir = p - o;
    // Clip the segment to the grid box.
    let (mut s0, mut s1) = (0.0f64, 1.0f64);
    for a in 0..3 {
        if dir[a].abs() < 1e-12 {
            if o[a] < lo[a] || o[a] >= hi[a] {
                return;
            }
            continue;
        }
        let (ta, tb) = ((lo[a] - o[a]) / dir[a], (hi[a] - o[a]) / dir[a]);
        s0 = s0.max(ta.min(tb));
        s1 = s1.min(ta.max(tb));
    }
    if s0 >= s1 {
        return;
    }
    let end = grid.index(p);
    let start = o + dir * (s0 + 1e-9);
    let q = (start - lo) / d;
    let mut cell = [0i64; 3];
    let mut step = [0i64; 3];
    let mut t_max = [f64::INFINITY; 3];
    let mut t_delta = [f64::INFINITY; 3];
    for a in 0..3 {
        cell[a] = (q[a].floor() as i64).clamp(0, dims[a] as i64 - 1);
        if dir[a] > 0.0 {
            step[a] = 1;
            t_max[a] = (lo[a] + d * (cell[a] + 1) as f64 - o[a]) / dir[a];
            t_delta[a] = d / dir[a];
        } else if dir[a] < 0.0 {
            step[a] = -1;
            t_max[a] = (lo[a] + d * cell[a] as f64 - o[a]) / dir[a];
            t_delta[a] = -d / dir[a];
        }
    }
    loop {
        let here = [cell[0] as usize, cell[1] as usize, cell[2] as usize];
        if Some(here) == end {
            return;
        }
        free[grid.linear(here)] += 1;
        let a = if t_max[0] <= t_max[1] && t_max[0] <= t_max[2] {
            0
        } else if t_max[1] <= t_max[2] {
            1
        } else {
            2
        };
        if t_max[a] > s1 {
            return;
        }
        cell[a] += step[a];
        if cell[a] < 0 || cell[a] >= dims[a] as i64 {
            return;
        }
        t_max[a] += t_delta[a];
    }
}

/// Steps 2-7 of the module docs for current frame `cur`.
pub fn frame_result(
    seq: &QuadOccSequence,
    cur: usize,
    grid: &CartesianGrid,
    cfg: &QuadOccGtConfig,
) -> Result<QuadOccResult, DatasetError> {
    let n_classes = Taxonomy::QuadOcc.n_classes();
    let bad = |e: voxel::gt::GtError| err(&seq.dir, format!("frame {cur}: {e}"));
    let n = seq.frames.len();
    let lo = cur.saturating_sub(cfg.half_window);
    let hi = cur.saturating_add(cfg.half_window).saturating_add(1).min(n);
    let cur_from_world = seq.poses[cur].inverse();
    let mut per_frame: Vec<Vec<LabelledPoint>> = Vec::new();
    let mut current_vote = None;
    let mut free = vec![0u32; grid.len()];
    for t in lo..hi {
        let m = cur_from_world * seq.poses[t];
        let frame = &seq.frames[t];
        let points: Vec<WeightedPoint> = frame
            .labelled
            .iter()
            .filter(|(_, label, _)| t == cur || !Taxonomy::QuadOcc.is_dynamic(*label))
            .map(|&(p, label, weight)| WeightedPoint {
                position: m.transform_point3(p.as_dvec3()),
                label,
                weight,
            })
            .collect();
        let vote = weighted_vote(*grid, n_classes, &points, UNKNOWN).map_err(bad)?;
        per_frame.push(
            vote.labels
                .as_slice()
                .iter()
                .enumerate()
                .filter(|&(_, &l)| l != UNKNOWN)
                .map(|(v, &label)| LabelledPoint {
                    position: grid.centroid(grid.unlinear(v)),
                    label,
                })
                .collect(),
        );
        if t == cur {
            current_vote = Some(vote);
        }
        if cfg.carve {
            let origin = m.transform_point3(seq.rig.lidar_origin());
            for p in &frame.returns {
                carve(grid, origin, m.transform_point3(p.as_dvec3()), &mut free);
            }
        }
    }
    let frames: Vec<Frame<'_>> = per_frame
        .iter()
        .map(|points| Frame {
            pose: DAffine3::IDENTITY,
            points,
        })
        .collect();
    let agg = temporal_aggregate(*grid, n_classes, &frames, UNKNOWN).map_err(bad)?;
    let mut v_agg = agg.labels;
    for (l, &f) in v_agg.as_mut_slice().iter_mut().zip(&free) {
        if *l == UNKNOWN && f > 0 {
            *l = EMPTY;
        }
    }
    let gate: Vec<bool> = v_agg.as_slice().iter().map(|&l| l == UNKNOWN).collect();
    let v_ref = cfg.mode_filter.apply(&v_agg, &gate).map_err(bad)?;
    let mut flagged = Vec::new();
    let conf = current_vote.map(|v| (v.confidence, v.point_counts));
    for voxel in 0..grid.len() {
        let Some(h) = agg.votes.histogram(voxel) else {
            continue;
        };
        let total: u32 = h.iter().sum();
        if total == 0 {
            continue;
        }
        let agreement = *h.iter().max().unwrap_or(&0) as f32 / total as f32;
        let c = conf
            .as_ref()
            .filter(|(_, n)| n[voxel] > 0)
            .map_or(0.0, |(c, _)| c[voxel]);
        let seen_now = conf.as_ref().is_some_and(|(_, n)| n[voxel] > 0);
        if (seen_now && c < cfg.conf_threshold) || agreement < cfg.agreement_threshold {
            flagged.push((voxel, c, agreement));
        }
    }
    Ok(QuadOccResult {
        v_agg,
        gate,
        v_ref,
        flagged,
    })
}

/// Runs the pipeline over one sequence folder: stages `labels/%06d.npy` (`V_ref`, unobserved
/// voxels as `unknown_label`) and `review/%06d.json` (flagged voxels) for it in `out` (they
/// land when the caller commits `out`). `progress` is called once per frame.
pub fn run_sequence(
    dir: &Path,
    cfg: &QuadOccGtConfig,
    progress: &(dyn Fn() + Sync),
    out: &Staged,
) -> Result<usize, DatasetError> {
    let seq = load_sequence(dir)?;
    let grid = seq.meta.grid;
    let n = seq.frames.len();
    par_frames(
        n,
        |cur| {
            frame_result(&seq, cur, &grid, cfg).and_then(|r| {
            let mut labels = r.v_ref.clone();
            for l in labels.as_mut_slice() {
                if *l == UNKNOWN {
                    *l = cfg.unknown_label;
                }
            }
            dataset::write_file(out, &dir.join(format!("labels{}", cfg.tag)).join(frame_name(cur, "npy")), &npy::write_label_volume(&labels))?;
            let voxels: Vec<serde_json::Value> = r
                .flagged
                .iter()
                .map(|&(v, c, a)| {
                    let [i, j, k] = grid.unlinear(v);
                    json!({"ijk": [i, j, k], "label": r.v_ref.as_slice()[v], "conf": c, "agreement": a})
                })
                .collect();
            let doc = json!({
                "frame": cur,
                "conf_threshold": cfg.conf_threshold,
                "agreement_threshold": cfg.agreement_threshold,
                "voxels": voxels,
            });
            let text = serde_json::to_string(&doc).unwrap_or_default() + "\n";
            dataset::write_file(out, &dir.join(format!("review{}", cfg.tag)).join(frame_name(cur, "json")), text.as_bytes())
        })
        },
        progress,
    )
    .map(|done| done.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn carving_stops_before_the_hit_voxel() {
        let grid = CartesianGrid::new(DVec3::ZERO, DVec3::new(4.0, 1.0, 1.0), 1.0).unwrap();
        let mut free = vec![0u32; grid.len()];
        carve(
            &grid,
            DVec3::new(0.5, 0.5, 0.5),
            DVec3::new(3.5, 0.5, 0.5),
            &mut free,
        );
        assert_eq!(free, vec![1, 1, 1, 0]);
        // From outside the grid, through it, ending beyond it.
        let mut free = vec![0u32; grid.len()];
        carve(
            &grid,
            DVec3::new(-2.0, 0.5, 0.5),
            DVec3::new(9.0, 0.5, 0.5),
            &mut free,
        );
        assert_eq!(free, vec![1, 1, 1, 1]);
    }
}
