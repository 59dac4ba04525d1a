//! Ground-truth voxel operations (supplementary Sec. 4.5-4.6, 5.3-5.5).
//!
//! - [`VoteAccumulator`]: per-voxel class histograms (unweighted counts and weight sums) that
//!   every vote below shares.
//! - QuadOcc: the confidence-weighted vote with per-voxel confidence (Eq. 4, [`weighted_vote`])
//!   and its review flags ([`WeightedVote::low_confidence`]), temporal aggregation (Eq. 5-6,
//!   [`temporal_aggregate`]) with its quantization mask (Eq. 7,
//!   [`VoteAccumulator::quantization_mask`]) and the gated 3D mode filter (Eq. 7-9,
//!   [`ModeFilter`]).
//! - H3O: majority with minimum support (Eq. 17-18, [`min_support`],
//!   [`VoteAccumulator::majority`]), the scaled OBB test (Eq. 15, [`Obb`]), OBB painting
//!   (Eq. 19, [`paint_obb`]) and noise removal ([`remove_singletons`],
//!   [`remove_small_components`], 6-connectivity).
//!
//! # Label conventions
//! - Points vote for classes `1..=C` with `C <= 254` ([`MAX_CLASSES`]); a point labelled
//!   [`EMPTY`], [`UNKNOWN`] or above `C` is an error, not a silent drop.
//! - Every argmax over classes picks the **lowest label** among the tied maxima, except the
//!   mode filter, which keeps `V_agg[x]` on a tie (Eq. 9, "ties kept").
//! - Noise removal treats every label except [`EMPTY`] and [`UNKNOWN`] as an object.
//! - A voxel is addressed by its C-order linear index `(i Ny + j) Nz + k`.

use alloc::vec;
use alloc::vec::Vec;
use core::fmt;
use core::ops::Range;

use glam::{DAffine3, DVec3};

use crate::math::{ceil, floor};
use crate::{CartesianGrid, EMPTY, LabelVolume, UNKNOWN};

/// The most classes a vote holds: labels `1..=254` (0 is empty, 255 unknown).
pub const MAX_CLASSES: usize = 254;

/// Bad input to a ground-truth operation.
#[derive(Clone, Debug, PartialEq)]
pub enum GtError {
    /// The class count is 0 or above [`MAX_CLASSES`].
    BadClassCount(usize),
    /// A point label outside `1..=n_classes`.
    LabelOutOfRange {
        /// The label given.
        label: u8,
        /// The classes the vote holds.
        n_classes: usize,
    },
    /// A vote weight that is negative or not finite.
    BadWeight(f32),
    /// A linear voxel index past the end of the grid.
    VoxelOutOfRange {
        /// The index given.
        voxel: usize,
        /// Voxels in the grid.
        len: usize,
    },
    /// A volume whose dimensions differ from the grid's.
    DimsMismatch {
        /// The grid's `[Nx, Ny, Nz]`.
        expected: [usize; 3],
        /// The volume's.
        found: [usize; 3],
    },
    /// A gate mask whose length is not the volume's voxel count.
    MaskLength {
        /// Voxels in the volume.
        expected: usize,
        /// Entries in the mask.
        found: usize,
    },
    /// A mode-filter kernel that is even, zero or above [`ModeFilter::MAX_KERNEL`].
    BadKernel(usize),
    /// A fallback radius above [`ModeFilter::MAX_RADIUS`].
    BadRadius(usize),
}

impl fmt::Display for GtError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadClassCount(n) => {
                write!(f, "class count {n} must be in 1..={MAX_CLASSES}")
            }
            Self::LabelOutOfRange { label, n_classes } => {
                write!(f, "point label {label} is not a class in 1..={n_classes}")
            }
            Self::BadWeight(w) => write!(f, "vote weight {w} must be finite and >= 0"),
            Self::VoxelOutOfRange { voxel, len } => {
                write!(f, "voxel index {voxel} is outside a grid of {len} voxels")
            }
            Self::DimsMismatch { expected, found } => {
                write!(
                    f,
                    "volume dims {found:?} differ from the grid's {expected:?}"
                )
            }
            Self::MaskLength { expected, found } => {
                write!(
                    f,
                    "gate mask holds {found} entries, the volume {expected} voxels"
                )
            }
            Self::BadKernel(k) => write!(
                f,
                "mode-filter kernel {k} must be odd and at most {}",
                ModeFilter::MAX_KERNEL
            ),
            Self::BadRadius(r) => write!(
                f,
                "fallback radius {r} exceeds {} voxels",
                ModeFilter::MAX_RADIUS
            ),
        }
    }
}

impl core::error::Error for GtError {}

/// A point with a semantic label, in the frame its owner states.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LabelledPoint {
    /// Position, metres.
    pub position: DVec3,
    /// Class `1..=C`.
    pub label: u8,
}

/// A labelled point with a vote weight `w >= 0` (the confidence `Q` of Eq. 3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WeightedPoint {
    /// Position in the grid frame, metres.
    pub position: DVec3,
    /// Class `1..=C`.
    pub label: u8,
    /// Vote weight, finite and `>= 0`.
    pub weight: f32,
}

/// Per-voxel class histograms over a [`CartesianGrid`]: for each voxel and class the number
/// of votes and the sum of their weights (`voxels x classes` of `u32` plus `f32`).
#[derive(Clone, Debug, PartialEq)]
pub struct VoteAccumulator {
    grid: CartesianGrid,
    n_classes: usize,
    counts: Vec<u32>,
    weight_sums: Vec<f32>,
}

impl VoteAccumulator {
    /// An accumulator with no votes for classes `1..=n_classes`.
    pub fn new(grid: CartesianGrid, n_classes: usize) -> Result<Self, GtError> {
        if n_classes == 0 || n_classes > MAX_CLASSES {
            return Err(GtError::BadClassCount(n_classes));
        }
        let len = grid.len() * n_classes;
        Ok(Self {
            grid,
            n_classes,
            counts: vec![0; len],
            weight_sums: vec![0.0; len],
        })
    }

    /// The grid voted into.
    pub fn grid(&self) -> &CartesianGrid {
        &self.grid
    }

    /// Classes `C` (labels `1..=C`).
    pub fn n_classes(&self) -> usize {
        self.n_classes
    }

    /// One vote of weight 1 for `label` in the voxel holding `p` (grid frame, Eq. 16).
    /// `Ok(false)` when `p` lies outside the grid (ignored).
    pub fn add(&mut self, p: DVec3, label: u8) -> Result<bool, GtError> {
        self.add_weighted(p, label, 1.0)
    }

    /// One vote of weight `weight` for `label` in the voxel holding `p`; it adds 1 to the
    /// count and `weight` to the weight sum. `Ok(false)` when `p` lies outside the grid.
    pub fn add_weighted(&mut self, p: DVec3, label: u8, weight: f32) -> Result<bool, GtError> {
        let slot = self.slot(label)?;
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(GtError::BadWeight(weight));
        }
        let Some(ijk) = self.grid.index(p) else {
            return Ok(false);
        };
        let at = self.grid.linear(ijk) * self.n_classes + slot;
        self.counts[at] = self.counts[at].saturating_add(1);
        self.weight_sums[at] += weight;
        Ok(true)
    }

    /// One vote of weight 1 for `label` in the voxel with linear index `voxel`.
    pub fn vote(&mut self, voxel: usize, label: u8) -> Result<(), GtError> {
        let slot = self.slot(label)?;
        let len = self.grid.len();
        if voxel >= len {
            return Err(GtError::VoxelOutOfRange { voxel, len });
        }
        let at = voxel * self.n_classes + slot;
        self.counts[at] = self.counts[at].saturating_add(1);
        self.weight_sums[at] += 1.0;
        Ok(())
    }

    /// Vote counts of voxel `voxel` (linear index), entry `c - 1` for class `c`; `None`
    /// past the end of the grid.
    pub fn histogram(&self, voxel: usize) -> Option<&[u32]> {
        let start = voxel.checked_mul(self.n_classes)?;
        self.counts.get(start..start + self.n_classes)
    }

    /// Votes per voxel, all classes together (`#P_i`, Eq. 4 and 18).
    pub fn point_counts(&self) -> Vec<u32> {
        self.histograms()
            .map(|h| h.iter().fold(0u32, |a, &n| a.saturating_add(n)))
            .collect()
    }

    /// The quantization mask `M_q` of Eq. 7: `true` where a voxel received no vote at all.
    pub fn quantization_mask(&self) -> Vec<bool> {
        self.histograms()
            .map(|h| h.iter().all(|&n| n == 0))
            .collect()
    }

    /// Majority with minimum support (Eq. 17-18):
    /// `c_hat = argmax_c #{p : l(p) = c}`, kept where `#P >= min_points`, `fallback`
    /// elsewhere and wherever there is no vote (even with `min_points = 0`). Ties: lowest
    /// label. With `min_points = 1` and `fallback = U` this is the temporal majority of Eq. 6.
    pub fn majority(&self, min_points: usize, fallback: u8) -> LabelVolume {
        let labels = self.histograms().map(|h| {
            let total = h.iter().map(|&n| n as usize).sum::<usize>();
            match majority_slot(h) {
                Some(slot) if total >= min_points => class_label(slot),
                _ => fallback,
            }
        });
        self.volume(labels)
    }

    /// Confidence-weighted majority (Eq. 4): `L_i = argmax_c sum_j w_j delta(l_j, c)` over
    /// the classes that hold at least one vote; ties (equal weight sums, all-zero weights
    /// included) go to the lowest label; voxels without votes get `no_vote`.
    pub fn weighted_majority(&self, no_vote: u8) -> LabelVolume {
        let labels = self
            .histograms()
            .zip(self.weight_sums.chunks_exact(self.n_classes))
            .map(|(counts, weights)| {
                let mut best: Option<(usize, f32)> = None;
                for (slot, (&n, &w)) in counts.iter().zip(weights).enumerate() {
                    if n > 0 && best.is_none_or(|(_, top)| w > top) {
                        best = Some((slot, w));
                    }
                }
                best.map_or(no_vote, |(slot, _)| class_label(slot))
            });
        self.volume(labels)
    }

    /// Per-voxel confidence (Eq. 4): `conf_i = max_c count_c / count` from the unweighted
    /// counts, exactly as Eq. 4 is written; 0 where there is no vote.
    pub fn confidence(&self) -> Vec<f32> {
        self.histograms()
            .map(|h| {
                let total = h.iter().map(|&n| f64::from(n)).sum::<f64>();
                let top = h.iter().copied().max().unwrap_or(0);
                if total > 0.0 {
                    (f64::from(top) / total) as f32
                } else {
                    0.0
                }
            })
            .collect()
    }

    fn slot(&self, label: u8) -> Result<usize, GtError> {
        let n_classes = self.n_classes;
        match label as usize {
            c @ 1.. if c <= n_classes => Ok(c - 1),
            _ => Err(GtError::LabelOutOfRange { label, n_classes }),
        }
    }

    fn histograms(&self) -> core::slice::ChunksExact<'_, u32> {
        self.counts.chunks_exact(self.n_classes)
    }

    fn volume(&self, labels: impl Iterator<Item = u8>) -> LabelVolume {
        let mut volume = LabelVolume::filled(self.grid.dims(), EMPTY);
        for (voxel, label) in volume.as_mut_slice().iter_mut().zip(labels) {
            *voxel = label;
        }
        volume
    }
}

/// Slot of the largest count, the lowest slot on ties; `None` when every count is zero.
fn majority_slot(histogram: &[u32]) -> Option<usize> {
    let mut best = None;
    let mut top = 0;
    for (slot, &n) in histogram.iter().enumerate() {
        if n > top {
            top = n;
            best = Some(slot);
        }
    }
    best
}

/// Class label of histogram slot `slot` (`slot < MAX_CLASSES`).
fn class_label(slot: usize) -> u8 {
    (slot + 1) as u8
}

/// The confidence-weighted vote of Eq. 4 with everything quality control needs.
#[derive(Clone, Debug, PartialEq)]
pub struct WeightedVote {
    /// `L_i` (Eq. 4), the caller's `no_vote` label where no point fell.
    pub labels: LabelVolume,
    /// `conf(V_i)` (Eq. 4), 0 where no point fell; linear-index order.
    pub confidence: Vec<f32>,
    /// Points per voxel; linear-index order.
    pub point_counts: Vec<u32>,
}

impl WeightedVote {
    /// Linear indices, ascending, of the voxels that hold points and have
    /// `conf < threshold`: the ones to send for review.
    pub fn low_confidence(&self, threshold: f32) -> Vec<usize> {
        let voted = self.point_counts.iter().map(|&n| n > 0);
        self.confidence
            .iter()
            .zip(voted)
            .enumerate()
            .filter(|&(_, (&conf, voted))| voted && conf < threshold)
            .map(|(voxel, _)| voxel)
            .collect()
    }
}

/// Confidence-weighted majority vote and per-voxel confidence (Eq. 4):
/// `L_i = argmax_c sum_j w_j delta(l_j, c)`, `conf_i = max_c sum_j delta(l_j, c) / sum_j 1`.
///
/// Points are in the grid frame; points outside the grid are ignored. Ties go to the lowest
/// label (see [`VoteAccumulator::weighted_majority`]); voxels without points get `no_vote`
/// (typically [`UNKNOWN`]).
pub fn weighted_vote(
    grid: CartesianGrid,
    n_classes: usize,
    points: &[WeightedPoint],
    no_vote: u8,
) -> Result<WeightedVote, GtError> {
    let mut votes = VoteAccumulator::new(grid, n_classes)?;
    for p in points {
        votes.add_weighted(p.position, p.label, p.weight)?;
    }
    Ok(WeightedVote {
        labels: votes.weighted_majority(no_vote),
        confidence: votes.confidence(),
        point_counts: votes.point_counts(),
    })
}

/// The minimum support of Eq. 18: `tau = max(N_min, ceil(rho_min V_vox))`, with the density
/// floor `rho_min` (points / m^3) optional and `V_vox` the voxel volume (m^3, see
/// [`CartesianGrid::voxel_volume`]). A negative or NaN floor adds nothing; an infinite one
/// saturates to `usize::MAX` (nothing is kept).
pub fn min_support(n_min: usize, rho_min: Option<f64>, voxel_volume: f64) -> usize {
    let density_floor = rho_min.map_or(0, |rho| ceil(rho * voxel_volume) as usize);
    n_min.max(density_floor)
}

/// One frame of a temporal window: its points in its own frame and the SE(3) pose
/// `T_cur<-tau` that moves them into the current frame (Eq. 5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame<'a> {
    /// `T_cur<-tau`: frame-tau coordinates to current grid-frame coordinates.
    pub pose: DAffine3,
    /// The frame's labelled points, frame-tau coordinates.
    pub points: &'a [LabelledPoint],
}

/// The temporal majority of Eq. 6 with the votes behind it.
#[derive(Clone, Debug, PartialEq)]
pub struct TemporalAggregate {
    /// `V_agg` (Eq. 6); the caller's `unknown` label where no frame voted.
    pub labels: LabelVolume,
    /// Per-voxel frame votes; [`VoteAccumulator::quantization_mask`] gives `M_q` (Eq. 7).
    pub votes: VoteAccumulator,
}

/// Temporal aggregation (Eq. 5-6): `P_cur = T_cur<-tau P_tau` for every frame, re-voxelised
/// into `grid`, then `V_agg[x] = argmax_c sum_tau I(P_cur_tau(x) = c)`.
///
/// Following the indicator of Eq. 6, each frame casts **one vote per voxel**: the majority
/// label of that frame's points in the voxel (lowest label on ties), so a dense frame does
/// not outvote the others. The temporal majority again breaks ties to the lowest label;
/// voxels no frame voted for get `unknown` (the `U` of Eq. 7-9). Points landing outside the
/// grid are ignored.
pub fn temporal_aggregate(
    grid: CartesianGrid,
    n_classes: usize,
    frames: &[Frame<'_>],
    unknown: u8,
) -> Result<TemporalAggregate, GtError> {
    let mut votes = VoteAccumulator::new(grid, n_classes)?;
    // (voxel << 8 | label) per in-grid point of one frame, sorted to group voxels and labels.
    let mut keys: Vec<u64> = Vec::new();
    for frame in frames {
        keys.clear();
        for point in frame.points {
            votes.slot(point.label)?;
            if let Some(ijk) = grid.index(frame.pose.transform_point3(point.position)) {
                keys.push((grid.linear(ijk) as u64) << 8 | u64::from(point.label));
            }
        }
        keys.sort_unstable();
        for voxel_keys in keys.chunk_by(|a, b| a >> 8 == b >> 8) {
            let mut frame_label = 0u8;
            let mut top = 0usize;
            // Labels ascend inside a voxel, so `>` keeps the lowest label on ties.
            for same_label in voxel_keys.chunk_by(|a, b| a == b) {
                if same_label.len() > top {
                    top = same_label.len();
                    frame_label = (same_label[0] & 0xff) as u8;
                }
            }
            votes.vote((voxel_keys[0] >> 8) as usize, frame_label)?;
        }
    }
    Ok(TemporalAggregate {
        labels: votes.majority(1, unknown),
        votes,
    })
}

/// The quantization-aware gated 3D mode filter (Eq. 7-9).
///
/// Only voxels with `M_q[x] = 1` change. For those, `H_c(x)` counts label `c` of `V_agg`
/// over the `k x k x k` cube `N_k` around `x` (Eq. 8), ignoring `U`; out-of-bounds voxels
/// count as `U` (constant-`U` border). Then (Eq. 9):
/// - a unique maximum: `V_ref[x] = argmax_{c != U} H_c(x)`;
/// - a tie for the maximum: `V_ref[x] = V_agg[x]` (no change);
/// - an empty histogram: the label of the nearest non-`U` voxel of `V_agg` within Euclidean
///   distance `r_max` voxels (inclusive); among equidistant voxels the smallest offset
///   `(di, dj, dk)` in lexicographic order wins; none within `r_max`: `U`.
///
/// Every read is from `V_agg`, so filled voxels never feed each other. The histograms are
/// separable sliding-window box sums (`u16`, blocks of 16 labels) streamed slab by slab, so
/// the cost is linear in the voxel count and independent of `k`; a separable dilation skips
/// the fallback scan where no label lies within `r_max`.
#[derive(Clone, Debug, PartialEq)]
pub struct ModeFilter {
    kernel: usize,
    r_max: usize,
    unknown: u8,
    /// Fallback offsets outside the kernel cube, within `r_max`, nearest first.
    fallback_offsets: Vec<[isize; 3]>,
}

impl Default for ModeFilter {
    /// `k = 5`, `r_max = 5`, `U = 255` (supplementary Sec. 4.6).
    fn default() -> Self {
        Self::build(Self::DEFAULT_KERNEL, Self::DEFAULT_R_MAX, UNKNOWN)
    }
}

impl ModeFilter {
    /// Default kernel size `k`.
    pub const DEFAULT_KERNEL: usize = 5;
    /// Default fallback radius `r_max`, voxels.
    pub const DEFAULT_R_MAX: usize = 5;
    /// Largest kernel: `k^3` must fit the `u16` histograms.
    pub const MAX_KERNEL: usize = 39;
    /// Largest fallback radius, voxels (bounds the precomputed offset list).
    pub const MAX_RADIUS: usize = 32;

    /// A filter with odd kernel size `kernel`, fallback radius `r_max` (voxels) and ignore
    /// label `unknown`; the fallback offsets are sorted by distance here, once.
    pub fn new(kernel: usize, r_max: usize, unknown: u8) -> Result<Self, GtError> {
        if kernel.is_multiple_of(2) || kernel > Self::MAX_KERNEL {
            return Err(GtError::BadKernel(kernel));
        }
        if r_max > Self::MAX_RADIUS {
            return Err(GtError::BadRadius(r_max));
        }
        Ok(Self::build(kernel, r_max, unknown))
    }

    fn build(kernel: usize, r_max: usize, unknown: u8) -> Self {
        let half = (kernel / 2) as isize;
        let reach = r_max as isize;
        let mut fallback_offsets = Vec::new();
        // Offsets inside the kernel cube are all `U` whenever the fallback runs.
        for di in -reach..=reach {
            for dj in -reach..=reach {
                for dk in -reach..=reach {
                    let inside_kernel = di.abs().max(dj.abs()).max(dk.abs()) <= half;
                    if !inside_kernel && di * di + dj * dj + dk * dk <= reach * reach {
                        fallback_offsets.push([di, dj, dk]);
                    }
                }
            }
        }
        fallback_offsets.sort_by_key(|&[di, dj, dk]| (di * di + dj * dj + dk * dk, di, dj, dk));
        Self {
            kernel,
            r_max,
            unknown,
            fallback_offsets,
        }
    }

    /// Kernel size `k`.
    pub fn kernel(&self) -> usize {
        self.kernel
    }

    /// Fallback radius `r_max`, voxels.
    pub fn r_max(&self) -> usize {
        self.r_max
    }

    /// The ignore label `U`.
    pub fn unknown(&self) -> u8 {
        self.unknown
    }

    /// `V_ref` from `V_agg` and the gate `M_q` (Eq. 9; one entry per voxel, linear order).
    pub fn apply(&self, v_agg: &LabelVolume, gate: &[bool]) -> Result<LabelVolume, GtError> {
        let len = v_agg.as_slice().len();
        if gate.len() != len {
            return Err(GtError::MaskLength {
                expected: len,
                found: gate.len(),
            });
        }
        // Branch-free compaction: random gates would defeat a branch predictor.
        let mut gated = vec![0usize; len];
        let mut n_gated = 0;
        for (voxel, &g) in gate.iter().enumerate() {
            gated[n_gated] = voxel;
            n_gated += usize::from(g);
        }
        gated.truncate(n_gated);
        let mut v_ref = v_agg.clone();
        if gated.is_empty() {
            return Ok(v_ref);
        }
        let modes = self.neighbourhood_modes(v_agg, &gated);
        let mut within_reach = None;
        for (&voxel, mode) in gated.iter().zip(modes) {
            v_ref.as_mut_slice()[voxel] = match mode {
                NeighbourhoodMode { count: 0, .. } => {
                    let reach = within_reach.get_or_insert_with(|| self.labels_within_reach(v_agg));
                    let nearest = reach[voxel].then(|| self.nearest_label(v_agg, voxel));
                    nearest.flatten().unwrap_or(self.unknown)
                }
                NeighbourhoodMode { tied: true, .. } => v_agg.as_slice()[voxel],
                NeighbourhoodMode { label, .. } => label,
            };
        }
        Ok(v_ref)
    }

    /// The histogram maximum of Eq. 8 at each gated voxel (`gated` ascending).
    ///
    /// Labels go in blocks of [`BLOCK`] histogram slots. The volume streams slab by slab
    /// along `i`: each slab's window counts along `k`, then `j`, go into a ring of `k` slabs
    /// whose running sum is the full `k^3` histogram of the slab `k / 2` behind, so the
    /// working set is a few slabs, not the volume.
    fn neighbourhood_modes(&self, v_agg: &LabelVolume, gated: &[usize]) -> Vec<NeighbourhoodMode> {
        let [nx, ny, nz] = v_agg.dims();
        let labels = v_agg.as_slice();
        let radius = self.kernel / 2;
        let span = self.kernel;
        let plane = ny * nz;
        let mut present = [false; 256];
        for &l in labels {
            present[l as usize] = true;
        }
        present[self.unknown as usize] = false;
        let classes: Vec<u8> = (0..=u8::MAX).filter(|&l| present[l as usize]).collect();

        let mut modes = vec![NeighbourhoodMode::default(); gated.len()];
        let mut along_k = vec![[0u16; BLOCK]; plane];
        let mut ring = vec![[0u16; BLOCK]; span * plane];
        let mut window = vec![[0u16; BLOCK]; plane];
        for block in classes.chunks(BLOCK) {
            let mut slot_of = [SINK; 256];
            for (slot, &label) in block.iter().enumerate() {
                slot_of[label as usize] = slot as u8;
            }
            window.fill([0; BLOCK]);
            let mut next_gated = 0;
            for t in 0..nx + radius {
                if let Some(gone) = t.checked_sub(span) {
                    let counts = &ring[(gone % span) * plane..][..plane];
                    subtract(window.as_flattened_mut(), counts.as_flattened());
                }
                if t < nx {
                    let counts = &mut ring[(t % span) * plane..][..plane];
                    let slab_labels = &labels[t * plane..][..plane];
                    window_counts_along_k(slab_labels, &slot_of, nz, radius, &mut along_k);
                    let (src, dst) = (along_k.as_flattened(), counts.as_flattened_mut());
                    box_sum_along(src, dst, ny, nz * BLOCK, radius);
                    add(window.as_flattened_mut(), counts.as_flattened());
                }
                let Some(centre) = t.checked_sub(radius) else {
                    continue;
                };
                let slab_end = (centre + 1) * plane;
                while let Some(&voxel) = gated.get(next_gated).filter(|&&n| n < slab_end) {
                    let histogram = &window[voxel - centre * plane];
                    let top = max_count(histogram);
                    if top > 0 {
                        // A fold, not `filter().count()`, so that it vectorises.
                        let ties = histogram.iter().fold(0, |n, &c| n + u16::from(c == top));
                        let slot = histogram.iter().position(|&c| c == top).unwrap_or(0);
                        modes[next_gated].merge(top, block[slot], ties > 1);
                    }
                    next_gated += 1;
                }
            }
        }
        modes
    }

    /// Whether the cube of half-width `r_max` around each voxel holds a non-`U` voxel of
    /// `v_agg` (a separable dilation): outside it the fallback scan cannot succeed.
    fn labels_within_reach(&self, v_agg: &LabelVolume) -> Vec<bool> {
        let [nx, ny, nz] = v_agg.dims();
        let mut reach: Vec<u16> = v_agg
            .as_slice()
            .iter()
            .map(|&l| u16::from(l != self.unknown))
            .collect();
        let mut counts = vec![0u16; reach.len()];
        for (len, inner) in [(nz, 1), (ny, nz), (nx, ny * nz)] {
            box_sum_along(&reach, &mut counts, len, inner, self.r_max);
            for (r, &c) in reach.iter_mut().zip(&counts) {
                *r = u16::from(c > 0);
            }
        }
        reach.into_iter().map(|r| r > 0).collect()
    }

    /// Nearest non-`U` label of `v_agg` around `voxel` within `r_max`.
    fn nearest_label(&self, v_agg: &LabelVolume, voxel: usize) -> Option<u8> {
        let [_, ny, nz] = v_agg.dims();
        let (i, j, k) = (voxel / (ny * nz), (voxel / nz) % ny, voxel % nz);
        self.fallback_offsets.iter().find_map(|&[di, dj, dk]| {
            let ijk = [
                i.checked_add_signed(di)?,
                j.checked_add_signed(dj)?,
                k.checked_add_signed(dk)?,
            ];
            v_agg.get(ijk).filter(|&label| label != self.unknown)
        })
    }
}

/// Histogram slots per pass of the mode filter: its `u16` counts fill 32-byte vectors.
const BLOCK: usize = 16;
/// Slot index of labels outside the current block (counted in a slot nobody reads).
const SINK: u8 = BLOCK as u8;

/// The largest count of `histogram`. Baseline x86-64 (SSE2) has a signed but no unsigned
/// 16-bit vector max, so the counts are compared with their top bit flipped.
fn max_count(histogram: &[u16; BLOCK]) -> u16 {
    let flipped = histogram
        .iter()
        .fold(i16::MIN, |top, &c| top.max((c ^ 0x8000) as i16));
    flipped as u16 ^ 0x8000
}

/// Running maximum of a class histogram: a tie flag instead of a tie-break.
#[derive(Clone, Copy, Debug, Default)]
struct NeighbourhoodMode {
    count: u16,
    label: u8,
    tied: bool,
}

impl NeighbourhoodMode {
    /// Folds in the maximum `count > 0` of another block of labels, reached by `label`
    /// (and by another label too if `tied`).
    fn merge(&mut self, count: u16, label: u8, tied: bool) {
        if count > self.count {
            *self = Self { count, label, tied };
        } else if count == self.count {
            self.tied = true;
        }
    }
}

/// Per-slot counts of `labels` (`[columns][nz]`) over the window `k - radius ..= k +
/// radius` of each column, into `dst` (`[columns][nz]` histograms); labels mapped to
/// [`SINK`] count nothing, nor does anything outside the column.
fn window_counts_along_k(
    labels: &[u8],
    slot_of: &[u8; 256],
    nz: usize,
    radius: usize,
    dst: &mut [[u16; BLOCK]],
) {
    // Whole-histogram steps (no single-slot stores), so the window stays in registers.
    let mut one_hot = [[0u16; BLOCK]; BLOCK + 1];
    for (slot, row) in one_hot.iter_mut().take(BLOCK).enumerate() {
        row[slot] = 1;
    }
    let step = |label: u8| &one_hot[slot_of[label as usize] as usize];
    for (column, out) in labels.chunks_exact(nz).zip(dst.chunks_exact_mut(nz)) {
        let mut window = [0u16; BLOCK];
        for t in 0..nz + radius {
            if let Some(gone) = t.checked_sub(2 * radius + 1) {
                subtract(&mut window, step(column[gone]));
            }
            if let Some(&label) = column.get(t) {
                add(&mut window, step(label));
            }
            if let Some(centre) = t.checked_sub(radius) {
                out[centre] = window;
            }
        }
    }
}

/// Box sum of `src`, seen as `[outer][len][inner]`, over the window `radius` either side
/// along `len`, into `dst` of the same shape; outside the axis counts nothing.
fn box_sum_along(src: &[u16], dst: &mut [u16], len: usize, inner: usize, radius: usize) {
    let row = len * inner;
    let mut window = vec![0u16; inner];
    for (rows, out) in src.chunks_exact(row).zip(dst.chunks_exact_mut(row)) {
        window.fill(0);
        for t in 0..len + radius {
            if let Some(gone) = t.checked_sub(2 * radius + 1) {
                subtract(&mut window, &rows[gone * inner..][..inner]);
            }
            if t < len {
                add(&mut window, &rows[t * inner..][..inner]);
            }
            if let Some(centre) = t.checked_sub(radius) {
                out[centre * inner..][..inner].copy_from_slice(&window);
            }
        }
    }
}

/// `acc += x` element-wise.
fn add(acc: &mut [u16], x: &[u16]) {
    for (a, &b) in acc.iter_mut().zip(x) {
        *a += b;
    }
}

/// `acc -= x` element-wise.
fn subtract(acc: &mut [u16], x: &[u16]) {
    for (a, &b) in acc.iter_mut().zip(x) {
        *a -= b;
    }
}

/// An oriented bounding box: a pose (box frame to world) and **half** extents.
///
/// CARLA's `BoundingBox.extent` is already a half size, so it goes here unchanged; a full
/// size `(l, w, h)` becomes `half_extent = (l, w, h) / 2`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obb {
    /// `T_box`: box-frame coordinates (origin at the box centre) to world coordinates.
    pub pose: DAffine3,
    /// Half extents `e` along the box axes, metres.
    pub half_extent: DVec3,
}

impl Obb {
    /// The scaled OBB test of Eq. 15: `|T_box^-1 p| <= e * s + m` element-wise, with `e` the
    /// half extents, `s` the scale factor and `m` the per-axis margin (metres).
    pub fn contains_scaled(&self, p: DVec3, scale: f64, margin: DVec3) -> bool {
        self.roi(scale, margin).contains(p)
    }

    fn roi(&self, scale: f64, margin: DVec3) -> ScaledObb {
        ScaledObb {
            to_box: self.pose.inverse(),
            to_world: self.pose,
            limit: self.half_extent * scale + margin,
        }
    }
}

/// A scaled OBB with its inverse pose computed once.
struct ScaledObb {
    to_box: DAffine3,
    to_world: DAffine3,
    limit: DVec3,
}

impl ScaledObb {
    fn contains(&self, p: DVec3) -> bool {
        self.to_box
            .transform_point3(p)
            .abs()
            .cmple(self.limit)
            .all()
    }

    /// Voxel index ranges of `grid` that may hold centroids inside: the box's world AABB,
    /// widened by one voxel against rounding and clipped to the grid.
    fn voxel_ranges(&self, grid: &CartesianGrid) -> [Range<usize>; 3] {
        // World half size along axis a: sum_b |R_ab| limit_b, where 0 * inf counts 0.
        let rotation = self.to_world.matrix3;
        let half = DVec3::from_array(core::array::from_fn(|a| {
            (0..3)
                .map(|b| match rotation.col(b)[a].abs() {
                    0.0 => 0.0,
                    weight => weight * self.limit[b],
                })
                .sum()
        }));
        let (lo, hi) = (
            self.to_world.translation - half,
            self.to_world.translation + half,
        );
        let dims = grid.dims();
        // Centroid `min + d (i + 0.5)` in [lo, hi]  <=>  i in [(lo - min)/d - 0.5, (hi - min)/d - 0.5].
        core::array::from_fn(|a| {
            let first = ceil((lo[a] - grid.min()[a]) / grid.voxel_size() - 0.5) - 1.0;
            let last = floor((hi[a] - grid.min()[a]) / grid.voxel_size() - 0.5) + 1.0;
            let n = dims[a] as f64;
            if !(first <= last && last >= 0.0 && first < n) {
                return 0..0;
            }
            first.max(0.0) as usize..last.min(n - 1.0) as usize + 1
        })
    }
}

/// How [`paint_obb`] treats voxels that are already labelled (Eq. 19).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PaintMode {
    /// `occ[v] <- c_actor` for every voxel in the ROI.
    Override,
    /// `occ[v] <- c_actor` only where `occ[v] = EMPTY`; classes and [`UNKNOWN`] stay.
    Keep,
}

/// OBB painting (Eq. 19): every voxel of `volume` whose centroid lies in the scaled ROI
/// `|T_box^-1 c| <= e * s + m` (Eq. 15) gets `label` (`c_actor`), subject to `mode`. Only the
/// voxels inside the ROI's axis-aligned bounding box are visited. Returns how many voxels
/// were set to `label`.
pub fn paint_obb(
    volume: &mut LabelVolume,
    grid: &CartesianGrid,
    obb: &Obb,
    scale: f64,
    margin: DVec3,
    label: u8,
    mode: PaintMode,
) -> Result<usize, GtError> {
    if volume.dims() != grid.dims() {
        return Err(GtError::DimsMismatch {
            expected: grid.dims(),
            found: volume.dims(),
        });
    }
    let roi = obb.roi(scale, margin);
    let [is, js, ks] = roi.voxel_ranges(grid);
    let mut painted = 0;
    for i in is {
        for j in js.clone() {
            for k in ks.clone() {
                if !roi.contains(grid.centroid([i, j, k])) {
                    continue;
                }
                let occ = &mut volume.as_mut_slice()[grid.linear([i, j, k])];
                if mode == PaintMode::Override || *occ == EMPTY {
                    *occ = label;
                    painted += 1;
                }
            }
        }
    }
    Ok(painted)
}

/// Whether noise removal treats `label` as an object: every label but EMPTY and UNKNOWN.
fn is_object(label: u8) -> bool {
    label != EMPTY && label != UNKNOWN
}

/// The in-bounds 6-neighbours (faces) of linear voxel `n` in a volume of `dims`.
fn face_neighbours([nx, ny, nz]: [usize; 3], n: usize) -> impl Iterator<Item = usize> {
    let (i, j, k) = (n / (ny * nz), (n / nz) % ny, n % nz);
    let (step_j, step_i) = (nz, ny * nz);
    [
        (k > 0).then(|| n - 1),
        (k + 1 < nz).then_some(n + 1),
        (j > 0).then(|| n - step_j),
        (j + 1 < ny).then_some(n + step_j),
        (i > 0).then(|| n - step_i),
        (i + 1 < nx).then_some(n + step_i),
    ]
    .into_iter()
    .flatten()
}

/// Singleton removal (Sec. 5.5): every object voxel (any label but [`EMPTY`] and
/// [`UNKNOWN`]) with no 6-neighbour of its own label becomes `replacement` (typically
/// [`EMPTY`]). Decided on the input volume, so the result does not depend on visiting
/// order. Returns the number of voxels replaced.
pub fn remove_singletons(volume: &mut LabelVolume, replacement: u8) -> usize {
    let dims = volume.dims();
    let labels = volume.as_slice();
    let singletons: Vec<usize> = (0..labels.len())
        .filter(|&n| {
            is_object(labels[n]) && face_neighbours(dims, n).all(|m| labels[m] != labels[n])
        })
        .collect();
    for &n in &singletons {
        volume.as_mut_slice()[n] = replacement;
    }
    singletons.len()
}

/// Small-component removal (Sec. 5.5): per label, 6-connected components of object voxels
/// (any label but [`EMPTY`] and [`UNKNOWN`]) with fewer than `min_size` voxels become
/// `replacement`; a component of exactly `min_size` stays. Components are those of the input
/// volume (iterative flood fill, explicit stack). Returns the number of voxels replaced.
pub fn remove_small_components(
    volume: &mut LabelVolume,
    min_size: usize,
    replacement: u8,
) -> usize {
    let dims = volume.dims();
    let labels = volume.as_mut_slice();
    let mut visited = vec![false; labels.len()];
    let mut stack = Vec::new();
    let mut component = Vec::new();
    let mut replaced = 0;
    for seed in 0..labels.len() {
        let label = labels[seed];
        if visited[seed] || !is_object(label) {
            continue;
        }
        visited[seed] = true;
        stack.push(seed);
        component.clear();
        while let Some(n) = stack.pop() {
            component.push(n);
            for m in face_neighbours(dims, n) {
                // Replaced voxels are all visited, so only input labels are compared.
                if !visited[m] && labels[m] == label {
                    visited[m] = true;
                    stack.push(m);
                }
            }
        }
        if component.len() < min_size {
            for &n in &component {
                labels[n] = replacement;
            }
            replaced += component.len();
        }
    }
    replaced
}
