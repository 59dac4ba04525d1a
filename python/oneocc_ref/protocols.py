"""The evaluation protocols of SPEC section 4 on a trained run, through the Rust CLI only
(`oneocc predict` + `oneocc eval`, the shipped code path):

- range-wise near / mid / far (XY-centred crops of +-3.2 / 6.4 / 12.8 m),
- forward-centred FoV crops of 90 / 180 / 270 / 360 deg at evaluation time,
- calibration noise: intrinsic (global pixel scaling), extrinsic (per-point offsets) and both
  at p = 1 / 2 / 5 %, deterministic per frame (seed 0, frame id = file number), on Heter,
- FoV robustness as the paper (supplementary Sec. 1.2): the network's input cropped to the
  forward-centred 90 / 180 / 270 / 360 deg (`predict --fov`), scored inside the crop, with
  frames/s and memory per crop,
- temporal aggregation by pose (Table 7): `predict --temporal K` for K = 1 / 3 / 5, with the
  extra time per frame.

    python -m oneocc_ref.protocols --oneocc BIN --run runs/tiny --config configs/tiny.json \\
        --data data/h3o-syn [--splits val,heldout] [--noise-split heldout] [--only fov-crop,temporal]

`--run` is a training run or a model folder (`weights.safetensors`); the plain predictions are
`RUN/eval/{split}/{pred,gt}` (the links `oneocc_ref.train` made for its final evaluation),
made here when missing. Writes `RUN/protocols.json` (merged with what is there).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from .data import is_quadocc, labelled_sequences

PROTOCOLS = ("range", "fov", "noise", "fov-crop", "temporal")


def _eval(bin_: Path, pred: Path, gt: Path, extra: list[str], classes: str = "h3o") -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "m.json"
        cmd = [str(bin_), "eval", "--pred", str(pred), "--gt", str(gt), "--classes", classes, "--json", str(out)] + extra
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        m = json.loads(out.read_text())
    # `miou` is MonoScene's (all classes, absent ones 0); `miou_present` the present-classes mean
    return {k: m[k] for k in ("precision", "recall", "iou", "miou", "miou_present", "per_class_iou", "absent_classes")}


def _timings(text: str) -> dict:
    """The medians `predict --timings` printed: frames/s, total ms, temporal ms, memory."""
    def num(pattern: str):
        m = re.search(pattern, text, re.M)
        return float(m.group(1)) if m else None
    return {"fps": num(r"^frames/s\s+([\d.]+)"), "total_ms": num(r"^total\s+([\d.]+)$"),
            "temporal_ms": num(r"^temporal K=\d+\s+([\d.]+) ms"),
            "activations_mib": num(r"^activations \(all\)\s+([\d.]+)"),
            "network_mib": num(r"^buffers total\s+([\d.]+)"),
            "peak_rss_mib": num(r"peak resident memory \(process\): ([\d.]+) MiB")}


def _predict_split(args, split: str, tag: str, flags: list[str], eval_extra: list[str]) -> dict:
    """`oneocc predict FLAGS` on every sequence of `split` into RUN/TAG/SPLIT, one `oneocc eval`
    over the split; the metrics plus the median of the sequences' `--timings` figures."""
    root = args.data / split
    seqs, quadocc, gt_name = labelled_sequences(root)
    base = args.run / tag / split
    link = base / "links"
    if link.exists():
        shutil.rmtree(link)
    (link / "pred").mkdir(parents=True)
    (link / "gt").mkdir(parents=True)
    timings = []
    for seq in seqs:
        out = base / seq.name
        views = (["--raw", str(seq / "images_raw"), "--calib", str(seq / "calib_results.txt")] if quadocc
                 else ["--er", str(seq / "panorama_rgb")])
        r = subprocess.run([str(args.oneocc), "predict", "--config", str(args.config),
                            "--weights", str(args.run / "weights.safetensors"), *views, "--out", str(out),
                            "--backend", "cpu", "--timings", *flags],
                           check=True, capture_output=True, text=True)
        timings.append(_timings(r.stdout))
        for f in sorted((seq / gt_name).glob("*.npy")):
            os.symlink((out / f.name).resolve(), link / "pred" / f"{seq.name}_{f.name}")
            os.symlink(f.resolve(), link / "gt" / f"{seq.name}_{f.name}")
    res = _eval(args.oneocc, link / "pred", link / "gt", eval_extra, "quadocc" if quadocc else "h3o")
    for k in timings[0]:
        vals = sorted(t[k] for t in timings if t[k] is not None)
        res[k] = vals[len(vals) // 2] if vals else None
    return res


def _plain(args, split: str) -> tuple[Path, Path]:
    """RUN/eval/SPLIT/{pred,gt}: the training run's links, else made here."""
    pred, gt = args.run / "eval" / split / "pred", args.run / "eval" / split / "gt"
    if not pred.is_dir():
        _predict_split(args, split, "plain", [], [])
        pred, gt = args.run / "plain" / split / "links" / "pred", args.run / "plain" / split / "links" / "gt"
    return pred, gt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m oneocc_ref.protocols")
    ap.add_argument("--oneocc", required=True, type=Path)
    ap.add_argument("--run", required=True, type=Path)
    ap.add_argument("--config", required=True, type=Path)
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--splits", default="val,heldout")
    ap.add_argument("--noise-split", default="heldout")
    ap.add_argument("--fov-split", default="heldout")
    ap.add_argument("--only", default=",".join(PROTOCOLS), help="comma list of " + ", ".join(PROTOCOLS))
    args = ap.parse_args(argv)
    only = set(args.only.split(","))
    if only - set(PROTOCOLS):
        print(f"error: --only: unknown {sorted(only - set(PROTOCOLS))}", file=sys.stderr)
        return 1

    path = args.run / "protocols.json"
    res: dict = json.loads(path.read_text()) if path.is_file() else {}
    res.update({"run": str(args.run), "config": str(args.config)})
    splits = args.splits.split(",")
    for split in splits:
        if not only & {"range", "fov"}:
            break
        pred, gt = _plain(args, split)
        classes = "quadocc" if is_quadocc(args.data / split) else "h3o"
        if "range" in only:
            res.setdefault("range", {})[split] = {
                r: _eval(args.oneocc, pred, gt, ["--range", r], classes) for r in ("near", "mid", "far")}
        if "fov" in only:
            res.setdefault("fov", {})[split] = {
                str(f): _eval(args.oneocc, pred, gt, ["--fov", str(f)], classes) for f in (90, 180, 270, 360)}
        print(f"protocols: {split}: range and FoV sectors done", file=sys.stderr)
    if "noise" in only:
        for mode in ("intrinsic", "extrinsic", "both"):
            for p in (0.01, 0.02, 0.05):
                key = f"{mode}-{p:g}"
                flags = ["--calib-noise", mode, "--noise-ratio", str(p), "--noise-seed", "0"]
                m = _predict_split(args, args.noise_split, f"noise/{key}", flags, [])
                res.setdefault("noise", {})[key] = m
                print(f"protocols: noise {key} on {args.noise_split}: mIoU {m['miou']}", file=sys.stderr)
    if "fov-crop" in only:
        for f in (90, 180, 270, 360):
            m = _predict_split(args, args.fov_split, f"fov-crop/{f}", ["--fov", str(f)], ["--fov", str(f)])
            res.setdefault("fov_crop", {})[str(f)] = m
            print(f"protocols: input cropped to {f} deg on {args.fov_split}: mIoU {m['miou']}, "
                  f"{m['fps']} frames/s, peak {m['peak_rss_mib']} MiB", file=sys.stderr)
    if "temporal" in only:
        for split in splits:
            for k in (1, 3, 5):
                m = _predict_split(args, split, f"temporal/{k}", ["--temporal", str(k)], [])
                res.setdefault("temporal", {}).setdefault(split, {})[str(k)] = m
                print(f"protocols: temporal K={k} on {split}: IoU {m['iou']}, mIoU {m['miou']}, "
                      f"+{m['temporal_ms']} ms", file=sys.stderr)
    path.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
