"""NumPy peer of `cargo xtask bench ocam`: the OCamCalib world2cam and a bilinear unwarp remap,
vectorised the way a NumPy user would write them (no cv2), timed on the same data as the Rust
side, and compared against the Rust outputs.

usage: ocam_numpy.py BENCH_DIR FISHEYE_CALIB PAL_CALIB EL_MIN EL_MAX R_INNER R_OUTER"""
import sys
from pathlib import Path

import numpy as np
from timing import median_ms


def load_calib(path):
    lines = [l for l in Path(path).read_text().splitlines() if l.strip() and not l.startswith("#")]
    ss = np.array([float(v) for v in lines[0].split()[1:]])
    invpol = np.array([float(v) for v in lines[1].split()[1:]])
    xc, yc = (float(v) for v in lines[2].split())
    c, d, e = (float(v) for v in lines[3].split())
    h, w = (int(v) for v in lines[4].split())
    return dict(ss=ss, invpol=invpol, xc=xc, yc=yc, c=c, d=d, e=e, h=h, w=w)


def world2cam(m, p):
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    norm = np.sqrt(x * x + y * y)
    theta = np.arctan(z / norm)
    rho = np.full_like(theta, m["invpol"][-1])
    for coef in m["invpol"][-2::-1]:
        rho = rho * theta + coef
    u = x / norm * rho
    v = y / norm * rho
    return np.stack([u * m["c"] + v * m["d"] + m["xc"], u * m["e"] + v + m["yc"]], axis=1)


def unwarp_table(m, width, height, el_min, el_max, r_in, r_out):
    """Bilinear taps for an ER panorama (azimuth -pi..pi right of forward, pixel centres)
    sampled from a PAL looking up (toolbox x = -X, y = +Y, z = -Z of the grid)."""
    u = (np.arange(width) + 0.5) / width * 2 * np.pi - np.pi
    v = el_max - (np.arange(height) + 0.5) / height * (el_max - el_min)
    az, el = np.meshgrid(u, v)
    grid = np.stack([np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    cam = grid * np.array([-1.0, 1.0, -1.0])
    px = world2cam(m, cam)
    row, col = px[:, 0], px[:, 1]
    inv_det = 1.0 / (m["c"] - m["d"] * m["e"])
    dr, dc = row - m["xc"], col - m["yc"]
    rho = np.hypot(inv_det * (dr - m["d"] * dc), inv_det * (-m["e"] * dr + m["c"] * dc))
    valid = (rho >= r_in) & (rho <= r_out) & (row >= -0.5) & (row <= m["h"] - 0.5) & (col >= -0.5) & (col <= m["w"] - 0.5)
    r0, c0 = np.floor(row), np.floor(col)
    fr, fc = (row - r0).astype(np.float32), (col - c0).astype(np.float32)
    # Zero padding: index a 1-pixel zero border around the image.
    r0, c0 = r0.astype(np.int64) + 1, c0.astype(np.int64) + 1
    wp = m["w"] + 2
    r0, c0 = np.clip(r0, 0, m["h"]), np.clip(c0, 0, m["w"])
    idx = [r0 * wp + c0, r0 * wp + c0 + 1, (r0 + 1) * wp + c0, (r0 + 1) * wp + c0 + 1]
    wts = [(1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc]
    wts = [np.where(valid, w_, 0.0).astype(np.float32)[:, None] for w_ in wts]
    return idx, wts


def main():
    bench_dir, fisheye, pal_calib = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
    el_min, el_max, r_in, r_out = (float(v) for v in sys.argv[4:8])
    m = load_calib(fisheye)
    pts = np.load(bench_dir / "points.npy")
    out = world2cam(m, pts)
    print("world2cam_ms", median_ms(lambda: world2cam(m, pts), 5))
    rust = np.load(bench_dir / "w2c_rust.npy")
    print("world2cam_max_diff_px", float(np.max(np.abs(out - rust))))

    pal = load_calib(pal_calib)
    raw = np.load(bench_dir / "pal_raw.npy")
    er_rust = np.load(bench_dir / "er_rust.npy")
    height, width = er_rust.shape[:2]
    idx, wts = unwarp_table(pal, width, height, el_min, el_max, r_in, r_out)

    def remap():
        padded = np.zeros((pal["h"] + 2, pal["w"] + 2, 3), np.float32)
        padded[1:-1, 1:-1] = raw
        flat = padded.reshape(-1, 3)
        acc = wts[0] * flat[idx[0]] + wts[1] * flat[idx[1]] + wts[2] * flat[idx[2]] + wts[3] * flat[idx[3]]
        return np.floor(acc + 0.5).astype(np.uint8).reshape(height, width, 3)

    er = remap()
    print("remap_ms", median_ms(remap, 21))
    diff = np.abs(er.astype(np.int16) - er_rust.astype(np.int16))
    print("remap_max_diff", int(diff.max()))
    print("remap_equal_fraction", float(np.mean(diff == 0)))


if __name__ == "__main__":
    main()
