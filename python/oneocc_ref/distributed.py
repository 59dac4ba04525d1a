"""Devices and data-parallel training for `oneocc_ref.train` (`torchrun`, `torch.distributed`).

    torchrun --standalone --nproc-per-node 2 -m oneocc_ref.train ... --device cpu   # gloo
    torchrun --nnodes 2 --nproc-per-node 8 --rdzv-endpoint HOST:29500 -m oneocc_ref.train ... --device cuda

`Dist.from_env` reads torchrun's `RANK`, `WORLD_SIZE`, `LOCAL_RANK` (one process without them) and
joins the process group: NCCL on CUDA, gloo on the CPU. The training loop then makes N processes
compute what one process computes with the same global batch:

- every step's global batch (`--batch`, indices `order[pos B:(pos + 1) B]` of the epoch's
  permutation) is dealt round-robin, rank `r` taking `batch[r::N]` (what `DistributedSampler`
  gives for the same permutation), so the ranks see disjoint shards;
- the losses' batch sums go through `allsum` (a differentiable all-reduce): every rank computes the
  loss of the whole global batch; its backward sums the upstream gradients of the N ranks and DDP
  divides the parameter gradients by N, so they are the global batch's gradients;
- with `--sync-bn`, BatchNorm statistics are the global batch's (`GlobalBatchNorm`: two-pass
  mean and variance over all ranks, on gloo and NCCL alike; `nn.SyncBatchNorm` is CUDA-only);
- the run's progress (wall and CPU time) is the largest over the ranks, so the learning rate and
  the stopping step are the same everywhere.
"""

from __future__ import annotations

import os

import torch
import torch.nn as nn


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """`cpu`, `cuda` (the local rank's GPU) or `auto` (CUDA when available)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda":
        if not torch.cuda.is_available():
            raise SystemExit("error: --device cuda: torch sees no CUDA device "
                             f"(torch {torch.__version__}, CUDA build {torch.version.cuda})")
        n = torch.cuda.device_count()
        if local_rank >= n:
            raise SystemExit(f"error: --device cuda: local rank {local_rank} but {n} GPU(s) on this node")
        torch.cuda.set_device(local_rank)
        return torch.device("cuda", local_rank)
    raise SystemExit(f"error: --device {name!r}: expected cpu, cuda or auto")


class Dist:
    """This process' place in the job: `rank` of `world`, its device, and the collectives the
    training loop needs (no-ops in a single process)."""

    def __init__(self, rank: int = 0, world: int = 1, local_rank: int = 0, device: torch.device | None = None):
        self.rank, self.world, self.local_rank = rank, world, local_rank
        self.device = device or torch.device("cpu")

    @classmethod
    def from_env(cls, device: str = "cpu") -> "Dist":
        world = int(os.environ.get("WORLD_SIZE", "1"))
        rank = int(os.environ.get("RANK", "0"))
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        dev = resolve_device(device, local_rank)
        d = cls(rank, world, local_rank, dev)
        if world > 1:
            import torch.distributed as td
            if not td.is_initialized():
                td.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
        return d

    @property
    def main(self) -> bool:
        """Rank 0: the process that logs, checkpoints and exports."""
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1

    def shard(self, batch: list[int]) -> list[int]:
        """This rank's part of a global batch (round-robin)."""
        return batch[self.rank::self.world] if self.active else batch

    def allsum(self, x: torch.Tensor) -> torch.Tensor:
        """Differentiable sum over the ranks (identity in one process)."""
        return _AllSum.apply(x) if self.active else x

    def max(self, values: list[float]) -> list[float]:
        """Element-wise maximum over the ranks."""
        if not self.active:
            return values
        import torch.distributed as td
        t = torch.tensor(values, dtype=torch.float64, device=self.device)
        td.all_reduce(t, op=td.ReduceOp.MAX)
        return t.tolist()

    def barrier(self) -> None:
        if self.active:
            import torch.distributed as td
            td.barrier()

    def close(self) -> None:
        if self.active:
            import torch.distributed as td
            if td.is_initialized():
                td.destroy_process_group()


class _AllSum(torch.autograd.Function):
    """`y = sum_r x_r` on every rank; backward `dx_r = sum_r' dy_r'` (each rank's objective
    depends on every rank's `x` through `y`)."""

    @staticmethod
    def forward(ctx, x):
        import torch.distributed as td
        y = x.clone()
        td.all_reduce(y)
        return y

    @staticmethod
    def backward(ctx, dy):
        import torch.distributed as td
        dx = dy.clone()
        td.all_reduce(dx)
        return dx


class GlobalBatchNorm(nn.modules.batchnorm._BatchNorm):
    """BatchNorm whose training statistics are those of the global batch across the ranks of
    `dist`: `mean = allsum(sum x) / allsum(n)`, `var = allsum(sum (x - mean)^2) / allsum(n)`
    (biased, for normalising; the running variance takes `var n / (n - 1)`, as `nn.BatchNorm`).
    Evaluation uses the running statistics, like any BatchNorm. Same parameters, buffers and
    state_dict keys as the module it replaces (see `sync_batchnorm`)."""

    dist: Dist

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or not self.dist.active:
            return super().forward(x)
        C = x.shape[1]
        dims = [0] + list(range(2, x.dim()))
        shape = [1, C] + [1] * (x.dim() - 2)
        xf = x.float()
        n = self.dist.allsum(torch.tensor([x.numel() // C], dtype=torch.float32, device=x.device))
        mean = self.dist.allsum(xf.sum(dims)) / n
        var = self.dist.allsum(((xf - mean.view(shape)) ** 2).sum(dims)) / n
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked += 1
                m = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
                self.running_mean.lerp_(mean.detach().to(self.running_mean), m)
                unbiased = var.detach() * (n / (n - 1).clamp(min=1))
                self.running_var.lerp_(unbiased.to(self.running_var), m)
        y = (xf - mean.view(shape)) * torch.rsqrt(var.view(shape) + self.eps)
        if self.affine:
            y = y * self.weight.view(shape) + self.bias.view(shape)
        return y.to(x.dtype)


_GLOBAL_TYPES: dict[type, type] = {}


def sync_batchnorm(model: nn.Module, dist: Dist) -> int:
    """Turns every BatchNorm of `model` into a `GlobalBatchNorm` over `dist` (in place, the same
    tensors); returns how many."""
    n = 0
    for m in model.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm) and not isinstance(m, GlobalBatchNorm):
            base = type(m)
            if base not in _GLOBAL_TYPES:
                _GLOBAL_TYPES[base] = type(f"Global{base.__name__}", (GlobalBatchNorm, base), {})
            m.__class__ = _GLOBAL_TYPES[base]
            m.dist = dist
            n += 1
    return n
