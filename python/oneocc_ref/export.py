"""Weights and ONNX export.

    python -m oneocc_ref.export --config F --checkpoint C --out W.safetensors
        [--tables T.safetensors] [--onnx OUT.onnx] [--lift-onnx OUT_LIFT.onnx] [--check]

- `--out`: the safetensors weights the Rust side loads: the state_dict minus
  `num_batches_tracked`, f32, metadata `{"config": <config JSON text>}`.
- `--onnx`: the whole network (inputs `er` [1, 3, H, W] and/or `raw`, output `logits`
  [1, n, X, Y, Z]), opset 17, static shapes; needs `--tables`.
- `--lift-onnx`: only GDC + lifting + dual + polar-to-Cartesian + DWLite3D (inputs
  `enc.{v}.{i}` = `F_{v,s}` [1, C, h, w] NCHW, output `logits`); needs `--tables`.
- `--check`: runs each ONNX model with onnxruntime on a random input and prints the max abs
  difference to torch.

`C` (checkpoint): a `.safetensors` state_dict, or a `torch.save`d state_dict / dict with a
`model` or `state_dict` entry. Without `--checkpoint` the freshly initialised network is exported.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
import torch.nn as nn

from .config import Config, load_config
from .model import OneOcc
from .tables import Tables

ONNX_OPSET = 17


def expected_keys(cfg: Config) -> list[str]:
    """The state_dict keys docs/network.md section 3 lists for `cfg` (written from the docs,
    independently of `model.py`; the tests compare the two)."""
    bn = ["weight", "bias", "running_mean", "running_var"]
    keys: list[str] = []

    def add(prefix: str, names: list[str]):
        keys.extend(f"{prefix}.{n}" for n in names)

    for v in cfg.views:
        e = f"encoders.{v}"
        add(f"{e}.stem.conv", ["weight"])
        add(f"{e}.stem.bn", bn)
        for blk in cfg.blocks():
            b = f"{e}.blocks.{blk.index}"
            if blk.expand != 1:
                add(f"{b}.expand.conv", ["weight"])
                add(f"{b}.expand.bn", bn)
            add(f"{b}.dw.conv", ["weight"])
            add(f"{b}.dw.bn", bn)
            add(f"{b}.se.reduce", ["weight", "bias"])
            add(f"{b}.se.expand", ["weight", "bias"])
            add(f"{b}.project.conv", ["weight"])
            add(f"{b}.project.bn", bn)
        for k in range(3):
            add(f"{e}.decoder.{k}.conv", ["weight"])
            add(f"{e}.decoder.{k}.bn", bn)
        for i in range(len(cfg.scales)):
            add(f"{e}.heads.{i}.norm", ["weight", "bias"])
            add(f"{e}.heads.{i}.proj", ["weight", "bias"])
        if cfg.gdc:
            for i in range(len(cfg.scales)):
                add(f"gdc.{v}.{i}", ["weight", "bias"])
        if cfg.fusion == "softmax":
            for g in cfg.grids:
                for l in range(cfg.levels):
                    add(f"lift.{v}.{g}.{l}", ["weight", "bias"])
    if cfg.projection == "dual":
        for g in cfg.grids:
            for l in range(cfg.levels):
                add(f"dual.{g}.{l}", ["weight", "bias"])
    if cfg.grid_type in ("bigrid", "polar"):
        for l in range(cfg.levels):
            add(f"p2c.{l}.align", ["weight", "bias"])
            if cfg.grid_type == "bigrid":
                add(f"p2c.{l}.reduce", ["weight", "bias"])
    d = "decoder3d"
    for l in range(3):
        add(f"{d}.in_proj.{l}", ["weight", "bias"])
        add(f"{d}.enc.{l}.dw", ["weight"])
        add(f"{d}.enc.{l}.bn1", bn)
        add(f"{d}.enc.{l}.pw", ["weight"])
        add(f"{d}.enc.{l}.bn2", bn)
    for l in range(2):
        add(f"{d}.down.{l}.dw", ["weight"])
        add(f"{d}.down.{l}.bn1", bn)
        add(f"{d}.down.{l}.pw", ["weight"])
        add(f"{d}.down.{l}.bn2", bn)
        add(f"{d}.up.{l}", ["weight", "bias"])
        add(f"{d}.dec.{l}.dw", ["weight"])
        add(f"{d}.dec.{l}.bn1", bn)
        add(f"{d}.dec.{l}.pw", ["weight"])
        add(f"{d}.dec.{l}.bn2", bn)
    if cfg.amoe is not None:
        for l in range(3):
            a = f"{d}.amoe.{l}"
            add(f"{a}.ca.fc1", ["weight", "bias"])
            add(f"{a}.ca.fc2", ["weight", "bias"])
            add(f"{a}.sa.conv", ["weight", "bias"])
            add(f"{a}.gate", ["weight", "bias"])
            for k in range(cfg.amoe.experts):
                add(f"{a}.experts.{k}.fc1", ["weight", "bias"])
                add(f"{a}.experts.{k}.fc2", ["weight", "bias"])
    add(f"{d}.head", ["weight", "bias"])
    if cfg.aux_heads:
        for l in (1, 2):
            add(f"{d}.aux.{l}", ["weight", "bias"])
    return keys


def weights_dict(net: nn.Module) -> dict[str, torch.Tensor]:
    """The state_dict as exported: no `num_batches_tracked`, f32, contiguous, detached."""
    return {k: v.detach().to(torch.float32).contiguous().clone()
            for k, v in net.state_dict().items() if not k.endswith("num_batches_tracked")}


def export_weights(net: OneOcc, path: str | Path) -> None:
    """Writes `path` (safetensors) with metadata `{"config": cfg.text}`."""
    from safetensors.torch import save_file

    save_file(weights_dict(net), str(path), metadata={"config": net.cfg.to_json()})


def read_state(path: str | Path) -> dict[str, torch.Tensor]:
    """The state_dict in a safetensors file (an export, a shipped model) or a torch checkpoint
    (its `model` or `state_dict` entry; read with `weights_only=True`, so tensors and plain
    containers only: `best.pt` and `average.pt` of a run load, `ckpt.pt` does not)."""
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    sd = torch.load(str(path), map_location="cpu", weights_only=True)
    if isinstance(sd, dict):
        for k in ("model", "state_dict"):
            if k in sd and isinstance(sd[k], dict):
                return sd[k]
    if not isinstance(sd, dict):
        raise ValueError(f"not a state_dict: {type(sd).__name__}")
    return sd


def load_checkpoint(net: nn.Module, path: str | Path) -> None:
    """Loads a safetensors or torch checkpoint into `net` (strict; `num_batches_tracked` may
    be absent)."""
    sd = read_state(path)
    own = net.state_dict()
    missing = [k for k in own if k not in sd and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in sd if k not in own]
    if missing or unexpected:
        raise KeyError(f"checkpoint {path}: missing {missing[:10]}, unexpected {unexpected[:10]}")
    for k in own:
        if k.endswith("num_batches_tracked") and k not in sd:
            sd[k] = own[k]
    net.load_state_dict(sd, strict=True)


class WholeNetwork(nn.Module):
    """`net` as a module of the images (views in config order) -> logits (ONNX export)."""

    def __init__(self, net: OneOcc):
        super().__init__()
        self.net = net

    def forward(self, *images):
        d = dict(zip(self.net.cfg.views, images))
        return self.net(d.get("er"), d.get("raw"))["logits"]


class Encoders(nn.Module):
    """The 2D encoders + decoders of `net` as a module of the images (views in config order)
    -> the feature maps (`enc.{v}.{i}` NCHW, views then scales in config order), the inputs of
    `LiftDecoder` (ONNX export: the 2D stage timed on its own)."""

    def __init__(self, net: OneOcc):
        super().__init__()
        self.net = net

    def forward(self, *images):
        d = dict(zip(self.net.cfg.views, images))
        feats = self.net.encode(d)
        return tuple(f for v in self.net.cfg.views for f in feats[v])


class LiftDecoder(nn.Module):
    """GDC + lifting + dual + polar-to-Cartesian + DWLite3D of `net` as a module of the 2D
    feature maps (`enc.{v}.{i}` NCHW, views then scales in config order) -> logits."""

    def __init__(self, net: OneOcc):
        super().__init__()
        self.net = net

    def forward(self, *maps):
        cfg = self.net.cfg
        S = len(cfg.scales)
        feats = {v: list(maps[k * S:(k + 1) * S]) for k, v in enumerate(cfg.views)}
        return self.net.lift_decode(feats)[0]


def _onnx_export(module: nn.Module, args: tuple, names: list[str], path: str | Path,
                 outputs: list[str] | None = None) -> None:
    module.eval()
    with torch.no_grad():
        kw = dict(input_names=names, output_names=outputs or ["logits"], opset_version=ONNX_OPSET,
                  do_constant_folding=True)
        try:
            torch.onnx.export(module, args, str(path), dynamo=False, **kw)
        except TypeError:  # older torch: no `dynamo` argument
            torch.onnx.export(module, args, str(path), **kw)


def example_inputs(net: OneOcc, batch: int = 1, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for v in net.cfg.views:
        w, h = net.cfg.view_size(v)
        out.append(torch.randn(batch, 3, h, w, generator=g))
    return tuple(out)


def export_onnx(net: OneOcc, path: str | Path, batch: int = 1) -> list[str]:
    """The whole network to ONNX (opset 17, static shapes, batch `batch`); returns the input
    names (`er`, `raw` as the config uses)."""
    names = list(net.cfg.views)
    _onnx_export(WholeNetwork(net), example_inputs(net, batch), names, path)
    return names


def lift_decoder_inputs(net: OneOcc, batch: int = 1, seed: int = 0) -> tuple[list[str], tuple[torch.Tensor, ...]]:
    cfg = net.cfg
    g = torch.Generator().manual_seed(seed)
    names, maps = [], []
    for v in cfg.views:
        for i, s in enumerate(cfg.scales):
            h, w = cfg.feature_size(v, s)
            names.append(f"enc.{v}.{i}")
            maps.append(torch.randn(batch, cfg.features, h, w, generator=g))
    return names, tuple(maps)


def export_lift_decoder_onnx(net: OneOcc, path: str | Path, batch: int = 1) -> list[str]:
    """GDC + lifting + 3D decoder to ONNX: inputs `enc.{v}.{i}` ([B, C_feat, h, w], NCHW),
    output `logits` [B, n, X, Y, Z]; returns the input names."""
    names, maps = lift_decoder_inputs(net, batch)
    _onnx_export(LiftDecoder(net), maps, names, path)
    return names


def check_onnx(module: nn.Module, path: str | Path, inputs: tuple[torch.Tensor, ...], names: list[str]) -> float:
    """Max abs difference between onnxruntime (CPU) and torch on `inputs`."""
    import onnxruntime as ort

    module.eval()
    with torch.no_grad():
        ref = module(*inputs).numpy()
    so = ort.SessionOptions()
    so.intra_op_num_threads = max(1, torch.get_num_threads())
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    got = sess.run(["logits"], {n: x.numpy() for n, x in zip(names, inputs)})[0]
    return float(abs(got - ref).max())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m oneocc_ref.export", description="OneOcc weights / ONNX export")
    ap.add_argument("--config", required=True, type=Path)
    ap.add_argument("--checkpoint", type=Path, help="weights to export (default: fresh init)")
    ap.add_argument("--out", type=Path, help="weights .safetensors")
    ap.add_argument("--tables", type=Path, help="`oneocc tables` file (needed for ONNX)")
    ap.add_argument("--onnx", type=Path, help="whole network .onnx")
    ap.add_argument("--lift-onnx", type=Path, help="lifting + 3D decoder .onnx")
    ap.add_argument("--check", action="store_true", help="compare the ONNX models with torch")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    torch.manual_seed(args.seed)
    cfg = load_config(args.config)
    tables = Tables.load(args.tables) if args.tables else None
    net = OneOcc(cfg, tables)
    if args.checkpoint:
        load_checkpoint(net, args.checkpoint)
    net.eval()
    got, want = set(weights_dict(net)), set(expected_keys(cfg))
    if got != want:
        print(f"error: state_dict differs from docs/network.md: extra {sorted(got - want)[:5]}, "
              f"missing {sorted(want - got)[:5]}", file=sys.stderr)
        return 1
    if args.out:
        export_weights(net, args.out)
        print(f"wrote {args.out} ({len(got)} tensors)")
    if (args.onnx or args.lift_onnx) and tables is None:
        print("error: --onnx / --lift-onnx need --tables", file=sys.stderr)
        return 2
    if args.onnx:
        names = export_onnx(net, args.onnx)
        print(f"wrote {args.onnx} (inputs {names}, opset {ONNX_OPSET})")
        if args.check:
            d = check_onnx(WholeNetwork(net), args.onnx, example_inputs(net, seed=1), names)
            print(f"onnxruntime vs torch, whole network: max abs diff {d:.3e}")
    if args.lift_onnx:
        names = export_lift_decoder_onnx(net, args.lift_onnx)
        print(f"wrote {args.lift_onnx} (inputs {names}, opset {ONNX_OPSET})")
        if args.check:
            _, maps = lift_decoder_inputs(net, seed=1)
            d = check_onnx(LiftDecoder(net), args.lift_onnx, maps, names)
            print(f"onnxruntime vs torch, lift + decoder: max abs diff {d:.3e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
