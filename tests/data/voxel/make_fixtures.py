"""Fixtures for the voxel crate's tests, written with NumPy (independent of the Rust code).
Regenerate with: python3 tests/data/voxel/make_fixtures.py  (numpy >= 1.20)"""
from pathlib import Path

import numpy as np

here = Path(__file__).parent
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

# Metrics: 5 random frames of 8x8x4 over 11 labels (H3O) with ignored voxels, and the
# MonoScene metrics computed by plain NumPy (classes absent everywhere are undefined).
rng = np.random.default_rng(7)
n_labels = 11
preds, gts = [], []
for _ in range(5):
    gt = rng.integers(0, n_labels - 1, (8, 8, 4)).astype(np.uint8)  # class 10 never in gt
    gt[rng.random(gt.shape) < 0.1] = 255
    pred = np.where(rng.random(gt.shape) < 0.6, gt, rng.integers(0, n_labels - 2, gt.shape)).astype(np.uint8)
    pred[gt == 255] = rng.integers(0, n_labels - 2)  # predictions at ignored voxels must not count
    preds.append(pred)
    gts.append(gt)
np.save(here / "metrics_pred.npy", np.stack(preds))
np.save(here / "metrics_gt.npy", np.stack(gts))
p, g = np.stack(preds).ravel(), np.stack(gts).ravel()
valid = g != 255
p, g = p[valid], g[valid]
tp = np.sum((g > 0) & (p > 0)); fp = np.sum((g == 0) & (p > 0)); fn = np.sum((g > 0) & (p == 0))
lines = [f"precision {float(100 * tp / (tp + fp))!r}", f"recall {float(100 * tp / (tp + fn))!r}", f"iou {float(100 * tp / (tp + fp + fn))!r}"]
ious = []
for c in range(1, n_labels):
    tpc = np.sum((g == c) & (p == c)); fpc = np.sum((g != c) & (p == c)); fnc = np.sum((g == c) & (p != c))
    den = tpc + fpc + fnc
    lines.append(f"class {c} {'undefined' if den == 0 else repr(float(100 * tpc / den))}")
    if den:
        ious.append(100 * tpc / den)
lines.append(f"miou {float(np.mean(ious))!r}")
(here / "metrics_expected.txt").write_text("\n".join(lines) + "\n")
