"""Projection tables (docs/network.md section 4), written by `oneocc tables`, read here.

    t = Tables.load("T.safetensors")            # the Rust CLI's file
    t = Tables.synthetic(cfg, seed=0)           # random tables of the right shapes (tests)
    t.check(cfg)                                # every tensor the config needs, right shapes

Tensors (`t.tensors`, torch):
- `{v}.{g}.{l}.{i}.positions` f32 `[N, 2]` (`[x, y]` index space at scale `scales[i]`),
- `{v}.{g}.{l}.mask` u8 `[N]` (1 = in the view's FoV),
- `j.{l}` i32 `[N_cart]` (polar linear index, -1 = outside).
Metadata (`t.metadata`, str -> str): `wrap.{v}` ("true"/"false"), `dims.{g}.{l}` ("X,Y,Z"),
`feature_size.{v}.{i}` ("h,w").
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from .config import Config


class TablesError(ValueError):
    pass


class Tables:
    def __init__(self, tensors: dict[str, torch.Tensor], metadata: dict[str, str]):
        self.tensors = dict(tensors)
        self.metadata = dict(metadata or {})
        self._cache: dict = {}

    # ---- io -----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path) -> "Tables":
        from safetensors import safe_open

        tensors = {}
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            for k in f.keys():
                tensors[k] = f.get_tensor(k)
        return cls(tensors, meta)

    def save(self, path: str | Path) -> None:
        from safetensors.torch import save_file

        save_file({k: v.contiguous() for k, v in self.tensors.items()}, str(path), metadata=self.metadata)

    # ---- accessors ----------------------------------------------------------------------
    def wrap(self, v: str) -> bool:
        s = self.metadata.get(f"wrap.{v}")
        if s not in ("true", "false"):
            raise TablesError(f"metadata wrap.{v}: expected 'true'/'false', got {s!r}")
        return s == "true"

    def dims(self, g: str, l: int, cfg: Config | None = None) -> tuple[int, int, int]:
        s = self.metadata.get(f"dims.{g}.{l}")
        if s is None:
            if cfg is None:
                raise TablesError(f"metadata dims.{g}.{l} missing")
            return cfg.dims(g, l)
        d = tuple(int(x) for x in s.split(","))
        if len(d) != 3:
            raise TablesError(f"dims.{g}.{l}: {s!r}")
        return d

    def feature_size(self, v: str, i: int) -> tuple[int, int]:
        s = self.metadata.get(f"feature_size.{v}.{i}")
        if s is None:
            raise TablesError(f"metadata feature_size.{v}.{i} missing")
        h, w = (int(x) for x in s.split(","))
        return h, w

    def positions(self, v: str, g: str, l: int, i: int) -> torch.Tensor:
        return self._get(f"{v}.{g}.{l}.{i}.positions")

    def mask(self, v: str, g: str, l: int) -> torch.Tensor:
        return self._get(f"{v}.{g}.{l}.mask")

    def j(self, l: int) -> torch.Tensor:
        return self._get(f"j.{l}")

    def _get(self, k: str) -> torch.Tensor:
        if k not in self.tensors:
            raise TablesError(f"tables: no tensor {k!r} (have {sorted(self.tensors)[:8]}...)")
        return self.tensors[k]

    # ---- checks -------------------------------------------------------------------------
    def check(self, cfg: Config) -> None:
        """Raises `TablesError` unless every tensor `cfg` needs is here with the right shape."""
        need_j = cfg.grid_type in ("polar", "bigrid")
        for l in range(cfg.levels):
            for g in cfg.grids:
                d = self.dims(g, l, cfg)
                if d != cfg.dims(g, l):
                    raise TablesError(f"dims.{g}.{l} = {d}, config gives {cfg.dims(g, l)}")
                n = math.prod(d)
                for v in cfg.views:
                    m = self.mask(v, g, l)
                    if tuple(m.shape) != (n,):
                        raise TablesError(f"{v}.{g}.{l}.mask: shape {tuple(m.shape)}, need ({n},)")
                    for i in range(len(cfg.scales)):
                        p = self.positions(v, g, l, i)
                        if tuple(p.shape) != (n, 2) or p.dtype != torch.float32:
                            raise TablesError(f"{v}.{g}.{l}.{i}.positions: {tuple(p.shape)} {p.dtype}")
            if need_j:
                n = math.prod(cfg.cart_dims(l))
                jj = self.j(l)
                if tuple(jj.shape) != (n,):
                    raise TablesError(f"j.{l}: shape {tuple(jj.shape)}, need ({n},)")
                npol = math.prod(cfg.polar_dims(l))
                if int(jj.max()) >= npol or int(jj.min()) < -1:
                    raise TablesError(f"j.{l}: index out of [-1, {npol})")
        for v in cfg.views:
            self.wrap(v)
            for i, s in enumerate(cfg.scales):
                if self.feature_size(v, i) != cfg.feature_size(v, s):
                    raise TablesError(f"feature_size.{v}.{i} = {self.feature_size(v, i)}, "
                                      f"config gives {cfg.feature_size(v, s)}")

    # ---- synthetic ----------------------------------------------------------------------
    @classmethod
    def synthetic(cls, cfg: Config, seed: int = 0, wrap_er: bool | None = None,
                  visible: float = 0.8, outside: float = 0.1) -> "Tables":
        """Random tables of the shapes `cfg` needs (development and tests only): positions
        uniform over the image (a fraction `outside` up to one feature pixel beyond it),
        masks Bernoulli(`visible`), J uniform over the polar voxels with some -1."""
        rng = np.random.default_rng(seed)
        tensors, meta = {}, {}
        if wrap_er is None:
            wrap_er = True
        for v in cfg.views:
            meta[f"wrap.{v}"] = "true" if (v == "er" and wrap_er) else "false"
            for i, s in enumerate(cfg.scales):
                h, w = cfg.feature_size(v, s)
                meta[f"feature_size.{v}.{i}"] = f"{h},{w}"
        for l in range(cfg.levels):
            for g in cfg.grids:
                d = cfg.dims(g, l)
                meta[f"dims.{g}.{l}"] = ",".join(map(str, d))
                n = math.prod(d)
                for v in cfg.views:
                    W, H = cfg.view_size(v)
                    uv = rng.uniform(0, 1, size=(n, 2)) * np.array([W, H])
                    far = rng.uniform(0, 1, size=n) < outside
                    uv[far] += rng.normal(0, 16, size=(far.sum(), 2))
                    tensors[f"{v}.{g}.{l}.mask"] = torch.from_numpy(
                        (rng.uniform(0, 1, size=n) < visible).astype(np.uint8))
                    for i, s in enumerate(cfg.scales):
                        tensors[f"{v}.{g}.{l}.{i}.positions"] = torch.from_numpy(
                            (uv / s - 0.5).astype(np.float32))
            if cfg.grid_type in ("polar", "bigrid"):
                nc = math.prod(cfg.cart_dims(l))
                npol = math.prod(cfg.polar_dims(l))
                if "dims.cart.%d" % l not in meta:
                    meta[f"dims.cart.{l}"] = ",".join(map(str, cfg.cart_dims(l)))
                jj = rng.integers(0, npol, size=nc)
                jj[rng.uniform(0, 1, size=nc) < 0.1] = -1
                tensors[f"j.{l}"] = torch.from_numpy(jj.astype(np.int32))
        return cls(tensors, meta)
