"""Smoke runs of the paper-size recipes on the CPU (docs/training.md, "Paper-size on a GPU node"):
`paper-h3o` two steps, `paper-quadocc` one step, through the same command a GPU node runs (with
`--device cpu`). Measured on a 2-core machine: paper-h3o 26 s a step, 4.6 GB peak; paper-quadocc
68 s a step, 10 GB peak.

    cd python && pytest -q tests/test_paper_smoke.py
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

PY = Path(__file__).resolve().parents[1]
REPO = PY.parent
BINARY = REPO / "target" / "release" / "oneocc"
sys.path.insert(0, str(PY))
from oneocc_ref.config import load_config  # noqa: E402
from oneocc_ref.tables import Tables  # noqa: E402


def run_train(config: Path, data: Path, out: Path, steps: int, *extra: str) -> dict:
    cmd = [sys.executable, "-m", "oneocc_ref.train", "--config", str(config), "--data", str(data),
           "--out", str(out), "--max-steps", str(steps), "--batch", "1", "--threads", "2", "--device", "cpu",
           "--no-val", "--skip-final", "--log-every", "1", "--oneocc", str(BINARY), *extra]
    r = subprocess.run(cmd, cwd=PY, env={**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}, capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    ck = torch.load(out / "ckpt.pt", map_location="cpu", weights_only=False)
    assert ck["state"]["step"] == steps, ck["state"]
    losses = [h["loss"] for h in ck["state"]["history"] if "loss" in h]
    assert len(losses) == steps and all(math.isfinite(v) and v > 0 for v in losses), losses
    return ck


def test_paper_h3o_trains_on_the_cpu():
    from PIL import Image
    config = REPO / "configs" / "paper-h3o.json"
    cfg = load_config(config)
    W, H = cfg.view_size("er")
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        d = tmp / "d" / "train" / "seq_0000"
        (d / "panorama_rgb").mkdir(parents=True)
        (d / "occupancy_gt").mkdir()
        for f in range(2):
            Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(d / "panorama_rgb" / f"{f:06d}.png")
            np.save(d / "occupancy_gt" / f"{f:06d}.npy",
                    rng.integers(0, cfg.n_classes, cfg.dims("cart", 0)).astype(np.uint8))
        Tables.synthetic(cfg, seed=0).save(tmp / "tables.safetensors")
        ck = run_train(config, tmp / "d", tmp / "out", 2, "--tables", str(tmp / "tables.safetensors"), "--fog", "0")
        assert sum(v.numel() for v in ck["model"].values()) > 6_000_000


def test_paper_quadocc_trains_on_the_cpu():
    """A one-sequence, two-frame QuadOcc-layout split from `oneocc sim` and `oneocc gt quadocc`;
    the training makes its tables and ER strips with the binary, as on real data."""
    assert BINARY.is_file(), f"{BINARY}: build it first (`cargo build --release -p oneocc`)"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        split = tmp / "d" / "train"
        for cmd in ([str(BINARY), "sim", "--out", str(split), "--preset", "quadocc", "--sequences", "1",
                     "--frames", "2", "--seed", "5"],
                    [str(BINARY), "gt", "quadocc", "--data", str(split)]):
            subprocess.run(cmd, check=True, capture_output=True)
        ck = run_train(REPO / "configs" / "paper-quadocc.json", tmp / "d", tmp / "out", 1)
        assert any(k.startswith("encoders.raw.") for k in ck["model"])
