"""Fixtures for the voxel crate's tests, written with NumPy (independent of the Rust code).
Regenerate with: python3 tests/data/voxel/make_fixtures.py  (numpy >= 1.20)"""
import sys
from pathlib import Path

import numpy as np

here = Path(__file__).parent
sys.path.insert(0, str(here))
i, j, k = np.meshgrid(np.arange(64), np.arange(64), np.arange(8), indexing="ij")
vol = ((7 * i + 3 * j + k) % 11).astype(np.uint8)
vol[0, 0, 0] = 255
np.save(here / "label_64x64x8.npy", vol)
with open(here / "label_v2_4x5x6.npy", "wb") as f:
    np.lib.format.write_array(f, (np.arange(120) % 11).astype(np.uint8).reshape(4, 5, 6), version=(2, 0))
np.save(here / "fortran_4x5x6.npy", np.asfortranarray((np.arange(120) % 11).astype(np.uint8).reshape(4, 5, 6)))
np.save(here / "int16_4x5x6.npy", np.zeros((4, 5, 6), np.int16))
np.save(here / "depth_f4_3x4.npy", (np.arange(12, dtype=np.float32) * 0.5 + 0.25).reshape(3, 4))
np.save(here / "depth_u2_3x4.npy", (np.arange(12, dtype=np.uint16) * 1000).reshape(3, 4))

# Metrics: 5 random frames of 8x8x4 over 11 labels (H3O) with ignored (255) voxels, scored by
# the NumPy transcription of MonoScene's sscMetrics (`sscmetrics.py`, beside this file): with
# no mask, and with a MonoScene `nonempty` mask (`metrics_mask.npy`, 1 = scored). By
# construction, over the scored voxels: classes 1..6 are in both, class 7 only predicted (FP
# only), class 8 only in the ground truth (FN only), class 9 predicted only where the ground
# truth is 255 (so absent), class 10 nowhere (absent).
from sscmetrics import SSCMetrics  # noqa: E402

rng = np.random.default_rng(7)
n_labels = 11
shape = (5, 8, 8, 4)
gt = rng.integers(0, 7, shape).astype(np.uint8)  # 0..6
gt[rng.random(shape) < 0.05] = 8
gt[rng.random(shape) < 0.1] = 255
pred = np.where(rng.random(shape) < 0.6, gt, rng.integers(0, 8, shape)).astype(np.uint8)  # 0..7
pred[pred == 8] = 3
pred[gt == 255] = 9  # predictions at ignored voxels must not count
mask = (rng.random(shape) < 0.7).astype(np.uint8)
np.save(here / "metrics_pred.npy", pred)
np.save(here / "metrics_gt.npy", gt)
np.save(here / "metrics_mask.npy", mask)


def golden(nonempty):
    m = SSCMetrics(n_labels)
    for lo, hi in ((0, 2), (2, 4), (4, 5)):  # three batches, summed as MonoScene's eval loop does
        m.add_batch(pred[lo:hi], gt[lo:hi], None if nonempty is None else nonempty[lo:hi] == 1)
    s = m.get_stats()
    present = (m.tps + m.fps + m.fns)[1:] > 0
    lines = [
        "# MonoScene sscMetrics.SSCMetrics.get_stats (Cao & de Charette, CVPR 2022,",
        "# monoscene/loss/sscMetrics.py), in percent; written by make_fixtures.py via sscmetrics.py.",
        "# class c: 100 * iou_ssc[c] = 100 TP/(TP+FP+FN+1e-5); miou: 100 * iou_ssc_mean (classes 1..C);",
        "# miou_present: the mean over the classes with TP+FP+FN > 0 (not MonoScene's).",
    ]
    lines += [f"{k} {float(100 * s[k])!r}" for k in ("precision", "recall", "iou")]
    lines += [f"class {c} {float(100 * s['iou_ssc'][c])!r}" for c in range(1, n_labels)]
    lines.append("absent " + " ".join(str(c + 1) for c in np.flatnonzero(~present)))
    lines.append(f"miou {float(100 * s['iou_ssc_mean'])!r}")
    lines.append(f"miou_present {float(100 * np.mean(s['iou_ssc'][1:][present]))!r}")
    return "\n".join(lines) + "\n"


(here / "metrics_expected.txt").write_text(golden(None))
(here / "metrics_expected_masked.txt").write_text(golden(mask))
