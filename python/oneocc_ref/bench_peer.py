"""The peers of `oneocc bench`: the same network (config, weights, tables written by the Rust
command) in PyTorch on the CPU and exported to ONNX and run in onnxruntime, timed per part.

    python -m oneocc_ref.bench_peer --config C --weights W --tables T --runs 20 --threads 2 --json OUT

Parts: `enc2d_ms` (the 2D encoders + decoders: the `Encoders` module, whose ONNX export gives the
2D feature maps), `lift3d_ms` (GDC + lifting + polar-to-Cartesian + DWLite3D + AMoE-3D + head:
the `LiftDecoder` module, whose ONNX export takes the 2D feature maps) and `total_ms` (the whole
network), each timed on its own in both peers. Medians of `--runs` after 3 warm-up runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import torch

from .config import load_config
from .export import (Encoders, LiftDecoder, WholeNetwork, _onnx_export, example_inputs, lift_decoder_inputs,
                     load_checkpoint)
from .model import OneOcc
from .tables import Tables


sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "xtask" / "bench"))
from timing import median_ms  # noqa: E402  (the repository's one timing helper)


def _median_ms(fn, runs: int) -> float:
    return median_ms(fn, runs, warmup=3)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m oneocc_ref.bench_peer")
    ap.add_argument("--config", required=True, type=Path)
    ap.add_argument("--weights", required=True, type=Path)
    ap.add_argument("--tables", required=True, type=Path)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", required=True, type=Path)
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    cfg = load_config(args.config)
    net = OneOcc(cfg, Tables.load(args.tables))
    load_checkpoint(net, args.weights)
    net.eval()
    images = example_inputs(net, seed=1)
    names, maps = lift_decoder_inputs(net, seed=1)
    whole, lift = WholeNetwork(net), LiftDecoder(net)
    out: dict = {"threads": args.threads, "runs": args.runs, "torch_version": torch.__version__}
    with torch.no_grad():
        d = dict(zip(cfg.views, images))
        out["torch"] = {
            "enc2d_ms": _median_ms(lambda: net.encode(d), args.runs),
            "lift3d_ms": _median_ms(lambda: lift(*maps), args.runs),
            "total_ms": _median_ms(lambda: whole(*images), args.runs),
        }
    print(f"bench_peer: torch {out['torch']}", file=sys.stderr)
    try:
        import onnxruntime as ort
    except ImportError as e:
        print(f"bench_peer: onnxruntime skipped ({e})", file=sys.stderr)
    else:
        so = ort.SessionOptions()
        so.intra_op_num_threads = args.threads
        so.inter_op_num_threads = 1
        with tempfile.TemporaryDirectory() as tmp:
            paths = {k: Path(tmp) / f"{k}.onnx" for k in ("whole", "enc", "lift")}
            _onnx_export(whole, images, list(cfg.views), paths["whole"])
            _onnx_export(Encoders(net), images, list(cfg.views), paths["enc"], outputs=names)
            _onnx_export(lift, maps, names, paths["lift"])
            sw, se, sl = (ort.InferenceSession(str(paths[k]), so, providers=["CPUExecutionProvider"])
                          for k in ("whole", "enc", "lift"))
            feed_w = {n: x.numpy() for n, x in zip(cfg.views, images)}
            feed_l = {n: x.numpy() for n, x in zip(names, maps)}
            total = _median_ms(lambda: sw.run(["logits"], feed_w), args.runs)
            enc2d = _median_ms(lambda: se.run(None, feed_w), args.runs)
            lift3d = _median_ms(lambda: sl.run(["logits"], feed_l), args.runs)
        out["onnxruntime"] = {"enc2d_ms": enc2d, "lift3d_ms": lift3d, "total_ms": total,
                              "version": ort.__version__}
        print(f"bench_peer: onnxruntime {out['onnxruntime']}", file=sys.stderr)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
