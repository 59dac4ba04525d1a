//! Metrics against hand-computed confusion matrices and a NumPy fixture.

use voxel::metrics::{self, Confusion, MetricsError, Range};
use voxel::{CartesianGrid, npy};

fn close(a: Option<f64>, b: f64) -> bool {
    a.is_some_and(|a| (a - b).abs() < 1e-9)
}

#[test]
fn hand_computed_frame() {
    // Labels 0..3. gt:   0 0 1 1 2 2 255 1
    //               pred: 0 1 1 2 2 0   2 1
    let gt = [0, 0, 1, 1, 2, 2, 255, 1];
    let pred = [0, 1, 1, 2, 2, 0, 2, 1];
    let mut c = Confusion::new(3);
    c.add(&pred, &gt, None).unwrap();
    // Completion over the 7 valid voxels: TP = 4 (gt>0 & pred>0: idx 2,3,4,7), FP = 1 (idx 1),
    // FN = 1 (idx 5).
    assert_eq!(c.completion_counts(), (4, 1, 1));
    let s = c.scores();
    assert!(close(s.precision, 80.0) && close(s.recall, 80.0) && close(s.iou, 400.0 / 6.0));
    // Class 1: TP 2 (idx 2, 7), FP 1 (idx 1), FN 1 (idx 3) -> 50. Class 2: TP 1, FP 1, FN 1 -> 33.3.
    assert_eq!(c.class_counts(1), (2, 1, 1));
    assert!(close(s.per_class_iou[0], 50.0) && close(s.per_class_iou[1], 100.0 / 3.0));
    assert!(close(s.miou, (50.0 + 100.0 / 3.0) / 2.0));
}

#[test]
fn identical_volumes_score_100_and_255_never_counts() {
    let gt: Vec<u8> = (0..500)
        .map(|i| if i % 7 == 0 { 255 } else { (i % 5) as u8 })
        .collect();
    let mut pred = gt.clone();
    let mut c = Confusion::new(11);
    // Whatever is predicted where the ground truth is 255 does not matter.
    pred.iter_mut()
        .zip(&gt)
        .filter(|(_, g)| **g == 255)
        .for_each(|(p, _)| *p = 3);
    c.add(&pred, &gt, None).unwrap();
    let s = c.scores();
    assert!(
        close(s.precision, 100.0)
            && close(s.recall, 100.0)
            && close(s.iou, 100.0)
            && close(s.miou, 100.0)
    );
    // Classes 5..10 appear nowhere: undefined, not 0.
    assert_eq!(s.per_class_iou[5..], [None; 5]);
    let total: u64 = (0..11)
        .flat_map(|g| (0..11).map(move |p| (g, p)))
        .map(|(g, p)| c.count(g, p))
        .sum();
    assert_eq!(total, gt.iter().filter(|&&g| g != 255).count() as u64);
}

#[test]
fn bad_frames_are_errors_and_leave_counts_alone() {
    let mut c = Confusion::new(3);
    assert_eq!(
        c.add(&[0, 1], &[0], None),
        Err(MetricsError::LengthMismatch { pred: 2, gt: 1 })
    );
    assert_eq!(
        c.add(&[0, 7], &[0, 1], None),
        Err(MetricsError::LabelOutOfRange {
            which: "prediction",
            label: 7
        })
    );
    assert_eq!(
        c.add(&[0, 255], &[0, 1], None),
        Err(MetricsError::LabelOutOfRange {
            which: "prediction",
            label: 255
        })
    );
    assert_eq!(
        c.add(&[0, 1], &[0, 9], None),
        Err(MetricsError::LabelOutOfRange {
            which: "ground truth",
            label: 9
        })
    );
    assert_eq!(c, Confusion::new(3));
    assert!(c.scores().iou.is_none() && c.scores().miou.is_none());
}

#[test]
fn matches_the_numpy_fixture() {
    let pred = npy::read_label_volume(&frames(include_bytes!(
        "../../../tests/data/voxel/metrics_pred.npy"
    )));
    let gt = npy::read_label_volume(&frames(include_bytes!(
        "../../../tests/data/voxel/metrics_gt.npy"
    )));
    let (pred, gt) = (pred.unwrap(), gt.unwrap());
    let mut c = Confusion::new(11);
    // Accumulate frame by frame (5 frames of 8x8x4 = 256 voxels).
    for f in 0..5 {
        let r = f * 256..(f + 1) * 256;
        c.add(&pred.as_slice()[r.clone()], &gt.as_slice()[r], None)
            .unwrap();
    }
    let s = c.scores();
    for line in include_str!("../../../tests/data/voxel/metrics_expected.txt").lines() {
        let parts: Vec<&str> = line.split_whitespace().collect();
        match parts[..] {
            ["precision", v] => assert!(close(s.precision, v.parse().unwrap()), "{line}"),
            ["recall", v] => assert!(close(s.recall, v.parse().unwrap()), "{line}"),
            ["iou", v] => assert!(close(s.iou, v.parse().unwrap()), "{line}"),
            ["miou", v] => assert!(close(s.miou, v.parse().unwrap()), "{line}: {:?}", s.miou),
            ["class", c, "undefined"] => {
                assert_eq!(s.per_class_iou[c.parse::<usize>().unwrap() - 1], None)
            }
            ["class", c, v] => assert!(
                close(
                    s.per_class_iou[c.parse::<usize>().unwrap() - 1],
                    v.parse().unwrap()
                ),
                "{line}"
            ),
            _ => panic!("unexpected fixture line {line}"),
        }
    }
}

/// The fixture stacks frames as [5, 8, 8, 4]; view it as a rank-3 [40, 8, 4] array.
fn frames(bytes: &[u8]) -> Vec<u8> {
    let (header, data) = npy::parse(bytes).unwrap();
    assert_eq!(header.shape, [5, 8, 8, 4]);
    npy::write_label_volume(&voxel::LabelVolume::from_vec([40, 8, 4], data.to_vec()).unwrap())
}

#[test]
fn merging_equals_accumulating() {
    let (a, b) = ([0u8, 1, 2, 2, 1], [1u8, 1, 2, 0, 255]);
    let mut both = Confusion::new(3);
    both.add(&a, &b, None).unwrap();
    both.add(&b.map(|v| v.min(2)), &a, None).unwrap();
    let (mut x, mut y) = (Confusion::new(3), Confusion::new(3));
    x.add(&a, &b, None).unwrap();
    y.add(&b.map(|v| v.min(2)), &a, None).unwrap();
    x.merge(&y);
    assert_eq!(x, both);
}

#[test]
fn range_and_fov_masks() {
    let g = CartesianGrid::paper(0.4).unwrap();
    let count = |m: &[bool]| m.iter().filter(|&&v| v).count();
    // Near: |x|, |y| <= 3.2 -> 16 x 16 columns of 8; mid 32 x 32; far = the whole grid.
    assert_eq!(
        count(&metrics::range_mask(&g, Range::Near.half_width().unwrap())),
        16 * 16 * 8
    );
    assert_eq!(count(&metrics::range_mask(&g, 6.4)), 32 * 32 * 8);
    assert_eq!(count(&metrics::range_mask_ratio(&g, 0.5)), 32 * 32 * 8);
    assert_eq!(count(&metrics::range_mask(&g, 12.8)), g.len());
    // FoV 180 deg keeps the front half (x > 0): 32 x 64 columns; 360 keeps all; 100 deg keeps
    // the forward wedge |y| <= x tan(50 deg) (no centroid lies on its edges).
    let fov = |deg: f64| count(&metrics::fov_mask(&g, deg.to_radians()));
    assert_eq!(fov(180.0), 32 * 64 * 8);
    assert_eq!(fov(360.0), g.len());
    let quadrant = (0..64)
        .flat_map(|i| (0..64).map(move |j| (i, j)))
        .filter(|&(i, j)| {
            let (x, y) = (-12.6 + 0.4 * i as f64, -12.6 + 0.4 * j as f64);
            y.abs() <= x * 50f64.to_radians().tan()
        });
    assert_eq!(fov(100.0), quadrant.count() * 8);
    assert_eq!(metrics::aet(32.23, 14.30), 32.23 * 14.30);
    let masked = metrics::and_masks(&[true, true, false], &[true, false, true]);
    assert_eq!(masked, [true, false, false]);
}
