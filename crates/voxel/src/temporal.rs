//! Temporal aggregation by pose (the paper's "temporal average by GT pose", supplementary
//! Table 7): the class probabilities of past frames, warped into the current frame's grid with
//! the frames' poses, averaged with the current frame's.
//!
//! For voxel `v` of the current grid with centroid `c_v` (grid frame: X forward, Y left, Z up,
//! metres), `q_k = T_k^-1 T_cur c_v` is the same world point in past frame `k`'s grid
//! (`T = T_world<-grid`), and `idx(q_k) = floor((q_k - min) / d)` the voxel holding it
//! (supplementary Eq. 16: a nearest-voxel lookup, no interpolation). Then
//!
//! `p_avg(v) = (p_cur(v) + sum_{k in S_v} p_k(idx(q_k))) / (1 + |S_v|)`,
//!
//! with `S_v` the past frames whose grid holds `q_k`. A voxel no past frame's grid holds keeps
//! the current frame's probabilities.

use alloc::vec::Vec;
use core::fmt;

use glam::DAffine3;

use crate::CartesianGrid;

/// One frame's class probabilities over a grid and its pose.
#[derive(Clone, Copy, Debug)]
pub struct PosedProbabilities<'a> {
    /// `[X, Y, Z, C]` channels last (C order over the voxels, classes fastest).
    pub probs: &'a [f32],
    /// `T_world<-grid` of the frame.
    pub t_world_grid: DAffine3,
}

/// A probability buffer whose length is not `voxels x classes`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LengthMismatch {
    /// Which buffer: 0 the current frame, `k` the past frame `k - 1`, `usize::MAX` the output.
    pub which: usize,
    /// Its length.
    pub found: usize,
    /// `voxels x classes`.
    pub expected: usize,
}

impl fmt::Display for LengthMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "probability buffer {} holds {} values, the grid needs {}",
            self.which, self.found, self.expected
        )
    }
}

impl core::error::Error for LengthMismatch {}

/// Writes into `out` the average of `current` and the `past` frames warped into `current`'s
/// grid (module docs), `classes` values per voxel. Returns, per voxel, how many frames were
/// averaged (`1 + |S_v|`).
pub fn average_by_pose(
    grid: &CartesianGrid,
    classes: usize,
    current: PosedProbabilities<'_>,
    past: &[PosedProbabilities<'_>],
    out: &mut [f32],
) -> Result<Vec<u8>, LengthMismatch> {
    let expected = grid.len() * classes;
    let check = |which: usize, found: usize| {
        if found == expected {
            Ok(())
        } else {
            Err(LengthMismatch {
                which,
                found,
                expected,
            })
        }
    };
    check(0, current.probs.len())?;
    for (k, p) in past.iter().enumerate() {
        check(k + 1, p.probs.len())?;
    }
    check(usize::MAX, out.len())?;
    out.copy_from_slice(current.probs);
    let mut count = alloc::vec![1u8; grid.len()];
    let cur_from_past: Vec<DAffine3> = past
        .iter()
        .map(|p| p.t_world_grid.inverse() * current.t_world_grid)
        .collect();
    for (n, c) in grid.centroids().into_iter().enumerate() {
        let acc = &mut out[n * classes..(n + 1) * classes];
        for (m, p) in cur_from_past.iter().zip(past) {
            if let Some(idx) = grid.index(m.transform_point3(c)) {
                let s = grid.linear(idx) * classes;
                for (a, &v) in acc.iter_mut().zip(&p.probs[s..s + classes]) {
                    *a += v;
                }
                count[n] = count[n].saturating_add(1);
            }
        }
        if count[n] > 1 {
            let inv = 1.0 / f32::from(count[n]);
            acc.iter_mut().for_each(|a| *a *= inv);
        }
    }
    Ok(count)
}

/// Softmax over each run of `classes` values (channels-last logits -> probabilities), in place:
/// `p_c = exp(z_c - max z) / sum_j exp(z_j - max z)`.
pub fn softmax_in_place(values: &mut [f32], classes: usize) {
    for v in values.chunks_exact_mut(classes.max(1)) {
        let max = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0;
        for x in v.iter_mut() {
            *x = libm::expf(*x - max);
            sum += *x;
        }
        v.iter_mut().for_each(|x| *x /= sum);
    }
}
