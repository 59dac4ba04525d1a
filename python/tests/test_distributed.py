"""Data-parallel training (`torchrun`, gloo on the loopback): N processes with the same seed and
global batch train the weights one process trains.

    cd python && pytest -q tests/test_distributed.py

The tiny model on a six-frame random dataset with synthetic tables (no `oneocc` binary needed).
Equal to float rounding is not reachable after Adam steps: in the first step Adam moves every
weight by about the learning rate in the direction of its gradient's sign, so weights whose true
gradient is 0 (a BatchNorm bias before another normalisation) move by +-lr on rounding noise,
which differs with the summation order. The measure is therefore the norm of the difference over
the norm of the update, `||w_1 - w_N|| / ||w_1 - w_0||`: 0.86% measured for 2 processes with
`--sync-bn` after the test's 6 steps, 95% for plain DDP (per-process BatchNorm statistics), so
the tolerance below (3%) separates the two.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

PY = Path(__file__).resolve().parents[1]
CONFIG = PY.parent / "configs" / "tiny.json"
sys.path.insert(0, str(PY))
from oneocc_ref.config import load_config  # noqa: E402
from oneocc_ref.model import OneOcc  # noqa: E402
from oneocc_ref.tables import Tables  # noqa: E402

TOLERANCE = 0.03


def make_data(root: Path) -> Path:
    """Two sequences of three random frames at the tiny config's sizes; the tables file."""
    from PIL import Image
    cfg = load_config(CONFIG)
    W, H = cfg.view_size("er")
    rng = np.random.default_rng(0)
    for s in range(2):
        d = root / "train" / f"seq_{s:04d}"
        (d / "panorama_rgb").mkdir(parents=True)
        (d / "occupancy_gt").mkdir()
        for f in range(3):
            Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(d / "panorama_rgb" / f"{f:06d}.png")
            labels = rng.integers(0, cfg.n_classes, cfg.dims("cart", 0)).astype(np.uint8)
            np.save(d / "occupancy_gt" / f"{f:06d}.npy", labels)
    tables = root / "tables.safetensors"
    Tables.synthetic(cfg, seed=0).save(tables)
    return tables


def train(data: Path, out: Path, procs: int = 1, *extra: str) -> str:
    args = ["--config", str(CONFIG), "--data", str(data), "--tables", str(data / "tables.safetensors"),
            "--out", str(out), "--batch", "2", "--device", "cpu", "--threads", "1", "--no-val", "--skip-final",
            "--fog", "0", "--seed", "0", *extra]
    launcher = ([sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={procs}"]
                if procs > 1 else [sys.executable])
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "PYTHONWARNINGS": "ignore"}
    r = subprocess.run([*launcher, "-m", "oneocc_ref.train", *args], cwd=PY, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout


def weights(path: Path) -> dict[str, torch.Tensor]:
    sd = torch.load(path, map_location="cpu", weights_only=False)["model"]
    return {k: v for k, v in sd.items() if "running" not in k and "num_batches" not in k}


def relative_difference(a: dict, b: dict, init: dict) -> float:
    num = sum(float(((a[k] - b[k]) ** 2).sum()) for k in a)
    den = sum(float(((a[k] - init[k]) ** 2).sum()) for k in a)
    assert den > 1e-6, "the weights did not move"
    return (num / den) ** 0.5


def test_two_processes_train_the_weights_of_one():
    """1 process vs 2 gloo processes (`--sync-bn`), 2 epochs of 3 steps with the weight average,
    the 2-process run stopped after 3 steps and resumed: the same weights and average within
    the tolerance; plain DDP without `--sync-bn` is outside it; `--workers 1` changes nothing;
    rank 0 alone logs and writes."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_data(tmp / "d")
        torch.manual_seed(0)
        cfg = load_config(CONFIG)
        init = {k: v for k, v in OneOcc(cfg, Tables.synthetic(cfg, seed=0)).state_dict().items()
                if "running" not in k and "num_batches" not in k}
        common = ("--epochs", "2", "--average", "0.25")
        train(tmp / "d", tmp / "one", 1, *common)
        train(tmp / "d", tmp / "workers", 1, *common, "--workers", "1")
        first = train(tmp / "d", tmp / "two", 2, *common, "--sync-bn", "--max-steps", "3")
        resumed = train(tmp / "d", tmp / "two", 2, *common, "--sync-bn", "--resume")
        train(tmp / "d", tmp / "plain", 2, "--epochs", "2")

        one = weights(tmp / "one" / "ckpt.pt")
        for k, v in weights(tmp / "workers" / "ckpt.pt").items():
            assert torch.equal(v, one[k]), k
        two = weights(tmp / "two" / "ckpt.pt")
        d = relative_difference(one, two, init)
        assert d < TOLERANCE, d
        avg = lambda p: {k: v for k, v in torch.load(p, weights_only=False)["model"].items() if k in one}  # noqa: E731
        assert relative_difference(avg(tmp / "one" / "average.pt"), avg(tmp / "two" / "average.pt"), init) < TOLERANCE
        plain = relative_difference(one, weights(tmp / "plain" / "ckpt.pt"), init)
        print(f"||w_1 - w_2|| / ||w_1 - w_0||: --sync-bn {d:.4f}, plain DDP {plain:.4f}")
        assert plain > 3 * TOLERANCE, plain

        st = torch.load(tmp / "two" / "ckpt.pt", weights_only=False)["state"]
        assert st["step"] == 6 and st["epoch"] == 2, st
        assert first.count("trained 3 steps") == 1 and "2 processes" in first, first
        assert "resumed from" in resumed and resumed.count("trained 6 steps") == 1, resumed
        assert sorted(p.name for p in (tmp / "two").iterdir()) == [
            "average.pt", "ckpt.pt", "class_weights.json", "config.json", "history.json"]


def test_bf16_autocast_trains_with_the_f32_loss():
    """`--amp bf16` (autocast, the mixed-precision path a GPU takes; on the CPU only when asked):
    the first step's loss within 0.5% of the f32 run's (measured: 25.1013 against 25.1035), and
    fp16 is refused on the CPU with a one-line error."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_data(tmp / "d")
        loss = {}
        for amp in ("off", "bf16"):
            out = train(tmp / "d", tmp / amp, 1, "--max-steps", "1", "--amp", amp, "--log-every", "1")
            assert ("autocast torch.bfloat16" in out) == (amp == "bf16"), out
            loss[amp] = torch.load(tmp / amp / "ckpt.pt", weights_only=False)["state"]["history"][0]["loss"]
        assert abs(loss["bf16"] - loss["off"]) < 0.005 * loss["off"], loss
        r = subprocess.run([sys.executable, "-m", "oneocc_ref.train", "--config", str(CONFIG), "--data", str(tmp / "d"),
                            "--out", str(tmp / "fp16"), "--max-steps", "1", "--amp", "fp16"], cwd=PY,
                           capture_output=True, text=True)
        assert r.returncode != 0 and "fp16 autocast is for CUDA devices" in r.stderr, r.stderr[-2000:]


def test_channels_last_encoders_give_the_same_logits():
    """The channels-last layout CUDA runs take (`run`: encoders and images) is a layout only:
    the same logits as NCHW to f32 rounding."""
    from oneocc_ref.train import to_device
    cfg = load_config(CONFIG)
    torch.manual_seed(0)
    net = OneOcc(cfg, Tables.synthetic(cfg, seed=0)).eval()
    W, H = cfg.view_size("er")
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        ref = net(x)["logits"]
        net.encoders.to(memory_format=torch.channels_last)
        xl = to_device(x, torch.device("cpu"), channels_last=True)
        assert xl.is_contiguous(memory_format=torch.channels_last)
        got = net(xl)["logits"]
    assert torch.allclose(got, ref, rtol=1e-4, atol=1e-4), float((got - ref).abs().max())
