"""MonoScene's losses for OneOcc (relation loss dropped, as the paper).

    weights = class_weights_from_counts(counts)          # [n] from per-class voxel counts
    total, parts = total_loss(net(er), target, weights, net.tables, cfg)
    total.backward()

`target`: `[B, X, Y, Z]` integer labels (uint8 or int64) of level 0, `0..n-1`, `255` = ignore.
`parts`: detached scalars `ce, sem_scal, geo_scal, fp` (level 0) and `aux{l}.ce`,
`aux{l}.sem_scal`, `aux{l}.geo_scal` for the aux heads (l = 1, 2) against
`downsample_labels` of the target; `total` = their sum (aux parts times `aux_weight`).

Definitions (astra-vision/MonoScene `monoscene/loss/ssc_loss.py`):
- `ce`: `cross_entropy(logits, target, weight=class_weights, ignore_index=255)` (mean over
  the weighted non-ignored voxels);
- `sem_scal`: per class present in the target, BCE-to-1 of precision, recall and specificity of
  the softmax probabilities over the non-ignored voxels, averaged over those classes;
- `geo_scal`: the same three terms for the binary non-empty probability `1 - p_empty`;
- `fp` (frustum proportion): voxels are grouped by the image patch (`frustum_grid` = columns x
  rows of the view image) their level-0 Cartesian table position falls in (FoV mask on,
  target != 255); per frustum, over the whole batch, `KL(target class proportion || mean
  predicted probability)` on the classes present; averaged over non-empty frustums.
"""

from __future__ import annotations


import torch
import torch.nn.functional as F

from .config import Config
from .tables import Tables

IGNORE = 255


def class_weights_from_counts(counts, min_count: float = 2.0) -> torch.Tensor:
    """MonoScene's `1 / log(freq + 0.001)` with `freq` the per-class voxel COUNTS of the
    training set (not fractions: `log` of a fraction is negative). Counts are clamped to
    `min_count` first so an absent class gets a finite positive weight (1 / log 2 = 1.44)."""
    c = torch.as_tensor(counts, dtype=torch.float64).clamp(min=min_count)
    return (1.0 / torch.log(c + 0.001)).to(torch.float32)


def class_counts(labels: torch.Tensor, n_classes: int) -> torch.Tensor:
    """Per-class voxel counts of a label tensor (255 ignored)."""
    x = labels.reshape(-1).to(torch.int64)
    x = x[x != IGNORE]
    return torch.bincount(x, minlength=n_classes)[:n_classes]


def _bce1(x: torch.Tensor) -> torch.Tensor:
    """`binary_cross_entropy(x, 1)` elementwise: `-log x`, the log clamped at -100 as torch."""
    return -torch.clamp(torch.log(x.clamp(0.0, 1.0)), min=-100.0)


def _ratio(num: torch.Tensor, den: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """`num / den` where `den > 0` (1 elsewhere, so its BCE term is 0) and that condition."""
    ok = den > 0
    return torch.where(ok, num / torch.where(ok, den, torch.ones_like(den)), torch.ones_like(num)), ok


def _local(x: torch.Tensor) -> torch.Tensor:
    return x


def _wide(x: torch.Tensor) -> torch.Tensor:
    """`x` in f32 when autocast made it f16 / bf16 (the losses are computed in f32 or wider)."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def ce_loss(logits: torch.Tensor, target: torch.Tensor, class_weights: torch.Tensor,
            allsum=_local) -> torch.Tensor:
    """`cross_entropy(weight=w, ignore_index=255)`: `sum w_t nll / sum w_t` over the
    non-ignored voxels of the (global) batch."""
    t = target.to(torch.int64)
    x = _wide(logits)
    w = class_weights.to(x)
    nll = F.cross_entropy(x, t, weight=w, ignore_index=IGNORE, reduction="none")
    keep = t != IGNORE
    den = allsum(w[torch.where(keep, t, torch.zeros_like(t))].mul(keep).sum().reshape(1))[0]
    num = allsum(nll.sum().reshape(1))[0]
    if not bool(den > 0):
        return logits.sum() * 0.0
    return num / den


def _flat(logits: torch.Tensor, target: torch.Tensor):
    B, n = logits.shape[:2]
    prob = torch.softmax(_wide(logits), dim=1).reshape(B, n, -1)
    t = target.to(torch.int64).reshape(B, -1)
    valid = (t != IGNORE).to(prob.dtype)
    return prob, t, valid


def sem_scal_loss(logits: torch.Tensor, target: torch.Tensor, allsum=_local) -> torch.Tensor:
    """MonoScene `sem_scal_loss` (logits `[B, n, ...]`, target `[B, ...]`), vectorised over
    classes: for each class present among the non-ignored target voxels, BCE-to-1 of
    precision `sum(p T) / sum(p)`, recall `sum(p T) / sum(T)` and specificity
    `sum((1 - p)(1 - T)) / sum(1 - T)`; the mean over the present classes."""
    prob, t, valid = _flat(logits, target)
    n = prob.shape[1]
    T = F.one_hot(torch.where(valid > 0, t, torch.zeros_like(t)), n).permute(0, 2, 1).to(prob.dtype)
    T = T * valid.unsqueeze(1)
    pv = prob * valid.unsqueeze(1)
    nom = allsum((pv * T).sum(dim=(0, 2)))
    psum = allsum(pv.sum(dim=(0, 2)))
    tsum = allsum(T.sum(dim=(0, 2)))
    nsum = allsum(valid.sum().reshape(1))[0] - tsum  # sum(1 - T) over valid voxels
    spec_num = allsum(((1 - prob) * (1 - T) * valid.unsqueeze(1)).sum(dim=(0, 2)))
    present = tsum > 0
    prec, ok_p = _ratio(nom, psum)
    rec, _ = _ratio(nom, tsum)
    spec, ok_s = _ratio(spec_num, nsum)
    per_class = _bce1(prec) * ok_p + _bce1(rec) + _bce1(spec) * ok_s
    count = present.sum()
    if int(count) == 0:
        return logits.sum() * 0.0
    return (per_class * present).sum() / count


def geo_scal_loss(logits: torch.Tensor, target: torch.Tensor, allsum=_local) -> torch.Tensor:
    """MonoScene `geo_scal_loss` (class 0 = empty) on the non-ignored voxels: BCE-to-1 of the
    precision, recall and specificity of the non-empty probability `1 - p_0`; a term whose
    denominator is 0 is left out."""
    prob, t, valid = _flat(logits, target)
    empty = prob[:, 0] * valid
    nonempty = (1 - prob[:, 0]) * valid
    nt = (t != 0).to(prob.dtype) * valid
    sums = allsum(torch.stack([(nt * nonempty).sum(), nonempty.sum(), nt.sum(), ((valid - nt) * empty).sum(),
                               (valid - nt).sum()]))
    inter = sums[0]
    prec, ok_p = _ratio(inter, sums[1])
    rec, ok_r = _ratio(inter, sums[2])
    spec, ok_s = _ratio(sums[3], sums[4])
    return _bce1(prec) * ok_p + _bce1(rec) * ok_r + _bce1(spec) * ok_s


def downsample_labels(labels: torch.Tensor) -> torch.Tensor:
    """`[B, X, Y, Z]` -> `[B, X/2, Y/2, Z/2]`: per 2x2x2 block the most frequent class among
    the non-empty, non-255 ones (ties to the lower class), else 0 if any voxel is 0, else 255."""
    B, X, Y, Z = labels.shape
    t = labels.to(torch.int64).reshape(B, X // 2, 2, Y // 2, 2, Z // 2, 2)
    t = t.permute(0, 1, 3, 5, 2, 4, 6).reshape(B, X // 2, Y // 2, Z // 2, 8)
    semantic = (t > 0) & (t != IGNORE)
    n = int(t[semantic].max()) + 1 if bool(semantic.any()) else 1
    onehot = F.one_hot(torch.where(semantic, t, torch.zeros_like(t)), num_classes=max(n, 1))
    counts = (onehot * semantic.unsqueeze(-1)).sum(dim=-2)  # [B, x, y, z, n]
    best = counts.argmax(dim=-1)  # first max: the lower class on ties
    has_sem = counts.amax(dim=-1) > 0
    any_empty = (t == 0).any(dim=-1)
    out = torch.where(has_sem, best, torch.where(any_empty, torch.zeros_like(best), torch.full_like(best, IGNORE)))
    return out.to(labels.dtype)


def frustum_ids(tables: Tables, cfg: Config, grid: tuple[int, int] = (8, 4)) -> torch.Tensor:
    """Frustum id `[N_cart0]` (int64, `row * cols + col`, -1 = none) of each level-0 Cartesian
    voxel: the image patch (`grid` = cols x rows) of the first view's level-0 table position
    (scale `scales[0]`, image pixel `u = (x + 0.5) s`), -1 where the FoV mask is off. Without a
    Cartesian table (grid_type `polar`) the polar table is read through `J_0`. Cached on
    `tables`."""
    key = ("frustum_ids", grid, cfg.views[0])
    cache = getattr(tables, "_cache", None)
    if cache is not None and key in cache:
        return cache[key]
    v = cfg.views[0]
    s = cfg.scales[0]
    cols, rows = grid
    W, H = cfg.view_size(v)
    if "cart" in cfg.grids:
        pos = tables.positions(v, "cart", 0, 0).to(torch.float64)
        mask = tables.mask(v, "cart", 0) != 0
    else:
        j = tables.j(0).to(torch.int64)
        pos = tables.positions(v, "polar", 0, 0).to(torch.float64)[j.clamp(min=0)]
        mask = (tables.mask(v, "polar", 0) != 0)[j.clamp(min=0)] & (j >= 0)
    u = (pos[:, 0] + 0.5) * s
    vv = (pos[:, 1] + 0.5) * s
    c = torch.floor(u * cols / W).to(torch.int64)
    r = torch.floor(vv * rows / H).to(torch.int64)
    ok = mask & (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
    ids = torch.where(ok, r * cols + c, torch.full_like(c, -1))
    if cache is not None:
        cache[key] = ids
    return ids


def frustum_proportion_loss(logits: torch.Tensor, target: torch.Tensor, ids: torch.Tensor,
                            n_frustums: int, allsum=_local) -> torch.Tensor:
    """MonoScene's frustum proportion loss with precomputed frustum ids `[N]` (level 0)."""
    B, n = logits.shape[:2]
    prob = torch.softmax(_wide(logits), dim=1).reshape(B, n, -1)  # [B, n, N]
    t = target.to(torch.int64).reshape(B, -1)
    valid = (t != IGNORE) & (ids.view(1, -1) >= 0)
    fid = torch.where(valid, ids.view(1, -1).expand_as(t), torch.full_like(t, n_frustums))  # dump bin
    # predicted probability mass and target counts per (frustum, class), summed over the batch
    onehot_f = F.one_hot(fid.reshape(-1), n_frustums + 1).to(prob.dtype)  # [B N, F+1]
    cum_prob = prob.permute(1, 0, 2).reshape(n, -1) @ onehot_f  # [n, F+1]
    tcls = torch.where(valid, t, torch.zeros_like(t)).reshape(-1)
    cnt = torch.zeros(n_frustums + 1, n, dtype=prob.dtype, device=prob.device)
    cnt.index_put_((fid.reshape(-1), tcls), torch.ones_like(tcls, dtype=prob.dtype), accumulate=True)
    cum_prob, cnt = allsum(cum_prob), allsum(cnt)
    loss = logits.sum() * 0.0
    nonempty = 0
    for f in range(n_frustums):
        total_cnt = cnt[f].sum()
        total_prob = cum_prob[:, f].sum()
        if total_cnt > 0 and total_prob > 0:
            target_prop = cnt[f] / total_cnt
            p = cum_prob[:, f] / total_prob
            nz = target_prop > 0
            loss = loss + F.kl_div(torch.log(p[nz].clamp(min=1e-12)), target_prop[nz], reduction="sum")
            nonempty += 1
    return loss / max(nonempty, 1)


def total_loss(outputs: dict, target: torch.Tensor, class_weights: torch.Tensor, tables: Tables,
               cfg: Config, *, frustum_grid: tuple[int, int] = (8, 4), aux_weight: float = 1.0,
               use_fp: bool = True, allsum=_local) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The training loss of `outputs = OneOcc(...)(...)` against `target [B, X, Y, Z]`.

    Level 0: `ce + sem_scal + geo_scal + fp`; each aux head l in (1, 2) (when present):
    `aux_weight * (ce + sem_scal + geo_scal)` against the target downsampled l times.
    `allsum` sums a batch statistic over data-parallel ranks (`distributed.Dist.allsum`), so that
    every rank computes the loss of the global batch; the default keeps the local batch.
    Returns `(total, parts)` with detached parts."""
    logits = outputs["logits"]
    parts: dict[str, torch.Tensor] = {}
    parts["ce"] = ce_loss(logits, target, class_weights, allsum)
    parts["sem_scal"] = sem_scal_loss(logits, target, allsum)
    parts["geo_scal"] = geo_scal_loss(logits, target, allsum)
    if use_fp:
        ids = frustum_ids(tables, cfg, frustum_grid).to(logits.device)
        parts["fp"] = frustum_proportion_loss(logits, target, ids, frustum_grid[0] * frustum_grid[1], allsum)
    total = sum(parts.values())
    aux = outputs.get("aux") or {}
    t = target
    for l in sorted(aux):
        while tuple(t.shape[1:]) != tuple(aux[l].shape[2:]):
            if t.shape[1] <= aux[l].shape[2]:
                raise ValueError(f"aux {l}: {tuple(aux[l].shape)} does not match the target {tuple(target.shape)}")
            t = downsample_labels(t)
        a = {
            f"aux{l}.ce": ce_loss(aux[l], t, class_weights, allsum),
            f"aux{l}.sem_scal": sem_scal_loss(aux[l], t, allsum),
            f"aux{l}.geo_scal": geo_scal_loss(aux[l], t, allsum),
        }
        total = total + aux_weight * sum(a.values())
        parts.update(a)
    return total, {k: v.detach() for k, v in parts.items()}
