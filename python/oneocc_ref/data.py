"""H3O-layout splits as a PyTorch dataset, the class weights, and the 360-degree augmentations.

A split is a folder of `seq_%04d/` sequences (README "H3O layout"). Every frame that has a
ground-truth volume `occupancy_gt/%06d.npy` (u8 [X, Y, Z], 0 empty, 255 ignored) is a sample;
its input is `panorama_rgb/%06d.png` resized to the config's `er` size with PIL's BILINEAR
filter (a triangle filter, antialiased when shrinking, as the Rust side's image-rs Triangle) and
normalised as docs/network.md section 2 says (the config's exposure, then the ImageNet mean / std).

The resized RGB8 images and the labels are cached once per split and size under
`SPLIT/.cache_{W}x{H}/` (`images.npy` u8 [N, H, W, 3], `labels.npy` u8 [N, X, Y, Z],
`index.json`), so an epoch reads two memory-mapped arrays. Where every frame also has its
`depth/%06d.npy` (f32 ray range in metres, 0 where the ray hit nothing), `range.npy` (f16
[N, H, W], misses set to the renderer's `MAX_RANGE`, resized as the image) is cached too: the
fog augmentation reads it.

Geometry of the augmentations (SPEC section 2): ER column `u` grows with azimuth to the RIGHT of
forward, azimuth(c) = 2 pi (c + 0.5) / W - pi, so forward (+X) is the boundary between columns
W/2 - 1 and W/2; the grid is X forward, Y left, so phi = atan2(y, x) = -azimuth.
- mirror: column c -> W - 1 - c maps azimuth a -> -a, i.e. y -> -y: the label volume flips along
  its Y axis (j -> Ny - 1 - j). Exact when the Y bounds are symmetric.
- yaw by q quarter turns: np.roll(image, q * W / 4, axis=width) moves the content at azimuth a to
  a + q * 90 deg (to the right), i.e. the world turns by -q * 90 deg about Z in the grid frame:
  a point (x, y) goes to (y, -x) for q = 1, which is np.rot90(volume, k=-q, axes=(0, 1)). Exact
  when W is divisible by 4 and the XY bounds are a centred square.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from .config import DEFAULT_EXPOSURE

MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
IGNORE = 255
#: The range (m) the renderer gives a ray that hits nothing (`sim::render::MAX_RANGE`).
MAX_RANGE = 250.0


def split_frames(root: Path) -> list[tuple[str, str]]:
    """(sequence folder name, frame stem) of every frame with a GT volume, in order."""
    root = Path(root)
    out = []
    for seq in sorted(p for p in root.glob("seq_*") if p.is_dir()):
        gt = seq / "occupancy_gt"
        if not gt.is_dir():
            continue
        for f in sorted(gt.glob("*.npy")):
            if not (seq / "panorama_rgb" / (f.stem + ".png")).is_file():
                raise FileNotFoundError(f"{seq / 'panorama_rgb' / (f.stem + '.png')}: no panorama for {f}")
            out.append((seq.name, f.stem))
    if not out:
        raise FileNotFoundError(f"{root}: no seq_*/occupancy_gt/*.npy (run `oneocc gt h3o --data {root}`)")
    return out


def load_image(path: Path, width: int, height: int) -> np.ndarray:
    """RGB8 [H, W, 3] at the network's size (PIL BILINEAR = triangle filter)."""
    with Image.open(path) as im:
        im = im.convert("RGB")
        if im.size != (width, height):
            im = im.resize((width, height), Image.BILINEAR)
        return np.asarray(im, dtype=np.uint8).copy()


#: The mean luma (of 255) that the `auto` exposure scales an image to, and the gain's range
#: (docs/network.md section 2; `model::AUTO_EXPOSURE_TARGET` / `AUTO_EXPOSURE_GAIN_RANGE`).
AUTO_EXPOSURE_TARGET = 110.0
AUTO_EXPOSURE_GAIN_RANGE = (0.5, 16.0)


def exposure_gain(rgb: np.ndarray) -> np.float32:
    """The auto-exposure gain of one RGB8 image [H, W, 3]: g = clamp(T / max(m, 1), lo, hi),
    m the mean BT.601 luma 0.299 R + 0.587 G + 0.114 B (integer channel sums, then f64, the
    Rust `model::exposure_gain` operation for operation); 1 for an empty image."""
    px = np.asarray(rgb).reshape(-1, 3)
    if px.shape[0] == 0:
        return np.float32(1.0)
    s = px.sum(axis=0, dtype=np.uint64)
    luma = (0.299 * float(s[0]) + 0.587 * float(s[1]) + 0.114 * float(s[2])) / px.shape[0]
    lo, hi = AUTO_EXPOSURE_GAIN_RANGE
    return np.float32(min(max(AUTO_EXPOSURE_TARGET / max(luma, 1.0), lo), hi))


def normalise(rgb: np.ndarray, exposure: str = DEFAULT_EXPOSURE) -> np.ndarray:
    """RGB8 [H, W, 3] -> float32 [3, H, W], (min(g rgb, 255) / 255 - mean) / std with g = 1
    (`fixed`) or `exposure_gain(rgb)` (`auto`), docs/network.md section 2."""
    x = np.asarray(rgb).astype(np.float32)
    if exposure == "auto":
        x = np.minimum(x * exposure_gain(rgb), np.float32(255.0))
    elif exposure != "fixed":
        raise ValueError(f"exposure must be fixed or auto, got {exposure!r}")
    x = (x / np.float32(255.0) - MEAN) / STD
    return np.moveaxis(x, -1, -3).copy()


def load_range(path: Path, width: int, height: int) -> np.ndarray:
    """Ray range f32 [H, W] (m) at the network's size: a `depth/` frame with its misses (0)
    set to MAX_RANGE, then PIL BILINEAR as the image."""
    d = np.load(path)
    if d.ndim != 2 or d.dtype != np.float32:
        raise ValueError(f"{path}: {d.dtype} {d.shape}, expected float32 [H, W]")
    d = np.where((d > 0) & np.isfinite(d), d, np.float32(MAX_RANGE))
    if d.shape != (height, width):
        d = np.asarray(Image.fromarray(d, mode="F").resize((width, height), Image.BILINEAR))
    return d


def load_labels(path: Path, shape: tuple) -> np.ndarray:
    """A label volume that must be u8 of `shape` (the split's first frame's)."""
    lab = np.load(path)
    if lab.shape != tuple(shape) or lab.dtype != np.uint8:
        raise ValueError(f"{path}: {lab.dtype} {lab.shape}, expected uint8 {tuple(shape)}")
    return lab


def caching_progress(root: Path, n: int, total: int, verbose: bool) -> None:
    """The cache builders' progress line (frame `n` of `total` just written)."""
    if verbose and (n % 50 == 0 or n == total - 1):
        print(f"\rcaching {Path(root).name}: {n + 1}/{total}", end="\n" if n == total - 1 else "", flush=True)


def write_index(path: Path, index: dict) -> None:
    """Writes a cache's `index.json` through a per-process temporary and `os.replace`, so that
    a run reading it while another run rebuilds the same cache sees a whole file, never a
    truncated one."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(index) + "\n")
    os.replace(tmp, path)


def build_cache(root: Path, width: int, height: int, verbose: bool = True) -> Path:
    """Write (or reuse) SPLIT/.cache_{W}x{H}/ and return its folder."""
    root = Path(root)
    frames = split_frames(root)
    cache = root / f".cache_{width}x{height}"
    index = [f"{s}/{f}" for s, f in frames]
    idx_file = cache / "index.json"
    has_depth = all((root / s / "depth" / (f + ".npy")).is_file() for s, f in frames)
    if idx_file.is_file():
        try:
            range_ok = (cache / "range.npy").is_file() or not has_depth
            if range_ok and json.loads(idx_file.read_text())["frames"] == index:
                return cache
        except (ValueError, KeyError):
            pass
    cache.mkdir(exist_ok=True)
    shape = np.load(root / frames[0][0] / "occupancy_gt" / (frames[0][1] + ".npy"), mmap_mode="r").shape
    # per-process temporaries: two runs building the same cache at once both finish
    tmp_i, tmp_l = cache / f"images.{os.getpid()}.tmp", cache / f"labels.{os.getpid()}.tmp"
    images = np.lib.format.open_memmap(tmp_i, mode="w+", dtype=np.uint8, shape=(len(frames), height, width, 3))
    labels = np.lib.format.open_memmap(tmp_l, mode="w+", dtype=np.uint8, shape=(len(frames), *shape))
    tmp_r = cache / f"range.{os.getpid()}.tmp"
    ranges = (np.lib.format.open_memmap(tmp_r, mode="w+", dtype=np.float16, shape=(len(frames), height, width))
              if has_depth else None)
    for n, (s, f) in enumerate(frames):
        if ranges is not None:
            ranges[n] = load_range(root / s / "depth" / (f + ".npy"), width, height)
        images[n] = load_image(root / s / "panorama_rgb" / (f + ".png"), width, height)
        labels[n] = load_labels(root / s / "occupancy_gt" / (f + ".npy"), shape)
        caching_progress(root, n, len(frames), verbose)
    images.flush()
    labels.flush()
    del images, labels
    if ranges is not None:
        ranges.flush()
        del ranges
        os.replace(tmp_r, cache / "range.npy")
    os.replace(tmp_i, cache / "images.npy")
    os.replace(tmp_l, cache / "labels.npy")
    write_index(idx_file, {"width": width, "height": height, "frames": index})
    return cache


def class_counts(labels: np.ndarray, n_classes: int) -> np.ndarray:
    """Voxel count per class 0..n_classes-1 (255 ignored)."""
    c = np.bincount(np.asarray(labels).ravel(), minlength=256)
    return c[:n_classes].astype(np.float64)


def class_weights(counts: np.ndarray, min_count: float = 2.0) -> np.ndarray:
    """MonoScene's CE weights 1 / log(freq + 0.001) with freq the raw voxel COUNTS of the
    training split, empty included (the log of a fraction would be negative). Counts are
    clamped to `min_count` first, so an absent class gets a finite positive weight
    (1 / log 2.001); it never occurs as a target there. The same formula as
    `losses.class_weights_from_counts`."""
    c = np.maximum(np.asarray(counts, dtype=np.float64), min_count)
    return (1.0 / np.log(c + 0.001)).astype(np.float32)


# --- augmentations ------------------------------------------------------------------------

def mirror(rgb: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left-right mirror about the forward column: image columns c -> W-1-c, grid y -> -y."""
    return rgb[..., :, ::-1, :], labels[..., :, ::-1, :]


def yaw90(rgb: np.ndarray, labels: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray]:
    """Turn the scene by q quarter turns: content at azimuth a moves to a + q*90 deg (to the
    right), i.e. the grid rotates by -q*90 deg about Z: (x, y) -> (y, -x) for q = 1."""
    w = rgb.shape[-2]
    if w % 4:
        raise ValueError(f"yaw90 needs an image width divisible by 4, got {w}")
    nx, ny = labels.shape[-3], labels.shape[-2]
    if nx != ny:
        raise ValueError(f"yaw90 needs a square XY grid, got {nx}x{ny}")
    q %= 4
    return (np.roll(rgb, q * (w // 4), axis=-2),
            np.rot90(labels, k=-q, axes=(labels.ndim - 3, labels.ndim - 2)))


def color_jitter(rgb: np.ndarray, rng: np.random.Generator, strength: float) -> np.ndarray:
    """Brightness, contrast and saturation jitter in [1 - s, 1 + s] (torchvision's ColorJitter
    (s, s, s) in spirit), random order, on RGB8 -> float32 in [0, 255]."""
    x = rgb.astype(np.float32)
    if strength <= 0:
        return x
    ops = rng.permutation(3)
    for op in ops:
        f = rng.uniform(max(0.0, 1 - strength), 1 + strength)
        if op == 0:
            x = x * f
        elif op == 1:
            mean = (x @ np.array([0.299, 0.587, 0.114], np.float32)).mean()
            x = (x - mean) * f + mean
        else:
            gray = (x @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
            x = (x - gray) * f + gray
        x = np.clip(x, 0, 255)
    return x


def fog(x: np.ndarray, ray_range: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Koschmieder's homogeneous fog (the model of Foggy Cityscapes, Sakaridis et al. 2018) on
    an RGB image (float32 [H, W, 3] in 0..255) with its per-pixel ray range r (m, [H, W]):
    x' = t x + (1 - t) c, transmission t = exp(-k r), extinction k log-uniform in
    [0.01, 0.12] 1/m, airlight c a grey of level U(20, 220) tinted by U(0.9, 1.1) per channel.
    Geometry is untouched."""
    k = float(np.exp(rng.uniform(np.log(0.01), np.log(0.12))))
    c = (rng.uniform(20.0, 220.0) * rng.uniform(0.9, 1.1, 3)).astype(np.float32)
    t = np.exp(np.float32(-k) * np.asarray(ray_range, dtype=np.float32))[..., None]
    return t * x + (1 - t) * c


def lamp_tint(rng: np.random.Generator) -> np.ndarray:
    """A lamp's RGB colour relative to daylight: (1, U(0.7, 1), U(0.45, 0.9)), sodium to halogen."""
    return np.array([1.0, rng.uniform(0.7, 1.0), rng.uniform(0.45, 0.9)], np.float32)


def street_lamps(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Lamp light instead of daylight on an ER image (float32 [H, W, 3] in 0..255, the scene at
    full light -> float32, unclipped): x' = x (t_0 + sum_j a_j g_j t_j). The whole scene takes
    one lamp tint t_0 (`lamp_tint`: at night the lamps are the light); n ~ U{1..6} pools of
    light add to it, each an axis-aligned Gaussian g_j = exp(-du^2 / (2 s_u^2) - dv^2 / (2 s_v^2))
    centred at a column anywhere and a row in the lower 60% of the image (where lit ground and
    walls are), du the azimuth difference wrapped across the ER seam (du in [-W/2, W/2)), widths
    s_u ~ U(0.01, 0.08) W and s_v ~ U(0.03, 0.2) H, peak gain a_j log-uniform in [1, 20] and
    its own tint t_j. Meant to precede `low_light`, whose scale turns the scene dark and the
    pools into the brightest parts of the frame. Geometry is untouched."""
    h, w = x.shape[:2]
    u = np.arange(w, dtype=np.float32) + np.float32(0.5)
    v = np.arange(h, dtype=np.float32) + np.float32(0.5)
    light = np.broadcast_to(lamp_tint(rng), (h, w, 3)).copy()
    for _ in range(int(rng.integers(1, 7))):
        cu, cv = rng.uniform(0.0, w), rng.uniform(0.4 * h, h)
        su, sv = rng.uniform(0.01, 0.08) * w, rng.uniform(0.03, 0.2) * h
        gain = float(np.exp(rng.uniform(0.0, np.log(20.0))))
        du = (u - np.float32(cu) + np.float32(w / 2)) % np.float32(w) - np.float32(w / 2)
        dv = v - np.float32(cv)
        g = np.exp(-(dv[:, None] / np.float32(sv)) ** 2 / 2) * np.exp(-(du[None, :] / np.float32(su)) ** 2 / 2)
        light += (np.float32(gain) * g)[..., None] * lamp_tint(rng)
    return x * light


def rain_streaks(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Rain lit against a dark scene on an ER image (RGB8 [H, W, 3] -> RGB8): the image is cut
    into cells one column wide and L ~ U{2..6} rows tall, a fraction U(0.005, 0.03) of them
    turn into streaks, x' = 0.6 x + b with b ~ U(40, 120) in absolute 8-bit levels (so at night
    a streak is far brighter than the scene it crosses). Geometry is untouched."""
    h, w = rgb.shape[:2]
    tall = int(rng.integers(2, 7))
    cells = rng.random((-(-h // tall), w)) < rng.uniform(0.005, 0.03)
    streak = np.repeat(cells, tall, axis=0)[:h]
    out = rgb.copy()
    out[streak] = np.clip(np.rint(0.6 * rgb[streak].astype(np.float32) + rng.uniform(40.0, 120.0)), 0, 255)
    return out


def low_light(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A darker, hazier, noisier exposure of an RGB image (float32 [H, W, 3] in 0..255 ->
    RGB8): scene light times s, log-uniform in [0.03, 0.5]; with probability 1/2 a uniform
    haze toward a dark grey c ~ U(0, 40) with weight U(0, 0.6); with probability 1/3 bright
    streak pixels (a fraction U(0, 0.03) set to 0.6 v + 90 s); Gaussian sensor noise with
    sigma ~ U(0.5, 3); rounded to 8 bits, as a camera would quantise it. Geometry is
    untouched."""
    s = float(np.exp(rng.uniform(np.log(0.03), np.log(0.5))))
    x = x * np.float32(s)
    if rng.random() < 0.5:
        h = np.float32(rng.uniform(0.0, 0.6))
        c = np.float32(rng.uniform(0.0, 40.0))
        x = (1 - h) * x + h * c
    if rng.random() < 1 / 3:
        streak = rng.random(x.shape[:2]) < rng.uniform(0.0, 0.03)
        x[streak] = x[streak] * np.float32(0.6) + np.float32(90.0 * s)
    x = x + rng.normal(0.0, rng.uniform(0.5, 3.0), x.shape).astype(np.float32)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def photometric(rgb: np.ndarray, rng: np.random.Generator, jitter: float, low_light_p: float,
                night_p: float, fog_p: float = 0.0, ray_range: np.ndarray | None = None) -> np.ndarray:
    """The photometric augmentations of one image in their order (RGB8 -> RGB8): colour
    jitter; fog with probability `fog_p` (needs the image's `ray_range`); with probability
    `low_light_p` a low-light exposure, lit by street lamps instead of daylight with
    probability `night_p` and then with rain streaks with probability 1/3."""
    x = color_jitter(rgb, rng, jitter)
    if fog_p > 0 and rng.random() < fog_p:
        x = fog(x, ray_range, rng)
    if rng.random() < low_light_p:
        # no draw when --night is 0: older runs keep their augmentation draws
        night = night_p > 0 and rng.random() < night_p
        if night:
            x = street_lamps(x, rng)
        rgb = low_light(x, rng)
        if night and rng.random() < 1 / 3:
            rgb = rain_streaks(rgb, rng)
        return rgb
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def geometry_ok(cfg: dict, width: int) -> bool:
    """The exactness conditions of mirror / yaw90 for a config's grid and ER image."""
    cfg = getattr(cfg, "raw", cfg)
    g = cfg["grid"]
    lo, hi = g["min"], g["max"]
    return (width % 4 == 0 and abs(lo[0] + hi[0]) < 1e-9 and abs(lo[1] + hi[1]) < 1e-9
            and abs((hi[0] - lo[0]) - (hi[1] - lo[1])) < 1e-9)


class _Split(torch.utils.data.Dataset):
    """What both layouts' splits share: one sample per entry of `frames`, and the epoch the
    augmentation draws are seeded with."""

    frames: list
    epoch: int = 0

    def __len__(self) -> int:
        return len(self.frames)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch


class H3OSplit(_Split):
    """One split: (image float32 [3, H, W], labels int64 [X, Y, Z]) per GT frame."""

    def __init__(self, root: Path, cfg: dict, augment: bool = False, jitter: float = 0.4,
                 seed: int = 0, verbose: bool = True, low_light: float = 0.0, fog: float = 0.0,
                 night: float = 0.0):
        cfg = getattr(cfg, "raw", cfg)  # a config.Config or its plain dict
        self.exposure = cfg.get("exposure", DEFAULT_EXPOSURE)
        self.low_light = low_light
        self.night = night
        self.root = Path(root)
        self.width, self.height = int(cfg["er"]["width"]), int(cfg["er"]["height"])
        cache = build_cache(self.root, self.width, self.height, verbose)
        self.images = np.load(cache / "images.npy", mmap_mode="r")
        self.labels = np.load(cache / "labels.npy", mmap_mode="r")
        self.frames = json.loads((cache / "index.json").read_text())["frames"]
        self.augment = augment and geometry_ok(cfg, self.width)
        self.fog = fog if self.augment else 0.0
        self.ranges = None
        if self.fog > 0:
            if not (cache / "range.npy").is_file():
                raise FileNotFoundError(
                    f"{self.root}: the fog augmentation needs every frame's depth/%06d.npy (make the split "
                    f"without --drop-depth, or train with --fog 0)")
            self.ranges = np.load(cache / "range.npy", mmap_mode="r")
        self.jitter = jitter
        self.seed = seed


    def __getitem__(self, n: int):
        rgb = np.asarray(self.images[n])
        lab = np.asarray(self.labels[n])
        if self.augment:
            # deterministic per (seed, epoch, sample): a resumed run sees the same augmentations
            # (the photometric steps are per pixel, so they commute with mirror / yaw90)
            rng = np.random.default_rng([self.seed, self.epoch, n])
            flip = rng.random() < 0.5
            quarter_turns = int(rng.integers(4))
            rgb = photometric(rgb, rng, self.jitter, self.low_light, self.night,
                              fog_p=self.fog, ray_range=self.ranges[n] if self.fog > 0 else None)
            if flip:
                rgb, lab = mirror(rgb, lab)
            rgb, lab = yaw90(rgb, lab, quarter_turns)
        x = normalise(rgb, self.exposure)
        return (torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)),
                torch.from_numpy(np.ascontiguousarray(lab).astype(np.int64)))


# --- the QuadOcc layout -------------------------------------------------------------------

def is_quadocc(root: Path) -> bool:
    """Whether a split folder is in the QuadOcc layout (`sequences/%02d/`)."""
    return (Path(root) / "sequences").is_dir()


def labelled_sequences(root: Path) -> tuple[list[Path], bool, str]:
    """The sequences of a split that have ground truth, whether the split is in the QuadOcc
    layout, and the name of the ground-truth folder (`labels` or `occupancy_gt`)."""
    root = Path(root)
    quadocc = is_quadocc(root)
    gt = "labels" if quadocc else "occupancy_gt"
    seqs = sorted(p for p in (root.glob("sequences/*") if quadocc else root.glob("seq_*")) if (p / gt).is_dir())
    return seqs, quadocc, gt


def quadocc_frames(root: Path) -> list[tuple[str, str]]:
    """(sequence folder name, frame stem) of every frame with a label volume, in order."""
    root = Path(root)
    out = []
    for seq in sorted(p for p in (root / "sequences").glob("*") if p.is_dir()):
        for f in sorted((seq / "labels").glob("*.npy")):
            raw = seq / "images_raw" / (f.stem + ".png")
            if not raw.is_file():
                raise FileNotFoundError(f"{raw}: no raw image for {f}")
            out.append((seq.name, f.stem))
    if not out:
        raise FileNotFoundError(f"{root}: no sequences/*/labels/*.npy (run `oneocc gt quadocc --data {root}`)")
    return out


def quadocc_calib(root: Path) -> Path:
    """The calibration every sequence of a split shares (`calib_results.txt`, one camera per
    split: the tables are built once)."""
    files = sorted(Path(root).glob("sequences/*/calib_results.txt"))
    if not files:
        raise FileNotFoundError(f"{root}: no sequences/*/calib_results.txt")
    text = files[0].read_text()
    for f in files[1:]:
        if f.read_text() != text:
            raise ValueError(f"{f}: another camera than {files[0]} (a split must have one calibration)")
    return files[0]


def unwarp_command(oneocc: Path, cfg, calib: Path, raw: Path, out: Path) -> list[str]:
    """The `oneocc unwarp` call that makes a band-limited model's ER strip from a raw frame:
    the config's `er` size and elevation band, the raw view's mount, from the full-resolution
    image. `oneocc predict --raw` computes exactly these pixels (the same Rust function), so
    training sees what a robot's `predict` feeds the network."""
    cfg = getattr(cfg, "raw", cfg)
    e0, e1 = cfg["er"]["elevation_deg"]
    return [str(oneocc), "unwarp", "--calib", str(calib), "--in", str(raw), "--out", str(out),
            "--width", str(cfg["er"]["width"]), "--height", str(cfg["er"]["height"]),
            "--el-min", repr(float(e0)), "--el-max", repr(float(e1)), "--mount", cfg.get("raw_mount", "up")]


def strip_folder(root: Path, cfg) -> Path:
    """Where a split keeps its ER strips for a config's `er` geometry (PNG, one folder per
    sequence, the frames' names): `SPLIT/.strips_{W}x{H}_{e0}_{e1}_{mount}/`."""
    cfg = getattr(cfg, "raw", cfg)
    e0, e1 = cfg["er"]["elevation_deg"]
    return Path(root) / (f".strips_{cfg['er']['width']}x{cfg['er']['height']}_{float(e0):g}_{float(e1):g}_"
                         f"{cfg.get('raw_mount', 'up')}")


def make_strips(root: Path, cfg, oneocc: Path, verbose: bool = True) -> Path:
    """Writes (or reuses) every frame's ER strip with `oneocc unwarp` (two at a time)."""
    from concurrent.futures import ThreadPoolExecutor
    import subprocess
    root = Path(root)
    calib = quadocc_calib(root)
    folder = strip_folder(root, cfg)
    todo = []
    for s, f in quadocc_frames(root):
        dst = folder / s / (f + ".png")
        if not dst.is_file():
            dst.parent.mkdir(parents=True, exist_ok=True)
            todo.append(unwarp_command(oneocc, cfg, calib, root / "sequences" / s / "images_raw" / (f + ".png"), dst))

    def run(cmd):
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"`{' '.join(cmd)}` failed: {(r.stderr or r.stdout).strip()}")

    with ThreadPoolExecutor(2) as pool:
        for n, _ in enumerate(pool.map(run, todo)):
            if verbose and (n % 50 == 0 or n == len(todo) - 1):
                print(f"\runwarping {root.name}: {n + 1}/{len(todo)}", end="", flush=True)
    if verbose and todo:
        print(flush=True)
    return folder


def build_quadocc_cache(root: Path, cfg, oneocc: Path, verbose: bool = True) -> Path:
    """Write (or reuse) SPLIT/.cache_quadocc_{views}/ with `er.npy` (u8 [N, h, w, 3], the
    strips of `make_strips`), `raw.npy` (u8 [N, h, w, 3], `images_raw` resized to the raw
    view's size with PIL BILINEAR, as `oneocc predict` resizes it), `labels.npy` and
    `index.json`; only the views the config uses."""
    from .config import Config
    c = cfg if isinstance(cfg, Config) else Config(cfg)
    root = Path(root)
    frames = quadocc_frames(root)
    sizes = {v: c.view_size(v) for v in c.views}
    key = "_".join(f"{v}{w}x{h}" for v, (w, h) in sizes.items())
    if "er" in sizes:
        e0, e1 = c.raw["er"]["elevation_deg"]
        key += f"_{float(e0):g}_{float(e1):g}_{c.raw_mount}"
    cache = root / f".cache_quadocc_{key}"
    index = [f"{s}/{f}" for s, f in frames]
    idx_file = cache / "index.json"
    if idx_file.is_file():
        try:
            if json.loads(idx_file.read_text())["frames"] == index:
                return cache
        except (ValueError, KeyError):
            pass
    strips = make_strips(root, c.raw, oneocc, verbose) if "er" in sizes else None
    cache.mkdir(exist_ok=True)
    seq = root / "sequences"
    shape = np.load(seq / frames[0][0] / "labels" / (frames[0][1] + ".npy"), mmap_mode="r").shape
    pid = os.getpid()
    arrays = {v: np.lib.format.open_memmap(cache / f"{v}.{pid}.tmp", mode="w+", dtype=np.uint8,
                                           shape=(len(frames), h, w, 3)) for v, (w, h) in sizes.items()}
    labels = np.lib.format.open_memmap(cache / f"labels.{pid}.tmp", mode="w+", dtype=np.uint8,
                                       shape=(len(frames), *shape))
    for n, (s, f) in enumerate(frames):
        for v, (w, h) in sizes.items():
            src = strips / s / (f + ".png") if v == "er" else seq / s / "images_raw" / (f + ".png")
            arrays[v][n] = load_image(src, w, h)
        labels[n] = load_labels(seq / s / "labels" / (f + ".npy"), shape)
        caching_progress(root, n, len(frames), verbose)
    for v, a in arrays.items():
        a.flush()
        os.replace(cache / f"{v}.{pid}.tmp", cache / f"{v}.npy")
    labels.flush()
    del arrays, labels
    os.replace(cache / f"labels.{pid}.tmp", cache / "labels.npy")
    write_index(idx_file, {"views": {v: list(wh) for v, wh in sizes.items()}, "frames": index})
    return cache


def raw_symmetric(calib: Path) -> bool:
    """Whether a raw camera's image turns and mirrors with the scene: a square image, the lens
    centre at the image centre (`(N - 1) / 2` in OCam's pixel-centre convention) and no affine
    skew (`c = 1, d = e = 0`), as the simulator's PAL. Then `mirror_raw` and `yaw90_raw` are
    exact (`python/tests/test_train.py` checks it on the projection tables)."""
    lines = [ln.split() for ln in Path(calib).read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    try:
        (xc, yc), (c, d, e), (h, w) = (tuple(map(float, lines[i])) for i in (2, 3, 4))
    except (ValueError, IndexError):
        return False
    return h == w and xc == yc == (h - 1) / 2 and (c, d, e) == (1.0, 0.0, 0.0)


def mirror_raw(rgb: np.ndarray) -> np.ndarray:
    """The annulus of a scene mirrored about the forward axis (y -> -y): image columns
    c -> W - 1 - c, as the ER mirror (for a `raw_symmetric` camera mounted up)."""
    return rgb[..., :, ::-1, :]


def yaw90_raw(rgb: np.ndarray, q: int) -> np.ndarray:
    """The annulus of the scene turned as `yaw90` turns it ((x, y) -> (y, -x) for q = 1):
    `np.rot90(image, k=q)` over (rows, columns), for a `raw_symmetric` camera mounted up."""
    return np.rot90(rgb, k=q % 4, axes=(rgb.ndim - 3, rgb.ndim - 2))


def turn_views(images: dict, lab: np.ndarray, flip: bool, q: int) -> tuple[dict, np.ndarray]:
    """Mirror (when `flip`) and then turn by `q` quarter turns every view and the labels."""
    out = {}
    for v, rgb in images.items():
        if v == "raw":
            out[v] = yaw90_raw(mirror_raw(rgb) if flip else rgb, q)
        else:
            out[v] = yaw90(*(mirror(rgb, lab) if flip else (rgb, lab)), q)[0]
    if flip:
        lab = lab[..., :, ::-1, :]
    nx, ny = lab.shape[-3], lab.shape[-2]
    if nx != ny:
        raise ValueError(f"a quarter turn needs a square XY grid, got {nx}x{ny}")
    return out, np.rot90(lab, k=-(q % 4), axes=(lab.ndim - 3, lab.ndim - 2))


class QuadOccSplit(_Split):
    """One QuadOcc-layout split: ({view: image float32 [3, H, W]}, labels int64 [X, Y, Z]) per
    labelled frame, the views the config uses (`er`: the unwrap strip of `make_strips`, `raw`:
    the annulus). Labels keep 255 (unobserved: ignored by the losses and metrics).

    Augmentation (training only): mirror and quarter-turn yaw where they are exact
    (`geometry_ok`, and for a raw view `raw_symmetric`: the lens centre at the image centre,
    no affine skew, a square image), on every view and the labels at once (`mirror_raw`,
    `yaw90_raw` for the annulus); then the photometric chain of `photometric`, with the same
    random stream for both views of a frame (one camera: the same jitter and exposure draws).
    No fog: the layout has no depth."""

    def __init__(self, root: Path, cfg, oneocc: Path, augment: bool = False, jitter: float = 0.4,
                 seed: int = 0, verbose: bool = True, low_light: float = 0.0, fog: float = 0.0,
                 night: float = 0.0):
        from .config import Config
        c = cfg if isinstance(cfg, Config) else Config(cfg)
        if augment and fog > 0:
            raise ValueError(f"{root}: the QuadOcc layout has no depth for the fog augmentation (train with --fog 0)")
        self.exposure = c.exposure
        self.views = list(c.views)
        self.root = Path(root)
        cache = build_quadocc_cache(self.root, c, oneocc, verbose)
        self.images = {v: np.load(cache / f"{v}.npy", mmap_mode="r") for v in self.views}
        self.labels = np.load(cache / "labels.npy", mmap_mode="r")
        self.frames = json.loads((cache / "index.json").read_text())["frames"]
        self.augment, self.jitter, self.low_light, self.night = augment, jitter, low_light, night
        self.geometry = augment and geometry_ok(c.raw, c.er_size[0]) and (
            "raw" not in self.views or raw_symmetric(quadocc_calib(self.root)))
        self.seed = seed


    def __getitem__(self, n: int):
        lab = np.asarray(self.labels[n])
        images = {v: np.asarray(self.images[v][n]) for v in self.views}
        if self.augment:
            # deterministic per (seed, epoch, sample), as H3OSplit
            draw = np.random.default_rng([self.seed, self.epoch, n])
            flip, quarter_turns = draw.random() < 0.5, int(draw.integers(4))
            for v, rgb in images.items():
                rng = np.random.default_rng([self.seed, self.epoch, n, 1])
                images[v] = photometric(rgb, rng, self.jitter, self.low_light, self.night)
            if self.geometry:
                images, lab = turn_views(images, lab, flip, quarter_turns)
        x = {v: torch.from_numpy(np.ascontiguousarray(normalise(rgb, self.exposure), dtype=np.float32))
             for v, rgb in images.items()}
        return x, torch.from_numpy(np.ascontiguousarray(lab).astype(np.int64))


def open_split(root: Path, cfg, oneocc: Path, **kw):
    """The split at `root` in whichever layout it is (H3O `seq_*/` or QuadOcc `sequences/`)."""
    if is_quadocc(root):
        return QuadOccSplit(root, cfg, oneocc, **kw)
    return H3OSplit(root, cfg, **kw)
