"""A frame's FLOPs as PyTorch's FLOP counter counts them on the reference network, split as
the Rust network's stages split them (the golden of `crates/model/tests/work.rs` and the
FLOP column of `docs/performance.md`).

    python -m oneocc_ref.flops --config ../configs/tiny.json --tables T.safetensors

Prints JSON: `enc2d` (the 2D encoders + decoders and the GDC heads, which the Rust graph
runs with the encoders) and `lift3d` (lifting + 3D decoder without the training-only aux
heads), batch 1, `torch.utils.flop_counter.FlopCounterMode` (two FLOPs per multiply-add of
convolutions and matrix products; elementwise work counts zero).
"""

from __future__ import annotations

import argparse
import json

import torch
from torch.utils.flop_counter import FlopCounterMode

from .config import load_config
from .export import example_inputs
from .model import OneOcc
from .tables import Tables


def stage_flops(net: OneOcc) -> dict[str, int]:
    """`{"enc2d": .., "lift3d": ..}` of one frame of `net` (eval mode, random inputs)."""
    images = dict(zip(net.cfg.views, example_inputs(net, seed=1)))
    with torch.no_grad():
        with FlopCounterMode(display=False) as fc:
            feats = net.encode(images)
        enc = fc.get_total_flops()
        with FlopCounterMode(display=False) as fc:
            net.lift_decode(feats)
        lift = fc.get_total_flops()
        counts = fc.get_flop_counts()
    top = {k: sum(v.values()) for k, v in counts.items()}
    aux = sum(f for k, f in top.items() if k.startswith("DWLite3D.aux.") and k.count(".") == 2)
    gdc = top.get("Linear", 0)  # the GDC heads, the only top-level Linear modules
    return {"enc2d": enc + gdc, "lift3d": lift - gdc - aux}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m oneocc_ref.flops")
    ap.add_argument("--config", required=True)
    ap.add_argument("--tables", required=True, help="tables written by `oneocc tables`")
    args = ap.parse_args(argv)
    net = OneOcc(load_config(args.config), Tables.load(args.tables)).eval()
    print(json.dumps(stage_flops(net)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
