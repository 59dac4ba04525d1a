"""Tests of the training side: augmentation geometry, class weights, resume.

    /tmp/venv-torch/bin/python python/tests/test_train.py      # plain asserts
    pytest python/tests/test_train.py                          # or under pytest

The geometry is SPEC section 2: ER column c looks at azimuth 2 pi (c + 0.5) / W - pi, azimuth
grows to the RIGHT of forward; the grid is X forward, Y left (phi = atan2(y, x) = -azimuth).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from oneocc_ref import data as D  # noqa: E402
from oneocc_ref import train as T  # noqa: E402

LO, VOX = -12.8, 0.4  # the default grid: 64 x 64 in XY


def column_of(i: int, j: int, n: int, width: int) -> int:
    """The ER column that sees the centroid of voxel (i, j) of an n x n grid over [LO, -LO]."""
    x, y = LO + VOX * (i + 0.5), LO + VOX * (j + 0.5)
    az = -math.atan2(y, x)
    return int(math.floor((az + math.pi) / (2 * math.pi) * width)) % width


def one_voxel_scene(width=384, height=192, n=64, nz=8):
    """A volume with one voxel straight ahead-left (x = 6.2, y = 2.2 m) and an image whose
    only non-zero column is the one that sees it."""
    lab = np.zeros((n, n, nz), np.uint8)
    i, j, k = 47, 37, 4  # centroid (6.2, 2.2, -0.2): ahead (x > 0) and left (y > 0)
    lab[i, j, k] = 3
    img = np.zeros((height, width, 3), np.uint8)
    c = column_of(i, j, n, width)
    img[:, c] = 255
    assert c < width // 2, "ahead-left is left of the forward column"
    return img, lab


def occupied(lab):
    ijk = np.argwhere(lab > 0)
    assert len(ijk) == 1
    return tuple(int(v) for v in ijk[0])


def bright_column(img):
    cols = np.nonzero(img[0, :, 0])[0]
    assert len(cols) == 1
    return int(cols[0])


def test_mirror_maps_voxel_and_column():
    img, lab = one_voxel_scene()
    W, n = img.shape[1], lab.shape[0]
    i, j, k = occupied(lab)
    c = bright_column(img)
    mi, ml = D.mirror(img, lab)
    i2, j2, k2 = occupied(ml)
    # y -> -y: same x and z, mirrored Y index; the column mirrors about the forward boundary
    assert (i2, j2, k2) == (i, n - 1 - j, k)
    assert bright_column(mi) == W - 1 - c
    assert column_of(i2, j2, n, W) == bright_column(mi)  # image and volume agree
    assert bright_column(mi) >= W // 2  # now ahead-right
    assert ml[i2, j2, k2] == 3


def test_yaw90_maps_voxel_and_column():
    img, lab = one_voxel_scene()
    W, n = img.shape[1], lab.shape[0]
    i, j, k = occupied(lab)
    x, y = LO + VOX * (i + 0.5), LO + VOX * (j + 0.5)
    for q in (1, 2, 3):
        ri, rl = D.yaw90(img, lab, q)
        i2, j2, k2 = occupied(rl)
        assert k2 == k and rl[i2, j2, k2] == 3
        # content moves q quarter turns to the right: the grid turns by -q * 90 deg about Z
        a = -q * math.pi / 2
        xe, ye = x * math.cos(a) - y * math.sin(a), x * math.sin(a) + y * math.cos(a)
        assert abs(LO + VOX * (i2 + 0.5) - xe) < 1e-9 and abs(LO + VOX * (j2 + 0.5) - ye) < 1e-9, (q, i2, j2, xe, ye)
        assert bright_column(ri) == (bright_column(img) + q * W // 4) % W
        assert column_of(i2, j2, n, W) == bright_column(ri), q
    # q = 1 by hand: ahead-left (6.2, 2.2) -> (2.2, -6.2), i.e. right and a little ahead
    _, rl = D.yaw90(img, lab, 1)
    i2, j2, _ = occupied(rl)
    assert (round(LO + VOX * (i2 + 0.5), 6), round(LO + VOX * (j2 + 0.5), 6)) == (2.2, -6.2)
    # four quarter turns and two mirrors are the identity
    ri, rl = img, lab
    for _ in range(4):
        ri, rl = D.yaw90(ri, rl, 1)
    assert np.array_equal(ri, img) and np.array_equal(rl, lab)
    mi, ml = D.mirror(*D.mirror(img, lab))
    assert np.array_equal(mi, img) and np.array_equal(ml, lab)


def test_quadocc_turns_move_every_view_with_the_labels():
    """For the dual golden set-up (the simulator's PAL, 128x128, and an ER strip over -50..+10
    deg): after `turn_views`, the content of each voxel is where the projection tables say its
    new voxel is seen, in both views, at every scale, for the mirror and all quarter turns."""
    from safetensors import safe_open
    net = Path(__file__).resolve().parents[2] / "tests" / "data" / "net" / "dual"
    assert D.raw_symmetric(net / "calib_results.txt")
    cfg = json.loads((net / "config.json").read_text())
    with safe_open(str(net / "tables.safetensors"), "np") as f:
        meta = f.metadata()
        dims = [int(v) for v in meta["dims.cart.0"].split(",")]
        tables = {k: f.get_tensor(k) for k in f.keys()}
    n = int(np.prod(dims))
    index = np.arange(n).reshape(dims)
    checked = 0
    for flip in (False, True):
        for q in range(4):
            for v in ("er", "raw"):
                mask = tables[f"{v}.cart.0.mask"].astype(bool)
                for i, _ in enumerate(cfg["scales"]):
                    h, w = (int(t) for t in meta[f"feature_size.{v}.{i}"].split(","))
                    pos = tables[f"{v}.cart.0.{i}.positions"]
                    # coordinate images at the feature size: where does each pixel centre go?
                    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
                    img = np.stack([cols, rows, np.zeros_like(cols)], -1)
                    other = "raw" if v == "er" else "er"
                    moved, lab = D.turn_views({v: img, other: np.zeros((4, 4, 3))}, index, flip, q)
                    moved = moved[v]
                    old = lab.reshape(-1)  # new voxel n' holds the content of voxel old[n']
                    ok = mask & mask[old]
                    want, p = pos[ok].astype(np.float64), pos[old[ok]].astype(np.float64)
                    if v == "raw":
                        # old pixel (x, y) = moved[r', c'] now sits at (c', r'): an affine map
                        src = moved[..., :2].reshape(-1, 2).astype(np.float64)
                        dst = np.stack([cols, rows], -1).reshape(-1, 2).astype(np.float64)
                        a, *_ = np.linalg.lstsq(np.c_[src, np.ones(len(src))], dst, rcond=None)
                        err = np.abs(np.c_[p, np.ones(len(p))] @ a - want)
                    else:
                        # the strip's rows stay and its columns go x -> (s x + t) mod w
                        assert (moved[..., 1] == rows).all()
                        at = [int(np.flatnonzero(moved[0, :, 0] == x)[0]) for x in (0, 1)]
                        sign = (at[1] - at[0] + w // 2) % w - w // 2
                        assert abs(sign) == 1
                        dx = np.abs((sign * p[:, 0] + at[0]) % w - want[:, 0])
                        err = np.c_[np.minimum(dx, w - dx), np.abs(p[:, 1] - want[:, 1])]
                    assert err.max() < 1e-3, (flip, q, v, i, err.max())
                    checked += int(ok.sum())
    assert checked > 10000


def test_class_weight_formula():
    counts = np.array([100000.0, 1000.0, 0.0, 10.0, 1.0])
    w = D.class_weights(counts)
    for c in (0, 1, 3):
        assert abs(w[c] - 1.0 / math.log(counts[c] + 0.001)) < 1e-6
    assert abs(w[0] - 1 / math.log(100000.001)) < 1e-7  # 0.0868589
    assert abs(w[3] - 1 / math.log(10.001)) < 1e-6      # 0.434273
    # absent (and singleton) classes: counts clamped to 2, a finite positive weight
    assert abs(w[2] - 1 / math.log(2.001)) < 1e-6 and w[2] == w[4] == w.max()
    assert (w > 0).all()
    try:  # one formula on both sides
        from oneocc_ref.losses import class_weights_from_counts
        assert np.allclose(class_weights_from_counts(counts).numpy(), w)
    except ImportError:
        pass
    lab = np.array([[0, 0, 1], [255, 3, 3]], np.uint8)
    assert D.class_counts(lab, 4).tolist() == [2, 1, 0, 2]


def test_auto_exposure_gain_and_normalisation():
    # the hand-computed case of the Rust test (crates/model/tests/network.rs): two pixels of
    # luma 30.60 and 17.94, mean 24.27, gain 110 / 24.27
    rgb = np.array([[[20, 40, 10], [60, 0, 0]]], np.uint8)
    g = D.exposure_gain(rgb)
    assert abs(float(g) - 110.0 / 24.27) < 1e-6
    x = D.normalise(rgb, "auto")
    want = (np.minimum(rgb.astype(np.float64) * 110.0 / 24.27, 255.0) / 255.0 - D.MEAN) / D.STD
    assert np.abs(x - np.moveaxis(want, -1, -3)).max() < 1e-5
    assert D.exposure_gain(np.zeros((2, 5, 3), np.uint8)) == 16.0
    assert D.exposure_gain(np.full((2, 5, 3), 255, np.uint8)) == 0.5
    assert np.array_equal(D.normalise(rgb, "fixed"), D.normalise(rgb))
    from oneocc_ref.model import normalise as torch_normalise
    t = torch_normalise(torch.from_numpy(rgb), "auto")[0].numpy()
    assert np.array_equal(t, x)


def test_low_light_darkens_and_stays_8_bit():
    rng = np.random.default_rng(0)
    img = rng.integers(60, 255, (16, 32, 3)).astype(np.float32)
    for k in range(20):
        out = D.low_light(img.copy(), np.random.default_rng([1, k]))
        assert out.dtype == np.uint8 and out.shape == img.shape
        # light times <= 0.5, haze toward <= 40, sparse streaks: the mean at most halves + 40
        assert out.mean() < 0.5 * img.mean() + 40
    # deterministic per generator state (a resumed run sees the same pictures)
    a = D.low_light(img.copy(), np.random.default_rng([7]))
    b = D.low_light(img.copy(), np.random.default_rng([7]))
    assert np.array_equal(a, b)


def test_street_lamps_is_the_formula_and_wraps_across_the_seam():
    h, w = 24, 96
    img = np.random.default_rng(3).uniform(10, 250, (h, w, 3)).astype(np.float32)
    u, v = np.arange(w) + 0.5, np.arange(h) + 0.5
    for k in range(30):
        out = D.street_lamps(img, np.random.default_rng([4, k]))
        # the same draws by hand, in float64
        g = np.random.default_rng([4, k])
        light = np.broadcast_to(D.lamp_tint(g).astype(np.float64), (h, w, 3)).copy()
        for _ in range(int(g.integers(1, 7))):
            cu, cv = g.uniform(0, w), g.uniform(0.4 * h, h)
            su, sv = g.uniform(0.01, 0.08) * w, g.uniform(0.03, 0.2) * h
            gain = np.exp(g.uniform(0, np.log(20.0)))
            du = np.minimum(np.abs(u - cu), w - np.abs(u - cu))  # azimuth distance on the circle
            pool = np.exp(-((v[:, None] - cv) / sv) ** 2 / 2 - (du[None, :] / su) ** 2 / 2)
            light += gain * pool[..., None] * D.lamp_tint(g)
        assert np.abs(out - img * light).max() < 1e-3 * 255 * 21
        # the light is continuous across the ER seam: the step from column W-1 to column 0 is
        # no larger than the largest step between neighbouring columns inside the image
        lit = out / img
        seam = np.abs(lit[:, 0] - lit[:, -1]).max()
        assert seam <= np.abs(np.diff(lit, axis=1)).max() + 1e-4
    a = D.street_lamps(img, np.random.default_rng([9]))
    assert np.array_equal(a, D.street_lamps(img, np.random.default_rng([9])))


def test_rain_streaks_are_vertical_bright_cells():
    rgb = np.random.default_rng(5).integers(0, 30, (40, 64, 3)).astype(np.uint8)
    for k in range(20):
        out = D.rain_streaks(rgb, np.random.default_rng([6, k]))
        assert out.dtype == np.uint8 and out.shape == rgb.shape
        g = np.random.default_rng([6, k])
        tall = int(g.integers(2, 7))
        cells = g.random((-(-40 // tall), 64)) < g.uniform(0.005, 0.03)
        b = g.uniform(40, 120)
        streak = np.repeat(cells, tall, axis=0)[:40]
        assert np.array_equal(out[~streak], rgb[~streak])
        want = np.clip(np.rint(0.6 * rgb[streak].astype(np.float64) + b), 0, 255)
        assert np.abs(out[streak].astype(np.float64) - want).max() <= 1
        # a streak is far brighter than the dark scene it crosses
        assert np.all(out[streak] >= 40)


def test_fog_is_koschmieder_in_the_ray_range():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, (6, 8, 3)).astype(np.float32)
    r = np.tile(np.array([0.0, 1.0, 5.0, 10.0, 20.0, 50.0, 100.0, 250.0], np.float32), (6, 1))
    for k in range(20):
        out = D.fog(img, r, np.random.default_rng([2, k]))
        # the same draws by hand: k log-uniform [0.01, 0.12], airlight level x tint
        g = np.random.default_rng([2, k])
        ext = float(np.exp(g.uniform(np.log(0.01), np.log(0.12))))
        c = g.uniform(20.0, 220.0) * g.uniform(0.9, 1.1, 3)
        t = np.exp(-ext * r.astype(np.float64))[..., None]
        assert np.abs(out - (t * img + (1 - t) * c)).max() < 1e-3
        assert np.array_equal(out[:, 0], img[:, 0])  # range 0: no fog in front of the lens
        # farther pixels are nearer the airlight: |x' - c| = t |x - c| falls with r
        d = np.abs(out - c).mean(axis=(0, 2)) / np.abs(img - c).mean(axis=(0, 2))
        assert np.all(np.diff(d) < 0) and d[-1] < 0.1


def test_range_cache_sets_misses_to_max_range(tmp_path=None):
    tmp = Path(tmp_path or tempfile.mkdtemp())
    seq = tmp / "train" / "seq_0000"
    for sub in ("occupancy_gt", "panorama_rgb", "depth"):
        (seq / sub).mkdir(parents=True)
    from PIL import Image
    Image.fromarray(np.zeros((4, 8, 3), np.uint8)).save(seq / "panorama_rgb" / "000000.png")
    np.save(seq / "occupancy_gt" / "000000.npy", np.zeros((4, 4, 2), np.uint8))
    depth = np.full((4, 8), 3.0, np.float32)
    depth[0] = 0.0  # the top row saw only sky
    np.save(seq / "depth" / "000000.npy", depth)
    cache = D.build_cache(tmp / "train", 8, 4, verbose=False)
    rng = np.load(cache / "range.npy")
    assert rng.dtype == np.float16 and rng.shape == (1, 4, 8)
    assert np.all(rng[0, 0] == D.MAX_RANGE) and np.all(rng[0, 1:] == 3.0)
    # a split without depth caches no range, and asking it for fog is a clear error
    (seq / "depth" / "000000.npy").unlink()
    (seq / "depth").rmdir()
    import shutil
    shutil.rmtree(cache)
    assert not (D.build_cache(tmp / "train", 8, 4, verbose=False) / "range.npy").exists()
    cfg = {"er": {"width": 8, "height": 4}, "grid": {"min": [-1, -1, 0], "max": [1, 1, 1]}}
    try:
        D.H3OSplit(tmp / "train", cfg, augment=True, fog=0.5, verbose=False)
        raise AssertionError("fog without depth must fail")
    except FileNotFoundError as e:
        assert "depth" in str(e) and "--fog 0" in str(e)


def test_scores_match_the_eval_definitions():
    # rows = GT: 0 empty, 1, 2; class 3 in neither: MonoScene scores it 0 and counts it in the
    # mean (IoU_c = TP / (TP + FP + FN + 1e-5)); the present-classes mean leaves it out
    cm = torch.tensor([[5, 1, 0, 0], [2, 3, 1, 0], [0, 0, 4, 0], [0, 0, 0, 0]])
    s = T.scores(cm)
    tp, fp, fn = 3 + 1 + 4, 1, 2
    assert abs(s["iou"] - 100 * tp / (tp + fp + fn)) < 1e-9
    assert abs(s["per_class_iou"][0] - 100 * 3 / (6 + 4 - 3 + 1e-5)) < 1e-12
    assert abs(s["per_class_iou"][1] - 100 * 4 / (4 + 5 - 4 + 1e-5)) < 1e-12
    assert s["per_class_iou"][2] == 0.0
    both = s["per_class_iou"][0] + s["per_class_iou"][1]
    assert abs(s["miou"] - both / 3) < 1e-9
    assert abs(s["miou_present"] - both / 2) < 1e-9


def test_scores_equal_monoscene_sscmetrics_golden():
    # tests/data/voxel: 5 frames with 255 voxels and two absent classes, scored by the NumPy
    # transcription of MonoScene's sscMetrics (sscmetrics.py), with and without its mask
    d = Path(__file__).resolve().parents[2] / "tests" / "data" / "voxel"
    pred, gt, mask = (np.load(d / f"metrics_{k}.npy") for k in ("pred", "gt", "mask"))
    for name, m in (("metrics_expected.txt", None), ("metrics_expected_masked.txt", mask)):
        target = gt if m is None else np.where(m == 1, gt, 255).astype(np.uint8)
        cm = sum(T.confusion(torch.from_numpy(p), torch.from_numpy(t), 11) for p, t in zip(pred, target))
        s = T.scores(cm)
        seen = 0
        for line in (d / name).read_text().splitlines():
            if line.startswith("#"):
                continue
            key, *vals = line.split()
            if key == "class":
                got, want = s["per_class_iou"][int(vals[0]) - 1], float(vals[1])
            elif key == "absent":
                assert vals and all(s["per_class_iou"][int(c) - 1] == 0.0 for c in vals), line
                continue
            else:
                got, want = s[key], float(vals[0])
            assert abs(got - want) < 1e-9, (name, line, got)
            seen += 1
        assert seen == 3 + 10 + 2, name


def test_lr_schedule():
    assert abs(T.lr_factor(0.0) - 0.04) < 1e-12
    assert abs(T.lr_factor(0.05) - 1.0) < 1e-12
    assert abs(T.lr_factor(1.0) - 0.01) < 1e-12
    vals = [T.lr_factor(p / 100) for p in range(5, 101)]
    assert all(a >= b for a, b in zip(vals, vals[1:]))


# --- resume --------------------------------------------------------------------------------

TOY_CFG = {"er": {"width": 32, "height": 16, "elevation_deg": [-90.0, 90.0]},
           "grid": {"min": [-1.6, -1.6, -0.4], "max": [1.6, 1.6, 0.4], "voxel": 0.4, "levels": 3}}


def make_split(root: Path, seqs=2, frames=3, seed=0):
    from PIL import Image
    rng = np.random.default_rng(seed)
    for s in range(seqs):
        d = root / f"seq_{s:04d}"
        (d / "panorama_rgb").mkdir(parents=True)
        (d / "occupancy_gt").mkdir()
        for f in range(frames):
            Image.fromarray(rng.integers(0, 255, (32, 64, 3), dtype=np.uint8)).save(d / "panorama_rgb" / f"{f:06d}.png")
            np.save(d / "occupancy_gt" / f"{f:06d}.npy", rng.integers(0, 4, (8, 8, 2)).astype(np.uint8))


class ToyTask:
    """The OneOccTask seam over a tiny conv net: image -> [B, 4, 8, 8, 2] logits."""

    def __init__(self):
        torch.manual_seed(0)
        self.model = torch.nn.Sequential(torch.nn.Conv2d(3, 8, 3, padding=1), torch.nn.AdaptiveAvgPool2d((8, 8)),
                                         torch.nn.Conv2d(8, 8, 1))
        self.cfg_text = json.dumps(TOY_CFG)

    def loss(self, out, y):
        lg = self.logits(out)
        return torch.nn.functional.cross_entropy(lg, y, ignore_index=255), {}

    @staticmethod
    def logits(out):
        if isinstance(out, dict):
            return out["logits"]
        b = out.shape[0]
        return out.reshape(b, 4, 2, 8, 8).permute(0, 1, 3, 4, 2)


def toy_args(out: Path, **kw):
    a = dict(epochs=3, minutes=None, batch=2, lr=1e-2, wd=1e-4, clip=5.0, resume=False, seed=3, ckpt_minutes=100.0,
             log_every=1, max_steps=0, no_val=False, average=0.0, cpu_minutes=None)
    a.update(kw)
    return argparse.Namespace(**a)


def test_cpu_budget_counts_the_process_cpu_time_and_resumes():
    """`--cpu-minutes`: the run's progress is its own CPU time over the budget (not the wall
    clock), it stops there, and a resumed run goes on from the CPU time it had used."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_split(tmp / "train", seqs=1, frames=4)
        tr = D.H3OSplit(tmp / "train", TOY_CFG, verbose=False)
        quiet = lambda *a, **k: None  # noqa: E731
        (tmp / "a").mkdir()
        budget = 0.5 / 60  # half a second of CPU
        # the process's CPU clock, faked: 10 ms per reading, whatever the wall clock and the
        # thread count do (torch's threads make the real one run faster than the wall clock)
        clock = iter(np.arange(0.0, 1e6, 0.01))
        real, T.time.process_time = T.time.process_time, lambda: float(next(clock))
        try:
            sa = T.train(ToyTask(), tr, None, toy_args(tmp / "a", epochs=None, cpu_minutes=budget), tmp / "a", 4,
                         log=quiet)
        finally:
            T.time.process_time = real
        assert budget * 60 <= sa["cpu"] <= budget * 60 + 0.05, sa
        assert sa["step"] > 0
        ck = torch.load(tmp / "a" / "ckpt.pt", weights_only=False)
        assert ck["state"]["cpu"] == sa["cpu"]
        sb = T.train(ToyTask(), tr, None, toy_args(tmp / "a", epochs=None, cpu_minutes=2 * budget, resume=True),
                     tmp / "a", 4, log=quiet)
        assert sb["step"] > sa["step"] and sb["cpu"] >= 2 * budget * 60, sb


def test_resume_continues_from_the_saved_step():
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_split(tmp / "train", seqs=2, frames=4)
        make_split(tmp / "val", seqs=1, frames=2, seed=1)
        quiet = lambda *a, **k: None  # noqa: E731
        tr = D.H3OSplit(tmp / "train", TOY_CFG, augment=True, seed=3, verbose=False)
        va = D.H3OSplit(tmp / "val", TOY_CFG, verbose=False)
        assert len(tr) == 8 and tr.images.shape == (8, 16, 32, 3) and (tmp / "train" / ".cache_32x16").is_dir()

        # straight through: 3 epochs x 4 steps
        a = ToyTask()
        (tmp / "a").mkdir()
        sa = T.train(a, tr, va, toy_args(tmp / "a"), tmp / "a", 4, log=quiet)
        assert sa["step"] == 12 and sa["epoch"] == 3

        # stopped after 6 steps (mid epoch 1), then resumed in a fresh process-like state
        b = ToyTask()
        (tmp / "b").mkdir()
        sb = T.train(b, tr, va, toy_args(tmp / "b", max_steps=6), tmp / "b", 4, log=quiet)
        assert sb["step"] == 6 and sb["epoch"] == 1 and sb["pos"] == 2
        ck = torch.load(tmp / "b" / "ckpt.pt", weights_only=False)
        assert ck["state"]["step"] == 6 and "optimizer" in ck
        c = ToyTask()  # new weights: everything must come from the checkpoint
        seen = []
        sc = T.train(c, tr, va, toy_args(tmp / "b", resume=True), tmp / "b", 4, log=seen.append)
        assert any("resumed" in m and "step 6" in m for m in seen), seen
        assert sc["step"] == 12 and sc["epoch"] == 3
        steps = [h["step"] for h in sc["history"] if "loss" in h]
        assert steps == list(range(1, 13)), steps
        for (ka, va_), (kc, vc) in zip(a.model.state_dict().items(), c.model.state_dict().items()):
            assert ka == kc and torch.allclose(va_, vc, atol=1e-6), ka
        assert (tmp / "b" / "best.pt").is_file()


def test_augmentations_agree_with_rendered_data():
    """On a rendered sequence (the recipe's first training sequence when it is there, else one of
    12 frames rendered now with `target/release/oneocc sim` + `gt h3o`): GT voxels project onto
    pixels of their own class as often after mirror / yaw of both image and volume as before, and
    much less often when only the image is transformed."""
    import subprocess
    from PIL import Image
    root = Path(__file__).resolve().parents[2]
    seq = root / "data" / "h3o-syn" / "train" / "seq_0000"
    with tempfile.TemporaryDirectory() as tmp:
        if not ((seq / "depth").is_dir() and (seq / "semantic").is_dir()):
            binary = root / "target" / "release" / "oneocc"
            assert binary.is_file(), f"{binary}: build it first (`cargo build --release -p oneocc`)"
            data = Path(tmp) / "train"
            for cmd in (["sim", "--out", str(data), "--preset", "h3o", "--sequences", "1", "--frames", "12",
                         "--seed", "1001", "--size", "1024x512", "--time", "day", "--weather", "clear"],
                        ["gt", "h3o", "--data", str(data), "--res", "64"]):
                subprocess.run([str(binary), *cmd], check=True, capture_output=True)
            seq = data / "seq_0000"
        check_augmentations_on(seq, Image)


def check_augmentations_on(seq: Path, Image) -> None:

    def agree(sem, depth, lab):
        H, W = sem.shape
        i, j, k = np.nonzero((lab > 0) & (lab < 255))
        x, y, z = LO + VOX * (i + 0.5), LO + VOX * (j + 0.5), -2.0 + VOX * (k + 0.5)
        c = np.floor((-np.arctan2(y, x) + np.pi) / (2 * np.pi) * W).astype(int) % W
        r = np.clip(np.floor((np.pi / 2 - np.arctan2(z, np.hypot(x, y))) / np.pi * H).astype(int), 0, H - 1)
        vis = np.abs(depth[r, c] - np.sqrt(x * x + y * y + z * z)) < 0.35
        return float((sem[r, c][vis] == lab[i, j, k][vis]).mean())

    f = "000010"
    sem = np.asarray(Image.open(seq / "semantic" / f"{f}.png")).astype(np.float32)
    S = np.stack([sem, np.load(seq / "depth" / f"{f}.npy").astype(np.float32)], -1)
    lab = np.load(seq / "occupancy_gt" / f"{f}.npy")
    base = agree(S[..., 0], S[..., 1], lab)
    assert base > 0.9, base
    for s, l in [D.mirror(S, lab)] + [D.yaw90(S, lab, q) for q in (1, 2, 3)]:
        assert abs(agree(s[..., 0], s[..., 1], l) - base) < 0.01
    s, _ = D.mirror(S, lab)
    assert agree(s[..., 0], s[..., 1], lab) < base - 0.2
    s, _ = D.yaw90(S, lab, 1)
    assert agree(s[..., 0], s[..., 1], np.rot90(lab, 1, axes=(0, 1))) < base - 0.2


def test_weight_average_is_the_exponential_average_of_progress_and_resumes():
    """`--average T`: with T tiny the average is the last weights, with T huge the first; in
    between it differs from both, and a resumed run ends with the straight-through average."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_split(tmp / "train", seqs=2, frames=4)
        quiet = lambda *a, **k: None  # noqa: E731
        tr = D.H3OSplit(tmp / "train", TOY_CFG, augment=True, seed=3, verbose=False)

        def run(name, task=None, **kw):
            t = task or ToyTask()
            (tmp / name).mkdir(exist_ok=True)
            T.train(t, tr, None, toy_args(tmp / name, **kw), tmp / name, 4, log=quiet)
            return t, torch.load(tmp / name / "average.pt", weights_only=False)["model"]

        first = ToyTask().model.state_dict()
        last, near = run("near", average=1e-9)
        _, far = run("far", average=1e9)
        for k, v in last.model.state_dict().items():
            assert torch.allclose(near[k], v, atol=1e-6), k
            assert torch.allclose(far[k], first[k], atol=1e-6), k

        # by hand: 12 steps of progress 1/12 each with T = 1/4, so every step weighs
        # 1 - exp(-1/3) against the weights the optimizer has just made (seen at the next loss)
        class Recording(ToyTask):
            def loss(self, out, y):
                seen.append({k: v.detach().clone() for k, v in self.model.state_dict().items()})
                return super().loss(out, y)
        seen = []
        rec, mid = run("mid", Recording(), average=0.25)
        thetas = seen[1:] + [rec.model.state_dict()]
        assert len(thetas) == 12
        w = 1 - math.exp(-1 / 3)
        for k in mid:
            want = first[k].clone()
            for th in thetas:
                want = want + w * (th[k] - want) if want.is_floating_point() else th[k]
            assert torch.allclose(mid[k], want, atol=1e-6), k
            assert not torch.allclose(mid[k], last.model.state_dict()[k], atol=1e-4), k
            assert not torch.allclose(mid[k], first[k], atol=1e-4), k
        run("b", average=0.25, max_steps=5)
        _, resumed = run("b", average=0.25, resume=True)
        for k in mid:
            assert torch.allclose(resumed[k], mid[k], atol=1e-6), k
        assert T.exported_checkpoint(tmp / "mid") == tmp / "mid" / "average.pt"
        assert T.exported_checkpoint(tmp) == tmp / "ckpt.pt"


def test_calibration_noise_is_the_protocol_by_hand():
    """`calib_noise.perturb` on hand-computed points (W x H = 8 x 4, centre (4, 2), p = 0.5,
    r = 0.5: scale factor 1.25 about the centre; offsets p (a W, b H))."""
    from oneocc_ref.calib_noise import perturb
    uv = torch.tensor([[7.0, 3.0], [1.0, 3.9], [6.0, 1.0], [2.0, 2.0]], dtype=torch.float64)
    mask = torch.tensor([1.0, 1.0, 1.0, 0.0])
    ab = torch.tensor([[0.0, 0.0], [0.0, 0.5], [0.5, 0.0], [0.9, 0.9]], dtype=torch.float64)
    q, m = perturb(uv, mask, (8, 4), True, 0.5, 0.5, ab)
    # (7, 3) -> (7.75, 3.25): inside. (1, 3.9) -> (0.25, 4.375) + (0, 1) = (0.25, 5.375): leaves
    # the bottom, masked, v clipped to 4. (6, 1) -> (6.5, 0.75) + (2, 0) = (8.5, 0.75): wraps to
    # u = 0.5 on a full turn. The masked point stays where it was.
    assert torch.allclose(q, torch.tensor([[7.75, 3.25], [0.25, 4.0], [0.5, 0.75], [2.0, 2.0]],
                                          dtype=torch.float64)), q
    assert m.tolist() == [1.0, 0.0, 1.0, 0.0]
    q, m = perturb(uv, mask, (8, 4), False, 0.5, 0.5, ab)  # no wrap: u = 8.5 leaves, clipped to 8
    assert q[2].tolist() == [8.0, 0.75] and m.tolist() == [1.0, 0.0, 0.0, 0.0]
    q, m = perturb(uv, mask, (8, 4), True, 0.0, 0.7, ab)  # p = 0: nothing moves
    assert torch.equal(q, uv) and torch.equal(m, mask)


def test_calibration_noise_augment_draws_per_step_and_restores_exactly():
    """`CalibNoiseAugment` on the tiny model's tables: a draw moves visible voxels by about the
    ratio (extrinsic: mean |offset| = p W / 2 in u), is the same for the same (seed, step) and
    differs between steps; restore gives the clean buffers bit for bit; raw views are refused."""
    from oneocc_ref.calib_noise import CalibNoiseAugment
    from oneocc_ref.config import load_config
    from oneocc_ref.model import OneOcc, _buf
    from oneocc_ref.tables import Tables
    root = Path(__file__).resolve().parents[2]
    cfg = load_config(root / "configs" / "tiny.json")
    model = OneOcc(cfg, Tables.synthetic(cfg, seed=0))
    clean = {k: v.clone() for k, v in model.named_buffers()}
    aug = CalibNoiseAugment(model, 0.05, "extrinsic")
    key, mkey = _buf("er.cart.0.0.positions"), _buf("er.cart.0.mask")
    aug.draw(7, 3)
    a = getattr(model, key).clone()
    vis = clean[mkey] > 0
    s0 = cfg.scales[0]
    du = ((a - clean[key])[vis, 0] * s0).abs()
    W, H = cfg.view_size("er")
    du = torch.minimum(du, W - du)  # wrapped across the seam
    assert abs(float(du.mean()) - 0.05 * W / 2) < 0.05 * 0.05 * W, float(du.mean())
    aug.draw(7, 3)
    assert torch.equal(getattr(model, key), a)
    aug.draw(7, 4)
    assert not torch.equal(getattr(model, key), a)
    aug.restore()
    for k, v in model.named_buffers():
        assert torch.equal(v, clean[k]), k
    dual = load_config(root / "configs" / "tiny-quadocc.json")
    try:
        CalibNoiseAugment(OneOcc(dual, Tables.synthetic(dual, seed=0)), 0.05)
    except ValueError as e:
        assert "raw view" in str(e)
    else:
        raise AssertionError("a raw view was accepted")


def test_init_loads_the_matching_tensors_of_a_shipped_model():
    """`--init`: the shipped tiny model's weights load whole into the tiny config's model (equal
    tensors); into tiny-quadocc (another class set, a second encoder) only the tensors whose names
    and shapes match, the head and the raw encoder left as they were; an unrelated file is
    refused."""
    from oneocc_ref.config import load_config
    from oneocc_ref.export import read_state
    from oneocc_ref.model import OneOcc
    root = Path(__file__).resolve().parents[2]
    shipped = root / "models" / "tiny" / "weights.safetensors"
    sd = read_state(shipped)
    model = OneOcc(load_config(root / "configs" / "tiny.json"))
    msg = T.init_from(model, shipped)
    n = sum(not k.endswith("num_batches_tracked") for k in model.state_dict())
    assert msg.startswith(f"--init {shipped}: {n} of {n} tensors") and "left" not in msg, msg
    for k, v in model.state_dict().items():
        if k in sd:
            assert torch.equal(v, sd[k]), k
    dual = OneOcc(load_config(root / "configs" / "tiny-quadocc.json"))
    before = {k: v.clone() for k, v in dual.state_dict().items()}
    msg = T.init_from(dual, shipped)
    assert "left at their initialisation" in msg, msg
    loaded = [k for k in before if k in sd and sd[k].shape == before[k].shape]
    assert loaded and all(torch.equal(dual.state_dict()[k], sd[k]) for k in loaded)
    head = [k for k in before if k.startswith(("decoder3d.head.", "decoder3d.aux."))]
    assert head and all(torch.equal(dual.state_dict()[k], before[k]) for k in head)
    assert all(torch.equal(dual.state_dict()[k], before[k]) for k in before if k.startswith("encoders.raw."))
    with tempfile.TemporaryDirectory() as tmp:
        from safetensors.torch import save_file
        other = Path(tmp) / "other.safetensors"
        save_file({"something.else": torch.zeros(3)}, str(other))
        try:
            T.init_from(model, other)
        except SystemExit as e:
            assert "no tensor matches" in str(e), e
        else:
            raise AssertionError("an unrelated file was accepted")


def test_recipe_commands_per_preset():
    """The recipes run what docs/dataset.md lists: H3O unchanged, QuadOcc with its layout's GT."""
    from oneocc_ref import recipe as R
    out = Path("/d")
    sim, gt = R.split_commands("B", out, "heldout", "full", True, "h3o")
    assert sim == ["B", "sim", "--out", "/d/heldout", "--preset", "h3o", "--sequences", "4", "--frames", "40",
                   "--seed", "3003", "--size", "1024x512", "--time", "night", "--weather", "fog,rain"]
    assert gt == ["B", "gt", "h3o", "--data", "/d/heldout", "--res", "64"]
    sim, gt = R.split_commands("B", out, "heldout", "full", True, "quadocc")
    assert sim == ["B", "sim", "--out", "/d/heldout", "--preset", "quadocc", "--sequences", "4", "--frames", "40",
                   "--seed", "3003", "--size", "1440x240", "--time", "night", "--weather", "rain"]
    assert gt == ["B", "gt", "quadocc", "--data", "/d/heldout"]
    assert list(R.PRESETS["quadocc"]) == ["train", "val", "night", "heldout"]
    assert R.PRESETS["quadocc"]["night"][0] == R.PRESETS["quadocc"]["heldout"][0]  # the same scenes


def test_recipe_shards_together_are_the_unsharded_dataset():
    """`recipe --shard 0/2` and `--shard 1/2` into one root write, file for file and byte for
    byte, what one unsharded run writes (sim and ground truth; the preset shrunk to three
    two-frame 64x32 sequences). Needs `target/release/oneocc` (built by `cargo xtask test`)."""
    from oneocc_ref import recipe as R
    binary = Path(__file__).resolve().parents[2] / "target" / "release" / "oneocc"
    assert binary.is_file(), f"{binary}: build it first (`cargo build --release -p oneocc`)"
    saved = R.PRESETS["h3o"], R.SIZES["h3o"]
    R.PRESETS["h3o"] = {"train": (1001, ["day"], ["clear"], {"small": (3, 2), "full": (3, 2)})}
    R.SIZES["h3o"] = "64x32"
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            base = ["--oneocc", str(binary), "--scale", "small"]
            assert R.main([*base, "--out", str(tmp / "whole")]) == 0
            for shard in ("1/2", "0/2"):
                assert R.main([*base, "--out", str(tmp / "parts"), "--shard", shard]) == 0

            def tree(root: Path) -> dict:
                return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
                        if p.is_file() and p.parent != root}

            whole, parts = tree(tmp / "whole"), tree(tmp / "parts")
            assert any("occupancy_gt" in k for k in whole) and len(whole) > 20, sorted(whole)[:5]
            assert whole.keys() == parts.keys() and whole == parts
            rec = json.loads((tmp / "parts" / "splits.shard-1-of-2.json").read_text())
            assert [s["sequence"] for s in rec["splits"]["train"]["sequences"]] == ["seq_0001"]
            assert rec["splits"]["train"]["shard"] == [1, 2]
    finally:
        R.PRESETS["h3o"], R.SIZES["h3o"] = saved


def test_view_dropout_removes_one_view_per_dropped_sample():
    """`--view-dropout p` on the dual model: each sample drops the ER view with probability p,
    else the raw view with p, never both (frequencies over 4000 draws); a sample whose ER view
    is dropped gives the same logits whatever its ER image, one that keeps it does not (the
    BatchNorms in eval mode, so samples do not see each other); eval mode drops nothing."""
    from oneocc_ref.config import load_config
    from oneocc_ref.model import OneOcc
    from oneocc_ref.tables import Tables
    root = Path(__file__).resolve().parents[2]
    cfg = load_config(root / "configs" / "tiny-quadocc.json")
    net = OneOcc(cfg, Tables.synthetic(cfg, seed=0))
    net.view_dropout = 0.25
    net.train()
    torch.manual_seed(0)
    keep = net.view_keep(4000)
    assert keep.shape == (4000, 2) and bool((keep.sum(dim=1) >= 1).all())
    dropped = 1 - keep.mean(dim=0)
    assert torch.allclose(dropped, torch.tensor([0.25, 0.25]), atol=0.03), dropped
    for m in net.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.eval()
    g = torch.Generator().manual_seed(1)
    B = 6
    (we, he), (wr, hr) = cfg.view_size("er"), cfg.view_size("raw")
    raw = torch.rand(B, 3, hr, wr, generator=g)
    er_a, er_b = torch.rand(B, 3, he, we, generator=g), torch.rand(B, 3, he, we, generator=g)
    torch.manual_seed(5)
    keep = net.view_keep(B)
    assert 0 < int(keep[:, 0].sum()) < B, keep  # this seed drops the ER view of some samples only
    with torch.no_grad():
        torch.manual_seed(5)
        a = net(er=er_a, raw=raw)["logits"]
        torch.manual_seed(5)
        b = net(er=er_b, raw=raw)["logits"]
        for i in range(B):
            same = torch.equal(a[i], b[i])
            assert same == (keep[i, 0] == 0), (i, keep[i], same)
        net.eval()
        assert net.view_keep(B) is None
        assert not torch.equal(net(er=er_a, raw=raw)["logits"], net(er=er_b, raw=raw)["logits"])


def test_cache_index_is_never_seen_half_written(tmp_path=None):
    """Runs started side by side build the same eval cache; one reading `index.json` while
    another rewrites it must see a whole file (a truncated one stopped a training run's final
    evaluation with a JSONDecodeError)."""
    import threading
    path = Path(tmp_path or tempfile.mkdtemp()) / "index.json"
    index = {"frames": [f"{s:02d}/{f:06d}" for s in range(20) for f in range(2000)]}
    D.write_index(path, index)
    done, bad = threading.Event(), []

    def rewrite():
        for _ in range(100):
            D.write_index(path, index)
        done.set()

    writer = threading.Thread(target=rewrite)
    writer.start()
    reads = 0
    while not done.is_set():
        reads += 1
        try:
            json.loads(path.read_text())
        except ValueError as e:
            bad.append(e)
    writer.join()
    assert reads >= 10, f"only {reads} reads overlapped the rewrites: the race was not exercised"
    assert not bad, f"{len(bad)} of {reads} reads saw a partial index: {bad[0]}"
    assert json.loads(path.read_text()) == index
    assert [p.name for p in path.parent.iterdir()] == ["index.json"]  # no temporaries left


if __name__ == "__main__":
    for name, fn in list(globals().items()):
        if name.startswith("test_") and callable(fn):
            fn()
            print(f"ok {name}")
