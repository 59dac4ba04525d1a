"""NumPy/SciPy peer of `cargo xtask bench voxel`: the gated 3D mode filter (Eq. 7-9), the
small-component cleanup (6-connectivity) and the MonoScene metrics, written the way a
NumPy/SciPy user would (uniform_filter histograms, distance_transform_edt fallback,
ndimage.label, bincount), timed on the Rust side's data and compared with its outputs.

usage: voxel_numpy.py BENCH_DIR"""
import sys
from pathlib import Path

import numpy as np
from scipy import ndimage
from timing import median_ms

U = 255


def mode_filter(v, k=5, r_max=5):
    gate = v == U
    labels = [c for c in np.unique(v) if c != U]
    hist = np.stack([np.rint(ndimage.uniform_filter((v == c).astype(np.float32), size=k, mode="constant") * k**3) for c in labels])
    best = hist.max(0)
    arg = hist.argmax(0)
    ties = (hist == best).sum(0) > 1
    out = v.copy()
    chosen = gate & (best > 0) & ~ties
    out[chosen] = np.asarray(labels, np.uint8)[arg[chosen]]
    empty = gate & (best == 0)
    dist, idx = ndimage.distance_transform_edt(v == U, return_indices=True)
    fill = empty & (dist <= r_max)
    out[fill] = v[tuple(i[fill] for i in idx)]
    return out


SIX = ndimage.generate_binary_structure(3, 1)


def remove_small_components(v, min_size=8):
    out = v.copy()
    for c in np.unique(v):
        if c in (0, U):
            continue
        lab, _ = ndimage.label(v == c, structure=SIX)
        sizes = np.bincount(lab.ravel())
        small = sizes < min_size
        small[0] = False
        out[small[lab]] = 0
    return out


def metrics(pred, gt, n=11):
    valid = gt != U
    cm = np.bincount(gt[valid].astype(np.int64) * n + pred[valid], minlength=n * n).reshape(n, n)
    tp = np.diag(cm)
    # MonoScene's sscMetrics: IoU_c = TP / (TP + FP + FN + 1e-5), mIoU over all classes 1..n-1
    ious = [100 * (tp[c] / (cm[c].sum() + cm[:, c].sum() - tp[c] + 1e-5)) for c in range(1, n)]
    return cm, float(np.mean(ious))


def grid_centroids(levels=3):
    """Centroids of levels 0..levels of the 64x64x8 Cartesian grid and the 32x128x8 polar grid."""
    out = []
    for l in range(levels):
        f = 2**l
        d = 0.4 * f
        nx, nz = 64 // f, 8 // f
        c = lambda n, lo: lo + d * (np.arange(n) + 0.5)
        x, y, z = np.meshgrid(c(nx, -12.8), c(nx, -12.8), c(nz, -2.0), indexing="ij")
        out.append(("cart", np.stack([x, y, z], -1).reshape(-1, 3)))
        nr, na = 32 // f, 128 // f
        rho = (np.arange(nr) + 0.5) * (12.8 * np.sqrt(2) / nr)
        phi = -np.pi + (np.arange(na) + 0.5) * (2 * np.pi / na)
        r, a, zz = np.meshgrid(rho, phi, c(nz, -2.0), indexing="ij")
        out.append(("polar", np.stack([r * np.cos(a), r * np.sin(a), zz], -1).reshape(-1, 3)))
    return out


def tables(centroid_sets, width=1024, height=512, scales=(4, 8, 16)):
    """ER pixel of every centroid (azimuth right of forward, full sphere), FoV mask and the
    per-scale grid_sample index positions (u / s - 0.5, v / s - 0.5)."""
    result = []
    for _, p in centroid_sets:
        az = np.arctan2(-p[:, 1], p[:, 0])
        el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
        u = np.mod((az + np.pi) / (2 * np.pi), 1.0) * width
        v = (np.pi / 2 - el) / np.pi * height
        mask = (v >= 0) & (v <= height)
        per_scale = [np.stack([u / s - 0.5, v / s - 0.5], -1).astype(np.float32) for s in scales]
        result.append((mask, per_scale))
    return result


def main():
    d = Path(sys.argv[1])
    v = np.load(d / "mode_in.npy")
    print("mode_ms", median_ms(lambda: mode_filter(v), 5))
    print("mode_equal_fraction", float(np.mean(mode_filter(v) == np.load(d / "mode_rust.npy"))))

    noisy = np.load(d / "cc_in.npy")
    print("cc_ms", median_ms(lambda: remove_small_components(noisy), 5))
    print("cc_equal_fraction", float(np.mean(remove_small_components(noisy) == np.load(d / "cc_rust.npy"))))

    sets = grid_centroids()
    print("tables_ms", median_ms(lambda: tables(sets), 9))
    first = tables(sets)[0][1][0]
    print("tables_max_diff", float(np.max(np.abs(first - np.load(d / "tables_rust.npy")))))

    pred, gt = np.load(d / "metrics_pred.npy"), np.load(d / "metrics_gt.npy")
    print("metrics_ms", median_ms(lambda: metrics(pred, gt), 3))
    print("metrics_miou", metrics(pred, gt)[1])


if __name__ == "__main__":
    main()
