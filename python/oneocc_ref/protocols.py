"""The evaluation protocols of SPEC section 4 on a trained run, through the Rust CLI only
(`oneocc predict` + `oneocc eval`, the shipped code path):

- range-wise near / mid / far (XY-centred crops of +-3.2 / 6.4 / 12.8 m),
- forward-centred FoV crops of 90 / 180 / 270 / 360 deg at evaluation time,
- calibration noise: intrinsic (global pixel scaling) and extrinsic (per-point offsets) at
  p = 1 / 2 / 5 %, deterministic per frame (seed 0, frame id = file number).

    python -m oneocc_ref.protocols --oneocc BIN --run runs/tiny --config configs/tiny.json \\
        --data data/h3o-syn [--splits val,heldout] [--noise-split val]

It reuses `RUN/eval/{split}/{pred,gt}` (the links `oneocc_ref.train` made for its final
evaluation) and writes `RUN/protocols.json`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path


def _eval(bin_: Path, pred: Path, gt: Path, extra: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "m.json"
        cmd = [str(bin_), "eval", "--pred", str(pred), "--gt", str(gt), "--classes", "h3o", "--json", str(out)] + extra
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        m = json.loads(out.read_text())
    # `miou` is MonoScene's (all classes, absent ones 0); `miou_present` the present-classes mean
    return {k: m[k] for k in ("precision", "recall", "iou", "miou", "miou_present", "per_class_iou", "absent_classes")}


def _noisy(args, split: str, mode: str, p: float) -> dict:
    """Predicts `split` with calibration noise and scores it."""
    root = args.data / split
    base = args.run / "noise" / f"{mode}-{p:g}" / split
    link = base / "links"
    if link.exists():
        shutil.rmtree(link)
    (link / "pred").mkdir(parents=True)
    (link / "gt").mkdir(parents=True)
    for seq in sorted(s for s in root.glob("seq_*") if (s / "occupancy_gt").is_dir()):
        out = base / seq.name
        subprocess.run([str(args.oneocc), "predict", "--config", str(args.config), "--weights", str(args.run / "weights.safetensors"),
                        "--er", str(seq / "panorama_rgb"), "--out", str(out), "--backend", "cpu",
                        "--calib-noise", mode, "--noise-ratio", str(p), "--noise-seed", "0"],
                       check=True, capture_output=True, text=True)
        for f in sorted((seq / "occupancy_gt").glob("*.npy")):
            os.symlink((out / f.name).resolve(), link / "pred" / f"{seq.name}_{f.name}")
            os.symlink(f.resolve(), link / "gt" / f"{seq.name}_{f.name}")
    return _eval(args.oneocc, link / "pred", link / "gt", [])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m oneocc_ref.protocols")
    ap.add_argument("--oneocc", required=True, type=Path)
    ap.add_argument("--run", required=True, type=Path)
    ap.add_argument("--config", required=True, type=Path)
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--splits", default="val,heldout")
    ap.add_argument("--noise-split", default="val")
    args = ap.parse_args(argv)

    res: dict = {"run": str(args.run), "config": str(args.config), "range": {}, "fov": {}, "noise": {}}
    for split in args.splits.split(","):
        pred, gt = args.run / "eval" / split / "pred", args.run / "eval" / split / "gt"
        if not pred.is_dir():
            print(f"error: {pred}: run `python -m oneocc_ref.train ... --final-only` first", file=sys.stderr)
            return 1
        res["range"][split] = {r: _eval(args.oneocc, pred, gt, ["--range", r]) for r in ("near", "mid", "far")}
        res["fov"][split] = {str(f): _eval(args.oneocc, pred, gt, ["--fov", str(f)]) for f in (90, 180, 270, 360)}
        print(f"protocols: {split}: range and FoV done", file=sys.stderr)
    if args.noise_split:
        for mode in ("intrinsic", "extrinsic"):
            for p in (0.01, 0.02, 0.05):
                res["noise"][f"{mode}-{p:g}"] = _noisy(args, args.noise_split, mode, p)
                print(f"protocols: noise {mode} {p:g}: mIoU {res['noise'][f'{mode}-{p:g}']['miou']}", file=sys.stderr)
    (args.run / "protocols.json").write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.run / 'protocols.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
