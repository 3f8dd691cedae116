"""torchrun-compatible data parallelism: active only when several processes are launched."""
from __future__ import annotations

import os

import torch
import torch.distributed as dist


def world() -> tuple[int, int]:
    """(rank, world size); (0, 1) for a plain single process."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size > 1 and not dist.is_initialized():
        dist.init_process_group("gloo" if not torch.cuda.is_available() else "nccl")
    if size > 1:
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def wrap(model: torch.nn.Module) -> torch.nn.Module:
    if dist.is_initialized() and dist.get_world_size() > 1:
        return torch.nn.parallel.DistributedDataParallel(model)
    return model


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") else model


def shard(indices: list[int], rank: int, size: int) -> list[int]:
    """This process's share of an epoch's indices (every process gets the same count)."""
    per = len(indices) // size
    return indices[rank * per:(rank + 1) * per] if size > 1 else indices


def barrier() -> None:
    if dist.is_initialized():
        dist.barrier()
