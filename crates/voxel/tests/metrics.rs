//! Metrics against hand-computed confusion matrices and a fixture scored by a NumPy
//! transcription of MonoScene's sscMetrics (`tests/data/voxel/sscmetrics.py`).

use voxel::metrics::{self, Confusion, MONOSCENE_EPS, MetricsError, Range};
use voxel::{CartesianGrid, npy};

fn close(a: Option<f64>, b: f64) -> bool {
    a.is_some_and(|a| (a - b).abs() < 1e-9)
}

/// MonoScene's per-class IoU in percent: `100 TP / (TP + FP + FN + 1e-5)`.
fn ssc_iou(tp: u64, den: u64) -> f64 {
    100.0 * tp as f64 / (den as f64 + 1e-5)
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
    // Class 1: TP 2 (idx 2, 7), FP 1 (idx 1), FN 1 (idx 3) -> 50. Class 2: TP 1, FP 1, FN 1 -> 33.3
    // (MonoScene's 1e-5 in each denominator).
    assert_eq!(c.class_counts(1), (2, 1, 1));
    assert_eq!(MONOSCENE_EPS, 1e-5);
    let (c1, c2) = (ssc_iou(2, 4), ssc_iou(1, 3));
    assert!((c1 - 50.0).abs() < 2e-4 && (c2 - 100.0 / 3.0).abs() < 2e-4);
    assert_eq!(s.per_class_iou, [c1, c2]);
    assert_eq!(s.present, [true, true]);
    assert!(close(s.miou, (c1 + c2) / 2.0) && close(s.miou_present, (c1 + c2) / 2.0));
}

#[test]
fn absent_classes_score_zero_and_count_in_the_miou() {
    // Labels 0..5 (classes 1..4). Class 1 right once, class 2 only predicted (FP), class 3
    // only predicted where the ground truth is 255 (absent), class 4 nowhere (absent).
    let gt = [1, 0, 255, 0];
    let pred = [1, 2, 3, 0];
    let mut c = Confusion::new(5);
    c.add(&pred, &gt, None).unwrap();
    let s = c.scores();
    let one = ssc_iou(1, 1);
    assert_eq!(s.per_class_iou, [one, 0.0, 0.0, 0.0]);
    assert_eq!(s.present, [true, true, false, false]);
    // MonoScene: mean over all four classes; the present mean over classes 1 and 2.
    assert!(close(s.miou, one / 4.0), "{s:?}");
    assert!(close(s.miou_present, one / 2.0), "{s:?}");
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
    assert!(close(s.precision, 100.0) && close(s.recall, 100.0) && close(s.iou, 100.0));
    // Classes 1..4 are perfect (100 up to MonoScene's 1e-5); classes 5..10 appear nowhere:
    // 0, and they count in the mIoU (MonoScene) but not in the present-classes mean.
    assert!(
        s.per_class_iou[..4]
            .iter()
            .all(|&v| (v - 100.0).abs() < 1e-4)
    );
    assert_eq!(s.per_class_iou[4..], [0.0; 6]);
    assert_eq!(s.present, [[true; 4].as_slice(), &[false; 6]].concat());
    let sum: f64 = s.per_class_iou.iter().sum();
    assert!(close(s.miou, sum / 10.0) && (s.miou.unwrap() - 40.0).abs() < 1e-4);
    assert!(close(s.miou_present, sum / 4.0) && (s.miou_present.unwrap() - 100.0).abs() < 1e-4);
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
    // Nothing scored: completion undefined, every class absent (MonoScene's mIoU 0).
    let s = c.scores();
    assert!(s.iou.is_none() && s.miou == Some(0.0) && s.miou_present.is_none());
    assert!(Confusion::new(1).scores().miou.is_none());
}

/// Checks `s` against a golden of `tests/data/voxel` (the sscMetrics transcription) to 1e-9
/// points (the target is 1e-3).
fn check_golden(s: &metrics::Scores, golden: &str) {
    let mut seen = 0;
    for line in golden.lines().filter(|l| !l.starts_with('#')) {
        let parts: Vec<&str> = line.split_whitespace().collect();
        let class = |c: &str| c.parse::<usize>().unwrap() - 1;
        match parts[..] {
            ["precision", v] => assert!(close(s.precision, v.parse().unwrap()), "{line}"),
            ["recall", v] => assert!(close(s.recall, v.parse().unwrap()), "{line}"),
            ["iou", v] => assert!(close(s.iou, v.parse().unwrap()), "{line}"),
            ["miou", v] => assert!(close(s.miou, v.parse().unwrap()), "{line}: {:?}", s.miou),
            ["miou_present", v] => assert!(
                close(s.miou_present, v.parse().unwrap()),
                "{line}: {:?}",
                s.miou_present
            ),
            ["class", c, v] => assert!(
                close(Some(s.per_class_iou[class(c)]), v.parse().unwrap()),
                "{line}: {}",
                s.per_class_iou[class(c)]
            ),
            ["absent", ..] => {
                let absent: Vec<usize> = parts[1..].iter().map(|c| class(c)).collect();
                for (i, &p) in s.present.iter().enumerate() {
                    assert_eq!(p, !absent.contains(&i), "class {}: {line}", i + 1);
                }
                assert!(!absent.is_empty(), "the fixture must have absent classes");
            }
            _ => panic!("unexpected fixture line {line}"),
        }
        seen += 1;
    }
    assert_eq!(seen, 3 + 10 + 3, "{golden}");
}

#[test]
fn matches_monoscene_sscmetrics_on_the_numpy_fixture() {
    let read = |bytes: &[u8]| npy::read_label_volume(&frames(bytes)).unwrap();
    let pred = read(include_bytes!("../../../tests/data/voxel/metrics_pred.npy"));
    let gt = read(include_bytes!("../../../tests/data/voxel/metrics_gt.npy"));
    let mask = read(include_bytes!("../../../tests/data/voxel/metrics_mask.npy"));
    let mask: Vec<bool> = mask.as_slice().iter().map(|&m| m == 1).collect();
    assert!(gt.as_slice().contains(&255) && mask.contains(&false));
    for (golden, masked) in [
        (
            include_str!("../../../tests/data/voxel/metrics_expected.txt"),
            false,
        ),
        (
            include_str!("../../../tests/data/voxel/metrics_expected_masked.txt"),
            true,
        ),
    ] {
        let mut c = Confusion::new(11);
        // Accumulate frame by frame (5 frames of 8x8x4 = 256 voxels).
        for f in 0..5 {
            let r = f * 256..(f + 1) * 256;
            let m = masked.then(|| &mask[r.clone()]);
            c.add(&pred.as_slice()[r.clone()], &gt.as_slice()[r], m)
                .unwrap();
        }
        check_golden(&c.scores(), golden);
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
