"""Calibration-noise augmentation for training (supplementary Sec. 1.6, the paper's dagger rows):
the test-time protocol of `oneocc predict --calib-noise` (Rust `lift::CalibrationNoise`) applied
to the model's projection tables, with a fresh draw every training step.

With ratio `p`, image `W x H` and centre `c = (W/2, H/2)`, a visible voxel's pixel `uv` moves to
`uv' = uv + (uv - c) p r + p (a_i W, b_i H)` (intrinsic: one `r` per draw; extrinsic: `a_i, b_i`
per voxel; all uniform in `[-1, 1)`). A visible voxel whose `uv'` leaves the image becomes
masked (`v` outside `[0, H]`, or `u` outside `[0, W]` unless the ER image wraps a full turn);
masked voxels stay masked where they are. `uv'` is then brought into the image: `u` wrapped into
`[0, W)` on a full-turn ER image, else clipped to `[0, W]`; `v` clipped to `[0, H]`. The
tables store `x = u / s - 0.5` per feature scale `s`, so `uv = s0 (x0 + 0.5)` is read from the
first scale and every scale's positions are rewritten from `uv'`.

Only ER views: a raw annulus' image domain is the ring of its calibration (Rust `RawView`),
which the tables do not carry.

    aug = CalibNoiseAugment(model, ratio=0.05, mode="both")
    aug.draw(seed, step)     # perturb the model's table buffers (deterministic per seed, step)
    aug.restore()            # the clean tables again (validation, export)
"""

from __future__ import annotations

import torch

MODES = ("intrinsic", "extrinsic", "both")


def perturb(uv: torch.Tensor, mask: torch.Tensor, size: tuple[int, int], wrap: bool, ratio: float,
            r: float, ab: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """`uv [N, 2]` pixels, `mask [N]` (0/1) -> perturbed `(uv', mask')` as the module docs say;
    `r` the intrinsic draw (0 without intrinsic noise), `ab [N, 2]` the extrinsic draws (None
    without extrinsic noise)."""
    W, H = size
    uv = uv.to(torch.float64)
    centre = torch.tensor([0.5 * W, 0.5 * H], dtype=torch.float64)
    q = uv + (uv - centre) * (ratio * r)
    if ab is not None:
        q = q + ab.to(torch.float64) * torch.tensor([ratio * W, ratio * H], dtype=torch.float64)
    inside = (q[:, 1] >= 0) & (q[:, 1] <= H)
    if not wrap:
        inside &= (q[:, 0] >= 0) & (q[:, 0] <= W)
    u = torch.remainder(q[:, 0], W) if wrap else q[:, 0].clamp(0, W)
    q = torch.stack([u, q[:, 1].clamp(0, H)], dim=1)
    visible = mask > 0
    new_uv = torch.where(visible.unsqueeze(1), q, uv)
    new_mask = (visible & inside).to(mask.dtype)
    return new_uv, new_mask


class CalibNoiseAugment:
    """Per-step calibration noise on a `model.OneOcc`'s table buffers (ER views only)."""

    def __init__(self, model, ratio: float, mode: str = "both"):
        if mode not in MODES:
            raise ValueError(f"calibration-noise mode {mode!r}: expected one of {MODES}")
        if not 0.0 <= ratio < 1.0:
            raise ValueError(f"calibration-noise ratio {ratio}: expected 0 <= p < 1")
        cfg = model.cfg
        if any(v != "er" for v in cfg.views):
            raise ValueError(f"config `{cfg.name}` lifts a raw view: calibration-noise augmentation "
                             "supports ER views only (the annulus domain is not in the tables)")
        self.model, self.ratio, self.mode = model, ratio, mode
        self.scales = list(cfg.scales)
        self.entries = []  # (view, mask buffer name, [position buffer names], clean mask, clean uv)
        self.clean = {}  # buffer name -> clean copy (restored exactly)
        from .model import _buf
        for v in cfg.views:
            for g in cfg.grids:
                for l in range(cfg.levels):
                    mk = _buf(f"{v}.{g}.{l}.mask")
                    pk = [_buf(f"{v}.{g}.{l}.{i}.positions") for i in range(len(self.scales))]
                    for name in (mk, *pk):
                        self.clean[name] = getattr(model, name).clone()
                    mask = self.clean[mk]
                    uv = (getattr(model, pk[0]).to(torch.float64) + 0.5) * self.scales[0]
                    self.entries.append((v, mk, pk, mask, uv))

    def draw(self, seed: int, step: int) -> None:
        """Writes one draw, determined by `(seed, step)`, into the model's buffers."""
        g = torch.Generator().manual_seed((seed * 1000003 + step) % 2**63)
        intrinsic = self.mode in ("intrinsic", "both")
        extrinsic = self.mode in ("extrinsic", "both")
        r = float(torch.rand((), generator=g, dtype=torch.float64)) * 2 - 1 if intrinsic else 0.0
        for v, mk, pk, mask, uv in self.entries:
            ab = torch.rand(uv.shape, generator=g, dtype=torch.float64) * 2 - 1 if extrinsic else None
            new_uv, new_mask = perturb(uv, mask, self.model.cfg.view_size(v), self.model.wrap[v],
                                       self.ratio, r, ab)
            self._write(mk, pk, new_mask, new_uv)

    def restore(self) -> None:
        """The clean tables, bit for bit."""
        for name, clean in self.clean.items():
            getattr(self.model, name).copy_(clean)

    def _write(self, mk: str, pk: list[str], mask: torch.Tensor, uv: torch.Tensor) -> None:
        getattr(self.model, mk).copy_(mask)
        for name, s in zip(pk, self.scales):
            getattr(self.model, name).copy_((uv / s - 0.5).to(torch.float32))
