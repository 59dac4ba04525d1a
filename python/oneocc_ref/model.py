"""The OneOcc network v1 in PyTorch, exactly as docs/network.md defines it.

    cfg = preset("tiny"); tables = Tables.load("T.safetensors")
    net = OneOcc(cfg, tables)                       # tables=None: parameters only (no forward)
    out = net(er)                                   # er [B, 3, H, W] normalised (see normalise)
    out["logits"]                                   # [B, n_classes, X, Y, Z]
    out["aux"]                                      # {1: [B, n, X/2, Y/2, Z/2], 2: ...} (aux_heads)
    out = net(er, trace=True); out["stages"]        # golden stages (section 5), channels last, b = 0
    net(raw=raw_img)                                # projection "raw"; net(er, raw) for "dual"

State-dict keys are those of docs/network.md section 3; the projection tables are
non-persistent buffers (never in the state_dict). Volumes are `[B, C, X, Y, Z]` with the
C-order linear voxel index `n = (x Y + y) Z + z` of the tables.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import DEFAULT_EXPOSURE, Config
from .data import normalise as normalise_image
from .tables import Tables

BN_EPS = 1e-5
GN_EPS = 1e-5


def normalise(rgb8: torch.Tensor, exposure: str = DEFAULT_EXPOSURE) -> torch.Tensor:
    """RGB8 `[B, H, W, 3]` or `[H, W, 3]` (uint8 or float 0..255) -> `[B, 3, H, W]` f32: each
    image through `data.normalise` (the exposure gain, then the ImageNet mean / std of
    docs/network.md section 2)."""
    x = rgb8 if rgb8.dim() == 4 else rgb8.unsqueeze(0)
    return torch.from_numpy(np.stack([normalise_image(im.numpy(), exposure) for im in x.cpu()]))


def load_image(path, width: int, height: int) -> torch.Tensor:
    """An image file as RGB8 `[H, W, 3]` uint8 at `width x height`: resized with a triangle
    (bilinear) filter and a warning when it is another size (docs/network.md section 2).
    Feed it to `normalise`."""
    import warnings

    import numpy as np
    from PIL import Image

    im = Image.open(path).convert("RGB")
    if im.size != (width, height):
        warnings.warn(f"{path}: {im.size[0]}x{im.size[1]} resized to {width}x{height}")
        im = im.resize((width, height), Image.BILINEAR)
    return torch.from_numpy(np.asarray(im, dtype=np.uint8).copy())


def gelu(x: torch.Tensor) -> torch.Tensor:
    return F.gelu(x, approximate="none")


# ---------------------------------------------------------------------------------------------
# FLoSP sampling (the Rust `lift::flosp` definition, written with gathers)
# ---------------------------------------------------------------------------------------------

def _sample_points(pos: torch.Tensor, offset: torch.Tensor | None, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    """`p = pos [N, 2] + offset [B, 2]` (the f32 sum of the Rust definition) as `(x, y)`, each `[B, N]`."""
    p = pos.unsqueeze(0)
    p = p + offset.to(pos.dtype).unsqueeze(1) if offset is not None else p.expand(batch, -1, 2)
    return p[..., 0], p[..., 1]


def flosp_sample(feat: torch.Tensor, pos: torch.Tensor, offset: torch.Tensor | None,
                 mask: torch.Tensor, sampling: str, wrap: bool) -> torch.Tensor:
    """Samples `feat [B, C, h, w]` at `p = pos [N, 2] + offset [B, 2]` (f32, `[x, y]` index
    space: pixel `(x, y)` is `feat[:, :, y, x]`) -> `[B, N, C]`.

    Bilinear: taps `floor(p)`, `floor(p) + 1` with weights `1 - f, f`; nearest: the tap
    `floor(p + 0.5)` (computed as `floor(p) + (frac(p) >= 0.5)`, exact). A tap with `y` outside
    `[0, h)` reads 0; `x` outside `[0, w)` reads 0, or wraps modulo `w` when `wrap`.
    `mask [N]` (0/1, float) zeroes out-of-FoV voxels. Differentiable w.r.t. `feat` and
    `offset`; exports to ONNX (Floor, Gather, Mod, arithmetic)."""
    B, C, h, w = feat.shape
    N = pos.shape[0]
    px, py = _sample_points(pos, offset, B)
    flat = feat.permute(0, 2, 3, 1).reshape(B * h * w, C)
    base = (torch.arange(B, device=feat.device) * (h * w)).view(B, 1, 1)
    x0f, y0f = torch.floor(px), torch.floor(py)
    fx, fy = px - x0f, py - y0f
    x0, y0 = x0f.to(torch.int64), y0f.to(torch.int64)
    if sampling == "bilinear":
        xs = torch.stack([x0, x0 + 1, x0, x0 + 1], dim=-1)  # [B, N, 4]
        ys = torch.stack([y0, y0, y0 + 1, y0 + 1], dim=-1)
        wt = torch.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], dim=-1)
    elif sampling == "nearest":
        xs = (x0 + (fx >= 0.5).to(torch.int64)).unsqueeze(-1)  # [B, N, 1]
        ys = (y0 + (fy >= 0.5).to(torch.int64)).unsqueeze(-1)
        wt = torch.ones_like(px).unsqueeze(-1)
    else:
        raise ValueError(sampling)
    valid = (ys >= 0) & (ys < h)
    if wrap:
        xs = torch.remainder(xs, w)
    else:
        valid = valid & (xs >= 0) & (xs < w)
    idx = ys.clamp(0, h - 1) * w + xs.clamp(0, w - 1) + base
    T = idx.shape[-1]
    wt = wt * valid.to(feat.dtype) * mask.to(feat.dtype).view(1, N, 1)
    val = flat[idx.reshape(-1)].reshape(B, N, T, C)
    return (val * wt.unsqueeze(-1)).sum(dim=2)


def flosp_sample_grid(feat: torch.Tensor, pos: torch.Tensor, offset: torch.Tensor | None,
                      mask: torch.Tensor, wrap: bool) -> torch.Tensor:
    """The bilinear `flosp_sample` through `F.grid_sample` (one fused kernel and its backward,
    5.5x faster to train than the gathers): the same function to f32 rounding, equal in f64
    (`selftest.test_training_flosp_is_the_definition`). With `wrap`, `x` is reduced modulo `w` as `(floor(x) mod w) + frac(x)`
    and column 0 is appended after column `w - 1`, so the tap `w` reads column 0; `y` taps
    outside `[0, h)` read 0 (`padding_mode="zeros"`). Pixel index `x` maps to the grid
    coordinate `2 x / (w' - 1) - 1` (`align_corners=True`). Training only: ONNX export and the
    golden stages use the gathers."""
    B, C, h, w = feat.shape
    N = pos.shape[0]
    px, py = _sample_points(pos, offset, B)
    if wrap:
        x0 = torch.floor(px)
        px = torch.remainder(x0, w) + (px - x0)
        feat = torch.cat([feat, feat[..., :1]], dim=3)
    wp = feat.shape[3]
    grid = torch.stack([px * (2.0 / (wp - 1)) - 1, py * (2.0 / (h - 1)) - 1], dim=-1)
    v = F.grid_sample(feat, grid.unsqueeze(1).to(feat.dtype), mode="bilinear", padding_mode="zeros",
                      align_corners=True)[:, :, 0]  # [B, C, N]
    return (v * mask.to(feat.dtype).view(1, 1, N)).permute(0, 2, 1)


# ---------------------------------------------------------------------------------------------
# 2D encoder
# ---------------------------------------------------------------------------------------------


class Pointwise3d(nn.Conv3d):
    """A 1x1x1 Conv3d computed as one matrix product `W [O, C] @ x [B, C, N]`: the same
    parameters and state_dict keys as `nn.Conv3d(cin, cout, 1)`, and a backward pass many times
    faster on the CPU than mkldnn's 3D convolution."""

    def __init__(self, cin: int, cout: int, bias: bool = True):
        super().__init__(cin, cout, 1, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c = x.shape[:2]
        y = torch.matmul(self.weight.view(self.out_channels, c), x.reshape(b, c, -1))
        if self.bias is not None:
            y = y + self.bias.view(1, -1, 1)
        return y.view(b, self.out_channels, *x.shape[2:])


class ZFoldConv3d(nn.Conv3d):
    """A stride-1, same-padded Conv3d with few channels (CBAM's `k^3` 2 -> 1 conv, the AMoE
    gate) computed in training as one Conv2d over `(X, Y)` with `Z` folded into the channels:
    `W2[o Z + z_o, c Z + z_i, :, :] = W[o, c, :, :, z_i - z_o + k/2]` (0 outside the kernel), which
    is the zero-padded Z convolution written as a banded matrix. The same parameters and
    state_dict keys as `nn.Conv3d`; mkldnn's 3D backward for these shapes is 4-13x slower. Eval
    (ONNX export, golden stages) runs the plain Conv3d."""

    def __init__(self, cin: int, cout: int, k: int, bias: bool = True):
        super().__init__(cin, cout, k, padding=k // 2, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return super().forward(x)
        B, C, X, Y, Z = x.shape
        O, _, kx, ky, kz = self.weight.shape
        t = torch.arange(Z, device=x.device).view(1, Z) - torch.arange(Z, device=x.device).view(Z, 1) + kz // 2
        tap = torch.where((t >= 0) & (t < kz), t, torch.full_like(t, kz))  # [z_o, z_i]; kz: the zero tap
        w = torch.cat([self.weight, self.weight.new_zeros(O, C, kx, ky, 1)], dim=4)[..., tap]
        w = w.permute(0, 4, 1, 5, 2, 3).reshape(O * Z, C * Z, kx, ky)  # [O, z_o, C, z_i, kx, ky]
        b = self.bias.repeat_interleave(Z) if self.bias is not None else None
        y = F.conv2d(x.permute(0, 1, 4, 2, 3).reshape(B, C * Z, X, Y), w, b, padding=self.padding[:2])
        return y.view(B, O, Z, X, Y).permute(0, 1, 3, 4, 2)


class ZFoldDepthwise3d(nn.Conv3d):
    """The depthwise `3^3` Conv3d of DWLite3D (padding 1, stride 1 or 2, no bias) computed in
    training as one grouped Conv2d over `(X, Y)` with `Z` folded into each channel's group:
    `W2[c Zo + z_o, z_i, :, :] = W[c, 0, :, :, z_i - s z_o + 1]` (0 outside the kernel), the
    strided zero-padded Z convolution as a banded matrix per channel. The same parameters and
    state_dict keys as `nn.Conv3d(c, c, 3, stride, 1, groups=c)`; mkldnn's depthwise 3D backward
    is 2-4x slower on the CPU (`tiny`'s level 0, 1 thread). Eval (ONNX export, golden stages)
    runs the plain Conv3d."""

    def __init__(self, c: int, stride: int):
        super().__init__(c, c, 3, stride=stride, padding=1, groups=c, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return super().forward(x)
        B, C, X, Y, Z = x.shape
        s = self.stride[0]
        Zo = (Z - 1) // s + 1
        t = torch.arange(Z, device=x.device).view(1, Z) - (torch.arange(Zo, device=x.device) * s).view(Zo, 1) + 1
        tap = torch.where((t >= 0) & (t < 3), t, torch.full_like(t, 3))  # [z_o, z_i]; 3: the zero tap
        w = torch.cat([self.weight, self.weight.new_zeros(C, 1, 3, 3, 1)], dim=4)[..., tap]
        w = w[:, 0].permute(0, 3, 4, 1, 2).reshape(C * Zo, Z, 3, 3)  # [C, z_o, z_i, kx, ky]
        y = F.conv2d(x.permute(0, 1, 4, 2, 3).reshape(B, C * Z, X, Y), w, stride=s, padding=1, groups=C)
        return y.view(B, C, Zo, *y.shape[-2:]).permute(0, 1, 3, 4, 2)


class ConvBn(nn.Module):
    """`.conv` Conv2d (no bias) + `.bn` BatchNorm2d (+ SiLU when `act`)."""

    def __init__(self, cin: int, cout: int, k: int, stride: int = 1, groups: int = 1, act: bool = True):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, groups=groups, bias=False)
        self.bn = nn.BatchNorm2d(cout, eps=BN_EPS)
        self.act = act

    def forward(self, x):
        x = self.bn(self.conv(x))
        return F.silu(x) if self.act else x


class SqueezeExcite(nn.Module):
    def __init__(self, ce: int, cs: int):
        super().__init__()
        self.reduce = nn.Conv2d(ce, cs, 1, bias=True)
        self.expand = nn.Conv2d(cs, ce, 1, bias=True)

    def forward(self, x):
        s = x.mean(dim=(2, 3), keepdim=True)
        s = torch.sigmoid(self.expand(F.silu(self.reduce(s))))
        return x * s


class MBConv(nn.Module):
    def __init__(self, cin: int, ce: int, cout: int, cs: int, k: int, stride: int, expand: int):
        super().__init__()
        if expand != 1:
            self.expand = ConvBn(cin, ce, 1)
        else:
            self.expand = None
        self.dw = ConvBn(ce, ce, k, stride=stride, groups=ce)
        self.se = SqueezeExcite(ce, cs)
        self.project = ConvBn(ce, cout, 1, act=False)
        self.residual = stride == 1 and cin == cout

    def forward(self, x):
        y = self.expand(x) if self.expand is not None else x
        y = self.project(self.se(self.dw(y)))
        return y + x if self.residual else y


class Head(nn.Module):
    def __init__(self, groups: int, cin: int, cout: int):
        super().__init__()
        self.norm = nn.GroupNorm(groups, cin, eps=GN_EPS, affine=True)
        self.proj = nn.Conv2d(cin, cout, 1, bias=True)

    def forward(self, x):
        return self.proj(self.norm(x))


def up2(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)


class Encoder2D(nn.Module):
    """EfficientNet MBConv backbone + UNet decoder + per-scale GroupNorm/1x1 heads."""

    def __init__(self, cfg: Config):
        super().__init__()
        self.stem = ConvBn(3, cfg.stem, 3, stride=2)
        specs = cfg.blocks()
        self.blocks = nn.ModuleList(
            MBConv(b.cin, b.ce, b.cout, b.cs, b.kernel, b.stride, b.expand) for b in specs)
        self.taps = cfg.taps()  # stride -> block index
        tc = cfg.tap_channels()
        d = cfg.decoder2d
        self.decoder = nn.ModuleList([
            ConvBn(tc[16], d[0], 3),
            ConvBn(d[0] + tc[8], d[1], 3),
            ConvBn(d[1] + tc[4], d[2], 3),
        ])
        self.scales = list(cfg.scales)
        self.heads = nn.ModuleList(Head(cfg.gn_groups, cfg.decoder_width(s), cfg.features) for s in cfg.scales)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """`[B, 3, H, W]` -> `F_s [B, C_feat, H/s, W/s]` for each entry of `scales`."""
        x = self.stem(x)
        e = {}
        for b, blk in enumerate(self.blocks):
            x = blk(x)
            for s, bi in self.taps.items():
                if bi == b:
                    e[s] = x
        d16 = self.decoder[0](e[16])
        d8 = self.decoder[1](torch.cat([up2(d16), e[8]], dim=1))
        d4 = self.decoder[2](torch.cat([up2(d8), e[4]], dim=1))
        d = {16: d16, 8: d8, 4: d4}
        return [head(d[s]) for head, s in zip(self.heads, self.scales)]


# ---------------------------------------------------------------------------------------------
# Lifting
# ---------------------------------------------------------------------------------------------

class ScaleFusion(nn.Module):
    """`weight [S, C]`, `bias [S]`: `logit_s = b_s + w_s . V_s`, `V = sum_s softmax_s V_s`."""

    def __init__(self, scales: int, channels: int):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(scales, channels))
        self.bias = nn.Parameter(torch.zeros(scales))

    def forward(self, vs: list[torch.Tensor]) -> torch.Tensor:
        # vs: S tensors [B, N, C]
        logits = torch.stack([(v * self.weight[s]).sum(-1) + self.bias[s] for s, v in enumerate(vs)], dim=-1)
        alpha = torch.softmax(logits, dim=-1)
        out = vs[0] * alpha[..., 0:1]
        for s in range(1, len(vs)):
            out = out + vs[s] * alpha[..., s:s + 1]
        return out


class P2C(nn.Module):
    def __init__(self, c: int, reduce: bool):
        super().__init__()
        self.align = Pointwise3d(c, c, bias=True)
        self.reduce = Pointwise3d(2 * c, c, bias=True) if reduce else None


# ---------------------------------------------------------------------------------------------
# 3D decoder
# ---------------------------------------------------------------------------------------------

class DW3D(nn.Module):
    """`DW(c)`: dw 3x3x3 + bn1 + GELU -> pw 1x1x1 + bn2 -> + x."""

    def __init__(self, c: int):
        super().__init__()
        self.dw = ZFoldDepthwise3d(c, 1)
        self.bn1 = nn.BatchNorm3d(c, eps=BN_EPS)
        self.pw = Pointwise3d(c, c, bias=False)
        self.bn2 = nn.BatchNorm3d(c, eps=BN_EPS)

    def forward(self, x):
        return self.bn2(self.pw(gelu(self.bn1(self.dw(x))))) + x


class Down3D(nn.Module):
    """`Down(a, b)`: dw 3x3x3 stride 2 + bn1 + GELU -> pw 1x1x1 (a -> b) + bn2."""

    def __init__(self, a: int, b: int):
        super().__init__()
        self.dw = ZFoldDepthwise3d(a, 2)
        self.bn1 = nn.BatchNorm3d(a, eps=BN_EPS)
        self.pw = Pointwise3d(a, b, bias=False)
        self.bn2 = nn.BatchNorm3d(b, eps=BN_EPS)

    def forward(self, x):
        return self.bn2(self.pw(gelu(self.bn1(self.dw(x)))))


def up3(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=2.0, mode="trilinear", align_corners=False)


def _replicate_pad(y: torch.Tensor, dim: int) -> torch.Tensor:
    n = y.shape[dim]
    return torch.cat([y.narrow(dim, 0, 1), y, y.narrow(dim, n - 1, 1)], dim=dim)


def grad_energy3d(y: torch.Tensor) -> torch.Tensor:
    """`[B, c, X, Y, Z]` -> `[B, 1, X, Y, Z]`: `(1/c) sum_c sum_axes ((Y[v+e] - Y[v-e]) / 2)^2`,
    replicate border."""
    e = None
    for dim in (2, 3, 4):
        n = y.shape[dim]
        p = _replicate_pad(y, dim)
        d = (p.narrow(dim, 2, n) - p.narrow(dim, 0, n)) / 2
        e = d * d if e is None else e + d * d
    return e.mean(dim=1, keepdim=True)


def top2_softmax(logits: torch.Tensor) -> torch.Tensor:
    """Softmax over dim 1 restricted to the 2 largest entries (ties to the lower index); the
    others get 0."""
    k = logits.shape[1]
    if k <= 2:
        return torch.softmax(logits, dim=1)
    lk = logits.unsqueeze(2)  # [B, K(k), 1, ...]
    lj = logits.unsqueeze(1)  # [B, 1, K(j), ...]
    lower = torch.tril(torch.ones(k, k, dtype=torch.bool, device=logits.device), diagonal=-1)  # [k, j]: j < k
    lower = lower.view((1, k, k) + (1,) * (logits.dim() - 2))
    beats = (lj > lk) | ((lj == lk) & lower)
    rank = beats.to(torch.int64).sum(dim=2)
    keep = rank < 2
    masked = torch.where(keep, logits, torch.full_like(logits, float("-inf")))
    return torch.softmax(masked, dim=1)


class ChannelAttention(nn.Module):
    def __init__(self, c: int, h: int):
        super().__init__()
        self.fc1 = Pointwise3d(c, h, bias=True)
        self.fc2 = Pointwise3d(h, c, bias=True)

    def forward(self, x):
        gap = x.mean(dim=(2, 3, 4), keepdim=True)
        gmp = x.amax(dim=(2, 3, 4), keepdim=True)
        a = self.fc2(F.relu(self.fc1(gap))) + self.fc2(F.relu(self.fc1(gmp)))
        return x * torch.sigmoid(a)


class SpatialAttention(nn.Module):
    def __init__(self, k: int):
        super().__init__()
        self.conv = ZFoldConv3d(2, 1, k, bias=True)

    def forward(self, x):
        s = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        return x * torch.sigmoid(self.conv(s))


class Expert(nn.Module):
    def __init__(self, c: int, hidden: int):
        super().__init__()
        self.fc1 = Pointwise3d(c, hidden, bias=True)
        self.fc2 = Pointwise3d(hidden, c, bias=True)

    def forward(self, x):
        return self.fc2(gelu(self.fc1(x)))


class _ExpertMixture(torch.autograd.Function):
    """`Y + sum_k alpha_k (W2_k gelu(W1_k Y + b1_k) + b2_k)` over all K experts at once, in chunks
    of voxels small enough to stay in cache, keeping only `Y` and `alpha` for the backward pass
    (which recomputes the hidden layer). With the stacked weights `W1 = [W1_1; ..; W1_K]`
    `[K h, C]`, `W2 = [W2_1 .. W2_K]` `[C, K h]` and `B2 = [b2_1 .. b2_K]` `[C, K]`:
    `U = W1 Y + b1`, `out = Y + W2 (alpha (x) gelu(U)) + B2 alpha`, since
    `alpha_k (W2_k H_k + b2_k) = W2_k (alpha_k H_k) + b2_k alpha_k`."""

    CHUNK = 2048

    @staticmethod
    def chunks(y: torch.Tensor):
        """(batch index, voxel slice) over `y [B, C, N]`, `CHUNK` voxels at a time."""
        return ((b, slice(s, s + _ExpertMixture.CHUNK))
                for b in range(y.shape[0]) for s in range(0, y.shape[2], _ExpertMixture.CHUNK))

    @staticmethod
    def forward(ctx, y, alpha, w1, b1, w2, b2):  # y [B, C, N], alpha [B, K, N]
        k = alpha.shape[1]
        out = torch.empty_like(y)
        for b, n in _ExpertMixture.chunks(y):
            yc, ac = y[b, :, n], alpha[b, :, n]
            h = gelu(torch.addmm(b1.unsqueeze(1), w1, yc))
            hs = (h.view(k, -1, h.shape[1]) * ac.unsqueeze(1)).view_as(h)
            out[b, :, n] = torch.addmm(yc, w2, hs).addmm_(b2, ac)
        ctx.save_for_backward(y, alpha, w1, b1, w2, b2)
        return out

    @staticmethod
    def backward(ctx, grad):
        y, alpha, w1, b1, w2, b2 = ctx.saved_tensors
        k = alpha.shape[1]
        grad = grad.contiguous()
        dy, dalpha = torch.empty_like(y), torch.empty_like(alpha)
        dw1, db1, dw2, db2 = (torch.zeros_like(t) for t in (w1, b1, w2, b2))
        for b, n in _ExpertMixture.chunks(y):
            yc, ac, gc = y[b, :, n], alpha[b, :, n], grad[b, :, n]
            u = torch.addmm(b1.unsqueeze(1), w1, yc)
            h = gelu(u).view(k, -1, u.shape[1])  # [K, h, n]
            dw2.addmm_(gc, (h * ac.unsqueeze(1)).view_as(u).t())
            db2.addmm_(gc, ac.t())
            dh = torch.mm(w2.t(), gc).view_as(h)  # d out / d (alpha_k H_k)
            dalpha[b, :, n] = (dh * h).sum(1).addmm_(b2.t(), gc)
            du = torch.ops.aten.gelu_backward(dh.mul_(ac.unsqueeze(1)).view_as(u), u, approximate="none")
            dw1.addmm_(du, yc.t())
            db1.add_(du.sum(1))
            dy[b, :, n] = torch.addmm(gc, w1.t(), du)
        return dy, dalpha, dw1, db1, dw2, db2


def expert_mixture_chunked(y: torch.Tensor, alpha: torch.Tensor, experts: nn.ModuleList) -> torch.Tensor:
    """`AMoE3D.mixture` as one chunked kernel (`_ExpertMixture`): training only; about 2x faster
    forward + backward than the per-expert definition at level 0 of `tiny` (`[2, 16, 64, 64, 8]`,
    4 experts, 1 thread: 70-110 ms against 150-205 ms over repeated runs), where the per-expert
    tensors do not fit in cache."""
    B, C = y.shape[:2]
    K = len(experts)
    hidden = experts[0].fc1.out_channels
    w1 = torch.cat([ex.fc1.weight.view(hidden, C) for ex in experts])
    b1 = torch.cat([ex.fc1.bias for ex in experts])
    w2 = torch.cat([ex.fc2.weight.view(C, hidden) for ex in experts], dim=1)
    b2 = torch.stack([ex.fc2.bias for ex in experts], dim=1)
    args = (y.reshape(B, C, -1), alpha.reshape(B, K, -1), w1, b1, w2, b2)
    if not torch.is_autocast_enabled(y.device.type):
        return _ExpertMixture.apply(*args).view(y.shape)
    # a custom Function is not autocast: under mixed precision it runs in f32 (its inputs cast)
    with torch.autocast(y.device.type, enabled=False):
        return _ExpertMixture.apply(*(t.float() for t in args)).view(y.shape)


class AMoE3D(nn.Module):
    """CBAM (channel then spatial) -> GradEnergy3D -> gate -> `Y + sum_k alpha_k E_k(Y)`."""

    def __init__(self, c: int, experts: int, gate: str, hidden: int, reduction: int, spatial_kernel: int):
        super().__init__()
        self.ca = ChannelAttention(c, max(1, c // reduction))
        self.sa = SpatialAttention(spatial_kernel)
        self.gate = ZFoldConv3d(1, experts, 3, bias=True)
        self.experts = nn.ModuleList(Expert(c, hidden) for _ in range(experts))
        self.gate_kind = gate
        self.k = experts

    def gates(self, y: torch.Tensor) -> torch.Tensor:
        """alpha `[B, K, X, Y, Z]` of the attended features `y`."""
        if self.gate_kind == "uniform":
            b, _, x, yy, z = y.shape
            return torch.full((b, self.k, x, yy, z), 1.0 / self.k, dtype=y.dtype, device=y.device)
        g = self.gate(grad_energy3d(y))
        if self.gate_kind == "gradenergy":
            return torch.softmax(g, dim=1)
        if self.gate_kind == "topk":
            return top2_softmax(g)
        raise ValueError(self.gate_kind)

    def mixture(self, y: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        """`Y + sum_k alpha_k E_k(Y)`, expert by expert (the definition; eval and export)."""
        out = y
        for k, ex in enumerate(self.experts):
            out = out + alpha[:, k:k + 1] * ex(y)
        return out

    def forward(self, x):
        y = self.sa(self.ca(x))
        alpha = self.gates(y)
        return expert_mixture_chunked(y, alpha, self.experts) if self.training else self.mixture(y, alpha)


class DWLite3D(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        c = cfg.decoder3d
        C = cfg.features
        self.in_proj = nn.ModuleList(Pointwise3d(C, c[l], bias=True) for l in range(3))
        self.enc = nn.ModuleList(DW3D(c[l]) for l in range(3))
        self.down = nn.ModuleList(Down3D(c[l], c[l + 1]) for l in range(2))
        self.up = nn.ModuleList(Pointwise3d(c[l + 1], c[l], bias=True) for l in range(2))
        self.dec = nn.ModuleList(DW3D(c[l]) for l in range(2))
        if cfg.amoe is not None:
            a = cfg.amoe
            self.amoe = nn.ModuleList(
                AMoE3D(c[l], a.experts, a.gate, a.hidden, a.reduction, a.spatial_kernel) for l in range(3))
        else:
            self.amoe = None
        self.head = Pointwise3d(c[0], cfg.n_classes, bias=True)
        if cfg.aux_heads:
            self.aux = nn.ModuleDict({str(l): Pointwise3d(c[l], cfg.n_classes, bias=True) for l in (1, 2)})
        else:
            self.aux = None

    def _amoe(self, l: int, x):
        return self.amoe[l](x) if self.amoe is not None else x

    def forward(self, levels: list[torch.Tensor]):
        """`L_0, L_1, L_2` -> (logits, {l: aux_l}, [y_0, y_1, y_2])."""
        e0 = self.enc[0](self.in_proj[0](levels[0]))
        e1 = self.enc[1](self.down[0](e0) + self.in_proj[1](levels[1]))
        e2 = self.enc[2](self.down[1](e1) + self.in_proj[2](levels[2]))
        y2 = self._amoe(2, e2)
        y1 = self._amoe(1, self.dec[1](up3(self.up[1](y2)) + e1))
        y0 = self._amoe(0, self.dec[0](up3(self.up[0](y1)) + e0))
        logits = self.head(y0)
        aux = {}
        if self.aux is not None:
            aux = {1: self.aux["1"](y1), 2: self.aux["2"](y2)}
        return logits, aux, [y0, y1, y2]


# ---------------------------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------------------------

def _buf(key: str) -> str:
    return "tab_" + key.replace(".", "_")


def _cl(x: torch.Tensor) -> torch.Tensor:
    """Batch element 0, channels last (`[C, ...] -> [..., C]`), detached f32 copy."""
    x0 = x[0].detach()
    return x0.permute(*range(1, x0.dim()), 0).to(torch.float32).contiguous().clone()


class OneOcc(nn.Module):
    """The whole network (docs/network.md). `tables`: a `Tables` (or a path to the
    `oneocc tables` file); `None` builds the parameters only (state_dict work, no forward)."""

    def __init__(self, cfg: Config, tables: Tables | str | None = None):
        super().__init__()
        self.cfg = cfg
        C = cfg.features
        S = len(cfg.scales)
        self.encoders = nn.ModuleDict({v: Encoder2D(cfg) for v in cfg.views})
        if cfg.gdc:
            self.gdc = nn.ModuleDict({v: nn.ModuleList(nn.Linear(C, 2) for _ in cfg.scales) for v in cfg.views})
            self.reset_gdc()
        else:
            self.gdc = None
        if cfg.fusion == "softmax":
            self.lift = nn.ModuleDict({
                v: nn.ModuleDict({g: nn.ModuleList(ScaleFusion(S, C) for _ in range(cfg.levels))
                                  for g in cfg.grids})
                for v in cfg.views})
        else:
            self.lift = None
        if cfg.projection == "dual":
            self.dual = nn.ModuleDict({g: nn.ModuleList(Pointwise3d(2 * C, C, bias=True) for _ in range(cfg.levels))
                                       for g in cfg.grids})
        else:
            self.dual = None
        if cfg.grid_type in ("bigrid", "polar"):
            self.p2c = nn.ModuleList(P2C(C, cfg.grid_type == "bigrid") for _ in range(cfg.levels))
        else:
            self.p2c = None
        self.decoder3d = DWLite3D(cfg)
        #: the dual fusion's view dropout in training (`view_keep`; `train --view-dropout`)
        self.view_dropout = 0.0
        self.has_tables = False
        if tables is not None:
            self.set_tables(tables)

    # ---- tables -------------------------------------------------------------------------
    def reset_gdc(self) -> None:
        """Zero-initialises every GDC linear (identity warp)."""
        if self.gdc is not None:
            for lst in self.gdc.values():
                for lin in lst:
                    nn.init.zeros_(lin.weight)
                    nn.init.zeros_(lin.bias)

    def set_tables(self, tables: Tables | str) -> None:
        """Registers the tables the config needs as non-persistent buffers."""
        if not isinstance(tables, Tables):
            tables = Tables.load(tables)
        cfg = self.cfg
        tables.check(cfg)
        self.tables = tables
        self.wrap = {v: tables.wrap(v) for v in cfg.views}
        self.dims = {(g, l): tables.dims(g, l, cfg) for g in cfg.grids for l in range(cfg.levels)}
        self.cart_dims = [tables.dims("cart", l, cfg) for l in range(cfg.levels)]
        for v in cfg.views:
            for g in cfg.grids:
                for l in range(cfg.levels):
                    k = f"{v}.{g}.{l}.mask"
                    self.register_buffer(_buf(k), tables.mask(v, g, l).to(torch.float32), persistent=False)
                    for i in range(len(cfg.scales)):
                        k = f"{v}.{g}.{l}.{i}.positions"
                        self.register_buffer(_buf(k), tables.positions(v, g, l, i).to(torch.float32).contiguous(),
                                             persistent=False)
        if cfg.grid_type in ("bigrid", "polar"):
            for l in range(cfg.levels):
                j = tables.j(l).to(torch.int64)
                self.register_buffer(_buf(f"j.{l}") + "_idx", j.clamp(min=0), persistent=False)
                self.register_buffer(_buf(f"j.{l}") + "_valid", (j >= 0).to(torch.float32), persistent=False)
        self.has_tables = True

    def _t(self, key: str) -> torch.Tensor:
        return getattr(self, _buf(key))

    # ---- stages -------------------------------------------------------------------------
    def encode(self, images: dict[str, torch.Tensor]) -> dict[str, list[torch.Tensor]]:
        """`{v: [B, 3, H, W]}` -> `{v: [F_{v,s} for s in scales]}`."""
        return {v: self.encoders[v](images[v]) for v in self.cfg.views}

    def gdc_offsets(self, feats: dict[str, list[torch.Tensor]]) -> dict[str, list[torch.Tensor | None]]:
        """`{v: [(dx, dy) [B, 2] per scale]}` (None entries when `gdc` is off)."""
        if self.gdc is None:
            return {v: [None] * len(fs) for v, fs in feats.items()}
        return {v: [self.gdc[v][i](f.mean(dim=(2, 3))) for i, f in enumerate(fs)] for v, fs in feats.items()}

    def lift_volume(self, v: str, g: str, l: int, feats: list[torch.Tensor],
                    offsets: list[torch.Tensor | None]) -> torch.Tensor:
        """`V_{v,g,l}` after scale fusion, `[B, C, X, Y, Z]`."""
        cfg = self.cfg
        mask = self._t(f"{v}.{g}.{l}.mask")
        positions = [self._t(f"{v}.{g}.{l}.{i}.positions") for i in range(len(feats))]
        if self.training and cfg.sampling == "bilinear":  # the training kernel, same function
            vs = [flosp_sample_grid(f, p, o, mask, self.wrap[v]) for f, p, o in zip(feats, positions, offsets)]
        else:
            vs = [flosp_sample(f, p, o, mask, cfg.sampling, self.wrap[v]) for f, p, o in zip(feats, positions, offsets)]
        if self.lift is not None:
            V = self.lift[v][g][l](vs)
        else:
            V = vs[0]
            for x in vs[1:]:
                V = V + x
        B, N, C = V.shape
        X, Y, Z = self.dims[(g, l)]
        return V.permute(0, 2, 1).reshape(B, C, X, Y, Z)

    def polar_to_cart(self, l: int, cart: torch.Tensor | None, polar: torch.Tensor) -> torch.Tensor:
        B, C = polar.shape[:2]
        X, Y, Z = self.cart_dims[l]
        idx = getattr(self, _buf(f"j.{l}") + "_idx")
        valid = getattr(self, _buf(f"j.{l}") + "_valid")
        g = polar.reshape(B, C, -1).index_select(2, idx) * valid.view(1, 1, -1)
        aligned = self.p2c[l].align(g.reshape(B, C, X, Y, Z))
        if self.p2c[l].reduce is None:
            return aligned
        return self.p2c[l].reduce(torch.cat([cart, aligned], dim=1))

    def view_keep(self, batch: int, device: torch.device | str = "cpu") -> torch.Tensor | None:
        """View dropout of the dual fusion (training only): `[B, 2]` 0/1 factors on the lifted
        volumes of the views in `cfg.views` order. Each sample drops the first view with
        probability `view_dropout`, else the second with the same probability, never both
        (`u ~ U(0, 1)`: `u < p` drops view 0, `p <= u < 2 p` view 1), so that the fusion cannot
        lean on one view's look: a dropped view's volume is zeros, as a view outside its FoV.
        `None` (both kept) in eval mode or with `view_dropout` 0; draws from torch's global CPU
        generator, which the checkpoints carry, whatever `device` the factors go to."""
        p = self.view_dropout
        if not self.training or p <= 0:
            return None
        u = torch.rand(batch)
        return torch.stack([(u >= p), (u < p) | (u >= 2 * p)], dim=1).to(device, torch.float32)

    def lift_decode(self, feats: dict[str, list[torch.Tensor]], stages: dict | None = None):
        """Everything after the 2D encoders: GDC, lifting, dual, polar-to-Cartesian, DWLite3D.
        Returns (logits, aux, ys); fills `stages` (golden names) when given."""
        cfg = self.cfg
        offsets = self.gdc_offsets(feats)
        if stages is not None and self.gdc is not None:
            for v in cfg.views:
                for i, o in enumerate(offsets[v]):
                    stages[f"gdc.{v}.{i}"] = o[0].detach().to(torch.float32).clone()
        keep = None
        if self.dual is not None:
            f0 = next(iter(feats.values()))[0]
            keep = self.view_keep(f0.shape[0], f0.device)
        levels = []
        for l in range(cfg.levels):
            per_grid = {}
            for g in cfg.grids:
                vols = []
                for v in cfg.views:
                    V = self.lift_volume(v, g, l, feats[v], offsets[v])
                    if stages is not None:
                        stages[f"lift.{v}.{g}.{l}"] = _cl(V)
                    vols.append(V)
                if self.dual is not None:
                    if keep is not None:
                        vols = [V * keep[:, i].view(-1, 1, 1, 1, 1) for i, V in enumerate(vols)]
                    per_grid[g] = self.dual[g][l](torch.cat(vols, dim=1))
                else:
                    per_grid[g] = vols[0]
            if cfg.grid_type == "cartesian":
                L = per_grid["cart"]
            else:
                L = self.polar_to_cart(l, per_grid.get("cart"), per_grid["polar"])
            if stages is not None:
                stages[f"level.{l}"] = _cl(L)
                if cfg.grid_type != "cartesian":
                    # X_l, the decoder's first conv of L_l: the Rust graph composes it with the
                    # polar-to-Cartesian convs (all affine) and never makes L_l
                    stages[f"in_proj.{l}"] = _cl(self.decoder3d.in_proj[l](L))
            levels.append(L)
        logits, aux, ys = self.decoder3d(levels)
        if stages is not None:
            for l, y in enumerate(ys):
                stages[f"dec.{l}"] = _cl(y)
            stages["logits"] = _cl(logits)
            stages["labels"] = logits[0].detach().argmax(dim=0).to(torch.uint8)
        return logits, aux, ys

    def forward(self, er: torch.Tensor | None = None, raw: torch.Tensor | None = None, trace: bool = False):
        if not self.has_tables:
            raise RuntimeError("OneOcc built without tables: call set_tables first")
        given = {"er": er, "raw": raw}
        images = {}
        for v in self.cfg.views:
            x = given[v]
            if x is None:
                raise ValueError(f"projection {self.cfg.projection!r} needs the {v} image")
            w, h = self.cfg.view_size(v)
            if tuple(x.shape[1:]) != (3, h, w):
                raise ValueError(f"{v}: input {tuple(x.shape)}, need [B, 3, {h}, {w}]")
            images[v] = x
        stages = {} if trace else None
        if trace:
            for v, x in images.items():
                stages[f"input.{v}"] = _cl(x)
        feats = self.encode(images)
        if trace:
            for v, fs in feats.items():
                for i, f in enumerate(fs):
                    stages[f"enc.{v}.{i}"] = _cl(f)
        logits, aux, _ = self.lift_decode(feats, stages)
        out = {"logits": logits}
        if self.decoder3d.aux is not None:
            out["aux"] = aux
        if trace:
            out["stages"] = stages
        return out


# ---------------------------------------------------------------------------------------------
# Parameter accounting
# ---------------------------------------------------------------------------------------------

def parameter_counts(net: nn.Module) -> dict[str, int]:
    """Parameter count per top-level part (`encoders.er`, `gdc`, `lift`, `dual`, `p2c`,
    `decoder3d.*`) and `total`."""
    out: dict[str, int] = {}
    for k, p in net.named_parameters():
        parts = k.split(".")
        if parts[0] == "encoders":
            key = ".".join(parts[:2]) + "." + ("backbone" if parts[2] in ("stem", "blocks") else parts[2])
        elif parts[0] == "decoder3d":
            key = "decoder3d." + parts[1]
        else:
            key = parts[0]
        out[key] = out.get(key, 0) + p.numel()
    out["total"] = sum(p.numel() for p in net.parameters())
    return out
