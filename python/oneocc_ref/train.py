"""Train the PyTorch reference on an H3O-layout dataset and score the Rust backend's predictions.

    python -m oneocc_ref.train --config configs/tiny.json --data data/h3o-syn --out runs/tiny \\
        --minutes 35 --batch 2 --lr 2e-3 [--resume] [--seed 0] [--threads 2] [--oneocc BIN]

DATA holds `train/`, `val/` and (optionally) `heldout/` splits (`python -m oneocc_ref.recipe`), in the
H3O layout (`seq_%04d/`) or the QuadOcc one (`sequences/%02d/`: the views of a raw / dual config
come from the raw annulus, its calibration and the ER strips `oneocc unwarp` makes from it).
What it does, in order:
- projection tables: `BIN tables --config FILE --out OUT/tables.safetensors` (once; `--tables`
  to give a file);
- class weights 1 / log(count + 0.001) from the training split's voxel counts (MonoScene);
- AdamW with a one-cycle schedule (linear warm-up over the first 5%, cosine down to 1% of the
  peak) driven by the run's progress, which is `step / total steps` with `--epochs` and
  `elapsed / budget` with `--minutes` (so a time budget always ends at the low learning rate) or
  `cpu / budget` with `--cpu-minutes` (the process's own CPU time: a budget that means the same
  on an idle machine and on one shared with other runs, and across machines of one kind);
- 360-degree-valid augmentation (mirror, quarter-turn yaw, colour jitter, with probability
  `--fog` Koschmieder fog from the split's depth, and with probability `--low-light` a darker,
  hazier, noisier 8-bit exposure; `data.py`);
- a progress bar with the loss, learning rate and ETA; OUT/ckpt.pt (model, optimizer, step,
  epoch, position in the epoch, elapsed time, RNG) every `--ckpt-minutes` and at each epoch end;
  `--resume` continues from it exactly where it stopped (same data order and augmentations);
- with `--calib-noise-aug P`, every step a fresh draw of the test-time calibration-noise
  protocol on the projection tables (`calib_noise.py`; the paper's dagger rows use 0.05, both);
- `--device cuda` (mixed precision `--amp`, channels-last, `--workers` with pinned memory) and
  `torchrun` data parallelism with the global batch's losses and, with `--sync-bn`, BatchNorm
  statistics (`distributed.py`, docs/training.md); `--init WEIGHTS` fine-tunes a model;
- after each epoch the val loss, IoU and mIoU in Python; the best (val mIoU) weights kept in
  OUT/best.pt;
- with `--average T`, an exponential moving average of the weights (BatchNorm statistics
  included) whose time constant is the fraction T of the run, `avg += (1 - exp(-dp / T)) (w - avg)`
  per step of progress dp (so a time budget averages over the same minutes whatever the model's
  step time); kept in the checkpoint and written to OUT/average.pt, which is then what is exported;
- at the end: the averaged (else the best, else the last) weights exported to
  OUT/weights.safetensors (`oneocc_ref.export`), and if `BIN predict` exists, `BIN predict` on
  every val / heldout sequence with the CPU backend and `BIN eval` over each split:
  OUT/metrics_{val,heldout}.json are the shipped code path's numbers. Without `predict`
  the commands are printed (and written to OUT/eval_commands.sh) for later.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from . import data as D

REPO = Path(__file__).resolve().parents[2]
DEFAULT_BIN = REPO / "target" / "release" / "oneocc"


# --- small utilities ----------------------------------------------------------------------

def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def lr_factor(progress: float, warmup: float = 0.05, floor: float = 0.01) -> float:
    """One-cycle: linear 0.04 -> 1 over `warmup`, then cosine 1 -> `floor`."""
    p = min(max(progress, 0.0), 1.0)
    if p < warmup:
        return 0.04 + 0.96 * p / warmup
    q = (p - warmup) / (1 - warmup)
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * q))


def fmt_time(s: float) -> str:
    s = int(max(s, 0))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


class Progress:
    """A one-line progress bar on stderr (tqdm when installed)."""

    def __init__(self, total: float, unit: str):
        self.total, self.unit = total, unit
        self.t0 = time.time()
        self.last = 0.0
        try:
            from tqdm import tqdm  # noqa: F401
            self.tqdm = tqdm(total=total, unit=unit, dynamic_ncols=True)
        except ImportError:
            self.tqdm = None
        self.done = 0.0

    def update(self, done: float, text: str, force: bool = False) -> None:
        if self.tqdm is not None:
            self.tqdm.n = min(done, self.total)
            self.tqdm.set_postfix_str(text, refresh=True)
            return
        now = time.time()
        if not force and now - self.last < 1.0:
            return
        self.last = now
        frac = min(done / self.total, 1.0) if self.total else 1.0
        el = now - self.t0
        eta = el * (1 - frac) / frac if frac > 0 else float("nan")
        bar = "#" * int(frac * 24) + "-" * (24 - int(frac * 24))
        eta_s = fmt_time(eta) if math.isfinite(eta) else "--:--"
        sys.stderr.write(f"\r[{bar}] {100 * frac:5.1f}% {text} | {fmt_time(el)} < {eta_s}   ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.tqdm is not None:
            self.tqdm.close()
        else:
            sys.stderr.write("\n")
            sys.stderr.flush()


def pct(v) -> str:
    """A percentage for people; `-` where it is undefined."""
    return "-" if v is None else f"{v:.2f}"


def atomic_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def confusion(pred: torch.Tensor, target: torch.Tensor, n: int) -> torch.Tensor:
    """n x n counts (rows = target), 255 ignored."""
    keep = target != D.IGNORE
    t, p = target[keep].long(), pred[keep].long()
    return torch.bincount(t * n + p, minlength=n * n).reshape(n, n)


def scores(cm: torch.Tensor) -> dict:
    """P, R, IoU of occupied vs empty and per-class IoU / mIoU over classes 1.. (percent), as
    `oneocc eval` and MonoScene's sscMetrics (`monoscene/loss/sscMetrics.py`, `get_stats`):
    IoU_c = TP / (TP + FP + FN + 1e-5), so a class in neither prediction nor GT scores 0, and
    `miou` is the mean over ALL classes 1..C. `miou_present` is the mean over the classes with
    TP + FP + FN > 0 (not MonoScene's)."""
    cm = cm.double()
    occ_t, occ_p = cm[1:, :].sum(1), cm[:, 1:].sum(0)
    tp = cm[1:, 1:].sum()
    fp, fn = occ_p.sum() - tp, occ_t.sum() - tp
    out = {"precision": 100 * float(tp / (tp + fp)) if tp + fp > 0 else None,
           "recall": 100 * float(tp / (tp + fn)) if tp + fn > 0 else None,
           "iou": 100 * float(tp / (tp + fp + fn)) if tp + fp + fn > 0 else None}
    ious, present = [], []
    for c in range(1, cm.shape[0]):
        den = float(cm[c, :].sum() + cm[:, c].sum() - cm[c, c])
        ious.append(100 * (float(cm[c, c]) / (den + 1e-5)))
        present.append(den > 0)
    out["per_class_iou"] = ious
    out["miou"] = float(np.mean(ious)) if ious else None
    kept = [v for v, p in zip(ious, present) if p]
    out["miou_present"] = float(np.mean(kept)) if kept else None
    return out


# --- the model seam -----------------------------------------------------------------------

class OneOccTask:
    """The reference model and its losses behind three calls (the toy model of the tests
    implements the same)."""

    def __init__(self, cfg, tables, class_weights: torch.Tensor):
        from .model import OneOcc
        from . import losses
        self.cfg, self.tables = cfg, tables
        self.model = OneOcc(cfg, tables)
        self.losses = losses
        self.class_weights = class_weights

    def loss(self, outputs, target, allsum=None) -> tuple[torch.Tensor, dict]:
        kw = {"allsum": allsum} if allsum is not None else {}
        out = self.losses.total_loss(outputs, target, self.class_weights, self.tables, self.cfg, **kw)
        if isinstance(out, tuple):
            total, parts = out
        elif isinstance(out, dict):
            total, parts = out["total"], out
        else:
            total, parts = out, {}
        return total, {k: float(v) for k, v in parts.items() if k != "total" and torch.is_tensor(v) and v.numel() == 1}

    @staticmethod
    def logits(outputs) -> torch.Tensor:
        """[B, C, X, Y, Z] logits of level 0."""
        if torch.is_tensor(outputs):
            return outputs
        if isinstance(outputs, dict):
            return outputs["logits"]
        return outputs[0]


def forward(model, x):
    """The model on one batch: an image tensor (the ER view) or a {view: tensor} dict."""
    return model(**x) if isinstance(x, dict) else model(x)


def make_tables(args, cfg, out: Path):
    from .tables import Tables
    path = Path(args.tables) if args.tables else out / "tables.safetensors"
    if not path.is_file():
        cmd = [str(args.oneocc), "tables", "--config", str(args.config), "--out", str(path)]
        if "raw" in cfg.views:
            cmd += ["--calib", str(D.quadocc_calib(args.data / "train"))]
        print("+ " + " ".join(cmd), flush=True)
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"error: `{' '.join(cmd)}` failed: {(r.stderr or r.stdout).strip()}")
    t = Tables.load(path)
    t.check(cfg)
    return t, path


# --- training -----------------------------------------------------------------------------

def to_device(x, device: torch.device, channels_last: bool = False):
    """A batch (a tensor or a {view: tensor} dict) on `device`; images channels-last if asked."""
    if isinstance(x, dict):
        return {k: to_device(v, device, channels_last) for k, v in x.items()}
    x = x.to(device, non_blocking=True)
    return x.contiguous(memory_format=torch.channels_last) if channels_last and x.dim() == 4 else x


def evaluate(task, ds, batch: int, n_classes: int, device: torch.device | None = None) -> dict:
    """Val loss and scores in Python (monitoring; the shipped numbers come from `oneocc eval`)."""
    task.model.eval()
    device = device or torch.device("cpu")
    cm = torch.zeros(n_classes, n_classes, dtype=torch.long)
    losses = []
    dl = torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=False, num_workers=0)
    with torch.no_grad():
        for x, y in dl:
            x, y = to_device(x, device), y.to(device)
            out = forward(task.model, x)
            loss, _ = task.loss(out, y)
            losses.append(float(loss) * len(y))
            cm += confusion(task.logits(out).argmax(1).cpu(), y.cpu(), n_classes)
    task.model.train()
    s = scores(cm)
    s["loss"] = float(np.sum(losses) / len(ds))
    return s


def amp_dtype(name: str, device: torch.device):
    """The autocast dtype of `--amp` (None: full precision). `auto`: bf16 on a CUDA device that
    supports it, else fp16 there; off on the CPU, where `bf16` may be asked for (fp16 may not)."""
    if name == "off" or (name == "auto" and device.type != "cuda"):
        return None
    if device.type != "cuda" and name != "bf16":
        raise SystemExit(f"error: --amp {name}: fp16 autocast is for CUDA devices (this run: {device}); "
                         "the CPU takes --amp bf16 or off")
    if name == "auto":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return {"bf16": torch.bfloat16, "fp16": torch.float16}[name]


def train(task, train_ds, val_ds, args, out: Path, n_classes: int, log=print, dist=None) -> dict:
    """The loop. Returns the final state summary. Stops at `args.epochs` epochs, at
    `args.minutes` of wall time, or after `args.max_steps` steps (tests). With `dist` (a
    `distributed.Dist` of several ranks) every rank runs it on its shard of each global batch
    (`distributed` module docs); rank 0 alone logs and writes files."""
    from .distributed import Dist
    dist = dist or Dist()
    device = dist.device
    main = dist.main
    if not main:
        log = lambda *a, **k: None  # noqa: E731
    model = task.model
    net = model
    if dist.active:
        from torch.nn.parallel import DistributedDataParallel as DDP
        net = DDP(model, device_ids=[device.index] if device.type == "cuda" else None)
    amp = getattr(args, "amp_dtype", None)
    scaler = torch.amp.GradScaler("cuda", enabled=amp == torch.float16)
    channels_last = getattr(args, "channels_last", False)
    workers = getattr(args, "workers", 0)
    noise_aug = None
    if getattr(args, "calib_noise_aug", 0.0):
        from .calib_noise import CalibNoiseAugment
        try:
            noise_aug = CalibNoiseAugment(model, args.calib_noise_aug, args.calib_noise_mode)
        except ValueError as e:
            raise SystemExit(f"error: --calib-noise-aug: {e}")
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.wd)
    if args.batch % dist.world:
        raise SystemExit(f"error: --batch {args.batch} (the global batch) is not a multiple of the "
                         f"{dist.world} processes")
    steps_per_epoch = len(train_ds) // args.batch
    if steps_per_epoch == 0:
        raise SystemExit(f"error: the training split has {len(train_ds)} frames, fewer than --batch {args.batch}")
    total_steps = steps_per_epoch * args.epochs if args.epochs else None
    budget = args.minutes * 60 if args.minutes else None
    cpu_budget = args.cpu_minutes * 60 if args.cpu_minutes else None
    state = {"step": 0, "epoch": 0, "pos": 0, "elapsed": 0.0, "cpu": 0.0, "best_miou": -1.0, "ema": None,
             "history": []}
    ckpt_path = out / "ckpt.pt"
    average = args.average
    avg = None
    if args.resume and ckpt_path.is_file():
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        model.load_state_dict(ck["model"])
        avg = ck.get("model_avg") if average else None
        opt.load_state_dict(ck["optimizer"])
        if "scaler" in ck:
            scaler.load_state_dict(ck["scaler"])
        state = ck["state"]
        torch.set_rng_state(ck["torch_rng"].cpu())
        log(f"resumed from {ckpt_path}: step {state['step']}, epoch {state['epoch']} "
            f"(+{state['pos']} batches), {fmt_time(state['elapsed'])} elapsed")
    elif args.resume:
        log(f"note: --resume but no {ckpt_path}; starting fresh")

    def progress() -> float:
        p = []
        if total_steps:
            p.append(state["step"] / total_steps)
        if budget:
            p.append(state["elapsed"] / budget)
        if cpu_budget:
            p.append(state.get("cpu", 0.0) / cpu_budget)
        if not p and args.max_steps:  # a step count alone is the run's length
            p.append(state["step"] / args.max_steps)
        return max(p) if p else 0.0

    def clocks() -> None:
        # the largest over the ranks: the same learning rate and stopping step everywhere
        state["elapsed"], state["cpu"] = dist.max([time.time() - t_start, time.process_time() - cpu_start])

    def checkpoint():
        if not main:
            return
        atomic_save({"model": model.state_dict(), "optimizer": opt.state_dict(), "state": state,
                     "torch_rng": torch.get_rng_state(), "config": task.cfg_text, "args": vars(args),
                     **({"scaler": scaler.state_dict()} if scaler.is_enabled() else {}),
                     **({"model_avg": avg} if avg is not None else {})},
                    ckpt_path)

    def keep_best(s: dict) -> None:
        if s["miou"] is not None and s["miou"] > state["best_miou"]:
            state["best_miou"] = s["miou"]
            atomic_save({"model": model.state_dict(), "state": dict(state), "val": s}, out / "best.pt")

    def validate(final: bool) -> None:
        """Rank 0 scores the val split (the others wait); a no-op without one."""
        if val_ds is None or args.no_val:
            return
        if main:
            s = evaluate(task, val_ds, args.batch, n_classes, device)
            entry = {"step": state["step"], "epoch": state["epoch"], "val_loss": s["loss"], "val_iou": s["iou"],
                     "val_miou": s["miou"]}
            state["history"].append({**entry, "final": True} if final else entry)
            what = f"end (step {state['step']})" if final else (
                f"epoch {state['epoch']}: step {state['step']}, train loss (ema) {state['ema']:.4f},")
            log(f"{what} val loss {s['loss']:.4f}, IoU {pct(s['iou'])}, mIoU {pct(s['miou'])} "
                f"[{fmt_time(state['elapsed'])}]")
            keep_best(s)
        dist.barrier()

    bar = Progress(1.0, "run") if main else None
    if bar:
        bar.t0 = time.time() - state["elapsed"]
    t_start = time.time() - state["elapsed"]
    cpu_start = time.process_time() - state.get("cpu", 0.0)
    last_ckpt = time.time()
    model.train()
    if average and avg is None:
        avg = {k: v.detach().clone() for k, v in model.state_dict().items()}
    p_averaged = progress()
    done = progress() >= 1.0 or (args.max_steps and state["step"] >= args.max_steps)
    while not done:
        train_ds.set_epoch(state["epoch"])
        g = torch.Generator().manual_seed(args.seed * 1000003 + state["epoch"])
        order = torch.randperm(len(train_ds), generator=g).tolist()
        B = args.batch
        batches = [dist.shard(order[p * B:(p + 1) * B]) for p in range(state["pos"], steps_per_epoch)]
        loader = torch.utils.data.DataLoader(train_ds, batch_sampler=batches, num_workers=workers,
                                             pin_memory=device.type == "cuda")
        for x, y in loader:
            x, y = to_device(x, device, channels_last), y.to(device, non_blocking=True)
            for gparam in opt.param_groups:
                gparam["lr"] = args.lr * lr_factor(progress())
            if noise_aug is not None:
                noise_aug.draw(args.seed, state["step"])
            with torch.autocast(device.type, dtype=amp or torch.float32, enabled=amp is not None):
                out_ = forward(net, x)
                loss, parts = task.loss(out_, y, allsum=dist.allsum) if dist.active else task.loss(out_, y)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            if args.clip > 0:
                scaler.unscale_(opt)
                torch.nn.utils.clip_grad_norm_(model.parameters(), args.clip)
            scaler.step(opt)
            scaler.update()
            state["step"] += 1
            state["pos"] += 1
            clocks()
            if average:
                p_now = progress()
                average_into(avg, model, -math.expm1(-(p_now - p_averaged) / average))
                p_averaged = p_now
            lv = float(loss.detach())
            ema = lv if state.get("ema") is None else 0.95 * state["ema"] + 0.05 * lv
            state["ema"] = ema
            if state["step"] % args.log_every == 0:
                state["history"].append({"step": state["step"], "elapsed": round(state["elapsed"], 1),
                                         "loss": lv, "loss_ema": ema, **parts})
            if bar:
                bar.update(progress(), f"ep {state['epoch']} step {state['step']} loss {lv:.3f} (ema {ema:.3f}) "
                           f"lr {opt.param_groups[0]['lr']:.2e}")
            if time.time() - last_ckpt > args.ckpt_minutes * 60:
                checkpoint()
                last_ckpt = time.time()
            if progress() >= 1.0 or (args.max_steps and state["step"] >= args.max_steps):
                done = True
                break
        del loader
        if state["pos"] >= steps_per_epoch:
            state["epoch"] += 1
            state["pos"] = 0
            if bar:
                bar.update(progress(), f"epoch {state['epoch']} done, validating", force=True)
            if noise_aug is not None:
                noise_aug.restore()
            if val_ds is not None and not args.no_val:
                if bar:
                    bar.close()
                validate(final=False)
                if bar:
                    bar = Progress(1.0, "run")
                    bar.t0 = time.time() - state["elapsed"]
            checkpoint()
            last_ckpt = time.time()
            if total_steps and state["step"] >= total_steps:
                done = True
        clocks()
        if progress() >= 1.0:
            done = True
    if bar:
        bar.close()
    if noise_aug is not None:
        noise_aug.restore()
    if state["pos"]:
        # a budget that ends inside an epoch ends at the lowest learning rate: score those
        # weights too, they are usually the best
        validate(final=True)
    checkpoint()
    if main:
        if avg is not None:
            atomic_save({"model": avg, "state": dict(state)}, out / "average.pt")
        (out / "history.json").write_text(json.dumps(state["history"], indent=1) + "\n")
    dist.barrier()
    return state


# --- the end: export and the Rust path ----------------------------------------------------

def has_predict(oneocc: Path) -> bool:
    try:
        r = subprocess.run([str(oneocc), "predict", "--help"], capture_output=True, text=True)
    except OSError:
        return False
    return r.returncode == 0


def rust_eval(args, data: Path, out: Path, weights: Path, split: str, run: bool) -> list[list[str]]:
    """`BIN predict` per sequence, then one `BIN eval` over the split (TP/FP/FN summed over
    every frame, as the protocol says) through a folder of links named seq_xxxx_frame.npy."""
    root = data / split
    cmds = []
    seqs, quadocc, gt_name = D.labelled_sequences(root)
    for seq in seqs:
        if quadocc:
            # the robot's command: the raw frames and their calibration, whatever the views (a
            # band-limited ER view gets the strip `predict` computes, the training strips' pixels)
            views = ["--raw", str(seq / "images_raw"), "--calib", str(seq / "calib_results.txt")]
        else:
            views = ["--er", str(seq / "panorama_rgb")]
        cmds.append([str(args.oneocc), "predict", "--config", str(args.config), "--weights", str(weights),
                     *views, "--out", str(out / "pred" / split / seq.name), "--backend", args.backend])
    link = out / "eval" / split
    cmds.append([str(args.oneocc), "eval", "--pred", str(link / "pred"), "--gt", str(link / "gt"),
                 "--classes", args.classes, "--json", str(out / f"metrics_{split}.json")])
    if not run:
        return cmds
    for c in cmds[:-1]:
        print("+ " + " ".join(c), flush=True)
        subprocess.run(c, check=True)
    if link.exists():
        shutil.rmtree(link)
    (link / "pred").mkdir(parents=True)
    (link / "gt").mkdir(parents=True)
    for seq in seqs:
        for f in sorted((seq / gt_name).glob("*.npy")):
            p = out / "pred" / split / seq.name / f.name
            if not p.is_file():
                raise SystemExit(f"error: {p}: `oneocc predict` wrote no volume for {f}")
            os.symlink(p.resolve(), link / "pred" / f"{seq.name}_{f.name}")
            os.symlink(f.resolve(), link / "gt" / f"{seq.name}_{f.name}")
    print("+ " + " ".join(cmds[-1]), flush=True)
    subprocess.run(cmds[-1], check=True)
    return cmds


def average_into(avg: dict, model: torch.nn.Module, w: float) -> None:
    """`avg <- avg + w (theta - avg)` over the model's floating-point state (parameters and
    BatchNorm statistics), in place; integer buffers are copied."""
    for k, v in model.state_dict().items():
        if v.is_floating_point():
            avg[k].lerp_(v.detach(), w)
        else:
            avg[k].copy_(v)


def export_weights(task, best: Path, dst: Path) -> None:
    from . import export
    if not best.is_file():
        raise SystemExit(f"error: {best}: no checkpoint to export")
    task.model.load_state_dict(torch.load(best, map_location="cpu", weights_only=False)["model"])
    task.model.eval()
    export.export_weights(task.model, dst)


# --- the command line ---------------------------------------------------------------------

def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m oneocc_ref.train", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, type=Path)
    ap.add_argument("--data", required=True, type=Path, help="dataset root with train/ val/ [heldout/]")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--minutes", type=float, help="wall-clock budget (validation included)")
    ap.add_argument("--cpu-minutes", type=float,
                    help="budget in the process's CPU time (with --threads 1: minutes of one core, "
                         "whatever else shares the machine)")
    ap.add_argument("--epochs", type=int, help="epochs (with --minutes: whichever ends first)")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--lr", type=float, default=2e-3, help="peak learning rate")
    ap.add_argument("--wd", type=float, default=1e-4, help="AdamW weight decay")
    ap.add_argument("--clip", type=float, default=5.0, help="gradient-norm clip (0: off)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2, help="CPU threads of each process")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"],
                    help="where to train (cuda: the local rank's GPU under torchrun)")
    ap.add_argument("--amp", default="auto", choices=["auto", "bf16", "fp16", "off"],
                    help="mixed precision (auto: on CUDA bf16 where supported, else fp16 with a gradient "
                         "scaler; on the CPU f32, or bf16 when asked)")
    ap.add_argument("--no-channels-last", action="store_true",
                    help="keep the 2D encoders in NCHW on CUDA (default: channels-last there)")
    ap.add_argument("--workers", type=int, default=0,
                    help="data-loader worker processes (pinned memory on CUDA); 0 loads in the training process")
    ap.add_argument("--sync-bn", action="store_true",
                    help="under torchrun, BatchNorm statistics over the global batch (all processes)")
    ap.add_argument("--init", type=Path, metavar="WEIGHTS",
                    help="start from an exported or shipped model (weights.safetensors) or a checkpoint: "
                         "the tensors whose names and shapes match (fine-tuning)")
    ap.add_argument("--jitter", type=float, default=0.4, help="colour jitter strength (0: off)")
    ap.add_argument("--low-light", type=float, default=0.5,
                    help="probability of the low-light exposure augmentation (0: off)")
    ap.add_argument("--fog", type=float,
                    help="probability of the depth-driven fog augmentation (0: off; needs the split's depth/; "
                         "default 0.3 for H3O-layout data, 0 for the QuadOcc layout, which has no depth)")
    ap.add_argument("--night", type=float, default=0.0,
                    help="probability that a low-light sample is lit by street lamps instead of daylight, "
                         "a third of them with rain streaks (0: off)")
    ap.add_argument("--view-dropout", type=float, default=0.0, metavar="P",
                    help="dual projection: each sample drops the ER view's lifted volumes with "
                         "probability P, else the raw view's with P (never both; 0: off)")
    ap.add_argument("--average", type=float, default=0.0,
                    help="average the weights with this time constant, as a fraction of the run (0: off)")
    ap.add_argument("--calib-noise-aug", type=float, default=0.0, metavar="P",
                    help="calibration-noise augmentation: every step a fresh draw of the test-time "
                         "protocol with ratio P on the projection tables (the paper's dagger rows: 0.05; "
                         "0: off; ER views only)")
    ap.add_argument("--calib-noise-mode", choices=["intrinsic", "extrinsic", "both"], default="both",
                    help="which calibration errors --calib-noise-aug draws")
    ap.add_argument("--no-augment", action="store_true")
    ap.add_argument("--no-val", action="store_true", help="skip the per-epoch Python validation")
    ap.add_argument("--ckpt-minutes", type=float, default=5.0)
    ap.add_argument("--log-every", type=int, default=10, help="steps between history entries")
    ap.add_argument("--max-steps", type=int, default=0, help="stop after this many steps (0: no limit)")
    ap.add_argument("--oneocc", type=Path, default=DEFAULT_BIN, help="the oneocc binary")
    ap.add_argument("--tables", help="projection tables file (default: made with `oneocc tables`)")
    ap.add_argument("--backend", default="cpu", help="backend for `oneocc predict`")
    ap.add_argument("--eval-splits", default="val,heldout")
    ap.add_argument("--skip-final", action="store_true", help="no export / Rust evaluation")
    ap.add_argument("--final-only", action="store_true",
                    help="no training: export OUT/average.pt (else best.pt, else ckpt.pt) and run the Rust evaluation")
    args = ap.parse_args(argv)
    if not args.minutes and not args.cpu_minutes and not args.epochs and not args.max_steps and not args.final_only:
        ap.error("give --minutes, --cpu-minutes, --epochs or --max-steps")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    from .distributed import Dist
    torch.set_num_threads(args.threads)
    dist = Dist.from_env(args.device)
    try:
        return run(args, dist)
    finally:
        dist.close()


def run(args, dist) -> int:
    """`main` in one process of the job `dist`: rank 0 prepares the run folder, the data caches
    and the tables before the others read them, and alone logs, checkpoints and exports."""
    from .config import load_config
    from .distributed import sync_batchnorm
    say = print if dist.main else (lambda *a, **k: None)
    seed_everything(args.seed)
    cfg = load_config(args.config)
    args.classes = cfg.classes
    args.amp_dtype = amp_dtype(args.amp, dist.device)
    args.channels_last = dist.device.type == "cuda" and not args.no_channels_last
    out = args.out
    if dist.main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(cfg.text)

    if args.fog is None:
        args.fog = 0.0 if D.is_quadocc(args.data / "train") else 0.3

    def splits():
        tr = D.open_split(args.data / "train", cfg, args.oneocc, augment=not args.no_augment, jitter=args.jitter,
                          seed=args.seed, low_light=args.low_light, fog=args.fog, night=args.night)
        va = (D.open_split(args.data / "val", cfg, args.oneocc)
              if not args.no_val and (args.data / "val").is_dir() else None)
        return tr, va, make_tables(args, cfg, out)[0]

    # rank 0 builds the caches and the tables file first, the others then read them
    if dist.main:
        train_ds, val_ds, tables = splits()
    dist.barrier()
    if not dist.main:
        train_ds, val_ds, tables = splits()
    counts = D.class_counts(train_ds.labels, cfg.n_classes)
    w = D.class_weights(counts)
    if dist.main:
        (out / "class_weights.json").write_text(json.dumps({"counts": counts.tolist(), "weights": w.tolist()}) + "\n")
    say(f"train {len(train_ds)} frames, val {len(val_ds) if val_ds else 0}; class weights "
        + " ".join(f"{v:.3f}" for v in w), flush=True)

    task = OneOccTask(cfg, tables, torch.from_numpy(w))
    task.cfg_text = cfg.text
    if args.init:
        say(init_from(task.model, args.init), flush=True)
    n_par = sum(p.numel() for p in task.model.parameters())
    say(f"model {cfg.name}: {n_par / 1e6:.3f} M parameters; batch {args.batch}"
        f"{f' ({args.batch // dist.world} per process, {dist.world} processes)' if dist.active else ''}, "
        f"lr {args.lr}, {args.threads} threads, device {dist.device}"
        f"{f', autocast {args.amp_dtype}' if args.amp_dtype else ''}", flush=True)
    if args.final_only:
        if not dist.main:
            return 0
        return final(args, task, cfg, out, exported_checkpoint(out))
    if args.view_dropout:
        if not 0 < args.view_dropout <= 0.5:
            raise SystemExit(f"error: --view-dropout {args.view_dropout}: a probability in (0, 0.5]")
        if cfg.projection != "dual":
            raise SystemExit(f"error: --view-dropout needs a dual-projection config; "
                             f"{args.config} has projection {cfg.projection!r}")
        task.model.view_dropout = args.view_dropout
    task.model.to(dist.device)
    if args.channels_last:
        task.model.encoders.to(memory_format=torch.channels_last)
    if args.sync_bn and dist.active:
        n = sync_batchnorm(task.model, dist)
        say(f"--sync-bn: {n} BatchNorm layers normalise over the global batch", flush=True)
    state = train(task, train_ds, val_ds, args, out, cfg.n_classes, dist=dist)
    say(f"trained {state['step']} steps, {state['epoch']} epochs (+{state['pos']} batches) in "
        f"{fmt_time(state['elapsed'])}; best val mIoU {state['best_miou']:.2f}", flush=True)
    if args.skip_final or not dist.main:
        return 0
    task.model.cpu()
    return final(args, task, cfg, out, exported_checkpoint(out))


def init_from(model: torch.nn.Module, path: Path) -> str:
    """Loads the tensors of an exported or shipped model (`weights.safetensors`, or a training
    checkpoint) whose names and shapes match `model`'s; the rest (a head for other classes, say)
    keeps its fresh initialisation. Returns the one-line summary; refuses a file that matches
    nothing."""
    from .export import read_state
    try:
        sd = read_state(path)
    except (OSError, ValueError, RuntimeError, KeyError) as e:
        raise SystemExit(f"error: --init {path}: {e}")
    own = model.state_dict()
    take = {k: v for k, v in sd.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    left = [k for k in own if k not in take and not k.endswith("num_batches_tracked")]
    if not take:
        raise SystemExit(f"error: --init {path}: no tensor matches this config's model "
                         f"(the file has {len(sd)}, e.g. {sorted(sd)[:3]})")
    with torch.no_grad():
        for k, v in take.items():
            own[k].copy_(v)
    head = f"; left at their initialisation: {', '.join(left[:6])}{' ...' if len(left) > 6 else ''}" if left else ""
    n = sum(not k.endswith("num_batches_tracked") for k in own)
    return f"--init {path}: {len(take)} of {n} tensors{head}"


def exported_checkpoint(out: Path) -> Path:
    """The weights a run ships: OUT/average.pt, else OUT/best.pt, else OUT/ckpt.pt."""
    return next((p for p in (out / "average.pt", out / "best.pt") if p.is_file()), out / "ckpt.pt")


def final(args, task, cfg, out: Path, best: Path) -> int:
    """Export `best` and score it: PyTorch in-process and the Rust backend through the CLI."""
    weights = out / "weights.safetensors"
    export_weights(task, best, weights)
    print(f"wrote {weights}", flush=True)
    run = has_predict(args.oneocc)
    splits = [s for s in args.eval_splits.split(",") if s and (args.data / s).is_dir()]
    script = []
    for split in splits:
        # the PyTorch numbers beside the Rust ones (same weights), for the record
        ds = D.open_split(args.data / split, cfg, args.oneocc)
        s = evaluate(task, ds, args.batch, cfg.n_classes)
        (out / f"metrics_{split}_torch.json").write_text(json.dumps(s, indent=2) + "\n")
        print(f"{split} (PyTorch): IoU {pct(s['iou'])}, mIoU {pct(s['miou'])} over {len(ds)} frames", flush=True)
        cmds = rust_eval(args, args.data, out, weights, split, run)
        script += [" ".join(c) for c in cmds]
        if run:
            m = json.loads((out / f"metrics_{split}.json").read_text())
            print(f"{split} (Rust {args.backend}, oneocc eval): IoU {pct(m['iou'])}, mIoU {pct(m['miou'])}", flush=True)
    if not run:
        (out / "eval_commands.sh").write_text("\n".join(script) + "\n")
        print(f"`{args.oneocc} predict` does not exist yet: once it does, re-run this command with "
              "--final-only (it links the volumes for a split-wide `oneocc eval`); it will run:", flush=True)
        for c in script:
            print("  " + c)
    return 0


def _passive_openmp() -> None:
    """Re-runs this command with OMP_WAIT_POLICY=PASSIVE unless the variable is set. The
    OpenMP runtime reads it when torch loads (the package imports torch before this module
    runs), so it has to be in the environment of a new process. On a 2-core machine shared
    with compilers, spinning OpenMP threads made a tiny training step 6x slower (19.3 s vs
    3.1 s per batch of 2, load average 6)."""
    if "OMP_WAIT_POLICY" not in os.environ:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        os.execv(sys.executable, [sys.executable, "-m", "oneocc_ref.train", *sys.argv[1:]])


if __name__ == "__main__":
    _passive_openmp()
    sys.exit(main())
