//! Occupancy metrics exactly as MonoScene's `sscMetrics.py` (Cao & de Charette, CVPR 2022,
//! `monoscene/loss/sscMetrics.py`, `SSCMetrics`): TP / FP / FN summed over a
//! whole dataset, ground-truth voxels labelled 255 ignored everywhere.
//!
//! - Completion (occupied = label > 0, `get_score_completion`): `P = TP / (TP + FP)`,
//!   `R = TP / (TP + FN)`, `IoU = TP / (TP + FP + FN)` (a 0 / 0 ratio is `None` here, where
//!   MonoScene prints 0).
//! - Semantics (`get_score_semantic_and_completion`, `get_stats`): per class `c`,
//!   `IoU_c = TP_c / (TP_c + FP_c + FN_c + 1e-5)` over all valid voxels, and
//!   `mIoU` = the mean of `IoU_c` over ALL classes `1..=C` (empty excluded). A class that
//!   appears in neither the prediction nor the ground truth (of the valid voxels) scores 0 and
//!   counts in the mean, so figures compare with the paper's.
//! - Beside it, [`Scores::miou_present`] is the mean of the same `IoU_c` over the classes that
//!   do appear (this project's earlier mIoU), named so wherever it is printed.

use alloc::vec;
use alloc::vec::Vec;
use core::f64::consts::PI;
use core::fmt;

use crate::grid::CartesianGrid;
use crate::math::atan2;
use crate::volume::UNKNOWN;

/// A prediction / ground-truth pair that cannot be scored.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum MetricsError {
    /// Prediction, ground truth and mask differ in length.
    LengthMismatch {
        /// Prediction voxels.
        pred: usize,
        /// Ground-truth voxels.
        gt: usize,
    },
    /// A label outside `0..n_labels` (255 is only allowed in the ground truth).
    LabelOutOfRange {
        /// `"prediction"` or `"ground truth"`.
        which: &'static str,
        /// The label.
        label: u8,
    },
}

impl fmt::Display for MetricsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::LengthMismatch { pred, gt } => {
                write!(f, "prediction has {pred} voxels, ground truth {gt}")
            }
            Self::LabelOutOfRange { which, label } => {
                write!(f, "{which} holds label {label}, outside the class set")
            }
        }
    }
}

impl core::error::Error for MetricsError {}

/// A confusion matrix `counts[gt][pred]` over labels `0..n_labels`, accumulated over frames.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Confusion {
    n_labels: usize,
    counts: Vec<u64>,
}

/// The `1e-5` MonoScene adds to every per-class denominator (`iou_ssc` in `get_stats`).
pub const MONOSCENE_EPS: f64 = 1e-5;

/// Metrics in percent.
#[derive(Clone, Debug, PartialEq)]
pub struct Scores {
    /// Completion precision (`None` where `TP + FP = 0`).
    pub precision: Option<f64>,
    /// Completion recall (`None` where `TP + FN = 0`).
    pub recall: Option<f64>,
    /// Completion IoU (`None` where `TP + FP + FN = 0`).
    pub iou: Option<f64>,
    /// MonoScene's mIoU: the mean of [`Scores::per_class_iou`] over all classes `1..=C`,
    /// absent classes counting 0 (`None` only for a class set without classes).
    pub miou: Option<f64>,
    /// The mean of [`Scores::per_class_iou`] over the classes present only (`None` where no
    /// class is present). Not MonoScene's: print it named as such.
    pub miou_present: Option<f64>,
    /// MonoScene's `100 TP_c / (TP_c + FP_c + FN_c + 1e-5)` of classes `1..=C` (index 0 is
    /// class 1): 0 for an absent class.
    pub per_class_iou: Vec<f64>,
    /// Whether class `c` (index `c - 1`) is present: predicted or labelled on at least one
    /// scored voxel (`TP_c + FP_c + FN_c > 0`). An absent class scores 0.
    pub present: Vec<bool>,
}

fn percent(num: u64, den: u64) -> Option<f64> {
    (den > 0).then(|| 100.0 * num as f64 / den as f64)
}

impl Confusion {
    /// An empty matrix for labels `0..n_labels` (empty + C classes).
    ///
    /// # Panics
    /// If `n_labels` is 0 or above 255 (label 255 is reserved for unknown).
    pub fn new(n_labels: usize) -> Self {
        assert!(
            (1..=255).contains(&n_labels),
            "n_labels {n_labels} must be in 1..=255"
        );
        Self {
            n_labels,
            counts: vec![0; n_labels * n_labels],
        }
    }

    /// Number of labels including empty.
    pub fn n_labels(&self) -> usize {
        self.n_labels
    }

    /// `counts[gt][pred]`.
    pub fn count(&self, gt: usize, pred: usize) -> u64 {
        self.counts[gt * self.n_labels + pred]
    }

    /// Adds one frame: every voxel with `gt != 255` and `mask` true (all when `None`).
    pub fn add(
        &mut self,
        pred: &[u8],
        gt: &[u8],
        mask: Option<&[bool]>,
    ) -> Result<(), MetricsError> {
        let mismatch = MetricsError::LengthMismatch {
            pred: pred.len(),
            gt: gt.len(),
        };
        if pred.len() != gt.len() || mask.is_some_and(|m| m.len() != gt.len()) {
            return Err(mismatch);
        }
        let n = self.n_labels;
        // Validate first (vectorised maxima) so that a bad frame leaves the matrix untouched.
        let pred_max = pred.iter().copied().max().unwrap_or(0);
        if usize::from(pred_max) >= n {
            let label = pred
                .iter()
                .copied()
                .find(|&p| usize::from(p) >= n)
                .unwrap_or(pred_max);
            return Err(MetricsError::LabelOutOfRange {
                which: "prediction",
                label,
            });
        }
        let known = |g: u8| if g == UNKNOWN { 0 } else { g };
        let gt_max = gt.iter().map(|&g| known(g)).max().unwrap_or(0);
        if usize::from(gt_max) >= n {
            let label = gt
                .iter()
                .map(|&g| known(g))
                .find(|&g| usize::from(g) >= n)
                .unwrap_or(gt_max);
            return Err(MetricsError::LabelOutOfRange {
                which: "ground truth",
                label,
            });
        }
        // Branch-free counting: ground truth 255 (or a masked voxel) lands in a scratch row
        // past the matrix; four histograms, one per lane, break the store-to-load chains of
        // runs of equal labels.
        let scratch = n * n;
        let row_of: [u32; 256] = core::array::from_fn(|g| {
            if g == usize::from(UNKNOWN) {
                scratch as u32
            } else {
                (g * n) as u32
            }
        });
        let stride = n * n + n;
        let mut hist = vec![0u32; 4 * stride];
        let (h01, h23) = hist.split_at_mut(2 * stride);
        let (h0, h1) = h01.split_at_mut(stride);
        let (h2, h3) = h23.split_at_mut(stride);
        let slot = |i: usize, g: u8, p: u8| {
            let keep = mask.is_none_or(|m| m[i]);
            (if keep {
                row_of[usize::from(g)] as usize
            } else {
                scratch
            }) + usize::from(p)
        };
        let quads = pred.len() / 4;
        for q in 0..quads {
            let i = 4 * q;
            h0[slot(i, gt[i], pred[i])] += 1;
            h1[slot(i + 1, gt[i + 1], pred[i + 1])] += 1;
            h2[slot(i + 2, gt[i + 2], pred[i + 2])] += 1;
            h3[slot(i + 3, gt[i + 3], pred[i + 3])] += 1;
        }
        for i in 4 * quads..pred.len() {
            h0[slot(i, gt[i], pred[i])] += 1;
        }
        for lane in hist.chunks_exact(stride) {
            self.counts
                .iter_mut()
                .zip(&lane[..scratch])
                .for_each(|(c, &h)| *c += u64::from(h));
        }
        Ok(())
    }

    /// Adds another accumulator's counts (e.g. from another thread).
    ///
    /// # Panics
    /// If the label counts differ.
    pub fn merge(&mut self, other: &Confusion) {
        assert_eq!(
            self.n_labels, other.n_labels,
            "merging confusions of different class sets"
        );
        self.counts
            .iter_mut()
            .zip(&other.counts)
            .for_each(|(a, b)| *a += b);
    }

    /// Completion `(TP, FP, FN)` for occupied (label > 0) vs empty.
    pub fn completion_counts(&self) -> (u64, u64, u64) {
        let n = self.n_labels;
        let (mut tp, mut fp, mut fn_) = (0, 0, 0);
        for g in 0..n {
            for p in 0..n {
                let c = self.count(g, p);
                match (g > 0, p > 0) {
                    (true, true) => tp += c,
                    (false, true) => fp += c,
                    (true, false) => fn_ += c,
                    (false, false) => {}
                }
            }
        }
        (tp, fp, fn_)
    }

    /// Class `c`'s `(TP, FP, FN)`.
    pub fn class_counts(&self, c: usize) -> (u64, u64, u64) {
        let tp = self.count(c, c);
        let predicted: u64 = (0..self.n_labels).map(|g| self.count(g, c)).sum();
        let actual: u64 = (0..self.n_labels).map(|p| self.count(c, p)).sum();
        (tp, predicted - tp, actual - tp)
    }

    /// All scores, in percent.
    pub fn scores(&self) -> Scores {
        let (tp, fp, fn_) = self.completion_counts();
        let (per_class_iou, present): (Vec<f64>, Vec<bool>) = (1..self.n_labels)
            .map(|c| {
                let (tp, fp, fn_) = self.class_counts(c);
                let den = (tp + fp + fn_) as f64 + MONOSCENE_EPS;
                (100.0 * (tp as f64 / den), tp + fp + fn_ > 0)
            })
            .unzip();
        let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let present_ious: Vec<f64> = per_class_iou
            .iter()
            .zip(&present)
            .filter_map(|(&v, &p)| p.then_some(v))
            .collect();
        Scores {
            precision: percent(tp, tp + fp),
            recall: percent(tp, tp + fn_),
            iou: percent(tp, tp + fp + fn_),
            miou: mean(&per_class_iou),
            miou_present: mean(&present_ious),
            per_class_iou,
            present,
        }
    }
}

/// The range-wise protocol (supplementary Sec. 1.3, 7.3): XY-centred square crops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Range {
    /// `|x|, |y| <= 3.2 m`.
    Near,
    /// `|x|, |y| <= 6.4 m`.
    Mid,
    /// `|x|, |y| <= 12.8 m` (the full default footprint).
    Far,
    /// No restriction.
    All,
}

impl Range {
    /// Half-width of the crop in metres (`None` for [`Range::All`]).
    pub fn half_width(self) -> Option<f64> {
        match self {
            Self::Near => Some(3.2),
            Self::Mid => Some(6.4),
            Self::Far => Some(12.8),
            Self::All => None,
        }
    }
}

/// Voxels whose centroid lies in the XY-centred square `|x|, |y| <= half_width`, linear order.
pub fn range_mask(grid: &CartesianGrid, half_width: f64) -> Vec<bool> {
    (0..grid.len())
        .map(|n| {
            let c = grid.centroid(grid.unlinear(n));
            c.x.abs() <= half_width && c.y.abs() <= half_width
        })
        .collect()
}

/// [`range_mask`] as a centre ratio of the grid's XY half-extent (the paper's "centre ratio
/// 0.5" is +-6.4 m of the default +-12.8 m grid).
pub fn range_mask_ratio(grid: &CartesianGrid, ratio: f64) -> Vec<bool> {
    let half = grid.xy_half_extent();
    range_mask(grid, ratio * half)
}

/// The FoV-restricted evaluation: voxels whose centroid azimuth (right of forward,
/// `atan2(-y, x)`) lies in the forward-centred crop `[-fov/2, fov/2]` (radians; 360 deg keeps
/// all). The voxel column on the ego axis (`x = y = 0`) counts as forward.
pub fn fov_mask(grid: &CartesianGrid, fov: f64) -> Vec<bool> {
    (0..grid.len())
        .map(|n| {
            let c = grid.centroid(grid.unlinear(n));
            fov >= 2.0 * PI || atan2(-c.y, c.x).abs() <= 0.5 * fov
        })
        .collect()
}

/// `a AND b`, element-wise.
pub fn and_masks(a: &[bool], b: &[bool]) -> Vec<bool> {
    a.iter().zip(b).map(|(x, y)| *x && *y).collect()
}

/// Accuracy-efficiency trade-off `AET = mIoU x FPS` (mIoU in percent).
pub fn aet(miou: f64, fps: f64) -> f64 {
    miou * fps
}
