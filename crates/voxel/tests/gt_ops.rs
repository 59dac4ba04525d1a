//! Ground-truth voxel operations (`voxel::gt`) on hand-built volumes, plus properties against
//! brute-force references.

use std::f64::consts::FRAC_PI_2;

use glam::{DAffine3, DQuat, DVec3};
use proptest::prelude::*;
use voxel::gt::{
    Frame, GtError, LabelledPoint, ModeFilter, Obb, PaintMode, VoteAccumulator, WeightedPoint,
    min_support, paint_obb, remove_singletons, remove_small_components, temporal_aggregate,
    weighted_vote,
};
use voxel::{CartesianGrid, EMPTY, LabelVolume, UNKNOWN};

const U: u8 = UNKNOWN;

/// A grid of unit voxels over `[0, N)`: voxel `[i, j, k]` has centroid `(i, j, k) + 0.5`.
fn unit_grid(dims: [usize; 3]) -> CartesianGrid {
    let max = DVec3::new(dims[0] as f64, dims[1] as f64, dims[2] as f64);
    CartesianGrid::new(DVec3::ZERO, max, 1.0).unwrap()
}

fn centre([i, j, k]: [usize; 3]) -> DVec3 {
    DVec3::new(i as f64, j as f64, k as f64) + 0.5
}

fn weighted(ijk: [usize; 3], label: u8, weight: f32) -> WeightedPoint {
    WeightedPoint {
        position: centre(ijk),
        label,
        weight,
    }
}

fn labelled(position: DVec3, label: u8) -> LabelledPoint {
    LabelledPoint { position, label }
}

fn volume(dims: [usize; 3], labels: &[u8]) -> LabelVolume {
    LabelVolume::from_vec(dims, labels.to_vec()).unwrap()
}

fn all_gated(v: &LabelVolume) -> Vec<bool> {
    vec![true; v.as_slice().len()]
}

// ---------------------------------------------------------------- Eq. 4: weighted vote

#[test]
fn weighted_vote_follows_weights_but_confidence_follows_counts() {
    let grid = unit_grid([2, 1, 1]);
    let points = [
        weighted([0, 0, 0], 1, 0.125),
        weighted([0, 0, 0], 1, 0.125),
        weighted([0, 0, 0], 1, 0.125),
        weighted([0, 0, 0], 2, 0.5),
    ];
    let vote = weighted_vote(grid, 3, &points, U).unwrap();
    // Weighted: class 1 sums 0.375, class 2 sums 0.5 -> 2. Unweighted conf = 3 / 4.
    assert_eq!(vote.labels.as_slice(), &[2, U]);
    assert_eq!(vote.confidence, vec![0.75, 0.0]);
    assert_eq!(vote.point_counts, vec![4, 0]);
}

#[test]
fn weighted_vote_ties_go_to_the_lowest_voted_label() {
    let grid = unit_grid([3, 1, 1]);
    let points = [
        // Equal weight sums: 3 and 2 tie, 2 wins.
        weighted([0, 0, 0], 3, 0.5),
        weighted([0, 0, 0], 2, 0.25),
        weighted([0, 0, 0], 2, 0.25),
        // All weights zero: the lowest label that has a point (4), never an unvoted 1.
        weighted([1, 0, 0], 5, 0.0),
        weighted([1, 0, 0], 4, 0.0),
        // One point: confidence 1.
        weighted([2, 0, 0], 6, 0.7),
    ];
    let vote = weighted_vote(grid, 6, &points, EMPTY).unwrap();
    assert_eq!(vote.labels.as_slice(), &[2, 4, 6]);
    assert_eq!(vote.confidence, vec![2.0 / 3.0, 0.5, 1.0]);
}

#[test]
fn points_outside_the_grid_are_ignored() {
    let grid = unit_grid([2, 2, 2]);
    let outside = [
        DVec3::new(-0.01, 0.5, 0.5),
        DVec3::new(2.0, 0.5, 0.5), // the upper bound is exclusive
        DVec3::new(0.5, 0.5, 2.5),
        DVec3::NAN,
    ];
    let points: Vec<_> = outside
        .iter()
        .map(|&p| WeightedPoint {
            position: p,
            label: 1,
            weight: 1.0,
        })
        .collect();
    let vote = weighted_vote(grid, 1, &points, U).unwrap();
    assert!(vote.point_counts.iter().all(|&n| n == 0));
    assert!(vote.labels.as_slice().iter().all(|&l| l == U));
    let mut votes = VoteAccumulator::new(grid, 1).unwrap();
    assert_eq!(votes.add(outside[1], 1), Ok(false));
    assert_eq!(votes.add(DVec3::splat(1.999), 1), Ok(true));
}

#[test]
fn bad_labels_weights_and_class_counts_are_errors() {
    let grid = unit_grid([1, 1, 1]);
    let vote = |label, weight| weighted_vote(grid, 3, &[weighted([0, 0, 0], label, weight)], U);
    for label in [EMPTY, 4, U] {
        assert_eq!(
            vote(label, 1.0),
            Err(GtError::LabelOutOfRange {
                label,
                n_classes: 3
            })
        );
    }
    assert_eq!(vote(1, -0.5), Err(GtError::BadWeight(-0.5)));
    assert!(matches!(vote(1, f32::NAN), Err(GtError::BadWeight(w)) if w.is_nan()));
    assert_eq!(
        vote(1, f32::INFINITY),
        Err(GtError::BadWeight(f32::INFINITY))
    );
    for n in [0, 255] {
        assert_eq!(
            VoteAccumulator::new(grid, n),
            Err(GtError::BadClassCount(n))
        );
    }
    assert!(VoteAccumulator::new(grid, 254).is_ok());
    let mut votes = VoteAccumulator::new(grid, 3).unwrap();
    assert_eq!(
        votes.vote(1, 1),
        Err(GtError::VoxelOutOfRange { voxel: 1, len: 1 })
    );
    assert_eq!(votes.histogram(1), None);
}

#[test]
fn low_confidence_flags_voted_voxels_strictly_below_the_threshold() {
    let grid = unit_grid([4, 1, 1]);
    let points = [
        weighted([0, 0, 0], 1, 1.0),
        weighted([0, 0, 0], 2, 1.0), // conf 0.5
        weighted([1, 0, 0], 1, 1.0), // conf 1
        weighted([3, 0, 0], 1, 1.0),
        weighted([3, 0, 0], 1, 1.0),
        weighted([3, 0, 0], 2, 1.0), // conf 2/3
    ];
    let vote = weighted_vote(grid, 2, &points, U).unwrap();
    // Voxel 2 has no points (conf 0) and is not flagged.
    assert_eq!(vote.low_confidence(0.7), vec![0, 3]);
    assert_eq!(vote.low_confidence(0.5), Vec::<usize>::new());
    assert_eq!(vote.low_confidence(1.01), vec![0, 1, 3]);
}

// ---------------------------------------------------------------- Eq. 17-18: minimum support

#[test]
fn min_support_takes_the_larger_of_count_and_density_floor() {
    // V = 0.5^3 = 0.125 m^3 exactly.
    let grid = CartesianGrid::new(DVec3::ZERO, DVec3::splat(1.0), 0.5).unwrap();
    let v = grid.voxel_volume();
    assert_eq!(v, 0.125);
    assert_eq!(min_support(4, None, v), 4);
    assert_eq!(min_support(4, Some(16.0), v), 4); // ceil(2) = 2 < 4
    assert_eq!(min_support(4, Some(48.0), v), 6); // 6 exactly: ceil does not round up
    assert_eq!(min_support(4, Some(49.0), v), 7); // ceil(6.125)
    assert_eq!(min_support(0, Some(0.0), v), 0);
    assert_eq!(min_support(4, Some(-100.0), v), 4);
    assert_eq!(min_support(4, Some(f64::NAN), v), 4);
    assert_eq!(min_support(4, Some(f64::INFINITY), v), usize::MAX);
    // The paper grid: 0.4 m voxels, 0.064 m^3; rho 100 -> ceil(6.4) = 7.
    let paper = CartesianGrid::paper(0.4).unwrap();
    assert_eq!(min_support(4, Some(100.0), paper.voxel_volume()), 7);
}

#[test]
fn majority_keeps_only_supported_voxels() {
    let grid = unit_grid([4, 1, 1]);
    let mut votes = VoteAccumulator::new(grid, 3).unwrap();
    let mut add = |i: usize, label: u8, times: usize| {
        for _ in 0..times {
            assert_eq!(votes.add(centre([i, 0, 0]), label), Ok(true));
        }
    };
    add(0, 2, 3);
    add(0, 1, 2); // 5 points, majority 2
    add(1, 3, 3); // 3 points
    add(2, 3, 2);
    add(2, 1, 2);
    add(2, 2, 2); // 6 points, three-way tie -> 1
    assert_eq!(votes.point_counts(), vec![5, 3, 6, 0]);
    assert_eq!(votes.histogram(2), Some(&[2, 2, 2][..]));
    assert_eq!(votes.majority(4, EMPTY).as_slice(), &[2, EMPTY, 1, EMPTY]);
    let tau = min_support(4, Some(6.0), grid.voxel_volume());
    assert_eq!(tau, 6);
    assert_eq!(
        votes.majority(tau, EMPTY).as_slice(),
        &[EMPTY, EMPTY, 1, EMPTY]
    );
    // Without any vote there is no majority, even with tau = 0.
    assert_eq!(votes.majority(0, U).as_slice(), &[2, 3, 1, U]);
}

// ---------------------------------------------------------------- Eq. 5-7: temporal aggregation

#[test]
fn temporal_aggregation_moves_points_with_the_pose() {
    let grid = unit_grid([3, 3, 1]);
    // A 90 deg turn about +Z, then 3 m along X: (0.5, 1.5, 0.5) -> (-1.5, 0.5, 0.5) -> (1.5, 0.5, 0.5).
    let pose = DAffine3::from_rotation_translation(
        DQuat::from_rotation_z(FRAC_PI_2),
        DVec3::new(3.0, 0.0, 0.0),
    );
    let points = [labelled(DVec3::new(0.5, 1.5, 0.5), 4)];
    let agg = temporal_aggregate(
        grid,
        4,
        &[Frame {
            pose,
            points: &points,
        }],
        U,
    )
    .unwrap();
    let moved = grid.linear([1, 0, 0]);
    let untransformed = grid.linear([0, 1, 0]);
    assert_eq!(agg.labels.as_slice()[moved], 4);
    assert_eq!(agg.labels.as_slice()[untransformed], U);
    let mask = agg.votes.quantization_mask();
    assert_eq!(mask.iter().filter(|&&empty| !empty).count(), 1);
    assert!(!mask[moved] && mask[untransformed]);
}

#[test]
fn every_frame_casts_one_vote_per_voxel() {
    let grid = unit_grid([2, 1, 1]);
    let at = centre([0, 0, 0]);
    let dense = [labelled(at, 1); 5];
    let sparse = [labelled(at, 2)];
    // Inside one frame the majority (2 of label 3 against 1 of label 1) is its vote.
    let mixed = [labelled(at, 1), labelled(at, 3), labelled(at, 3)];
    let frame = |points| Frame {
        pose: DAffine3::IDENTITY,
        points,
    };
    let agg = temporal_aggregate(
        grid,
        3,
        &[
            frame(&dense[..]),
            frame(&sparse[..]),
            frame(&sparse[..]),
            frame(&mixed[..]),
        ],
        U,
    )
    .unwrap();
    assert_eq!(agg.votes.histogram(0), Some(&[1, 2, 1][..]));
    assert_eq!(agg.labels.as_slice(), &[2, U]);
    assert_eq!(agg.votes.quantization_mask(), vec![false, true]);
}

#[test]
fn temporal_and_in_frame_ties_go_to_the_lowest_label() {
    let grid = unit_grid([1, 1, 1]);
    let at = centre([0, 0, 0]);
    let a = [labelled(at, 3), labelled(at, 2)]; // in-frame tie -> 2
    let b = [labelled(at, 1)];
    let frames = [
        Frame {
            pose: DAffine3::IDENTITY,
            points: &a,
        },
        Frame {
            pose: DAffine3::IDENTITY,
            points: &b,
        },
    ];
    let agg = temporal_aggregate(grid, 3, &frames, U).unwrap();
    assert_eq!(agg.votes.histogram(0), Some(&[1, 1, 0][..]));
    assert_eq!(agg.labels.as_slice(), &[1]);
    let bad = [labelled(DVec3::splat(100.0), 0)];
    let frames = [Frame {
        pose: DAffine3::IDENTITY,
        points: &bad,
    }];
    assert_eq!(
        temporal_aggregate(grid, 3, &frames, U),
        Err(GtError::LabelOutOfRange {
            label: 0,
            n_classes: 3
        })
    );
}

// ---------------------------------------------------------------- Eq. 7-9: gated mode filter

/// A 5 x 5 x 5 volume of `U` with `labels` placed at `[i, j, k]`.
fn cube_with(labels: &[([usize; 3], u8)]) -> LabelVolume {
    let mut v = LabelVolume::filled([5, 5, 5], U);
    for &(ijk, l) in labels {
        v.set(ijk, l);
    }
    v
}

fn only_centre_gated() -> Vec<bool> {
    let mut gate = vec![false; 125];
    gate[unit_grid([5, 5, 5]).linear([2, 2, 2])] = true;
    gate
}

#[test]
fn mode_filter_fills_a_gated_hole_with_the_unique_mode() {
    let v = cube_with(&[
        ([0, 0, 0], 4),
        ([4, 4, 4], 4),
        ([1, 2, 3], 4),
        ([2, 2, 1], 1),
        ([3, 3, 3], 1),
        ([2, 2, 3], EMPTY),
    ]);
    let out = ModeFilter::default()
        .apply(&v, &only_centre_gated())
        .unwrap();
    assert_eq!(out.get([2, 2, 2]), Some(4));
    let mut expected = v.clone();
    expected.set([2, 2, 2], 4);
    assert_eq!(out, expected);
}

#[test]
fn mode_filter_counts_empty_as_a_label() {
    let v = cube_with(&[([0, 0, 0], EMPTY), ([1, 1, 1], EMPTY), ([4, 4, 4], 3)]);
    let out = ModeFilter::default()
        .apply(&v, &only_centre_gated())
        .unwrap();
    assert_eq!(out.get([2, 2, 2]), Some(EMPTY));
}

#[test]
fn mode_filter_ties_keep_v_agg() {
    let tie = cube_with(&[
        ([0, 0, 0], 4),
        ([4, 4, 4], 4),
        ([2, 2, 1], 1),
        ([3, 3, 3], 1),
    ]);
    let out = ModeFilter::default()
        .apply(&tie, &only_centre_gated())
        .unwrap();
    assert_eq!(out, tie);
    // A gated voxel that holds a label counts itself; tied with one other label it stays.
    let labelled_tie = cube_with(&[([2, 2, 2], 7), ([0, 4, 0], 3)]);
    let out = ModeFilter::default()
        .apply(&labelled_tie, &only_centre_gated())
        .unwrap();
    assert_eq!(out, labelled_tie);
}

#[test]
fn mode_filter_sees_ties_across_label_blocks() {
    // Labels 2..=19 sit outside the centre's 5-cube: present (so 1 and 20 fall in different
    // 16-label blocks) but not counted.
    let dims = [9, 5, 5];
    let mut v = LabelVolume::filled(dims, U);
    for (n, label) in (2..=19u8).enumerate() {
        v.set([8, n % 5, n / 5], label);
    }
    v.set([0, 0, 0], 1);
    v.set([4, 4, 4], 20);
    let mut gate = vec![false; v.as_slice().len()];
    gate[unit_grid(dims).linear([2, 2, 2])] = true;
    let filter = ModeFilter::default();
    assert_eq!(filter.apply(&v, &gate).unwrap(), v);
    let mut twenty_leads = v.clone();
    twenty_leads.set([0, 4, 0], 20);
    assert_eq!(
        filter.apply(&twenty_leads, &gate).unwrap().get([2, 2, 2]),
        Some(20)
    );
    let mut one_leads = v.clone();
    one_leads.set([0, 4, 0], 1);
    assert_eq!(
        filter.apply(&one_leads, &gate).unwrap().get([2, 2, 2]),
        Some(1)
    );
}

#[test]
fn mode_filter_never_changes_ungated_voxels() {
    // A lone 9 among eight 2s: the mode around it is 2, but it is not gated.
    let mut v = LabelVolume::filled([3, 3, 1], 2);
    v.set([1, 1, 0], 9);
    v.set([0, 0, 0], U);
    let mut gate = vec![false; 9];
    let out = ModeFilter::new(3, 5, U).unwrap().apply(&v, &gate).unwrap();
    assert_eq!(out, v);
    gate[4] = true;
    gate[0] = true;
    let out = ModeFilter::new(3, 5, U).unwrap().apply(&v, &gate).unwrap();
    let mut expected = v.clone();
    expected.set([1, 1, 0], 2);
    expected.set([0, 0, 0], 2);
    assert_eq!(out, expected);
}

/// A line `[1, 1, n]` of labels.
fn line(labels: &[u8]) -> LabelVolume {
    volume([1, 1, labels.len()], labels)
}

fn gate_first(v: &LabelVolume) -> Vec<bool> {
    let mut gate = vec![false; v.as_slice().len()];
    gate[0] = true;
    gate
}

#[test]
fn empty_neighbourhood_falls_back_to_the_nearest_label_within_r_max() {
    let filter = ModeFilter::default(); // k = 5 reaches 2 voxels, r_max = 5 inclusive
    let at = |d: usize, label: u8| {
        let mut labels = vec![U; 12];
        labels[d] = label;
        filter
            .apply(&line(&labels), &gate_first(&line(&labels)))
            .unwrap()
            .as_slice()[0]
    };
    assert_eq!(at(3, 6), 6);
    assert_eq!(at(5, 6), 6);
    assert_eq!(at(6, 6), U);
    assert_eq!(at(11, 6), U);
    // The nearer of two labels wins.
    let mut labels = vec![U; 12];
    labels[5] = 8;
    labels[4] = 3;
    let v = line(&labels);
    assert_eq!(filter.apply(&v, &gate_first(&v)).unwrap().as_slice()[0], 3);
    // A smaller radius.
    let v = line(&[U, U, U, U, 5]);
    assert_eq!(
        ModeFilter::new(5, 3, U)
            .unwrap()
            .apply(&v, &gate_first(&v))
            .unwrap(),
        v
    );
    assert_eq!(
        ModeFilter::new(5, 4, U)
            .unwrap()
            .apply(&v, &gate_first(&v))
            .unwrap()
            .as_slice()[0],
        5
    );
}

#[test]
fn equidistant_fallback_prefers_the_lexicographically_smallest_offset() {
    let dims = [13, 13, 1];
    let mut gate = vec![false; 169];
    gate[unit_grid(dims).linear([6, 6, 0])] = true;
    let filter = ModeFilter::default();
    let fill = |labels: &[([usize; 3], u8)]| {
        let mut v = LabelVolume::filled(dims, U);
        for &(ijk, l) in labels {
            v.set(ijk, l);
        }
        filter.apply(&v, &gate).unwrap().get([6, 6, 0]).unwrap()
    };
    // Offsets (-3, 0, 0) < (0, -3, 0) < (0, 3, 0) < (3, 0, 0).
    assert_eq!(fill(&[([9, 6, 0], 2), ([3, 6, 0], 3)]), 3);
    assert_eq!(fill(&[([9, 6, 0], 3), ([3, 6, 0], 2)]), 2);
    assert_eq!(fill(&[([9, 6, 0], 2), ([6, 3, 0], 4), ([6, 9, 0], 5)]), 4);
    assert_eq!(fill(&[([9, 6, 0], 2), ([6, 9, 0], 5)]), 5);
    // Nearer beats order: (4, 0, 0) at distance 4 loses to (3, 1, 0) at sqrt(10).
    assert_eq!(fill(&[([2, 6, 0], 7), ([9, 7, 0], 1)]), 1);
}

#[test]
fn out_of_bounds_counts_as_unknown() {
    let filter = ModeFilter::default();
    // Constant U: the window of voxel 0 holds {1, 2}, a tie. A reflecting border would add
    // another 1 and pick it.
    let v = line(&[U, 1, 2, U, U]);
    assert_eq!(filter.apply(&v, &gate_first(&v)).unwrap(), v);
    // Constant U: {1, 1} -> 1. A wrapping border would add two 2s and tie.
    let v = line(&[U, 1, 1, U, 2, 2, 2]);
    assert_eq!(filter.apply(&v, &gate_first(&v)).unwrap().as_slice()[0], 1);
    // The fallback does not wrap either: the 4 is 6 voxels away, not 1 around the end.
    let v = line(&[U, U, U, U, U, U, 4]);
    assert_eq!(filter.apply(&v, &gate_first(&v)).unwrap(), v);
}

#[test]
fn filled_voxels_do_not_feed_each_other() {
    // k = 3 and r_max = 1: the fallback holds no offset outside the kernel, so only direct
    // neighbours of the 2 fill; an in-place filter would spread it down the whole line.
    let v = line(&[2, U, U, U]);
    let out = ModeFilter::new(3, 1, U)
        .unwrap()
        .apply(&v, &all_gated(&v))
        .unwrap();
    assert_eq!(out.as_slice(), &[2, 2, U, U]);
}

#[test]
fn the_ignore_label_is_a_parameter() {
    // With U = 9, the 255s are a class and the 9 is the hole.
    let v = line(&[9, 255, 255, 1]);
    let out = ModeFilter::new(5, 5, 9)
        .unwrap()
        .apply(&v, &gate_first(&v))
        .unwrap();
    assert_eq!(out.as_slice(), &[255, 255, 255, 1]);
}

#[test]
fn mode_filter_rejects_bad_kernels_radii_and_masks() {
    for k in [0, 2, 4, 41] {
        assert_eq!(ModeFilter::new(k, 5, U), Err(GtError::BadKernel(k)));
    }
    assert_eq!(ModeFilter::new(5, 33, U), Err(GtError::BadRadius(33)));
    assert_eq!(ModeFilter::new(5, 5, U).unwrap(), ModeFilter::default());
    assert_eq!(ModeFilter::default().kernel(), 5);
    assert_eq!(ModeFilter::default().unknown(), U);
    assert_eq!(ModeFilter::new(3, 7, 9).unwrap().r_max(), 7);
    let v = line(&[1, 2]);
    assert_eq!(
        ModeFilter::default().apply(&v, &[true]),
        Err(GtError::MaskLength {
            expected: 2,
            found: 1
        })
    );
}

/// Eq. 8-9 written out: scan the cube, scan the whole volume for the fallback.
fn reference_mode_filter(
    v: &LabelVolume,
    gate: &[bool],
    k: usize,
    r_max: usize,
    u: u8,
) -> LabelVolume {
    let dims = v.dims();
    let grid = unit_grid(dims);
    let h = (k / 2) as i64;
    let at = |ijk: [i64; 3]| -> Option<u8> {
        let inside = ijk.iter().zip(dims).all(|(&a, n)| a >= 0 && a < n as i64);
        inside.then(|| v.get(ijk.map(|a| a as usize)).unwrap())
    };
    let mut out = v.clone();
    for n in (0..v.as_slice().len()).filter(|&n| gate[n]) {
        let c = grid.unlinear(n).map(|a| a as i64);
        let mut hist = [0u32; 256];
        for di in -h..=h {
            for dj in -h..=h {
                for dk in -h..=h {
                    match at([c[0] + di, c[1] + dj, c[2] + dk]) {
                        Some(l) if l != u => hist[l as usize] += 1,
                        _ => {}
                    }
                }
            }
        }
        let top = *hist.iter().max().unwrap();
        out.as_mut_slice()[n] = if top == 0 {
            let mut best: Option<((i64, i64, i64, i64), u8)> = None;
            for m in 0..v.as_slice().len() {
                let p = grid.unlinear(m).map(|a| a as i64);
                let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
                let key = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2], d[0], d[1], d[2]);
                let l = v.as_slice()[m];
                if l != u && key.0 <= (r_max * r_max) as i64 && best.is_none_or(|(b, _)| key < b) {
                    best = Some((key, l));
                }
            }
            best.map_or(u, |(_, l)| l)
        } else if hist.iter().filter(|&&c| c == top).count() > 1 {
            v.as_slice()[n]
        } else {
            hist.iter().position(|&c| c == top).unwrap() as u8
        };
    }
    out
}

fn volume_strategy(labels: Vec<u8>) -> impl Strategy<Value = LabelVolume> {
    (1usize..7, 1usize..7, 1usize..6).prop_flat_map(move |(nx, ny, nz)| {
        prop::collection::vec(prop::sample::select(labels.clone()), nx * ny * nz)
            .prop_map(move |data| LabelVolume::from_vec([nx, ny, nz], data).unwrap())
    })
}

fn with_gate(v: LabelVolume) -> impl Strategy<Value = (LabelVolume, Vec<bool>)> {
    let len = v.as_slice().len();
    (Just(v), prop::collection::vec(any::<bool>(), len))
}

proptest! {
    #[test]
    fn mode_filter_matches_the_brute_force_reference(
        (v, gate) in volume_strategy(vec![EMPTY, 1, 2, 3, U, U, U, U]).prop_flat_map(with_gate),
        k in prop::sample::select(vec![1usize, 3, 5]),
        r_max in 0usize..5,
    ) {
        let out = ModeFilter::new(k, r_max, U).unwrap().apply(&v, &gate).unwrap();
        prop_assert_eq!(out, reference_mode_filter(&v, &gate, k, r_max, U));
    }

    #[test]
    fn mode_filter_matches_the_reference_with_many_labels(
        (v, gate) in volume_strategy((0..40u8).chain([U; 10]).collect()).prop_flat_map(with_gate),
    ) {
        let out = ModeFilter::default().apply(&v, &gate).unwrap();
        prop_assert_eq!(out, reference_mode_filter(&v, &gate, 5, 5, U));
    }

    #[test]
    fn mode_filter_never_changes_ungated_voxels_prop(
        (v, gate) in volume_strategy(vec![EMPTY, 1, 2, U, U]).prop_flat_map(with_gate),
    ) {
        let out = ModeFilter::default().apply(&v, &gate).unwrap();
        for (n, &g) in gate.iter().enumerate() {
            if !g {
                prop_assert_eq!(out.as_slice()[n], v.as_slice()[n]);
            }
        }
    }
}

// ---------------------------------------------------------------- Sec. 5.5: noise removal

#[test]
fn components_of_exactly_the_threshold_stay_smaller_ones_go() {
    let dims = [6, 6, 1];
    let mut v = LabelVolume::filled(dims, EMPTY);
    for j in 0..3 {
        v.set([0, j, 0], 3); // 3 voxels: stays with threshold 3
    }
    v.set([4, 4, 0], 3);
    v.set([5, 4, 0], 3); // 2 voxels: goes
    v.set([2, 0, 0], 5);
    v.set([3, 0, 0], 5);
    v.set([4, 0, 0], 5); // 3 voxels of another label: stays
    let mut out = v.clone();
    assert_eq!(remove_small_components(&mut out, 3, EMPTY), 2);
    let mut expected = v.clone();
    expected.set([4, 4, 0], EMPTY);
    expected.set([5, 4, 0], EMPTY);
    assert_eq!(out, expected);
    let mut out = v.clone();
    assert_eq!(remove_small_components(&mut out, 4, EMPTY), 8);
    assert!(out.as_slice().iter().all(|&l| l == EMPTY));
}

#[test]
fn diagonal_voxels_are_separate_components() {
    let dims = [3, 3, 3];
    let mut v = LabelVolume::filled(dims, EMPTY);
    v.set([0, 0, 0], 4);
    v.set([1, 1, 0], 4); // edge diagonal
    v.set([2, 2, 1], 4); // corner diagonal of the previous one
    // With 26-connectivity these would be one component of 3 and stay.
    let mut out = v.clone();
    assert_eq!(remove_small_components(&mut out, 2, EMPTY), 3);
    assert!(out.as_slice().iter().all(|&l| l == EMPTY));
    let mut out = v.clone();
    assert_eq!(remove_singletons(&mut out, EMPTY), 3);
    assert!(out.as_slice().iter().all(|&l| l == EMPTY));
    // A face neighbour joins them.
    v.set([1, 0, 0], 4);
    let mut out = v.clone();
    assert_eq!(remove_small_components(&mut out, 3, EMPTY), 1);
    assert_eq!(out.get([2, 2, 1]), Some(EMPTY));
    assert_eq!(out.get([1, 1, 0]), Some(4));
}

#[test]
fn different_labels_never_join() {
    let v = line(&[1, 2, 2, 1]);
    let mut out = v.clone();
    assert_eq!(remove_small_components(&mut out, 2, EMPTY), 2);
    assert_eq!(out.as_slice(), &[EMPTY, 2, 2, EMPTY]);
    let mut out = v.clone();
    assert_eq!(remove_singletons(&mut out, 9), 2);
    assert_eq!(out.as_slice(), &[9, 2, 2, 9]);
}

#[test]
fn empty_and_unknown_are_never_removed() {
    // An isolated EMPTY and UNKNOWN among objects; replacement 7 would make a change visible.
    let v = line(&[3, 3, EMPTY, 3, 3, U, 3, 3]);
    let mut out = v.clone();
    assert_eq!(remove_singletons(&mut out, 7), 0);
    assert_eq!(out, v);
    assert_eq!(remove_small_components(&mut out, 2, 7), 0);
    assert_eq!(out, v);
    assert_eq!(remove_small_components(&mut out, 1, 7), 0);
    assert_eq!(remove_small_components(&mut out, 0, 7), 0);
}

#[test]
fn a_replacement_label_does_not_merge_components() {
    // Voxel 3 is a lone 4 in the input and is removed (counted) although replacing the 5
    // beside it by 4 would connect it: components are those of the input.
    let v = line(&[4, 4, 5, 4, 5]);
    let mut out = v.clone();
    assert_eq!(remove_small_components(&mut out, 2, 4), 3);
    assert_eq!(out.as_slice(), &[4, 4, 4, 4, 4]);
    let mut out = v.clone();
    assert_eq!(remove_singletons(&mut out, 4), 3);
    assert_eq!(out.as_slice(), &[4, 4, 4, 4, 4]);
}

/// 6-connected component sizes of object labels, brute force; one entry per voxel.
fn component_sizes(v: &LabelVolume) -> Vec<usize> {
    let dims = v.dims();
    let grid = unit_grid(dims);
    let len = v.as_slice().len();
    let mut id: Vec<usize> = (0..len).collect();
    fn root(id: &mut [usize], mut n: usize) -> usize {
        while id[n] != n {
            n = id[n];
        }
        n
    }
    for n in 0..len {
        let [i, j, k] = grid.unlinear(n);
        for ijk in [[i + 1, j, k], [i, j + 1, k], [i, j, k + 1]] {
            if let Some(l) = v.get(ijk)
                && l == v.as_slice()[n]
            {
                let (a, b) = (root(&mut id, n), root(&mut id, grid.linear(ijk)));
                id[a] = b;
            }
        }
    }
    let roots: Vec<usize> = (0..len).map(|n| root(&mut id, n)).collect();
    roots
        .iter()
        .map(|r| roots.iter().filter(|&q| q == r).count())
        .collect()
}

proptest! {
    #[test]
    fn no_component_below_the_threshold_survives(
        v in volume_strategy(vec![EMPTY, EMPTY, 1, 1, 2, U]),
        min_size in 0usize..6,
    ) {
        let mut out = v.clone();
        let replaced = remove_small_components(&mut out, min_size, EMPTY);
        let sizes = component_sizes(&out);
        for (n, &l) in out.as_slice().iter().enumerate() {
            if l != EMPTY && l != U {
                prop_assert!(sizes[n] >= min_size);
            }
        }
        // Exactly the voxels of small components changed, each to EMPTY.
        let before = component_sizes(&v);
        let mut changed = 0;
        for ((&input, &output), &size) in v.as_slice().iter().zip(out.as_slice()).zip(&before) {
            let small = input != EMPTY && input != U && size < min_size;
            prop_assert_eq!(output, if small { EMPTY } else { input });
            changed += usize::from(small);
        }
        prop_assert_eq!(replaced, changed);
    }

    #[test]
    fn singleton_removal_is_removal_below_two(
        v in volume_strategy(vec![EMPTY, 1, 2, 3, U]),
        replacement in any::<u8>(),
    ) {
        let (mut a, mut b) = (v.clone(), v.clone());
        prop_assert_eq!(remove_singletons(&mut a, replacement), remove_small_components(&mut b, 2, replacement));
        prop_assert_eq!(a, b);
    }
}

// ---------------------------------------------------------------- Eq. 15 and 19: OBBs

#[test]
fn axis_aligned_obb_uses_half_extents_scale_and_margin() {
    let obb = Obb {
        pose: DAffine3::IDENTITY,
        half_extent: DVec3::new(2.0, 1.0, 0.5),
    };
    let none = DVec3::ZERO;
    assert!(obb.contains_scaled(DVec3::new(1.9, 0.0, 0.0), 1.0, none));
    assert!(obb.contains_scaled(DVec3::new(-1.9, -0.9, 0.45), 1.0, none));
    assert!(!obb.contains_scaled(DVec3::new(2.1, 0.0, 0.0), 1.0, none));
    assert!(!obb.contains_scaled(DVec3::new(0.0, 0.0, -0.6), 1.0, none));
    assert!(obb.contains_scaled(DVec3::new(2.1, 0.0, 0.0), 1.1, none)); // 2 * 1.1 = 2.2
    assert!(!obb.contains_scaled(DVec3::new(2.3, 0.0, 0.0), 1.1, none));
    let margin = DVec3::new(0.2, 0.0, 0.0);
    assert!(obb.contains_scaled(DVec3::new(2.15, 0.0, 0.0), 1.0, margin));
    assert!(!obb.contains_scaled(DVec3::new(0.0, 1.05, 0.0), 1.0, margin)); // margin is per axis
    // e * s + m: 1 * 1.2 + 0.1 = 1.3 along y.
    let both = DVec3::new(0.0, 0.1, 0.0);
    assert!(obb.contains_scaled(DVec3::new(0.0, 1.29, 0.0), 1.2, both));
    assert!(!obb.contains_scaled(DVec3::new(0.0, 1.31, 0.0), 1.2, both));
}

#[test]
fn rotated_obb_tests_in_the_box_frame() {
    // Box x along world +Y, centred at (10, 5, 0).
    let pose = DAffine3::from_rotation_translation(
        DQuat::from_rotation_z(FRAC_PI_2),
        DVec3::new(10.0, 5.0, 0.0),
    );
    let obb = Obb {
        pose,
        half_extent: DVec3::new(2.0, 1.0, 0.5),
    };
    let none = DVec3::ZERO;
    assert!(obb.contains_scaled(DVec3::new(10.0, 6.9, 0.0), 1.0, none)); // box x = 1.9
    assert!(!obb.contains_scaled(DVec3::new(10.0, 7.1, 0.0), 1.0, none));
    // World x = 11.5 is box y = -1.5: outside e_y = 1, though inside an unrotated box.
    let p = DVec3::new(11.5, 5.0, 0.0);
    assert!(!obb.contains_scaled(p, 1.0, none));
    assert!(
        Obb {
            pose: DAffine3::from_translation(pose.translation),
            ..obb
        }
        .contains_scaled(p, 1.0, none)
    );
    assert!(obb.contains_scaled(p, 1.6, none));
    assert!(!obb.contains_scaled(p, 1.4, none));
    assert!(obb.contains_scaled(p, 1.0, DVec3::new(0.0, 0.6, 0.0)));
    assert!(!obb.contains_scaled(p, 1.0, DVec3::new(0.6, 0.0, 0.0)));
    assert!(obb.contains_scaled(p, 1.2, DVec3::new(0.0, 0.35, 0.0))); // 1.2 + 0.35 >= 1.5
    assert!(!obb.contains_scaled(p, 1.2, DVec3::new(0.0, 0.25, 0.0)));
}

fn painted_scene() -> (CartesianGrid, LabelVolume, Obb) {
    let grid = unit_grid([8, 8, 4]);
    let mut v = LabelVolume::filled(grid.dims(), EMPTY);
    v.set([3, 2, 0], 9); // inside the ROI
    v.set([4, 3, 1], U); // inside the ROI
    v.set([6, 6, 3], 9); // outside
    // Centroids x in {2.5, 3.5, 4.5}, y in {2.5, 3.5}, z in {0.5, 1.5}: 12 voxels.
    let obb = Obb {
        pose: DAffine3::from_translation(DVec3::new(3.5, 3.0, 1.0)),
        half_extent: DVec3::new(1.2, 0.6, 0.9),
    };
    (grid, v, obb)
}

fn in_roi([i, j, k]: [usize; 3]) -> bool {
    (2..=4).contains(&i) && (2..=3).contains(&j) && k <= 1
}

#[test]
fn override_paints_the_whole_roi() {
    let (grid, mut v, obb) = painted_scene();
    let n = paint_obb(
        &mut v,
        &grid,
        &obb,
        1.0,
        DVec3::ZERO,
        6,
        PaintMode::Override,
    )
    .unwrap();
    assert_eq!(n, 12);
    for m in 0..grid.len() {
        let ijk = grid.unlinear(m);
        let expected = if in_roi(ijk) {
            6
        } else if ijk == [6, 6, 3] {
            9
        } else {
            EMPTY
        };
        assert_eq!(v.get(ijk), Some(expected), "{ijk:?}");
    }
}

#[test]
fn keep_paints_only_empty_voxels() {
    let (grid, mut v, obb) = painted_scene();
    let n = paint_obb(&mut v, &grid, &obb, 1.0, DVec3::ZERO, 6, PaintMode::Keep).unwrap();
    assert_eq!(n, 10);
    assert_eq!(v.get([3, 2, 0]), Some(9));
    assert_eq!(v.get([4, 3, 1]), Some(U));
    assert_eq!(v.get([2, 2, 0]), Some(6));
    assert_eq!(v.get([6, 6, 3]), Some(9));
    assert_eq!(v.as_slice().iter().filter(|&&l| l == 6).count(), 10);
    // A margin of 0.9 m in x reaches the centroids x = 1.5 and 5.5 (|dx| = 2 <= 1.2 + 0.9):
    // 20 voxels, 2 of them not empty. A scale of 1.5 (1.8 m) would not.
    let (grid, mut v, obb) = painted_scene();
    let wider = paint_obb(
        &mut v,
        &grid,
        &obb,
        1.0,
        DVec3::new(0.9, 0.0, 0.0),
        6,
        PaintMode::Keep,
    );
    assert_eq!(wider, Ok(18));
    assert_eq!(v.get([1, 2, 0]), Some(6));
    assert_eq!(v.get([5, 3, 1]), Some(6));
    let (grid, mut v, obb) = painted_scene();
    let scaled = paint_obb(&mut v, &grid, &obb, 1.5, DVec3::ZERO, 6, PaintMode::Keep);
    assert_eq!(scaled, Ok(10));
}

#[test]
fn painting_checks_the_volume_and_survives_degenerate_boxes() {
    let (grid, _, obb) = painted_scene();
    let mut wrong = LabelVolume::filled([8, 8, 3], EMPTY);
    assert_eq!(
        paint_obb(
            &mut wrong,
            &grid,
            &obb,
            1.0,
            DVec3::ZERO,
            6,
            PaintMode::Override
        ),
        Err(GtError::DimsMismatch {
            expected: [8, 8, 4],
            found: [8, 8, 3]
        })
    );
    let (grid, mut v, _) = painted_scene();
    let before = v.clone();
    for obb in [
        Obb {
            pose: DAffine3::from_scale(DVec3::ZERO),
            half_extent: DVec3::ONE,
        },
        Obb {
            pose: DAffine3::from_translation(DVec3::NAN),
            half_extent: DVec3::ONE,
        },
        Obb {
            pose: DAffine3::IDENTITY,
            half_extent: DVec3::splat(-1.0),
        },
        Obb {
            pose: DAffine3::from_translation(DVec3::splat(100.0)),
            half_extent: DVec3::ONE,
        },
    ] {
        assert_eq!(
            paint_obb(
                &mut v,
                &grid,
                &obb,
                1.0,
                DVec3::ZERO,
                6,
                PaintMode::Override
            ),
            Ok(0)
        );
    }
    assert_eq!(v, before);
    // A box larger than the grid paints all of it.
    let huge = Obb {
        pose: DAffine3::IDENTITY,
        half_extent: DVec3::splat(f64::INFINITY),
    };
    assert_eq!(
        paint_obb(&mut v, &grid, &huge, 1.0, DVec3::ZERO, 6, PaintMode::Keep),
        Ok(grid.len() - 3)
    );
}

fn obb_strategy() -> impl Strategy<Value = Obb> {
    (
        prop::array::uniform3(-1.0f64..9.0),
        prop::array::uniform3(-3.2f64..3.2),
        prop::array::uniform3(0.1f64..3.0),
    )
        .prop_map(|(t, [yaw, pitch, roll], e)| Obb {
            pose: DAffine3::from_rotation_translation(
                DQuat::from_euler(glam::EulerRot::ZYX, yaw, pitch, roll),
                DVec3::from_array(t),
            ),
            half_extent: DVec3::from_array(e),
        })
}

proptest! {
    #[test]
    fn painting_visits_exactly_the_voxels_a_full_scan_finds(
        obb in obb_strategy(),
        scale in 0.5f64..2.0,
        margin in prop::array::uniform3(0.0f64..0.5),
    ) {
        let grid = unit_grid([8, 7, 5]);
        let margin = DVec3::from_array(margin);
        let mut v = LabelVolume::filled(grid.dims(), EMPTY);
        let n = paint_obb(&mut v, &grid, &obb, scale, margin, 3, PaintMode::Override).unwrap();
        let mut expected = 0;
        for m in 0..grid.len() {
            let ijk = grid.unlinear(m);
            let inside = obb.contains_scaled(grid.centroid(ijk), scale, margin);
            prop_assert_eq!(v.get(ijk) == Some(3), inside);
            expected += usize::from(inside);
        }
        prop_assert_eq!(n, expected);
    }

    #[test]
    fn keep_mode_never_overwrites_non_empty(
        v in volume_strategy(vec![EMPTY, EMPTY, 1, 2, U]),
        obb in obb_strategy(),
    ) {
        let grid = unit_grid(v.dims());
        let mut out = v.clone();
        paint_obb(&mut out, &grid, &obb, 1.0, DVec3::ZERO, 7, PaintMode::Keep).unwrap();
        for (&before, &after) in v.as_slice().iter().zip(out.as_slice()) {
            prop_assert!(after == before || (before == EMPTY && after == 7));
        }
    }
}

// ---------------------------------------------------------------- shared vote properties

fn points_strategy() -> impl Strategy<Value = Vec<LabelledPoint>> {
    prop::collection::vec(
        (prop::array::uniform3(-0.5f64..4.5), 1u8..=4)
            .prop_map(|(p, label)| labelled(DVec3::from_array(p), label)),
        0..60,
    )
}

proptest! {
    #[test]
    fn one_identity_frame_equals_the_single_frame_vote(points in points_strategy()) {
        let grid = unit_grid([4, 3, 2]);
        let frames = [Frame { pose: DAffine3::IDENTITY, points: &points }];
        let agg = temporal_aggregate(grid, 4, &frames, U).unwrap();
        let unit: Vec<_> = points
            .iter()
            .map(|p| WeightedPoint { position: p.position, label: p.label, weight: 1.0 })
            .collect();
        let single = weighted_vote(grid, 4, &unit, U).unwrap();
        prop_assert_eq!(&agg.labels, &single.labels);
        let mask: Vec<bool> = single.point_counts.iter().map(|&n| n == 0).collect();
        prop_assert_eq!(agg.votes.quantization_mask(), mask);
    }

    #[test]
    fn a_rigid_motion_of_frame_and_grid_frame_cancels(
        points in points_strategy(),
        shift in prop::array::uniform3(-3i32..3),
    ) {
        // Points given in a frame shifted by whole voxels, with the pose that undoes it.
        let grid = unit_grid([4, 3, 2]);
        let shift = DVec3::new(shift[0] as f64, shift[1] as f64, shift[2] as f64);
        let moved: Vec<_> = points.iter().map(|p| labelled(p.position - shift, p.label)).collect();
        let frame = |pose, points| Frame { pose, points };
        let direct = temporal_aggregate(grid, 4, &[frame(DAffine3::IDENTITY, &points[..])], U).unwrap();
        let posed = temporal_aggregate(grid, 4, &[frame(DAffine3::from_translation(shift), &moved[..])], U).unwrap();
        prop_assert_eq!(direct, posed);
    }
}
