"""Golden tensors for the Rust graph (docs/network.md section 5).

    python -m oneocc_ref.golden --out tests/data/net [--oneocc target/release/oneocc]
        [--calib calib_results.txt] [--seed 20251] [--only tiny|q0|dual]
    python -m oneocc_ref.golden --extend [--out tests/data/net] [--only ...]

Builds three small models with fixed seeds, random parameters (BN statistics and affine, GDC,
fusion, everything), eval mode, one fixed random RGB8 input, and writes per model folder
`{out}/{model}/`:
- `config.json` (the small config), `calib_results.txt` (dual only: the 128x128 synthetic PAL
  of `oneocc sim --preset quadocc --raw 128 --size 256x64`),
- `tables.safetensors` (`oneocc tables --config config.json [--calib calib_results.txt]`),
- `weights.safetensors` (the exporter's file: metadata `config`),
- `golden.safetensors`: every stage of section 5 (channels last, f32; `labels` u8) and
  metadata (seed, torch version, margins).

Models: `tiny` (bigrid, softmax fusion, GDC, AMoE gradenergy K=4, aux heads), `q0` (the
MonoScene-like baseline: cartesian, nearest, sum, no GDC, no AMoE), `dual` (ER band + raw PAL,
AMoE top-2 gate). The seed is moved on (seed + 1, ...) until the golden is robust: the top-2
logit gap of every voxel and, for the top-k gate, the 2nd/3rd gate-logit gap, exceed
`MARGIN` times the logits' scale, so a 1e-6 rounding difference cannot flip a label or an
expert choice.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from .config import Config
from .export import export_weights, load_checkpoint
from .model import OneOcc, normalise
from .tables import Tables

REPO = Path(__file__).resolve().parents[2]
MARGIN = 2e-5
DEFAULT_SEED = 20251

_BASE = {
    "name": "golden-tiny",
    "classes": "h3o",
    "er": {"width": 128, "height": 64, "elevation_deg": [-90.0, 90.0]},
    "raw": None,
    "raw_mount": "up",
    "grid": {"min": [-12.8, -12.8, -2.0], "max": [12.8, 12.8, 1.2], "voxel": 0.8, "levels": 3},
    "polar": {"rho_bins": 16, "phi_bins": 64},
    "encoder": {
        "stem": 8,
        "stages": [
            {"expand": 1, "kernel": 3, "stride": 1, "channels": 8, "repeats": 1},
            {"expand": 4, "kernel": 3, "stride": 2, "channels": 12, "repeats": 2},
            {"expand": 4, "kernel": 5, "stride": 2, "channels": 16, "repeats": 1},
            {"expand": 4, "kernel": 3, "stride": 2, "channels": 24, "repeats": 1},
        ],
        "se_ratio": 0.25,
        "decoder": [24, 16, 12],
    },
    "features": 8,
    "gn_groups": 4,
    "scales": [4, 8, 16],
    "sampling": "bilinear",
    "fusion": "softmax",
    "gdc": True,
    "grid_type": "bigrid",
    "projection": "er",
    "decoder3d": [8, 12, 16],
    "amoe": {"experts": 4, "gate": "gradenergy", "hidden": 16, "reduction": 4, "spatial_kernel": 7},
    "aux_heads": True,
}


def golden_configs() -> dict[str, dict]:
    tiny = copy.deepcopy(_BASE)
    q0 = copy.deepcopy(_BASE)
    q0.update(name="golden-q0", grid_type="cartesian", sampling="nearest", fusion="sum", gdc=False,
              amoe=None, projection="er", aux_heads=False)
    dual = copy.deepcopy(_BASE)
    dual.update(name="golden-dual", classes="quadocc", projection="dual",
                er={"width": 256, "height": 64, "elevation_deg": [-50.0, 10.0]},
                raw={"width": 128, "height": 128})
    dual["amoe"] = dict(dual["amoe"], gate="topk")
    return {"tiny": tiny, "q0": q0, "dual": dual}


# ---------------------------------------------------------------------------------------------

def randomise(net: OneOcc, images: dict[str, torch.Tensor], seed: int) -> None:
    """Random parameters everywhere, BN running statistics calibrated on `images` (so the
    activations stay O(1) through the depth) and then perturbed."""
    g = torch.Generator().manual_seed(seed)

    def rn(*shape, std=1.0):
        return torch.randn(*shape, generator=g) * std

    def ru(*shape, lo=0.0, hi=1.0):
        return lo + (hi - lo) * torch.rand(*shape, generator=g)

    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, (nn.Conv2d, nn.Conv3d, nn.Linear)):
                fan_in = m.weight[0].numel()
                m.weight.copy_(rn(*m.weight.shape, std=1.0 / math.sqrt(fan_in)))
                if m.bias is not None:
                    m.bias.copy_(rn(*m.bias.shape, std=0.1))
            elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d, nn.GroupNorm)):
                m.weight.copy_(ru(*m.weight.shape, lo=0.6, hi=1.4))
                m.bias.copy_(rn(*m.bias.shape, std=0.2))
        if net.lift is not None:
            for vd in net.lift.values():
                for gl in vd.values():
                    for f in gl:
                        f.weight.copy_(rn(*f.weight.shape, std=0.3))
                        f.bias.copy_(rn(*f.bias.shape, std=0.3))
        # AMoE experts a bit stronger so the mixture matters against the residual
        for m in net.modules():
            if m.__class__.__name__ == "AMoE3D":
                m.gate.weight.mul_(4.0)
        # BN statistics: one train-mode pass (cumulative average), then perturbed
        bns = [m for m in net.modules() if isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d))]
        for m in bns:
            m.reset_running_stats()
            m.momentum = None
        if net.gdc is not None:  # GDC set after the stats pass needs the features: two steps
            for lst in net.gdc.values():
                for lin in lst:
                    lin.weight.zero_()
                    lin.bias.zero_()
        net.train()
        feats = net.encode(images)
        if net.gdc is not None:
            # offsets of 0.5 .. 3 feature pixels, both signs: bias + W mean(F)
            for v, lst in net.gdc.items():
                for i, lin in enumerate(lst):
                    m = feats[v][i].mean(dim=(2, 3))[0]
                    w = rn(2, m.numel(), std=0.3 / math.sqrt(m.numel()))
                    target = ru(2, lo=0.5, hi=3.0) * torch.where(ru(2) < 0.5, -1.0, 1.0)
                    lin.weight.copy_(w)
                    lin.bias.copy_(target - w @ m)
        net(**{v: x for v, x in images.items()})
        for m in bns:
            m.momentum = 0.1
            std = m.running_var.sqrt()
            m.running_mean.add_(rn(*m.running_mean.shape) * 0.1 * std)
            m.running_var.mul_(torch.exp(rn(*m.running_var.shape) * 0.2))
    net.eval()


def random_image(w: int, h: int, seed: int) -> torch.Tensor:
    """A uniform RGB8 image `[h, w, 3]` (uint8) of the seed."""
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (h, w, 3), generator=g, dtype=torch.uint8)


def margins(net: OneOcc, images: dict[str, torch.Tensor]) -> dict[str, float]:
    """Relative top-1/top-2 logit gap (min over voxels) and, for top-k gates, the relative
    2nd/3rd gate-logit gap."""
    caught: list[torch.Tensor] = []
    hooks = []
    if net.decoder3d.amoe is not None and net.cfg.amoe.gate == "topk":
        for m in net.decoder3d.amoe:
            hooks.append(m.gate.register_forward_hook(lambda mod, i, o: caught.append(o.detach())))
    with torch.no_grad():
        logits = net(**images)["logits"][0]
    for h in hooks:
        h.remove()
    top = logits.topk(2, dim=0).values
    scale = float(logits.abs().max())
    out = {"label_gap": float((top[0] - top[1]).min()) / scale}
    if caught:
        gaps = []
        for gl in caught:
            s = gl[0].sort(dim=0, descending=True).values
            gaps.append(float((s[1] - s[2]).min()) / float(gl.abs().max()))
        out["topk_gap"] = min(gaps)
    return out


def run(cmd: list[str]) -> None:
    print("+ " + " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def make_calib(oneocc: str, dest: Path) -> None:
    """The 128x128 synthetic PAL calibration of `oneocc sim`."""
    with tempfile.TemporaryDirectory() as tmp:
        run([oneocc, "sim", "--out", tmp, "--preset", "quadocc", "--sequences", "1", "--frames", "1",
             "--raw", "128", "--size", "256x64"])
        found = sorted(Path(tmp).rglob("calib_results.txt"))
        if not found:
            raise RuntimeError("oneocc sim wrote no calib_results.txt")
        shutil.copy(found[0], dest)


def build(name: str, cfg_dict: dict, out: Path, oneocc: str, seed: int, calib: Path | None,
          max_tries: int = 80) -> dict:
    d = out / name
    d.mkdir(parents=True, exist_ok=True)
    cfg_text = json.dumps(cfg_dict, indent=2) + "\n"
    (d / "config.json").write_text(cfg_text)
    cfg = Config.from_json(cfg_text)
    cmd = [oneocc, "tables", "--config", str(d / "config.json"), "--out", str(d / "tables.safetensors")]
    if cfg.raw_size is not None:
        if calib is None:
            make_calib(oneocc, d / "calib_results.txt")
        else:
            shutil.copy(calib, d / "calib_results.txt")
        cmd += ["--calib", str(d / "calib_results.txt")]
    run(cmd)
    tables = Tables.load(d / "tables.safetensors")

    for attempt in range(max_tries):
        s = seed + attempt
        torch.manual_seed(s)
        rgb = {v: random_image(*cfg.view_size(v), seed=s * 10 + k) for k, v in enumerate(cfg.views)}
        images = {v: normalise(x, cfg.exposure) for v, x in rgb.items()}
        calib_imgs = {v: torch.cat([x, normalise(random_image(*cfg.view_size(v), seed=s * 10 + 5 + k), cfg.exposure)])
                      for k, (v, x) in enumerate(images.items())}
        net = OneOcc(cfg, tables)
        randomise(net, calib_imgs, s)
        mg = margins(net, images)
        if min(mg.values()) > MARGIN:
            break
        print(f"{name}: seed {s} margins {mg}: too small, next seed", flush=True)
    else:
        raise RuntimeError(f"{name}: no robust seed in {max_tries} tries")

    with torch.no_grad():
        out_ = net(**images, trace=True)
    stages = out_["stages"]
    export_weights(net, d / "weights.safetensors")
    # the exported weights reproduce the logits
    net2 = OneOcc(Config.from_json(cfg_text), tables)
    load_checkpoint(net2, d / "weights.safetensors")
    net2.eval()
    with torch.no_grad():
        again = net2(**images)["logits"]
    assert torch.equal(again, out_["logits"]), "weights round trip changed the logits"

    from safetensors.torch import save_file

    meta = {"model": name, "seed": str(s), "torch": torch.__version__,
            "label_gap_rel": f"{mg['label_gap']:.3e}"}
    if "topk_gap" in mg:
        meta["topk_gap_rel"] = f"{mg['topk_gap']:.3e}"
    save_file({k: v.contiguous() for k, v in stages.items()}, str(d / "golden.safetensors"), metadata=meta)
    info = {"seed": s, "margins": mg, "stages": len(stages),
            "bytes": sum(f.stat().st_size for f in d.iterdir()),
            "gdc": {k: [round(float(x), 4) for x in v] for k, v in stages.items() if k.startswith("gdc.")},
            "label_hist": np.bincount(stages["labels"].numpy().ravel(), minlength=cfg.n_classes).tolist()}
    print(f"{name}: {json.dumps(info)}", flush=True)
    return info


README = """# Golden tensors of the OneOcc network (docs/network.md section 5)

Made by the PyTorch reference (`python/oneocc_ref`), do not edit by hand:

    {command}

A stage added to the list later is added to these files by `python -m oneocc_ref.golden
--extend` (from their own weights and input; the committed stages must come out within 1e-5).

torch {torch}, numpy {numpy}, safetensors {safetensors}; CPU, float32. Base seed {seed}
(each model's seed is in its `golden.safetensors` metadata `seed` and below).

Per model folder:
- `config.json`: the small configuration (docs/network.md section 1);
- `tables.safetensors`: `oneocc tables --config config.json --out tables.safetensors
  [--calib calib_results.txt]` (the Rust CLI; the reference sampled exactly these tables);
- `calib_results.txt` (dual only): the 128x128 synthetic PAL of
  `oneocc sim --preset quadocc --sequences 1 --frames 1 --raw 128 --size 256x64`;
- `weights.safetensors`: the exporter's weights (state_dict minus `num_batches_tracked`, f32,
  metadata `config`);
- `golden.safetensors`: every stage of section 5, batch element 0, channels last, f32
  (`input.{{v}}` the normalised input of a uniform random RGB8 image, `enc.{{v}}.{{i}}`,
  `gdc.{{v}}.{{i}}`, `lift.{{v}}.{{g}}.{{l}}`, `level.{{l}}`, `in_proj.{{l}}` (bigrid and polar grids),
  `dec.{{l}}`, `logits`) and `labels` (u8, the argmax of the logits).

Parameters are random (conv/linear weights N(0, 1/fan_in), biases N(0, 0.1), BN/GN affine,
fusion weights, GDC linears set for offsets of 0.5-3 feature pixels), BN running statistics
from one train-mode pass over the input and a second random image, then perturbed; the model
runs in eval mode. A seed is accepted only when every voxel's top-1/top-2 logit gap (and for the
top-k gate every 2nd/3rd gate-logit gap) exceeds {margin} of the logits' scale.

| model | what it covers | seed | label gap (rel) | top-k gap (rel) | GDC offsets (px) |
| --- | --- | --- | --- | --- | --- |
{rows}

"label gap" is the smallest top-1 minus top-2 logit over the voxels divided by max |logit|: a
backend whose logits stay within that of the reference agrees on every label (the argmax
criterion of 99.99 % allows no flip at 4096 voxels). The aux heads are not golden stages (training
only); their weights are in `weights.safetensors` where `aux_heads` is on. Regenerating needs the
`oneocc` binary (its `tables` and `sim` commands); the result is deterministic for a given torch.
"""


def stage_error(got: torch.Tensor, want: torch.Tensor) -> float:
    """Max over the elements of `|got - want| / max(|want|, rms(want))`."""
    return float(((got - want).abs() / torch.maximum(want.abs(), want.pow(2).mean().sqrt())).max())


def retrace(d: Path) -> tuple[dict[str, torch.Tensor], dict[str, str], dict[str, torch.Tensor]]:
    """A committed golden folder `d` run again: its stages, their metadata, and the stages
    the reference traces from the folder's config, tables, weights and input."""
    from safetensors import safe_open

    cfg = Config.from_json((d / "config.json").read_text())
    net = OneOcc(cfg, Tables.load(d / "tables.safetensors"))
    load_checkpoint(net, d / "weights.safetensors")
    net.eval()
    with safe_open(str(d / "golden.safetensors"), "pt") as f:
        gold = {k: f.get_tensor(k) for k in f.keys()}
        meta = f.metadata()
    imgs = {v: gold[f"input.{v}"].permute(2, 0, 1).unsqueeze(0).contiguous() for v in cfg.views}
    with torch.no_grad():
        traced = net(**imgs, trace=True)["stages"]
    return gold, meta, traced


def extend(d: Path, tol: float = 1e-5) -> list[str]:
    """Adds to `d/golden.safetensors` the stages the reference traces and the file lacks (a
    stage name new to section 5), from the folder's own weights and input ([`retrace`]).
    Every committed stage must come out again within `tol` ([`stage_error`]) and the labels
    equal, else nothing is written: the new stages then belong with the committed ones.
    Returns the names added."""
    from safetensors.torch import save_file

    gold, meta, traced = retrace(d)
    for k, want in gold.items():
        got = traced.get(k)
        if got is None or got.shape != want.shape:
            raise RuntimeError(f"{d}: stage {k} is not one the reference traces")
        if k == "labels" and not torch.equal(got, want):
            raise RuntimeError(f"{d}: the labels moved")
        if k != "labels" and (err := stage_error(got, want)) > tol:
            raise RuntimeError(f"{d}: stage {k} came out {err:.2e} from the committed one")
    added = sorted(set(traced) - set(gold))
    if added:
        new = {k: traced[k].contiguous() for k in added}
        save_file({**gold, **new}, str(d / "golden.safetensors"), metadata=meta)
    return added


WHAT = {
    "tiny": "ER 128x64 full sphere, bigrid 32x32x4 / polar 16x64x4, bilinear, softmax fusion, GDC, AMoE gradenergy K=4, aux heads",
    "q0": "Q0 MonoScene-like: cartesian, nearest, sum fusion, no GDC, no AMoE, no aux heads",
    "dual": "dual projection: ER 256x64 band [-50, 10] deg + raw PAL 128x128, bigrid, AMoE top-2 gate K=4, quadocc classes",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m oneocc_ref.golden", description="write the golden tensors")
    ap.add_argument("--out", type=Path, default=REPO / "tests" / "data" / "net")
    ap.add_argument("--oneocc", default=str(REPO / "target" / "release" / "oneocc"))
    ap.add_argument("--calib", type=Path, help="calib_results.txt for dual (default: made with oneocc sim)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--only", action="append", choices=["tiny", "q0", "dual"])
    ap.add_argument("--extend", action="store_true",
                    help="add the stages the committed goldens lack, from their own weights and input")
    args = ap.parse_args(argv)
    torch.set_num_threads(min(2, torch.get_num_threads()))
    if args.extend:
        for name in golden_configs():
            if not args.only or name in args.only:
                print(f"{name}: added {extend(args.out / name)}", flush=True)
        return 0
    cfgs = golden_configs()
    infos = {}
    for k, (name, c) in enumerate(cfgs.items()):
        if args.only and name not in args.only:
            continue
        infos[name] = build(name, c, args.out, args.oneocc, args.seed + 1000 * k, args.calib)
    if not args.only:
        import safetensors

        rows = []
        for name, info in infos.items():
            mg = info["margins"]
            rows.append(f"| {name} | {WHAT[name]} | {info['seed']} | {mg['label_gap']:.2e} | "
                        f"{(format(mg['topk_gap'], '.2e') if 'topk_gap' in mg else '-')} | "
                        f"{'; '.join(f'{k}: {v}' for k, v in info['gdc'].items()) or '-'} |")
        command = "python -m oneocc_ref.golden --out tests/data/net   # from python/, after cargo build --release"
        (args.out / "README.md").write_text(README.format(
            command=command, torch=torch.__version__, numpy=np.__version__,
            safetensors=safetensors.__version__, seed=args.seed, margin=MARGIN, rows="\n".join(rows)))
    total = sum(f.stat().st_size for f in args.out.rglob("*") if f.is_file())
    print(f"total under {args.out}: {total / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
